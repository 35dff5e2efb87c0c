"""The exact marginal likelihood of viptl's GPs and its gradient in closed form, as BoTorch's fit closure.

``fit_gpytorch_mll`` maximises ``ExactMarginalLogLikelihood`` with scipy's L-BFGS-B, hundreds of
loss evaluations per fit. Its default closure builds each evaluation through gpytorch's lazy
linear operators and autograd, which at the sizes of a run (n <= ~60 observations, d <= ~35) is
almost all bookkeeping. :class:`ExactMarginalLikelihoodClosure` computes the same loss and
gradient with a few dense n x n products and hands them to the same fit (the same parameters,
bounds, L-BFGS-B options, retries and warnings), so a fit takes the same steps, a small fraction
of the time (``benchmarks/bo_proposal.py``).

The model it covers is the one :func:`viptl.search.bo.make_gp` builds and BoTorch's default
``SingleTaskGP``: a constant mean ``c``, a kernel ``s * R`` or ``R`` (``R`` an ARD RBF kernel
``exp(-sum_k (x_k - x'_k)^2 / (2 l_k^2))``, ``s`` a learned output scale), homoskedastic Gaussian
noise ``sigma^2``, and inputs either as they are or through an input transform without trainable
parameters (``Normalize`` to a given box), applied once. With ``K = s R + sigma^2 I`` on the n
training inputs, ``y`` the (standardised) training targets minus ``c`` and ``alpha = K^-1 y``,
the loss is gpytorch's::

    loss = -(log N(y; 0, K) + sum of the priors' log densities) / n
    log N(y; 0, K) = -y' alpha / 2 - log|K| / 2 - n log(2 pi) / 2

and, with ``W = (alpha alpha' - K^-1) / 2`` (the log density's derivative in ``K``),

    d log N / d l_k = s * sum(W * R * D_k) / l_k^3,  D_k = (x_ak - x_bk)^2
    d log N / d s = sum(W * R),  d log N / d sigma^2 = trace(W),  d log N / d c = sum(alpha).

The constraints' maps from raw parameters to these values (identity or ``lower + softplus``) and
LogNormal priors on them are in closed form too; any other map or prior the model registers
(``mll.model.named_priors()``, summed as gpytorch sums them) is gpytorch's own, differentiated by
autograd on its few scalars.

Shapes: training inputs (n, d), targets (n,).
"""

from __future__ import annotations

import math

import torch
from botorch.optim.utils import get_parameters
from gpytorch.constraints import GreaterThan
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.likelihoods import GaussianLikelihood
from gpytorch.likelihoods.noise_models import HomoskedasticNoise
from gpytorch.means import ConstantMean
from gpytorch.mlls import ExactMarginalLogLikelihood
from gpytorch.priors import LogNormalPrior
from linear_operator.utils.cholesky import psd_safe_cholesky

__all__ = ["ExactMarginalLikelihoodClosure", "supports"]


def _fixed(transform) -> bool:
    """Whether an input transform is absent or has no trainable parameter."""
    return transform is None or not any(p.requires_grad for p in transform.parameters())


def supports(mll) -> bool:
    """Whether :class:`ExactMarginalLikelihoodClosure` computes ``mll``'s loss (the module doc's model)."""
    model = getattr(mll, "model", None)
    if not isinstance(mll, ExactMarginalLogLikelihood) or model is None:
        return False
    kernel = getattr(model, "covar_module", None)
    rbf = kernel.base_kernel if isinstance(kernel, ScaleKernel) else kernel
    likelihood = mll.likelihood
    inputs = getattr(model, "train_inputs", None)
    return (
        isinstance(rbf, RBFKernel)
        and rbf.active_dims is None
        and len(rbf.batch_shape) == 0
        and (not isinstance(kernel, ScaleKernel) or len(kernel.batch_shape) == 0)
        and isinstance(getattr(model, "mean_module", None), ConstantMean)
        and isinstance(likelihood, GaussianLikelihood)
        and type(likelihood.noise_covar) is HomoskedasticNoise
        and likelihood is model.likelihood
        and _fixed(getattr(model, "input_transform", None))
        and inputs is not None
        and len(inputs) == 1
        and inputs[0].ndim == 2
        and model.train_targets.ndim == 1
        and not list(model.added_loss_terms())
    )


class _Hyper:
    """One hyper-parameter: its raw parameter and the map to its value, ``value = f(raw)``.

    ``f`` is the identity (no constraint, or one not enforced) or ``lower + softplus(raw)`` (an
    enforced lower bound with gpytorch's default transform); ``slope`` returns (value, df/draw).
    """

    def __init__(self, raw: torch.nn.Parameter, constraint) -> None:
        self.raw = raw
        self.constraint = constraint
        self.softplus = constraint is not None and constraint.enforced
        self.prior: tuple[torch.Tensor, torch.Tensor] | None = None  # a LogNormal prior's (loc, scale)

    @staticmethod
    def closed_form(constraint) -> bool:
        """Whether ``constraint``'s map is one :meth:`slope` computes."""
        if constraint is None or not constraint.enforced:
            return True
        transform = constraint._transform
        return (
            isinstance(constraint, GreaterThan)
            and isinstance(transform, torch.nn.Softplus)
            and transform.beta == 1.0
            and math.isinf(float(constraint.upper_bound.max()))
        )

    def slope(self) -> tuple[torch.Tensor, torch.Tensor]:
        raw = self.raw.detach()
        if not self.softplus:
            return raw, torch.ones_like(raw)
        threshold = self.constraint._transform.threshold
        value = torch.nn.functional.softplus(raw, beta=1.0, threshold=threshold) + self.constraint.lower_bound
        return value, torch.where(raw > threshold, torch.ones_like(raw), torch.sigmoid(raw))


class ExactMarginalLikelihoodClosure:
    """Loss and gradient of ``mll`` (module doc) at its parameters' current values, for ``fit_gpytorch_mll``.

    Called with no arguments it returns ``(loss, grads)``: the loss as a 0-d tensor and one
    gradient per parameter of ``get_parameters(mll, requires_grad=True)``, in that order (the
    order BoTorch's fit packs them in). It reads the parameters each call, so BoTorch's retries
    from resampled hyper-parameters use it unchanged.

    The constraints' maps and the priors are computed in closed form where they are those of
    :func:`viptl.search.bo.make_gp` and BoTorch's default GP (identity or ``lower + softplus``
    maps, ``LogNormalPrior`` on the lengthscales, the output scale or the noise); any other map
    or prior is differentiated by autograd.

    Args:
        mll: an ``ExactMarginalLogLikelihood`` of the module doc's model (:func:`supports`).

    Raises:
        ValueError: if ``mll`` is not of that model.
    """

    def __init__(self, mll) -> None:
        if not supports(mll):
            raise ValueError(
                "ExactMarginalLikelihoodClosure covers an ExactMarginalLogLikelihood of a GP with a constant mean, "
                "an ARD RBF kernel (optionally scaled), homoskedastic Gaussian noise and no trainable input transform; "
                f"got {type(mll).__name__} of {type(getattr(mll, 'model', None)).__name__}. "
                "Fit other models with BoTorch's default closure (fit_gpytorch_mll(mll))."
            )
        model = mll.model
        self.parameters = get_parameters(mll, requires_grad=True)
        self._kernel = model.covar_module
        self._scaled = isinstance(self._kernel, ScaleKernel)
        self._rbf = self._kernel.base_kernel if self._scaled else self._kernel
        self._likelihood = mll.likelihood
        self._mean = model.mean_module
        self._priors = [(name, module, prior, closure) for name, module, prior, closure, _ in model.named_priors()]
        transform = getattr(model, "input_transform", None)
        if transform is not None:
            transform.train()  # what the model's forward applies to the training inputs in training mode
        x = model.transform_inputs(model.train_inputs[0]).detach()
        self._y = model.train_targets.detach()
        self._n = x.shape[0]
        self._pairwise_sq = (x[:, None, :] - x[None, :, :]).square().reshape(-1, x.shape[1])  # (n n, d)
        self._log_2pi = math.log(2.0 * math.pi)
        self._hypers = self._closed_form_hypers()

    def _closed_form_hypers(self) -> dict[str, _Hyper] | None:
        """The hyper-parameters by name, with their priors, if all of them are in closed form; else None."""
        noise_covar = self._likelihood.noise_covar
        hypers = {
            "lengthscale": _Hyper(self._rbf.raw_lengthscale, self._rbf.raw_lengthscale_constraint),
            "noise": _Hyper(noise_covar.raw_noise, noise_covar.raw_noise_constraint),
            "constant": _Hyper(self._mean.raw_constant, getattr(self._mean, "raw_constant_constraint", None)),
        }
        if self._scaled:
            hypers["outputscale"] = _Hyper(self._kernel.raw_outputscale, self._kernel.raw_outputscale_constraint)
        owners = {"lengthscale": self._rbf, "noise": noise_covar, "outputscale": self._kernel}
        if {id(h.raw) for h in hypers.values()} != {id(p) for p in self.parameters.values()} or not all(
            _Hyper.closed_form(h.constraint) for h in hypers.values()
        ):
            return None
        for name, module, prior, _ in self._priors:
            what = name.rsplit(".", 1)[-1].removesuffix("_prior")
            if type(prior) is not LogNormalPrior or what not in owners or module is not owners[what]:
                return None
            if hypers[what].prior is not None:  # registered twice: leave the sum to autograd
                return None
            hypers[what].prior = (prior.loc.detach(), prior.scale.detach())
        return hypers

    def __call__(self, **_: object) -> tuple[torch.Tensor, tuple[torch.Tensor | None, ...]]:
        if self._hypers is None:
            return self._with_autograd()
        values, slopes = {}, {}
        for name, hyper in self._hypers.items():
            values[name], slopes[name] = hyper.slope()
        with torch.no_grad():
            log_density, d_value = self._log_density(
                values["lengthscale"].reshape(-1),
                values["outputscale"].reshape(()) if self._scaled else None,
                values["noise"].reshape(()),
                values["constant"].reshape(()),
            )
            log_prior = torch.zeros((), dtype=self._y.dtype)
            grads = {}
            for name, hyper in self._hypers.items():
                value, slope = values[name], slopes[name]
                d = d_value[name].reshape(value.shape)
                if hyper.prior is not None:
                    # LogNormal(loc, scale): log p(v) = -(log v - loc)^2 / (2 scale^2) - log v - log(scale sqrt(2 pi))
                    loc, scale = hyper.prior
                    log_v = value.log()
                    log_prior += (
                        -((log_v - loc) ** 2) / (2 * scale**2) - log_v - scale.log() - 0.5 * self._log_2pi
                    ).sum()
                    d = d + (-(log_v - loc) / scale**2 - 1.0) / value
                grads[id(hyper.raw)] = -(d * slope) / self._n
        loss = -(log_density + log_prior) / self._n
        return loss, tuple(grads[id(p)] for p in self.parameters.values())

    def _with_autograd(self) -> tuple[torch.Tensor, tuple[torch.Tensor | None, ...]]:
        """The loss and gradient with the constraints' maps and the priors differentiated by autograd."""
        with torch.enable_grad():  # a graph of a few scalars
            lengthscale = self._rbf.lengthscale.reshape(-1)  # (d,)
            outputscale = self._kernel.outputscale.reshape(()) if self._scaled else None
            noise = self._likelihood.noise.reshape(())
            constant = self._mean.constant.reshape(())
            log_prior = torch.zeros((), dtype=self._y.dtype)
            for _, module, prior, closure in self._priors:
                log_prior = log_prior + prior.log_prob(closure(module)).sum()
        with torch.no_grad():
            log_density, d = self._log_density(
                lengthscale.detach(),
                None if outputscale is None else outputscale.detach(),
                noise.detach(),
                constant.detach(),
            )
        # A function of the raw parameters whose gradient is the log density's plus the priors'.
        linearised = log_prior + (lengthscale * d["lengthscale"]).sum() + noise * d["noise"] + constant * d["constant"]
        if outputscale is not None:
            linearised = linearised + outputscale * d["outputscale"]
        grads = torch.autograd.grad(-linearised / self._n, list(self.parameters.values()), allow_unused=True)
        return -(log_density + log_prior.detach()) / self._n, grads

    def _log_density(
        self, lengthscale: torch.Tensor, outputscale: torch.Tensor | None, noise: torch.Tensor, constant: torch.Tensor
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """``log N(y; c, s R + sigma^2 I)`` and its derivatives in each hyper-parameter's value (module doc).

        Args:
            lengthscale: (d,); outputscale, noise, constant: 0-d (outputscale None: no scale kernel).

        Returns:
            ``(log_density, derivatives)``: a 0-d tensor, and a dict of tensors shaped as the values.
        """
        n = self._n
        inv_sq = lengthscale.square().reciprocal()
        rbf = torch.exp(-0.5 * (self._pairwise_sq @ inv_sq)).reshape(n, n)
        gram = rbf * outputscale if outputscale is not None else rbf.clone()
        gram.diagonal().add_(noise)
        chol = psd_safe_cholesky(gram)
        residual = (self._y - constant).unsqueeze(-1)  # (n, 1)
        alpha = torch.cholesky_solve(residual, chol)  # (n, 1)
        log_density = -0.5 * (residual * alpha).sum() - torch.log(torch.diagonal(chol)).sum() - 0.5 * n * self._log_2pi
        w = 0.5 * (alpha @ alpha.T - torch.cholesky_inverse(chol))  # d log_density / d K, (n, n)
        wr = w * rbf
        scale = 1.0 if outputscale is None else outputscale
        derivatives = {
            "lengthscale": scale * (wr.reshape(-1) @ self._pairwise_sq) * inv_sq / lengthscale,
            "noise": torch.diagonal(w).sum(),
            "constant": alpha.sum(),
        }
        if outputscale is not None:
            derivatives["outputscale"] = wr.sum()
        return log_density, derivatives
