"""The paper's other baselines end to end: Direct Imitation (1x, 2x), MBIL and the twentybn objective, through run()."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import compose_config, tiny
from viptl.run.experiment import run
from viptl.run.folder import read_trials

SMALL = {
    "direct": ["optimizer.steps=50"],
    "direct_2x": ["optimizer.steps=50"],
    "mbil": ["optimizer.fit_steps=50", "optimizer.update_steps=10", "optimizer.n_candidates=500"],
}


def _method(method: str) -> list[str]:
    return [*tiny(method), *SMALL[method]]


@pytest.mark.parametrize("task", ["wiping", "rope", "stirring", "sweeping"])
@pytest.mark.parametrize("method", list(SMALL))
def test_the_baselines_run_on_every_task_and_write_the_same_run_folder(method, task, tmp_path, one_torch_thread):
    run(compose_config([*_method(method), f"task={task}", "trials=3"]), output_dir=tmp_path)
    rows = read_trials(tmp_path / "trials.csv")
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
    assert all(
        0 <= r["score"] <= 1 and np.isfinite(r["effect"]) for r in rows
    )  # scored and effect measured like every method
    assert summary["best_score"] is not None and summary["best_success"] in (True, False)
    params = [[v for k, v in r.items() if k.startswith("w")] for r in rows]
    if method.startswith("direct"):
        assert summary["optimizer"] == "DirectImitation" and summary["optimizer_state"]["data_scale"] == (
            2 if method == "direct_2x" else 1
        )
        assert len(params[0]) == 3 * (5 if task == "stirring" else 7)  # L waypoints of the task
        assert all(p == params[0] for p in params)  # a fixed network: the same skill at every trial
        assert (tmp_path / "best_policy.npz").exists()
        frames = summary["optimizer_state"]["play_frames"]
        assert frames == (2 if method == "direct_2x" else 1) * 21  # 2 s of play at 10 fps (+1), once or twice
    else:
        assert summary["optimizer"] == "MBILController" and params == [
            [],
            [],
            [],
        ]  # closed loop: no searched parameters
        assert [p.name for p in sorted((tmp_path / "episodes").iterdir())] == [f"trial_000{k}.npz" for k in (1, 2, 3)]
        assert len(summary["optimizer_state"]["trial_error"]) == 3
        assert not (tmp_path / "best_policy.npz").exists()
        from viptl.cli.replay import replay

        with pytest.raises(ValueError, match="closed-loop"):  # nothing to replay: said so, not a missing-file error
            replay(tmp_path)
    assert (tmp_path / "recording.rrd").stat().st_size > 0


def test_a_resumed_mbil_run_replays_its_updates_and_continues_exactly(tmp_path, one_torch_thread):
    whole, part = tmp_path / "whole", tmp_path / "part"
    run(compose_config([*_method("mbil"), "trials=4"]), output_dir=whole)
    run(compose_config([*_method("mbil"), "trials=2"]), output_dir=part)
    run(compose_config([*_method("mbil"), "trials=4", f"resume={part}"]), output_dir=part)
    a, b = read_trials(whole / "trials.csv"), read_trials(part / "trials.csv")
    assert [r["objective"] for r in a] == [r["objective"] for r in b]
    assert [r["score"] for r in a] == [r["score"] for r in b]


def test_the_twentybn_objective_runs_with_a_saved_model(tmp_path, one_torch_thread):
    from tests.objectives.test_twentybn import save_tiny_model

    model = save_tiny_model(tmp_path / "videomae")
    run(
        compose_config([*tiny("random"), "objective=twentybn", f"objective.model_dir={model}", "trials=2"]),
        output_dir=tmp_path / "run",
    )
    rows = read_trials(tmp_path / "run" / "trials.csv")
    assert len(rows) == 2 and all(-1 <= r["objective"] <= 1 and r["status"] == "ok" for r in rows)
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["objective"] == "VideoClassifierObjective"


def test_twentybn_without_a_model_is_refused_before_anything_is_written(tmp_path):
    with pytest.raises(ValueError, match="objective.model_dir"):
        run(compose_config([*tiny("random"), "objective=twentybn"]), output_dir=tmp_path / "run")
    assert not (tmp_path / "run").exists()
