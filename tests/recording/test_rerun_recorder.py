"""The Rerun recording: written by a real (tiny) run, read back with the Rerun SDK."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from rerun.chunk import RrdReader

from tests.conftest import TINY, compose_config
from viptl.core.types import Rollout, Video
from viptl.objectives.keypoint import KeypointObjective, progress_indices
from viptl.recording.base import RunStart
from viptl.recording.read import read_recording
from viptl.recording.rerun_recorder import RerunRecorder, box_edges
from viptl.run.experiment import run
from viptl.run.folder import TrialRecord, read_trials

PER_TRIAL = [
    "/world/executed",
    "/world/waypoints",
    "/scalars/objective",
    "/scalars/score",
    "/scalars/best_score",
    "/log",
]
STATIC = [
    "/world/exemplary",
    "/world/waypoint_box",
    "/world/play",
    "/run",
    "/periodicity",
    "/play",
]


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory):
    folder = tmp_path_factory.mktemp("recorded")
    run(compose_config([*TINY, "trials=4", "seed=1"]), output_dir=folder)
    return folder


def test_a_run_records_every_trial(recorded_run):
    rows = read_trials(recorded_run / "trials.csv")
    rec = read_recording(recorded_run / "recording.rrd")
    assert rec.trials == [1, 2, 3, 4]
    for entity in PER_TRIAL:
        assert sorted(rec.trial_rows[entity]) == [1, 2, 3, 4], entity
    assert set(STATIC) <= rec.static
    # The scalars are the run's own numbers (trials.csv holds them to 6 significant digits).
    for name in ("objective", "score", "best_score"):
        np.testing.assert_allclose(
            [rec.scalars[f"/scalars/{name}"][r["trial"]] for r in rows], [r[name] for r in rows], rtol=1e-5, atol=1e-6
        )
    # The best path is logged exactly when the best trial changes.
    improved = [r["trial"] for r in rows if r["best_trial"] == r["trial"]]
    assert sorted(rec.trial_rows["/world/best"]) == improved
    # N_s = 10 * n_rep aligned frame pairs per trial, on one frame timeline, keypoints over both.
    n_samples = 10 * json.loads((recorded_run / "periodicity.json").read_text())["n_periods"]
    for entity in ("/video/demo", "/video/robot", "/video/demo/keypoints", "/video/robot/keypoints"):
        assert sorted(rec.frames[entity]) == list(range(4 * n_samples)), entity
    summary = json.loads((recorded_run / "summary.json").read_text())
    assert summary["recording"] == "recording.rrd"
    assert "| optimizer | viptl |" in rec.texts["/run"]
    assert "| n_periods | 2 |" in rec.texts["/periodicity"]
    # One document for the play data view: the robot's table, then the human's.
    play = rec.texts["/play"]
    assert play.index("**robot play**") < play.index("| embodiment | robot |") < play.index("**human play**")
    assert "| embodiment | human |" in play


def test_the_recording_opens_with_the_sdk_store_and_holds_the_blueprint(recorded_run):
    reader = RrdReader(recorded_run / "recording.rrd")
    assert [r.application_id for r in reader.recordings()] == ["viptl"]
    assert len(reader.blueprints()) == 1  # the viewer opens with viptl's layout
    entities = set(reader.store().schema().entity_paths())  # the footer is written: the lazy store opens
    assert {"/video/robot", "/world/exemplary", "/scalars/score"} <= entities


def test_the_reader_command_prints_the_trials(recorded_run):
    out = subprocess.run(
        [sys.executable, "-m", "viptl.recording.read", str(recorded_run / "recording.rrd")],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "4 trials recorded" in out and "/world/executed" in out


@pytest.mark.parametrize(
    "module, not_loaded",
    [
        ("viptl.recording.read", {"torch", "botorch", "mujoco", "viptl.recording.rerun_recorder"}),
        ("viptl.recording.rerun_recorder", {"viptl.recording.read"}),
    ],
)
def test_the_reader_and_the_writer_import_only_what_they_need(module, not_loaded):
    """The reader loads no heavy library and not the writer; the writer does not load the reader."""
    code = f"import {module}, sys; loaded = set(sys.modules) & {not_loaded!r}; assert not loaded, loaded"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr


def test_logger_none_writes_no_recording(tmp_path):
    run(compose_config([*TINY, "trials=1", "logger=none"]), output_dir=tmp_path)
    assert not list(tmp_path.glob("*.rrd"))
    assert json.loads((tmp_path / "summary.json").read_text())["recording"] is None


def test_a_failed_run_keeps_its_recording_and_says_why(tmp_path, monkeypatch):
    calls = {"n": 0}
    original = KeypointObjective.__call__

    def fails_on_the_third_trial(self, rollout):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("camera unplugged")
        return original(self, rollout)

    monkeypatch.setattr(KeypointObjective, "__call__", fails_on_the_third_trial)
    # A failed trial is recorded; with no failure tolerated, it also ends the run.
    with pytest.raises(
        RuntimeError,
        match="1 consecutive trials failed.*trial 3: objective KeypointObjective: RuntimeError: camera unplugged",
    ):
        run(compose_config([*TINY, "trials=5", "max_consecutive_failures=0"]), output_dir=tmp_path)
    status = json.loads((tmp_path / "run.json").read_text())
    assert status["status"] == "failed" and "camera unplugged" in status["error"]
    assert "TooManyFailures" in status["traceback"]
    rows = read_trials(tmp_path / "trials.csv")
    assert [(r["trial"], r["status"]) for r in rows] == [(1, "ok"), (2, "ok"), (3, "error")]
    assert "camera unplugged" in rows[2]["error"]
    recording = read_recording(tmp_path / "recording.rrd")
    assert recording.trials == [1, 2, 3] and sorted(set(recording.trial_rows["/log"])) == [1, 2, 3]
    assert "FAILED (error)" in recording.texts["/log"] and "camera unplugged" in recording.texts["/log"]
    assert not (tmp_path / "summary.json").exists()


@pytest.mark.parametrize("by_phase", [False, True])
def test_keypoints_are_drawn_in_the_pixels_of_the_logged_frame(by_phase, tmp_path):
    """Unit check against hand-made keypoints: (x, y) fractions times the logged image side, of the frames the
    objective compares (by progress, or nearest to the samples' demo frames and robot times)."""
    rng = np.random.default_rng(0)
    demo = Video(frames=rng.integers(0, 255, (30, 32, 32, 3), dtype=np.uint8), fps=10.0)
    demo_kp, robot_kp = rng.random((30, 3, 2)), rng.random((25, 3, 2))
    recorder = RerunRecorder(tmp_path, image_size=16)
    recorder.start(
        RunStart(
            info={"task": "wiping", "optimizer": "bo", "objective": "keypoint", "seed": 0},
            demo=demo,
            demo_keypoints=demo_kp,
            n_samples=5,
            exemplary=rng.random((50, 3)),
            waypoint_bounds=np.zeros((2, 6)),
            periodicity={"n_periods": 1},
            demo_sample_frames=np.array([0.0, 6.4, 12.6, 20.2, 28.9]) if by_phase else None,
            robot_sample_times=np.array([0.0, 0.52, 1.04, 1.56, 2.4]) if by_phase else None,
        )
    )
    rollout = Rollout(
        ee_positions=rng.random((40, 3)),
        dt=0.01,
        frames=rng.integers(0, 255, (25, 32, 32, 3), dtype=np.uint8),
        agent_masks=np.zeros((25, 32, 32), bool),
        frame_times=np.arange(25) / 10.0,
    )
    record = TrialRecord(
        trial=1,
        params=np.zeros(6),
        objective=-0.2,
        score=0.5,
        distance=0.1,
        best_trial=1,
        best_objective=-0.2,
        best_score=0.5,
        seconds=1.0,
        propose_seconds=0.0,
        stable=True,
    )
    recorder.trial(record, np.zeros((2, 3)), rollout, robot_kp)
    recorder.close()
    recorder.close()  # closing twice is harmless

    logged = {}
    for chunk in RrdReader(tmp_path / "recording.rrd").stream().to_chunks():
        if str(chunk.entity_path) in ("/video/demo/keypoints", "/video/robot/keypoints"):
            batch = chunk.to_record_batch()
            for frame, pts in zip(batch.column("frame").to_pylist(), batch.column("Points2D:positions").to_pylist()):
                logged[(str(chunk.entity_path), frame)] = np.array(pts)
    demo_frames, robot_frames = (
        ([0, 6, 13, 20, 29], [0, 5, 10, 16, 24]) if by_phase else (progress_indices(30, 5), progress_indices(25, 5))
    )
    for i, (d, r) in enumerate(zip(demo_frames, robot_frames)):
        np.testing.assert_allclose(logged[("/video/demo/keypoints", i)], demo_kp[d] * 16, rtol=1e-6)
        np.testing.assert_allclose(logged[("/video/robot/keypoints", i)], robot_kp[r] * 16, rtol=1e-6)


def test_box_edges_are_the_twelve_edges_of_the_box():
    low, high = np.array([0.0, 0.0, 0.0]), np.array([1.0, 2.0, 3.0])
    edges = box_edges(low, high)
    lengths = sorted(float(np.linalg.norm(e[1] - e[0])) for e in edges)
    assert len(edges) == 12 and lengths == [1.0] * 4 + [2.0] * 4 + [3.0] * 4


@pytest.mark.parametrize(
    "bad, message",
    [({"image_size": 4}, "image_size"), ({"jpeg_quality": 0}, "jpeg_quality"), ({"file": "run.mp4"}, ".rrd")],
)
def test_bad_logger_settings_are_refused(tmp_path, bad, message):
    with pytest.raises(ValueError, match=message):
        RerunRecorder(tmp_path, **bad)
