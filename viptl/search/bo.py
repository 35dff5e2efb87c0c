"""Gaussian-process Bayesian optimisation with UCB over a discrete candidate pool.

The optimizer works internally in the unit cube ``[0, 1]^d``: observations are
mapped there from the problem's box before the GP sees them, and proposals are
mapped back. With only ~50 trials in 21-35 dimensions, the acquisition function
is not optimised by gradient ascent; it is maximised over a finite candidate
pool (:meth:`BayesianOptimizer.candidate_pool`) made of space-filling points,
Gaussian perturbations of the best observations and, optionally, perturbations
of user-supplied anchor points. Subclasses can extend the pool (e.g. with
points derived from imagined trajectories) by overriding ``candidate_pool`` and
concatenating to ``super().candidate_pool()``.

UCB convention:
    The paper writes the acquisition as ``mean(x) + beta * std(x)``. BoTorch's
    :class:`~botorch.acquisition.analytic.UpperConfidenceBound` computes
    ``mean(x) + sqrt(beta_botorch) * std(x)``. This module takes ``beta`` in the
    paper's convention and passes ``beta_botorch = beta ** 2`` to BoTorch, so
    ``beta=0.1`` means exactly ``mean + 0.1 * std``. Mean and std are those of
    the GP posterior of the latent function, in the units of the observations
    (``Standardize`` is undone by the model's posterior).
"""

from __future__ import annotations

import logging
from math import log, sqrt

import numpy as np
import torch
from botorch.acquisition.analytic import UpperConfidenceBound
from botorch.exceptions.errors import ModelFittingError
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.outcome import Standardize
from botorch.optim import optimize_acqf_discrete
from gpytorch.constraints import GreaterThan
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.mlls import ExactMarginalLogLikelihood
from gpytorch.priors import LogNormalPrior

from viptl.core.checks import integer, optional_integer, real
from viptl.search.base import Optimizer, validate_points
from viptl.search.marginal_likelihood import ExactMarginalLikelihoodClosure, supports

__all__ = ["BayesianOptimizer", "fit_hyperparameters", "make_covar_module", "make_gp"]

logger = logging.getLogger(__name__)

DTYPE = torch.float64
#: Lower bound on RBF lengthscales in unit-cube coordinates (BoTorch's default).
MIN_LENGTHSCALE = 2.5e-2


def make_covar_module(dim: int) -> ScaleKernel:
    """Builds the GP kernel: a scaled ARD RBF kernel with a dimension-scaled prior.

    The lengthscale prior is the one BoTorch uses for its default RBF kernel
    (``botorch.models.utils.gpytorch_modules.get_covar_module_with_dim_scaled_prior``,
    after Hvarfner et al. 2024, "Vanilla BO performs great in high dimensions"):
    ``LogNormal(loc=sqrt(2) + 0.5 * log(dim), scale=sqrt(3))`` on every
    lengthscale, so the typical lengthscale grows like ``sqrt(dim)``. As in
    BoTorch, lengthscales are constrained to be ``>= 0.025`` and initialised at
    the prior's mode ``exp(loc - scale**2) ~= 0.205 * sqrt(dim)``. Unlike
    BoTorch's default, the RBF kernel is wrapped in a ``ScaleKernel`` (learned
    output scale, no prior).

    Args:
        dim: Input dimension ``d`` (inputs are expected in ``[0, 1]^d``).

    Returns:
        ``ScaleKernel(RBFKernel(ard_num_dims=dim, ...))`` in float32 (the
        model casts it to float64).
    """
    prior = LogNormalPrior(loc=sqrt(2.0) + 0.5 * log(dim), scale=sqrt(3.0))
    base = RBFKernel(
        ard_num_dims=dim,
        lengthscale_prior=prior,
        lengthscale_constraint=GreaterThan(MIN_LENGTHSCALE, transform=None, initial_value=prior.mode),
    )
    return ScaleKernel(base)


def make_gp(train_X: torch.Tensor, train_Y: torch.Tensor) -> SingleTaskGP:
    """The GP of viptl's model-based optimizers: ``make_covar_module`` kernel, standardised outputs.

    Args:
        train_X: (n, d) float64 unit-cube inputs.
        train_Y: (n, 1) float64 observations.
    """
    return SingleTaskGP(
        train_X, train_Y, covar_module=make_covar_module(train_X.shape[-1]), outcome_transform=Standardize(m=1)
    )


def fit_hyperparameters(
    model: SingleTaskGP,
    seed: int,
    n_observed: int,
    warm_state: dict[str, torch.Tensor] | None,
    what: str,
    maxiter: int | None = None,
) -> dict[str, torch.Tensor] | None:
    """Maximises the exact marginal likelihood of ``model`` in place, deterministically.

    The fit is BoTorch's (``fit_gpytorch_mll``: L-BFGS-B, its retries and warnings); for the models
    :func:`make_gp` and BoTorch's default GP build, its loss and gradient come from
    :class:`~viptl.search.marginal_likelihood.ExactMarginalLikelihoodClosure` (the same values in
    closed form, several times faster than through autograd), for any other model from BoTorch's
    own closure. It starts from ``warm_state`` (the last fit's hyper-parameters; the optimum moves little
    with one new point, so L-BFGS needs fewer iterations) and runs under
    ``torch.random.fork_rng`` seeded from ``(seed, n_observed)``, because BoTorch's retries
    resample hyper-parameters from the global torch RNG. If fitting raises
    (``ModelFittingError``, or a ``RuntimeError``/``ValueError`` such as ``NotPSDError``), a
    warning naming ``what`` was fitted is logged and the model keeps its starting values.
    ``maxiter`` caps the L-BFGS-B iterations (None: until scipy's convergence test).

    Returns:
        The fitted hyper-parameters (outcome transform excluded), for the next warm start; None
        if the fit failed.
    """
    if warm_state is not None:
        model.load_state_dict(warm_state, strict=False)
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    closure = ExactMarginalLikelihoodClosure(mll) if supports(mll) else None
    options = {} if maxiter is None else {"optimizer_kwargs": {"options": {"maxiter": maxiter}}}
    fit_seed = int(np.random.SeedSequence([seed, n_observed]).generate_state(1)[0])
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(fit_seed)
        try:
            fit_gpytorch_mll(mll, closure=closure, **options)
        except (ModelFittingError, RuntimeError, ValueError) as err:
            logger.warning(
                "GP hyper-parameter fit failed with %s (%s: %s); continuing with unfitted hyper-parameters",
                what,
                type(err).__name__,
                err,
            )
            return None
    return {k: v.detach().clone() for k, v in model.state_dict().items() if not k.startswith("outcome_transform.")}


class BayesianOptimizer(Optimizer):
    """GP-UCB Bayesian optimisation over a box, maximised on a candidate pool.

    Ask sequence:
        1. The first ``n_initial`` asks return the rows of ``initial_points`` in
           order, then uniform random points (seeded). Asking also stays in this
           phase while nothing has been told yet.
        2. Every later ask fits a GP to all observations (refitting the
           hyper-parameters every ``refit_every`` new observations), builds
           :meth:`candidate_pool` and returns the pool point with the highest
           UCB value ``mean + beta * std`` (paper convention, see module doc).

    Determinism: all randomness comes from generators derived from ``seed``
    (numpy for the initial design, a ``torch.Generator`` for the pool), and GP
    fitting runs under ``torch.random.fork_rng`` with a seed derived from
    ``(seed, n_observed)`` (BoTorch's fit retries resample hyper-parameters
    from the global torch RNG). Two optimizers with equal arguments told the
    same observations therefore propose identical sequences, and the global
    torch RNG state is left untouched.

    Attributes:
        model: The GP used by the most recent BO ask (``None`` before).
        acquisition: The UCB acquisition of the most recent BO ask.
        last_acq_value: UCB value of the last BO proposal (observation units).
        n_fits: Number of hyper-parameter fits attempted.
        n_fit_failures: Number of fits that raised and were skipped.
        initial_points: Validated initial design, shape ``(m, d)`` problem
            units, or ``None``.
        anchors: Validated anchors, shape ``(a, d)`` problem units, or ``None``.

    Args:
        bounds: Array-like of shape ``(2, d)`` (row 0 lower, row 1 upper) in
            problem units.
        seed: Non-negative integer seed.
        n_initial: Number of initial-design asks before BO starts, ``>= 1``.
        beta: Exploration weight in the paper's convention
            (``UCB = mean + beta * std``), ``>= 0``. BoTorch receives
            ``beta ** 2``.
        n_pool_random: Number of space-filling (scrambled Sobol) pool points
            per ask, ``>= 0``.
        n_pool_local: Number of Gaussian perturbations around the incumbents
            per ask, and again around the anchors if any, ``>= 0``.
        local_scale: Standard deviation of the perturbations, in unit-cube
            coordinates (a fraction of each coordinate's range), ``> 0``.
            Perturbed points are clipped to the cube.
        local_top_k: Number of best observations perturbed, ``>= 1``
            (perturbations are spread evenly over them).
        anchors: Optional array-like ``(a, d)`` in problem units inside the
            bounds (e.g. demonstration waypoints). The anchors themselves and
            ``n_pool_local`` perturbations around them join every pool.
        initial_points: Optional array-like ``(m, d)`` in problem units inside
            the bounds, with ``m <= n_initial``; returned verbatim by the first
            ``m`` asks.
        refit_every: Refit GP hyper-parameters once at least this many new
            observations arrived since the last successful fit, ``>= 1``;
            in between, the last fitted hyper-parameters are reused.
        fit_maxiter: Cap on the L-BFGS-B iterations of each hyper-parameter
            fit, ``>= 1``; ``None`` (default) fits until scipy's convergence
            test. The fit takes most of an ask's time: a cap makes asks faster
            (``benchmarks/bo_proposal.py``), with looser fits and therefore
            other proposals.

    Raises:
        ValueError: On invalid arguments (see above).
    """

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        n_initial: int = 10,
        beta: float = 0.1,
        n_pool_random: int = 2048,
        n_pool_local: int = 2048,
        local_scale: float = 0.1,
        local_top_k: int = 5,
        anchors: np.ndarray | None = None,
        initial_points: np.ndarray | None = None,
        refit_every: int = 1,
        fit_maxiter: int | None = None,
    ) -> None:
        super().__init__(bounds=bounds, seed=seed)
        self.n_initial = integer("n_initial", n_initial, 1)
        self.fit_maxiter = optional_integer("fit_maxiter", fit_maxiter, 1)
        self.beta = real("beta", beta, 0.0, strict=False)
        self.n_pool_random = integer("n_pool_random", n_pool_random, 0)
        self.n_pool_local = integer("n_pool_local", n_pool_local, 0)
        self.local_scale = real("local_scale", local_scale, 0.0, strict=True)
        self.local_top_k = integer("local_top_k", local_top_k, 1)
        self.refit_every = integer("refit_every", refit_every, 1)
        if self.n_pool_random + self.n_pool_local < 1:
            raise ValueError(
                "n_pool_random + n_pool_local must be >= 1 so that the candidate pool is never empty; "
                f"got n_pool_random={n_pool_random!r}, n_pool_local={n_pool_local!r}"
            )
        self.initial_points: np.ndarray | None = None
        if initial_points is not None:
            self.initial_points = validate_points(initial_points, self.bounds, "initial_points")
            if self.initial_points.shape[0] > self.n_initial:
                raise ValueError(
                    f"initial_points has {self.initial_points.shape[0]} rows but n_initial={self.n_initial}; "
                    "raise n_initial or pass fewer initial points"
                )
        self.anchors: np.ndarray | None = None
        if anchors is not None:
            self.anchors = validate_points(anchors, self.bounds, "anchors")

        seeds = np.random.SeedSequence(self.seed).spawn(2)
        self._init_rng = np.random.default_rng(seeds[0])
        self._pool_gen = torch.Generator(device="cpu")
        self._pool_gen.manual_seed(int(seeds[1].generate_state(1, dtype=np.uint64)[0] >> np.uint64(1)))

        self._n_initial_issued = 0
        self._hyper_state: dict[str, torch.Tensor] | None = None
        self._n_at_last_fit = 0
        self.model: SingleTaskGP | None = None
        self.acquisition: UpperConfidenceBound | None = None
        self.last_acq_value: float | None = None
        self.n_fits = 0
        self.n_fit_failures = 0

    # ------------------------------------------------------------------ ask
    @property
    def in_initial_phase(self) -> bool:
        """Whether the next ask comes from the initial design."""
        return self._n_initial_issued < self.n_initial or self.n_observed == 0

    def ask(self) -> np.ndarray:
        """Proposes the next point.

        Returns:
            Array of shape ``(d,)`` inside the bounds, in problem units.
        """
        if self.in_initial_phase:
            return self._initial_ask()
        model = self.fit_model()
        acq = self.acquisition_function(model)
        pool = self.unobserved(self.candidate_pool())
        with torch.no_grad():
            cand, value = optimize_acqf_discrete(acq, q=1, choices=pool)
        self.model = model
        self.acquisition = acq
        self.last_acq_value = float(value.reshape(-1)[0])
        return self.from_unit(cand.reshape(-1).numpy())

    def _initial_ask(self) -> np.ndarray:
        """Next initial-design point, shape ``(d,)`` in problem units."""
        i = self._n_initial_issued
        self._n_initial_issued += 1
        if self.initial_points is not None and i < self.initial_points.shape[0]:
            return self.initial_points[i].copy()
        return self.from_unit(self._init_rng.random(self.dim))

    # ------------------------------------------------------------------ model
    def train_data(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Observations in the GP's coordinates.

        Returns:
            ``(train_X, train_Y)``: float64 tensors of shapes ``(n, d)`` (unit
            cube) and ``(n, 1)`` (observation units).
        """
        train_X = torch.as_tensor(self.to_unit(self.X), dtype=DTYPE)
        train_Y = torch.as_tensor(self.Y, dtype=DTYPE).unsqueeze(-1)
        return train_X, train_Y

    def fit_model(self) -> SingleTaskGP:
        """Builds the GP on all observations and fits its hyper-parameters.

        Hyper-parameters are refitted by maximising the exact marginal
        likelihood (``fit_gpytorch_mll``, started from the last fit's values)
        when no fit exists yet or at least
        ``refit_every`` observations arrived since the last successful fit;
        otherwise the last fitted hyper-parameters are loaded. If fitting
        raises (``ModelFittingError``, or a ``RuntimeError``/``ValueError`` such
        as ``NotPSDError`` from the linear algebra), a warning is logged and the
        model keeps its initial (unfitted) hyper-parameters; the next ask
        retries.

        Returns:
            A ``SingleTaskGP`` in eval mode, float64, on unit-cube inputs, with
            a ``Standardize(m=1)`` outcome transform.

        Raises:
            RuntimeError: If nothing has been observed yet.
        """
        if self.n_observed == 0:
            raise RuntimeError("BayesianOptimizer.fit_model: no observation has been told yet")
        model = make_gp(*self.train_data())
        needs_fit = self._hyper_state is None or self.n_observed - self._n_at_last_fit >= self.refit_every
        if needs_fit:
            self.n_fits += 1
            state = fit_hyperparameters(
                model,
                self.seed,
                self.n_observed,
                self._hyper_state,
                f"n={self.n_observed} observations",
                maxiter=self.fit_maxiter,
            )
            if state is None:
                self.n_fit_failures += 1
            else:
                self._hyper_state = state
                self._n_at_last_fit = self.n_observed
        else:
            assert self._hyper_state is not None
            model.load_state_dict(self._hyper_state, strict=False)
        model.eval()
        return model

    def acquisition_function(self, model: SingleTaskGP) -> UpperConfidenceBound:
        """UCB acquisition in the paper's convention.

        Args:
            model: A fitted single-output GP.

        Returns:
            BoTorch ``UpperConfidenceBound`` with ``beta = self.beta ** 2``,
            i.e. evaluating ``mean(x) + self.beta * std(x)`` on inputs of
            shape ``(b, 1, d)`` (unit cube), returning shape ``(b,)``.
        """
        return UpperConfidenceBound(model, beta=self.beta**2)

    # ------------------------------------------------------------------ pool
    def candidate_pool(self) -> torch.Tensor:
        """Builds the finite set of candidates the acquisition is maximised over.

        The pool is the concatenation of

        * ``n_pool_random`` scrambled-Sobol points in the unit cube,
        * ``n_pool_local`` Gaussian perturbations (std ``local_scale``, clipped
          to the cube) spread evenly over the ``local_top_k`` best observations
          (skipped while nothing is observed),
        * if ``anchors`` were given: the anchors themselves and
          ``n_pool_local`` perturbations spread over them.

        This is the extension point for warm starts: override it and
        concatenate extra unit-cube points to ``super().candidate_pool()``.
        Each call advances the pool's random stream.

        Returns:
            Float64 tensor of shape ``(n, d)`` in unit-cube coordinates, with
            ``n = n_pool_random + n_pool_local [+ a + n_pool_local]``.
        """
        parts: list[torch.Tensor] = []
        if self.n_pool_random > 0:
            sobol_seed = int(torch.randint(0, 2**31 - 1, (1,), generator=self._pool_gen).item())
            engine = torch.quasirandom.SobolEngine(self.dim, scramble=True, seed=sobol_seed)
            parts.append(engine.draw(self.n_pool_random, dtype=DTYPE))
        if self.n_pool_local > 0 and self.n_observed > 0:
            parts.append(self.perturb(self.incumbents_unit(), self.n_pool_local))
        if self.anchors is not None:
            anchors_unit = torch.as_tensor(self.to_unit(self.anchors), dtype=DTYPE)
            parts.append(anchors_unit)
            if self.n_pool_local > 0:
                parts.append(self.perturb(anchors_unit, self.n_pool_local))
        return torch.cat(parts, dim=0).clamp(0.0, 1.0)

    def unobserved(self, pool: torch.Tensor, tol: float = 1e-9) -> torch.Tensor:
        """Drops pool points already evaluated (within ``tol`` per unit-cube coordinate).

        A deterministic simulator returns the same value for the same point, so proposing an
        observed point again (an exact anchor or imagined candidate that already ran) wastes a
        trial. If every pool point was observed the pool is returned unchanged.

        Args:
            pool: (n, d) unit-cube candidates.

        Returns:
            (m, d) with m <= n.
        """
        if self.n_observed == 0:
            return pool
        seen = torch.as_tensor(self.to_unit(self.X), dtype=DTYPE)
        repeated = (torch.cdist(pool, seen, p=float("inf")) <= tol).any(dim=1)
        return pool if bool(repeated.all()) else pool[~repeated]

    def incumbents_unit(self) -> torch.Tensor:
        """The ``local_top_k`` best observations, best first.

        Returns:
            Float64 tensor of shape ``(min(local_top_k, n), d)`` in unit-cube
            coordinates (ties keep observation order).
        """
        order = np.argsort(-self.Y, kind="stable")[: self.local_top_k]
        return torch.as_tensor(self.to_unit(self.X[order]), dtype=DTYPE)

    def perturb(self, centres: torch.Tensor, n: int) -> torch.Tensor:
        """Gaussian perturbations spread round-robin over centres.

        Args:
            centres: Tensor of shape ``(k, d)``, unit-cube coordinates, ``k >= 1``.
            n: Number of perturbed points.

        Returns:
            Float64 tensor of shape ``(n, d)``: row ``i`` is
            ``centres[i % k] + local_scale * N(0, I)``, clipped to ``[0, 1]``.
        """
        idx = torch.arange(n) % centres.shape[0]
        noise = torch.randn(n, self.dim, generator=self._pool_gen, dtype=DTYPE)
        return (centres.to(DTYPE)[idx] + self.local_scale * noise).clamp(0.0, 1.0)
