# The paper's ViPTL search: GP-UCB BO warm-started from imagined trajectories (robot play stitched
# into single periods whose keypoints look like the demo's), with the paper's numbers. The first
# n_warm trials are the best candidates; later candidate pools add the candidates and Gaussian
# samples around them. The default optimizer=viptl searches in a trust region instead.
defaults:
  - /schema/optimizer/viptl_paper@_here_
  - _self_

# Keys and defaults: the arguments of viptl.methods.viptl_paper.ViPTLPaperOptimizer (documented in its docstring);
# `python run.py optimizer=viptl_paper --cfg job` prints them. Set here only what this option changes.
imagined:
  segment_steps: 10  # T_s robot play frames per segment, the paper's (10 segments of 10 frames in one period)
