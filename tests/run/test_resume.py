"""Runs that survive: a killed run resumes to exactly the run that was never killed."""

from __future__ import annotations

import csv
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import ROOT, TINY, compose_config, tiny
from viptl.cli.report import read_run
from viptl.recording.read import read_recording
from viptl.run.experiment import run
from viptl.run.folder import RunFolder, RunLock, TrialRecord, param_names, read_features, read_trials

TIMING = ("seconds", "propose_seconds")


def _rows(folder: Path) -> list[dict]:
    """trials.csv as text cells, without the wall-time columns (they differ between any two runs)."""
    with open(folder / "trials.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def _record(trial: int, n: int = 3, **kw) -> TrialRecord:
    values = dict(
        trial=trial,
        params=np.full(n, 0.1 * trial),
        objective=-1.0 / trial,
        score=0.5,
        distance=0.1,
        best_trial=trial,
        best_objective=-1.0 / trial,
        best_score=0.5,
        seconds=1.0,
        propose_seconds=0.1,
        stable=True,
        told=-1.0 / trial,
    )
    return TrialRecord(**{**values, **kw})


# ------------------------------------------------------------------------------------- the files
def test_rows_keep_full_precision_and_a_half_written_row_is_dropped(tmp_path):
    folder = RunFolder(tmp_path, n_params=3)
    x = np.array([0.1, 1 / 3, -2.0 / 7])
    folder.append(_record(1, params=x, objective=-1 / 3, told=-1 / 3), features=np.array([1 / 3, 0.2]))
    folder.append(_record(2, error="line one\nline two, with a comma", status="error", objective=None))
    rows = read_trials(tmp_path / "trials.csv")
    assert [rows[0][c] for c in ("w1_x", "w1_y", "w1_z")] == x.tolist()  # bit for bit, not 6 digits
    assert rows[0]["objective"] == -1 / 3 and rows[0]["status"] == "ok"
    assert (
        rows[1]["status"] == "error"
        and rows[1]["error"] == "line one line two, with a comma"
        and np.isnan(rows[1]["objective"])
    )
    assert read_features(tmp_path / "features.jsonl")[0][1].tolist() == [1 / 3, 0.2]

    complete = (tmp_path / "trials.csv").read_bytes()
    line = complete.splitlines(keepends=True)[1]
    with open(tmp_path / "trials.csv", "ab") as f:  # a kill in the middle of the third row's write
        f.write(line[: len(line) // 2])
    with open(tmp_path / "features.jsonl", "ab") as f:
        f.write(b'{"trial": 3, "features": [0.1, 0.')
    assert [r["trial"] for r in read_trials(tmp_path / "trials.csv")] == [1, 2]  # never half-read
    assert [k for k, _ in read_features(tmp_path / "features.jsonl")] == [1]

    reopened = RunFolder.reopen(tmp_path, n_params=3)
    assert reopened.dropped_lines == 1 and (tmp_path / "trials.csv").read_bytes() == complete
    reopened.append(_record(3))
    assert [r["trial"] for r in read_trials(tmp_path / "trials.csv")] == [1, 2, 3]
    assert [k for k, _ in read_features(tmp_path / "features.jsonl")] == [1]


def test_a_folder_of_another_task_cannot_be_reopened(tmp_path):
    RunFolder(tmp_path, n_params=3).append(_record(1))
    with pytest.raises(ValueError, match="written by another task or policy"):
        RunFolder.reopen(tmp_path, n_params=21)


def test_one_process_at_a_time_writes_a_run_folder(tmp_path):
    with RunLock(tmp_path):
        with pytest.raises(
            RuntimeError,
            match=f"{tmp_path} is being written by pid {os.getpid()}.*two runs cannot write one run folder",
        ):
            run(compose_config([*tiny("random"), "trials=2"]), output_dir=tmp_path)
    assert not (tmp_path / "trials.csv").exists()  # the refused run wrote nothing
    with RunLock(tmp_path):  # released: the next one gets it
        pass


# ------------------------------------------------------------------------------- resume, in-process
@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A complete 3-trial run (random search) and its config overrides."""
    folder = tmp_path_factory.mktemp("finished")
    overrides = [*tiny("random"), "trials=3", "logger=none"]
    run(compose_config(overrides), output_dir=folder)
    return folder, overrides


def test_a_new_run_never_overwrites_a_run_folder(finished):
    folder, overrides = finished
    before = (folder / "trials.csv").read_bytes()
    with pytest.raises(FileExistsError, match=f"already holds a run \\(complete, 3 trial\\(s\\).*resume={folder}"):
        run(compose_config(overrides), output_dir=folder)
    assert (folder / "trials.csv").read_bytes() == before


def test_resuming_a_complete_run_runs_nothing_and_returns_its_best_score(finished):
    folder, overrides = finished
    before = {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file() and p.name != ".run.lock"}
    best = run(compose_config([*overrides, f"resume={folder}"]))
    summary = json.loads((folder / "summary.json").read_text())
    assert best == summary["best_score"]
    assert {p.name: p.read_bytes() for p in folder.iterdir() if p.is_file() and p.name != ".run.lock"} == before


def test_a_resume_with_another_config_is_refused_with_the_keys_that_differ(finished):
    folder, overrides = finished
    before = (folder / "trials.csv").read_bytes()
    with pytest.raises(ValueError, match=r"in 2 key\(s\):\n  seed: 0 -> 5\n  task.start_y: -0.12 -> -0.1\n"):
        run(compose_config([*overrides, "seed=5", "task.start_y=-0.1", "trials=9", "workers=2", f"resume={folder}"]))
    with pytest.raises(ValueError, match="already has 3 trials, more than trials=2"):
        run(compose_config([*overrides, "trials=2", f"resume={folder}"]))
    assert (folder / "trials.csv").read_bytes() == before


def test_more_trials_extend_a_complete_run_as_if_it_had_asked_for_them(finished, tmp_path):
    folder, overrides = finished
    extended = tmp_path / "extended"
    extended.mkdir()
    for p in folder.iterdir():
        if p.is_file():
            (extended / p.name).write_bytes(p.read_bytes())
    run(compose_config([*overrides, "trials=5", f"resume={extended}"]))
    straight = tmp_path / "straight"
    run(compose_config([*tiny("random"), "trials=5", "logger=none"]), output_dir=straight)
    assert _rows(extended) == _rows(straight)
    assert json.loads((extended / "summary.json").read_text())["trials"] == 5
    meta = json.loads((extended / "run.json").read_text())
    assert meta["status"] == "complete" and meta["trials"] == 5 and [r["from_trial"] for r in meta["resumes"]] == [4]


# ------------------------------------------------------------------------------- fault injection
def _launch(
    folder: Path,
    cache: Path,
    trials: int,
    failpoint: str | None = None,
    after_rows: int | None = None,
    delay_s: float = 0.0,
    stop_signal: int = signal.SIGKILL,
) -> int:
    """``python run.py`` on the tiny viptl run in ``folder`` (resume=true); its exit code.

    Killed at ``failpoint`` (``VIPTL_FAILPOINTS``), or with ``stop_signal`` ``delay_s`` after
    ``trials.csv`` has ``after_rows`` rows (0: as soon as the run folder is locked).
    """
    cmd = [
        sys.executable,
        "run.py",
        *TINY,
        f"trials={trials}",
        "threads=1",
        f"paths.cache_dir={cache}",
        f"hydra.run.dir={folder}",
        "resume=true",
    ]
    env = {k: v for k, v in os.environ.items() if k != "VIPTL_FAILPOINTS"}
    env.update(
        MUJOCO_GL=env.get("MUJOCO_GL", "egl"),
        OMP_NUM_THREADS="1",
        **({"VIPTL_FAILPOINTS": failpoint} if failpoint else {}),
    )
    # Ctrl-C reaches the run as it would in a terminal, even when these tests run in the background
    # (where the shell makes children ignore SIGINT, and Python then never raises KeyboardInterrupt).
    proc = subprocess.Popen(
        cmd,
        cwd=ROOT,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    if after_rows is not None:
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            if _n_rows(folder) >= after_rows and (folder / ".run.lock").exists():
                time.sleep(delay_s)
                proc.send_signal(stop_signal)
                break
            time.sleep(0.01)
    _, err = proc.communicate(timeout=600)
    # An uncaught KeyboardInterrupt (Ctrl-C, or SIGTERM, which the run turns into one) ends Python by SIGINT.
    if (
        proc.returncode == -signal.SIGINT
        and "KeyboardInterrupt" not in err
        or proc.returncode not in (0, -signal.SIGINT, -signal.SIGKILL)
    ):
        raise AssertionError(f"run.py exited {proc.returncode}:\n{err[-3000:]}")
    return proc.returncode


def _n_rows(folder: Path) -> int:
    try:
        return max(0, (folder / "trials.csv").read_bytes().count(b"\n") - 1)
    except OSError:
        return 0


def test_a_run_killed_anywhere_resumes_to_the_run_that_was_never_killed(tmp_path):
    """SIGKILL during the cache build, at each write of a trial and at random times; Ctrl-C and SIGTERM too."""
    trials, rng = 16, random.Random(15)  # enough that the last interrupt still finds trials to run
    cache, folder = tmp_path / "cache", tmp_path / "killed"
    # Kills while building each artefact in turn (the demo, the two play data sets, the keypoint
    # model), from an empty cache: an artefact is counted once it is in place.
    plan = [dict(failpoint="cache_build:1")] + [dict(failpoint="cache_build:2")] * 3
    # A kill at every point of a trial's write path.
    plan += [dict(failpoint=f"{point}:1") for point in ("trial", "features", "row_write", "row")]
    # Kills at random times: while starting or replaying the optimizer (after 0 new rows), or in a trial.
    plan += [dict(after_rows=None if k == 0 else -1, delay_s=rng.uniform(0.0, 0.4)) for k in (0, 1, 1, 1, 1)]
    # Ctrl-C and SIGTERM (a pre-empted job) stop it cleanly.
    plan += [dict(after_rows=-1, delay_s=rng.uniform(0.0, 0.2), stop_signal=s) for s in (signal.SIGINT, signal.SIGTERM)]
    killed = 0
    for step in plan:
        if step.get("after_rows") == -1:  # the next trial of this process
            step = {**step, "after_rows": _n_rows(folder) + 1}
        elif "after_rows" in step and step["after_rows"] is None:  # during start-up and the replay
            step = {**step, "after_rows": 0, "delay_s": rng.uniform(1.0, 4.0)}
        code = _launch(folder, cache, trials, **step)
        killed += code == -signal.SIGKILL
        if step.get("stop_signal") in (signal.SIGINT, signal.SIGTERM):
            assert code == -signal.SIGINT and json.loads((folder / "run.json").read_text())["status"] == "interrupted"
    assert killed >= 10, f"only {killed} of the planned kills happened"
    assert _n_rows(folder) < trials
    while json.loads((folder / "run.json").read_text())["status"] != "complete":
        assert _launch(folder, cache, trials) == 0

    reference = tmp_path / "never_killed"
    assert _launch(reference, cache, trials) == 0
    assert [r["trial"] for r in _rows(folder)] == [str(k) for k in range(1, trials + 1)]  # none lost, none twice
    assert _rows(folder) == _rows(reference)
    assert (folder / "features.jsonl").read_text() == (reference / "features.jsonl").read_text()
    with np.load(folder / "best_policy.npz") as a, np.load(reference / "best_policy.npz") as b:
        assert sorted(a.files) == sorted(b.files) and all(np.array_equal(a[k], b[k]) for k in a.files)
    meta = json.loads((folder / "run.json").read_text())
    starts = [r["from_trial"] for r in meta["resumes"]]  # kills before run.json was written resume nothing
    assert starts and starts == sorted(starts) and starts[-1] <= trials + 1
    # The report and the recording reader take the folder as it is.
    result = read_run(folder)
    assert result.status == "complete" and result.trials_done == trials
    assert read_recording(folder).trials == list(range(1, trials + 1))
    assert sorted(set(read_recording(folder).trial_rows["/log"])) == list(range(1, trials + 1))


def test_a_sweep_is_resumed_by_rerunning_it_into_its_folder_with_resume_true(tmp_path):
    sweep = tmp_path / "multirun"
    common = [
        sys.executable,
        "run.py",
        "-m",
        *tiny("random"),
        "seed=0,1",
        "trials=3",
        "threads=1",
        "logger=none",
        f"paths.cache_dir={tmp_path / 'cache'}",
        f"hydra.sweep.dir={sweep}",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    subprocess.run(common, cwd=ROOT, env=env, check=True, capture_output=True)
    done, cut = sorted(p.parent for p in sweep.glob("*/run.json"))
    finished = {p: _rows(p) for p in (done, cut)}
    # Job 1 was pre-empted after its first trial: the kill left a half row.
    lines = (cut / "trials.csv").read_bytes().splitlines(keepends=True)
    (cut / "trials.csv").write_bytes(b"".join(lines[:2]) + lines[2][:20])
    meta = json.loads((cut / "run.json").read_text())
    (cut / "run.json").write_text(json.dumps({**meta, "status": "running"}))
    (cut / "summary.json").unlink()
    untouched = (done / "trials.csv").read_bytes()

    result = subprocess.run([*common, "resume=true"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "is complete (3 of 3 trials); nothing to run" in result.stdout + result.stderr
    assert (done / "trials.csv").read_bytes() == untouched
    assert _rows(cut) == finished[cut] and json.loads((cut / "run.json").read_text())["status"] == "complete"
    # resume=<one folder> in a sweep is refused: it names one run.
    refused = subprocess.run([*common, f"resume={cut}"], cwd=ROOT, env=env, capture_output=True, text=True)
    assert (
        refused.returncode != 0
        and "resume=<run folder> names one run, but this is a sweep" in refused.stdout + refused.stderr
    )


def test_trials_csv_names_the_waypoint_coordinates_and_refuses_another_layout(tmp_path):
    assert param_names(6) == ["w1_x", "w1_y", "w1_z", "w2_x", "w2_y", "w2_z"]
    assert param_names(5) == ["p0", "p1", "p2", "p3", "p4"]  # not whole waypoints: numbered
    RunFolder(tmp_path, n_params=6)
    header = (tmp_path / "trials.csv").read_text().splitlines()[0].split(",")
    assert header[1:8] == [*param_names(6), "objective"]
    with pytest.raises(ValueError, match="column 8 is 'objective' there and 'w3_x' here"):
        RunFolder.reopen(tmp_path, n_params=9)
