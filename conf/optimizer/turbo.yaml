# TuRBO-1 (Eriksson et al. 2019): a trust region around the best point, Thompson sampling inside
# it, expanded after successes, shrunk after failures, restarted when it collapses. A baseline.
defaults:
  - /schema/optimizer/turbo@_here_
  - _self_

n_initial: 10            # space-filling points at every (re)start
length_init: 0.8         # trust-region side (unit cube), scaled per dimension by the GP lengthscales
length_min: 0.0078125    # 0.5^7: restart below this
length_max: 1.6
success_tolerance: 3     # consecutive successes before doubling the side
failure_tolerance: null  # consecutive failures before halving it; null: max(4, d)
n_candidates: null       # Thompson-sampling candidates; null: min(100 d, 5000)
