"""Bad input, tried systematically through ``run.py``: each case gets a specific message and loses no data.

Every case runs ``run.py`` (in this process, as ``python run.py <overrides>`` would) next to a
finished run folder and a filled artefact cache, and checks the message and that neither the
finished run nor any cached artefact changed. The cases that damage the cache work on a copy
of it, and check that the damaged artefact was rebuilt, not loaded.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import io
import json
import logging
import re
import runpy
import shutil
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from tests.conftest import ROOT, TINY, compose_config
from viptl.run.experiment import run
from viptl.run.folder import RunLock


def _write_video(path: Path, frames: np.ndarray, fps: float = 10.0) -> None:
    h, w = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
    for frame in frames:
        writer.write(np.ascontiguousarray(frame))
    writer.release()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """A filled cache, a finished run folder, and a folder of bad files."""
    root = tmp_path_factory.mktemp("bad_inputs")
    cache, done, bad = root / "cache", root / "done", root / "bad"
    run(compose_config([*TINY, "trials=2"], cache_dir=cache), output_dir=done)
    bad.mkdir()
    frames = np.zeros((60, 64, 64, 3), np.uint8)
    for i in range(60):  # a bright square moving left and right, 10 frames a period
        x = int(32 + 20 * np.sin(2 * np.pi * i / 10))
        frames[i, 28:36, x - 4 : x + 4] = 255
    _write_video(bad / "good.mp4", frames)
    _write_video(bad / "still.mp4", np.repeat(frames[:1], 60, axis=0))
    _write_video(bad / "short.mp4", frames[:3])
    wide = np.zeros((60, 64, 160, 3), np.uint8)
    wide[:, :, 48:112] = frames
    _write_video(bad / "wide.mp4", wide)
    (bad / "empty.mp4").write_bytes(b"")
    (bad / "corrupt.mp4").write_bytes(np.random.default_rng(0).bytes(5000))
    data = (bad / "good.mp4").read_bytes()
    (bad / "truncated.mp4").write_bytes(data[: len(data) // 3])
    (bad / "a_file").write_text("not a folder")
    (bad / "not_a_run").mkdir()
    (bad / "not_a_run" / "notes.txt").write_text("my notes")
    return {"cache": cache, "done": done, "bad": bad, "root": root}


def _kept(before: dict[str, str], after: dict[str, str]) -> bool:
    """Whether every file of ``before`` is still there, unchanged (new files, like a resume's Hydra record, are
    fine)."""
    return {k: after.get(k) for k in before} == before


def _snapshot(*folders: Path) -> dict[str, str]:
    """Every file below ``folders`` (but lock files and the append-only log) -> its SHA-256."""
    out = {}
    for folder in folders:
        for path in sorted(folder.rglob("*")):
            if path.is_file() and path.suffix != ".lock" and path.name not in (".run.lock", "run.log"):
                out[str(path)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return out


def run_py(*overrides: str) -> tuple[int, str]:
    """``python run.py <overrides>`` in this process: (exit code, everything it printed)."""
    out = io.StringIO()
    argv, sys.argv = sys.argv, ["run.py", *overrides]
    code = 0
    root = logging.getLogger()
    handlers, level = list(root.handlers), root.level
    try:
        with contextlib.redirect_stderr(out), contextlib.redirect_stdout(out):
            runpy.run_path(str(ROOT / "run.py"), run_name="__main__")
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else 1
        if not isinstance(exit_.code, int) and exit_.code is not None:
            out.write(str(exit_.code))
    finally:
        sys.argv = argv
        for h in list(root.handlers):  # Hydra configured logging for the job; put it back
            if h not in handlers:
                root.removeHandler(h)
        root.setLevel(level)
        torch.set_num_threads(torch.get_num_threads())
    return code, out.getvalue()


# (id, overrides with {bad}/{done} placeholders, what the message must say)
CASES = [
    # the demo video
    ("video missing", ["demo.path={bad}/missing.mp4"], r"Demo video '.*missing\.mp4' does not exist; pass demo\.path="),
    ("video empty", ["demo.path={bad}/empty.mp4"], r"is empty \(0 bytes\): the copy or the recording did not finish"),
    (
        "video corrupt",
        ["demo.path={bad}/corrupt.mp4"],
        r"could not be opened as a video by OpenCV: the file is corrupt, cut short",
    ),
    (
        "video truncated",
        ["demo.path={bad}/truncated.mp4"],
        r"could not be opened as a video by OpenCV: the file is corrupt, cut short",
    ),
    (
        "video still",
        ["demo.path={bad}/still.mp4"],
        r"does not change from frame to frame \(a still video\): there is no period to count",
    ),
    ("video too short", ["demo.path={bad}/short.mp4"], r"has 3 readable frames; a demonstration needs at least 8"),
    ("video is a folder", ["demo.path={bad}"], r"Demo video '.*bad' is a folder"),
    # unknown keys, one per group and at the root
    ("unknown key task", ["task.n_waypionts=5"], r"Key 'n_waypionts' not in 'WipingTaskConfig'"),
    ("unknown key backend", ["backend.speed=1"], r"Key 'speed' not in 'MujocoBackendConfig'"),
    ("unknown key policy", ["policy.basis=3"], r"Key 'basis' not in 'RhythmicPolicyConfig'"),
    ("unknown key objective", ["objective.n_samples=3"], r"Key 'n_samples' not in 'KeypointObjectiveConfig'"),
    ("unknown key optimizer", ["optimizer.n_inital=3"], r"Key 'n_inital' not in 'ViPTLOptimizerConfig'"),
    ("unknown key demo", ["demo.file=x.mp4"], r"Key 'file' not in 'DemoSourceConfig'"),
    ("unknown key play", ["play.minutes=3"], r"Key 'minutes' not in 'RandomPlayConfig'"),
    ("unknown key perception", ["perception.keypoints=3"], r"Key 'keypoints' not in 'TransporterTrainingConfig'"),
    ("unknown key periodicity", ["periodicity.period=3"], r"Key 'period' not in 'SelfSimilarityPeriodEstimatorConfig'"),
    ("unknown key logger", ["logger.size=3"], r"Key 'size' not in 'RerunRecorderConfig'"),
    ("unknown key root", ["trial=3"], r"Key 'trial' not in 'ExperimentConfig'"),
    # wrong types, one per group and at the root
    (
        "wrong type task",
        ["task.n_periods=four"],
        r"Value 'four' of type 'str' could not be converted to Integer\s+full_key: task\.n_periods",
    ),
    ("wrong type backend", ["backend.fps=fast"], r"could not be converted to Float\s+full_key: backend\.fps"),
    ("wrong type policy", ["policy.n_basis=many"], r"could not be converted to Integer\s+full_key: policy\.n_basis"),
    (
        "wrong type objective",
        ["objective.samples_per_period=ten"],
        r"could not be converted to Integer\s+full_key: objective\.samples_per_period",
    ),
    (
        "wrong type optimizer",
        ["optimizer.candidate_scale=high"],
        r"could not be converted to Float\s+full_key: optimizer\.candidate_scale",
    ),
    ("wrong type demo", ["demo.seed=first"], r"could not be converted to Integer\s+full_key: demo\.seed"),
    ("wrong type play", ["play.duration_s=long"], r"could not be converted to Float\s+full_key: play\.duration_s"),
    (
        "wrong type perception",
        ["perception.steps=abc"],
        r"could not be converted to Integer\s+full_key: perception\.steps",
    ),
    (
        "wrong type periodicity",
        ["periodicity.min_periods=two"],
        r"could not be converted to Integer\s+full_key: periodicity\.min_periods",
    ),
    (
        "wrong type logger",
        ["logger.frames=maybe"],
        r"Value 'maybe' is not a valid bool \(type str\)\s+full_key: logger\.frames",
    ),
    (
        "wrong type trials",
        ["trials=abc"],
        r"Value 'abc' of type 'str' could not be converted to Integer\s+full_key: trials",
    ),
    ("unknown option", ["optimizer=annealing"], r"Could not find 'optimizer/annealing'"),
    # values out of range
    (
        "bounds low > high",
        ["task.waypoint_low=[0.3,-0.2,0.42]"],
        r"Box needs low < high on every axis, got low=\[0.3, -0.2, 0.42\] high=\[0.2, 0.2, 0.5\]",
    ),
    ("workspace low > high", ["task.workspace_low=[0.4,-0.25,0.415]"], r"Box needs low < high on every axis"),
    ("trials = 0", ["trials=0"], r"trials must be >= 1, got 0"),
    ("seed < 0", ["seed=-1"], r"seed must be an integer >= 0"),
    ("threads = 0", ["threads=0"], r"threads must be >= 1 \(torch CPU threads\)"),
    ("workers = 0", ["workers=0"], r"workers must be >= 1 \(processes generating play data\)"),
    ("failure limit < 0", ["max_consecutive_failures=-1"], r"max_consecutive_failures must be an integer >= 0"),
    ("device unknown", ["perception.device=gpu"], r"perception\.device must be 'auto' .*got 'gpu'"),
    ("too few waypoints", ["task.n_waypoints=1"], r"needs at least 3 waypoints per period, got n_waypoints=1"),
    ("demo periods = 0", ["demo.n_periods=0"], r"must show at least 2 periods, got demo\.n_periods=0"),
    # folders
    (
        "output under a file",
        ["hydra.run.dir={bad}/a_file/run"],
        r"hydra\.run\.dir=.*a_file/run: the run folder cannot be created or written \(\[Errno 20\] Not a directory",
    ),
    (
        "resume not a run",
        ["resume={bad}/not_a_run"],
        r"resume=.*not_a_run: is not a run folder \(no config\.yaml or trials\.csv\)",
    ),
    ("resume missing folder", ["resume={bad}/gone"], r"resume=.*gone: no such folder"),
    ("resume a file", ["resume={bad}/a_file"], r"resume=.*a_file: not a folder"),
    (
        "resume another config",
        ["resume={done}", "seed=4"],
        r"the config differs from the run's .* in 1 key\(s\):\n  seed: 0 -> 4",
    ),
    (
        "new run into a run",
        ["hydra.run.dir={done}"],
        r"done already holds a run with 2 trial\(s\)\. Continue it with resume=",
    ),
]


@pytest.mark.parametrize("case", CASES, ids=[c[0] for c in CASES])
def test_a_bad_input_is_refused_with_a_specific_message_and_loses_nothing(case, world, tmp_path):
    name, overrides, expected = case
    fill = {"bad": world["bad"], "done": world["done"]}
    overrides = [o.format(**fill) for o in overrides]
    if not any(o.startswith(("hydra.run.dir=", "resume=")) for o in overrides):
        overrides.append(f"hydra.run.dir={tmp_path / 'run'}")
    before = _snapshot(world["cache"], world["done"], world["bad"])
    code, output = run_py(*TINY, "trials=2", f"paths.cache_dir={world['cache']}", *overrides)
    assert code != 0, f"{name}: run.py accepted it:\n{output[-2000:]}"
    assert re.search(expected, output), f"{name}: the message does not say {expected!r}:\n{output[-3000:]}"
    assert _kept(before, _snapshot(world["cache"], world["done"], world["bad"])), (
        f"{name}: data already written changed"
    )


def test_two_runs_writing_one_folder_at_once_the_second_is_refused(world):
    before = _snapshot(world["done"])
    with RunLock(world["done"]):  # as a running job holds it
        code, output = run_py(
            *TINY, "trials=3", "logger=none", f"paths.cache_dir={world['cache']}", f"resume={world['done']}"
        )
    assert (
        code != 0 and "is being written by pid" in output and "two runs cannot write one run folder at once" in output
    )
    assert _kept(before, _snapshot(world["done"]))


def test_a_video_of_another_aspect_ratio_is_cropped_with_a_warning(world, tmp_path):
    code, output = run_py(
        *TINY,
        "trials=1",
        "logger=none",
        f"paths.cache_dir={world['cache']}",
        f"demo.path={world['bad']}/wide.mp4",
        f"hydra.run.dir={tmp_path / 'run'}",
    )
    assert code == 0, output[-3000:]
    assert "is 160x64: frames are centre-cropped to a square, so 60% of each frame (at the sides) is not seen" in output


def _copy_cache(world, tmp_path) -> Path:
    copy = tmp_path / "cache"
    shutil.copytree(world["cache"], copy)
    from viptl.artifacts import store as cache_module

    cache_module._verified.clear()  # this process checked the originals; the copies are new files
    return copy


@pytest.mark.parametrize(
    "damage",
    ["truncated play data", "corrupt play data", "truncated keypoint model", "keypoint model of another shape"],
)
def test_a_damaged_cache_file_is_rebuilt_with_a_warning_never_loaded(damage, world, tmp_path):
    cache = _copy_cache(world, tmp_path)
    kind = "play" if "play" in damage else "keypoints"
    target = sorted((cache / kind).glob("*.npz" if kind == "play" else "*.pt"))[0]
    data = target.read_bytes()
    if damage.startswith("truncated"):
        target.write_bytes(data[: len(data) // 2])
    elif damage == "corrupt play data":
        target.write_bytes(data[:100] + bytes(b ^ 0xFF for b in data[100:200]) + data[200:])
    else:  # a model of 3 keypoints where the config asks for 6, with a matching sidecar (checksum passes)
        from viptl.artifacts.store import file_digest
        from viptl.perception.detector import KeypointDetector
        from viptl.perception.transporter import Transporter

        KeypointDetector(Transporter(3, 0.1), 16).save(target)
        sidecar = json.loads(target.with_suffix(".json").read_text())
        sidecar.update(sha256=file_digest(target), bytes=target.stat().st_size)
        target.with_suffix(".json").write_text(json.dumps(sidecar))
    code, output = run_py(
        *TINY, "trials=1", "logger=none", f"paths.cache_dir={cache}", f"hydra.run.dir={tmp_path / 'run'}"
    )
    assert code == 0, output[-3000:]
    if damage == "keypoint model of another shape":
        assert (
            "holds 3 keypoints at 16 px, but perception asks for" in output
            and "deleting it so that it is rebuilt" in output
        )
    else:
        assert f"{target} is damaged" in output and "it is not loaded, and is rebuilt" in output
    assert target.read_bytes() == data  # rebuilt: the same artefact, bit for bit


def test_a_full_cache_disk_is_reported_and_no_data_is_lost(world, tmp_path, monkeypatch):
    cache = _copy_cache(world, tmp_path)
    for play in (cache / "play").glob("*.npz"):  # the play data must be generated again
        play.unlink()
    before = _snapshot(cache)
    real = np.savez_compressed

    def disk_full(file, *args, **kwargs):
        real(file, *args, **kwargs)
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(np, "savez_compressed", disk_full)
    code, output = run_py(
        *TINY, "trials=1", "logger=none", f"paths.cache_dir={cache}", f"hydra.run.dir={tmp_path / 'run'}"
    )
    assert (
        code != 0 and "no space left on the disk of" in output and "Free space there, or set paths.cache_dir=" in output
    )
    after = _snapshot(cache)
    assert {k: v for k, v in after.items() if k in before} == before  # nothing that was there changed
    assert not [
        k for k in after if k not in before and (k.endswith(".npz") or k.endswith(".tmp"))
    ]  # no partial file left
    assert json.loads((tmp_path / "run" / "run.json").read_text())["status"] == "failed"
