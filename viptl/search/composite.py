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

The fit and the mean's maximisation run on analytic gradients (the loss above and the composed
mean are short closed forms; n <= ~60 observations): scipy's L-BFGS-B within the
hyper-parameters' bounds (its own small products on one BLAS thread, :mod:`viptl.core.blas`),
and projected Adam on the mean. Per call that is a few n x n and
n x m products, where an autograd graph would spend most of its time in its own bookkeeping.
The products are torch's (float64, no autograd), so they run on the run's torch threads
(``threads=``); NumPy's BLAS would start its own threads, which on a shared machine wait on
each other for longer than these products take.

Shapes: inputs (n, d) in the unit cube; features (n, m); candidates (c, d).
"""

from __future__ import annotations

import math
from functools import cached_property

import numpy as np
import scipy.optimize
import torch

from viptl.core.blas import single_threaded_blas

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
#: Adam's moment decay rates and denominator offset in :meth:`CompositeGP.maximise_mean` (Kingma & Ba's defaults).
ADAM_BETAS, ADAM_EPS = (0.9, 0.999), 1e-8
#: The loss the fit gives hyper-parameters whose Gram matrix does not factorise (the line search backs off).
SINGULAR_LOSS = 1e30
#: The fit stops once no free coordinate's gradient exceeds FIT_GTOL, or a step lowers the loss by less than
#: FIT_FTOL of its size (or after ``max_iter`` iterations).
FIT_GTOL, FIT_FTOL = 1e-7, 1e-12


def _kernel(
    a: torch.Tensor, b: torch.Tensor, lengthscale: torch.Tensor, linear: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The shared kernel between ``a`` (n_a, d) and ``b`` (n_b, d), and its RBF part alone: both (n_a, n_b).

    The RBF part is ``exp(-|a - b|^2 / 2)`` with coordinates divided by ``lengthscale``; ``linear``
    times the dot product about the cube's centre, averaged over the d coordinates and divided by
    the same lengthscales, is added (an input the features ignore, a long lengthscale, is ignored
    by both parts).
    """
    sa, sb = a / lengthscale, b / lengthscale
    sq = (sa * sa).sum(dim=1)[:, None] + (sb * sb).sum(dim=1)[None, :] - 2.0 * (sa @ sb.T)
    rbf = torch.exp(-0.5 * sq.clamp_min(0.0))
    if linear <= 0.0:
        return rbf, rbf
    return rbf + linear * (((a - 0.5) / lengthscale) @ ((b - 0.5) / lengthscale).T) / a.shape[1], rbf


class CompositeGP:
    """Independent GPs on m features with one shared RBF-ARD kernel (see the module doc).

    Args:
        train_x: (n, d) inputs in the unit cube, n >= 1.
        train_z: (n, m) features.
        init_lengthscale: (d,) starting lengthscales of the fit (unit cube); None starts at the
            prior's mode, ``exp(sqrt 2 + log(d) / 2 - 3)``, about 0.205 sqrt(d).
        init_eta: starting noise-to-signal ratio.
        fit: maximise the marginal likelihood (False keeps the starting hyper-parameters).
        max_iter: L-BFGS-B iterations of the fit (and at most 1.25 times as many loss evaluations).
        linear: add a linear part to the kernel (``linear * sum_k (x_k - 1/2)(x'_k - 1/2) / (d l_k^2)``),
            so a feature that is (nearly) linear in the inputs, as an rDMP's path is in its
            waypoints, is extrapolated as one instead of reverting to its mean.
        init_linear: its starting weight.

    Attributes:
        lengthscale: (d,) fitted lengthscales, unit cube (what the trust region is shaped by).
        eta: fitted noise-to-signal ratio.
        linear: fitted weight of the kernel's linear part (0 without one).
        amplitude: (m',) profiled amplitude of each varying standardised feature.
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
        self._all_varying = bool(self.varying.all())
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
    def _unpack(self, theta: np.ndarray) -> tuple[torch.Tensor, float, float]:
        """``theta = [log lengthscales (d), log eta(, log linear weight)]`` -> (lengthscales, eta, linear weight)."""
        d = self.x.shape[1]
        linear = math.exp(theta[d + 1]) if self.linear_part else 0.0
        return torch.from_numpy(np.exp(theta[:d])), math.exp(theta[d]), linear

    def negative_log_likelihood(self, theta: np.ndarray) -> tuple[float, np.ndarray]:
        """The fit's loss (module doc) per feature and its gradient, at ``theta = [log lengthscales (d), log eta,
        log linear weight (with a linear part)]``.

        With ``K~ = R + w G + eta I`` (R the RBF part, G the linear part, w its weight) and
        ``alpha_j = K~^-1 z~_j``, the loss's derivative in ``K~`` is ``W = (K~^-1 - (n / m) sum_j
        alpha_j alpha_j' / q_j) / 2``; each hyper-parameter's derivative is ``sum(W * dK~)``.

        Raises:
            torch.linalg.LinAlgError: if ``K~`` does not factorise.
        """
        theta = np.asarray(theta, dtype=float)
        lengthscale, eta, linear = self._unpack(theta)
        n, m = self.z.shape
        d = self.x.shape[1]
        inv_sq = lengthscale.square().reciprocal()
        diff2 = self._pairwise_sq  # (n n, d)
        rbf = torch.exp(-0.5 * (diff2 @ inv_sq)).reshape(n, n)
        centred = self.x - 0.5
        if self.linear_part:
            lin = (centred * inv_sq) @ centred.T / d
            gram = rbf + linear * lin
        else:
            gram = rbf.clone()
        gram.diagonal().add_(eta)
        chol = torch.linalg.cholesky(gram)
        alpha = torch.cholesky_solve(self.z, chol)  # (n, m)
        q = (self.z * alpha).sum(dim=0).clamp_min(1e-300)
        log_det = 2.0 * float(torch.log(torch.diagonal(chol)).sum())
        log_ls = theta[:d]
        prior = float(((log_ls - self._prior_loc) ** 2 / (2 * self._prior_scale**2) + log_ls).sum()) / m
        loss = 0.5 * n * float(torch.log(q).mean()) + 0.5 * log_det + prior

        w = 0.5 * (torch.cholesky_inverse(chol) - (n / m) * (alpha / q) @ alpha.T)
        grad = np.empty_like(theta)
        # dR / dlog l_k = R * (x_ak - x_bk)^2 / l_k^2;  dG / dlog l_k = -2 (x_ak - 1/2)(x_bk - 1/2) / (d l_k^2).
        grad_ls = ((w * rbf).reshape(-1) @ diff2) * inv_sq
        if self.linear_part:
            grad_ls -= 2.0 * linear * (centred * (w @ centred)).sum(dim=0) * inv_sq / d
            grad[d + 1] = linear * float((w * lin).sum())
        grad[:d] = grad_ls.numpy() + ((log_ls - self._prior_loc) / self._prior_scale**2 + 1.0) / m
        grad[d] = eta * float(torch.diagonal(w).sum())
        return loss, grad

    @cached_property
    def _pairwise_sq(self) -> torch.Tensor:
        """(n n, d) squared coordinate differences of every pair of observations."""
        return (self.x[:, None, :] - self.x[None, :, :]).square().reshape(-1, self.x.shape[1])

    def _fit(self, max_iter: int) -> None:
        start = [math.log(self.eta)] + ([math.log(self.linear)] if self.linear_part else [])
        theta0 = np.concatenate([self.lengthscale.log().numpy(), start])
        bounds = [tuple(math.log(b) for b in LENGTHSCALE_BOUNDS)] * self.x.shape[1]
        bounds += [tuple(math.log(b) for b in ETA_BOUNDS)]
        bounds += [tuple(math.log(b) for b in LINEAR_BOUNDS)] if self.linear_part else []
        seen: list[tuple[float, np.ndarray]] = []

        def loss_and_grad(theta: np.ndarray) -> tuple[float, np.ndarray]:
            try:
                loss, grad = self.negative_log_likelihood(theta)
            except torch.linalg.LinAlgError:  # a step into a singular Gram matrix: reject it
                return SINGULAR_LOSS, np.zeros_like(theta)
            if np.isfinite(loss) and (not seen or loss < seen[0][0]):
                seen[:] = [(loss, theta.copy())]
            return loss, grad

        with single_threaded_blas():  # L-BFGS-B's own small products (module doc of viptl.core.blas)
            scipy.optimize.minimize(
                loss_and_grad,
                np.clip(theta0, *np.array(bounds).T),
                jac=True,
                method="L-BFGS-B",
                bounds=bounds,
                options={"maxiter": max_iter, "maxfun": int(1.25 * max_iter), "gtol": FIT_GTOL, "ftol": FIT_FTOL},
            )
        if seen:  # the best point seen (the starting one if every step failed)
            lengthscale, self.eta, self.linear = self._unpack(seen[0][1])
            self.lengthscale = lengthscale

    def _factorise(self) -> None:
        n = len(self.x)
        gram = _kernel(self.x, self.x, self.lengthscale, self.linear)[0] + self.eta * torch.eye(n, dtype=DTYPE)
        self._chol = torch.linalg.cholesky(gram)
        self._alpha = torch.cholesky_solve(self.z, self._chol)  # (n, m')
        # Profiled amplitude of each standardised feature (ML estimate q_j / n).
        self.amplitude = ((self.z * self._alpha).sum(dim=0) / n).clamp_min(1e-12).sqrt()

    # ------------------------------------------------------------------ posterior
    def _mean(self, cross: torch.Tensor) -> torch.Tensor:
        """Predicted features (c, m) from the kernel ``cross`` (n, c) between the observations and c points."""
        if self._all_varying:
            return self.mean + (cross.T @ self._alpha) * self.std
        out = self.mean.expand(cross.shape[1], -1).clone()
        out[:, self.varying] += (cross.T @ self._alpha) * self.std[self.varying]
        return out

    def posterior_mean(self, candidates: np.ndarray | torch.Tensor) -> torch.Tensor:
        """Predicted features at ``candidates`` (c, d): (c, m), in the features' units."""
        c = torch.as_tensor(candidates, dtype=DTYPE)
        return self._mean(_kernel(self.x, c, self.lengthscale, self.linear)[0])

    def mean_value(self, form, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``form.value`` of the predicted features at each row of ``x`` (s, d), and its gradient in ``x``.

        Where a predicted feature meets its target, the gradient takes |.|'s subgradient 0.

        Returns:
            ``(values, gradient)``: (s,) and (s, d).
        """
        x = torch.as_tensor(x, dtype=DTYPE)
        cross, rbf = _kernel(self.x, x, self.lengthscale, self.linear)  # (n, s)
        difference = self._mean(cross) - torch.as_tensor(form.target, dtype=DTYPE)  # (s, m)
        values = form.offset - form.weight * difference.abs().sum(dim=1)
        if self._all_varying:
            std, signs = self.std, torch.sign(difference)
        else:  # a constant feature has no slope
            std, signs = self.std[self.varying], torch.sign(difference[:, self.varying])
        dk = -form.weight * (self._alpha @ (std * signs).T)  # d value / d k_i(x) for each observation i: (n, s)
        weighted = dk * rbf  # d k_i / d x = rbf_i (x_i - x) / l^2 + linear (x_i - 1/2) / (d l^2)
        inv_sq = self.lengthscale.square().reciprocal()
        gradient = (weighted.T @ self.x - weighted.sum(dim=0)[:, None] * x) * inv_sq
        if self.linear > 0.0:
            gradient += self.linear * (dk.T @ (self.x - 0.5)) * inv_sq / self.x.shape[1]
        return values, gradient

    def maximise_mean(
        self, form, starts: torch.Tensor, low: torch.Tensor, high: torch.Tensor, steps: int = 150
    ) -> tuple[torch.Tensor, float]:
        """The point of the box ``[low, high]`` (d,) whose predicted features score best under ``form``.

        Projected Adam on :meth:`mean_value` from each row of ``starts`` (s, d), in the box's
        coordinates, step size 5 % of the box's sides decaying geometrically to 0.5 %.

        Returns:
            ``(x, value)``: the best point (d,) and its predicted value.
        """
        low, high = low.to(DTYPE), high.to(DTYPE)
        span = (high - low).clamp_min(1e-12)
        u = ((starts.to(DTYPE) - low) / span).clamp(0.0, 1.0)  # coordinates in the box, (s, d)
        first, second = torch.zeros_like(u), torch.zeros_like(u)
        (b1, b2), lr, decay = ADAM_BETAS, 0.05, 0.1 ** (1.0 / steps)
        for t in range(1, steps + 1):
            grad = -self.mean_value(form, low + span * u)[1] * span  # of the loss -value, in the box's coordinates
            first.mul_(b1).add_(grad, alpha=1.0 - b1)
            second.mul_(b2).addcmul_(grad, grad, value=1.0 - b2)
            denom = second.sqrt() / math.sqrt(1.0 - b2**t) + ADAM_EPS
            u = (u - (lr / (1.0 - b1**t)) * first / denom).clamp(0.0, 1.0)
            lr *= decay
        x = low + span * u
        values = self.mean_value(form, x)[0]
        best = int(torch.argmax(values))
        return x[best].clone(), float(values[best])

    def sample(self, candidates: np.ndarray | torch.Tensor, generator: torch.Generator) -> torch.Tensor:
        """One joint posterior sample of the features at ``candidates`` (c, d): (c, m), features' units.

        The noise-free latent features: each feature is ``mean_j + std_j * (mu_j + a_j L eps_j)``
        with ``L L' = k(C, C) - k(C, X) K~^-1 k(X, C)`` shared by all features and ``eps_j`` drawn
        from ``generator``.
        """
        c = torch.as_tensor(candidates, dtype=DTYPE)
        cross = _kernel(self.x, c, self.lengthscale, self.linear)[0]
        v = torch.cholesky_solve(cross, self._chol)  # K~^-1 k(X, C), (n, c)
        cov = _kernel(c, c, self.lengthscale, self.linear)[0] - cross.T @ v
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
