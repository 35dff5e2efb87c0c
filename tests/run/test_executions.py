"""A trajectory proposed again on a deterministic backend reuses its rollout, and that changes no result."""

from __future__ import annotations

import numpy as np
import pytest
from hydra.utils import instantiate

from tests.conftest import compose_config, tiny
from viptl.backends.mujoco.backend import MujocoBackend
from viptl.core.types import Rollout, Trajectory
from viptl.run.executions import Executions
from viptl.run.experiment import run
from viptl.run.folder import read_trials


class CountingBackend:
    """Records every trajectory it executes; fails the executions whose number is in ``fail``."""

    def __init__(self, deterministic: bool, fail: tuple[int, ...] = ()) -> None:
        self.deterministic, self.fail, self.executed = deterministic, fail, []

    def execute(self, trajectory: Trajectory) -> Rollout:
        self.executed.append(trajectory)
        if len(self.executed) in self.fail:
            raise ConnectionError("arm not responding")
        positions = np.asarray(trajectory.positions, dtype=float)
        frames = np.zeros((0, 8, 8, 3), np.uint8)
        return Rollout(
            ee_positions=positions.copy(), dt=trajectory.dt, frames=frames, agent_masks=None, frame_times=np.zeros(0)
        )


def _line(end: float, steps: int = 5, dt: float = 0.01) -> Trajectory:
    return Trajectory(positions=np.linspace([0.0, 0.0, 0.4], [end, 0.0, 0.4], steps), dt=dt)


def test_a_deterministic_backend_executes_each_distinct_trajectory_once():
    backend = CountingBackend(deterministic=True)
    executions = Executions(backend)
    first = executions.execute(_line(0.1))
    again = executions.execute(_line(0.1))  # equal values, another object
    other = executions.execute(_line(0.2))
    assert len(backend.executed) == 2 and again is first and other is not first
    assert executions.reused == 1
    # The same positions at another control period, or one step longer, are other trajectories.
    executions.execute(_line(0.1, dt=0.02))
    executions.execute(_line(0.1, steps=6))
    assert len(backend.executed) == 4


def test_a_backend_that_is_not_deterministic_executes_every_trajectory():
    backend = CountingBackend(deterministic=False)
    executions = Executions(backend)
    for _ in range(3):
        executions.execute(_line(0.1))
    assert len(backend.executed) == 3 and executions.reused == 0


def test_only_the_most_recent_trajectories_are_kept_and_a_failed_execution_is_tried_again():
    backend = CountingBackend(deterministic=True, fail=(2,))
    executions = Executions(backend, capacity=2)
    executions.execute(_line(0.1))
    with pytest.raises(ConnectionError):
        executions.execute(_line(0.2))  # the second execution fails: nothing kept for it
    executions.execute(_line(0.2))  # executed again, kept now
    executions.execute(_line(0.3))  # a third trajectory: the least recently used (0.1) goes
    executions.execute(_line(0.2))  # kept
    executions.execute(_line(0.1))  # executed again
    assert [float(t.positions[-1, 0]) for t in backend.executed] == [0.1, 0.2, 0.2, 0.3, 0.1]
    with pytest.raises(ValueError, match="capacity"):
        Executions(backend, capacity=0)


def test_the_mujoco_backend_executes_a_trajectory_alike_whatever_it_executed_before(one_torch_thread):
    """What makes reuse exact: every episode starts from the reset scene, so a rollout depends on its trajectory
    alone (positions, frames and the objects' states bit for bit)."""
    cfg = compose_config(tiny())
    task = instantiate(cfg.task)
    factory = instantiate(cfg.backend)
    trajectory = task.exemplary_trajectory(cfg.backend.control_dt)
    other = Trajectory(positions=trajectory.positions[::-1].copy(), dt=trajectory.dt)
    with factory(task=task) as fresh, factory(task=task) as used:
        assert fresh.deterministic
        used.execute(other)
        a, b = fresh.execute(trajectory), used.execute(trajectory)
    assert np.array_equal(a.ee_positions, b.ee_positions) and np.array_equal(a.frames, b.frames)
    assert len(a.frames) > 0 and np.array_equal(a.final_object_state, b.final_object_state)


def test_a_direct_imitation_run_simulates_its_one_skill_once_and_its_rows_are_those_of_executing_it_each_time(
    tmp_path, monkeypatch, one_torch_thread
):
    overrides = [*tiny("direct"), "optimizer.steps=50", "trials=3", "logger=none"]
    run(compose_config([*overrides, "trials=1"]), output_dir=tmp_path / "artefacts")  # demo, play and models cached
    executed = []
    original = MujocoBackend.execute

    def counting(self, trajectory):
        executed.append(trajectory)
        return original(self, trajectory)

    monkeypatch.setattr(MujocoBackend, "execute", counting)
    run(compose_config(overrides), output_dir=tmp_path / "reused")
    assert len(executed) == 1  # the one skill, proposed at every trial, simulated at the first
    monkeypatch.setattr(MujocoBackend, "deterministic", False)
    run(compose_config(overrides), output_dir=tmp_path / "executed")
    assert len(executed) == 1 + 3
    reused, executed_rows = (read_trials(tmp_path / name / "trials.csv") for name in ("reused", "executed"))
    columns = ["objective", "score", "distance", "effect", "tracking_m", "best_trial", "status"]
    assert [[r[c] for c in columns] for r in reused] == [[r[c] for c in columns] for r in executed_rows]
    assert len({r["objective"] for r in reused}) == 1
