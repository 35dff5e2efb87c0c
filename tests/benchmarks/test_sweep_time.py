"""The sweep-time benchmark's reading of a sweep folder: the runs planned, their minutes, the span and the estimate."""

from __future__ import annotations

import json

import yaml

from benchmarks.sweep_time import cache_entries_since, planned_runs, read_runs, table


def _run(sweep, num, task, optimizer, seed, started=None, finished=None, status="complete", resumes=()):
    folder = sweep / f"{num}_{task}_{optimizer}_seed{seed}"
    folder.mkdir(parents=True)
    record = {"status": status, "task": task, "optimizer": optimizer, "seed": seed, "resumes": list(resumes)}
    for key, minute in (("started", started), ("finished", finished)):
        record[key] = None if minute is None else f"2026-01-01T10:{minute:02d}:00+00:00"
    (folder / "run.json").write_text(json.dumps(record))


def _multirun(sweep, params, overrides):
    config = {
        "hydra": {
            "sweeper": {"params": params},
            "overrides": {"task": overrides},
            "runtime": {"choices": {"task": "wiping", "optimizer": "viptl"}},
        },
        "task": {"n_waypoints": 7},
        "seed": 0,
    }
    (sweep / "multirun.yaml").write_text(yaml.safe_dump(config))


def test_the_planned_runs_are_the_sweepers_lists_with_the_command_lines_in_their_place(tmp_path):
    params = {"task": "wiping,rope", "optimizer": "viptl,bo", "seed": "0,1,2"}
    _multirun(tmp_path, params, ["experiment=paper_sim", "task=rope"])
    planned = planned_runs(tmp_path)
    assert len(planned) == 1 * 2 * 3
    assert planned[0] == ("rope", "viptl", 0) and planned[-1] == ("rope", "bo", 2)
    assert planned_runs(tmp_path / "nothing") == []


def test_a_group_the_sweep_does_not_list_runs_its_one_choice(tmp_path):
    _multirun(tmp_path, {"seed": "0,1"}, ["seed=0,1"])
    assert planned_runs(tmp_path) == [("wiping", "viptl", 0), ("wiping", "viptl", 1)]


def test_minutes_span_and_estimate_come_from_the_finished_runs(tmp_path):
    _multirun(tmp_path, {"task": "wiping", "optimizer": "viptl,bo", "seed": "0,1"}, [])
    _run(tmp_path, 0, "wiping", "viptl", 0, started=0, finished=2)  # 2 min
    _run(tmp_path, 1, "wiping", "viptl", 1, started=0, finished=4)  # 4 min, beside it
    _run(tmp_path, 2, "wiping", "bo", 0, started=2, finished=3)  # 1 min
    _run(tmp_path, 3, "wiping", "bo", 1, started=4, status="running")  # left
    runs = read_runs(tmp_path)
    assert [r.minutes for r in runs] == [2.0, 4.0, 1.0, None]
    text = table(runs, planned_runs(tmp_path), jobs=2)
    assert "| viptl | 2/2, 3.00 | 6.0 |" in text
    assert "| bo | 1/2, 1.00 | 1.0 |" in text
    assert "first start to last finish: **4.0 min**" in text
    assert "summed: 7.0 min (3.5 min over 2 jobs)" in text
    # The run left costs bo's median on wiping (1 min): (7 + 1) / 2 jobs.
    assert "**estimate** of the whole sweep (1 runs left at their optimizer's median): 4 min" in text


def test_a_resumed_run_is_not_timed_and_counts_as_left(tmp_path):
    _multirun(tmp_path, {"task": "wiping", "optimizer": "viptl", "seed": "0,1"}, [])
    _run(tmp_path, 0, "wiping", "viptl", 0, started=0, finished=3)
    _run(tmp_path, 1, "wiping", "viptl", 1, started=0, finished=50, resumes=[{"at": "later"}])
    runs = read_runs(tmp_path)
    assert runs[1].minutes is None
    text = table(runs, planned_runs(tmp_path), jobs=1)
    assert "runs resumed" in text and "(1 runs left" in text
    assert "estimate** of the whole sweep (1 runs left at their optimizer's median): 6 min" in text


def test_a_finished_sweep_is_held_to_the_target(tmp_path):
    _multirun(tmp_path, {"task": "wiping", "optimizer": "viptl", "seed": "0"}, [])
    _run(tmp_path, 0, "wiping", "viptl", 0, started=0, finished=50)
    assert "target ≤ 45 min: missed" in table(read_runs(tmp_path), planned_runs(tmp_path), jobs=2)


def test_only_cache_files_written_since_the_start_are_counted(tmp_path):
    import os

    old, new, lock = tmp_path / "a.npz", tmp_path / "sub" / "b.pt", tmp_path / "b.lock"
    new.parent.mkdir()
    for path in (old, new, lock):
        path.write_bytes(b"x")
    os.utime(old, (100.0, 100.0))
    assert cache_entries_since(tmp_path, since=1000.0) == 1
    assert cache_entries_since(tmp_path / "missing", since=0.0) == 0
