"""The closed-form fit closure (viptl.search.marginal_likelihood) against gpytorch's autograd and BoTorch's fit."""

from __future__ import annotations

import pytest
import torch
from botorch.fit import fit_gpytorch_mll
from botorch.models import SingleTaskGP
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from botorch.optim.closures import get_loss_closure_with_grads
from botorch.optim.utils import get_parameters
from gpytorch.constraints import Interval
from gpytorch.kernels import MaternKernel, RBFKernel, ScaleKernel
from gpytorch.mlls import ExactMarginalLogLikelihood
from gpytorch.priors import GammaPrior

from viptl.search.bo import fit_hyperparameters, make_gp
from viptl.search.marginal_likelihood import ExactMarginalLikelihoodClosure, supports

pytestmark = pytest.mark.usefixtures("one_torch_thread")

N, D = 30, 6
BOX = torch.tensor([[-1.0, 0.0, 10.0, 0.0, 0.0, -5.0], [1.0, 0.5, 30.0, 1.0, 2.0, 5.0]], dtype=torch.float64)


def _data(seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, D) unit-cube inputs and (N, 1) values of a kinked function with a little noise."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(N, D, generator=g, dtype=torch.float64)
    y = -(x[:, :3] - 0.3).abs().sum(dim=1, keepdim=True) + 0.01 * torch.randn(N, 1, generator=g, dtype=torch.float64)
    return x, y


def _viptl_gp(x, y):
    return make_gp(x, y)


def _botorch_default_gp(x, y):
    return SingleTaskGP(x, y, outcome_transform=Standardize(m=1))


def _normalised_gp(x, y):
    """BoTorch's default GP on problem units, normalised to the cube (as viptl.search.lognei builds it)."""
    return SingleTaskGP(
        BOX[0] + x * (BOX[1] - BOX[0]),
        y,
        input_transform=Normalize(d=D, bounds=BOX),
        outcome_transform=Standardize(m=1),
    )


def _other_maps_and_priors_gp(x, y):
    """A sigmoid-bounded lengthscale and a Gamma prior on the output scale: the maps autograd differentiates."""
    kernel = ScaleKernel(
        RBFKernel(ard_num_dims=D, lengthscale_constraint=Interval(0.01, 5.0)), outputscale_prior=GammaPrior(2.0, 0.5)
    )
    return SingleTaskGP(x, y, covar_module=kernel, outcome_transform=Standardize(m=1))


MODELS = [_viptl_gp, _botorch_default_gp, _normalised_gp, _other_maps_and_priors_gp]


def _mll(build, seed: int = 0) -> ExactMarginalLogLikelihood:
    model = build(*_data(seed))
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    mll.train()
    return mll


def _perturb(mll, seed: int) -> None:
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in mll.parameters():
            p.add_(0.4 * torch.rand(p.shape, generator=g, dtype=p.dtype))


@pytest.mark.parametrize("build", MODELS, ids=lambda f: f.__name__.strip("_"))
@pytest.mark.parametrize("seed", [0, 1])
def test_loss_and_gradient_equal_gpytorchs_autograd_through_its_marginal_likelihood(build, seed):
    mll = _mll(build)
    _perturb(mll, seed)
    parameters = get_parameters(mll, requires_grad=True)
    expected_loss, expected_grads = get_loss_closure_with_grads(mll, parameters=parameters)()
    loss, grads = ExactMarginalLikelihoodClosure(mll)()
    assert float(loss) == pytest.approx(float(expected_loss.detach()), rel=1e-12, abs=1e-12)
    assert len(grads) == len(parameters)
    for name, grad, expected in zip(parameters, grads, expected_grads):
        assert grad.shape == expected.shape, name
        torch.testing.assert_close(grad, expected, rtol=1e-9, atol=1e-12, msg=name)


def test_the_closure_reads_the_parameters_at_each_call():
    mll = _mll(_viptl_gp)
    closure = ExactMarginalLikelihoodClosure(mll)
    before = float(closure()[0])
    _perturb(mll, 3)
    after, _ = closure()
    assert float(after) != pytest.approx(before)
    assert float(after) == pytest.approx(float(-mll(mll.model(*mll.model.train_inputs), mll.model.train_targets)))


@pytest.mark.parametrize("build", [_viptl_gp, _normalised_gp], ids=["viptl_gp", "normalised_gp"])
def test_a_fit_on_the_closure_reaches_the_marginal_likelihood_of_botorchs_own_fit(build):
    losses = []
    for closure in (False, True):
        mll = _mll(build, seed=2)
        torch.manual_seed(0)
        fit_gpytorch_mll(mll, closure=ExactMarginalLikelihoodClosure(mll) if closure else None)
        mll.train()
        with torch.no_grad():
            losses.append(float(-mll(mll.model(*mll.model.train_inputs), mll.model.train_targets)))
    assert losses[1] == pytest.approx(losses[0], abs=1e-4)


def test_other_kernels_are_refused_with_what_to_do_and_fit_on_botorchs_closure():
    x, y = _data()
    model = SingleTaskGP(x, y, covar_module=ScaleKernel(MaternKernel(nu=2.5, ard_num_dims=D)))
    mll = ExactMarginalLogLikelihood(model.likelihood, model)
    assert not supports(mll)
    with pytest.raises(ValueError, match="BoTorch's default closure"):
        ExactMarginalLikelihoodClosure(mll)
    mll.train()
    start = float(-mll(model(x), model.train_targets))
    state = fit_hyperparameters(model, seed=0, n_observed=N, warm_state=None, what="a Matern GP")
    assert state is not None
    mll.train()
    assert float(-mll(model(x), model.train_targets)) < start - 1e-3
