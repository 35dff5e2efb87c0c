"""optimizer=cmaes and optimizer=lognei start from viptl's warm start: the same first trials, then their own search."""

from __future__ import annotations

import csv
import inspect
import json

import numpy as np
import pytest

from tests.conftest import compose_config, tiny
from tests.search.helpers import HIGH, LOW, random_walk_play, run_optimizer
from viptl.methods.direct import DirectImitation
from viptl.methods.imagined import ImaginedTrajectories
from viptl.methods.viptl import ViPTLOptimizer
from viptl.methods.warm_started import WarmStartedCMAES, WarmStartedLogNEI
from viptl.run.experiment import run

pytestmark = pytest.mark.usefixtures("one_torch_thread")

WAYPOINT_BOUNDS = np.stack([np.tile(LOW, 5), np.tile(HIGH, 5)])
SMALL_IMAGINED = ImaginedTrajectories(n_segments=4, segment_steps=5, n_imagined=200, n_top=12)
WARM = {"imagined": SMALL_IMAGINED, "n_warm": 4, "regressor_steps": 200, "regressed_phases": [0.05]}
CHEAP_LOGNEI = {"num_restarts": 2, "raw_samples": 64, "mc_samples": 64}


def _bowl(x: np.ndarray) -> float:
    """Maximum 0 at the centre of the waypoint box."""
    centre = WAYPOINT_BOUNDS.mean(axis=0)
    return -float(np.sum(((x - centre) / (WAYPOINT_BOUNDS[1] - WAYPOINT_BOUNDS[0])) ** 2))


def _cmaes(seed: int = 0, **kwargs) -> WarmStartedCMAES:
    return WarmStartedCMAES(WAYPOINT_BOUNDS, seed=seed, warm_start=random_walk_play(), **{**WARM, **kwargs})


def _lognei(seed: int = 0, **kwargs) -> WarmStartedLogNEI:
    return WarmStartedLogNEI(
        WAYPOINT_BOUNDS, seed=seed, warm_start=random_walk_play(), **{**WARM, **CHEAP_LOGNEI, **kwargs}
    )


@pytest.mark.parametrize("make", [_cmaes, _lognei], ids=["cmaes", "lognei"])
def test_the_first_trials_are_viptls_warm_trials(make):
    """The regressed skill (Direct Imitation over every cycle, same seed and steps), its phase variant, then
    the best imagined candidates: what optimizer=viptl runs first, built from the same inputs and seed."""
    data = random_walk_play()
    viptl = ViPTLOptimizer(WAYPOINT_BOUNDS, seed=0, warm_start=data, n_candidates=64, **WARM)
    expected = [viptl.ask() for _ in range(4)]
    opt = make()
    asked = []
    for k in range(4):
        x = opt.ask()
        asked.append(x)
        opt.tell(x, -float(k))
    np.testing.assert_array_equal(np.array(asked), np.array(expected))
    direct = DirectImitation(WAYPOINT_BOUNDS, seed=0, warm_start=data, steps=200, waypoints_from="cycles")
    np.testing.assert_allclose(asked[0], direct.ask())  # independent of viptl: Direct Imitation's own skill
    np.testing.assert_allclose(asked[2], opt.warm.candidates.points[0])  # after the one phase variant
    np.testing.assert_allclose(asked[3], opt.warm.candidates.points[1])


def test_cmaes_starts_at_the_best_warm_trial_with_sigma0_of_the_box():
    opt = _cmaes(sigma0=0.05)
    values = [-3.0, -1.0, -2.0, -4.0]  # the phase variant is best
    warm = []
    for y in values:
        x = opt.ask()
        warm.append(x)
        opt.tell(x, y)
    first = opt.ask()
    np.testing.assert_array_equal(opt.x0, warm[1])
    np.testing.assert_allclose(opt.mean(), warm[1], atol=1e-12)  # on the box's faces too (x at its lower bound)
    assert opt.es.sigma == 0.05 and opt.popsize == 4 + int(3 * np.log(15))  # cma's default at d = 15
    assert np.max(np.abs(opt.to_unit(first) - opt.to_unit(warm[1]))) < 5 * 0.05


def test_lognei_fits_the_warm_trials_and_looks_first_at_the_candidates_not_run_yet():
    opt = _lognei()
    run_optimizer(opt, _bowl, 4)
    starts = opt.unevaluated_starts().numpy()
    assert len(starts) == len(opt.warm.points) - 4  # all but the regressed skill, its variant, 2 candidates
    np.testing.assert_allclose(starts, opt.warm.points[4:])
    x = opt.ask()
    assert opt.model.train_inputs[0].shape == (4, 15)  # the warm trials' observations
    assert np.all(x >= WAYPOINT_BOUNDS[0]) and np.all(x <= WAYPOINT_BOUNDS[1])


@pytest.mark.parametrize("make", [_cmaes, _lognei], ids=["cmaes", "lognei"])
def test_they_record_the_warm_start_as_viptl_does(make, tmp_path):
    opt = make()
    run_optimizer(opt, _bowl, 5)
    summary = opt.describe()
    assert summary["warm_start"]["segment_steps"] == 5 and summary["n_warm"] == 4
    assert summary["regressed_seed"]["phases"] == [0.05]
    (path,) = opt.save_artifacts(tmp_path)
    with np.load(path) as saved:
        assert path.name == "imagined_candidates.npz" and int(saved["n_warm"]) == 2  # two warm trials were imagined


def test_their_warm_start_keys_and_defaults_are_viptls():
    viptl = inspect.signature(ViPTLOptimizer).parameters
    for cls in (WarmStartedCMAES, WarmStartedLogNEI):
        own = inspect.signature(cls).parameters
        for key in ("warm_start", "imagined", "n_warm", "regressed_seed", "regressor_steps", "regressed_phases"):
            assert own[key].default == viptl[key].default, (cls.__name__, key)


@pytest.mark.parametrize(
    ("make", "kwargs", "match"),
    [
        (WarmStartedCMAES, {"sigma0": 0.0}, "sigma0"),
        (WarmStartedCMAES, {"popsize": 1}, "popsize"),
        (WarmStartedLogNEI, {"num_restarts": 0}, "num_restarts"),
        (WarmStartedCMAES, {"n_warm": 0}, "n_warm"),
        (WarmStartedLogNEI, {"regressed_phases": [0.5]}, "regressed_phases"),
    ],
)
def test_bad_settings_fail_before_the_warm_starts_work(make, kwargs, match):
    with pytest.raises(ValueError, match=match):  # warm_start=None would fail only after them
        make(WAYPOINT_BOUNDS, seed=0, warm_start=None, **kwargs)


@pytest.mark.parametrize("make", [WarmStartedCMAES, WarmStartedLogNEI], ids=["cmaes", "lognei"])
def test_they_need_the_warm_start(make):
    with pytest.raises(ValueError, match=f"optimizer={make.option} needs"):
        make(WAYPOINT_BOUNDS, seed=0)


# ----------------------------------------------------------------------------- through run.py's run()
def _rows(folder) -> list[dict]:
    """trials.csv as text cells, without the wall-time columns."""
    with open(folder / "trials.csv", newline="") as f:
        return [{k: v for k, v in r.items() if k not in ("seconds", "propose_seconds")} for r in csv.DictReader(f)]


@pytest.mark.parametrize(
    ("optimizer", "extra"),
    [("cmaes", ["optimizer.popsize=2"]), ("lognei", [])],  # popsize 2: the resume falls between two generations
    ids=["cmaes", "lognei"],
)
def test_a_run_warm_starts_like_viptl_and_resumes_to_the_run_that_never_stopped(optimizer, extra, tmp_path):
    """Two warm trials (tiny n_warm), then the search; a run stopped after 4 trials and resumed to 6 is the run
    of 6, row for row (the search replayed from trials.csv)."""
    common = [*tiny(optimizer), *extra, "logger=none"]
    cache = tmp_path / "cache"
    viptl = tmp_path / "viptl"
    run(compose_config([*tiny("viptl"), "trials=2", "logger=none"], cache_dir=cache), output_dir=viptl)
    stopped = tmp_path / "stopped"
    run(compose_config([*common, "trials=4"], cache_dir=cache), output_dir=stopped)
    param = [k for k in _rows(stopped)[0] if k.startswith("w")]
    assert [[r[k] for k in param] for r in _rows(stopped)[:2]] == [[r[k] for k in param] for r in _rows(viptl)]
    run(compose_config([*common, "trials=6", f"resume={stopped}"], cache_dir=cache))
    straight = tmp_path / "straight"
    run(compose_config([*common, "trials=6"], cache_dir=cache), output_dir=straight)
    assert _rows(stopped) == _rows(straight) and len(_rows(straight)) == 6
    summary = json.loads((straight / "summary.json").read_text())
    assert summary["optimizer_state"]["n_warm"] == 2 and "warm_start" in summary["optimizer_state"]
    if optimizer == "cmaes":
        assert summary["optimizer_state"]["generations"] == 2  # trials 3-4 and 5-6
    else:
        assert summary["optimizer_state"]["fits"] == 4
    assert (straight / "imagined_candidates.npz").exists()
