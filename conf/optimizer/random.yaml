# Random search: uniform samples inside the waypoint bounds (a baseline).
defaults:
  - /schema/optimizer/random@_here_
  - _self_

# Keys and defaults: the arguments of viptl.search.random_search.RandomSearch (documented in its docstring);
# `python run.py optimizer=random --cfg job` prints them. Set here only what this option changes.
