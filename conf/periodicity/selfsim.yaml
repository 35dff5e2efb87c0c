# Training-free period counting (RepNet's idea without the network): autocorrelation of blurred
# grey thumbnails over time, drift removed, shortest dominant period refined to a sub-frame.
defaults:
  - /schema/periodicity/selfsim@_here_
  - _self_

min_period_frames: 4     # shortest period considered, frames
min_periods: 2           # fewer periods than this is refused: the demo must repeat
peak_tolerance: 0.85     # the period is the shortest lag whose peak is >= 0.85 x the highest
min_confidence: 0.3      # a lower self-similarity at the period means "no repetition"
drift_window: 1.0        # moving-average drift removal, in multiples of the longest period
partial_tolerance: 0.2   # a last period counts if >= 80 % of it was shown
feature_size: 16         # thumbnail side, pixels
feature_blur: 1.5        # thumbnail blur, pixels
