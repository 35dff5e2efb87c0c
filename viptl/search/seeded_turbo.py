"""Trust-region BO started from given seed points: TuRBO-1 whose restarts begin at seeds.

:class:`SeededTuRBO` is :class:`~viptl.search.turbo.TuRBO` (its
:class:`~viptl.search.turbo.TrustRegionState`, lengthscale-weighted box, perturbation
candidates and Thompson sampling) with three changes, for problems where a ranked list of good
guesses (the imagined candidates of :mod:`viptl.methods.imagined`) is known before the first
trial:

1. Start. The first ``n_warm`` trials are the seeds ``0 .. n_warm - 1`` in order (no Sobol
   design). Their values only seed the trust region's ``best_value`` (not counted as successes
   or failures), and the first trust region is centred on the best of them.
2. Restarts. When the trust region collapses (side below ``length_min``) the next restart is
   centred on the *next-best distinct seed*: seeds already evaluated come first, by observed
   value (best first), then the others by their rank in ``seeds``; a seed is distinct if, in
   the unit cube, it lies farther than ``length_init / 2`` in some coordinate (L-inf) from the
   start and the best point of every finished restart, i.e. outside the box each of them
   started with. A seed already evaluated becomes the restart's first observation at no cost;
   any other is evaluated by the restart's first trial. With no distinct seed left, the restart
   is centred on the best observation so far.
3. One GP. The GP is fitted to *all* observations (TuRBO: only the current restart's), because
   with ~50 trials every evaluation informs the neighbourhood of the next restart; its
   hyper-parameters are kept across restarts. The trust region's centre is the best point of
   the current restart.

Each proposal is chosen among TuRBO's ``n_candidates`` perturbations of the centre inside the
trust region, plus the not yet evaluated seeds that lie inside it, plus ``n_seed_samples``
Gaussian samples around the seeds (std ``seed_scale`` in unit-cube coordinates) projected into
the trust region (pulling the search towards other good guesses): by Thompson sampling (the
argmax of one joint GP posterior sample, TuRBO's rule, ``acquisition="thompson"``) or by the
model's prediction (``acquisition="mean"``, below).

The model (``model``): ``"scalar"`` is TuRBO's GP on the objective value. ``"composite"`` models
the objective's features instead (:class:`~viptl.search.composite.CompositeGP`: the N_s x K
keypoint coordinates of the keypoint objective, the resampled path of the oracle), when the
objective gives its :class:`~viptl.objectives.base.CompositeForm` (``objective_form``) and every
observation was told with its features; a Thompson sample of the features is composed into the
objective (``form.value``) and the trust region is shaped by the composite model's lengthscales.
With the composite model, ``acquisition="mean"`` proposes the maximiser of the composed posterior
mean inside the trust region (projected Adam from the ``MEAN_STARTS`` best candidates): a
model-based trust-region step, which explores only through the region's restarts, and converges
far faster on an L1 composite than sampling does (a sample's optimum is a sharp valley that
random candidates rarely hit).
Without a form (an objective that is not an L1 distance) it falls back to the scalar GP, with a
warning; a scalar GP's ``mean`` proposal is the candidate of largest posterior mean.

All lengths are in unit-cube coordinates (a fraction of each parameter's range): the trust
region's box is ``centre +- length * w / 2`` with ``w`` the GP's ARD lengthscales normalised to
geometric mean 1, clipped to the cube. With the composite model and ``freeze_lengthscale``, a
coordinate whose lengthscale exceeds it has no extent: the step keeps the centre's value there.
Above 1 (unit cube) the kernel still correlates the coordinate's two ends by more than
exp(-1/2): no feature responds to it across its whole range, so a move along it follows noise,
and it is the region's widest side. So a parameter the objective does not see (the rope's
heights under a top-down camera) stays where the warm start put it instead of drifting across the
box. The composite model's lengthscales are fitted to the N_s x K x 2 features of every trial; a
scalar GP's, from tens of values in 21 dimensions, are mostly its prior's, so its region stays
TuRBO's.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch
from botorch.models import SingleTaskGP

from viptl.core.checks import integer, real
from viptl.objectives.base import CompositeForm
from viptl.search.base import validate_points
from viptl.search.bo import DTYPE
from viptl.search.composite import CompositeGP
from viptl.search.turbo import TuRBO

__all__ = ["SeededTuRBO"]

logger = logging.getLogger(__name__)

#: Two points closer than this in every unit-cube coordinate are the same point.
SAME_POINT_TOL = 1e-9
#: How a proposal is chosen: one joint posterior sample's argmax among the candidates (TuRBO), or
#: the model's prediction (composite: the composed mean's maximiser; scalar: the largest mean).
ACQUISITIONS = ("thompson", "mean")
#: Starts (the candidates of best predicted value) of the ``mean`` acquisition's local optimisation.
MEAN_STARTS = 8
#: What the GP models: the objective's value, or its features composed into it.
MODELS = ("scalar", "composite")


class SeededTuRBO(TuRBO):
    """TuRBO-1 with seed points instead of space-filling designs (see the module doc).

    Determinism: as :class:`TuRBO` (candidates and Thompson samples from a generator seeded by
    ``seed``, fits seeded by ``(seed, n_observed)``); the seeds' order and the restart rule are
    deterministic, so equal arguments and observations give identical proposals.

    Attributes:
        seeds: (C, d) seed points, problem units, best guess first.
        n_warm: trials taken from the first seeds.
        restart_seeds: seed index each restart began at (the first restart: the best warm seed),
            ``-1`` for a restart centred on the best observation.

    Args:
        bounds: (2, d) box, row 0 lower, row 1 upper, problem units.
        seed: non-negative integer seed.
        seeds: array-like (C, d) inside the bounds, problem units, best guess first; C >= n_warm.
        n_warm: first trials taken from ``seeds``, 1 <= n_warm <= C.
        length_init: trust-region side at every (re)start, unit cube, > length_min.
        length_min: a restart begins once the side is below this, unit cube, > 0.
        length_max: cap on the side, unit cube, >= length_init.
        success_tolerance: consecutive successes that double the side, >= 1.
        failure_tolerance: consecutive failures that halve the side, >= 1.
        n_candidates: perturbation candidates per Thompson sample, >= 1; None: min(100 d, 5000).
        n_seed_samples: Gaussian samples around the seeds added to the candidates, >= 0.
        seed_scale: their std, unit cube, > 0.
        acquisition: "thompson" (argmax of one joint posterior sample, TuRBO) or "mean" (composite
            model: the composed mean's maximiser in the region; scalar GP: the candidate of largest
            posterior mean).
        refit_every: refit the GP hyper-parameters every this many new observations, >= 1.
        model: "scalar" (a GP on the value) or "composite" (a GP on the objective's features,
            composed into the value through ``objective_form``; see the module doc).
        objective_form: the objective's :class:`CompositeForm` (given by the experiment), or None.
        freeze_lengthscale: with the composite model, a coordinate whose fitted lengthscale (unit
            cube) exceeds this, > 0, gets a trust region of no extent: the proposal keeps the
            centre's value there (see the module doc). None (default): TuRBO's region.

    Raises:
        ValueError: on invalid arguments; the message names the argument and value.
    """

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        seeds: np.ndarray,
        n_warm: int = 10,
        length_init: float = 0.4,
        length_min: float = 0.05,
        length_max: float = 0.8,
        success_tolerance: int = 2,
        failure_tolerance: int = 4,
        n_candidates: int | None = None,
        n_seed_samples: int = 0,
        seed_scale: float = 0.05,
        acquisition: str = "thompson",
        refit_every: int = 1,
        model: str = "scalar",
        objective_form: CompositeForm | None = None,
        freeze_lengthscale: float | None = None,
    ) -> None:
        n_warm = integer("n_warm", n_warm, 1)
        super().__init__(
            bounds=bounds,
            seed=seed,
            n_initial=n_warm,
            length_init=length_init,
            length_min=length_min,
            length_max=length_max,
            success_tolerance=success_tolerance,
            failure_tolerance=integer("failure_tolerance", failure_tolerance, 1),
            n_candidates=n_candidates,
            refit_every=refit_every,
        )
        self.freeze_lengthscale = (
            None if freeze_lengthscale is None else real("freeze_lengthscale", freeze_lengthscale, 0.0, strict=True)
        )
        self.last_frozen: np.ndarray | None = None  # bool (d,): the coordinates the last region froze
        self.seeds = validate_points(seeds, self.bounds, "seeds")
        if n_warm > len(self.seeds):
            raise ValueError(f"n_warm ({n_warm}) cannot exceed the number of seeds ({len(self.seeds)}); lower n_warm.")
        self.n_warm = n_warm
        self.n_seed_samples = integer("n_seed_samples", n_seed_samples, 0)
        self.seed_scale = real("seed_scale", seed_scale, 0.0, strict=True)
        if acquisition not in ACQUISITIONS:
            raise ValueError(f"acquisition must be one of {ACQUISITIONS}; got {acquisition!r}")
        self.acquisition = acquisition
        if model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}; got {model!r}")
        if model == "composite" and objective_form is None:
            logger.warning(
                "model=composite needs an objective that is an L1 distance to a target (keypoint, trajectory); "
                "this objective gives no form, so the GP models its value (model=scalar)"
            )
            model = "scalar"
        self.model_kind = model
        self.objective_form = objective_form
        self._composite_hyper: dict[str, Any] | None = None  # last composite fit's hyper-parameters (warm start)
        self._seeds_unit = torch.as_tensor(self.to_unit(self.seeds), dtype=DTYPE)
        self._seed_obs: dict[int, int] = {}  # seed index -> index of its observation
        self._members: list[int] = []  # observations of the current restart
        self._pending: int | None = None  # seed the current restart evaluates first
        self._start_point: torch.Tensor | None = None  # the current restart's first centre
        self._avoid: list[torch.Tensor] = []  # starts and bests of finished restarts (unit cube)
        self.restart_seeds: list[int] = []

    # ------------------------------------------------------------------ phases
    @property
    def in_initial_phase(self) -> bool:
        """Whether the next ask is a seed (warm trials, or a restart's unevaluated seed)."""
        return self._n_initial_issued < self.n_warm or self._pending is not None or not self._members

    def _initial_ask(self) -> np.ndarray:
        """The next warm seed, else the restart's seed, else (asked before any tell) a Sobol point."""
        if self._n_initial_issued < self.n_warm:
            self._n_initial_issued += 1
            return self.seeds[self._n_initial_issued - 1].copy()
        if self._pending is not None:
            k, self._pending = self._pending, None
            return self.seeds[k].copy()
        return self.from_unit(self._init_engine.draw(1, dtype=DTYPE)[0].numpy())

    def _on_tell(self, x: np.ndarray, y: float) -> None:
        i = self.n_observed - 1
        u = torch.as_tensor(self.to_unit(x), dtype=DTYPE)
        for k in torch.nonzero((self._seeds_unit - u).abs().amax(dim=1) <= SAME_POINT_TOL).reshape(-1).tolist():
            self._seed_obs.setdefault(int(k), i)
        if i < self.n_warm or not self._members:
            self.state.record(y)  # warm trials and a restart's first value only seed best_value
        else:
            self.state.update(y)
        self._members.append(i)

    # ------------------------------------------------------------------ trust region
    def _trust_region_ask(self) -> torch.Tensor:
        if self._start_point is None:  # the restart's first proposal: remember where it started
            self._start_point = self.tr_center()
            if not self.restart_seeds:
                self.restart_seeds.append(self._seed_of(self._best_member()))
        return super()._trust_region_ask()

    def _best_member(self) -> int:
        """Index of the current restart's best observation (the first on ties)."""
        return max(self._members, key=lambda j: (self._Y[j], -j))

    def tr_center(self) -> torch.Tensor:
        """The current restart's best point, float64 (d,) unit cube."""
        return torch.as_tensor(self.to_unit(self._X[self._best_member()]), dtype=DTYPE)

    def make_candidates(self, center: torch.Tensor, tr_lb: torch.Tensor, tr_ub: torch.Tensor) -> torch.Tensor:
        """TuRBO's perturbations, the unevaluated seeds inside the region and samples around the seeds.

        Returns:
            Float64 tensor (n, d) inside ``[tr_lb, tr_ub]``, unit cube, with ``n_candidates +
            n_seed_samples`` rows plus the unevaluated seeds inside the region.
        """
        self._region = (tr_lb, tr_ub)  # the ``mean`` acquisition optimises inside it
        parts = [super().make_candidates(center, tr_lb, tr_ub)]
        fresh = ((self._seeds_unit >= tr_lb) & (self._seeds_unit <= tr_ub)).all(dim=1)
        fresh[list(self._seed_obs)] = False
        parts.append(self._seeds_unit[fresh])
        if self.n_seed_samples > 0:
            idx = torch.arange(self.n_seed_samples) % len(self._seeds_unit)
            noise = torch.randn(self.n_seed_samples, self.dim, generator=self._cand_gen, dtype=DTYPE)
            parts.append(torch.minimum(torch.maximum(self._seeds_unit[idx] + self.seed_scale * noise, tr_lb), tr_ub))
        return torch.cat(parts, dim=0)

    # ------------------------------------------------------------------ model
    def fit_model(self) -> SingleTaskGP | CompositeGP:
        """TuRBO's scalar GP, or (``model="composite"`` with every observation's features) a :class:`CompositeGP`."""
        features = self.F if self.model_kind == "composite" else None
        if features is None:
            return super().fit_model()
        refit = self._composite_hyper is None or self.n_observed - self._n_at_last_fit >= self.refit_every
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self._derive_seed(2, self.n_observed))
            last = self._composite_hyper or {}
            # A refit starts from the last lengthscales (and the default eta and linear weight); a
            # model between refits keeps every last hyper-parameter.
            start = last if not refit else {k: v for k, v in last.items() if k == "init_lengthscale"}
            model = CompositeGP(self.to_unit(self.X), features, fit=refit, **start)
        if refit:
            self.n_fits += 1
            self._composite_hyper = {
                "init_lengthscale": model.lengthscale.clone(),
                "init_eta": model.eta,
                "init_linear": max(model.linear, 1e-4),
            }
            self._n_at_last_fit = self.n_observed
        return model

    def trust_region(
        self, model: SingleTaskGP | CompositeGP, center: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """TuRBO's lengthscale-weighted region (weights over every coordinate), with ``lb = ub = center``
        where the composite model's lengthscale exceeds ``freeze_lengthscale`` (:attr:`last_frozen`)."""
        low, high = super().trust_region(model, center)
        if self.freeze_lengthscale is None or not isinstance(model, CompositeGP):
            self.last_frozen = None
            return low, high
        frozen = self.lengthscales(model) > self.freeze_lengthscale
        self.last_frozen = frozen.numpy().copy()
        center = center.to(DTYPE)
        return torch.where(frozen, center, low), torch.where(frozen, center, high)

    def lengthscales(self, model: SingleTaskGP | CompositeGP) -> torch.Tensor:
        if isinstance(model, CompositeGP):
            return model.lengthscale.clone()
        return super().lengthscales(model)

    def select_candidate(self, model: SingleTaskGP | CompositeGP, candidates: torch.Tensor) -> torch.Tensor:
        """The proposal (d,) unit cube, from ``candidates`` (n, d).

        With a :class:`CompositeGP`: Thompson sampling takes the candidate whose sampled features give
        the largest ``objective_form.value``; ``mean`` maximises the value of the predicted features in
        the region, from the :data:`MEAN_STARTS` candidates predicted best. With a scalar GP: TuRBO's
        Thompson sampling, or the candidate of largest posterior mean.
        """
        if isinstance(model, CompositeGP):
            if self.acquisition == "thompson":
                values = self.objective_form.value(model.sample(candidates, self._cand_gen).numpy())
                return candidates[int(np.argmax(values))].clone()
            values = self.objective_form.value(model.posterior_mean(candidates).numpy())
            starts = candidates[torch.as_tensor(np.argsort(-values)[:MEAN_STARTS].copy())]
            low, high = self._region
            return model.maximise_mean(self.objective_form, starts, low, high)[0]
        if self.acquisition == "thompson":
            return super().select_candidate(model, candidates)
        with torch.no_grad():
            mean = model.posterior(candidates).mean.reshape(-1)
        return candidates[int(torch.argmax(mean))].clone()

    # ------------------------------------------------------------------ restarts
    def _seed_of(self, obs: int) -> int:
        """Index of the seed observed as observation ``obs``, or -1."""
        return next((k for k, j in self._seed_obs.items() if j == obs), -1)

    def restart_order(self) -> list[int]:
        """Seed indices in the order restarts consider them: evaluated ones by value, then the rest by rank."""
        evaluated = sorted(self._seed_obs, key=lambda k: (-self._Y[self._seed_obs[k]], k))
        return evaluated + [k for k in range(len(self.seeds)) if k not in self._seed_obs]

    def _next_seed(self) -> int | None:
        """The next-best distinct seed (see the module doc), or None."""
        if not self._avoid:
            return self.restart_order()[0] if len(self.seeds) else None
        avoid = torch.stack(self._avoid)
        far = torch.cdist(self._seeds_unit, avoid, p=float("inf")).min(dim=1).values > self.state.length_init / 2
        return next((k for k in self.restart_order() if bool(far[k])), None)

    def _restart(self) -> None:
        """Begins a restart at the next-best distinct seed (or the best observation)."""
        finished_best, finished_value, length = self.tr_center(), self._Y[self._best_member()], self.state.length
        self._avoid += [self._start_point if self._start_point is not None else finished_best, finished_best]
        self.state.reset()
        k = self._next_seed()
        self._start_point = None
        self.model = None
        self.last_tr_bounds = None
        self.last_tr_center = None
        if k is None:
            self._members = [int(np.argmax(self._Y))]
            self.state.record(self._Y[self._members[0]])
            where = f"the best observation ({self._Y[self._members[0]]:.6g}): no distinct seed is left"
        elif k in self._seed_obs:
            self._members = [self._seed_obs[k]]
            self.state.record(self._Y[self._members[0]])
            where = f"seed {k}, evaluated before ({self._Y[self._members[0]]:.6g})"
        else:
            self._members = []
            self._pending = k
            where = f"seed {k}, evaluated next"
        self.restart_seeds.append(-1 if k is None else k)
        logger.info(
            "trust region restart %d after %d observations (side %.4g < length_min %.4g; best of the finished restart "
            "%.6g, global best %.6g): centred on %s",
            self.state.n_restarts,
            self.n_observed,
            length,
            self.state.length_min,
            finished_value,
            self.best[1],
            where,
        )

    def describe(self) -> dict[str, Any]:
        """The trust region's state, for the run's summary."""
        frozen = (
            {}
            if self.last_frozen is None
            else {"frozen_coordinates": [int(i) for i in np.flatnonzero(self.last_frozen)]}
        )
        return {
            **super().describe(),
            "restart_seeds": list(self.restart_seeds),
            "model": self.model_kind,
            "acquisition": self.acquisition,
            **frozen,
        }
