# Stirring: a spoon (the task's tool, held by the end effector) circles through 200 grains of two
# colours in a tray; the effect is mixing. Positions are of the end effector (the grasp point);
# the spoon head hangs 0.15 m below and 0.11 m in front of it.
defaults:
  - /schema/task/stirring@_here_
  - _self_

n_waypoints: 5        # L, waypoints per period (paper: 5)
n_periods: 4          # stirring circles per execution
period_s: 2.0         # seconds per circle
n_grains: 200
