# Rhythmic DMP: periodic cubic smoothing of the L waypoints, rDMP fit, unrolled for the task's periods.
defaults:
  - /schema/policy/rdmp@_here_
  - _self_

# Keys and defaults: the arguments of viptl.policy.rhythmic.RhythmicPolicy (documented in its docstring);
# `python run.py policy=rdmp --cfg job` prints them. Set here only what this option changes.
alpha_g: 0.3183  # 1/pi to 4 digits, as every figure in the README was measured (the constructor's default is 1/pi)
# The onset (periods over which the oscillation grows from rest) is read from the demo's keypoint
# tracks: stirring 0.46-0.85, wiping 0-0.07, the rope 0 (its first cycle moves most). Measured on
# stirring: 0.658 -> 0.751 at trial 50 (README). policy.onset_from_demo=false is the paper's policy.
onset_from_demo: true
# How a skill starts: blended from the robot's start position (home) over this many periods, or
# (0) on its first position, the backend moving the robot there before t = 0. Each task says what
# suits it (task.approach: the rope 0.25, as its held rope is dragged by that move; wiping and
# stirring 0); policy.approach=<periods> overrides it for any task.
approach: ${task.approach}
