# Rhythmic DMP: periodic cubic smoothing of the L waypoints, rDMP fit, unrolled for the task's periods.
defaults:
  - /schema/policy/rdmp@_here_
  - _self_

n_basis: 50        # von Mises basis functions per period
alpha_z: 25.0      # transformation-system gain (beta_z = alpha_z / 4)
alpha_g: 0.3183    # goal-filter rate per radian of phase (1/pi: tracks the per-period drift)
feasible: true     # shrink each motion about its centre until it respects backend.max_speed and the workspace (false: the paper's setting; the backend clips)
speed_margin: 0.9  # fraction of backend.max_speed the plan may use
workspace: clip    # clip: positions projected onto the workspace box (speeds cannot grow) | scale: the whole motion shrinks about its centre until it fits
onset: 0.0         # periods over which the oscillation grows from rest (0: starts on the limit cycle, the paper's policy)
search_onset: false # search the onset as the last parameter, in [0, onset_max] periods
onset_max: 1.0
