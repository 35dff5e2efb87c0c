"""Rope winding: the winding angle, the scene, and what the exemplary motion does to the rope."""

import numpy as np
import pytest

from viptl.backends.mujoco import MujocoBackend
from viptl.core.types import Trajectory
from viptl.tasks.rope import TABLE_TOP_Z, RopeTask, wrap_angle


@pytest.fixture(scope="module")
def task():
    return RopeTask()


@pytest.fixture(scope="module")
def backend(task):
    with MujocoBackend(task, image_size=48, settle_s=0.1) as b:
        yield b


def _helix(turns: float, n: int = 200, radius: float = 0.03, centre=(0.0, 0.0), start: float = 0.3) -> np.ndarray:
    a = start + np.linspace(0.0, 2 * np.pi * turns, n)
    return np.stack([centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a), np.linspace(0.4, 0.45, n)], axis=1)


def _rope_pixels(rgb: np.ndarray) -> np.ndarray:
    """The rope's bright green: green well above red and blue."""
    rgb = rgb.astype(int)
    return (rgb[..., 1] > 110) & (rgb[..., 1] > rgb[..., 0] + 50) & (rgb[..., 1] > rgb[..., 2] + 50)


# ------------------------------------------------------------------------------ winding angle
def test_wrap_angle_of_helices():
    centre = np.array([0.1, -0.2])
    assert wrap_angle(_helix(1.5, centre=centre), centre) == pytest.approx(3 * np.pi, abs=1e-9)
    assert wrap_angle(_helix(2.25, n=37, centre=centre), centre) == pytest.approx(4.5 * np.pi, abs=1e-9)
    # Clockwise (seen from above) is negative; 2-D input is accepted; the radius does not matter.
    assert wrap_angle(_helix(1.5, centre=centre)[::-1], centre) == pytest.approx(-3 * np.pi, abs=1e-9)
    assert wrap_angle(_helix(1.0, radius=0.2, centre=centre)[:, :2], centre) == pytest.approx(2 * np.pi, abs=1e-9)


def test_wrap_angle_of_straight_lines():
    s = np.linspace(0.03, 0.5, 30)[:, None]
    radial = np.hstack([s * np.cos(0.7), s * np.sin(0.7), np.full_like(s, 0.41)])
    assert wrap_angle(radial, np.zeros(2)) == pytest.approx(0.0, abs=1e-12)
    far = np.hstack([np.full_like(s, 1.0), s - 0.25, np.full_like(s, 0.41)])  # a line 1 m away
    assert abs(wrap_angle(far, np.zeros(2))) < 0.5
    assert wrap_angle(radial[:1], np.zeros(2)) == 0.0


def test_wrap_angle_rejects_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        wrap_angle(np.zeros((5, 4)), np.zeros(2))
    with pytest.raises(ValueError, match="axis_xy"):
        wrap_angle(np.zeros((5, 3)), np.zeros(3))


# ------------------------------------------------------------------------------ task and scene
def test_initial_layout_lies_on_the_table_unwound(task, backend):
    backend.reset()
    rope = task.rope_vertices(backend.physics)
    assert rope.shape == (task.rope_count, 3)
    assert np.all(np.abs(rope[:, 2] - (TABLE_TOP_Z + task.rope_radius)) < 0.003)
    np.testing.assert_allclose(rope[-1, :2], task.home[:2], atol=1e-6)  # held end at home
    assert np.linalg.norm(rope[0, :2] - task.spool_xy) == pytest.approx(task.spool_radius + task.rope_radius)
    assert np.linalg.norm(np.diff(rope, axis=0), axis=1).sum() == pytest.approx(task.rope_length, rel=0.01)
    assert 0 < task.spool_wrap_angle(backend.physics) < np.pi / 2
    assert task.effect_threshold == pytest.approx(2 * np.pi)


def test_exemplary_motion_circles_the_spool_within_bounds(task):
    dt = 0.01
    ex = task.exemplary_trajectory(dt)
    np.testing.assert_allclose(ex.positions[0], task.home, atol=1e-12)
    speed = np.linalg.norm(np.diff(ex.positions, axis=0), axis=1) / dt
    assert speed[0] < 1e-3  # starts at rest
    assert speed.max() < 0.9 * 0.5  # trackable under the backend's 0.5 m/s bound
    assert np.all(task.waypoint_bounds.contains(ex.positions))
    rel = ex.positions[:, :2] - task.spool_xy
    radius = np.linalg.norm(rel, axis=1)
    assert np.all(np.diff(radius) <= 1e-12) and np.all(np.diff(ex.positions[:, 2]) >= -1e-12)  # shrinks, rises
    turned = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    assert np.all(np.diff(turned) >= 0)  # counter-clockwise throughout
    # After the half-period ease-in, one turn per period.
    steps = int(round(task.period_s / dt))
    k = steps  # t = one period, past the ease-in
    assert turned[k + steps] - turned[k] == pytest.approx(2 * np.pi, abs=1e-9)
    # Defined past the episode: keeps circling at the last radius and height.
    later = task.exemplary_motion(np.array([task.duration_s + 1.0, task.duration_s + 1.5]))
    r_later = np.linalg.norm(later[:, :2] - task.spool_xy, axis=1)
    np.testing.assert_allclose(r_later, task.circle_radius - task.n_periods * task.radius_shrink, atol=1e-12)


def test_waypoint_bounds_must_contain_the_circles():
    with pytest.raises(ValueError, match="contain the exemplary circles"):
        RopeTask(waypoint_low=(-0.15, -0.17, 0.41))
    with pytest.raises(ValueError, match="spacing"):
        RopeTask(rope_count=200)
    with pytest.raises(ValueError, match="hit the spool"):
        RopeTask(radius_shrink=0.04)
    with pytest.raises(ValueError, match="too short"):
        RopeTask(rope_length=0.15, rope_count=11)


# ------------------------------------------------------------------------------ simulation
def test_exemplary_episode_winds_the_rope(task, backend):
    """The full default exemplary episode winds the rope more than a turn, stably."""
    backend.reset()
    initial = task.object_state(backend.physics)
    rollout = backend.execute(task.exemplary_trajectory(backend.control_dt))
    final = task.object_state(backend.physics)
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(final)) and np.all(np.isfinite(rollout.ee_positions))
    wrap = task.spool_wrap_angle(backend.physics)
    assert wrap > 2 * np.pi
    assert task.effect(initial, final) == pytest.approx(wrap, abs=1e-12)
    # The rope is wound on the spool, not through it or off it, and stays in one piece.
    r = np.linalg.norm(final[:, :2] - task.spool_xy, axis=1)
    assert r.min() > task.spool_radius
    assert final[:, 2].min() > TABLE_TOP_Z and final[:, 2].max() < TABLE_TOP_Z + task.spool_height
    spacing = task.rope_length / (task.rope_count - 1)
    assert np.linalg.norm(np.diff(final, axis=0), axis=1).max() < 1.3 * spacing
    assert np.linalg.norm(final[-1] - backend.physics.ee_position) < 0.02  # still held


def test_standing_still_does_not_wind(task, backend):
    still = Trajectory(positions=np.tile(task.home, (201, 1)), dt=0.01)
    backend.reset()
    initial = task.object_state(backend.physics)
    rollout = backend.execute(still)
    assert rollout.stable, rollout.sim_warnings
    final = task.object_state(backend.physics)
    assert abs(task.spool_wrap_angle(backend.physics)) < np.pi / 2
    assert task.effect(initial, final) == pytest.approx(task.spool_wrap_angle(backend.physics), abs=1e-12)


def test_robot_and_human_move_the_rope_alike(task):
    motion = task.exemplary_trajectory(0.01)
    motion = Trajectory(positions=motion.positions[:301], dt=0.01)  # the first 3 s: 1.25 turns
    ropes = {}
    for embodiment in ("robot", "human"):
        with MujocoBackend(task, settle_s=0.1, render=False, embodiment=embodiment) as b:
            assert b.execute(motion).stable
            ropes[embodiment] = task.rope_vertices(b.physics)
    np.testing.assert_allclose(ropes["human"], ropes["robot"], atol=0.003)


@pytest.mark.parametrize("embodiment", ["robot", "human"])
def test_agent_mask_covers_the_agent_not_the_rope(task, embodiment):
    with MujocoBackend(task, image_size=96, settle_s=0.1, embodiment=embodiment) as b:
        motion = task.exemplary_trajectory(0.01)
        rollout = b.execute(Trajectory(positions=motion.positions[:151], dt=0.01))
        for rgb, mask in zip(rollout.frames[::5], rollout.agent_masks[::5]):
            rope = _rope_pixels(rgb)
            assert rope.sum() > 10, "the rope should be visible from the top camera"
            assert mask.sum() > 20, "the agent should be visible and masked"
            assert not np.any(rope & mask), "rope pixels must not be masked"
            assert mask.mean() < 0.3
        # The mask is what the agent hides: making the agent invisible changes the masked pixels.
        b.reset()
        rgb, mask = b.render_frame()
        agent = b.physics.agent_geom_ids()
        saved = b.physics.model.geom_rgba[agent].copy()
        b.physics.model.geom_rgba[agent, 3] = 0.0
        hidden, _ = b.render_frame()
        b.physics.model.geom_rgba[agent] = saved
        changed = np.abs(rgb.astype(int) - hidden.astype(int)).sum(axis=-1) > 30
        assert changed[mask].mean() > 0.6 and changed[~mask].mean() < 0.01


def test_random_fast_motion_is_stable(task):
    """Random motion at the speed bound, through the spool and across the workspace, stays stable."""
    rng = np.random.default_rng(0)
    knots = rng.uniform(task.workspace.low, task.workspace.high, size=(20, 3))
    knots[:, 2] = rng.uniform(task.workspace.low[2], 0.45, size=20)
    t = np.arange(0, 4.0 + 1e-9, 0.01)
    pos = np.stack([np.interp(t, np.linspace(0, 4.0, 20), knots[:, k]) for k in range(3)], axis=1)
    with MujocoBackend(task, settle_s=0.1, render=False) as b:
        rollout = b.execute(Trajectory(positions=pos, dt=0.01))
        rope = task.rope_vertices(b.physics)
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(rope))
    spacing = task.rope_length / (task.rope_count - 1)
    assert np.linalg.norm(np.diff(rope, axis=0), axis=1).max() < 1.5 * spacing  # no silent blow-up


def test_render_radius_changes_the_look_not_the_physics():
    """A rope drawn thicker covers more pixels, while the simulated rope moves exactly as before."""
    motion = Trajectory(positions=RopeTask().exemplary_trajectory(0.01).positions[:101], dt=0.01)
    ropes, pixels = {}, {}
    for drawn in (None, 0.015):
        task = RopeTask(rope_render_radius=drawn)
        with MujocoBackend(task, image_size=64, settle_s=0.1) as b:
            rollout = b.execute(motion)
            ropes[drawn] = task.rope_vertices(b.physics)
            pixels[drawn] = np.mean([_rope_pixels(f).sum() for f in rollout.frames])
            assert b.physics.model.flex_radius[0] == pytest.approx(task.rope_radius)  # restored after drawing
    np.testing.assert_array_equal(ropes[None], ropes[0.015])
    assert pixels[0.015] > 2.0 * pixels[None]


def test_render_radius_must_be_positive():
    with pytest.raises(ValueError, match="rope_render_radius"):
        RopeTask(rope_render_radius=0.0)


def _tip_pixels(rgb: np.ndarray) -> np.ndarray:
    """The marked end's magenta: red and blue well above green."""
    rgb = rgb.astype(int)
    return (rgb[..., 0] > rgb[..., 1] + 60) & (rgb[..., 2] > rgb[..., 1] + 60)


def test_marked_tip_changes_the_look_not_the_physics():
    """The held end drawn magenta shows near the hand, the rest stays green, the rope moves as before."""
    motion = Trajectory(positions=RopeTask().exemplary_trajectory(0.01).positions[:101], dt=0.01)
    ropes, tips, greens, masks = {}, {}, {}, {}
    for tip in (None, 0.2):
        task = RopeTask(rope_tip_length=tip)
        with MujocoBackend(task, image_size=64, settle_s=0.1) as b:
            rollout = b.execute(motion)
            ropes[tip] = task.rope_vertices(b.physics)
            tips[tip] = np.mean([_tip_pixels(f).sum() for f in rollout.frames])
            greens[tip] = np.mean([_rope_pixels(f).sum() for f in rollout.frames])
            masks[tip] = rollout.agent_masks
    np.testing.assert_array_equal(ropes[None], ropes[0.2])
    np.testing.assert_array_equal(masks[None], masks[0.2])  # the band is not the agent
    assert tips[None] == 0
    assert tips[0.2] > 10  # pixels of a 64 px frame
    assert greens[0.2] < greens[None] - 0.5 * tips[0.2]  # drawn over the green, not beside it


def test_marked_tip_is_validated():
    with pytest.raises(ValueError, match="rope_tip_length"):
        RopeTask(rope_tip_length=0.001)
    with pytest.raises(ValueError, match="rope_tip_length"):
        RopeTask(rope_tip_length=1.0)
    with pytest.raises(ValueError, match="rope_tip_rgba"):
        RopeTask(rope_tip_length=0.2, rope_tip_rgba=(1.0, 0.0, 2.0, 1.0))


def test_camera_elevation_places_the_camera_on_the_far_side():
    """Straight down at 90 degrees; lower, the camera moves to +y and up stays toward the agent's side."""
    import mujoco

    from viptl.backends.mujoco.scene import build_scene_xml

    for elevation, distance in ((90.0, 0.9), (90.0, 0.6), (60.0, 0.9)):
        task = RopeTask(camera_elevation=elevation, camera_distance=distance)
        model = mujoco.MjModel.from_xml_string(build_scene_xml(task, 0.002, 32, "robot", task.scene()))
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "top")
        pos, axes = data.cam_xpos[cam], data.cam_xmat[cam].reshape(3, 3)
        target = np.array([*task.camera_xy, TABLE_TOP_Z])
        e = np.radians(elevation)
        np.testing.assert_allclose(pos, target + distance * np.array([0.0, np.cos(e), np.sin(e)]), atol=1e-6)
        look = -axes[:, 2]  # a MuJoCo camera looks along its -z
        np.testing.assert_allclose(look, (target - pos) / distance, atol=1e-6)
    with pytest.raises(ValueError, match="camera_elevation"):
        RopeTask(camera_elevation=0.0)
