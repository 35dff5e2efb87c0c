# The paper's keypoint objective: objective=keypoint with the paper's frame-fraction alignment
# (demo and execution compared at equal fractions of progress, first frame to last).
defaults:
  - keypoint
  - _self_

alignment: progress
