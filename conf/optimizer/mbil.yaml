# MBIL, model-based imitation learning (a baseline): a keypoint dynamics model (next keypoints
# from keypoints, end-effector position and action) trained on robot play and updated after every
# trial; at every camera frame, single-step MPC over 5,000 random actions executes the one whose
# predicted keypoints are closest to the demo's frame at the same progress. A closed-loop
# controller, not a policy search: trials.csv has no waypoint columns. See viptl/methods/mbil.py.
defaults:
  - /schema/optimizer/mbil@_here_
  - _self_

# Keys and defaults: the arguments of viptl.methods.mbil.MBILController (documented in its docstring);
# `python run.py optimizer=mbil --cfg job` prints them. Set here only what this option changes.
