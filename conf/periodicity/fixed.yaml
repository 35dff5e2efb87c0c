# The "known n_rep" ablation: trust a period count given on the command line, e.g.
#   python run.py periodicity=fixed periodicity.n_periods=4
# and, for a demo whose pace is known, its period in demo frames (seconds x the video's frame rate):
#   python run.py periodicity=fixed periodicity.n_periods=4 periodicity.period_frames=22.5
defaults:
  - /schema/periodicity/fixed@_here_
  - _self_

# Keys and defaults: the arguments of viptl.periodicity.fixed.FixedPeriods (documented in its docstring);
# `python run.py periodicity=fixed --cfg job` prints them. Set here only what this option changes.
