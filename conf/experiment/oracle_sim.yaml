# @package _global_
# The oracle-objective ablation: the method's optimizer and plain BO maximising the evaluation
# score itself (objective=trajectory), the paper's three tasks x seeds 0-2, 50 trials (18 runs). It bounds
# what the search can reach in 50 trials whatever the perception; compare with paper_sim:
#   python run.py -m experiment=oracle_sim
#   python -m viptl.cli.report outputs/multirun/<date>_<time>
defaults:
  - override /objective: trajectory
  - override /hydra/launcher: joblib

trials: 50

hydra:
  sweeper:
    params:
      task: wiping,rope,stirring
      optimizer: viptl,bo
      seed: 0,1,2
