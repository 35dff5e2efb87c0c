# @package _global_
# The paper's simulation study: every task x the method and its optimizer baselines x seeds 0-2,
# 50 trials each, keypoint objective (36 runs; about an hour on 2 cores with two jobs at a time).
#   python run.py -m experiment=paper_sim
defaults:
  - override /objective: keypoint

trials: 50
threads: 1   # one torch thread per job: parallel jobs share the cores

hydra:
  sweeper:
    params:
      task: wiping,rope,stirring
      optimizer: viptl,bo,turbo,random
      seed: 0,1,2
