# The human demonstration: performed by the simulated human hand (the task's motion at its own
# speed, phase and jitter), or read from a video file with demo.path=/path/to/demo.mp4.
defaults:
  - /schema/demo/human@_here_
  - _self_

path: null            # a video file (anything OpenCV reads); null = generate in the simulator
n_periods: null       # periods the simulated human performs (>= 2); null = the task's n_periods
speed_range: [0.85, 1.15]
phase_range: [0.0, 0.25]
jitter_m: 0.003
seed: 0
