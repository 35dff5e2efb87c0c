# Oracle: maximise the evaluation score directly (reads the hidden exemplary trajectory).
# An upper-bound reference, not a method.
defaults:
  - /schema/objective/trajectory@_here_
  - _self_
