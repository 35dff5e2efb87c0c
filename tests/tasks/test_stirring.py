"""The stirring task: settled food, the exemplary circles mix it, stillness does not, embodiments agree."""

import mujoco
import numpy as np
import pytest

from viptl.backends.mujoco import MujocoBackend
from viptl.core.types import Trajectory
from viptl.tasks.stirring import FLOOR_Z, SPOON_HEAD_RADIUS, StirringTask, mixing_index

N_PERIODS, PERIOD_S = 2, 2.0  # two circles: enough to mix well above the threshold


@pytest.fixture(scope="module")
def task():
    return StirringTask(n_periods=N_PERIODS, period_s=PERIOD_S)


@pytest.fixture(scope="module")
def robot(task):
    with MujocoBackend(task, image_size=48, settle_s=0.1) as backend:
        yield backend


@pytest.fixture(scope="module")
def human(task):
    with MujocoBackend(task, image_size=48, settle_s=0.1, embodiment="human") as backend:
        yield backend


def _run(backend, task, trajectory):
    backend.reset()
    initial = task.object_state(backend.physics)
    rollout = backend.execute(trajectory)
    return rollout, initial, task.object_state(backend.physics)


@pytest.fixture(scope="module")
def robot_stirs(task, robot):
    return _run(robot, task, task.exemplary_trajectory(robot.control_dt))


# ------------------------------------------------------------------------------ initial state
def test_initial_state_is_settled_and_separated(task, robot):
    robot.reset()
    grains = task.granule_positions(robot.physics)
    assert grains.shape == (task.n_grains, 3)
    np.testing.assert_allclose(grains, task.initial_positions, atol=1e-9)
    assert np.all(task.in_tray(grains))
    np.testing.assert_allclose(grains[:, 2], FLOOR_Z + task.grain_radius)
    # No grain overlaps another by more than a millimetre, nor the spoon head at home.
    dist = np.linalg.norm(grains[:, None, :2] - grains[None, :, :2], axis=-1) + np.eye(len(grains))
    assert dist.min() > 2 * task.grain_radius - 0.001
    head = task.spoon_tip(task.home)[:2]
    assert np.linalg.norm(grains[:, :2] - head, axis=1).min() > SPOON_HEAD_RADIUS + task.grain_radius - 0.001
    # Two colours, one per half.
    labels = task.grain_labels
    assert 0.4 < labels.mean() < 0.6
    assert np.all(grains[labels == 0, 0] < 0.005) and np.all(grains[labels == 1, 0] > -0.005)
    assert task.mixing(grains) < 0.2


def test_standing_still_moves_nothing(task, robot):
    still = Trajectory(positions=np.tile(task.home, (int(task.duration_s / 0.01) + 1, 1)), dt=0.01)
    rollout, initial, final = _run(robot, task, still)
    assert rollout.stable, rollout.sim_warnings
    assert task.mean_displacement(initial, final) < 0.002
    assert task.effect(initial, final) < 0.5 * task.effect_threshold


# --------------------------------------------------------------------------------- stirring
def test_exemplary_motion_starts_at_rest_and_circles(task):
    dt = 0.01
    positions = task.exemplary_trajectory(dt).positions
    np.testing.assert_allclose(positions[0], task.home)
    speed = np.linalg.norm(np.diff(positions, axis=0), axis=1) / dt
    assert speed[0] < 0.01 and speed.max() < 0.5
    assert np.all(task.workspace.contains(positions)) and np.all(task.waypoint_bounds.contains(positions))
    # From the second period on: circles of circle_radius about home, one per period.
    t = np.linspace(PERIOD_S, 3 * PERIOD_S, 50)
    np.testing.assert_allclose(task.exemplary_motion(t + PERIOD_S), task.exemplary_motion(t), atol=1e-12)
    radius = np.linalg.norm(task.exemplary_motion(t)[:, :2] - task.home[:2], axis=1)
    np.testing.assert_allclose(radius, task.circle_radius)


def test_exemplary_episode_stirs_stably(task, robot_stirs):
    rollout, initial, final = robot_stirs
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(final))
    assert np.all(task.in_tray(final)), "grains left the tray"
    assert task.effect(initial, final) > task.effect_threshold
    assert task.mean_displacement(initial, final) > 0.01


def test_fast_motion_into_the_corners_is_stable(task, robot):
    # Jumps across (and beyond) the workspace: the backend drives the spoon at full speed into
    # the clipped corners, pressing the food against the walls.
    rng = np.random.default_rng(0)
    targets = rng.uniform(task.workspace.low - 0.05, task.workspace.high + 0.05, size=(30, 3))
    rollout, _, final = _run(robot, task, Trajectory(positions=np.repeat(targets, 10, axis=0), dt=0.01))
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(final)) and np.all(task.in_tray(final))
    tips = task.spoon_tip(rollout.ee_positions)
    assert np.abs(tips[:, :2]).max() <= task.tip_limit + 1e-9


# ------------------------------------------------------------------------------ embodiments
def test_robot_and_human_move_the_grains_alike(task, human, robot_stirs):
    _, _, by_robot = robot_stirs
    _, _, by_human = _run(human, task, task.exemplary_trajectory(human.control_dt))
    assert np.linalg.norm(by_human - by_robot, axis=1).mean() < 0.003


@pytest.mark.parametrize("embodiment", ["robot", "human"])
def test_agent_mask_covers_neither_grains_nor_spoon(task, robot, human, embodiment):
    backend = robot if embodiment == "robot" else human
    model = backend.physics.model
    agent = backend.physics.agent_geom_ids()
    names = [model.geom(g).name for g in agent]
    assert names and all(n.startswith("ee_") for n in names)
    grains = [g for g in range(model.ngeom) if model.geom(g).name.startswith("grain_")]
    tool = [g for g in range(model.ngeom) if model.geom(g).name.startswith("tool_")]
    seg_renderer = mujoco.Renderer(model, backend.image_size, backend.image_size)
    seg_renderer.enable_segmentation_rendering()
    agent_seen = 0
    try:
        backend.reset()
        for target in (task.home, task.home + [0.05, 0.0, 0.0], task.home + [0.0, -0.05, 0.01]):
            backend.physics.ee_position = target
            mujoco.mj_forward(model, backend.physics.data)
            _, mask = backend.render_frame()
            seg_renderer.update_scene(backend.physics.data, camera="top")
            seg = seg_renderer.render()
            is_geom = seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM
            grain_px = is_geom & np.isin(seg[..., 0], grains)
            tool_px = is_geom & np.isin(seg[..., 0], tool)
            agent_seen += int(mask.sum() > 0)
            assert grain_px.sum() > 100 and tool_px.sum() > 0
            assert not np.any(mask & (grain_px | tool_px))
    finally:
        seg_renderer.close()
    # The oblique camera keeps the gripper mostly out of view; it must be seen somewhere.
    assert agent_seen >= 1, "the agent is out of view in every pose: the test checks nothing"


# ------------------------------------------------------------------------------- mixing index
def test_mixing_index_separated_random_and_interleaved():
    xs, ys = np.meshgrid(np.arange(20) * 0.012, np.arange(10) * 0.012, indexing="ij")
    rng = np.random.default_rng(0)
    grid = np.stack([xs.ravel(), ys.ravel()], axis=1) + rng.uniform(-5e-4, 5e-4, size=(200, 2))  # no distance ties
    halves = (xs.ravel() >= 10 * 0.012).astype(int)
    checker = ((np.round(xs.ravel() / 0.012) + np.round(ys.ravel() / 0.012)) % 2).astype(int)
    random = rng.permutation(halves)
    separated = mixing_index(grid, halves, k=4)
    interleaved = mixing_index(grid, checker, k=4)
    mixed = mixing_index(grid, random, k=4)
    assert separated < 0.2
    assert 0.8 < mixed < 1.2
    assert interleaved > 1.8  # every grain's four nearest neighbours have the other colour
    # It depends on who neighbours whom, not on the scale, the grains' order or which label is which.
    order = rng.permutation(len(grid))
    assert mixing_index(grid[order] * 3 + 1.0, 1 - halves[order], k=4) == pytest.approx(separated)


def test_mixing_index_refuses_bad_input():
    with pytest.raises(ValueError, match="two labels"):
        mixing_index(np.zeros((5, 2)), np.zeros(5))
    with pytest.raises(ValueError, match="positions"):
        mixing_index(np.zeros((5, 2)), np.array([0, 1]))


# ------------------------------------------------------------------------------- parameters
def test_a_workspace_reaching_the_walls_is_refused():
    with pytest.raises(ValueError, match="tray walls"):
        StirringTask(workspace_low=(-0.1, -0.178, 0.561))
    with pytest.raises(ValueError, match="tray floor"):
        StirringTask(
            workspace_low=(-0.068, -0.178, 0.5), waypoint_low=(-0.065, -0.175, 0.55), play_low=(-0.06, -0.17, 0.55)
        )
    with pytest.raises(ValueError, match="holds at most"):
        StirringTask(n_grains=1000)
