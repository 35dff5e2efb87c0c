# Wiping: a 0.2 m cloth held at its centre, dragged over a table in strokes that shift to cover it.
defaults:
  - /schema/task/wiping@_here_
  - _self_

n_waypoints: 7        # L, waypoints per period (paper: 7)
n_periods: 4          # strokes per execution
period_s: 2.0         # seconds per stroke (out and back)
