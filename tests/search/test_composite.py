"""The composite model: a shared-kernel GP over an objective's features, composed into the objective."""

from __future__ import annotations

import functools
import logging

import numpy as np
import pytest
import torch

from viptl.objectives.base import CompositeForm
from viptl.search.composite import CompositeGP
from viptl.search.random_search import RandomSearch
from viptl.search.seeded_turbo import SeededTuRBO

D, M = 8, 30


def _linear_problem(seed: int):
    """Features z = A x + b (m = 30) and a target reachable at x* inside the cube."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(M, D))
    b = rng.normal(size=M)
    return (lambda x: np.asarray(x) @ a.T + b), rng


def test_the_posterior_mean_recovers_a_linear_map_from_few_points():
    f, rng = _linear_problem(0)
    x = rng.uniform(size=(25, D))
    model = CompositeGP(x, f(x))
    test = rng.uniform(0.2, 0.8, size=(50, D))
    predicted = model.posterior_mean(test).numpy()
    # Relative to the features' spread over the cube, the prediction error is small.
    assert np.abs(predicted - f(test)).mean() < 0.05 * f(rng.uniform(size=(200, D))).std()
    # At the observations it interpolates (the simulator is deterministic: eta stays small).
    np.testing.assert_allclose(model.posterior_mean(x).numpy(), f(x), atol=0.02 * f(x).std())
    assert model.lengthscale.shape == (D,) and model.eta < 0.1


def test_lengthscales_follow_the_relevant_inputs():
    rng = np.random.default_rng(1)
    x = rng.uniform(size=(30, 4))
    z = np.stack([np.sin(3 * x[:, 0]), np.cos(3 * x[:, 0]) + 0.1 * x[:, 1], x[:, 0] ** 2], axis=1)  # x2, x3 irrelevant
    ls = CompositeGP(x, z).lengthscale.numpy()
    assert ls[0] < ls[2] and ls[0] < ls[3] and ls[1] < ls[2]


def test_samples_agree_with_the_posterior():
    f, rng = _linear_problem(2)
    x = rng.uniform(size=(12, D))
    z = f(x)
    z[:, 3] = 7.0  # a constant feature is predicted by its value, with no spread
    model = CompositeGP(x, z)
    far = rng.uniform(size=(40, D))
    gen = torch.Generator().manual_seed(0)
    draws = np.stack([model.sample(far, gen).numpy() for _ in range(300)])
    mean = model.posterior_mean(far).numpy()
    spread = draws.std(axis=0)
    assert np.abs(draws.mean(axis=0) - mean).max() < 4 * spread.max() / np.sqrt(300) + 1e-9
    np.testing.assert_array_equal(draws[:, :, 3], 7.0)
    # At an observation the sample is (almost) the observation.
    at = model.sample(x[:5], gen).numpy()
    np.testing.assert_allclose(at, z[:5], atol=0.05 * z.std())


@pytest.mark.parametrize("linear", [True, False])
def test_the_fit_follows_the_gradient_of_its_loss(linear):
    """The loss's analytic gradient equals its central finite differences; the fit ends where the loss is lower
    than at its start and at 200 random hyper-parameters, with a vanishing gradient in the free coordinates."""
    f, rng = _linear_problem(3)
    x = rng.uniform(size=(14, D))
    z = np.tanh(0.3 * f(x))
    model = CompositeGP(x, z, fit=False, linear=linear)
    n_theta = D + 1 + int(linear)
    theta = np.concatenate([np.log(rng.uniform(0.3, 2.0, D)), [np.log(1e-2)], [np.log(0.7)] if linear else []])
    loss, grad = model.negative_log_likelihood(theta)
    assert grad.shape == (n_theta,) and np.isfinite(loss)
    h = 1e-6
    numeric = [
        (model.negative_log_likelihood(theta + h * e)[0] - model.negative_log_likelihood(theta - h * e)[0]) / (2 * h)
        for e in np.eye(n_theta)
    ]
    np.testing.assert_allclose(grad, numeric, rtol=1e-5, atol=1e-6)

    fitted = CompositeGP(x, z, linear=linear)
    best = np.concatenate(
        [fitted.lengthscale.log().numpy(), [np.log(fitted.eta)], [np.log(fitted.linear)] if linear else []]
    )
    best_loss, best_grad = model.negative_log_likelihood(best)
    start = np.concatenate([np.full(D, np.log(float(CompositeGP(x, z, fit=False).lengthscale[0]))), [np.log(1e-3)]])
    start = np.concatenate([start, [0.0]]) if linear else start
    assert best_loss < model.negative_log_likelihood(start)[0]
    draws = np.concatenate(
        [
            rng.uniform(np.log(0.1), np.log(10.0), (200, D)),
            rng.uniform(np.log(1e-6), 0.0, (200, 1)),
            rng.uniform(np.log(1e-2), np.log(1e2), (200, int(linear))),
        ],
        axis=1,
    )
    assert best_loss <= min(model.negative_log_likelihood(t)[0] for t in draws)
    free = (best > np.log(1e-3) + 1e-6) & (best < np.log(1e3) - 1e-6)
    free[D] &= np.log(1e-6) + 1e-6 < best[D] < -1e-6
    assert np.abs(best_grad[free]).max() < 1e-3 * max(1.0, abs(best_loss))


def test_the_mean_value_and_its_gradient():
    """``mean_value`` is the form's value of the posterior mean, and its gradient that value's finite differences."""
    f, rng = _linear_problem(4)
    x = rng.uniform(size=(20, D))
    z = np.tanh(0.3 * f(x))
    z[:, 5] = 2.0  # a constant feature adds a constant to the value and nothing to its gradient
    model = CompositeGP(x, z)
    form = CompositeForm(target=np.tanh(0.3 * f(rng.uniform(size=D))), offset=0.3, weight=1.0 / M)
    points = torch.as_tensor(rng.uniform(0.1, 0.9, size=(6, D)))
    values, gradient = model.mean_value(form, points)
    np.testing.assert_allclose(values.numpy(), form.value(model.posterior_mean(points).numpy()), rtol=0, atol=1e-12)
    h = 1e-6
    for k in range(D):
        step = torch.zeros(D, dtype=torch.float64)
        step[k] = h
        numeric = (model.mean_value(form, points + step)[0] - model.mean_value(form, points - step)[0]) / (2 * h)
        np.testing.assert_allclose(gradient[:, k].numpy(), numeric.numpy(), rtol=1e-5, atol=1e-8)


def test_composite_model_validation():
    with pytest.raises(ValueError, match=r"inputs \(n, d\) and features \(n, m\)"):
        CompositeGP(np.zeros((3, 2)), np.zeros((4, 5)))
    with pytest.raises(ValueError, match="finite"):
        CompositeGP(np.zeros((3, 2)), np.full((3, 5), np.nan))
    with pytest.raises(ValueError, match="weight must be > 0"):
        CompositeForm(target=np.zeros(3), offset=0.0, weight=0.0)


def _seeded_run(f, rng, seed: int, n_trials: int, check=None, **options):
    """SeededTuRBO on value = -mean |f(x) - f(x*)| (m = M features), x* drawn from ``rng`` in [0.25, 0.75]^D,
    seeded by 30 perturbations of it ranked by value; ``check(opt, x, length)`` sees every
    trust-region proposal ``x`` and the side ``length`` its region was built with."""
    x_star = rng.uniform(0.25, 0.75, D)
    form = CompositeForm(target=f(x_star), offset=0.0, weight=1.0 / M)
    seeds = np.clip(x_star + rng.normal(0, 0.2, (30, D)), 0, 1)
    seeds = seeds[np.argsort(-form.value(f(seeds)))]
    opt = SeededTuRBO(
        bounds=np.stack([np.zeros(D), np.ones(D)]),
        seed=seed,
        seeds=seeds,
        n_warm=5,
        n_candidates=300,
        objective_form=form,
        **options,
    )
    for _ in range(n_trials):
        length, in_region = opt.state.length, not opt.in_initial_phase
        x = opt.ask()
        if check is not None and in_region:
            check(opt, x, length)
        z = f(x)
        opt.tell(x, float(form.value(z)), features=z)
    return opt, form


def _composite_run(model: str, seed: int, n_trials: int = 25, acquisition: str = "thompson"):
    """SeededTuRBO on value = -mean |tanh(0.3 (A x + b)) - t|, seeded by perturbations of x*, for ``model``."""
    f, rng = _linear_problem(10 + seed)
    f_nl = lambda x: np.tanh(0.3 * f(x))  # noqa: E731
    opt, form = _seeded_run(f_nl, rng, seed, n_trials, model=model, acquisition=acquisition)
    return opt, form, f_nl


@functools.lru_cache(maxsize=None)
def _scalar_best(seed: int) -> float:
    """The scalar model's best value on seed ``seed``'s problem: the baseline of both acquisitions' runs, computed
    once (a run is deterministic by seed; it is the slow one, ~15 s)."""
    scalar, _, _ = _composite_run("scalar", seed)
    return float(scalar.best[1])


@pytest.mark.parametrize("acquisition", ["thompson", "mean"])
def test_composite_beats_the_scalar_model_and_random_search_on_a_composite_problem(acquisition):
    """Over two problems the composite model's best is ahead of the scalar model's on average (a Thompson search's
    best varies from one problem to the next about as much as the two models differ on one), and ahead of random
    search and of its own warm start on each."""
    composite_best = []
    for seed in range(2):
        composite, form, f = _composite_run("composite", seed, acquisition=acquisition)
        rs = RandomSearch(bounds=composite.bounds, seed=seed)
        for _ in range(25):
            x = rs.ask()
            rs.tell(x, float(form.value(f(x))))
        assert composite.best[1] > rs.best[1]
        assert composite.best[1] > composite.Y[:5].max()  # it improved on its warm start
        assert composite.model_kind == "composite" and composite.n_fits > 0
        composite_best.append(float(composite.best[1]))
    assert np.mean(composite_best) > np.mean([_scalar_best(seed) for seed in range(2)])


@pytest.mark.parametrize("acquisition", ["thompson", "mean"])
def test_composite_is_deterministic_by_seed(acquisition):
    a, _, _ = _composite_run("composite", 0, n_trials=12, acquisition=acquisition)
    b, _, _ = _composite_run("composite", 0, n_trials=12, acquisition=acquisition)
    np.testing.assert_array_equal(a.X, b.X)
    c, _, _ = _composite_run("composite", 1, n_trials=12, acquisition=acquisition)
    assert not np.allclose(a.X[-1], c.X[-1])


def test_the_mean_step_stays_in_the_region_and_beats_the_candidates():
    """The mean acquisition's proposal lies in the trust region and is predicted no worse than every candidate."""
    opt, form, _ = _composite_run("composite", 0, n_trials=10, acquisition="mean")
    model = opt.fit_model()
    centre = opt.tr_center()
    low, high = opt.trust_region(model, centre)
    candidates = opt.make_candidates(centre, low, high)
    x = opt.select_candidate(model, candidates)
    assert torch.all(x >= low - 1e-12) and torch.all(x <= high + 1e-12)
    predicted = form.value(model.posterior_mean(x[None]).numpy())[0]
    assert predicted >= form.value(model.posterior_mean(candidates).numpy()).max() - 1e-9


def test_composite_without_a_form_models_the_value(caplog):
    seeds = np.random.default_rng(0).uniform(size=(5, 3))
    with caplog.at_level(logging.WARNING):
        opt = SeededTuRBO(bounds=np.stack([np.zeros(3), np.ones(3)]), seed=0, seeds=seeds, n_warm=2, model="composite")
    assert opt.model_kind == "scalar" and "gives no form" in caplog.text
    with pytest.raises(ValueError, match="model must be one of"):
        SeededTuRBO(bounds=np.stack([np.zeros(3), np.ones(3)]), seed=0, seeds=seeds, n_warm=2, model="pca")


def test_features_must_keep_their_length():
    opt = RandomSearch(bounds=np.stack([np.zeros(2), np.ones(2)]), seed=0)
    opt.tell(np.full(2, 0.5), 1.0, features=np.zeros(4))
    with pytest.raises(ValueError, match="one length"):
        opt.tell(np.full(2, 0.5), 1.0, features=np.zeros(5))
    with pytest.raises(ValueError, match="features must be finite"):
        opt.tell(np.full(2, 0.5), 1.0, features=np.array([np.inf, 0, 0, 0]))
    assert opt.F.shape == (1, 4)
    opt.tell(np.full(2, 0.5), 1.0)  # one observation without features: F is not defined
    assert opt.F is None


def test_between_refits_the_composite_model_keeps_its_hyperparameters():
    opt, _, _ = _composite_run("composite", 0, n_trials=8)
    fitted = opt.fit_model()
    opt.refit_every = 100  # no refit: the next model reuses every fitted hyper-parameter
    f, rng = _linear_problem(10)
    x = opt.ask()
    opt.tell(x, 0.0, features=np.tanh(0.3 * f(x)))
    reused = opt.fit_model()
    np.testing.assert_allclose(reused.lengthscale.numpy(), opt._composite_hyper["init_lengthscale"].numpy())
    assert reused.eta == pytest.approx(opt._composite_hyper["init_eta"])
    assert fitted.lengthscale.shape == reused.lengthscale.shape


# ----------------------------------------------------------------------------- freeze_lengthscale
BLIND = [6, 7]  # inputs no feature depends on


def _blind_run(seed: int, n_trials: int = 25, model: str = "composite", freeze: float | None = 1.0, check=None):
    """SeededTuRBO (mean acquisition) on value = -mean |sin(3 A x + b) - t| with A's columns BLIND zero: features
    that bend within the box along every input they depend on (as keypoints do along a waypoint)."""
    rng = np.random.default_rng(20 + seed)
    a = rng.normal(size=(M, D))
    a[:, BLIND] = 0.0
    b = rng.normal(size=M)
    f = lambda x: np.sin(3.0 * np.asarray(x) @ a.T + b)  # noqa: E731
    opt, form = _seeded_run(f, rng, seed, n_trials, check, model=model, acquisition="mean", freeze_lengthscale=freeze)
    return opt, form, f


@functools.lru_cache(maxsize=None)
def _recorded_run(seed: int, freeze: float | None = 1.0):
    """A run of :func:`_blind_run` with, per trust-region proposal, what the region was built from
    (the model's lengthscales, the length, the centre), the region, the frozen mask and the proposal."""
    records = []

    def record(opt, x, length):
        records.append(
            (
                opt.model.lengthscale.numpy().copy(),
                length,
                opt.last_tr_center.copy(),
                opt.last_tr_bounds.copy(),
                None if opt.last_frozen is None else opt.last_frozen.copy(),
                np.asarray(x).copy(),
            )
        )

    opt, form, f = _blind_run(seed, freeze=freeze, check=record)
    return opt, form, f, records


def test_the_region_freezes_the_inputs_no_feature_depends_on():
    """With the composite model, coordinates whose lengthscale exceeds 1 have no extent: every proposal
    keeps the centre's value there; the others span TuRBO's region, weighted over every coordinate.
    The ignored inputs are frozen in most proposals (once frozen, new trials tell the model nothing
    of them and their lengthscales drift back with the prior), the others in few, and the ignored
    inputs move far less than in TuRBO's region."""
    opt, _, _, records = _recorded_run(0)
    assert len(records) == 20
    for ls, length, centre, bounds, frozen, x in records:
        half = 0.5 * length * ls / np.exp(np.log(ls).mean())
        half[ls > 1.0] = 0.0
        np.testing.assert_array_equal(frozen, ls > 1.0)
        np.testing.assert_allclose(bounds[0], np.clip(centre - half, 0, 1), atol=1e-12)
        np.testing.assert_allclose(bounds[1], np.clip(centre + half, 0, 1), atol=1e-12)
        np.testing.assert_allclose(x[frozen], centre[frozen], atol=1e-12)
    seen = np.array([r[4] for r in records])
    assert np.all(seen[:, BLIND].mean(axis=0) >= 0.6)
    assert np.all(seen[:, [i for i in range(D) if i not in BLIND]].mean(axis=0) <= 0.2)
    assert opt.describe()["frozen_coordinates"] == [int(i) for i in np.flatnonzero(opt.last_frozen)]
    plain = _recorded_run(0, None)[0]
    # Both runs may reach the same end of the cube along an ignored input (then its extent is equal).
    frozen_extent, plain_extent = np.ptp(opt.X[5:, BLIND], axis=0), np.ptp(plain.X[5:, BLIND], axis=0)
    assert np.all(frozen_extent <= plain_extent) and frozen_extent.sum() < 0.8 * plain_extent.sum()


def test_without_the_option_or_with_a_scalar_model_nothing_is_frozen():
    plain = _recorded_run(0, None)[0]
    assert plain.last_frozen is None and "frozen_coordinates" not in plain.describe()
    scalar, _, _ = _blind_run(0, n_trials=8, model="scalar")
    assert scalar.model is not None and scalar.last_frozen is None  # a scalar GP's lengthscales are mostly its prior's


def test_freezing_is_deterministic_by_seed_and_beats_random_search():
    recorded, form, f, _ = _recorded_run(0)
    again, _, _ = _blind_run(0)
    np.testing.assert_array_equal(recorded.X, again.X)
    other, _, _ = _blind_run(1, n_trials=8)
    assert not np.allclose(other.X[-1], again.X[7])
    rs = RandomSearch(bounds=recorded.bounds, seed=0)
    for _ in range(25):
        x = rs.ask()
        rs.tell(x, float(form.value(f(x))))
    assert recorded.best[1] > rs.best[1] and recorded.best[1] > recorded.Y[:5].max()
