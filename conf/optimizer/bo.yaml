# Bayesian optimisation: GP with ScaleKernel(RBF-ARD), UCB mean + beta*std over a candidate pool.
defaults:
  - /schema/optimizer/bo@_here_
  - _self_

# Keys and defaults: the arguments of viptl.search.bo.BayesianOptimizer (documented in its docstring);
# `python run.py optimizer=bo --cfg job` prints them. Set here only what this option changes.
