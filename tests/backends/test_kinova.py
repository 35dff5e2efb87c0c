"""The Kinova backend's control loop, safety layer, frames and first motion, against simulated arms (no hardware)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from viptl.backends.base import control_reference
from viptl.backends.kinova import KinovaBackend, UnsafeTrajectory, WatchdogError
from viptl.backends.kinova.arm import ArmStatus
from viptl.backends.kinova.backend import ArmNotReady
from viptl.backends.kinova.simulated import KinematicArm
from viptl.core.types import Trajectory
from viptl.tasks.rope import RopeTask
from viptl.tasks.stirring import StirringTask
from viptl.tasks.sweeping import SweepingTask
from viptl.tasks.wiping import WipingTask

TASKS = {"wiping": WipingTask, "rope": RopeTask, "stirring": StirringTask, "sweeping": SweepingTask}
DT = 1 / 40  # the default control period, s
IDENTITY = [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]


def backend(task, arm, **kwargs) -> KinovaBackend:
    return KinovaBackend(task, arm="sim", render=False, _arm=arm, **kwargs)


def real(task, arm, **kwargs) -> KinovaBackend:
    """The real-arm configuration (calibration given) driving a simulated arm instead of Kortex."""
    box = dict(workspace_low=(task.workspace.low - 0.01).tolist(), workspace_high=(task.workspace.high + 0.01).tolist())
    return KinovaBackend(task, arm="kortex", render=False, task_to_base=IDENTITY, _arm=arm, **{**box, **kwargs})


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


@pytest.mark.parametrize(("latency_s", "lag_s", "seed"), [(0.0, 0.0, 0), (0.05, 0.0, 1), (0.06, 0.02, 2)])
def test_whatever_it_is_asked_the_arm_stays_in_the_box_within_its_speed_and_acceleration(latency_s, lag_s, seed):
    """Closed loop toward random targets far outside the box, and references that jump corner to corner, on an
    arm with latency, lag, 2 mm bounded feedback noise and dropped samples: every true position stays inside
    the configured box and no command exceeds the speed or the acceleration bound."""
    task = WipingTask()
    rng = np.random.default_rng(seed)
    arm = KinematicArm(
        start=task.home, latency_s=latency_s, lag_s=lag_s, noise_m=0.002, noise_bound_m=0.002, drop_prob=0.1, seed=seed
    )
    b = backend(task, arm, max_speed=0.3, max_accel=3.0, reaction_s=0.1, margin_m=0.005, feedback_timeout_s=0.2)
    with b:
        b.begin_episode(task.home)
        for target in rng.uniform(-2, 2, (400, 3)):
            b.step(target)
        b.end_episode()
        inner_low, inner_high = b._inner
        corners = np.where(np.arange(120)[:, None] % 2, inner_low, inner_high)  # a corner every 10 ms: too fast
        b.execute(Trajectory(positions=corners, dt=0.01))
    _, true = arm.trace()
    over = np.maximum(b.limits.low - true, true - b.limits.high).max()
    assert over <= 0.0, f"the tool left the box by {1000 * over:.2f} mm"
    times, v = arm.commands()
    assert np.linalg.norm(v, axis=1).max() <= 0.3 + 1e-9
    # Each command changes by at most max_accel * dt from the one in effect before it: the previous command,
    # or rest after a stop (a stop is the arm's own braking).
    events = sorted(
        [(t, 1, c) for t, c in zip(times, v)] + [(t, 0, np.zeros(3)) for t in arm.stops], key=lambda e: e[:2]
    )
    steps = [np.linalg.norm(c - p) for (_, _, p), (_, kind, c) in zip(events, events[1:]) if kind == 1]
    assert max(steps) <= 3.0 * DT + 1e-9


def test_a_reference_leaving_the_box_or_not_finite_is_refused_before_any_motion():
    task = WipingTask()
    arm = KinematicArm(start=task.home, noise_m=0.0)
    with backend(task, arm) as b:
        sent = len(arm.sent)
        inside = np.tile(task.home, (20, 1))
        with pytest.raises(UnsafeTrajectory, match="leaves the workspace box"):
            b.execute(Trajectory(positions=inside + [0.0, 0.0, 1.0], dt=0.01))
        with pytest.raises(ValueError, match="NaN"):
            b.execute(Trajectory(positions=np.vstack([inside, np.full((5, 3), np.nan)]), dt=0.01))
        with pytest.raises(UnsafeTrajectory, match="workspace box"):
            b.begin_episode(task.workspace.high + 0.1)
        assert len(arm.sent) == sent
        b.begin_episode(task.home)
        with pytest.raises(ValueError, match="finite"):
            b.step(np.array([np.nan, 0.0, 0.5]))
        assert np.allclose(arm.velocity, 0)  # a refused command stopped the arm


def test_frozen_feedback_stops_the_arm_within_two_control_periods():
    task = WipingTask()
    arm = KinematicArm(start=task.home, latency_s=0.0, noise_m=0.0, stall_after_s=3.0)
    with backend(task, arm) as b, pytest.raises(WatchdogError, match="did not advance"):
        b.execute(task.exemplary_trajectory(0.01))
    assert arm.stops and 3.0 <= arm.stops[0] <= 3.0 + 2 * DT + 1e-9
    assert np.allclose(arm.velocity, 0)


def test_a_late_control_period_on_the_callers_thread_stops_the_arm():
    task = WipingTask()
    arm = KinematicArm(start=task.home, latency_s=0.0, noise_m=0.0)
    with backend(task, arm) as b:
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


class _Frames:
    """A stand-in for the camera's LatestFrames: instant frames, or the reader's failure."""

    def __init__(self, fail_after: int | None = None) -> None:
        self.calls, self.fail_after = 0, fail_after

    def latest(self):
        from types import SimpleNamespace

        self.calls += 1
        if self.fail_after is not None and self.calls > self.fail_after:
            raise RuntimeError("the camera reader failed: OSError: USB device disconnected")
        return SimpleNamespace(rgb=np.zeros((16, 16, 3), np.uint8), mask=np.zeros((16, 16), bool))


def test_a_camera_that_fails_mid_episode_stops_the_arm():
    task = WipingTask()
    arm = KinematicArm(start=task.home, noise_m=0.0)
    b = KinovaBackend(task, arm="sim", render=True, image_size=16, _arm=arm, _frames=_Frames(fail_after=3))
    with b:
        stops = len(arm.stops)
        with pytest.raises(RuntimeError, match="USB device disconnected"):
            b.execute(Trajectory(positions=np.tile(task.home, (101, 1)), dt=0.01))
        assert len(arm.stops) > stops and np.allclose(arm.velocity, 0)


# ------------------------------------------------------------------ the real arm's configuration
def test_the_real_arm_needs_its_calibration_and_kortex_api_and_says_which_keys(monkeypatch):
    import builtins

    with pytest.raises(ValueError, match="backend.workspace_low, backend.workspace_high, backend.task_to_base"):
        KinovaBackend.check_config({"arm": "kortex"})
    with pytest.raises(ValueError, match="missing: backend.task_to_base"):
        KinovaBackend(WipingTask(), arm="kortex", workspace_low=[-1, -1, 0], workspace_high=[1, 1, 1])
    real_import = builtins.__import__

    def no_kortex(name, *args, **kwargs):
        if name.startswith("kortex_api"):
            raise ImportError("No module named 'kortex_api'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_kortex)
    calibrated = {"arm": "kortex", "workspace_low": [-1, -1, 0], "workspace_high": [1, 1, 1], "task_to_base": IDENTITY}
    with pytest.raises(ImportError, match="kortex_api"):
        KinovaBackend.check_config(calibrated)
    KinovaBackend.check_config({"arm": "sim"})  # the dry run needs neither


def test_a_task_workspace_outside_the_calibrated_box_is_refused_with_by_how_much():
    task = WipingTask()
    with pytest.raises(ValueError, match="mm outside the safety box"):
        KinovaBackend(task, arm="sim", workspace_low=[-0.1, -0.1, 0.4], workspace_high=[0.1, 0.1, 0.6])


def test_the_task_frame_is_mapped_into_the_base_frame():
    """A task 0.5 m in front of the robot, turned a quarter about z: the arm moves in its base frame,
    the rollout is in the task frame and tracks the task's reference."""
    task = WipingTask()
    yaw = [0, -1, 0, 0.5, 1, 0, 0, 0.0, 0, 0, 1, 0.1, 0, 0, 0, 1]
    # the box: the workspace turned and shifted, 1 cm wider (base x = 0.5 - task y, base y = task x)
    low = np.array([0.5 - task.workspace.high[1], task.workspace.low[0], task.workspace.low[2] + 0.1]) - 0.01
    high = np.array([0.5 - task.workspace.low[1], task.workspace.high[0], task.workspace.high[2] + 0.1]) + 0.01
    base_home = np.array([0.5 - task.home[1], task.home[0], task.home[2] + 0.1])
    arm = KinematicArm(start=base_home, latency_s=0.0, noise_m=0.0)
    b = KinovaBackend(
        task,
        arm="sim",
        render=False,
        task_to_base=yaw,
        workspace_low=low.tolist(),
        workspace_high=high.tolist(),
        _arm=arm,
    )
    assert b.box is None  # a turned frame: plans keep to the task's workspace, checked to lie inside the box
    with b:
        trajectory = task.exemplary_trajectory(0.01)
        rollout = b.execute(trajectory)
    reference = control_reference(trajectory, b.control_dt)
    assert np.linalg.norm(rollout.ee_positions - reference, axis=1).max() < 0.005
    _, true = arm.trace()
    assert np.all((true >= low - 1e-9) & (true <= high + 1e-9))
    np.testing.assert_allclose(b.frame.to_task(arm.position), rollout.ee_positions[-1], atol=0.003)


def test_the_first_motion_goes_home_slowly_and_only_once_confirmed():
    task = WipingTask()
    away = task.home + [0.08, -0.05, 0.03]
    asked = []
    arm = KinematicArm(start=away, latency_s=0.0, noise_m=0.0)
    with pytest.raises(ArmNotReady, match="not confirmed"):
        real(task, arm, _confirm=lambda q: asked.append(q) or False).open()
    assert not arm.sent and "straight line" in asked[0] and "0.05 m/s" in asked[0]
    arm = KinematicArm(start=away, latency_s=0.0, noise_m=0.0)
    b = real(task, arm, _confirm=lambda q: True)
    with b:
        np.testing.assert_allclose(arm.position, task.home, atol=0.004)
        _, v = arm.commands()
        assert np.linalg.norm(v, axis=1).max() <= 0.05 + 1e-9  # home_speed
    arm = KinematicArm(start=away, latency_s=0.0, noise_m=0.0)
    with real(task, arm, confirm=False, _confirm=lambda q: pytest.fail("asked although confirm=false")):
        pass


def test_an_arm_standing_outside_the_box_or_not_ready_gets_no_twist_and_is_released():
    task = WipingTask()
    arm = KinematicArm(start=task.workspace.high + 0.05, noise_m=0.0)
    closed = []
    arm.close = lambda: closed.append(True)
    with pytest.raises(ArmNotReady, match="outside the safety box"):
        real(task, arm, confirm=False).open()
    assert not arm.sent and closed  # nothing sent, and the session released

    class Faulty(KinematicArm):
        def status(self):
            return ArmStatus(ready=False, state="ARMSTATE_IN_FAULT", faults=("JOINT_LIMIT_EXCEEDED",))

    arm = Faulty(start=task.home, noise_m=0.0)
    with pytest.raises(ArmNotReady, match="JOINT_LIMIT_EXCEEDED"):
        real(task, arm, confirm=False).open()
    assert not arm.sent


def test_the_box_and_speed_are_set_on_the_arm_and_removed_at_the_end():
    task = WipingTask()
    calls = []

    class Recording(KinematicArm):
        def apply_limits(self, low, high, max_speed):
            calls.append(("apply", np.array(low), np.array(high), max_speed))

        def clear_limits(self):
            calls.append(("clear",))

    b = real(task, Recording(start=task.home, noise_m=0.0), confirm=False, max_speed=0.3)
    with b:
        assert calls[0][0] == "apply" and calls[0][3] == 0.3
        np.testing.assert_allclose(calls[0][1], b.limits.low)
    assert calls[-1] == ("clear",)


# ------------------------------------------------------------- a real-time arm, on the wall clock
def test_on_the_wall_clock_the_periods_keep_time_while_the_caller_is_slow():
    """A caller that spends 30 ms every fourth step (MBIL deciding) delays no twist: the control thread holds."""
    task = WipingTask()
    arm = KinematicArm(start=task.home, latency_s=0.01, noise_m=0.0, realtime=True)
    b = backend(task, arm, max_lateness_s=0.02)
    reference = control_reference(task.exemplary_trajectory(0.01), DT)[:60]
    with b:
        b.begin_episode(reference[0])
        started = time.monotonic()
        for k, target in enumerate(reference[1:]):
            if k % 4 == 3:
                time.sleep(0.03)
            b.step(target)
        elapsed = time.monotonic() - started
        thread = b._episode.thread
        held = thread.held
        b.end_episode()
    times, _ = arm.commands()
    spacing = np.diff(times[-len(reference) :])
    assert abs(np.median(spacing) - DT) < 0.003  # twists every 25 ms on the wall clock
    assert held > 0 and elapsed > (len(reference) - 1) * DT
    assert b._controller is None or b._controller.max_late_s < 0.02


def test_on_the_wall_clock_a_hung_call_is_stopped_by_the_watchdog_within_two_periods():
    task = WipingTask()
    arm = KinematicArm(start=task.home, latency_s=0.0, noise_m=0.0, realtime=True, hang_send_after_s=1.0, hang_s=0.3)
    b = backend(task, arm)
    with b, pytest.raises(WatchdogError):
        b.begin_episode(task.home)
        for target in control_reference(task.exemplary_trajectory(0.01), DT)[1:]:
            b.step(target)
    hung_at = arm.hangs[0][0]
    stop = min(s for s in arm.stops if s >= hung_at)
    assert stop - hung_at <= 2 * DT + 0.01  # + the wall clock's scheduling on a busy machine


def test_on_the_wall_clock_frozen_feedback_stops_the_arm_within_two_periods():
    task = WipingTask()
    arm = KinematicArm(start=task.home, latency_s=0.0, noise_m=0.0, realtime=True, stall_after_s=1.0)
    # Periods up to two late are let through, so that on a busy machine the frozen feedback, not a late period,
    # is what stops the arm (the late-period guard has tests of its own).
    b = backend(task, arm, max_lateness_s=2 * DT)
    with b, pytest.raises(WatchdogError, match="did not advance"):
        b.begin_episode(task.home)
        for target in control_reference(task.exemplary_trajectory(0.01), DT)[1:]:
            b.step(target)
    stop = min(s for s in arm.stops if s >= 1.0)
    assert stop - 1.0 <= 2 * DT + 0.01


def test_the_real_arm_is_connected_with_short_timeouts_so_a_dead_process_stops_it(monkeypatch):
    """The session's connection-inactivity timeout (the arm stops by itself) and the RPC timeout reach Kortex."""
    import viptl.backends.kinova.kortex as kortex

    task = WipingTask()
    made = {}

    class FakeKortex(KinematicArm):
        def __init__(self, **kwargs):
            made.update(kwargs)
            super().__init__(start=task.home, noise_m=0.0)

        def connect(self):
            made["connected"] = True
            return self

    monkeypatch.setattr(kortex, "KortexArm", FakeKortex)
    b = real(task, None, confirm=False)
    assert not made  # nothing connects before the trials
    with b:
        assert made["connected"] and made["connection_timeout_ms"] == 200 and made["rpc_timeout_ms"] == 100
        assert made["address"] == "192.168.1.10"
