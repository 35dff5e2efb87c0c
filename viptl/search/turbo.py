"""TuRBO-1: trust-region Bayesian optimisation with Thompson sampling.

Implements the single-trust-region variant of Eriksson et al. (2019),
"Scalable Global Optimization via Local Bayesian Optimization" (NeurIPS), with
batch size ``q = 1``, as a baseline for :class:`~viptl.search.bo.BayesianOptimizer`.

Everything happens in the unit cube ``[0, 1]^d``: observations are mapped there
from the problem's box and proposals are mapped back. The optimisation is a
sequence of *restarts*; each restart

1. evaluates ``n_initial`` scrambled-Sobol points (a fresh design per restart),
2. then repeatedly fits a GP to the observations of *this restart only*, builds
   a trust region (TR) around the restart's best point, draws candidates in the
   TR and proposes the argmax of one joint Thompson sample of the GP posterior,
3. adapts the TR side length after every proposal's observation
   (:class:`TrustRegionState`: doubled after ``success_tolerance`` consecutive
   successes, halved after ``failure_tolerance`` consecutive failures),
4. ends when the length falls below ``length_min``; the next ask starts a new
   restart.

The GP kernel, outcome transform and deterministic fitting pattern are those of
:mod:`viptl.search.bo` (``make_covar_module``: ScaleKernel over an ARD RBF
with a dimension-scaled lengthscale prior; ``Standardize(m=1)``). The paper uses
a Matern-5/2 kernel with box-constrained lengthscales instead; the TR logic is
unchanged by that choice.
"""

from __future__ import annotations

import logging
import math
import warnings
from typing import Any

import gpytorch
import numpy as np
import torch
from botorch.models import SingleTaskGP
from linear_operator.utils.warnings import NumericalWarning

from viptl.core.checks import integer, optional_integer, real
from viptl.search.base import Optimizer
from viptl.search.bo import DTYPE, fit_hyperparameters, make_gp

__all__ = ["TrustRegionState", "TuRBO"]

logger = logging.getLogger(__name__)

#: Relative improvement a value needs over the restart's best to count as a success (TuRBO's rule).
SUCCESS_REL_TOL = 1e-3
#: Expected number of perturbed coordinates per candidate (TuRBO: ``min(1, 20 / d)`` per coordinate).
N_PERTURB_EXPECTED = 20.0


def default_failure_tolerance(dim: int) -> int:
    """TuRBO's failure tolerance ``ceil(max(4 / q, d / q))`` for batch size ``q = 1``.

    Args:
        dim: Input dimension ``d >= 1``.

    Returns:
        ``ceil(max(4, d))`` (an integer).
    """
    return int(math.ceil(max(4.0, float(dim))))


def default_n_candidates(dim: int) -> int:
    """Number of Thompson-sampling candidates per ask: ``min(100 * d, 5000)``."""
    return int(min(100 * dim, 5000))


class TrustRegionState:
    """Side-length state machine of one TuRBO trust region (pure Python, no GP).

    Lengths are in unit-cube coordinates: ``length`` is the side of the trust
    region before the per-coordinate lengthscale weighting (whose geometric
    mean is 1), so ``length = 1`` is a box as large as the cube.

    Rules (Eriksson et al. 2019, Sec. 2, for batch size 1), applied by
    :meth:`update` to each new value ``y`` (higher is better):

    * The first value after construction or :meth:`reset` (when ``best_value``
      is ``-inf``) is only recorded as ``best_value``; it counts as neither a
      success nor a failure. :meth:`record` does the same for any value (used
      for the initial design).
    * Success if ``y > best_value + 1e-3 * abs(best_value)``: ``success_counter
      += 1`` and ``failure_counter = 0``; otherwise failure: ``failure_counter
      += 1`` and ``success_counter = 0``.
    * When ``success_counter == success_tolerance``: ``length = min(2 * length,
      length_max)`` and ``success_counter = 0``. When ``failure_counter ==
      failure_tolerance``: ``length /= 2`` and ``failure_counter = 0``.
    * ``best_value = max(best_value, y)``.
    * If ``length < length_min``: ``restart_needed = True``.

    Attributes:
        dim: Input dimension ``d``.
        length_init: Side length at every (re)start.
        length: Current side length.
        length_min: Restart threshold (a restart is needed once ``length < length_min``).
        length_max: Upper cap on ``length``.
        success_tolerance: Consecutive successes that double the length.
        failure_tolerance: Consecutive failures that halve the length.
        success_counter: Current run of successes.
        failure_counter: Current run of failures.
        best_value: Best value of the current restart (``-inf`` before any).
        restart_needed: Whether the length fell below ``length_min``.
        n_restarts: Number of :meth:`reset` calls so far.

    Args:
        dim: Input dimension, ``>= 1``.
        length_init: Initial side length, ``> length_min`` and ``<= length_max``.
        length_min: Minimum side length, ``> 0``.
        length_max: Maximum side length, ``>= length_init``.
        success_tolerance: Integer ``>= 1``.
        failure_tolerance: Integer ``>= 1``; ``None`` gives TuRBO's default
            ``ceil(max(4, dim))``.

    Raises:
        ValueError: On invalid arguments; the message names the argument and value.
    """

    def __init__(
        self,
        dim: int,
        length_init: float = 0.8,
        length_min: float = 0.5**7,
        length_max: float = 1.6,
        success_tolerance: int = 3,
        failure_tolerance: int | None = None,
    ) -> None:
        self.dim = integer("dim", dim, 1)
        self.length_min = real("length_min", length_min, 0.0, strict=True)
        self.length_init = real("length_init", length_init, 0.0, strict=True)
        self.length_max = real("length_max", length_max, 0.0, strict=True)
        if self.length_min >= self.length_init:
            raise ValueError(
                f"length_min must be < length_init; got length_min={length_min!r}, length_init={length_init!r}"
            )
        if self.length_max < self.length_init:
            raise ValueError(
                f"length_max must be >= length_init; got length_max={length_max!r}, length_init={length_init!r}"
            )
        self.success_tolerance = integer("success_tolerance", success_tolerance, 1)
        if failure_tolerance is None:
            failure_tolerance = default_failure_tolerance(self.dim)
        self.failure_tolerance = integer("failure_tolerance", failure_tolerance, 1)
        self.length: float = self.length_init
        self.success_counter: int = 0
        self.failure_counter: int = 0
        self.best_value: float = -math.inf
        self.restart_needed: bool = False
        self.n_restarts: int = 0

    def record(self, y: float) -> None:
        """Records a value as a candidate best without counting it (initial design).

        Args:
            y: Finite observed value.
        """
        self.best_value = max(self.best_value, self._check_y(y))

    def update(self, y: float) -> None:
        """Applies TuRBO's success/failure rule to one new value (see class doc).

        Args:
            y: Finite observed value (higher is better).

        Raises:
            ValueError: If ``y`` is not a finite real number.
        """
        y = self._check_y(y)
        if self.best_value == -math.inf:
            self.best_value = y
            return
        if y > self.best_value + SUCCESS_REL_TOL * abs(self.best_value):
            self.success_counter += 1
            self.failure_counter = 0
        else:
            self.failure_counter += 1
            self.success_counter = 0
        if self.success_counter == self.success_tolerance:
            self.length = min(2.0 * self.length, self.length_max)
            self.success_counter = 0
        elif self.failure_counter == self.failure_tolerance:
            self.length /= 2.0
            self.failure_counter = 0
        self.best_value = max(self.best_value, y)
        if self.length < self.length_min:
            self.restart_needed = True

    def reset(self) -> None:
        """Restarts the trust region: ``length = length_init``, counters 0,
        ``best_value = -inf``, ``restart_needed = False``, ``n_restarts += 1``."""
        self.length = self.length_init
        self.success_counter = 0
        self.failure_counter = 0
        self.best_value = -math.inf
        self.restart_needed = False
        self.n_restarts += 1

    @staticmethod
    def _check_y(y: Any) -> float:
        try:
            val = float(y)
        except (TypeError, ValueError) as err:
            raise ValueError(f"y must be a finite real number; got {y!r}") from err
        if not math.isfinite(val):
            raise ValueError(f"y must be finite; got {y!r}")
        return val

    def __repr__(self) -> str:
        return (
            f"TrustRegionState(dim={self.dim}, length={self.length:.6g}, success_counter={self.success_counter}, "
            f"failure_counter={self.failure_counter}, best_value={self.best_value!r}, "
            f"restart_needed={self.restart_needed}, n_restarts={self.n_restarts})"
        )


class TuRBO(Optimizer):
    """TuRBO-1: one trust region, Thompson sampling, restarts (Eriksson et al. 2019).

    Ask sequence (see the module doc for the overall scheme):
        1. Restart phase: the first ``n_initial`` asks of every restart return
           points of a scrambled Sobol sequence in the box, seeded from
           ``(seed, restart index)``, so every restart draws a fresh design.
           Asking also stays in this phase while the current restart has no
           observation yet.
        2. Every later ask fits a GP (``make_covar_module(d)``,
           ``Standardize(m=1)``) to the current restart's observations only,
           centres the trust region at the restart's best point ``c`` (unit
           cube) and sets it to
           ``[c - length * w / 2, c + length * w / 2]`` clipped to ``[0, 1]^d``,
           where ``w = ls / prod(ls) ** (1 / d)`` are the GP's ARD lengthscales
           ``ls`` normalised to geometric mean 1. It then draws
           ``n_candidates`` candidates with :meth:`make_candidates`, draws one
           joint sample of the GP posterior over them and returns the
           candidate with the largest sampled value.
        3. When :attr:`state` requests a restart (length below ``length_min``),
           the next ask resets it, logs at INFO and begins phase 1 again.

    Trust-region bookkeeping (:meth:`tell`): the first ``n_initial``
    observations of a restart (counted in the order they are told) only seed
    ``state.best_value``; each later observation is passed to
    :meth:`TrustRegionState.update`. A restart's observations are those told
    after it began. :attr:`best` (base class) stays the best over all restarts.

    Determinism: the initial designs are seeded from ``(seed, restart index)``;
    candidates and the Thompson-sample seed come from a ``torch.Generator``
    seeded from ``seed`` (advanced on every GP ask); GP fitting runs under
    ``torch.random.fork_rng`` seeded from ``(seed, n_observed)`` and the
    posterior sample under ``fork_rng`` seeded from the generator. Two
    optimizers with equal arguments told the same observations therefore
    propose identical sequences, and the global torch RNG is left untouched.
    The posterior sample uses an exact Cholesky factorisation
    (``gpytorch.settings.max_cholesky_size(inf)``, as BoTorch's TuRBO
    tutorial).

    Attributes:
        state: The :class:`TrustRegionState` of the current restart.
        n_initial: Initial-design size per restart.
        n_candidates: Candidates per Thompson-sampling ask.
        refit_every: See Args.
        restart_start: Index (into :attr:`X`) of the current restart's first
            observation.
        last_tr_bounds: Trust region of the last GP proposal, float64 array of
            shape ``(2, d)`` in unit-cube coordinates (row 0 lower, row 1
            upper), or ``None`` while the current restart is in its initial
            design.
        last_tr_center: Centre of that trust region, shape ``(d,)`` unit cube,
            or ``None`` likewise.
        model: GP of the most recent proposal (``None`` before the first, and
            again after a restart until its first GP proposal).
        n_fits: Number of hyper-parameter fits attempted.
        n_fit_failures: Number of fits that raised and were skipped.

    Args:
        bounds: Array-like of shape ``(2, d)`` (row 0 lower, row 1 upper) in
            problem units.
        seed: Non-negative integer seed.
        n_initial: Initial-design asks per restart, ``>= 1``.
        length_init: Trust-region side length at each (re)start, unit-cube
            units, ``> length_min``.
        length_min: A restart begins once the length is below this, ``> 0``.
        length_max: Cap on the length, ``>= length_init``.
        success_tolerance: Consecutive successes doubling the length, ``>= 1``.
        failure_tolerance: Consecutive failures halving the length, ``>= 1``;
            ``None`` gives ``ceil(max(4, d))`` (paper: ``ceil(max(4/q, d/q))``, ``q = 1``).
        n_candidates: Thompson-sampling candidates per ask, ``>= 1``; ``None``
            gives ``min(100 * d, 5000)``.
        refit_every: Refit GP hyper-parameters once at least this many new
            observations of the current restart arrived since the last
            successful fit, ``>= 1``; in between (and warm-starting a refit),
            the last fitted hyper-parameters of the same restart are reused.
            Each restart starts from unfitted hyper-parameters.
        fit_maxiter: Cap on the L-BFGS-B iterations of each hyper-parameter
            fit, ``>= 1``; ``None`` (default) fits to convergence (see
            :class:`~viptl.search.bo.BayesianOptimizer`).

    Raises:
        ValueError: On invalid arguments; the message names the argument and value.
    """

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        n_initial: int = 10,
        length_init: float = 0.8,
        length_min: float = 0.5**7,
        length_max: float = 1.6,
        success_tolerance: int = 3,
        failure_tolerance: int | None = None,
        n_candidates: int | None = None,
        refit_every: int = 1,
        fit_maxiter: int | None = None,
    ) -> None:
        super().__init__(bounds=bounds, seed=seed)
        self.n_initial = integer("n_initial", n_initial, 1)
        self.fit_maxiter = optional_integer("fit_maxiter", fit_maxiter, 1)
        failure_tolerance = optional_integer("failure_tolerance", failure_tolerance, 1)
        n_candidates = optional_integer("n_candidates", n_candidates, 1)
        self.n_candidates = default_n_candidates(self.dim) if n_candidates is None else n_candidates
        self.refit_every = integer("refit_every", refit_every, 1)
        self.state = TrustRegionState(
            dim=self.dim,
            length_init=length_init,
            length_min=length_min,
            length_max=length_max,
            success_tolerance=success_tolerance,
            failure_tolerance=failure_tolerance,
        )

        self._cand_gen = torch.Generator(device="cpu")
        self._cand_gen.manual_seed(self._derive_seed(1))

        self.restart_start = 0
        self._init_engine = self._new_initial_design()
        self._n_initial_issued = 0
        self._hyper_state: dict[str, torch.Tensor] | None = None
        self._n_at_last_fit = 0
        self.last_tr_bounds: np.ndarray | None = None
        self.last_tr_center: np.ndarray | None = None
        self.model: SingleTaskGP | None = None
        self.n_fits = 0
        self.n_fit_failures = 0

    # ------------------------------------------------------------------ helpers
    def _derive_seed(self, *keys: int) -> int:
        """A 32-bit seed derived from ``(seed, *keys)``."""
        return int(np.random.SeedSequence([self.seed, *keys]).generate_state(1)[0])

    def _new_initial_design(self) -> torch.quasirandom.SobolEngine:
        # Tag 0 keeps this stream apart from the candidate generator (tag 1); fits use (seed, n).
        return torch.quasirandom.SobolEngine(self.dim, scramble=True, seed=self._derive_seed(0, self.state.n_restarts))

    @property
    def n_restarts(self) -> int:
        """Number of restarts begun after the first one."""
        return self.state.n_restarts

    @property
    def n_restart_observed(self) -> int:
        """Number of observations told in the current restart."""
        return self.n_observed - self.restart_start

    @property
    def in_initial_phase(self) -> bool:
        """Whether the next ask comes from the current restart's initial design.

        (Before a pending restart has begun, this describes the old restart.)
        """
        return self._n_initial_issued < self.n_initial or self.n_restart_observed == 0

    # ------------------------------------------------------------------ ask / tell
    def ask(self) -> np.ndarray:
        """Proposes the next point (see the class doc for the sequence).

        Returns:
            Array of shape ``(d,)`` inside the bounds, in problem units.
        """
        if self.state.restart_needed:
            self._restart()
        if self.in_initial_phase:
            return self._initial_ask()
        return self.from_unit(self._trust_region_ask().numpy())

    def _initial_ask(self) -> np.ndarray:
        """Next point of the current restart's Sobol design, shape ``(d,)`` in problem units."""
        self._n_initial_issued += 1
        u = self._init_engine.draw(1, dtype=DTYPE)[0]
        return self.from_unit(u.numpy())

    def _trust_region_ask(self) -> torch.Tensor:
        """Fits the GP, builds the trust region around :meth:`tr_center` and Thompson-samples in it.

        Returns:
            Float64 tensor of shape ``(d,)``, unit cube.
        """
        model = self.fit_model()
        center = self.tr_center()
        tr_lb, tr_ub = self.trust_region(model, center)
        cand = self.make_candidates(center, tr_lb, tr_ub)
        x_next = self.select_candidate(model, cand)
        self.model = model
        self.last_tr_center = center.numpy().copy()
        self.last_tr_bounds = torch.stack([tr_lb, tr_ub]).numpy().copy()
        return x_next

    def tr_center(self) -> torch.Tensor:
        """Centre of the trust region: the current restart's best point, float64 ``(d,)`` unit cube."""
        train_X, train_Y = self.train_data()
        return train_X[int(torch.argmax(train_Y.squeeze(-1)))]

    def describe(self) -> dict:
        """The trust region's state, for the run's summary."""
        return {"restarts": self.n_restarts, "length": float(self.state.length)}

    def _on_tell(self, x: np.ndarray, y: float) -> None:
        # The observation is already stored, so it is number n_restart_observed of this restart.
        if self.n_restart_observed <= self.n_initial:
            self.state.record(y)
        else:
            self.state.update(y)

    def _restart(self) -> None:
        """Begins a new restart: fresh initial design, reset state, GP forgets old data."""
        restart_best, length = self.state.best_value, self.state.length
        self.state.reset()
        logger.info(
            "TuRBO restart %d after %d observations: trust-region length %.4g fell below length_min=%.4g "
            "(best of the finished restart %.6g, global best %.6g); drawing a new initial design of %d points",
            self.state.n_restarts,
            self.n_observed,
            length,
            self.state.length_min,
            restart_best,
            self.best[1],
            self.n_initial,
        )
        self.restart_start = self.n_observed
        self._init_engine = self._new_initial_design()
        self._n_initial_issued = 0
        self._hyper_state = None
        self._n_at_last_fit = 0
        self.model = None
        self.last_tr_bounds = None
        self.last_tr_center = None

    # ------------------------------------------------------------------ model
    def train_data(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Observations of the current restart in the GP's coordinates.

        Returns:
            ``(train_X, train_Y)``: float64 tensors of shapes ``(n, d)`` (unit
            cube) and ``(n, 1)`` (observation units), ``n = n_restart_observed``.
        """
        X = self.X[self.restart_start :]
        Y = self.Y[self.restart_start :]
        return torch.as_tensor(self.to_unit(X), dtype=DTYPE), torch.as_tensor(Y, dtype=DTYPE).unsqueeze(-1)

    def fit_model(self) -> SingleTaskGP:
        """Builds the GP on the current restart's observations and fits it.

        Same pattern as :meth:`BayesianOptimizer.fit_model`: exact marginal
        likelihood maximised with ``fit_gpytorch_mll`` under ``fork_rng``
        seeded from ``(seed, n_observed)``, warm-started from the restart's
        last fit, refitted every ``refit_every`` new observations; a failing
        fit (``ModelFittingError``, ``RuntimeError``, ``ValueError``) logs a
        warning and leaves the unfitted hyper-parameters.

        Returns:
            A ``SingleTaskGP`` in eval mode, float64, on unit-cube inputs, with
            a ``Standardize(m=1)`` outcome transform.

        Raises:
            RuntimeError: If the current restart has no observation yet.
        """
        n = self.n_restart_observed
        if n == 0:
            raise RuntimeError("TuRBO.fit_model: the current restart has no observation yet")
        model = make_gp(*self.train_data())
        needs_fit = self._hyper_state is None or n - self._n_at_last_fit >= self.refit_every
        if needs_fit:
            self.n_fits += 1
            state = fit_hyperparameters(
                model,
                self.seed,
                self.n_observed,
                self._hyper_state,
                f"n={n} observations in restart {self.n_restarts}",
                maxiter=self.fit_maxiter,
            )
            if state is None:
                self.n_fit_failures += 1
            else:
                self._hyper_state = state
                self._n_at_last_fit = n
        else:
            assert self._hyper_state is not None
            model.load_state_dict(self._hyper_state, strict=False)
        model.eval()
        return model

    # ------------------------------------------------------------------ trust region
    def trust_region(self, model: SingleTaskGP, center: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The trust region around ``center`` for the current length.

        Args:
            model: GP whose ``covar_module.base_kernel.lengthscale`` (shape
                ``(1, d)``, unit cube) weights the sides.
            center: Tensor of shape ``(d,)``, unit cube.

        Returns:
            ``(lb, ub)``: float64 tensors of shape ``(d,)`` with
            ``lb = clamp(center - length * w / 2, 0, 1)`` and
            ``ub = clamp(center + length * w / 2, 0, 1)``,
            ``w = ls / prod(ls) ** (1 / d)``.
        """
        ls = self.lengthscales(model)
        weights = ls / torch.exp(torch.log(ls).mean())  # geometric mean 1
        half = 0.5 * self.state.length * weights
        center = center.to(DTYPE)
        return (center - half).clamp(0.0, 1.0), (center + half).clamp(0.0, 1.0)

    def lengthscales(self, model: Any) -> torch.Tensor:
        """The model's ARD lengthscales, float64 ``(d,)`` unit cube (they shape the trust region)."""
        return model.covar_module.base_kernel.lengthscale.detach().reshape(-1).to(DTYPE)

    def make_candidates(self, center: torch.Tensor, tr_lb: torch.Tensor, tr_ub: torch.Tensor) -> torch.Tensor:
        """Thompson-sampling candidates in the trust region (TuRBO / BoTorch tutorial).

        Each candidate starts as ``center``; every coordinate is independently
        replaced, with probability ``min(1, 20 / d)``, by the coordinate of a
        scrambled-Sobol point scaled to ``[tr_lb, tr_ub]``; a candidate with no
        replaced coordinate gets one uniformly chosen coordinate replaced.
        Each call advances the candidate generator.

        Args:
            center: Tensor of shape ``(d,)``, unit cube, inside the region.
            tr_lb: Lower corner, shape ``(d,)``, unit cube.
            tr_ub: Upper corner, shape ``(d,)``, unit cube.

        Returns:
            Float64 tensor of shape ``(n_candidates, d)`` inside ``[tr_lb, tr_ub]``.
        """
        n, d = self.n_candidates, self.dim
        gen = self._cand_gen
        sobol_seed = int(torch.randint(0, 2**31 - 1, (1,), generator=gen).item())
        sobol = torch.quasirandom.SobolEngine(d, scramble=True, seed=sobol_seed).draw(n, dtype=DTYPE)
        pert = tr_lb + (tr_ub - tr_lb) * sobol
        prob = min(1.0, N_PERTURB_EXPECTED / d)
        mask = torch.rand(n, d, generator=gen, dtype=DTYPE) <= prob
        empty = torch.nonzero(~mask.any(dim=-1)).reshape(-1)
        if empty.numel():
            mask[empty, torch.randint(0, d, (empty.numel(),), generator=gen)] = True
        cand = center.to(DTYPE).expand(n, d).clone()
        cand[mask] = pert[mask]
        return torch.minimum(torch.maximum(cand, tr_lb), tr_ub)

    def select_candidate(self, model: SingleTaskGP, candidates: torch.Tensor) -> torch.Tensor:
        """The proposal among ``candidates`` (n, d) unit cube: :meth:`thompson_sample` (TuRBO's rule)."""
        return self.thompson_sample(model, candidates)

    def thompson_sample(self, model: SingleTaskGP, candidates: torch.Tensor) -> torch.Tensor:
        """Argmax of one joint posterior sample over the candidates.

        The sample is drawn under ``torch.random.fork_rng`` with a seed taken
        from the candidate generator, with an exact Cholesky factorisation.
        The joint posterior covariance of many candidates close to each other
        is numerically singular, so linear_operator routinely adds diagonal
        jitter; its ``NumericalWarning`` is silenced here (only here).

        Args:
            model: GP in eval mode.
            candidates: Tensor of shape ``(n, d)``, unit cube.

        Returns:
            Float64 tensor of shape ``(d,)``: the candidate whose sampled value
            is largest.
        """
        ts_seed = int(torch.randint(0, 2**31 - 1, (1,), generator=self._cand_gen).item())
        with (
            torch.random.fork_rng(devices=[]),
            torch.no_grad(),
            gpytorch.settings.max_cholesky_size(float("inf")),
            warnings.catch_warnings(),
        ):
            warnings.simplefilter("ignore", NumericalWarning)
            torch.manual_seed(ts_seed)
            sample = model.posterior(candidates).rsample(torch.Size([1]))  # (1, n, 1)
        return candidates[int(torch.argmax(sample.reshape(-1)))].clone()
