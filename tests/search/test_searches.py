"""Tests for viptl.optimizers: the ask/tell contract, RandomSearch and BayesianOptimizer."""

from __future__ import annotations

import functools
import logging

import numpy as np
import pytest
import torch
from botorch.exceptions.errors import ModelFittingError

import viptl.search.bo as bo_module
from tests.search.helpers import assert_deterministic_by_seed
from tests.search.helpers import run_optimizer as _run
from viptl.search.base import Optimizer
from viptl.search.bo import BayesianOptimizer
from viptl.search.random_search import RandomSearch
from viptl.search.turbo import TuRBO

D = 6
BOUNDS = np.array([[-2.0] * D, [3.0] * D])
OPTIMIZERS = [RandomSearch, functools.partial(BayesianOptimizer, n_initial=3, n_pool_random=256, n_pool_local=256)]


def quadratic(x: np.ndarray, centre: np.ndarray, weights: np.ndarray) -> float:
    """Negative weighted squared distance to ``centre``; maximum 0 at ``centre``."""
    return -float(np.sum(weights * (x - centre) ** 2))


def _sphere(x: np.ndarray) -> float:
    return quadratic(x, np.linspace(-1.0, 2.0, x.shape[0]), np.ones(x.shape[0]))


def _fake_fit(mll, **kwargs):
    """Stand-in for fit_gpytorch_mll: sets a recognisable lengthscale, no optimisation."""
    mll.model.covar_module.base_kernel.lengthscale = 0.5
    return mll.eval()


# ----------------------------------------------------------------------------- common contract
@pytest.mark.parametrize("factory", OPTIMIZERS)
def test_asks_have_shape_d_and_lie_inside_bounds(factory, monkeypatch):
    monkeypatch.setattr(bo_module, "fit_gpytorch_mll", _fake_fit)
    opt = factory(bounds=BOUNDS, seed=0)
    assert opt.last_ask_seconds is None
    for x in _run(opt, _sphere, 6):
        assert x.shape == (D,) and x.dtype == np.float64
        assert np.all(x >= BOUNDS[0]) and np.all(x <= BOUNDS[1])
    assert isinstance(opt.last_ask_seconds, float) and opt.last_ask_seconds >= 0.0
    assert opt.n_asked == 6 and opt.n_observed == 6
    assert opt.X.shape == (6, D) and opt.Y.shape == (6,)
    x_best, y_best = opt.best
    assert y_best == opt.Y.max() and np.array_equal(x_best, opt.X[np.argmax(opt.Y)])


@pytest.mark.parametrize("factory", OPTIMIZERS)
def test_tell_validation(factory):
    opt = factory(bounds=BOUNDS, seed=0)
    assert opt.X.shape == (0, D) and opt.Y.shape == (0,) and opt.n_observed == 0
    with pytest.raises(RuntimeError, match="no observation"):
        _ = opt.best
    x = opt.ask()
    for bad_y in (float("nan"), float("inf"), -np.inf):
        with pytest.raises(ValueError, match="finite"):
            opt.tell(x, bad_y)
    with pytest.raises(ValueError, match="finite real number"):
        opt.tell(x, "high")
    with pytest.raises(ValueError, match="shape"):
        opt.tell(x[:-1], 1.0)
    with pytest.raises(ValueError, match="shape"):
        opt.tell(np.stack([x, x]), 1.0)
    with pytest.raises(ValueError, match="finite"):
        opt.tell(np.full(D, np.nan), 1.0)
    with pytest.raises(ValueError, match="inside bounds"):
        opt.tell(BOUNDS[1] + 1.0, 1.0)
    assert opt.n_observed == 0  # nothing was recorded by the failed calls
    opt.tell(x, 1.5)
    opt.tell(x.tolist(), np.float32(2.5))
    assert opt.n_observed == 2 and opt.best[1] == 2.5


@pytest.mark.parametrize("cls", [RandomSearch, BayesianOptimizer])
@pytest.mark.parametrize(
    ("bounds", "match"),
    [
        (np.zeros((3, D)), r"shape \(2, d\)"),
        (np.zeros(D), r"shape \(2, d\)"),
        (np.array([[0.0, 1.0], [1.0, 1.0]]), "lower < upper"),
        (np.array([[0.0, 2.0], [1.0, 1.0]]), "lower < upper"),
        (np.array([[0.0, np.nan], [1.0, 1.0]]), "finite"),
        ([["a", "b"], ["c", "d"]], "numeric"),
    ],
)
def test_bounds_validation(cls, bounds, match):
    with pytest.raises(ValueError, match=match):
        cls(bounds=bounds, seed=0)


@pytest.mark.parametrize("seed", [-1, 1.5, True, "0"])
def test_seed_validation(seed):
    with pytest.raises(ValueError, match="seed"):
        RandomSearch(bounds=BOUNDS, seed=seed)


def test_optimizer_is_abstract():
    with pytest.raises(TypeError):
        Optimizer(bounds=BOUNDS, seed=0)  # type: ignore[abstract]


# ----------------------------------------------------------------------------- random search
def test_random_search_is_seeded_and_uniform():
    a = np.stack(_run(RandomSearch(bounds=BOUNDS, seed=7), _sphere, 500))
    b = np.stack(_run(RandomSearch(bounds=BOUNDS, seed=7), _sphere, 500))
    c = np.stack(_run(RandomSearch(bounds=BOUNDS, seed=8), _sphere, 500))
    assert np.array_equal(a, b) and not np.allclose(a, c)
    # Uniform on [-2, 3]: mean 0.5, std 5/sqrt(12) ~ 1.443; 500 samples per dimension.
    assert np.allclose(a.mean(axis=0), 0.5, atol=0.3)
    assert np.allclose(a.std(axis=0), 5 / np.sqrt(12), atol=0.15)


# ----------------------------------------------------------------------------- BO arguments
@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_initial": 0}, "n_initial"),
        ({"n_initial": 2.0}, "n_initial"),
        ({"beta": -0.1}, "beta"),
        ({"beta": float("nan")}, "beta"),
        ({"n_pool_random": -1}, "n_pool_random"),
        ({"n_pool_random": 0, "n_pool_local": 0}, "never empty"),
        ({"local_scale": 0.0}, "local_scale"),
        ({"local_top_k": 0}, "local_top_k"),
        ({"refit_every": 0}, "refit_every"),
        ({"fit_maxiter": 0}, "fit_maxiter"),
        ({"initial_points": np.zeros((2, D + 1))}, "initial_points"),
        ({"initial_points": np.full((1, D), 5.0)}, "inside bounds"),
        ({"initial_points": np.zeros((4, D)), "n_initial": 3}, "n_initial=3"),
        ({"anchors": np.zeros((2, D - 1))}, "anchors"),
        ({"anchors": np.full((2, D), -3.0)}, "inside bounds"),
        ({"anchors": np.full((1, D), np.inf)}, "finite"),
    ],
)
def test_bo_argument_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        BayesianOptimizer(bounds=BOUNDS, seed=0, **kwargs)


def test_bo_partial_factory_like_hydra():
    factory = functools.partial(BayesianOptimizer, n_initial=4, beta=0.2)
    opt = factory(bounds=BOUNDS.tolist(), seed=3)
    assert opt.n_initial == 4 and opt.beta == 0.2 and opt.bounds.shape == (2, D)


# ----------------------------------------------------------------------------- BO behaviour
def test_first_asks_are_exactly_the_initial_points():
    rng = np.random.default_rng(0)
    init = rng.uniform(BOUNDS[0], BOUNDS[1], size=(3, D))
    opt = BayesianOptimizer(bounds=BOUNDS, seed=1, n_initial=5, initial_points=init, n_pool_random=64, n_pool_local=64)
    asks = _run(opt, _sphere, 5)
    for i in range(3):
        assert np.array_equal(asks[i], init[i])
    rest = np.stack(asks[3:])
    assert not np.any(np.all(np.isclose(rest[:, None, :], init[None]), axis=-1))
    assert opt.model is None  # still the initial design
    opt.ask()
    assert opt.model is not None  # ask 6 used the GP


def test_initial_phase_waits_for_a_first_observation(monkeypatch):
    monkeypatch.setattr(bo_module, "fit_gpytorch_mll", _fake_fit)
    opt = BayesianOptimizer(bounds=BOUNDS, seed=0, n_initial=1, n_pool_random=32, n_pool_local=32)
    opt.ask()
    opt.ask()  # nothing told yet: no GP can be built, so still random
    assert opt.model is None
    opt.tell(opt.ask(), 0.0)
    opt.ask()
    assert opt.model is not None and opt.model.train_inputs[0].shape == (1, D)


def test_equal_seeds_give_identical_sequences_and_global_rng_is_untouched():
    kwargs = dict(bounds=BOUNDS, n_initial=4, n_pool_random=256, n_pool_local=256, refit_every=2)
    assert_deterministic_by_seed(lambda seed: BayesianOptimizer(seed=seed, **kwargs), _sphere, 8)


def test_ucb_uses_paper_beta_convention(monkeypatch):
    """The proposal maximises mean + beta * std of the GP posterior (beta=0.1, not sqrt(0.1))."""
    fixed_pool = torch.rand(300, D, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    opt = BayesianOptimizer(bounds=BOUNDS, seed=2, n_initial=8, beta=0.1)
    _run(opt, _sphere, 8)
    monkeypatch.setattr(opt, "candidate_pool", lambda: fixed_pool.clone())
    x = opt.ask()

    model, acq = opt.model, opt.acquisition
    assert float(acq.beta) == pytest.approx(0.01)  # BoTorch's beta is the square
    with torch.no_grad():
        post = model.posterior(fixed_pool)
        mean = post.mean.squeeze(-1)
        std = post.variance.clamp_min(0).sqrt().squeeze(-1)
        ucb = acq(fixed_pool.unsqueeze(-2))
    expected = mean + 0.1 * std
    assert torch.allclose(ucb, expected, rtol=1e-9, atol=1e-9)
    assert not torch.allclose(ucb, mean + np.sqrt(0.1) * std, rtol=1e-6)  # guard: std matters
    best = int(torch.argmax(expected))
    assert np.allclose(x, opt.from_unit(fixed_pool[best].numpy()), atol=1e-12)
    assert opt.last_acq_value == pytest.approx(float(expected[best]), rel=1e-9)
    # The posterior is in observation units (Standardize is undone).
    assert float(mean.max()) < 0.0 < float(std.min()) + 1.0


def test_candidate_pool_covers_incumbents_and_anchors():
    # Observations and anchors sit on distinct corners of [0.05, 0.95]^6 (unit cube), so they are
    # at least 0.9 apart and a ball of radius 0.45 around one contains no other.
    rng = np.random.default_rng(4)
    corners = np.array(np.meshgrid(*[[0.05, 0.95]] * D, indexing="ij")).reshape(D, -1).T
    corners = corners[rng.permutation(len(corners))[:12]]
    anchors = BOUNDS[0] + corners[10:] * (BOUNDS[1] - BOUNDS[0])
    n_rand, n_local, top_k, scale = 400, 600, 3, 0.1
    opt = BayesianOptimizer(
        bounds=BOUNDS,
        seed=0,
        n_pool_random=n_rand,
        n_pool_local=n_local,
        local_scale=scale,
        local_top_k=top_k,
        anchors=anchors,
    )
    for corner in corners[:10]:
        opt.tell(BOUNDS[0] + corner * (BOUNDS[1] - BOUNDS[0]), float(rng.normal()))
    pool = opt.candidate_pool()
    assert pool.shape == (n_rand + n_local + 2 + n_local, D) and pool.dtype == torch.float64
    assert float(pool.min()) >= 0.0 and float(pool.max()) <= 1.0

    unit_X = torch.as_tensor(opt.to_unit(opt.X))
    order = np.argsort(-opt.Y)
    radius = 4.5 * scale  # chi(6) beyond 4.5 has probability ~0.3%
    share = n_local // top_k
    for i in order[:top_k]:  # each incumbent gets its share of close perturbations
        near = int((torch.linalg.norm(pool - unit_X[i], dim=-1) < radius).sum())
        assert near >= 0.9 * share
    worst = order[-1]
    assert int((torch.linalg.norm(pool - unit_X[worst], dim=-1) < radius).sum()) < 0.2 * share

    anchors_unit = torch.as_tensor(opt.to_unit(anchors))
    for a in anchors_unit:
        dist = torch.linalg.norm(pool - a, dim=-1)
        assert float(dist.min()) < 1e-12  # the anchor itself is a candidate
        assert int((dist < radius).sum()) >= 0.9 * n_local / 2

    # Fresh randomness on every call, same stream for equal seeds.
    assert not torch.equal(pool, opt.candidate_pool())


def test_refit_every_reuses_hyperparameters(monkeypatch):
    calls = []

    def counting_fit(mll, **kwargs):
        calls.append(mll.model.train_inputs[0].shape[0])
        return _fake_fit(mll)

    monkeypatch.setattr(bo_module, "fit_gpytorch_mll", counting_fit)
    opt = BayesianOptimizer(bounds=BOUNDS, seed=0, n_initial=2, refit_every=3, n_pool_random=32, n_pool_local=32)
    _run(opt, _sphere, 8)
    assert calls == [2, 5]  # fits at n=2 and n=5; n=3, 4, 6, 7 reuse the last fit
    ls = opt.model.covar_module.base_kernel.lengthscale
    assert torch.allclose(ls, torch.full_like(ls, 0.5))  # reused, not re-initialised
    assert opt.n_fits == 2


@pytest.mark.parametrize("cls", [BayesianOptimizer, TuRBO])
def test_fit_maxiter_caps_the_lbfgs_iterations_of_every_fit(cls, monkeypatch):
    """The cap reaches scipy's L-BFGS-B; without it the fit runs to convergence (more iterations)."""
    from botorch.optim import core

    iterations = []
    real_minimize = core.minimize_with_timeout

    def counting(*args, **kwargs):
        result = real_minimize(*args, **kwargs)
        iterations.append(((kwargs.get("options") or {}).get("maxiter"), result.nit))
        return result

    monkeypatch.setattr(core, "minimize_with_timeout", counting)
    for cap in (None, 3):
        iterations.clear()
        opt = cls(
            bounds=BOUNDS,
            seed=0,
            n_initial=4,
            fit_maxiter=cap,
            **({"n_pool_random": 64, "n_pool_local": 64} if cls is BayesianOptimizer else {}),
        )
        _run(opt, _sphere, 7)
        assert iterations, "no L-BFGS-B fit ran"
        if cap is None:
            assert (
                all(maxiter is None or maxiter > 3 for maxiter, _ in iterations)
                and max(nit for _, nit in iterations) > 3
            )
        else:
            assert all(maxiter == 3 and nit <= 3 for maxiter, nit in iterations)


def test_fit_failure_is_logged_and_bo_keeps_going(monkeypatch, caplog):
    def failing_fit(mll, **kwargs):
        raise ModelFittingError("All attempts to fit the model have failed.")

    monkeypatch.setattr(bo_module, "fit_gpytorch_mll", failing_fit)
    opt = BayesianOptimizer(bounds=BOUNDS, seed=0, n_initial=3, n_pool_random=64, n_pool_local=64)
    with caplog.at_level(logging.WARNING, logger="viptl.search.bo"):
        asks = _run(opt, _sphere, 5)
    assert opt.n_fit_failures == 2 and opt.model is not None
    assert all(np.all((x >= BOUNDS[0]) & (x <= BOUNDS[1])) for x in asks)
    assert any("fit failed" in r.getMessage() and "ModelFittingError" in r.getMessage() for r in caplog.records)
    # Unfitted hyper-parameters are the prior mode (BoTorch's initialisation).
    prior_mode = float(np.exp(np.sqrt(2) + 0.5 * np.log(D) - 3.0))
    ls = opt.model.covar_module.base_kernel.lengthscale
    assert torch.allclose(ls, torch.full_like(ls, prior_mode))


def test_bo_beats_random_search_on_a_smooth_function():
    """40 trials on a shifted, anisotropic quadratic in d=8, averaged over 3 seeds."""
    d, trials = 8, 40
    bounds = np.array([[-2.0] * d, [3.0] * d])
    centre = np.random.default_rng(123).uniform(-1.5, 2.5, d)
    weights = np.linspace(0.5, 2.0, d)
    f = functools.partial(quadratic, centre=centre, weights=weights)

    regret = {"bo": [], "random": []}
    for seed in range(3):
        bo = BayesianOptimizer(bounds=bounds, seed=seed, n_pool_random=1024, n_pool_local=1024, refit_every=5)
        rs = RandomSearch(bounds=bounds, seed=seed)
        _run(bo, f, trials)
        _run(rs, f, trials)
        regret["bo"].append(-bo.best[1])
        regret["random"].append(-rs.best[1])
    bo_mean, rs_mean = np.mean(regret["bo"]), np.mean(regret["random"])
    print(
        f"\nregret after {trials} trials, d={d}: BO {np.round(regret['bo'], 3)} (mean {bo_mean:.3f}), "
        f"random {np.round(regret['random'], 3)} (mean {rs_mean:.3f})"
    )
    assert all(b < r for b, r in zip(regret["bo"], regret["random"]))
    assert bo_mean < 0.25 * rs_mean
