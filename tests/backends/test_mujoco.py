"""The MuJoCo backend: stability, bounds, speed limit, frames and masks."""

import numpy as np
import pytest

from viptl.backends.mujoco import MujocoBackend
from viptl.core.types import Trajectory
from viptl.tasks.wiping import WipingTask


@pytest.fixture(scope="module")
def task():
    return WipingTask(n_periods=2, period_s=1.5)


@pytest.fixture(scope="module")
def backend(task):
    with MujocoBackend(task, image_size=48, fps=10, settle_s=0.1) as b:
        yield b


def test_exemplary_episode_is_stable_and_tracked(task, backend):
    ex = task.exemplary_trajectory(0.01)
    rollout = backend.execute(ex)
    assert rollout.stable, rollout.sim_warnings
    assert rollout.ee_positions.shape == (len(ex.positions), 3)
    assert np.all(np.isfinite(rollout.ee_positions))
    # The exemplary motion is slower than the speed bound, so it is tracked closely.
    assert np.abs(rollout.ee_positions - ex.positions).max() < 0.01
    # The cloth moved with the hand: its centre ends near the hand's end position (in x, y).
    cloth = task.cloth_vertices(backend.physics)
    assert np.all(np.isfinite(cloth))
    np.testing.assert_allclose(cloth.mean(axis=0)[:2], rollout.ee_positions[-1, :2], atol=0.03)
    # And stays on the table, not under it.
    assert cloth[:, 2].min() > 0.39


def test_frames_and_masks(task, backend):
    rollout = backend.execute(task.exemplary_trajectory(0.01))
    duration = 2 * 1.5
    assert rollout.frames.shape == (int(duration * 10) + 1, 48, 48, 3)
    assert rollout.frames.dtype == np.uint8
    assert rollout.agent_masks.shape == rollout.frames.shape[:3]
    np.testing.assert_allclose(rollout.frame_times[:3], [0.0, 0.1, 0.2])
    covered = rollout.agent_masks.mean(axis=(1, 2))
    assert np.all(covered > 0.002) and np.all(covered < 0.2)  # the gripper is visible, small
    # Frames change as the cloth moves.
    assert np.abs(rollout.frames[0].astype(int) - rollout.frames[-1].astype(int)).mean() > 1.0


def test_without_masks_the_frames_are_the_same_and_no_mask_is_drawn(task, backend):
    """backend.masks=false (a run's trials): the same RGB frames of the same motion, and agent_masks None."""
    trajectory = task.exemplary_trajectory(0.01)
    with MujocoBackend(task, image_size=48, fps=10, settle_s=0.1, masks=False) as bare:
        plain = bare.execute(trajectory)
        rgb, mask = bare.render_frame()
    full = backend.execute(trajectory)
    assert plain.agent_masks is None and mask is None and rgb.shape == (48, 48, 3)
    np.testing.assert_array_equal(plain.frames, full.frames)
    np.testing.assert_array_equal(plain.ee_positions, full.ee_positions)


def test_agent_mask_marks_the_gripper_pixels(task, backend):
    backend.reset()
    rgb, mask = backend.render_frame()
    grey = (np.abs(rgb[..., 0].astype(int) - rgb[..., 2].astype(int)) < 25) & (rgb.mean(axis=-1) > 60)
    # Masked pixels are the gripper's grey/metal, not the blue cloth or the brown table.
    assert mask.sum() > 0
    assert grey[mask].mean() > 0.7


def test_speed_bound_and_workspace(task, backend):
    # A reference that jumps far outside the workspace, back and forth.
    n = 200
    pos = np.tile(task.home, (n, 1))
    pos[::2, 0] = 5.0
    pos[1::2, 0] = -5.0
    pos[:, 2] = -1.0
    rollout = backend.execute(Trajectory(positions=pos, dt=0.01))
    assert rollout.stable
    speed = np.linalg.norm(np.diff(rollout.ee_positions, axis=0), axis=1) / rollout.dt
    assert speed.max() <= backend.max_speed + 1e-9
    assert np.all(task.workspace.contains(rollout.ee_positions))


def test_bad_trajectories_are_refused(backend):
    with pytest.raises(ValueError, match="shape"):
        backend.execute(Trajectory(positions=np.zeros((5, 2)), dt=0.01))
    with pytest.raises(ValueError, match="NaN"):
        backend.execute(Trajectory(positions=np.full((5, 3), np.nan), dt=0.01))


def test_bad_backend_arguments(task):
    with pytest.raises(ValueError, match="multiple"):
        MujocoBackend(task, timestep=0.002, control_dt=0.003)


def test_full_default_episode_of_fast_random_motion_is_stable():
    """A full-length episode (default task) of random motion at the speed bound stays stable."""
    task = WipingTask()
    rng = np.random.default_rng(0)
    n_knots = 30
    knots = rng.uniform(task.workspace.low, task.workspace.high, size=(n_knots, 3))
    knots[:, 2] = rng.uniform(task.workspace.low[2], 0.45, size=n_knots)  # mostly near the table
    t = np.linspace(0, task.duration_s, int(task.duration_s / 0.01) + 1)
    pos = np.stack([np.interp(t, np.linspace(0, task.duration_s, n_knots), knots[:, k]) for k in range(3)], axis=1)
    with MujocoBackend(task, render=False) as backend:
        rollout = backend.execute(Trajectory(positions=pos, dt=0.01))
        cloth = task.cloth_vertices(backend.physics)
    assert rollout.stable, rollout.sim_warnings
    assert np.all(np.isfinite(cloth))
    assert np.all(np.isfinite(rollout.ee_positions))


def test_stepping_an_episode_records_what_execute_records(task, backend):
    """A closed loop that sends execute's own reference, step by step, gets the same rollout, bit for bit."""
    from viptl.backends.base import control_reference

    trajectory = task.exemplary_trajectory(0.01)
    expected = backend.execute(trajectory)
    reference = control_reference(trajectory, backend.control_dt)
    first = backend.begin_episode(reference[0])
    assert first.time == 0.0 and first.frame is not None and first.frame.shape == (48, 48, 3)
    observations = [backend.step(target) for target in reference[1:]]
    rollout = backend.end_episode()
    for name in ("ee_positions", "frames", "agent_masks", "frame_times", "reference", "final_object_state"):
        np.testing.assert_array_equal(getattr(rollout, name), getattr(expected, name), err_msg=name)
    # A frame every 1 / fps = 0.1 s = 10 control steps, and the observed positions are the recorded ones.
    with_frame = [i + 1 for i, o in enumerate(observations) if o.frame is not None]
    assert with_frame[:3] == [10, 20, 30]
    np.testing.assert_array_equal(np.stack([o.ee_position for o in observations]), rollout.ee_positions[1:])
    np.testing.assert_allclose([o.time for o in observations[:2]], [0.01, 0.02])


def test_episode_calls_out_of_order_or_with_bad_targets_are_refused(task, backend):
    with pytest.raises(RuntimeError, match="begin_episode"):
        backend.step(task.home)
    with pytest.raises(RuntimeError, match="begin_episode"):
        backend.end_episode()
    backend.begin_episode(task.home)
    with pytest.raises(ValueError, match="finite"):
        backend.step(np.array([np.nan, 0.0, 0.5]))
    with pytest.raises(ValueError, match="finite"):
        backend.step(np.zeros(2))
    backend.end_episode()


@pytest.mark.parametrize(
    "band, match",
    [
        (dict(flex="cord", first=0, last=3), "does not have"),
        (dict(first=3, last=3), "first < last"),
        (dict(first=0, last=99), "first < last"),
        (dict(radius=0.0), "positive radius"),
        (dict(rgba=(1.0, 0.0, 0.0)), "rgba"),
    ],
)
def test_bad_flex_bands_are_refused(band, match):
    """A band that names no flex, spans no vertices, or has no size or colour fails at construction."""
    import dataclasses

    from viptl.tasks.base import FlexBand
    from viptl.tasks.rope import RopeTask

    class BandedRope(RopeTask):
        def scene(self):
            args = dict(flex="rope", first=25, last=30, radius=0.03, rgba=(1.0, 0.0, 1.0, 1.0)) | band
            return dataclasses.replace(super().scene(), flex_bands=(FlexBand(**args),))

    with pytest.raises((KeyError, ValueError), match=match):
        MujocoBackend(BandedRope(), image_size=32)


def test_a_flex_band_is_segmented_as_its_flex():
    """The band's pixels read as the flex in the segmentation render, so masks ignore them."""
    import mujoco

    from viptl.tasks.rope import RopeTask

    with MujocoBackend(RopeTask(rope_tip_length=0.6, rope_render_radius=0.03), image_size=64) as b:
        b.reset()
        b.render_frame()  # the drawer and its scene, with the band's capsules added
        renderer = b._drawer.renderer
        renderer.enable_segmentation_rendering()
        try:
            seg = renderer.render()
        finally:
            renderer.disable_segmentation_rendering()
    flex = seg[..., 1] == int(mujoco.mjtObj.mjOBJ_FLEX)
    assert flex.sum() > 20
    assert np.all(seg[flex, 0] == 0)
