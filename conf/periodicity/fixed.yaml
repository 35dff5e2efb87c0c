# The "known n_rep" ablation: trust a period count given on the command line, e.g.
#   python run.py periodicity=fixed periodicity.n_periods=4
defaults:
  - /schema/periodicity/fixed@_here_
  - _self_
