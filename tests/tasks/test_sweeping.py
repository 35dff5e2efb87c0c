"""Sweeping: the zone count, the layout, the lifted strokes, and what they do to the grains."""

import mujoco
import numpy as np
import pytest

from viptl.backends.mujoco import MujocoBackend
from viptl.core.types import Trajectory
from viptl.tasks.sweeping import BRISTLE_DEPTH, TABLE_TOP_Z, SweepingTask, fraction_inside, hex_lattice


@pytest.fixture(scope="module")
def task():
    return SweepingTask()


@pytest.fixture(scope="module")
def robot(task):
    with MujocoBackend(task, image_size=64, settle_s=0.1) as backend:
        yield backend


@pytest.fixture(scope="module")
def human(task):
    with MujocoBackend(task, image_size=64, settle_s=0.1, embodiment="human") as backend:
        yield backend


def _run(backend, task, trajectory):
    backend.reset()
    initial = task.object_state(backend.physics)
    rollout = backend.execute(trajectory)
    return rollout, initial, task.object_state(backend.physics)


@pytest.fixture(scope="module")
def robot_sweeps(task, robot):
    return _run(robot, task, task.exemplary_trajectory(robot.control_dt))


def _brush_bottom_z(task, positions):
    return task.brush_bottom(positions)[:, 2] - TABLE_TOP_Z


# ------------------------------------------------------------------------------- zone count
def test_fraction_inside_counts_centres_in_the_rectangle():
    points = np.array([[0.0, 0.0, 0.4], [0.5, 0.5, 0.4], [1.0, 1.0, 0.4], [1.5, 0.5, 0.4], [0.5, -0.1, 0.4]])
    assert fraction_inside(points, np.zeros(2), np.ones(2)) == pytest.approx(3 / 5)  # the corners count
    assert fraction_inside(points[:, :2], np.array([0.4, 0.4]), np.array([2.0, 2.0])) == pytest.approx(3 / 5)
    assert fraction_inside(np.zeros((0, 3)), np.zeros(2), np.ones(2)) == 0.0
    with pytest.raises(ValueError, match="shape"):
        fraction_inside(np.zeros(3), np.zeros(2), np.ones(2))


def test_hex_lattice_rows_are_offset_by_half_a_spacing():
    points = hex_lattice(np.array([0.0, 0.0]), np.array([0.02, 0.02]), 0.01)
    row = 0.01 * np.sqrt(3) / 2
    expected = [(0.0, 0.0), (0.01, 0.0), (0.02, 0.0), (0.005, row), (0.015, row), (0.0, 2 * row), (0.01, 2 * row)]
    expected += [(0.02, 2 * row)]
    np.testing.assert_allclose(points, expected, atol=1e-12)
    dist = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points))
    assert dist.min() == pytest.approx(0.01)


def test_effect_counts_grains_moved_into_the_zone_not_motion(task):
    initial = task.initial_positions
    half = initial.copy()
    half[: task.n_grains // 2, :2] = (task.zone_low + task.zone_high) / 2  # half the grains into the zone
    assert task.effect(initial, half) == pytest.approx((task.n_grains // 2) / task.n_grains)
    away = initial.copy()
    away[:, 0] -= 0.1  # every grain pushed 10 cm away from the zone: motion, no sweeping
    assert task.effect(initial, away) == 0.0
    assert task.effect(half, initial) < 0  # grains taken out of the zone count against it


# ------------------------------------------------------------------------------ initial state
def test_initial_grains_lie_apart_on_the_table_outside_the_zone(task, robot):
    robot.reset()
    grains = task.grain_positions(robot.physics)
    assert grains.shape == (task.n_grains, 3) and task.n_grains == 48
    np.testing.assert_allclose(grains, task.initial_positions, atol=1e-12)
    np.testing.assert_allclose(grains[:, 2], TABLE_TOP_Z + task.grain_radius)
    assert fraction_inside(grains, task.spread_low, task.spread_high) == 1.0
    dist = np.linalg.norm(grains[:, None, :2] - grains[None, :, :2], axis=-1) + np.eye(len(grains))
    assert dist.min() > 2 * task.grain_radius  # apart: the initial state is at rest
    assert task.in_zone(grains) == 0.0
    assert np.all(grains[:, 0] < task.zone_low[0] - task.grain_radius)
    # At home the brush hovers above the grains' tops and behind them.
    brush = task.brush_bottom(task.home)
    assert brush[2] - TABLE_TOP_Z > 2 * task.grain_radius
    assert brush[0] + BRISTLE_DEPTH / 2 < grains[:, 0].min() - task.grain_radius


def test_standing_still_moves_nothing(task, robot):
    still = Trajectory(positions=np.tile(task.home, (int(task.duration_s / 0.01) + 1, 1)), dt=0.01)
    rollout, initial, final = _run(robot, task, still)
    assert rollout.stable, rollout.sim_warnings
    np.testing.assert_allclose(final, initial, atol=1e-9)
    assert task.effect(initial, final) == 0.0


# ---------------------------------------------------------------------------- the strokes
def test_exemplary_strokes_push_down_lift_back_and_shift(task):
    period = task.period_s
    t = np.linspace(0.0, 3 * period, 601)
    ex = task.exemplary_motion(t)
    np.testing.assert_allclose(ex[0], task.home, atol=1e-12)
    start = np.diff(task.exemplary_motion(np.array([0.0, 1e-6])), axis=0)[0] / 1e-6
    assert abs(start[0]) < 1e-4 and start[2] < 0  # at rest along x, the brush coming down
    speed = np.linalg.norm(np.diff(ex, axis=0), axis=1) / (t[1] - t[0])
    assert speed.max() < 0.9 * 0.5  # trackable under the backend's 0.5 m/s bound
    # One period later: the same stroke, stroke_shift further along y.
    np.testing.assert_allclose(task.exemplary_motion(t + period), ex + [0.0, task.stroke_shift, 0.0], atol=1e-12)
    phase = (t / period) % 1.0
    bottom = _brush_bottom_z(task, ex)
    push, ret = (phase > 0.1) & (phase < 0.4), (phase > 0.6) & (phase < 0.9)
    assert np.all(bottom[push] < task.grain_radius)  # below the grains' centres: pushing them
    assert np.all(bottom[ret] > 2 * task.grain_radius)  # above the grains' tops: passing over them
    assert bottom.min() == pytest.approx(task.brush_clearance)
    assert bottom.max() == pytest.approx(task.brush_clearance + task.lift_height, abs=1e-4)
    dx = np.diff(ex[:, 0])
    assert np.all(dx[push[:-1]] > 0) and np.all(dx[ret[:-1]] < 0)  # toward the zone, then back
    # The push ends in the zone: grains in front of the bristles are left inside it.
    front = task.brush_bottom(ex)[:, 0].max() + BRISTLE_DEPTH / 2 + task.grain_radius
    assert task.zone_low[0] < front < task.zone_high[0]


def test_the_boxes_contain_the_strokes_and_keep_the_brush_above_the_table(task):
    dt = 0.01
    assert np.all(task.waypoint_bounds.contains(task.exemplary_trajectory(dt).positions))
    # The demo may start a quarter period into the cycle (demo.phase_range): still inside the workspace.
    t = np.arange(0.0, task.duration_s + 0.25 * task.period_s, dt)
    assert np.all(task.workspace.contains(task.exemplary_motion(t)))
    assert task.brush_bottom(task.workspace.low)[2] >= TABLE_TOP_Z
    for box in (task.waypoint_bounds, task.play_region):
        assert task.workspace.contains(box.low) and task.workspace.contains(box.high)
    # Play reaches the grains: its bottom pushes them, its top lifts the brush over them.
    play_bottom = _brush_bottom_z(task, np.stack([task.play_region.low, task.play_region.high]))
    assert play_bottom[0] < task.grain_radius < 2 * task.grain_radius < play_bottom[1]


def test_exemplary_strokes_sweep_the_grains_into_the_zone(task, robot_sweeps):
    rollout, initial, final = robot_sweeps
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(final))
    np.testing.assert_allclose(final[:, 2], TABLE_TOP_Z + task.grain_radius)  # they slide on the table
    assert task.effect(initial, final) > 0.8 > task.effect_threshold


def test_each_stroke_sweeps_more_grains_in():
    effects = []
    for n_periods in (1, 2, 4):
        task = SweepingTask(n_periods=n_periods)
        with MujocoBackend(task, render=False) as backend:
            _, initial, final = _run(backend, task, task.exemplary_trajectory(backend.control_dt))
        effects.append(task.effect(initial, final))
    assert 0.2 < effects[0] < effects[1] < effects[2]
    assert effects[0] < SweepingTask.effect_threshold  # one stroke does not sweep half the grains


def test_lifting_on_the_return_sweeps_more_than_returning_at_push_height(task, robot, robot_sweeps):
    _, initial, lifted = robot_sweeps
    flat = task.exemplary_trajectory(robot.control_dt)
    positions = flat.positions.copy()
    positions[:, 2] = task.home[2] - task.lift_height / 4  # the bristles at push height throughout
    rollout, _, dragged = _run(robot, task, Trajectory(positions=positions, dt=flat.dt))
    assert rollout.stable
    assert task.effect(initial, dragged) < task.effect(initial, lifted) - 0.1


def test_fast_motion_pressing_onto_the_grains_is_stable(task, robot):
    # Jumps across (and beyond) the workspace, every other one straight down onto the grains: the
    # backend drives the brush at full speed, its bottom onto grains that cannot move down.
    rng = np.random.default_rng(0)
    targets = rng.uniform(task.workspace.low - 0.05, task.workspace.high + 0.05, size=(40, 3))
    targets[::2, 2] = task.workspace.low[2] - 0.05
    rollout, _, final = _run(robot, task, Trajectory(positions=np.repeat(targets, 10, axis=0), dt=0.01))
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(final))
    np.testing.assert_allclose(final[:, 2], TABLE_TOP_Z + task.grain_radius)
    assert np.abs(final[:, :2]).max() < 0.4  # on the table


# ----------------------------------------------------------------------------------- camera
def _segmentation(backend, task, positions):
    """Per position: (grain pixels, brush pixels, agent mask) of the task camera, bool (H, W) each."""
    model = backend.physics.model
    grains = [g for g in range(model.ngeom) if model.geom(g).name.startswith("grain_")]
    brush = [g for g in range(model.ngeom) if model.geom(g).name in ("tool_bristles", "tool_back")]
    renderer = mujoco.Renderer(model, backend.image_size, backend.image_size)
    renderer.enable_segmentation_rendering()
    out = []
    try:
        backend.reset()
        for p in positions:
            backend.physics.ee_position = p
            mujoco.mj_forward(model, backend.physics.data)
            _, mask = backend.render_frame()
            renderer.update_scene(backend.physics.data, camera="top")
            seg = renderer.render()
            is_geom = seg[..., 1] == mujoco.mjtObj.mjOBJ_GEOM
            out.append((is_geom & np.isin(seg[..., 0], grains), is_geom & np.isin(seg[..., 0], brush), mask))
    finally:
        renderer.close()
    return out


@pytest.mark.parametrize("embodiment", ["robot", "human"])
def test_the_camera_sees_grains_and_brush_and_the_agent_hides_neither(task, robot, human, embodiment):
    backend = robot if embodiment == "robot" else human
    agent = backend.physics.agent_geom_ids()
    assert all(backend.physics.model.geom(g).name.startswith("ee_") for g in agent)
    positions = task.exemplary_motion(np.linspace(0.0, task.duration_s, 17))
    views = _segmentation(backend, task, positions)
    for grain_px, brush_px, mask in views:
        assert grain_px.sum() > 100 and brush_px.sum() > 20  # at 64 px
        assert not np.any(mask & (grain_px | brush_px))
    assert sum(int(mask.sum() > 0) for _, _, mask in views) >= 4, "the agent is never in view: nothing is checked"


def test_the_lift_shows_in_the_frames(task, robot):
    # Mid push and mid return the brush is at the same x; only its height (and the drift) differ.
    t = np.array([0.25, 0.75]) * task.period_s
    (_, down, _), (_, up, _) = _segmentation(robot, task, task.exemplary_motion(t))
    rows = [np.nonzero(px)[0].mean() for px in (down, up)]
    cols = [np.nonzero(px)[1].mean() for px in (down, up)]
    assert abs(rows[1] - rows[0]) > 4  # pixels at 64 px
    assert abs(cols[1] - cols[0]) < 2


# ------------------------------------------------------------------------------- parameters
def test_inconsistent_layouts_are_refused():
    with pytest.raises(ValueError, match="into the table"):
        SweepingTask(workspace_low=(-0.13, -0.15, 0.45))
    with pytest.raises(ValueError, match="outside the zone"):
        SweepingTask(zone_low=(0.0, -0.09))
    with pytest.raises(ValueError, match="behind the grains"):
        SweepingTask(stroke_start_x=-0.095, stroke_length=0.145)
    with pytest.raises(ValueError, match="exemplary strokes"):
        SweepingTask(stroke_length=0.2)
    with pytest.raises(ValueError, match="grain_spacing"):
        SweepingTask(grain_spacing=0.014)
    with pytest.raises(ValueError, match="clear the grains"):
        SweepingTask(lift_height=0.04)
