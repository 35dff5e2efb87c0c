# Bayesian optimisation: GP with ScaleKernel(RBF-ARD), UCB mean + beta*std over a candidate pool.
defaults:
  - /schema/optimizer/bo@_here_
  - _self_

n_initial: 10        # random trials before the GP takes over
beta: 0.1            # paper convention: mean + beta * std
n_pool_random: 2048  # uniform candidates per proposal
n_pool_local: 2048   # Gaussian candidates around the best observed points
local_scale: 0.1     # their std, as a fraction of each bound's width
local_top_k: 5
refit_every: 1       # refit the GP hyperparameters every k observations
