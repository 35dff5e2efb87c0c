"""``optimizer=viptl_paper``: the paper's ViPTL search, GP-UCB BO warm-started from imagined trajectories.

It is :class:`~viptl.search.bo.BayesianOptimizer` with two changes:

* its first ``n_warm`` trials are the best ``n_warm`` imagined candidates (robot play stitched
  into single periods whose keypoints look like the demo's, see
  :mod:`viptl.methods.imagined`), instead of random points; the rest of the ``n_initial``
  initial trials stay random;
* every later candidate pool also holds all ``n_top`` candidates and ``n_pool_candidates``
  Gaussian samples around them (std ``candidate_scale`` of each bound's width), besides the
  uniform and incumbent-local samples of plain BO.

The search space is the task's waypoint box, as for every optimizer; the candidates only add
where the acquisition looks first. ``conf/optimizer/viptl_paper.yaml`` keeps the paper's
numbers (UCB ``mean + 0.1 std``, N = 10 segments of T_s = 10 play frames); the default
``optimizer=viptl`` (:mod:`viptl.methods.viptl`) searches in a trust region instead.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from viptl.core.checks import integer, real
from viptl.methods.imagined import ImaginedCandidates, ImaginedTrajectories, imagine_for_bounds
from viptl.methods.warm_start import WarmStartData
from viptl.search.bo import DTYPE, BayesianOptimizer

__all__ = ["ViPTLPaperOptimizer"]


class ViPTLPaperOptimizer(BayesianOptimizer):
    """BO whose first trials and candidate pools come from imagined trajectories (the paper's ViPTL).

    Args:
        bounds: (2, 3 L) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres.
        seed: non-negative seed (also seeds the imagined trajectories' segment draws).
        warm_start: the run's robot play and demo clip (:class:`WarmStartData`), a callable
            returning it (called once, here), or ready :class:`ImaginedCandidates`. Built by
            :func:`viptl.run.experiment.run`.
        imagined: how the imagined trajectories are made and scored (default: the paper's
            N = 10 segments of T_s = 10 frames).
        n_warm: initial trials taken from the best candidates (<= ``n_initial``).
        n_pool_candidates: Gaussian samples around the candidates in every later pool.
        candidate_scale: their std, as a fraction of each bound's width (> 0).
        n_initial, beta, n_pool_random, n_pool_local, local_scale, local_top_k, refit_every, fit_maxiter,
        anchors: as for :class:`BayesianOptimizer` (``n_initial`` counts the warm trials).

    Attributes:
        candidates: the :class:`ImaginedCandidates` (best first).
    """

    #: The config option that builds this class (for messages).
    option = "viptl_paper"

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        warm_start: WarmStartData | ImaginedCandidates | Callable[[], WarmStartData] | None = None,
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
        fit_maxiter: int | None = None,
        anchors: np.ndarray | None = None,
    ) -> None:
        self.n_warm = integer("n_warm", n_warm, 0)
        self.n_pool_candidates = integer("n_pool_candidates", n_pool_candidates, 0)
        self.candidate_scale = real("candidate_scale", candidate_scale, 0.0, strict=True)
        imagined = imagined or ImaginedTrajectories(segment_steps=10)
        if self.n_warm > imagined.n_top:
            raise ValueError(f"n_warm ({self.n_warm}) cannot exceed the imagined candidates' n_top ({imagined.n_top}).")
        self.candidates = imagine_for_bounds(bounds, warm_start, imagined, seed, self.option)
        flat = self.candidates.points
        super().__init__(
            bounds=bounds,
            seed=seed,
            n_initial=n_initial,
            beta=beta,
            n_pool_random=n_pool_random,
            n_pool_local=n_pool_local,
            local_scale=local_scale,
            local_top_k=local_top_k,
            anchors=anchors,
            initial_points=flat[: self.n_warm] if self.n_warm else None,
            refit_every=refit_every,
            fit_maxiter=fit_maxiter,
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
        """``imagined_candidates.npz`` (see :meth:`ImaginedCandidates.save`)."""
        return [self.candidates.save(Path(folder) / "imagined_candidates.npz", self.n_warm)]

    def describe(self) -> dict:
        """The warm start's figures (T_s used included), for the run's summary."""
        return {"warm_start": self.candidates.summary(), "n_warm": self.n_warm}
