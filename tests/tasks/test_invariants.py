"""Every registered task, the same invariants (dm_control style).

- the exemplary motion produces the task's effect; standing still does not;
- a full episode of the exemplary motion and of random play is stable (no NaN, no warnings);
- the robot and the human executing the same motion move the objects the same way;
- the agent mask is exactly what the agent hides: hiding the agent's geoms changes only masked
  pixels, and most masked pixels.
"""

from __future__ import annotations

import numpy as np
import pytest
from hydra.utils import instantiate

from tests.conftest import CONF, compose_config
from viptl.backends.mujoco import MujocoBackend
from viptl.core.types import Trajectory
from viptl.data.play import RandomPlay

TASKS = sorted(p.stem for p in (CONF / "task").glob("*.yaml"))


def _task(name):
    return instantiate(compose_config([f"task={name}"]).task)


@pytest.fixture(scope="module", params=TASKS)
def setup(request):
    task = _task(request.param)
    robot = MujocoBackend(task, image_size=48, fps=5, settle_s=0.1)
    human = MujocoBackend(task, image_size=48, fps=5, settle_s=0.1, embodiment="human")
    yield task, robot, human
    robot.close()
    human.close()


def _run(backend, task, trajectory):
    backend.reset()
    initial = task.object_state(backend.physics)
    rollout = backend.execute(trajectory)
    return rollout, initial, task.object_state(backend.physics)


def test_exemplary_motion_has_the_effect_and_is_stable(setup):
    task, robot, _ = setup
    rollout, initial, final = _run(robot, task, task.exemplary_trajectory(robot.control_dt))
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(final))
    assert task.effect(initial, final) > task.effect_threshold


def test_standing_still_has_no_effect(setup):
    task, robot, _ = setup
    still = Trajectory(positions=np.tile(task.home, (int(task.duration_s / 0.01) + 1, 1)), dt=0.01)
    rollout, initial, final = _run(robot, task, still)
    assert rollout.stable
    assert task.effect(initial, final) < 0.5 * task.effect_threshold


def test_robot_and_human_move_the_objects_alike(setup):
    task, robot, human = setup
    trajectory = task.exemplary_trajectory(robot.control_dt)
    _, _, by_robot = _run(robot, task, trajectory)
    _, _, by_human = _run(human, task, trajectory)
    np.testing.assert_allclose(by_human, by_robot, atol=1e-9)  # agents are visual only: identical physics


def test_random_play_episode_is_stable(setup):
    task, robot, _ = setup
    play = RandomPlay(sweep_prob=0.3, seed=1)
    trajectory = play.trajectory(task, 20.0, robot.max_speed, np.random.default_rng(1))
    rollout, _, final = _run(robot, task, trajectory)
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(final))


@pytest.mark.parametrize("embodiment", ["robot", "human"])
def test_mask_is_what_the_agent_hides(setup, embodiment):
    task, robot, human = setup
    backend = robot if embodiment == "robot" else human
    backend.reset()
    rgb, mask = backend.render_frame()
    model = backend.physics.model
    agent = backend.physics.agent_geom_ids()
    saved = model.geom_rgba[agent].copy()
    try:
        model.geom_rgba[agent, 3] = 0.0  # invisible agent
        hidden, _ = backend.render_frame()
    finally:
        model.geom_rgba[agent] = saved
    changed = np.abs(rgb.astype(int) - hidden.astype(int)).sum(axis=-1) > 30
    assert mask.sum() > 0
    assert changed[~mask].mean() < 0.01, "pixels outside the mask changed when the agent was hidden"
    assert changed[mask].mean() > 0.6, "masked pixels did not change when the agent was hidden"
