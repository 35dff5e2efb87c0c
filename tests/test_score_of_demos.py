"""The evaluation belongs to the demo: tau_E, absent scores for file demos, the task-effect column."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hydra.utils import instantiate

from tests.conftest import compose_config, tiny
from viptl.artifacts.chain import Artifacts
from viptl.backends.mujoco import MujocoBackend
from viptl.core.types import Trajectory, Video
from viptl.data.demo import Demo, DemoSource
from viptl.data.video import write_video
from viptl.run.experiment import run
from viptl.run.folder import read_trials
from viptl.score import Evaluator, resample, score_trajectory
from viptl.tasks.rope import RopeTask
from viptl.tasks.stirring import StirringTask
from viptl.tasks.sweeping import SweepingTask
from viptl.tasks.wiping import WipingTask

TASKS = (WipingTask, RopeTask, StirringTask, SweepingTask)


def _generated(task, seed: int, jitter_m: float = 0.003, n_periods: int = 4) -> tuple[Demo, Trajectory]:
    """A demo's metadata as DemoSource makes it (no video needed) and the hand's reference trajectory."""
    source = DemoSource(n_periods=n_periods, seed=seed, jitter_m=jitter_m, phase_range=(0.0, 0.25))
    hand, periods, speed, phase = source.human_trajectory(task, np.random.default_rng(seed))
    video = Video(frames=np.zeros((2, 8, 8, 3), np.uint8), fps=10.0)
    return Demo(video=video, source="generated", true_periods=periods, speed=speed, phase_s=phase), hand


@pytest.mark.parametrize("task_cls", TASKS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_tau_e_is_the_hands_motion_without_its_jitter(task_cls, seed):
    task = task_cls()
    demo, hand = _generated(task, seed, jitter_m=0.0)
    tau = demo.exemplary_trajectory(task, dt=hand.dt)
    np.testing.assert_allclose(tau.positions, hand.positions, atol=1e-12)
    assert Evaluator.for_demo(task, demo, dt=0.01)(hand.positions).score == pytest.approx(1.0)
    # With its 3 mm (rms per axis) jitter, the demonstrator's own hand scores 0.96-0.97 on wiping and
    # rope; 0.88-0.91 on stirring, whose circles of 4.5 cm radius about home make d_0 only 5.7 cm;
    # 0.95-0.96 on sweeping, whose 15.5 cm strokes make d_0 16 cm against wiping's 24 cm.
    demo, hand = _generated(task, seed)
    evaluate = Evaluator.for_demo(task, demo, dt=0.01)
    assert evaluate(hand.positions).score >= {"stirring": 0.85, "sweeping": 0.93}.get(task.name, 0.95)


@pytest.mark.parametrize("task_cls", TASKS)
def test_a_perfect_imitation_at_the_robots_own_pace_scores_near_one(task_cls):
    """The demo's motion replayed at another speed (time-normalised) scores ~1; from phase 0 it does not."""
    task = task_cls()
    demo, _ = _generated(task, seed=1)
    assert demo.phase_s / task.period_s > 0.1  # a demo that starts well into the cycle
    tau = demo.exemplary_trajectory(task, dt=0.01).positions
    robot = resample(tau, int(round(demo.true_periods * task.period_s / 0.01)) + 1)  # the robot's own period
    evaluate = Evaluator.for_demo(task, demo, dt=0.01)
    assert evaluate(robot).score > 0.99
    from_phase_zero = task.exemplary_motion(np.arange(len(robot)) * 0.01)
    assert evaluate(from_phase_zero).score < evaluate(robot).score - 0.05


@pytest.mark.parametrize("task_name", ["wiping", "rope", "stirring", "sweeping"])
def test_a_perfect_imitation_executed_by_the_simulated_robot_scores_near_one(tmp_path, task_name):
    cfg = compose_config(
        [f"task={task_name}", "backend.image_size=32", "demo.n_periods=3", "demo.seed=2"], cache_dir=tmp_path
    )
    task = instantiate(cfg.task)
    demo = Artifacts.from_config(cfg, task).demo()
    assert demo.has_exemplary and demo.phase_s is not None
    with MujocoBackend(task, image_size=32, fps=5, render=False) as backend:
        tau = demo.exemplary_trajectory(task, dt=backend.control_dt)
        rollout = backend.execute(tau)
    assert Evaluator.for_demo(task, demo, dt=0.01)(rollout.ee_positions).score >= 0.95
    assert rollout.tracking_error < 0.01


def test_the_score_is_kappa_of_the_l1_distance():
    exemplary = np.stack([np.linspace(0, 1, 11), np.zeros(11), np.zeros(11)], axis=1)
    home = np.zeros(3)
    s = score_trajectory(exemplary + [0.1, 0.0, 0.0], exemplary, home)
    assert s.distance == pytest.approx(0.1) and s.reference == pytest.approx(0.5)
    assert s.score == pytest.approx(1 - 0.1 / 0.5)
    assert Evaluator(None, home)(exemplary) is None


def test_a_demo_from_a_file_records_no_score(tmp_path):
    cache = tmp_path / "cache"
    cfg = compose_config([*tiny("random")], cache_dir=cache)
    task = instantiate(cfg.task)
    video = write_video(tmp_path / "demo.mp4", Artifacts.from_config(cfg, task).demo().video)
    out = tmp_path / "run"
    best = run(
        compose_config([*tiny("random"), f"demo.path={video}", "trials=3", "logger=none"], cache_dir=cache),
        output_dir=out,
    )
    assert best is None
    header = (out / "trials.csv").read_text().splitlines()[0].split(",")
    rows = [dict(zip(header, line.split(","))) for line in (out / "trials.csv").read_text().splitlines()[1:]]
    assert len(rows) == 3
    assert all(r["score"] == "" and r["best_score"] == "" and r["distance"] == "" for r in rows)
    assert all(r["effect"] != "" and r["success"] in ("0", "1") for r in rows)  # the effect is still measured
    summary = json.loads((out / "summary.json").read_text())
    assert summary["best_score"] is None and summary["best_effect"] is not None
    with pytest.raises(ValueError, match="objective=keypoint"):
        run(
            compose_config(
                [*tiny("random"), f"demo.path={video}", "objective=trajectory", "trials=1", "logger=none"],
                cache_dir=cache,
            ),
            output_dir=tmp_path / "oracle",
        )


def test_the_effect_column_is_task_effect_of_the_execution(tmp_path, monkeypatch):
    """Watch the objects from outside the experiment (the backend's reset and the end of execute)."""
    from viptl.backends.mujoco.backend import MujocoBackend as Backend

    seen = []  # (initial, final) object states of each execution, observed independently
    reset, execute = Backend.reset, Backend.execute

    def watched_reset(self):
        reset(self)
        self.watched_initial = self.task.object_state(self.physics).copy()

    def watched_execute(self, trajectory):
        rollout = execute(self, trajectory)
        seen.append((self.watched_initial, self.task.object_state(self.physics).copy()))
        return rollout

    cfg = compose_config([*tiny("random"), "trials=3", "logger=none", "seed=4"], cache_dir=tmp_path / "cache")
    task = instantiate(cfg.task)
    run(cfg, output_dir=tmp_path / "first")  # demo, play and keypoint model are cached: only trials execute below
    monkeypatch.setattr(Backend, "reset", watched_reset)
    monkeypatch.setattr(Backend, "execute", watched_execute)
    out = tmp_path / "run"
    run(cfg, output_dir=out)
    rows = read_trials(out / "trials.csv")
    assert len(seen) == len(rows) == 3
    for row, (initial, final) in zip(rows, seen):
        effect = task.effect(initial, final)
        assert row["effect"] == pytest.approx(effect, rel=1e-5, abs=1e-9)
        assert row["success"] == float(effect > task.effect_threshold)
        assert 0 <= row["tracking_m"] < 0.01  # the plan respects the speed bound: it is the motion
    assert np.all(np.isfinite([r["score"] for r in rows]))
