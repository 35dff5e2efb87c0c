"""BoTorch's default BO loop (viptl.search.lognei): the model it builds, where it proposes, determinism."""

from __future__ import annotations

import math

import numpy as np
import pytest
from botorch.acquisition.logei import qLogNoisyExpectedImprovement
from botorch.models.transforms.input import Normalize
from botorch.models.transforms.outcome import Standardize
from gpytorch.kernels import RBFKernel, ScaleKernel
from gpytorch.priors import LogNormalPrior

import viptl.search.lognei as lognei
from tests.search.helpers import assert_deterministic_by_seed, run_optimizer
from viptl.search.lognei import LogNEI

pytestmark = pytest.mark.usefixtures("one_torch_thread")

D = 3
BOUNDS = np.stack([np.array([-1.0, 0.0, 10.0]), np.array([1.0, 0.5, 30.0])])
WIDTH = BOUNDS[1] - BOUNDS[0]
OPTIMUM = BOUNDS[0] + np.array([0.3, 0.7, 0.6]) * WIDTH
#: Small acquisition budgets: the tests check what is built and where it proposes, not BoTorch's optimiser.
CHEAP = {"num_restarts": 2, "raw_samples": 64, "mc_samples": 64}


def _bowl(x: np.ndarray) -> float:
    """Maximum 0 at OPTIMUM, a round bowl in unit-cube coordinates."""
    return -float(np.sum(((x - OPTIMUM) / WIDTH) ** 2))


def test_the_gp_is_botorchs_default_single_task_gp_on_normalised_inputs_and_standardised_values():
    opt = LogNEI(BOUNDS, seed=0, n_initial=4, **CHEAP)
    run_optimizer(opt, _bowl, 5)
    model = opt.model
    kernel = model.covar_module
    assert isinstance(kernel, RBFKernel) and not isinstance(kernel, ScaleKernel)  # no outputscale: the default
    assert kernel.ard_num_dims == D
    prior = kernel.lengthscale_prior  # Hvarfner et al.'s dimension-scaled prior, as BoTorch writes it
    assert isinstance(prior, LogNormalPrior)
    assert float(prior.loc) == pytest.approx(math.sqrt(2) + 0.5 * math.log(D))
    assert float(prior.scale) == pytest.approx(math.sqrt(3))
    noise = model.likelihood.noise_covar.noise_prior
    assert isinstance(noise, LogNormalPrior) and float(noise.loc) == -4.0 and float(noise.scale) == 1.0
    assert isinstance(model.input_transform, Normalize) and isinstance(model.outcome_transform, Standardize)
    np.testing.assert_allclose(model.input_transform.bounds.numpy(), BOUNDS)  # the box, not the data's range
    assert isinstance(opt.acquisition, qLogNoisyExpectedImprovement)
    baseline = opt.acquisition.X_baseline.numpy()  # the observed points (pruned to those that may be best)
    assert all(np.any(np.all(row == opt.X[:4], axis=1)) for row in baseline)
    assert opt.describe()["fits"] == 1 and opt.describe()["fit_failures"] == 0


def test_lognei_proposes_inside_the_box_and_closes_in_on_the_optimum_of_a_bowl():
    opt = LogNEI(BOUNDS, seed=1, n_initial=5, num_restarts=4, raw_samples=128, mc_samples=128)
    asks = np.array(run_optimizer(opt, _bowl, 15))
    assert np.all(asks >= BOUNDS[0]) and np.all(asks <= BOUNDS[1])
    design_best = max(_bowl(x) for x in asks[:5])
    # A smooth 3-D bowl: ten model-based proposals get within 0.1 of every range (value > -0.03) and
    # well past the Sobol design's best.
    assert opt.best[1] > -0.03 and opt.best[1] > design_best + 0.01
    assert np.all(np.abs(opt.best[0] - OPTIMUM) / WIDTH < 0.1)


def test_the_first_asks_are_the_initial_points_then_a_sobol_design():
    initial = BOUNDS[0] + np.array([[0.1] * D, [0.9] * D]) * WIDTH
    opt = LogNEI(BOUNDS, seed=0, n_initial=4, initial_points=initial, **CHEAP)
    asks = run_optimizer(opt, _bowl, 4)
    np.testing.assert_array_equal(np.array(asks[:2]), initial)
    assert opt.model is None  # still the design
    assert not np.allclose(asks[2], asks[3])
    with pytest.raises(ValueError, match="n_initial"):
        LogNEI(BOUNDS, seed=0, n_initial=1, initial_points=initial)


def test_unevaluated_start_points_join_the_raw_samples_of_the_acquisitions_restarts(monkeypatch):
    starts = BOUNDS[0] + np.array([[0.2] * D, [0.5] * D, [0.8] * D]) * WIDTH
    opt = LogNEI(BOUNDS, seed=0, n_initial=2, initial_points=starts[:1], start_points=starts, **CHEAP)
    run_optimizer(opt, _bowl, 2)  # starts[0] was evaluated, the others not
    seen = {}
    real = lognei.optimize_acqf

    def spy(acq, **kwargs):
        seen["raw"] = kwargs["generator"](8, 1, 0)
        return real(acq, **kwargs)

    monkeypatch.setattr(lognei, "optimize_acqf", spy)
    opt.ask()
    raw = seen["raw"]
    assert raw.shape == (8 + 2, 1, D)  # Sobol points, then the two unevaluated starts
    np.testing.assert_allclose(raw[-2:, 0].numpy(), starts[1:])
    assert np.all(raw[:8, 0].numpy() >= BOUNDS[0]) and np.all(raw[:8, 0].numpy() <= BOUNDS[1])


def test_lognei_is_deterministic_by_seed():
    assert_deterministic_by_seed(lambda seed: LogNEI(BOUNDS, seed=seed, n_initial=3, **CHEAP), _bowl, 5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_initial": 0}, "n_initial"),
        ({"num_restarts": 0}, "num_restarts"),
        ({"num_restarts": 8, "raw_samples": 4}, "raw_samples"),
        ({"mc_samples": 0}, "mc_samples"),
        ({"fit_maxiter": 0}, "fit_maxiter"),
        ({"start_points": np.full((1, D), 100.0)}, "inside bounds"),
    ],
)
def test_lognei_argument_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LogNEI(BOUNDS, seed=0, **kwargs)
