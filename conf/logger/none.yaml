# Record nothing beyond the run folder's tables (trials.csv, summary.json).
defaults:
  - /schema/logger/none@_here_
  - _self_
