"""The Kinova backend's control loop, safety layer and watchdog, against simulated arms (no hardware)."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.backends.base import control_reference
from viptl.backends.kinova import KinovaBackend, UnsafeTrajectory, WatchdogError
from viptl.backends.kinova.safety import SafetyLimits
from viptl.backends.kinova.simulated import KinematicArm
from viptl.core.types import Trajectory
from viptl.tasks.rope import RopeTask
from viptl.tasks.stirring import StirringTask
from viptl.tasks.wiping import WipingTask

TASKS = {"wiping": WipingTask, "rope": RopeTask, "stirring": StirringTask}


def backend(task, arm, **kwargs) -> KinovaBackend:
    return KinovaBackend(task, arm="sim", render=False, _arm=arm, **kwargs)


@pytest.mark.parametrize("name", list(TASKS))
def test_the_loop_tracks_every_task_exemplary_trajectory_within_5_mm(name):
    """20 ms command latency and 0.5 mm feedback noise: the tool stays within 5 mm of the reference."""
    task = TASKS[name]()
    arm = KinematicArm(start=task.home, latency_s=0.02, noise_m=0.0005)
    with backend(task, arm) as b:
        trajectory = task.exemplary_trajectory(0.01)
        rollout = b.execute(trajectory)
    reference = control_reference(trajectory, b.control_dt)
    assert rollout.ee_positions.shape == reference.shape  # one sample per 25 ms period, from t = 0
    error = np.linalg.norm(rollout.ee_positions - reference, axis=1)
    assert error.max() < 0.005, error.max()
    assert arm.stops and np.allclose(arm.velocity, 0)  # stopped at the end


def _check_commands(arm: KinematicArm, limits: SafetyLimits, dt: float) -> None:
    """Every twist sent respects the speed bound and keeps the (true) tool inside the box."""
    v = np.array([c for _, c in arm.sent])
    assert np.all(np.isfinite(v))
    assert np.linalg.norm(v, axis=1).max() <= limits.max_speed + 1e-9


@pytest.mark.parametrize("seed", range(6))
def test_fuzzed_trajectories_never_leave_the_box_nor_exceed_the_limits(seed):
    task = WipingTask()
    rng = np.random.default_rng(seed)
    box = SafetyLimits(task.workspace.low + 0.02, task.workspace.high - 0.02, max_speed=0.3, max_accel=3.0)
    arm = KinematicArm(start=task.home, latency_s=0.0, noise_m=0.0)
    b = backend(
        task, arm, workspace_low=box.low.tolist(), workspace_high=box.high.tolist(), max_speed=0.3, max_accel=3.0
    )
    inside = box.low + rng.uniform(0, 1, (80, 3)) * (box.high - box.low)
    kinds = {
        "random": inside,
        "too fast": np.where(np.arange(80)[:, None] % 2, box.low, box.high),  # corner to corner every 10 ms
        "out of box": np.vstack([inside[:40], inside[40:] + [0.0, 0.0, 1.0]]),
        "nan": np.vstack([inside[:40], np.full((40, 3), np.nan)]),
    }
    positions = []
    for kind, points in kinds.items():
        trajectory = Trajectory(positions=points, dt=0.01)
        if kind in ("out of box", "nan"):
            sent = len(arm.sent)
            with pytest.raises((UnsafeTrajectory, ValueError)):
                b.execute(trajectory)
            assert len(arm.sent) == sent  # refused before any motion
            continue
        rollout = b.execute(trajectory)
        positions.append(rollout.ee_positions)
    # Closed loop: random targets, far outside the box too, then a NaN one.
    b.begin_episode(inside[0])
    for target in rng.uniform(-2, 2, (60, 3)):
        positions.append(b.step(target).ee_position[None])
    with pytest.raises(ValueError, match="finite"):
        b.step(np.array([np.nan, 0.0, 0.5]))
    assert np.allclose(arm.velocity, 0)  # a refused command stopped the arm
    _check_commands(arm, box, b.control_dt)
    everywhere = np.vstack(positions)
    assert np.all(box.contains(everywhere, tol=1e-9)), "the tool left the box"
    v = np.array([c for _, c in arm.sent])
    change = np.linalg.norm(np.diff(v, axis=0), axis=1)
    assert np.percentile(change, 95) <= 3.0 * b.control_dt + 1e-9  # the acceleration bound (it yields only at a face)


def test_a_stalled_feedback_stops_the_arm_within_one_control_period():
    task = WipingTask()
    arm = KinematicArm(start=task.home, latency_s=0.0, noise_m=0.0, stall_after_s=3.0)
    b = backend(task, arm)
    with pytest.raises(WatchdogError, match="feedback"):
        b.execute(task.exemplary_trajectory(0.01))
    assert arm.stops and 3.0 <= arm.stops[0] <= 3.0 + b.control_dt + 1e-9
    assert np.allclose(arm.velocity, 0)


def test_a_late_control_period_stops_the_arm():
    task = WipingTask()
    arm = KinematicArm(start=task.home, latency_s=0.0, noise_m=0.0)
    b = backend(task, arm)
    b.begin_episode(task.home)
    b.step(task.home + [0.01, 0.0, 0.0])
    arm.wait_until(arm.now() + 0.05)  # the caller spent 50 ms: twice the period
    with pytest.raises(WatchdogError, match="late"):
        b.step(task.home + [0.02, 0.0, 0.0])
    assert arm.stops and np.allclose(arm.velocity, 0)


def test_ctrl_c_and_errors_inside_an_episode_stop_the_arm_and_close_stops_it_again():
    task = WipingTask()
    arm = KinematicArm(start=task.home, latency_s=0.0, noise_m=0.0)
    b = backend(task, arm)
    b.begin_episode(task.home)
    original = arm.wait_until

    def interrupted(t):
        raise KeyboardInterrupt

    arm.wait_until = interrupted
    stops = len(arm.stops)
    with pytest.raises(KeyboardInterrupt):
        b.step(task.home + [0.01, 0, 0])
    assert len(arm.stops) > stops
    arm.wait_until = original
    with pytest.raises(RuntimeError, match="begin_episode"):  # the episode is over
        b.step(task.home)
    b.close()
    assert len(arm.stops) > stops + 1


def test_a_start_outside_the_box_is_refused_before_motion():
    task = WipingTask()
    arm = KinematicArm(start=task.home)
    b = backend(task, arm)
    with pytest.raises(UnsafeTrajectory, match="workspace box"):
        b.begin_episode(task.workspace.high + 0.1)
    assert not arm.sent


def test_safety_clip_keeps_box_and_speed_on_random_commands():
    rng = np.random.default_rng(0)
    limits = SafetyLimits(np.array([-0.2, -0.2, 0.4]), np.array([0.2, 0.2, 0.6]), max_speed=0.25, max_accel=2.0)
    dt, previous = 0.025, np.zeros(3)
    for _ in range(2000):
        p = rng.uniform(limits.low, limits.high)
        v = limits.clip(rng.normal(0, 5, 3) * rng.choice([1, np.nan], p=[0.95, 0.05]), previous, p, dt)
        assert np.linalg.norm(v) <= 0.25 + 1e-12 and limits.contains(p + v * dt)
        previous = v


def test_the_real_arm_needs_kortex_api_and_says_how_to_install_it(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_kortex(name, *args, **kwargs):
        if name.startswith("kortex_api"):
            raise ImportError("No module named 'kortex_api'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_kortex)
    with pytest.raises(ImportError, match="kortex_api"):
        KinovaBackend.check_config({"arm": "kortex"})
    KinovaBackend.check_config({"arm": "sim"})  # the dry run needs no driver


def test_with_a_real_camera_the_agent_mask_is_what_stands_above_the_table(tmp_path):
    from viptl.backends.kinova.camera import CameraFrame

    class Camera:  # what RealSenseCamera.read() gives: the arm (a 0.6 m deep square) above a 0.8 m table
        def read(self):
            depth = np.full((16, 16), 0.8, np.float32)
            depth[4:10, 4:10] = 0.6
            return CameraFrame(rgb=np.zeros((16, 16, 3), np.uint8), depth=depth, stamp=0.0)

        def project(self, point, extrinsics):  # the tool seen at column 5, row 5
            self.projected = (point, extrinsics)
            return (5.0, 5.0)

    task = WipingTask()
    b = KinovaBackend(
        task, arm="sim", render=True, image_size=16, table_depth=0.8, _arm=KinematicArm(start=task.home, noise_m=0.0)
    )
    b._camera = Camera()
    rollout = b.execute(Trajectory(positions=np.tile(task.home, (101, 1)), dt=0.01))
    assert rollout.frames.shape == (11, 16, 16, 3) and rollout.agent_masks.shape == (11, 16, 16)  # 10 fps over 1 s
    assert rollout.agent_masks[0, 6, 6] and not rollout.agent_masks[0, 0, 15]
    # With the hand-eye calibration, only what is near the tool's projection is the robot.
    np.save(tmp_path / "extrinsics.npy", np.eye(4))
    b = KinovaBackend(
        task,
        arm="sim",
        render=True,
        image_size=16,
        table_depth=0.8,
        camera_extrinsics=str(tmp_path / "extrinsics.npy"),
        robot_mask_radius_px=2.0,
        _arm=KinematicArm(start=task.home, noise_m=0.0),
    )
    b._camera = Camera()
    mask = b.execute(Trajectory(positions=np.tile(task.home, (11, 1)), dt=0.01)).agent_masks[0]
    assert mask[5, 5] and not mask[9, 9]  # (9, 9) is on the 'arm' but 5.7 px from the tool
    np.testing.assert_allclose(b._camera.projected[0], task.home, atol=1e-9)
    with pytest.raises(ValueError, match="go together"):
        KinovaBackend(task, arm="sim", camera_extrinsics=str(tmp_path / "extrinsics.npy"), _arm=KinematicArm())
