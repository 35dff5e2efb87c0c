# @package _global_
# The paper's simulation study: the paper's three tasks x the method (viptl, and the paper's own search
# viptl_paper), its optimizer baselines and the paper's other baselines (Direct Imitation on 1x and
# 2x the play, MBIL) x seeds 0-2, 50 trials each, keypoint objective (72 runs). Jobs run in
# parallel processes, one per core, each with a share of the cores' torch threads. Every method shares
# the default policy and objective (viptl_paper is the paper's search under them). Run it (on Slurm: the
# second line) and compare the runs:
#   python run.py -m experiment=paper_sim
#   python run.py -m experiment=paper_sim hydra/launcher=slurm hydra.launcher.partition=<partition>
#   python -m viptl.cli.report outputs/multirun/<date>_<time>
# Tasks and searches beyond the paper's replace its lists on the command line, e.g.
#   python run.py -m experiment=paper_sim task=sweeping optimizer=viptl,bo,turbo,random
defaults:
  - override /objective: keypoint
  - override /hydra/launcher: joblib

trials: 50

hydra:
  sweeper:
    params:
      task: wiping,rope,stirring
      optimizer: viptl,viptl_paper,bo,turbo,random,direct,direct_2x,mbil
      seed: 0,1,2
