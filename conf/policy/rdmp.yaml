# Rhythmic DMP: periodic cubic smoothing of the L waypoints, rDMP fit, unrolled for the task's periods.
defaults:
  - /schema/policy/rdmp@_here_
  - _self_

n_basis: 25        # von Mises basis functions per period
alpha_z: 25.0      # transformation-system gain (beta_z = alpha_z / 4)
