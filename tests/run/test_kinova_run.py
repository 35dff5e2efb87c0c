"""backend=kinova end to end: the dry run (backend.arm=sim) writes what a MuJoCo run writes; the real arm needs its
driver."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT, TINY_BASE, compose_config, tiny
from viptl.cli.replay import replay
from viptl.run.experiment import run
from viptl.run.folder import read_trials


def test_a_dry_run_writes_the_same_run_folder_and_recording_as_a_mujoco_run(tmp_path, one_torch_thread):
    kinova, mujoco = tmp_path / "kinova", tmp_path / "mujoco"
    run(compose_config([*tiny("random"), "backend=kinova", "backend.arm=sim", "trials=3"]), output_dir=kinova)
    run(compose_config([*tiny("random"), "trials=3"]), output_dir=mujoco)
    same = lambda folder: sorted(p.name for p in folder.iterdir() if not p.name.startswith(".h"))  # noqa: E731
    assert same(kinova) == same(mujoco)
    rows = read_trials(kinova / "trials.csv")
    assert len(rows) == 3 and all(
        r["status"] == "ok" and 0 <= r["score"] <= 1 and np.isfinite(r["effect"]) for r in rows
    )
    assert json.loads((kinova / "run.json").read_text())["status"] == "complete"
    assert (kinova / "recording.rrd").stat().st_size > 0
    # The same proposals (same seed and optimizer); the executions differ only by the loop (latency, 40 Hz).
    params = lambda rs: np.array([[v for k, v in r.items() if k.startswith("w")] for r in rs])  # noqa: E731
    np.testing.assert_array_equal(params(rows), params(read_trials(mujoco / "trials.csv")))
    out = replay(kinova, periods=1)  # python -m viptl.cli.replay works on it
    assert (out / "replay.mp4").exists()


CALIBRATION = [
    "backend.workspace_low=[-0.4,-0.4,0.4]",
    "backend.workspace_high=[0.4,0.4,0.7]",
    "backend.task_to_base=[1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]",
]


def _run_py(tmp_path, *overrides):
    command = [
        sys.executable,
        "run.py",
        "backend=kinova",
        *TINY_BASE,
        *overrides,
        f"paths.cache_dir={tmp_path / 'cache'}",
        f"hydra.run.dir={tmp_path / 'run'}",
    ]
    return subprocess.run(command, cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_run_py_with_the_real_arm_and_no_calibration_stops_at_start_up_naming_the_keys(tmp_path):
    result = _run_py(tmp_path)
    output = result.stdout + result.stderr
    assert result.returncode != 0
    assert "backend.workspace_low, backend.workspace_high, backend.task_to_base" in output
    assert not (tmp_path / "run" / "trials.csv").exists() and not (tmp_path / "cache").exists()


def test_run_py_with_the_real_arm_and_no_driver_stops_at_start_up_with_the_install_steps(tmp_path):
    if importlib.util.find_spec("kortex_api") is not None:
        pytest.skip("kortex_api is installed here: the refusal cannot be seen")
    result = _run_py(tmp_path, *CALIBRATION)
    output = result.stdout + result.stderr
    assert result.returncode != 0 and "kortex_api" in output and "--no-deps" in output
    assert not (tmp_path / "run" / "trials.csv").exists() and not (tmp_path / "cache").exists()


def test_the_real_arm_refuses_to_generate_play_or_a_demo():
    from viptl.backends.kinova import KinovaBackend

    cfg = compose_config(["backend=kinova"])
    with pytest.raises(ValueError, match="play=recorded"):
        KinovaBackend.check_inputs(cfg)
    with pytest.raises(ValueError, match="demo.path"):
        KinovaBackend.check_inputs(
            compose_config(["backend=kinova", "play=recorded", "play.robot=r.npz", "play.human=h.npz"])
        )
    KinovaBackend.check_inputs(compose_config(["backend=kinova", "backend.arm=sim"]))  # the dry run generates them
