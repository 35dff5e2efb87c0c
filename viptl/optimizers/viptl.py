"""The ViPTL optimiser: GP-UCB Bayesian optimisation warm-started from imagined trajectories.

It is :class:`~viptl.optimizers.bo.BayesianOptimizer` with two changes:

* its first ``n_warm`` trials are the best ``n_warm`` imagined candidates (robot play stitched
  into single periods whose keypoints look like the demo's, see
  :mod:`viptl.optimizers.imagined`), instead of random points; the rest of the ``n_initial``
  initial trials stay random;
* every later candidate pool also holds all ``n_top`` candidates and ``n_pool_candidates``
  Gaussian samples around them (std ``candidate_scale`` of each bound's width), besides the
  uniform and incumbent-local samples of plain BO.

The search space is the task's waypoint box, as for every optimizer; the candidates only add
where the acquisition looks first.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
import numpy as np
import torch

from viptl.optimizers.bo import DTYPE, BayesianOptimizer, _check_float, _check_int
from viptl.optimizers.imagined import ImaginedCandidates, ImaginedTrajectories, WarmStartData

__all__ = ["ViPTLOptimizer"]

log = logging.getLogger(__name__)


class ViPTLOptimizer(BayesianOptimizer):
    """BO whose first trials and candidate pools come from imagined trajectories.

    Args:
        bounds: (2, 3 L) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres.
        seed: non-negative seed (also seeds the imagined trajectories' segment draws).
        warm_start: the run's robot play and demo clip (:class:`WarmStartData`), or a callable
            returning it (called once, here). Built by :func:`viptl.experiment.run`.
        imagined: how the imagined trajectories are made and scored.
        n_warm: initial trials taken from the best candidates (<= ``n_initial``).
        n_pool_candidates: Gaussian samples around the candidates in every later pool.
        candidate_scale: their std, as a fraction of each bound's width (> 0).
        n_initial, beta, n_pool_random, n_pool_local, local_scale, local_top_k, refit_every,
        anchors: as for :class:`BayesianOptimizer` (``n_initial`` counts the warm trials).

    Attributes:
        candidates: the :class:`ImaginedCandidates` (best first).
    """

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        warm_start: WarmStartData | Callable[[], WarmStartData] | None = None,
        imagined: ImaginedTrajectories | None = None,
        n_warm: int = 10,
        n_pool_candidates: int = 2048,
        candidate_scale: float = 0.05,
        n_initial: int = 10,
        beta: float = 0.1,
        n_pool_random: int = 2048,
        n_pool_local: int = 2048,
        local_scale: float = 0.1,
        local_top_k: int = 5,
        refit_every: int = 1,
        anchors: np.ndarray | None = None,
    ) -> None:
        if warm_start is None:
            raise ValueError(
                "optimizer=viptl needs the robot play data and the demo's single period to imagine trajectories "
                "(viptl.experiment.run passes them); for BO without a warm start use optimizer=bo."
            )
        bounds_arr = np.asarray(bounds, dtype=float)
        if bounds_arr.ndim != 2 or bounds_arr.shape[1] % 3:
            raise ValueError(f"optimizer=viptl needs waypoint bounds of shape (2, 3 L), got {bounds_arr.shape}.")
        n_waypoints = bounds_arr.shape[1] // 3
        self.n_warm = _check_int("n_warm", n_warm, 0)
        self.n_pool_candidates = _check_int("n_pool_candidates", n_pool_candidates, 0)
        self.candidate_scale = _check_float("candidate_scale", candidate_scale, minimum=0.0, strict=True)
        imagined = imagined or ImaginedTrajectories()
        if self.n_warm > imagined.n_top:
            raise ValueError(f"n_warm ({self.n_warm}) cannot exceed the imagined candidates' n_top ({imagined.n_top}).")
        data = warm_start() if callable(warm_start) else warm_start
        low, high = bounds_arr[0].reshape(n_waypoints, 3), bounds_arr[1].reshape(n_waypoints, 3)
        if not (np.allclose(low, low[0]) and np.allclose(high, high[0])):
            raise ValueError("optimizer=viptl expects the same box for every waypoint (the task's waypoint bounds).")
        self.candidates: ImaginedCandidates = imagined.imagine(data, n_waypoints, low[0], high[0], seed=seed)
        flat = self.candidates.waypoints.reshape(len(self.candidates.waypoints), -1)
        super().__init__(
            bounds=bounds_arr, seed=seed, n_initial=n_initial, beta=beta, n_pool_random=n_pool_random,
            n_pool_local=n_pool_local, local_scale=local_scale, local_top_k=local_top_k, anchors=anchors,
            initial_points=flat[: self.n_warm] if self.n_warm else None, refit_every=refit_every,
        )
        self._candidates_unit = torch.as_tensor(self.to_unit(flat), dtype=DTYPE)

    def candidate_pool(self) -> torch.Tensor:
        """Plain BO's pool plus the candidates and Gaussian samples around them (unit cube).

        Returns:
            Float64 tensor (n, d) with ``n = super().candidate_pool() rows + n_top + n_pool_candidates``.
        """
        parts = [super().candidate_pool(), self._candidates_unit]
        if self.n_pool_candidates > 0:
            idx = torch.arange(self.n_pool_candidates) % len(self._candidates_unit)
            noise = torch.randn(self.n_pool_candidates, self.dim, generator=self._pool_gen, dtype=DTYPE)
            parts.append((self._candidates_unit[idx] + self.candidate_scale * noise).clamp(0.0, 1.0))
        return torch.cat(parts, dim=0)

    def save_artifacts(self, folder: Path) -> list[Path]:
        """``imagined_candidates.npz``: the candidates' waypoints (C, L, 3) m, distances (C,), segments (C, N)."""
        path = Path(folder) / "imagined_candidates.npz"
        np.savez_compressed(
            path, waypoints=self.candidates.waypoints, distances=self.candidates.distances,
            segments=self.candidates.segments, n_warm=np.array(self.n_warm),
        )
        return [path]

    def describe(self) -> dict:
        """The warm start's figures, for the run's summary."""
        return {"warm_start": self.candidates.summary(), "n_warm": self.n_warm}
