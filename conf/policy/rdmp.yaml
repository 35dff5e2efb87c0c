# Rhythmic DMP: periodic cubic smoothing of the L waypoints, rDMP fit, unrolled for the task's periods.
defaults:
  - /schema/policy/rdmp@_here_
  - _self_

# Keys and defaults: the arguments of viptl.policy.rhythmic.RhythmicPolicy (documented in its docstring);
# `python run.py policy=rdmp --cfg job` prints them. This option is the method's policy and changes nothing:
# the onset is read from the demo (onset_from_demo), and approach: null starts each skill as the task's
# task.approach says (policy.approach=<periods> overrides it for any task).
