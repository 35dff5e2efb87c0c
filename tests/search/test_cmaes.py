"""CMA-ES behind the ask/tell interface (viptl.search.cmaes), checked against optima known by construction."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest

from tests.search.helpers import assert_deterministic_by_seed, run_optimizer
from viptl.search.cmaes import CMAES, default_popsize

D = 6
#: A box that is not the unit cube, so the unit-cube mapping is exercised.
BOUNDS = np.stack([np.array([-1.0, 0.0, 2.0, -5.0, 0.1, 10.0]), np.array([1.0, 0.5, 4.0, 5.0, 0.2, 30.0])])
WIDTH = BOUNDS[1] - BOUNDS[0]
#: The optimum of the quadratic, inside the box (fractions 0.3 .. 0.8 of each range).
OPTIMUM = BOUNDS[0] + np.array([0.3, 0.7, 0.5, 0.8, 0.4, 0.6]) * WIDTH


def _quadratic(x: np.ndarray) -> float:
    """Maximum 0 at OPTIMUM; an ill-conditioned bowl (axis scales 1 .. 10) in unit-cube coordinates."""
    scale = np.geomspace(1.0, 10.0, D)
    return -float(np.sum((scale * (x - OPTIMUM) / WIDTH) ** 2))


def test_cmaes_converges_to_the_optimum_of_a_quadratic_inside_the_box():
    opt = CMAES(BOUNDS, seed=0, initial_points=BOUNDS[0] + 0.1 * WIDTH)
    asks = run_optimizer(opt, _quadratic, 900)
    assert all(np.all(x >= BOUNDS[0]) and np.all(x <= BOUNDS[1]) for x in asks)
    best, _ = opt.best
    np.testing.assert_allclose((best - OPTIMUM) / WIDTH, 0.0, atol=1e-3)  # within 0.1 % of every range
    assert opt.n_generations == (900 - 1) // opt.popsize and opt.describe()["restarts"] == 0


def test_cmaes_stays_in_the_box_and_finds_the_corner_when_the_optimum_lies_outside():
    """f increases along every coordinate beyond the upper bound: the constrained optimum is the upper corner.
    No proposal leaves the box (cma's BoundTransform), and the search ends up at the corner."""
    opt = CMAES(BOUNDS, seed=1, sigma0=0.2)
    asks = run_optimizer(opt, lambda x: float(np.sum((x - BOUNDS[0]) / WIDTH)), 400)
    asks = np.array(asks)
    assert np.all(asks >= BOUNDS[0]) and np.all(asks <= BOUNDS[1])
    np.testing.assert_allclose((opt.best[0] - BOUNDS[1]) / WIDTH, 0.0, atol=0.01)


def test_the_first_asks_are_the_initial_points_and_the_mean_starts_at_the_best_of_them():
    initial = BOUNDS[0] + np.array([[0.2] * D, [0.6] * D, [0.4] * D]) * WIDTH
    opt = CMAES(BOUNDS, seed=0, initial_points=initial, sigma0=0.05)
    for x, y in zip(initial, [1.0, 3.0, 2.0]):
        asked = opt.ask()
        np.testing.assert_array_equal(asked, x)
        opt.tell(asked, y)
    assert opt.es is None  # the initial points' values only place x0
    first = opt.ask()
    np.testing.assert_array_equal(opt.x0, initial[1])
    np.testing.assert_allclose(opt.mean(), initial[1])  # the best initial point
    assert opt.es.sigma == 0.05
    assert opt.popsize == default_popsize(D) == 4 + math.floor(3 * math.log(D))  # 9 at d = 6
    assert np.max(np.abs(opt.to_unit(first) - 0.6)) < 5 * 0.05  # a sample of N(x0, sigma0^2 C), C = I


def test_a_generation_is_told_to_cma_once_popsize_values_arrived_as_minus_the_values():
    opt = CMAES(BOUNDS, seed=2, popsize=4)
    asks = [opt.ask() for _ in range(4)]
    for x in asks[:3]:
        opt.tell(x, 0.0)
    assert opt.es.countiter == 0 and opt.n_generations == 0
    opt.tell(asks[3], 1.0)  # the one sample that stands out
    assert opt.es.countiter == 1 and opt.n_generations == 1
    # cma minimises: it was told -y, so the best it saw is the sample told +1.
    np.testing.assert_allclose(opt.es.best.f, -1.0)
    np.testing.assert_allclose(opt.es.best.x, opt.to_unit(asks[3]))


def test_a_point_told_that_differs_from_the_ask_is_the_point_cma_learns_from():
    """A resume tells the recorded point, which another machine may have proposed a few bits apart."""
    opt = CMAES(BOUNDS, seed=2, popsize=4)
    asks = [opt.ask() for _ in range(4)]
    told = [np.clip(x + 1e-9 * WIDTH, BOUNDS[0], BOUNDS[1]) for x in asks]
    for k, x in enumerate(told):
        opt.tell(x, float(k))
    assert opt.n_generations == 1
    np.testing.assert_allclose(opt.es.best.x, opt.to_unit(told[3]), rtol=0, atol=1e-12)
    assert np.max(np.abs(opt.es.best.x - opt.to_unit(asks[3]))) > 1e-10


def test_asks_beyond_a_generation_that_was_not_told_keep_sampling_the_same_distribution():
    """A failed trial before any success is asked but never told: the generation is then short of values
    and the next ask draws another sample instead of stopping."""
    opt = CMAES(BOUNDS, seed=3, popsize=4)
    asks = [opt.ask() for _ in range(6)]  # nothing told
    assert len({tuple(x) for x in asks}) == 6 and opt.n_generations == 0
    for x in asks[:4]:
        opt.tell(x, -float(np.sum(x**2)))
    assert opt.n_generations == 1


def test_flat_values_end_a_strategy_and_a_new_one_begins_at_the_best_observation():
    opt = CMAES(BOUNDS, seed=4, popsize=4)
    values = iter([0.0, 2.0, 0.0, 0.0])
    for _ in range(4):
        x = opt.ask()
        opt.tell(x, next(values))
    assert opt.n_restarts == 0
    for _ in range(4):  # a generation of equal values (every trial failed: one penalty) is tolerated once
        opt.tell(opt.ask(), -5.0)
    assert opt.n_restarts == 0
    for _ in range(4):  # a second one meets cma's tolflatfitness criterion
        opt.tell(opt.ask(), -5.0)
    assert opt.n_restarts == 1
    np.testing.assert_allclose(opt.mean(), opt.best[0])
    assert opt.es.sigma == opt.sigma0
    x = opt.ask()
    assert np.all(x >= BOUNDS[0]) and np.all(x <= BOUNDS[1])


def test_cmaes_is_deterministic_by_seed_and_leaves_the_global_numpy_rng_alone():
    np.random.seed(7)
    state = np.random.get_state()[1].copy()
    assert_deterministic_by_seed(lambda seed: CMAES(BOUNDS, seed=seed, popsize=4), _quadratic, 14)
    np.testing.assert_array_equal(np.random.get_state()[1], state)
    a = run_optimizer(CMAES(BOUNDS, seed=5), _quadratic, 10)
    np.random.seed(123)  # another global state must not change the proposals
    b = run_optimizer(CMAES(BOUNDS, seed=5), _quadratic, 10)
    np.testing.assert_array_equal(np.array(a), np.array(b))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"sigma0": 0.0}, "sigma0"),
        ({"sigma0": 0.5}, "sigma0"),
        ({"popsize": 1}, "popsize"),
        ({"popsize": 2.5}, "popsize"),
        ({"initial_points": np.full((1, D), 100.0)}, "inside bounds"),
    ],
)
def test_cmaes_argument_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CMAES(BOUNDS, seed=0, **kwargs)


def test_a_run_that_does_not_search_with_cmaes_does_not_import_cma():
    """cma loads matplotlib and scipy.stats (about a second): only a CMA-ES run should pay for it."""
    code = (
        "import sys, viptl.run.experiment, viptl.search.cmaes; "
        "print(sorted(m for m in ('cma', 'matplotlib') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
