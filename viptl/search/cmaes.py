"""CMA-ES (Hansen & Ostermeier 2001; the ``cma`` package) over a box, asked one point at a time.

CMA-ES is the classical black-box search of DMP policy search (Stulp & Sigaud 2013): it samples a
population of λ points from a Gaussian N(m, σ² C), ranks them by their values and moves the mean,
step size and covariance towards the better ones. :class:`CMAES` wraps Hansen's implementation
(:class:`cma.CMAEvolutionStrategy`) behind the ask/tell interface of
:class:`~viptl.search.base.Optimizer`, which proposes one point per trial:

* It works in the unit cube of the box (every coordinate a fraction of its range, as every search
  here), so one step size ``sigma0`` means the same fraction of every coordinate's range.
* The first asks return ``initial_points`` in order (a warm start's trials). The strategy starts at
  the first ask after them, with its mean ``x0`` at the best observation so far (the first initial
  point if nothing was told) and step size ``sigma0``; the initial points' values place ``x0``
  and are not told to the strategy (they are not samples of its distribution).
* A generation's λ samples are asked one by one; the strategy is told the generation once λ values
  arrived since it began (cma *minimises*: it is told ``-y``). A value told for a point the strategy
  did not propose (a resume's recorded point that differs from the ask in the last bits, a failed
  trial's penalty) is told for the point told. An ask that finds the generation's samples used up
  before λ values came (a failed trial that could not be told: nothing was observed yet) draws a
  new sample from the same distribution.
* Bounds: cma's ``bounds=[0, 1]`` with its default boundary handler, ``BoundTransform``: a sample is
  mapped into the cube by a transformation that is the identity away from the faces and folds
  back the ends within 5 % of the range of a face, so every proposal lies in the box
  and the strategy's own state stays unconstrained. Not clipping: clipping would put mass on the
  faces and hide from the strategy where its samples were.
* When cma's termination criteria fire (``es.stop()``; e.g. ``tolflatfitness``: two generations in a
  row whose values are all equal, as when every sample failed and was told the same penalty, or
  ``tolfun`` once the values of recent generations agree within 1e-11), a new strategy begins at
  the best observation with ``sigma0`` (a restart, counted in :meth:`CMAES.describe`).

Determinism: cma draws its samples through the ``randn`` option, here a numpy ``Generator`` seeded
from ``(seed, restart)``; the global numpy RNG is neither read nor seeded. Equal arguments and
equal observations give identical proposals.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING, Any

import numpy as np

from viptl.core.checks import optional_integer, real
from viptl.search.base import Optimizer, validate_points

if TYPE_CHECKING:
    import cma

__all__ = ["CMAES", "default_popsize"]

logger = logging.getLogger(__name__)


def default_popsize(dim: int) -> int:
    """cma's default population size λ = 4 + floor(3 ln d) for ``dim`` = d coordinates (13 at d = 21)."""
    return 4 + int(3 * math.log(dim))


class CMAES(Optimizer):
    """CMA-ES in the unit cube of the box, started at the best of ``initial_points`` (see the module doc).

    Attributes:
        es: the current :class:`cma.CMAEvolutionStrategy`, None until the first ask after the initial points.
        x0: (d,) problem units, the mean the first strategy started at (None before).
        n_restarts: strategies begun after the first one (termination criteria met).
        popsize: λ, samples per generation.

    Args:
        bounds: (2, d) box, row 0 lower, row 1 upper, problem units.
        seed: non-negative integer seed of the samples.
        initial_points: (m, d) problem units inside the bounds, asked first in order; None: the
            strategy starts at the first ask, at the box's centre unless something was told.
        sigma0: the initial step size, a fraction of each coordinate's range (unit cube), > 0 and
            <= 1/3 (cma caps the standard deviation at a third of the range).
        popsize: λ, samples per generation, >= 2; None: cma's default 4 + floor(3 ln d).

    Raises:
        ValueError: on invalid arguments; the message names the argument and value.
    """

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        initial_points: np.ndarray | None = None,
        sigma0: float = 0.1,
        popsize: int | None = None,
    ) -> None:
        super().__init__(bounds=bounds, seed=seed)
        self.sigma0 = real("sigma0", sigma0, 0.0, strict=True)
        if self.sigma0 > 1 / 3:
            raise ValueError(f"sigma0 must be <= 1/3 of each coordinate's range (cma's cap), got {sigma0!r}")
        self.popsize = optional_integer("popsize", popsize, 2) or default_popsize(self.dim)
        self.initial_points = (
            None if initial_points is None else validate_points(initial_points, self.bounds, "initial_points")
        )
        self.es: cma.CMAEvolutionStrategy | None = None
        self.x0: np.ndarray | None = None
        self.n_restarts = 0
        self.n_generations = 0  # generations told to the strategies
        self._n_initial_issued = 0
        self._samples: list[np.ndarray] = []  # the generation's samples not asked yet (unit cube)
        self._asked: list[tuple[np.ndarray, np.ndarray]] = []  # (point asked, problem units; its sample)
        self._told: list[tuple[np.ndarray, float]] = []  # (unit-cube point, value to minimise) of the generation

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> np.ndarray:
        """The next initial point, else the next sample of the current generation.

        Returns:
            (d,) inside the bounds, problem units.
        """
        n_initial = 0 if self.initial_points is None else len(self.initial_points)
        if self._n_initial_issued < n_initial:
            self._n_initial_issued += 1
            return self.initial_points[self._n_initial_issued - 1].copy()
        if self.es is None:
            self._start(first=True)
        if not self._samples:
            self._samples = [np.asarray(u, dtype=np.float64) for u in self.es.ask()]
        u = self._samples.pop(0)
        x = self.from_unit(u)
        self._asked.append((x, u))
        return x

    def _on_tell(self, x: np.ndarray, y: float) -> None:
        if self.es is None:  # an initial point's value: it only places x0
            return
        u = next((s for a, s in self._asked if np.array_equal(a, x)), None)
        self._told.append((np.clip(self.to_unit(x), 0.0, 1.0) if u is None else u, -y))
        if len(self._told) < self.popsize:
            return
        self.es.tell([p for p, _ in self._told], [v for _, v in self._told])
        self.n_generations += 1
        self._told, self._asked, self._samples = [], [], []
        stop = self.es.stop()
        if stop:
            logger.info(
                "CMA-ES restart %d after %d observations (%s): mean at the best observation (%.6g), sigma0 %.3g",
                self.n_restarts + 1,
                self.n_observed,
                ", ".join(sorted(stop)),
                self.best[1],
                self.sigma0,
            )
            self.n_restarts += 1
            self._start(first=False)

    # ------------------------------------------------------------------ the strategy
    def _start(self, first: bool) -> None:
        """Begins a strategy at the best observation (first: else the first initial point, else the centre)."""
        if self.n_observed:
            x0 = self.best[0]
        elif self.initial_points is not None:
            x0 = self.initial_points[0]
        else:
            x0 = self.bounds.mean(axis=0)
        if first:
            self.x0 = x0.copy()
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, self.n_restarts]))
        options: dict[str, Any] = {
            "bounds": [0.0, 1.0],
            "popsize": self.popsize,
            "randn": lambda *shape: rng.standard_normal(shape),
            "seed": np.nan,  # cma must not seed (or read) the global numpy RNG
            "verbose": -9,
            "verb_log": 0,  # no outcmaes/ files
            "verb_disp": 0,
        }
        import cma  # here, not at the top: importing cma loads matplotlib and scipy.stats, about 1 s a run

        self.es = cma.CMAEvolutionStrategy(np.clip(self.to_unit(x0), 0.0, 1.0), self.sigma0, options)
        self._samples, self._asked, self._told = [], [], []

    def mean(self) -> np.ndarray | None:
        """(d,) problem units: the current strategy's mean, mapped into the box as its samples are (cma keeps it
        unconstrained: a mean on a face is held just outside it); None before the strategy starts."""
        if self.es is None:
            return None
        return self.from_unit(np.asarray(self.es.boundary_handler.transform(self.es.mean), dtype=np.float64))

    def describe(self) -> dict[str, Any]:
        """The strategy's state, for the run's summary: λ, generations, restarts, σ and the mean's distance
        from x0 (unit cube, L2)."""
        out: dict[str, Any] = {
            "popsize": self.popsize,
            "sigma0": self.sigma0,
            "generations": self.n_generations,
            "restarts": self.n_restarts,
        }
        if self.es is not None:
            out["sigma"] = float(self.es.sigma)
            out["mean_moved"] = float(np.linalg.norm(self.to_unit(self.mean()) - self.to_unit(self.x0)))
        return out
