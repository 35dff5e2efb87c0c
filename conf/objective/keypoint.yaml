# The method's objective: -D, the mean L1 distance between the keypoints of N_s = 10 n_rep
# time-aligned frames of the demo and of the robot's execution (see viptl.objectives.keypoint).
# Uses the keypoint model of the `perception` group (trained once on play data, cached).
defaults:
  - /schema/objective/keypoint@_here_
  - _self_

# Keys and defaults: the arguments of viptl.objectives.keypoint.KeypointObjective (documented in its docstring);
# `python run.py objective=keypoint --cfg job` prints them. Set here only what this option changes.
# Demo and execution are aligned by phase at the estimated period (alignment=period, the default);
# objective=keypoint_paper is the paper's frame-fraction alignment.
