"""The proposal benchmark builds every GP search as run.py does, from ready candidates in place of the play."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.bo_proposal import Problem, build, run


@pytest.mark.parametrize("name", ["viptl", "viptl_paper", "lognei"])
def test_the_searches_started_from_a_warm_start_are_built_from_ready_candidates(name, one_torch_thread):
    problem = Problem(seed=0)
    optimizer = build(name, [], problem, seed=0)
    first = optimizer.ask()  # the first warm trial: the best-ranked candidate, the regression left out
    assert np.allclose(first, problem.candidates.waypoints[0].reshape(-1))


def test_a_regressed_first_trial_asked_for_explicitly_is_refused_with_the_reason(one_torch_thread):
    with pytest.raises(ValueError, match="regressed_seed=true needs the robot play"):
        build("viptl", ["optimizer.regressed_seed=true"], Problem(seed=0), seed=0)


def test_asks_are_timed_at_each_window_and_their_fit_measured(one_torch_thread):
    result = run("bo:optimizer.n_initial=3", 1, [2, 4], 1, seed=0)
    assert sorted(result["ask"]) == [2, 4] and all(s > 0 for s in result["ask"].values())
    assert result["fit"][2] == 0  # an initial design point: no model fitted
    assert 0 < result["fit"][4] <= result["ask"][4]  # a model-based ask: its fit is part of it
    assert result["points"].shape == (5, 21) and result["type"] == "BayesianOptimizer"
