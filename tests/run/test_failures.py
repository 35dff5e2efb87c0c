"""A failed trial is a recorded trial: the run goes on, the optimizer is told the worst value so far."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import compose_config, tiny
from viptl.backends.mujoco.backend import MujocoBackend
from viptl.objectives.keypoint import KeypointObjective
from viptl.run import failures
from viptl.run.experiment import run
from viptl.run.folder import read_features, read_trials
from viptl.search.random_search import RandomSearch


@pytest.fixture(scope="module", autouse=True)
def cached_artefacts(tmp_path_factory):
    """Build the tiny demo, play data and keypoint model first: play generation executes on the backend too."""
    run(compose_config([*tiny("random"), "trials=1", "logger=none"]), output_dir=tmp_path_factory.mktemp("warm"))


def _failing(monkeypatch, how: dict[int, str]) -> None:
    """Make trial k fail as ``how[k]``: "raise" in the backend, "diverge" in the simulation, "nan"/"inf" objectives,
    "objective" raising."""
    execute, objective = MujocoBackend.execute, KeypointObjective.__call__
    calls = {"execute": 0, "objective": 0}

    def patched_execute(self, trajectory):
        calls["execute"] += 1
        kind = how.get(calls["execute"])
        if kind == "raise":
            raise ConnectionError("arm not responding")
        rollout = execute(self, trajectory)
        if kind == "diverge":
            object.__setattr__(rollout, "sim_warnings", {"bad_qacc": 3, "contact_full": 1})
        return rollout

    def patched_objective(self, rollout):
        calls["objective"] += 1
        kind = how.get(calls["execute"])
        if kind == "objective":
            raise FloatingPointError("keypoints out of the image")
        value = objective(self, rollout)
        return {"nan": float("nan"), "inf": float("-inf")}.get(kind, value)

    monkeypatch.setattr(MujocoBackend, "execute", patched_execute)
    monkeypatch.setattr(KeypointObjective, "__call__", patched_objective)


def test_every_kind_of_failure_is_recorded_and_the_run_goes_on(tmp_path, monkeypatch):
    _failing(monkeypatch, {2: "raise", 3: "diverge", 4: "nan", 5: "objective", 7: "inf"})
    told = []
    original_tell = RandomSearch.tell

    def spy(self, x, y, features=None):
        told.append((np.array(x), y, None if features is None else np.array(features)))
        return original_tell(self, x, y, features=features)

    monkeypatch.setattr(RandomSearch, "tell", spy)
    best = run(compose_config([*tiny("random"), "trials=8", "logger=rerun"]), output_dir=tmp_path)

    rows = read_trials(tmp_path / "trials.csv")
    assert [r["status"] for r in rows] == ["ok", "error", "diverged", "nonfinite", "error", "ok", "nonfinite", "ok"]
    assert "ConnectionError: arm not responding" in rows[1]["error"] and "backend MujocoBackend" in rows[1]["error"]
    assert rows[2]["error"] == "the simulation diverged (bad_qacc x3)"
    assert rows[3]["error"] == "objective KeypointObjective returned nan" and np.isnan(rows[3]["objective"])
    assert "FloatingPointError: keypoints out of the image" in rows[4]["error"]
    assert rows[6]["objective"] == -np.inf
    # Every failure was told the worst value so far, with that trial's features.
    ok = [r for r in rows if r["status"] == "ok"]
    for k, row in enumerate(rows):
        if row["status"] != "ok":
            earlier = [r for r in rows[:k] if r["status"] == "ok"]
            assert row["told"] == min(r["objective"] for r in earlier)
            assert told[k][1] == row["told"]
            worst = min(range(k), key=lambda j: told[j][1])
            np.testing.assert_array_equal(told[k][2], told[worst][2])
        else:
            assert row["told"] == row["objective"] == told[k][1]
    assert [k for k, _ in read_features(tmp_path / "features.jsonl")] == list(range(1, 9))
    # Only successful trials can be the best; the failed ones still record what was measured.
    assert all(rows[-1]["best_trial"] == r["trial"] for r in ok if r["objective"] == max(o["objective"] for o in ok))
    assert not np.isnan(rows[2]["score"]) and np.isnan(rows[1]["score"]) and rows[1]["stable"] == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["failed_trials"] == 5 and best == summary["best_score"]
    assert json.loads((tmp_path / "run.json").read_text())["status"] == "complete"


def test_a_failure_before_any_success_is_not_told_and_the_next_point_is_proposed(tmp_path, monkeypatch):
    _failing(monkeypatch, {1: "raise", 2: "raise"})
    run(compose_config([*tiny("random"), "trials=4", "logger=none"]), output_dir=tmp_path)
    rows = read_trials(tmp_path / "trials.csv")
    assert [r["status"] for r in rows] == ["error", "error", "ok", "ok"]
    assert np.isnan(rows[0]["told"]) and np.isnan(rows[0]["best_trial"]) and rows[2]["best_trial"] == 3
    points = [tuple(v for k, v in r.items() if k.startswith("w")) for r in rows]
    assert len(set(points)) == 4  # no point proposed twice


def test_more_consecutive_failures_than_allowed_stop_the_run_with_the_last_error(tmp_path, monkeypatch):
    _failing(monkeypatch, {2: "raise", 3: "nan", 4: "raise", 5: "diverge"})
    with pytest.raises(
        failures.TooManyFailures,
        match=r"4 consecutive trials failed \(max_consecutive_failures=3\); the last, trial 5: the simulation diverged",
    ):
        run(
            compose_config([*tiny("random"), "trials=8", "max_consecutive_failures=3", "logger=none"]),
            output_dir=tmp_path,
        )
    assert len(read_trials(tmp_path / "trials.csv")) == 5
    meta = json.loads((tmp_path / "run.json").read_text())
    assert meta["status"] == "failed" and "trial 5" in meta["error"]


def test_the_failure_limit_is_checked():
    with pytest.raises(ValueError, match="max_consecutive_failures must be an integer >= 0"):
        failures.FailureCount(-1)
