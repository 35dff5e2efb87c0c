"""Replaying a learned skill with other periods, amplitude and speed."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import ROOT, compose_config, tiny
from viptl.cli.replay import main, parse_settings, replay
from viptl.policy.skill import RhythmicSkill
from viptl.run.experiment import run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("replay")
    cfg = compose_config([*tiny("random"), "trials=1", "objective=trajectory"], cache_dir=root / "cache")
    run(cfg, output_dir=root / "run")
    return root / "run"


def test_replay_changes_periods_amplitude_and_speed(run_dir):
    out = replay(run_dir, periods=3, amplitude=1.5, speed=0.5)
    record = json.loads((out / "replay.json").read_text())
    skill = RhythmicSkill.load(run_dir / "best_policy.npz")
    # 3 periods of 0.5 s at half speed: 3 s, one reference sample every 10 ms.
    assert record["periods"] == 3 and record["period_s"] == pytest.approx(2 * skill.period_s)
    assert record["duration_s"] == pytest.approx(3 * 0.5 / 0.5, abs=0.011)
    with np.load(out / "trajectory.npz") as saved:
        reference, executed = saved["reference"], saved["executed"]
    assert len(reference) == round(3.0 / 0.01) + 1
    np.testing.assert_allclose(reference, skill.trajectory(n_periods=3, amplitude=1.5, speed=0.5).positions)
    # Larger amplitude: the replayed oscillation spans more than the learned one at the same speed.
    learned = skill.trajectory(n_periods=3, speed=0.5).positions
    assert np.ptp(reference, axis=0).max() > np.ptp(learned, axis=0).max()
    assert (out / "replay.mp4").stat().st_size > 0 and record["frames"] >= 25
    assert len(executed) >= len(reference) - 1 and record["stable"]


def test_bad_replay_input_is_refused_with_what_to_do(run_dir, tmp_path, capsys):
    with pytest.raises(ValueError, match="periods=..."):
        parse_settings(["repeats=3"])
    with pytest.raises(ValueError, match="periods must be an integer"):
        parse_settings(["periods=two"])
    with pytest.raises(ValueError, match="speed > 0"):
        parse_settings(["speed=0"])
    with pytest.raises(FileNotFoundError, match="best_policy.npz"):
        replay(tmp_path)
    assert main([str(tmp_path), "periods=2"]) == 2
    assert "give the folder of a run" in capsys.readouterr().err


def test_python_m_viptl_replay_runs_as_documented(run_dir):
    result = subprocess.run(
        [sys.executable, "-m", "viptl.cli.replay", str(run_dir), "periods=2", "speed=2"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr[-2000:]
    assert json.loads((run_dir / "replay_p2_a1_s2" / "replay.json").read_text())["duration_s"] == pytest.approx(
        0.5, abs=0.011
    )


def test_the_replay_is_recorded_for_rerun(run_dir):
    from viptl.recording.read import read_recording

    out = replay(run_dir, periods=2, amplitude=0.5)
    record = json.loads((out / "replay.json").read_text())
    rec = read_recording(out / "replay.rrd")
    assert {"/world/reference", "/world/executed", "/world/learned", "/world/waypoints", "/replay"} <= rec.static
    assert (
        rec.rows["/video/robot"] == rec.rows["/world/ee"] == rec.rows["/scalars/tracking_error_mm"] == record["frames"]
    )
    assert "| amplitude | 0.5 |" in rec.texts["/replay"]


def test_a_run_without_recording_replays_without_one(tmp_path):
    cfg = compose_config(
        [*tiny("random"), "trials=1", "objective=trajectory", "logger=none"], cache_dir=tmp_path / "cache"
    )
    run(cfg, output_dir=tmp_path / "run")
    out = replay(tmp_path / "run", periods=1)
    assert (out / "replay.json").exists() and not (out / "replay.rrd").exists()
