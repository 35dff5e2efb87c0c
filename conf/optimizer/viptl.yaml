# ViPTL (default): trust-region BO seeded by imagined trajectories (robot play stitched into
# single demo periods whose keypoints look like the demo's). The first n_warm trials are Direct
# Imitation's skill fitted over every cycle of the demo (regressed_seed), that skill shifted in
# phase (regressed_phases) and the best candidates; then, in a box around the best observation
# (grown on success, shrunk on failure, restarted around the next-best distinct candidate when it
# collapses, flat along coordinates the model sees no effect of: freeze_lengthscale), the point
# whose features a GP over every keypoint coordinate predicts closest to the demo's.
# See viptl/methods/viptl.py. The paper's GP-UCB search is optimizer=viptl_paper.
defaults:
  - /schema/optimizer/viptl@_here_
  - _self_

# Keys and defaults: the arguments of viptl.methods.viptl.ViPTLOptimizer (documented in its docstring);
# `python run.py optimizer=viptl --cfg job` prints them. Set here only what this option changes.
