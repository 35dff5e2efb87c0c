# TuRBO-1 (Eriksson et al. 2019): a trust region around the best point, Thompson sampling inside
# it, expanded after successes, shrunk after failures, restarted when it collapses. A baseline.
defaults:
  - /schema/optimizer/turbo@_here_
  - _self_

# Keys and defaults: the arguments of viptl.search.turbo.TuRBO (documented in its docstring);
# `python run.py optimizer=turbo --cfg job` prints them. Set here only what this option changes.
