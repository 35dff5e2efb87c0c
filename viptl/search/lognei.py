"""Bayesian optimisation as BoTorch sets it up by default: SingleTaskGP and qLogNoisyExpectedImprovement.

What a BoTorch user writes today (BoTorch >= 0.12; the "getting started" loop), over a box:

* the model: ``SingleTaskGP(X, Y, input_transform=Normalize(d, bounds), outcome_transform=Standardize(1))``
  with every other argument at its default: an ARD RBF kernel whose lengthscales carry the
  dimension-scaled prior ``LogNormal(sqrt(2) + log(d) / 2, sqrt(3))`` (Hvarfner et al. 2024,
  ``get_covar_module_with_dim_scaled_prior``), no outputscale, a Gaussian likelihood with the
  noise prior ``LogNormal(-4, 1)`` (``get_gaussian_likelihood_with_lognormal_prior``) and a
  constant mean. ``Normalize`` maps the box to the unit cube, ``Standardize`` the values to zero
  mean and unit variance, as those priors assume;
* the fit: ``fit_gpytorch_mll`` on the exact marginal likelihood, from the default hyper-parameters
  at every ask (:func:`viptl.search.bo.fit_hyperparameters`, which makes it deterministic);
* the acquisition: ``qLogNoisyExpectedImprovement`` (Ament et al. 2023) with the observed points as
  ``X_baseline`` (pruned to those that may be best, BoTorch's default) and ``mc_samples``
  quasi-Monte-Carlo samples (BoTorch's default sampler size, 512), q = 1;
* its optimisation: ``optimize_acqf`` with ``num_restarts`` L-BFGS-B starts chosen by BoTorch's
  heuristic among ``raw_samples`` scrambled Sobol points in the box (``gen_batch_initial_conditions``:
  sampled with probability increasing in their acquisition value), to which ``start_points`` that were
  not evaluated yet are added (a warm start's candidates: where the acquisition is looked at first).

Unlike :class:`~viptl.search.bo.BayesianOptimizer` (GP-UCB with ``beta`` = 0.1 over a discrete
pool, the paper's search) nothing here is tuned to the problem: it is the reference a BO
practitioner would compare against.

Ask sequence: the first ``n_initial`` asks return ``initial_points`` in order, then scrambled Sobol
points (seeded); later asks, once something was told, maximise qLogNEI. The objective is
maximised (as by every :class:`~viptl.search.base.Optimizer`, and by BoTorch).

Determinism: the Sobol design, the fit (retries included), the QMC sampler, the baseline pruning
and the restart selection all draw from seeds derived from ``(seed, n_observed)``, inside
``torch.random.fork_rng``: equal arguments and observations give identical proposals, and the
global torch RNG is left untouched.
"""

from __future__ import annotations

import logging
from typing import Any

import numpy as np
import torch
from botorch.acquisition.logei import qLogNoisyExpectedImprovement
from botorch.models import SingleTaskGP
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from botorch.optim import optimize_acqf
from botorch.sampling import SobolQMCNormalSampler
from botorch.utils.sampling import draw_sobol_samples

from viptl.core.checks import integer, optional_integer
from viptl.search.base import Optimizer, validate_points
from viptl.search.bo import DTYPE, fit_hyperparameters

__all__ = ["LogNEI"]

logger = logging.getLogger(__name__)

#: Two points closer than this in every unit-cube coordinate are the same point.
SAME_POINT_TOL = 1e-9


class LogNEI(Optimizer):
    """BoTorch's default GP and qLogNEI over a box (see the module doc).

    Attributes:
        model: the GP of the last model-based ask (None before).
        acquisition: its qLogNEI (None before).
        last_acq_value: log of the qNEI value of the last proposal (None before).
        n_fits: hyper-parameter fits attempted; n_fit_failures: those that raised (the GP then kept
            its default hyper-parameters for that ask).

    Args:
        bounds: (2, d) box, row 0 lower, row 1 upper, problem units.
        seed: non-negative integer seed.
        n_initial: asks from the initial design (``initial_points``, then Sobol points) before the GP, >= 1.
        initial_points: (m, d) problem units inside the bounds, m <= ``n_initial``, asked first in order.
        start_points: (c, d) problem units inside the bounds, added to the raw samples among which the
            acquisition's restarts are chosen while they are not evaluated; None: Sobol points only.
        num_restarts: L-BFGS-B starts of the acquisition's optimisation, >= 1.
        raw_samples: Sobol points the starts are chosen among, >= ``num_restarts``.
        mc_samples: quasi-Monte-Carlo samples of the qLogNEI estimate, >= 1.
        fit_maxiter: cap on the L-BFGS-B iterations of the GP fit, >= 1; None: to convergence.

    Raises:
        ValueError: on invalid arguments; the message names the argument and value.
    """

    def __init__(
        self,
        bounds: np.ndarray,
        seed: int,
        n_initial: int = 10,
        initial_points: np.ndarray | None = None,
        start_points: np.ndarray | None = None,
        num_restarts: int = 10,
        raw_samples: int = 512,
        mc_samples: int = 512,
        fit_maxiter: int | None = None,
    ) -> None:
        super().__init__(bounds=bounds, seed=seed)
        self.n_initial = integer("n_initial", n_initial, 1)
        self.num_restarts = integer("num_restarts", num_restarts, 1)
        self.raw_samples = integer("raw_samples", raw_samples, self.num_restarts)
        self.mc_samples = integer("mc_samples", mc_samples, 1)
        self.fit_maxiter = optional_integer("fit_maxiter", fit_maxiter, 1)
        self.initial_points = None
        if initial_points is not None:
            self.initial_points = validate_points(initial_points, self.bounds, "initial_points")
            if len(self.initial_points) > self.n_initial:
                raise ValueError(
                    f"initial_points has {len(self.initial_points)} rows but n_initial={self.n_initial}; "
                    "raise n_initial or pass fewer initial points"
                )
        self.start_points = None if start_points is None else validate_points(start_points, self.bounds, "start_points")
        self._bounds_t = torch.tensor(self.bounds, dtype=DTYPE)
        self._design = torch.quasirandom.SobolEngine(self.dim, scramble=True, seed=self._derive_seed(0))
        self._n_initial_issued = 0
        self._hyper_state: dict[str, torch.Tensor] | None = None  # the last fit's hyper-parameters
        self.model: SingleTaskGP | None = None
        self.acquisition: qLogNoisyExpectedImprovement | None = None
        self.last_acq_value: float | None = None
        self.n_fits = 0
        self.n_fit_failures = 0

    def _derive_seed(self, *keys: int) -> int:
        """A 31-bit seed derived from ``(seed, *keys)``."""
        return int(np.random.SeedSequence([self.seed, *keys]).generate_state(1)[0] >> 1)

    # ------------------------------------------------------------------ ask
    def ask(self) -> np.ndarray:
        """The next initial-design point, else the maximiser of qLogNEI found by ``optimize_acqf``.

        Returns:
            (d,) inside the bounds, problem units.
        """
        if self._n_initial_issued < self.n_initial or self.n_observed == 0:
            return self._initial_ask()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self._derive_seed(1, self.n_observed))
            model = self.fit_model()
            acq = qLogNoisyExpectedImprovement(
                model,
                X_baseline=torch.as_tensor(self.X, dtype=DTYPE),
                sampler=SobolQMCNormalSampler(
                    sample_shape=torch.Size([self.mc_samples]), seed=self._derive_seed(2, self.n_observed)
                ),
            )
            starts = self.unevaluated_starts()
            generator = None
            if len(starts):

                def generator(n: int, q: int, seed: int | None) -> torch.Tensor:
                    sobol = draw_sobol_samples(bounds=self._bounds_t, n=n, q=q, seed=seed)
                    return torch.cat([sobol, starts.unsqueeze(1).expand(-1, q, -1)], dim=0)

            cand, value = optimize_acqf(
                acq,
                bounds=self._bounds_t,
                q=1,
                num_restarts=self.num_restarts,
                raw_samples=self.raw_samples,
                options={"seed": self._derive_seed(3, self.n_observed)},
                **({} if generator is None else {"generator": generator}),
            )
        self.model = model
        self.acquisition = acq
        self.last_acq_value = float(value.reshape(-1)[0])
        return cand.detach().reshape(-1).numpy()

    def _initial_ask(self) -> np.ndarray:
        i = self._n_initial_issued
        self._n_initial_issued += 1
        if self.initial_points is not None and i < len(self.initial_points):
            return self.initial_points[i].copy()
        return self.from_unit(self._design.draw(1, dtype=DTYPE)[0].numpy())

    def unevaluated_starts(self) -> torch.Tensor:
        """(c', d) problem units: the ``start_points`` not evaluated yet (within 1e-9 of the range per coordinate)."""
        if self.start_points is None:
            return torch.empty(0, self.dim, dtype=DTYPE)
        starts = torch.as_tensor(self.to_unit(self.start_points), dtype=DTYPE)
        if self.n_observed:
            seen = torch.as_tensor(self.to_unit(self.X), dtype=DTYPE)
            starts = starts[(torch.cdist(starts, seen, p=float("inf")) > SAME_POINT_TOL).all(dim=1)]
        return torch.as_tensor(self.from_unit(starts.numpy()), dtype=DTYPE)

    # ------------------------------------------------------------------ model
    def fit_model(self) -> SingleTaskGP:
        """BoTorch's default ``SingleTaskGP`` on every observation (problem units, normalised by the box;
        values standardised), its hyper-parameters fitted from their defaults.

        Returns:
            The GP in eval mode, float64.
        """
        model = SingleTaskGP(
            torch.as_tensor(self.X, dtype=DTYPE),
            torch.as_tensor(self.Y, dtype=DTYPE).unsqueeze(-1),
            input_transform=Normalize(d=self.dim, bounds=self._bounds_t),
            outcome_transform=Standardize(m=1),
        )
        self.n_fits += 1
        fitted = fit_hyperparameters(
            model,
            self.seed,
            self.n_observed,
            self._hyper_state,
            f"n={self.n_observed} observations",
            maxiter=self.fit_maxiter,
        )
        if fitted is None:
            self.n_fit_failures += 1
        else:
            self._hyper_state = fitted
        model.eval()
        return model

    def describe(self) -> dict[str, Any]:
        """The model's state, for the run's summary: fits, failures, the last proposal's log qNEI and the
        fitted lengthscales' geometric mean (unit cube)."""
        out: dict[str, Any] = {"fits": self.n_fits, "fit_failures": self.n_fit_failures}
        if self.model is not None:
            lengthscale = self.model.covar_module.lengthscale.detach().reshape(-1)
            out["last_log_nei"] = self.last_acq_value
            out["lengthscale_geomean"] = float(lengthscale.log().mean().exp())
        return out
