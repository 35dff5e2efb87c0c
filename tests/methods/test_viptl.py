"""The default viptl optimizer: trust-region BO seeded by imagined candidates (SeededTuRBO)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from tests.search.helpers import (
    HIGH,
    LOW,
    assert_deterministic_by_seed,
    random_walk_play,
    run_optimizer,
    seeded_problem,
)
from viptl.methods.imagined import ImaginedTrajectories
from viptl.methods.viptl import ViPTLOptimizer
from viptl.methods.viptl_paper import ViPTLPaperOptimizer
from viptl.search.random_search import RandomSearch
from viptl.search.seeded_turbo import SeededTuRBO

pytestmark = pytest.mark.usefixtures("one_torch_thread")

D = 3
UNIT = np.array([[0.0] * D, [1.0] * D])
WAYPOINT_BOUNDS = np.stack([np.tile(LOW, 5), np.tile(HIGH, 5)])
SMALL_IMAGINED = ImaginedTrajectories(n_segments=4, segment_steps=5, n_imagined=200, n_top=12)


def _bowl(x: np.ndarray) -> float:
    """Maximum 0 at the centre of the waypoint box."""
    return -float(np.sum(((x - WAYPOINT_BOUNDS.mean(axis=0)) / (WAYPOINT_BOUNDS[1] - WAYPOINT_BOUNDS[0])) ** 2))


# ----------------------------------------------------------------------------- the seeded trust region
def test_warm_trials_are_the_seeds_then_the_region_starts_at_the_best_of_them():
    seeds = np.array([[0.2, 0.2, 0.2], [0.5, 0.5, 0.5], [0.8, 0.8, 0.8], [0.1, 0.9, 0.1]])
    opt = SeededTuRBO(UNIT, seed=0, seeds=seeds, n_warm=3, n_candidates=64)
    values = [1.0, 3.0, 2.0]
    for k in range(3):
        x = opt.ask()
        np.testing.assert_array_equal(x, seeds[k])
        opt.tell(x, values[k])
    assert opt.state.best_value == 3.0 and opt.state.failure_counter == 0  # warm values are only recorded
    x = opt.ask()
    np.testing.assert_allclose(opt.last_tr_center, seeds[1])
    assert np.all(x >= opt.last_tr_bounds[0]) and np.all(x <= opt.last_tr_bounds[1])
    side = opt.last_tr_bounds[1] - opt.last_tr_bounds[0]
    assert np.exp(np.log(side).mean()) == pytest.approx(0.4)  # length_init, lengthscale-weighted
    opt.tell(x, 0.0)
    assert opt.state.failure_counter == 1
    assert opt.restart_seeds == [1]


def _collapse(opt: SeededTuRBO) -> list[np.ndarray]:
    """Asks and tells a failure until the next restart has begun; returns the asks made."""
    asks = []
    restarts = opt.n_restarts
    while opt.n_restarts == restarts:
        x = opt.ask()
        asks.append(x)
        if opt.n_restarts == restarts:
            opt.tell(x, -10.0)
    return asks


def test_restarts_go_to_the_next_best_distinct_seed():
    # Seed 0 lies next to seed 1 (not distinct from it); 2 is far; 3 is far but unevaluated.
    seeds = np.array([[0.5, 0.5, 0.55], [0.5, 0.5, 0.5], [0.9, 0.1, 0.9], [0.1, 0.9, 0.1]])
    opt = SeededTuRBO(
        UNIT, seed=1, seeds=seeds, n_warm=3, length_init=0.4, length_min=0.2, failure_tolerance=1, n_candidates=64
    )
    for y in [1.0, 3.0, 0.5]:
        opt.tell(opt.ask(), y)
    assert opt.restart_order() == [1, 0, 2, 3]  # evaluated by value, then the rest by rank
    # 0.4 -> 0.2 -> 0.1 < length_min after two failures: restart. Seed 1 is the finished region, seed 0
    # is within 0.2 of it, so seed 2 (evaluated before) is next and is not run again.
    asks = _collapse(opt)
    assert len(asks) == 3 and opt.restart_seeds == [1, 2]
    np.testing.assert_allclose(opt.last_tr_center, seeds[2])
    assert opt.state.length == 0.4 and opt.state.best_value == 0.5
    assert np.abs(asks[-1] - seeds).max(axis=1).min() > 1e-9
    opt.tell(asks[-1], -10.0)
    # Next collapse: seed 3 was never run, so the restart's first trial is seed 3 itself.
    asks = _collapse(opt)
    np.testing.assert_array_equal(asks[-1], seeds[3])
    assert opt.restart_seeds == [1, 2, 3]
    opt.tell(asks[-1], -1.0)
    x = opt.ask()
    np.testing.assert_allclose(opt.last_tr_center, seeds[3])
    opt.tell(x, -10.0)
    # No distinct seed left: the region restarts around the best observation (seed 1).
    _collapse(opt)
    assert opt.restart_seeds[-1] == -1
    np.testing.assert_allclose(opt.last_tr_center, seeds[1])


def test_unevaluated_seeds_inside_the_region_are_thompson_candidates():
    seeds = np.array([[0.5, 0.5, 0.5], [0.9, 0.1, 0.9], [0.52, 0.5, 0.5], [0.1, 0.9, 0.1]])
    opt = SeededTuRBO(UNIT, seed=0, seeds=seeds, n_warm=2, n_candidates=16, n_seed_samples=8, seed_scale=0.3)
    run_optimizer(opt, lambda x: -float(np.sum(x**2)), 2)
    centre = torch.as_tensor(seeds[0])
    lb, ub = centre - 0.2, centre + 0.2
    cand = opt.make_candidates(centre, lb, ub).numpy()
    assert cand.shape == (16 + 1 + 8, D)  # seed 2 is inside and new; seeds 0 and 1 were run; seed 3 is outside
    np.testing.assert_allclose(cand[16], seeds[2])
    assert np.all(cand >= lb.numpy()) and np.all(cand <= ub.numpy())


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"n_warm": 0}, "n_warm"),
        ({"n_warm": 5}, "n_warm"),
        ({"failure_tolerance": 0}, "failure_tolerance"),
        ({"failure_tolerance": None}, "failure_tolerance"),
        ({"length_min": 0.5}, "length_min"),
        ({"n_seed_samples": -1}, "n_seed_samples"),
        ({"seed_scale": 0.0}, "seed_scale"),
        ({"acquisition": "ei"}, "acquisition"),
        ({"acquisition": "ucb"}, "acquisition"),
        ({"seeds": np.full((2, D), 2.0)}, "inside bounds"),
        ({"seeds": np.zeros((2, D + 1))}, "seeds"),
    ],
)
def test_seeded_turbo_argument_validation(kwargs, match):
    args = {"seeds": np.full((4, D), 0.5), "n_warm": 2, **kwargs}
    with pytest.raises(ValueError, match=match):
        SeededTuRBO(UNIT, seed=0, **args)


# ----------------------------------------------------------------------------- the viptl options
def _viptl(seed: int) -> ViPTLOptimizer:
    return ViPTLOptimizer(
        WAYPOINT_BOUNDS,
        seed=seed,
        warm_start=random_walk_play(),
        imagined=SMALL_IMAGINED,
        n_warm=4,
        n_candidates=128,
        n_pool_candidates=32,
        regressor_steps=200,
        regressed_phases=[],
    )


def _paper(seed: int) -> ViPTLPaperOptimizer:
    return ViPTLPaperOptimizer(
        WAYPOINT_BOUNDS,
        seed=seed,
        warm_start=random_walk_play(),
        imagined=SMALL_IMAGINED,
        n_warm=4,
        n_initial=4,
        n_pool_random=128,
        n_pool_local=64,
        n_pool_candidates=64,
    )


@pytest.mark.parametrize("make", [_viptl, _paper], ids=["viptl", "viptl_paper"])
def test_viptl_options_are_deterministic_by_seed(make):
    opt = assert_deterministic_by_seed(make, _bowl, 9)
    imagined = opt.candidates.waypoints.reshape(len(opt.candidates.waypoints), -1)
    if isinstance(opt, ViPTLOptimizer):  # the regressed skill first, then the best imagined candidates
        np.testing.assert_allclose(opt.X[:4], opt.seeds[:4])
        np.testing.assert_allclose(opt.X[1], imagined[0])
    else:
        np.testing.assert_allclose(opt.X[:4], imagined[:4])


def test_viptl_records_its_warm_start_and_region(tmp_path):
    opt = _viptl(0)
    run_optimizer(opt, _bowl, 6)
    summary = opt.describe()
    assert summary["warm_start"]["segment_steps"] == 5 and summary["n_warm"] == 4
    assert summary["restarts"] == 0 and summary["restart_seeds"] == [opt.restart_order()[0]]
    assert summary["model"] == "scalar" and summary["acquisition"] == "mean"  # no objective form: the scalar GP
    (path,) = opt.save_artifacts(tmp_path)
    with np.load(path) as saved:
        assert int(saved["segment_steps"]) == 5 and int(saved["n_warm"]) == 3  # the regressed skill, then 3 candidates


def test_the_first_warm_trial_is_the_regressed_skill(tmp_path):
    """The first trial is Direct Imitation's skill fitted over every cycle of the demo
    (``waypoints_from="cycles"``, same network seed and steps); the imagined candidates follow in
    rank order."""
    from viptl.methods.direct import DirectImitation

    data = random_walk_play()
    opt = ViPTLOptimizer(
        WAYPOINT_BOUNDS,
        seed=0,
        warm_start=data,
        imagined=SMALL_IMAGINED,
        n_warm=4,
        n_candidates=128,
        regressor_steps=200,
        regressed_phases=[],
    )
    direct = DirectImitation(WAYPOINT_BOUNDS, seed=0, warm_start=data, steps=200, waypoints_from="cycles")
    first = opt.ask()
    np.testing.assert_allclose(first, direct.ask())
    opt.tell(first, -1.0)
    np.testing.assert_allclose(opt.ask(), opt.candidates.waypoints[0].reshape(-1))
    summary = opt.describe()
    assert summary["regressed_seed"]["train_frames"] > 0 and summary["regressed_seed"]["waypoints_from"] == "cycles"
    assert summary["n_warm"] == 4
    (path,) = opt.save_artifacts(tmp_path)
    with np.load(path) as saved:
        assert int(saved["n_warm"]) == 3  # imagined candidates among the warm trials
    without = ViPTLOptimizer(
        WAYPOINT_BOUNDS,
        seed=0,
        warm_start=data,
        imagined=SMALL_IMAGINED,
        n_warm=4,
        n_candidates=128,
        regressed_seed=False,
    )
    np.testing.assert_allclose(without.ask(), opt.candidates.waypoints[0].reshape(-1))
    with pytest.raises(ValueError, match="regressed_seed=true needs the robot play"):
        ViPTLOptimizer(WAYPOINT_BOUNDS, seed=0, warm_start=opt.candidates, n_warm=4)


def test_the_regressed_skill_is_tried_at_shifted_phases_next():
    """regressed_phases: the warm trials after the regressed skill are it moved along its own motion by
    each shift, in order (checked against the motion's spline sampled at the shifted phases), then the
    imagined candidates; the list is cut to the warm trials there are."""
    from viptl.policy.waypoints import periodic_curve

    data = random_walk_play()
    opt = ViPTLOptimizer(
        WAYPOINT_BOUNDS,
        seed=0,
        warm_start=data,
        imagined=SMALL_IMAGINED,
        n_warm=4,
        n_candidates=128,
        regressor_steps=200,
        regressed_phases=[0.1, -0.2],
    )
    asked = [opt.ask() for _ in range(4)]
    for x in asked:
        opt.tell(x, -1.0)
    regressed = asked[0].reshape(5, 3)
    # The motion through the regressed waypoints, densely: drift-free loop + drift, one sample per 1/400 period.
    loop, shift = periodic_curve(regressed, 400)

    def motion(phase):
        return loop[int(round(phase * 400)) % 400] + phase * shift

    fractions = np.arange(5) / 4
    for x, delta in zip(asked[1:3], (0.1, -0.2)):
        expected = np.clip(
            np.stack([motion(f + delta) for f in fractions]), WAYPOINT_BOUNDS[0, :3], WAYPOINT_BOUNDS[1, :3]
        )
        np.testing.assert_allclose(x.reshape(5, 3), expected, atol=1e-9)
    np.testing.assert_allclose(asked[3], opt.candidates.waypoints[0].reshape(-1))
    assert opt.describe()["regressed_seed"]["phases"] == [0.1, -0.2]
    short = ViPTLOptimizer(
        WAYPOINT_BOUNDS,
        seed=0,
        warm_start=data,
        imagined=SMALL_IMAGINED,
        n_warm=2,
        n_candidates=128,
        regressor_steps=200,
        regressed_phases=[0.1, -0.2],
    )
    assert short.describe()["regressed_seed"]["phases"] == [0.1]
    with pytest.raises(ValueError, match="regressed_phases"):
        ViPTLOptimizer(
            WAYPOINT_BOUNDS, seed=0, warm_start=data, imagined=SMALL_IMAGINED, n_warm=4, regressed_phases=[0.5]
        )


def test_viptl_needs_its_warm_start():
    with pytest.raises(ValueError, match="optimizer=viptl needs"):
        ViPTLOptimizer(WAYPOINT_BOUNDS, seed=0)
    with pytest.raises(ValueError, match="n_top"):
        ViPTLOptimizer(WAYPOINT_BOUNDS, seed=0, warm_start=random_walk_play(), imagined=SMALL_IMAGINED, n_warm=13)
    with pytest.raises(ValueError, match="same box"):
        ViPTLOptimizer(np.stack([np.arange(15.0), np.arange(15.0) + 1]), seed=0, warm_start=random_walk_play())


# ----------------------------------------------------------------------------- search quality
BENCH_SEEDS = (0, 1, 2)
BENCH_TRIALS = 50


def _warm_best(seed: int, n_warm: int = 10) -> float:
    """Best value among the n_warm top-ranked candidates of seeded_problem(seed) (what the warm trials reach)."""
    f, candidates, _ = seeded_problem(seed)
    return max(f(w.reshape(-1)) for w in candidates.waypoints[:n_warm])


@pytest.mark.slow
def test_viptl_beats_random_search_and_its_warm_start_on_a_seeded_problem():
    """50 trials on the seeded 21-D problem (optimum near the candidates), seeds 0-2 (~25 s on one
    idle core, ~55 s on a busy one).

    The GP refits every 10 trials and Thompson sampling draws 1000 candidates (defaults: every
    trial, 2100 at d = 21), to keep the test short; with 512 the search stalls on seed 1. This test guards
    the search, not a ranking against the paper's.
    """
    best, random_best = [], []
    for seed in BENCH_SEEDS:
        f, candidates, bounds = seeded_problem(seed)
        opt = ViPTLOptimizer(
            bounds, seed=seed, warm_start=candidates, n_candidates=1000, refit_every=10, regressed_seed=False
        )
        run_optimizer(opt, f, BENCH_TRIALS)
        rs = RandomSearch(bounds, seed=seed)
        run_optimizer(rs, f, BENCH_TRIALS)
        best.append(opt.best[1])
        random_best.append(rs.best[1])
    warm = [_warm_best(s) for s in BENCH_SEEDS]
    print(
        f"\nbest after {BENCH_TRIALS} trials: viptl {np.round(best, 4)}, best warm candidate {np.round(warm, 4)}, "
        f"random {np.round(random_best, 4)}"
    )
    assert np.all(np.array(best) > 0.2 * np.array(random_best))  # regret 5x below random search's, every seed
    assert np.all(np.array(best) > np.array(warm))  # the search goes on after its warm start


def test_the_search_points_are_the_candidates_waypoints_flattened():
    from viptl.methods.imagined import ImaginedCandidates, imagine_for_bounds

    rng = np.random.default_rng(0)
    ready = ImaginedCandidates(
        waypoints=rng.uniform(LOW, HIGH, (12, 3, 3)),
        distances=np.arange(12.0),
        segments=np.zeros((12, 2), int),
        displacement=0.01,
        d_seg=0.002,
        n_imagined=50,
        n_dead_ends=0,
        segment_steps=3,
    )
    bounds = np.stack([np.tile(LOW, 3), np.tile(HIGH, 3)])
    assert imagine_for_bounds(bounds, ready, ImaginedTrajectories(), 0, "viptl") is ready
    assert ready.points.shape == (12, 9) and ready.points.dtype == np.float64
    np.testing.assert_array_equal(ready.points, ready.waypoints.reshape(12, 9))
    with pytest.raises(ValueError, match=r"\(C, 4, 3\)"):
        imagine_for_bounds(np.stack([np.tile(LOW, 4), np.tile(HIGH, 4)]), ready, ImaginedTrajectories(), 0, "viptl")


def test_viptl_freezes_what_its_model_does_not_see_by_default():
    """optimizer=viptl's trust region freezes coordinates of lengthscale > 1 (composite model;
    tests/search/test_composite.py tests the rule); None restores TuRBO's region."""
    assert _viptl(0).freeze_lengthscale == 1.0
    plain = ViPTLOptimizer(
        WAYPOINT_BOUNDS,
        seed=0,
        warm_start=random_walk_play(),
        imagined=SMALL_IMAGINED,
        n_warm=4,
        regressor_steps=200,
        regressed_phases=[],
        freeze_lengthscale=None,
    )
    assert plain.freeze_lengthscale is None
    with pytest.raises(
        ValueError, match=r"optimizer.freeze_lengthscale must be > 0, got 0.0"
    ):  # before any warm-start work
        ViPTLOptimizer(WAYPOINT_BOUNDS, seed=0, warm_start=None, freeze_lengthscale=0.0)
