# Random search: uniform samples inside the waypoint bounds (a baseline).
defaults:
  - /schema/optimizer/random@_here_
  - _self_
