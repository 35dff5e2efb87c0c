"""python -m viptl.cli.record: recordings in the simulator's formats, read back by demo.path= and play=recorded."""

from __future__ import annotations

import json

import numpy as np
import pytest

from tests.conftest import TINY_BASE, compose_config, tiny
from viptl.cli.record import film, main
from viptl.data.play import PlayData
from viptl.run.experiment import run
from viptl.run.folder import read_trials

SIM = ["backend=kinova", "backend.arm=sim", *TINY_BASE]


def test_recorded_play_and_demo_drive_a_run_like_generated_ones(tmp_path, one_torch_thread):
    robot, human, demo = tmp_path / "robot.npz", tmp_path / "human.npz", tmp_path / "demo.mp4"
    cache = f"paths.cache_dir={tmp_path / 'cache'}"
    assert main(["play", "--agent", "robot", "--minutes", "0.05", "--out", str(robot), *SIM, cache]) == 0
    assert main(["play", "--agent", "human", "--minutes", "0.05", "--out", str(human), *SIM, cache]) == 0
    assert main(["demo", "--out", str(demo), *SIM, cache]) == 0
    play = PlayData.load(robot)
    assert (
        play.embodiment == "robot" and play.ee_positions.shape == (len(play.video), 3) and len(play.video) == 31
    )  # 3 s at 10 fps
    assert PlayData.load(human).ee_positions is None
    overrides = [
        *(o for o in tiny("viptl") if not o.startswith("play.")),
        "backend=kinova",
        "backend.arm=sim",
        "play=recorded",
        f"play.robot={robot}",
        f"play.human={human}",
        f"demo.path={demo}",
        "trials=2",
        "optimizer.imagined.segment_steps=3",
    ]
    run(compose_config(overrides, cache_dir=tmp_path / "cache"), output_dir=tmp_path / "run")
    rows = read_trials(tmp_path / "run" / "trials.csv")
    assert len(rows) == 2 and all(r["status"] == "ok" for r in rows)
    assert all(np.isnan(r["score"]) for r in rows)  # a demo from a file has no tau_E: no score, never 0
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["best_score"] is None


def test_play_recorded_without_its_files_says_how_to_record_them(tmp_path):
    with pytest.raises(ValueError, match="viptl.cli.record play --agent human"):
        run(
            compose_config(
                [*(o for o in tiny("random") if not o.startswith("play.")), "play=recorded", "trials=1"],
                cache_dir=tmp_path / "c",
            ),
            output_dir=tmp_path / "run",
        )
    assert not (tmp_path / "run").exists() and not (tmp_path / "c").exists()  # refused at start-up


def test_refusals(tmp_path, capsys):
    existing = tmp_path / "x.npz"
    existing.write_bytes(b"")
    assert main(["play", "--agent", "robot", "--out", str(existing), *SIM]) == 2
    assert "exists" in capsys.readouterr().err and existing.read_bytes() == b""  # never overwritten
    assert main(["demo", "--out", str(tmp_path / "demo.npz"), *SIM]) == 2
    assert "must end in .mp4" in capsys.readouterr().err
    assert main(["table", "--out", str(tmp_path / "t.npy"), *SIM]) == 2
    assert "real camera" in capsys.readouterr().err
    assert main(["play", "--agent", "robot", "--out", str(tmp_path / "p.npz"), "backend=kinova", *TINY_BASE]) == 2
    assert "backend.task_to_base" in capsys.readouterr().err  # the real arm's calibration first
    calibrated = [
        "backend.workspace_low=[-1,-1,0]",
        "backend.workspace_high=[1,1,1]",
        "backend.task_to_base=[1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]",
    ]
    assert (
        main(["play", "--agent", "robot", "--out", str(tmp_path / "p.npz"), "backend=kinova", *TINY_BASE, *calibrated])
        == 2
    )
    assert "kortex_api" in capsys.readouterr().err


def test_film_takes_one_frame_per_period_on_the_clock():
    class Camera:
        def __init__(self):
            self.reads = []

        def read(self):
            self.reads.append(now[0])
            return type("Frame", (), {"rgb": np.full((4, 4, 3), len(self.reads), np.uint8)})()

    now = [0.0]
    camera = Camera()
    frames = film(camera, seconds=1.0, fps=10.0, clock=lambda: now[0], sleep=lambda d: now.__setitem__(0, now[0] + d))
    assert frames.shape == (10, 4, 4, 3)
    np.testing.assert_allclose(camera.reads, np.arange(10) / 10, atol=1e-12)
