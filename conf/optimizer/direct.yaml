# Direct Imitation (a baseline): a network trained on robot play maps a frame's keypoints to the
# end effector's position; applied to the demo's single-period clip it predicts the L waypoints,
# which are executed at every trial (a fixed network, as in the paper: no search, flat curves).
# optimizer.waypoints_from=cycles instead fits the policy's motion to its predictions over every
# cycle of the demo (what optimizer=viptl's first trial does).
# optimizer.data_scale=2 trains it on twice the robot play (the paper's "2x").
# See viptl/methods/direct.py.
defaults:
  - /schema/optimizer/direct@_here_
  - _self_

# Keys and defaults: the arguments of viptl.methods.direct.DirectImitation (documented in its docstring);
# `python run.py optimizer=direct --cfg job` prints them. Set here only what this option changes.
