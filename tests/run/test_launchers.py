"""Sweeps that scale out: Hydra's joblib and submitit launchers, and jobs sharing the artefact cache."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from collections import Counter

import pytest
from omegaconf import OmegaConf

from tests.conftest import ROOT, TINY, TINY_BASE
from viptl.cli.report import find_runs
from viptl.run import experiment

WROTE = re.compile(r"cache: wrote (\w+) (\S+)")


def _run_py(*args: str, timeout: int = 600) -> subprocess.CompletedProcess:
    result = subprocess.run(
        [sys.executable, "run.py", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )
    assert result.returncode == 0, (result.stdout + result.stderr)[-4000:]
    return result


def _statuses(sweep) -> dict[str, str]:
    return {p.parent.name: json.loads(p.read_text())["status"] for p in sorted(sweep.glob("*/run.json"))}


@pytest.mark.slow
def test_two_submitit_jobs_share_a_fresh_cache_without_building_twice(tmp_path):
    """Both jobs start at once on an empty cache: each artefact is written once, and both use it."""
    sweep, cache = tmp_path / "sweep", tmp_path / "cache"
    _run_py(
        "-m",
        "seed=0,1",
        "trials=2",
        "hydra/launcher=submitit_local",
        *TINY,
        f"hydra.sweep.dir={sweep}",
        f"paths.cache_dir={cache}",
    )
    assert _statuses(sweep) == {"0_wiping_viptl_seed0": "complete", "1_wiping_viptl_seed1": "complete"}
    logs = [(sweep / name / "run.log").read_text() for name in ("0_wiping_viptl_seed0", "1_wiping_viptl_seed1")]
    written = Counter(m.groups() for log in logs for m in WROTE.finditer(log))
    kinds = {kind for kind, _ in written}
    assert {"demo", "play", "keypoints", "play_keypoints"} <= kinds
    assert all(n == 1 for n in written.values()), f"built more than once: {written}"
    # The job that did not build a shared artefact reused the other's (waiting on the lock, or finding it);
    # the regressor (viptl's first trial) is fitted with the run's seed, so each job writes its own.
    assert all(
        sum(log.count(f"reusing {kind} {path}") for log in logs) >= 1
        for kind, path in written
        if kind not in ("play", "regressor")
    )
    assert sum(kind == "regressor" for kind, _ in written) == 2
    summaries = [
        json.loads((sweep / name / "summary.json").read_text())
        for name in ("0_wiping_viptl_seed0", "1_wiping_viptl_seed1")
    ]
    assert summaries[0]["keypoint_model"] == summaries[1]["keypoint_model"]
    assert not list(cache.rglob("*.tmp")), "a temporary file was left in the cache"
    # submitit ran them as its own jobs (its folder holds their logs).
    assert list((sweep / ".submitit").rglob("*_log.out"))


@pytest.mark.slow
def test_the_issue_sweep_runs_in_parallel_with_joblib_and_reports(tmp_path):
    """``run.py -m task=wiping,rope optimizer=viptl,random seed=0,1 hydra/launcher=joblib``, then the report.

    Split in two sweeps (viptl's tiny settings are keys random does not have), both below one
    outputs folder, which the report reads as one set of runs.
    """
    outputs, cache = tmp_path / "outputs", f"paths.cache_dir={tmp_path}/cache"
    common = [
        "-m",
        "task=wiping,rope",
        "seed=0,1",
        "trials=3",
        "hydra/launcher=joblib",
        "hydra.launcher.n_jobs=2",
        cache,
    ]
    _run_py(*common, "optimizer=viptl", *TINY, f"hydra.sweep.dir={outputs}/viptl")
    _run_py(*common, "optimizer=random", *TINY_BASE, f"hydra.sweep.dir={outputs}/random")
    for sweep in ("viptl", "random"):
        statuses = _statuses(outputs / sweep)
        assert len(statuses) == 4 and set(statuses.values()) == {"complete"}
        # Two worker processes ran the four jobs, sharing the cores' torch threads.
        assert len({json.loads(p.read_text())["pid"] for p in (outputs / sweep).glob("*/run.json")}) == 2
    assert "torch uses" in (outputs / "viptl" / "0_wiping_viptl_seed0" / "run.log").read_text()
    runs = find_runs(outputs)
    assert sorted({r.key for r in runs}) == [
        ("rope", "random", "keypoint"),
        ("rope", "viptl", "keypoint"),
        ("wiping", "random", "keypoint"),
        ("wiping", "viptl", "keypoint"),
    ]
    result = subprocess.run(
        [sys.executable, "-m", "viptl.cli.report", str(outputs)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    for name in ("wiping.png", "rope.png", "report.md", "report.csv"):
        assert (outputs / "report" / name).stat().st_size > 0
    assert "| wiping | viptl | keypoint | 2 (0, 1) |" in (outputs / "report" / "report.md").read_text()


def test_the_slurm_preset_sets_partition_time_and_cpus():
    out = subprocess.run(
        [sys.executable, "run.py", "hydra/launcher=slurm", "hydra.launcher.partition=gpu-short", "--cfg", "hydra"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    ).stdout
    launcher = OmegaConf.create(out).hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert (launcher.partition, launcher.timeout_min, launcher.cpus_per_task) == ("gpu-short", 180, 2)
    bad = subprocess.run(
        [sys.executable, "run.py", "hydra/launcher=slurm", "hydra.launcher.partiton=x", "--cfg", "hydra"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode != 0 and "partiton" in bad.stderr  # a misspelt launcher key fails loudly


@pytest.mark.parametrize(
    "threads, launcher, cores, expected",
    [
        (3, {"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 2}, 8, 3),
        (None, None, 8, None),
        (None, {"_target_": "hydra._internal.core_plugins.basic_launcher.BasicLauncher"}, 8, None),
        (None, {"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 2}, 8, 4),
        (None, {"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": -1}, 8, 1),
        (None, {"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": -2}, 8, 1),
        (None, {"_target_": "hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher", "n_jobs": 16}, 8, 1),
        (
            None,
            {"_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.SlurmLauncher", "cpus_per_task": 4},
            8,
            4,
        ),
        (
            None,
            {
                "_target_": "hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher",
                "cpus_per_task": None,
            },
            8,
            1,
        ),
    ],
)
def test_torch_threads_share_the_cores_among_parallel_jobs(monkeypatch, threads, launcher, cores, expected):
    monkeypatch.setattr(
        experiment, "_hydra", lambda: None if launcher is None else OmegaConf.create({"launcher": launcher})
    )
    monkeypatch.setattr(experiment.os, "cpu_count", lambda: cores)
    assert experiment.torch_threads(OmegaConf.create({"threads": threads})) == expected


def test_bad_thread_counts_are_refused():
    with pytest.raises(ValueError, match="threads must be >= 1"):
        experiment.torch_threads(OmegaConf.create({"threads": 0}))
