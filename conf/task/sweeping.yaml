# Sweeping: a brush (the task's tool, held by the end effector) sweeps 48 grains spread on a table
# into a dustpan zone beside them, in strokes lifted on the return; the effect is the fraction of
# grains swept into the zone. Positions are of the end effector (the grasp point); the brush's
# bottom hangs 0.10 m below it and 0.06 m toward the camera (+y).
defaults:
  - /schema/task/sweeping@_here_
  - _self_

# Keys and defaults: the arguments of viptl.tasks.sweeping.SweepingTask (documented in its docstring);
# `python run.py task=sweeping --cfg job` prints them. Set here only what this option changes.
