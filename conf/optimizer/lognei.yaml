# BoTorch's default BO (a comparison search): a SingleTaskGP with its dimension-scaled priors
# (Normalize inputs to the unit cube, Standardize values), fit_gpytorch_mll, qLogNoisyExpectedImprovement
# maximised by optimize_acqf, from viptl's own warm start. The first n_warm trials are exactly
# optimizer=viptl's (Direct Imitation's skill fitted over every cycle of the demo, its phase shifts,
# the best imagined candidates); the candidates not evaluated yet join the acquisition's raw samples.
# See viptl/methods/warm_started.py, viptl/search/lognei.py. The paper's GP-UCB is optimizer=bo.
defaults:
  - /schema/optimizer/lognei@_here_
  - _self_

# Keys and defaults: the arguments of viptl.methods.warm_started.WarmStartedLogNEI (documented in its docstring);
# `python run.py optimizer=lognei --cfg job` prints them. Set here only what this option changes.
