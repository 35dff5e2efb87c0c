# ViPTL (default): trust-region BO seeded by imagined trajectories (robot play stitched into
# single demo periods whose keypoints look like the demo's). The first n_warm trials are the best
# candidates; then, in a box around the best observation (grown on success, shrunk on failure,
# restarted around the next-best distinct candidate when it collapses), the point whose keypoints
# a GP over every keypoint coordinate predicts closest to the demo's.
# See viptl/optimizers/viptl.py. The paper's GP-UCB search is optimizer=viptl_paper.
defaults:
  - /schema/optimizer/viptl@_here_
  - _self_

n_warm: 10               # first trials: the best imagined candidates, in rank order
length_init: 0.4         # trust-region side (fraction of each bound's width), scaled by the GP lengthscales
length_min: 0.05         # restart around the next distinct candidate below this
length_max: 0.8
success_tolerance: 2     # consecutive improvements before doubling the side
failure_tolerance: 4     # consecutive non-improvements before halving it
n_candidates: null       # Thompson-sampling perturbations of the centre; null: min(100 d, 5000)
n_pool_candidates: 0     # Gaussian samples around the imagined candidates, projected into the region
candidate_scale: 0.05    # their std, fraction of each bound's width
acquisition: mean        # mean (the composed mean's maximiser in the region) | thompson (TuRBO: argmax of one posterior sample) | ucb (mean + beta * std)
beta: 0.1                # UCB's exploration weight, paper convention
refit_every: 1
model: composite         # composite (a GP on the objective's keypoint/path features, composed into it) | scalar (a GP on its value)
imagined:
  n_segments: 10         # N segments per imagined trajectory
  segment_steps: null    # T_s play frames per segment; null: 1 + round(P / N), P = the demo period in play frames
  n_imagined: 5000
  n_top: 100             # candidates kept (seeds of the trust region's restarts)
  d_seg_fraction: 0.16666666666666666 # consecutive segments join within d_seg = lambda_disp / 6 (lambda_disp: median segment travel)
  samples_per_period: 10 # frames compared with the demo's single period
