# Training-free period counting (RepNet's idea without the network): self-similarity over time of
# blurred grey thumbnails (appearance) and of camera-compensated optical flow (motion), harmonics
# checked, local periods that may drift, cycles counted over the part of the video that repeats.
defaults:
  - /schema/periodicity/selfsim@_here_
  - _self_

# Keys and defaults: the arguments of viptl.periodicity.selfsim.SelfSimilarityPeriodEstimator (documented in its docstring);
# `python run.py periodicity=selfsim --cfg job` prints them. Set here only what this option changes.
