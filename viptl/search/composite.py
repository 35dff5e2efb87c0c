"""A GP over an objective's feature vector, composed into the objective (composite BO).

The method's objectives are an L1 distance between what an execution produced and a target:
the keypoint objective compares N_s x K keypoint coordinates with the demo's, the oracle
compares the end-effector path with tau_E. Both have the form

    value(x) = offset - weight * sum_i | z_i(x) - t_i |,      z(x) in R^m

(:class:`viptl.objectives.base.CompositeForm`). A scalar GP on ``value`` sees one number per
trial and a kink wherever a coordinate crosses its target; the features ``z`` are smooth in the
waypoints (the rDMP is linear in them, the camera smooth in the motion) and carry m numbers per
trial. :class:`CompositeGP` models the m features with independent GPs that share one RBF-ARD
kernel (lengthscales and noise-to-signal ratio), each with its own mean and amplitude, and the
optimiser composes samples of ``z`` into ``value`` (Astudillo & Frazier 2019, "Bayesian
optimization of composite functions"). Sharing the kernel makes the m posteriors cost one:
one Cholesky factor of the n x n Gram matrix and, for Thompson sampling, one of the candidates'
c x c posterior covariance.

Hyper-parameters maximise the joint marginal likelihood of all features with each feature's
amplitude profiled out,

    -log p = (n / 2) * sum_j log(q_j) + (m / 2) * log|K~| + const,   q_j = z~_j' K~^-1 z~_j,

with ``K~ = k(X, X) + eta I`` (k: RBF-ARD plus a weighted linear kernel, unit amplitude; z~_j
the standardised feature j), plus the log
of BoTorch's dimension-scaled lengthscale prior (``LogNormal(sqrt 2 + log(d) / 2, sqrt 3)``, as
:func:`viptl.search.bo.make_covar_module`) on each lengthscale. Features that are constant
over the observations (std below 1e-9 of the largest) are predicted by their mean.

Shapes: inputs (n, d) in the unit cube; features (n, m); candidates (c, d).
"""

from __future__ import annotations

import math

import numpy as np
import torch

__all__ = ["CompositeGP"]

DTYPE = torch.float64
#: Smallest and largest noise-to-signal ratio eta (the simulator is deterministic; eta stays
#: above 1e-6 so the Gram matrix factorises, below 1 so the model is not all noise).
ETA_BOUNDS = (1e-6, 1.0)
#: The linear part's weight relative to the RBF part is kept in this range (when it is modelled).
LINEAR_BOUNDS = (1e-4, 1e4)
#: Lengthscales are kept in [1e-3, 1e3] (unit cube).
LENGTHSCALE_BOUNDS = (1e-3, 1e3)
#: A feature whose std over the observations is below this fraction of the largest is constant.
CONSTANT_FEATURE_TOL = 1e-9
#: Diagonal jitter (relative to the unit prior variance) added to the candidates' posterior covariance.
SAMPLE_JITTER = 1e-8


def _rbf(a: torch.Tensor, b: torch.Tensor, lengthscale: torch.Tensor) -> torch.Tensor:
    """exp(-|a - b|^2 / 2) with coordinates divided by ``lengthscale``: (n_a, n_b)."""
    return torch.exp(-0.5 * torch.cdist(a / lengthscale, b / lengthscale).square())


def _kernel(a: torch.Tensor, b: torch.Tensor, lengthscale: torch.Tensor, linear: torch.Tensor | float) -> torch.Tensor:
    """The shared kernel (n_a, n_b): RBF-ARD plus ``linear`` times the dot product about the cube's centre.

    Both parts divide the coordinates by the same ARD lengthscales, so an input the features do
    not depend on (a long lengthscale) is ignored by both; the dot product is averaged over the d
    coordinates.
    """
    out = _rbf(a, b, lengthscale)
    if isinstance(linear, torch.Tensor) or linear > 0:
        out = out + linear * (((a - 0.5) / lengthscale) @ ((b - 0.5) / lengthscale).T) / a.shape[1]
    return out


class CompositeGP:
    """Independent GPs on m features with one shared RBF-ARD kernel (see the module doc).

    Args:
        train_x: (n, d) inputs in the unit cube, n >= 1.
        train_z: (n, m) features.
        init_lengthscale: (d,) starting lengthscales of the fit (unit cube); None starts at the
            prior's mode, ``exp(sqrt 2 + log(d) / 2 - 3)``, about 0.205 sqrt(d).
        init_eta: starting noise-to-signal ratio.
        fit: maximise the marginal likelihood (False keeps the starting hyper-parameters).
        max_iter: L-BFGS iterations of the fit.
        linear: add a linear part to the kernel (``linear * sum_k (x_k - 1/2)(x'_k - 1/2) / (d l_k^2)``),
            so a feature that is (nearly) linear in the inputs, as an rDMP's path is in its
            waypoints, is extrapolated as one instead of reverting to its mean.
        init_linear: its starting weight.

    Attributes:
        lengthscale: (d,) fitted lengthscales, unit cube (what the trust region is shaped by).
        eta: fitted noise-to-signal ratio.
        linear: fitted weight of the kernel's linear part (0 without one).
    """

    def __init__(
        self,
        train_x: np.ndarray | torch.Tensor,
        train_z: np.ndarray | torch.Tensor,
        init_lengthscale: np.ndarray | torch.Tensor | None = None,
        init_eta: float = 1e-3,
        fit: bool = True,
        max_iter: int = 60,
        linear: bool = True,
        init_linear: float = 1.0,
    ) -> None:
        self.x = torch.as_tensor(np.asarray(train_x, dtype=float), dtype=DTYPE)
        z = torch.as_tensor(np.asarray(train_z, dtype=float), dtype=DTYPE)
        if self.x.ndim != 2 or z.ndim != 2 or len(self.x) != len(z) or len(z) < 1:
            raise ValueError(
                f"CompositeGP needs inputs (n, d) and features (n, m) with n >= 1, "
                f"got {tuple(self.x.shape)} and {tuple(z.shape)}."
            )
        if not (torch.isfinite(self.x).all() and torch.isfinite(z).all()):
            raise ValueError("CompositeGP: inputs and features must be finite.")
        n, d = self.x.shape
        self.mean = z.mean(dim=0)
        std = z.std(dim=0, correction=0) if n > 1 else torch.zeros(z.shape[1], dtype=DTYPE)
        self.varying = std > CONSTANT_FEATURE_TOL * max(float(std.max()) if std.numel() else 0.0, 1e-300)
        self.std = torch.where(self.varying, std, torch.ones_like(std))
        self.z = ((z - self.mean) / self.std)[:, self.varying]  # (n, m') standardised, varying features only
        self._prior_loc = math.sqrt(2.0) + 0.5 * math.log(d)
        self._prior_scale = math.sqrt(3.0)
        if init_lengthscale is None:
            init = torch.full((d,), math.exp(self._prior_loc - self._prior_scale**2), dtype=DTYPE)
        else:
            init = torch.as_tensor(np.asarray(init_lengthscale, dtype=float), dtype=DTYPE).reshape(d)
        self.lengthscale = init.clamp(*LENGTHSCALE_BOUNDS)
        self.eta = float(np.clip(init_eta, *ETA_BOUNDS))
        self.linear_part = bool(linear)
        self.linear = float(np.clip(init_linear, *LINEAR_BOUNDS)) if self.linear_part else 0.0
        if fit and n > 1 and self.z.shape[1] > 0:
            self._fit(max_iter)
        self._factorise()

    # ------------------------------------------------------------------ fit
    def _unpack(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        d = self.x.shape[1]
        log_ls = theta[:d].clamp(*(math.log(b) for b in LENGTHSCALE_BOUNDS))
        log_eta = theta[d].clamp(*(math.log(b) for b in ETA_BOUNDS))
        log_lin = theta[d + 1].clamp(*(math.log(b) for b in LINEAR_BOUNDS))
        return log_ls, log_eta, log_lin

    def negative_log_likelihood(self, theta: torch.Tensor) -> torch.Tensor:
        """The loss of the fit (module doc), for ``theta = [log lengthscales (d), log eta, log linear]``, per
        feature."""
        log_ls, log_eta, log_lin = self._unpack(theta)
        n, m = self.z.shape
        linear = log_lin.exp() if self.linear_part else 0.0
        gram = _kernel(self.x, self.x, log_ls.exp(), linear) + log_eta.exp() * torch.eye(n, dtype=DTYPE)
        chol = torch.linalg.cholesky(gram)
        alpha = torch.cholesky_solve(self.z, chol)  # (n, m)
        q = (self.z * alpha).sum(dim=0).clamp_min(1e-300)
        log_det = 2.0 * torch.log(torch.diagonal(chol)).sum()
        nll = 0.5 * n * torch.log(q).mean() + 0.5 * log_det
        # LogNormal prior on each lengthscale, weighted as one feature's worth of evidence.
        prior = ((log_ls - self._prior_loc) ** 2 / (2 * self._prior_scale**2) + log_ls).sum() / m
        return nll + prior

    def _fit(self, max_iter: int) -> None:
        start = [math.log(self.eta), math.log(self.linear if self.linear_part else 1.0)]
        theta = torch.cat([self.lengthscale.log(), torch.tensor(start, dtype=DTYPE)]).requires_grad_(True)
        best = (float("inf"), theta.detach().clone())
        optimiser = torch.optim.LBFGS([theta], lr=0.5, max_iter=max_iter, line_search_fn="strong_wolfe")

        def closure() -> torch.Tensor:
            nonlocal best
            optimiser.zero_grad()
            try:
                loss = self.negative_log_likelihood(theta)
            except torch.linalg.LinAlgError:  # a step into a singular Gram matrix: reject it
                loss = torch.as_tensor(1e30, dtype=DTYPE) + 0.0 * theta.sum()
            if float(loss.detach()) < best[0] and bool(torch.isfinite(loss.detach())):
                best = (float(loss.detach()), theta.detach().clone())
            loss.backward()
            return loss

        try:
            optimiser.step(closure)
        except (RuntimeError, ValueError):  # keep the best point seen before the failure
            pass
        log_ls, log_eta, log_lin = self._unpack(best[1])
        self.lengthscale = log_ls.exp()
        self.eta = float(log_eta.exp())
        self.linear = float(log_lin.exp()) if self.linear_part else 0.0

    def _factorise(self) -> None:
        n = len(self.x)
        gram = _kernel(self.x, self.x, self.lengthscale, self.linear) + self.eta * torch.eye(n, dtype=DTYPE)
        self._chol = torch.linalg.cholesky(gram)
        self._alpha = torch.cholesky_solve(self.z, self._chol)  # (n, m')
        # Profiled amplitude of each standardised feature (ML estimate q_j / n).
        self.amplitude = ((self.z * self._alpha).sum(dim=0) / n).clamp_min(1e-12).sqrt()

    # ------------------------------------------------------------------ posterior
    def posterior_mean(self, candidates: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Predicted features at ``candidates`` (c, d): (c, m), in the features' units."""
        c = torch.as_tensor(candidates, dtype=DTYPE)
        cross = _kernel(self.x, c, self.lengthscale, self.linear)  # (n, c)
        out = self.mean.expand(len(c), -1).clone()
        out[:, self.varying] += (cross.T @ self._alpha) * self.std[self.varying]
        return out

    def maximise_mean(
        self, form, starts: torch.Tensor, low: torch.Tensor, high: torch.Tensor, steps: int = 150
    ) -> tuple[torch.Tensor, float]:
        """The point of the box ``[low, high]`` (d,) whose predicted features score best under ``form``.

        Projected Adam on ``form.value(posterior_mean(x))`` (a subgradient where a feature meets its
        target) from each row of ``starts`` (s, d), step size 5 % of the box's sides decaying to
        0.5 %.

        Returns:
            ``(x, value)``: the best point (d,) and its predicted value.
        """
        target = torch.as_tensor(form.target, dtype=DTYPE)
        span = (high - low).clamp_min(1e-12)
        u = ((starts.to(DTYPE) - low) / span).clamp(0.0, 1.0).requires_grad_(True)  # coordinates in the box
        optimiser = torch.optim.Adam([u], lr=0.05)
        schedule = torch.optim.lr_scheduler.ExponentialLR(optimiser, gamma=0.1 ** (1.0 / steps))
        for _ in range(steps):
            optimiser.zero_grad()
            loss = -self._mean_value(low + span * u, form, target).sum()
            loss.backward()
            optimiser.step()
            schedule.step()
            with torch.no_grad():
                u.clamp_(0.0, 1.0)
        with torch.no_grad():
            x = low + span * u
            values = self._mean_value(x, form, target)
        best = int(torch.argmax(values))
        return x[best].detach().clone(), float(values[best])

    def _mean_value(self, x: torch.Tensor, form, target: torch.Tensor) -> torch.Tensor:
        cross = _kernel(self.x, x, self.lengthscale, self.linear)
        mean = self.mean.expand(len(x), -1).clone()
        mean[:, self.varying] = mean[:, self.varying] + (cross.T @ self._alpha) * self.std[self.varying]
        return form.offset - form.weight * (mean - target).abs().sum(dim=1)

    def sample(self, candidates: np.ndarray | torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """One joint posterior sample of the features at ``candidates`` (c, d): (c, m), features' units.

        The noise-free latent features: each feature is ``mean_j + std_j * (mu_j + a_j L eps_j)``
        with ``L L' = k(C, C) - k(C, X) K~^-1 k(X, C)`` shared by all features and ``eps_j`` drawn
        from ``generator``.
        """
        c = torch.as_tensor(candidates, dtype=DTYPE)
        cross = _kernel(self.x, c, self.lengthscale, self.linear)
        v = torch.cholesky_solve(cross, self._chol)  # K~^-1 k(X, C), (n, c)
        cov = _kernel(c, c, self.lengthscale, self.linear) - cross.T @ v
        cov = 0.5 * (cov + cov.T)
        chol, info = torch.linalg.cholesky_ex(cov + SAMPLE_JITTER * torch.eye(len(c), dtype=DTYPE))
        if int(info) != 0:  # numerically indefinite (near-duplicate candidates): a symmetric square root
            values, vectors = torch.linalg.eigh(cov)
            chol = vectors * values.clamp_min(0.0).sqrt()
        eps = torch.randn(len(c), self.z.shape[1], generator=generator, dtype=DTYPE)
        latent = v.T @ self.z + (chol @ eps) * self.amplitude
        out = self.mean.expand(len(c), -1).clone()
        out[:, self.varying] += latent * self.std[self.varying]
        return out
