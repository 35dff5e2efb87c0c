"""Tests for viptl.search.turbo: the trust-region state machine and the TuRBO-1 optimizer."""

from __future__ import annotations

import functools
import logging
import math

import numpy as np
import pytest
import torch
from botorch.exceptions.errors import ModelFittingError

import viptl.search.bo as bo_module
import viptl.search.turbo as turbo_module
from tests.search.helpers import assert_deterministic_by_seed
from tests.search.helpers import run_optimizer as _run
from viptl.search.random_search import RandomSearch
from viptl.search.turbo import TrustRegionState, TuRBO

pytestmark = pytest.mark.usefixtures("one_torch_thread")

D = 3
BOUNDS = np.array([[-2.0, 0.0, 10.0], [3.0, 1.0, 30.0]])


def quadratic(x: np.ndarray, centre: np.ndarray, weights: np.ndarray) -> float:
    """Negative weighted squared distance to ``centre``; maximum 0 at ``centre``."""
    return -float(np.sum(weights * (x - centre) ** 2))


def _f(x: np.ndarray) -> float:
    """Smooth test function on BOUNDS (optimum inside the box, coordinates scaled to their ranges)."""
    u = (x - BOUNDS[0]) / (BOUNDS[1] - BOUNDS[0])
    return quadratic(u, np.array([0.3, 0.6, 0.45]), np.ones(D))


def _assert_state(st: TrustRegionState, length: float, succ: int, fail: int, best: float) -> None:
    assert (st.length, st.success_counter, st.failure_counter, st.best_value) == (
        pytest.approx(length, abs=0, rel=1e-15),
        succ,
        fail,
        best,
    )


# ----------------------------------------------------------------------------- TrustRegionState
def test_trust_region_state_hand_computed_sequence():
    st = TrustRegionState(
        dim=2, length_init=0.8, length_min=0.1, length_max=1.6, success_tolerance=3, failure_tolerance=2
    )
    _assert_state(st, 0.8, 0, 0, -math.inf)
    assert not st.restart_needed and st.n_restarts == 0

    st.update(1.0)  # first value: recorded, neither success nor failure
    _assert_state(st, 0.8, 0, 0, 1.0)
    st.update(2.0)
    _assert_state(st, 0.8, 1, 0, 2.0)
    st.update(3.0)
    _assert_state(st, 0.8, 2, 0, 3.0)
    st.update(4.0)  # third success: length doubles, success counter resets
    _assert_state(st, 1.6, 0, 0, 4.0)
    for y in (5.0, 6.0, 7.0):  # three more: 3.2 would exceed length_max
        st.update(y)
    _assert_state(st, 1.6, 0, 0, 7.0)

    st.update(7.0)  # equal value: failure
    _assert_state(st, 1.6, 0, 1, 7.0)
    st.update(7.0069)  # 7.0069 <= 7 + 1e-3 * 7 = 7.007: a tiny improvement is a failure; 2nd failure halves
    _assert_state(st, 0.8, 0, 0, 7.0069)  # ... but still becomes the best value
    st.update(8.0)  # success
    _assert_state(st, 0.8, 1, 0, 8.0)
    st.update(0.0)  # a failure resets the success counter
    _assert_state(st, 0.8, 0, 1, 8.0)
    st.update(9.0)  # a success resets the failure counter
    _assert_state(st, 0.8, 1, 0, 9.0)

    expected = 0.8
    for _ in range(3):  # 0.8 -> 0.4 -> 0.2 -> 0.1: every 2 consecutive failures halve the length
        st.update(0.0)
        _assert_state(st, expected, 0, 1, 9.0)
        st.update(0.0)
        expected /= 2
        _assert_state(st, expected, 0, 0, 9.0)
    assert expected == 0.1 and not st.restart_needed  # length == length_min is not below it
    st.update(0.0)
    st.update(0.0)
    _assert_state(st, 0.05, 0, 0, 9.0)
    assert st.restart_needed

    st.reset()
    _assert_state(st, 0.8, 0, 0, -math.inf)
    assert not st.restart_needed and st.n_restarts == 1
    st.update(-5.0)  # first value after a restart: recorded only
    _assert_state(st, 0.8, 0, 0, -5.0)
    st.update(-4.996)  # -4.996 <= -5 + 1e-3 * 5 = -4.995: failure (relative rule uses |best|)
    _assert_state(st, 0.8, 0, 1, -4.996)
    st.update(-4.99)  # -4.99 > -4.996 + 0.004996 = -4.991004: success
    _assert_state(st, 0.8, 1, 0, -4.99)
    st.reset()
    assert st.n_restarts == 2


def test_trust_region_state_record_does_not_count():
    st = TrustRegionState(dim=2, success_tolerance=1, failure_tolerance=1)
    for y in (3.0, 1.0, 5.0, 2.0):
        st.record(y)
    _assert_state(st, 0.8, 0, 0, 5.0)
    st.update(5.0)  # compared with the recorded best: failure, which halves at tolerance 1
    _assert_state(st, 0.4, 0, 0, 5.0)


def test_trust_region_state_default_failure_tolerance():
    assert TrustRegionState(dim=3).failure_tolerance == 4
    assert TrustRegionState(dim=21).failure_tolerance == 21


# ----------------------------------------------------------------------------- defaults and validation
@pytest.mark.parametrize("d, fail_tol, n_cand", [(1, 4, 100), (3, 4, 300), (21, 21, 2100), (60, 60, 5000)])
def test_turbo_default_tolerances(d, fail_tol, n_cand):
    opt = TuRBO(bounds=np.array([[0.0] * d, [1.0] * d]), seed=0)
    assert opt.state.failure_tolerance == fail_tol == max(4, d)
    assert opt.n_candidates == n_cand == min(100 * d, 5000)
    assert (opt.n_initial, opt.state.length, opt.state.length_min, opt.state.length_max) == (10, 0.8, 0.5**7, 1.6)
    assert opt.state.success_tolerance == 3 and opt.n_restarts == 0 and opt.last_tr_bounds is None
    explicit = TuRBO(bounds=np.array([[0.0] * d, [1.0] * d]), seed=0, failure_tolerance=7, n_candidates=11)
    assert explicit.state.failure_tolerance == 7 and explicit.n_candidates == 11


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_initial": 0}, r"n_initial.*0"),
        ({"length_init": 0.0}, r"length_init.*0\.0"),
        ({"length_init": "big"}, r"length_init.*big"),
        ({"length_min": 0.8}, r"length_min.*0\.8"),
        ({"length_min": 1.0}, r"length_min.*1\.0"),
        ({"length_min": -0.1}, r"length_min.*-0\.1"),
        ({"length_max": 0.5}, r"length_max.*0\.5"),
        ({"length_max": math.inf}, r"length_max.*inf"),
        ({"success_tolerance": 0}, r"success_tolerance.*0"),
        ({"success_tolerance": 1.5}, r"success_tolerance.*1\.5"),
        ({"failure_tolerance": 0}, r"failure_tolerance.*0"),
        ({"failure_tolerance": -3}, r"failure_tolerance.*-3"),
        ({"n_candidates": 0}, r"n_candidates.*0"),
        ({"refit_every": 0}, r"refit_every.*0"),
        ({"seed": -1}, r"seed"),
    ],
)
def test_turbo_argument_validation(kwargs, match):
    kwargs = {"seed": 0, **kwargs}
    with pytest.raises(ValueError, match=match):
        TuRBO(bounds=BOUNDS, **kwargs)


def test_trust_region_state_validation():
    with pytest.raises(ValueError, match=r"length_min.*0\.9"):
        TrustRegionState(dim=2, length_min=0.9)
    with pytest.raises(ValueError, match=r"dim.*0"):
        TrustRegionState(dim=0)
    st = TrustRegionState(dim=2)
    with pytest.raises(ValueError, match="finite"):
        st.update(float("nan"))


def test_turbo_partial_factory_like_hydra():
    opt = functools.partial(TuRBO, n_initial=4, n_candidates=50)(bounds=BOUNDS.tolist(), seed=3)
    assert opt.n_initial == 4 and opt.n_candidates == 50 and opt.bounds.shape == (2, D)


# ----------------------------------------------------------------------------- behaviour
def test_initial_design_then_proposals_inside_trust_region_centred_on_best():
    n_init = 8
    opt = TuRBO(bounds=BOUNDS, seed=1, n_initial=n_init, n_candidates=300)
    init = np.stack(_run(opt, _f, n_init))
    assert opt.last_tr_bounds is None and opt.model is None  # still the initial design
    assert np.all((init >= BOUNDS[0]) & (init <= BOUNDS[1]))
    # A (scrambled) Sobol design of 8 points is stratified: one point in each 1/8 of every coordinate's range.
    bins = np.floor(opt.to_unit(init) * n_init).astype(int)
    for j in range(D):
        assert sorted(bins[:, j]) == list(range(n_init))
    # The initial design seeds the trust region's best value without counting.
    assert opt.state.best_value == max(opt.Y) and opt.state.success_counter == opt.state.failure_counter == 0

    for _ in range(8):
        length = opt.state.length
        x = opt.ask()
        u = opt.to_unit(x)
        lb, ub = opt.last_tr_bounds
        assert opt.last_tr_bounds.shape == (2, D)
        assert np.all(u >= lb - 1e-12) and np.all(u <= ub + 1e-12)
        assert np.all((x >= BOUNDS[0]) & (x <= BOUNDS[1]))
        # Independently: centre = best point so far of this restart (no restart happens here),
        # half side = length / 2 * lengthscale / geometric mean of lengthscales, clipped to the cube.
        centre = opt.to_unit(opt.X[np.argmax(opt.Y)])
        ls = opt.model.covar_module.base_kernel.lengthscale.detach().numpy().reshape(-1)
        half = 0.5 * length * ls / np.prod(ls) ** (1.0 / D)
        assert np.allclose(opt.last_tr_center, centre, atol=1e-12)
        assert np.allclose(lb, np.clip(centre - half, 0, 1), atol=1e-12)
        assert np.allclose(ub, np.clip(centre + half, 0, 1), atol=1e-12)
        assert np.prod(2 * half) == pytest.approx(length**D)  # volume length^d before clipping
        assert not np.allclose(u, centre)  # at least one coordinate was perturbed
        opt.tell(x, _f(x))
    assert opt.n_restarts == 0 and opt.model.train_inputs[0].shape == (n_init + 7, D)


@pytest.mark.parametrize("d, prob", [(4, 1.0), (40, 0.5)])
def test_candidates_perturb_each_coordinate_with_probability_min_1_20_over_d(d, prob):
    n = 2000
    opt = TuRBO(bounds=np.array([[0.0] * d, [1.0] * d]), seed=0, n_candidates=n)
    centre = torch.full((d,), 0.5, dtype=torch.float64)
    lb, ub = torch.full((d,), 0.3, dtype=torch.float64), torch.full((d,), 0.8, dtype=torch.float64)
    cand = opt.make_candidates(centre, lb, ub)
    assert cand.shape == (n, d) and cand.dtype == torch.float64
    assert bool((cand >= lb).all()) and bool((cand <= ub).all())
    changed = cand != centre
    assert bool(changed.any(dim=1).all())  # at least one coordinate per candidate
    assert float(changed.double().mean()) == pytest.approx(prob, abs=0.02)
    # Perturbed coordinates fill the trust region (mean of U(0.3, 0.8) is 0.55).
    assert float(cand[changed].mean()) == pytest.approx(0.55, abs=0.01)
    assert not torch.equal(cand, opt.make_candidates(centre, lb, ub))  # fresh randomness per call


def test_candidates_without_a_drawn_coordinate_get_exactly_one(monkeypatch):
    d, n = 5, 1000
    monkeypatch.setattr(turbo_module, "N_PERTURB_EXPECTED", 1e-12)  # no coordinate is ever drawn
    opt = TuRBO(bounds=np.array([[0.0] * d, [1.0] * d]), seed=0, n_candidates=n)
    centre = torch.full((d,), 0.5, dtype=torch.float64)
    cand = opt.make_candidates(centre, torch.full((d,), 0.2, dtype=torch.float64), torch.ones(d, dtype=torch.float64))
    changed = cand != centre
    assert bool((changed.sum(dim=1) == 1).all())
    counts = changed.sum(dim=0).numpy()  # the forced coordinate is uniform over all d, the last included
    assert np.all(np.abs(counts - n / d) < 0.25 * n / d)


def test_forced_restart_starts_a_new_design_and_forgets_old_data(caplog):
    n_init = 4
    opt = TuRBO(
        bounds=BOUNDS, seed=2, n_initial=n_init, length_init=0.8, length_min=0.5, failure_tolerance=1, n_candidates=200
    )
    first = np.stack(_run(opt, _f, n_init))
    global_best = opt.best
    x = opt.ask()
    assert opt.last_tr_bounds is not None
    opt.tell(x, -1e3)  # one failure halves 0.8 -> 0.4 < length_min
    assert opt.state.restart_needed and opt.n_restarts == 0

    with caplog.at_level(logging.INFO, logger="viptl.search.turbo"):
        x = opt.ask()
    assert opt.n_restarts == 1 and not opt.state.restart_needed
    assert opt.state.length == 0.8 and opt.state.best_value == -math.inf
    assert opt.last_tr_bounds is None and opt.model is None  # initial phase again
    assert any("restart" in r.getMessage().lower() and r.levelno == logging.INFO for r in caplog.records)

    second = [x]
    opt.tell(x, _f(x) - 100.0)  # the new restart's values are all worse than the global best
    for _ in range(n_init - 1):
        x = opt.ask()
        second.append(x)
        opt.tell(x, _f(x) - 100.0)
    second = np.stack(second)
    assert opt.last_tr_bounds is None
    assert np.all((second >= BOUNDS[0]) & (second <= BOUNDS[1]))
    assert not np.any(np.all(np.isclose(second[:, None, :], first[None]), axis=-1))  # a fresh design
    assert opt.state.best_value == max(_f(s) - 100.0 for s in second)
    assert opt.state.failure_counter == opt.state.success_counter == 0

    opt.ask()  # GP phase of the second restart
    gp_inputs = opt.model.train_inputs[0].numpy()
    assert gp_inputs.shape == (n_init, D)
    assert np.allclose(gp_inputs, opt.to_unit(second), atol=1e-12)  # only the new restart's data
    values = [_f(s) - 100.0 for s in second]
    assert np.allclose(opt.last_tr_center, opt.to_unit(second[int(np.argmax(values))]), atol=1e-12)
    # The global best is kept across restarts.
    assert opt.best[1] == global_best[1] and np.array_equal(opt.best[0], global_best[0])
    assert opt.n_observed == 2 * n_init + 1


def test_equal_seeds_give_identical_sequences_and_global_rng_is_untouched():
    kwargs = dict(bounds=BOUNDS, n_initial=4, n_candidates=200, failure_tolerance=1, length_min=0.3)
    opt_b = assert_deterministic_by_seed(lambda seed: TuRBO(seed=seed, **kwargs), _f, 12)
    assert opt_b.n_restarts >= 1  # the sequence covered a restart, whose design is seeded too


def test_fit_failure_is_logged_and_turbo_keeps_going(monkeypatch, caplog):
    def failing_fit(mll, **kwargs):
        raise ModelFittingError("All attempts to fit the model have failed.")

    monkeypatch.setattr(bo_module, "fit_gpytorch_mll", failing_fit)  # the shared fit of viptl.search.bo
    opt = TuRBO(bounds=BOUNDS, seed=0, n_initial=3, n_candidates=64)
    with caplog.at_level(logging.WARNING, logger="viptl.search.turbo"):
        asks = _run(opt, _f, 5)
    assert opt.n_fit_failures == 2 and opt.model is not None
    assert all(np.all((x >= BOUNDS[0]) & (x <= BOUNDS[1])) for x in asks)
    assert any("fit failed" in r.getMessage() and "ModelFittingError" in r.getMessage() for r in caplog.records)


def test_turbo_beats_random_search_on_a_smooth_function():
    """40 trials on a 4-d negative sphere with its optimum inside the box, 2 seeds vs 20 random searches."""
    d, trials = 4, 40
    bounds = np.array([[-2.0] * d, [3.0] * d])
    centre = np.random.default_rng(123).uniform(-1.5, 2.5, d)
    f = functools.partial(quadratic, centre=centre, weights=np.ones(d))

    random_regret = []
    for seed in range(20):
        rs = RandomSearch(bounds=bounds, seed=seed)
        _run(rs, f, trials)
        random_regret.append(-rs.best[1])
    median = float(np.median(random_regret))

    turbo_regret = []
    for seed in range(2):
        opt = TuRBO(bounds=bounds, seed=seed, n_initial=8)
        _run(opt, f, trials)
        turbo_regret.append(-opt.best[1])
    print(
        f"\nregret after {trials} trials, d={d}: TuRBO {np.round(turbo_regret, 4)}, "
        f"random median {median:.4f} (of {np.round(sorted(random_regret), 3)})"
    )
    assert all(r < 0.25 * median for r in turbo_regret)
