# A Rerun recording of every trial, <run dir>/recording.rrd; replay it with `rerun <file>.rrd`.
defaults:
  - /schema/logger/rerun@_here_
  - _self_

file: recording.rrd  # in the run folder
image_size: 64       # side in pixels of the recorded demo/robot frames (JPEG)
jpeg_quality: 85
frames: true         # the N_s time-aligned demo/robot frame pairs of every trial, keypoints drawn over them
max_play_points: 3000  # robot play end-effector positions drawn in 3-D
