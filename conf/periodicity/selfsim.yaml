# Training-free period counting (RepNet's idea without the network): self-similarity over time of
# blurred grey thumbnails (appearance) and of camera-compensated optical flow (motion), harmonics
# checked, local periods that may drift, cycles counted over the part of the video that repeats.
defaults:
  - /schema/periodicity/selfsim@_here_
  - _self_

min_period_frames: 4     # shortest period considered, frames
min_periods: 2           # fewer counted cycles are refused: the demo must repeat
peak_tolerance: 0.85     # a divisor L/m of the best lag L is the period if its peaks reach 0.85 x L's
min_confidence: 0.1      # a lower self-similarity at the period means "no clear repetition"
drift_window: 2.0        # moving-average drift removal, in multiples of the longest period
partial_tolerance: 0.5   # a last cycle counts if >= 50 % of it was shown (counted cycles are rounded)
feature_size: 16         # appearance thumbnail side, pixels
feature_blur: 1.5        # thumbnail blur, pixels
flow_size: 48            # optical flow on frames of this longer side, pixels (0: appearance only)
compensate_camera: true  # subtract each frame's median flow: a panning or shaking camera
period_drift: 1.6        # the local period stays within [P0 / 1.6, 1.6 P0] of the global period P0
local_span: 2.5          # windows of 2.5 global periods estimate the local period
trim_ratio: 0.5          # frames that match the period before/after < 0.5 x the median match are not counted
