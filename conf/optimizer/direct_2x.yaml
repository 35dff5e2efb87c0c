# Direct Imitation trained on twice the robot play (the paper's "Direct Imitation 2x"); the same as
# optimizer=direct optimizer.data_scale=2 (the report names both direct_2x).
defaults:
  - direct
  - _self_

data_scale: 2
