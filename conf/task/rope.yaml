# Rope winding: a 0.6 m rope, one end fixed at a vertical spool, the other held by the end
# effector; the effect is the rope wound around the spool (wrap angle > 2 pi).
defaults:
  - /schema/task/rope@_here_
  - _self_

n_waypoints: 7        # L, waypoints per period (paper: 7)
n_periods: 3          # turns around the spool per execution
period_s: 2.0         # seconds per turn
