# The paper's ViPTL search: GP-UCB BO warm-started from imagined trajectories (robot play stitched
# into single periods whose keypoints look like the demo's), with the paper's numbers. The first
# n_warm trials are the best candidates; later candidate pools add the candidates and Gaussian
# samples around them. The default optimizer=viptl searches in a trust region instead.
defaults:
  - /schema/optimizer/viptl_paper@_here_
  - _self_

n_initial: 10            # initial trials (n_warm of them from the candidates, the rest random)
n_warm: 10
beta: 0.1                # paper convention: mean + beta * std
n_pool_random: 2048      # uniform candidates per proposal
n_pool_local: 2048       # Gaussian candidates around the best observed points
local_scale: 0.1         # their std, fraction of each bound's width
local_top_k: 5
n_pool_candidates: 2048  # Gaussian candidates around the imagined candidates
candidate_scale: 0.05    # their std, fraction of each bound's width
refit_every: 1
imagined:
  n_segments: 10         # N segments per imagined trajectory
  segment_steps: 10      # T_s robot play frames per segment (the paper's; 10 x 9 s of play in one period)
  n_imagined: 5000
  n_top: 100             # initial candidates kept
  d_seg_fraction: 0.16666666666666666 # consecutive segments join within d_seg = lambda_disp / 6 (lambda_disp: median segment travel)
  samples_per_period: 10 # frames compared with the demo's single period
