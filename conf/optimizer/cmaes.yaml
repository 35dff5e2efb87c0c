# CMA-ES (a comparison search; the `cma` package): the classical black-box search of DMP policy
# search, from viptl's own warm start. The first n_warm trials are exactly optimizer=viptl's (Direct
# Imitation's skill fitted over every cycle of the demo, its phase shifts, the best imagined
# candidates); then CMA-ES in the unit cube of the waypoint box, its mean starting at the best of
# them, step size sigma0 = 0.1 of each coordinate's range, cma's default population for the
# dimension, bounds by cma's BoundTransform. See viptl/methods/warm_started.py, viptl/search/cmaes.py.
defaults:
  - /schema/optimizer/cmaes@_here_
  - _self_

# Keys and defaults: the arguments of viptl.methods.warm_started.WarmStartedCMAES (documented in its docstring);
# `python run.py optimizer=cmaes --cfg job` prints them. Set here only what this option changes.
