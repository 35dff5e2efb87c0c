"""The simulated arm the safety and watchdog tests stand on: latency, first-order lag, feedback faults, hung
RPCs, what it records, and its wall-clock mode."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from viptl.backends.kinova.simulated import KinematicArm, MujocoArm


def _still(**kwargs) -> KinematicArm:
    return KinematicArm(start=(0.0, 0.0, 0.5), noise_m=0.0, **kwargs)


def test_a_twist_acts_after_the_latency_through_the_first_order_lag():
    """0.1 m/s sent at t = 0, 20 ms latency, lag 50 ms: x(t) = u (s - tau (1 - exp(-s / tau))), s = t - 0.02."""
    arm = _still(latency_s=0.02, lag_s=0.05)
    arm.send_twist([0.1, 0.0, 0.0])
    arm.wait_until(0.2)
    s, tau = 0.18, 0.05
    assert arm.position[0] == pytest.approx(0.1 * (s - tau * (1 - np.exp(-s / tau))), abs=1e-12)
    assert arm.tool_velocity[0] == pytest.approx(0.1 * (1 - np.exp(-s / tau)), abs=1e-12)
    np.testing.assert_allclose(arm.velocity, [0.1, 0, 0])  # the twist in effect
    times, positions = arm.trace()
    np.testing.assert_allclose(times, np.arange(201) * 0.001, atol=1e-12)  # every step of dt from 0
    assert np.all(positions[times <= 0.02 + 1e-12, 0] == 0.0)  # nothing before the latency
    # Against an independent fine Euler integration of dv/dt = (u - v) / tau.
    h, v, x, expected = 1e-6, 0.0, 0.0, {}
    for k in range(1, 200_001):
        t = k * h
        if t > 0.02:
            v += (0.1 - v) * h / tau
        x += v * h
        if k % 1000 == 0:
            expected[k // 1000] = x
    np.testing.assert_allclose(positions[list(expected), 0], list(expected.values()), atol=1e-7)


def test_without_lag_the_tool_moves_at_the_twist_after_the_latency():
    arm = _still(latency_s=0.05)
    arm.send_twist([0.0, -0.2, 0.1])
    arm.wait_until(0.3)
    np.testing.assert_allclose(arm.position, [0.0, -0.2 * 0.25, 0.5 + 0.1 * 0.25], atol=1e-12)


def test_stop_drops_the_pending_twists_and_the_lag_decays_the_speed():
    arm = _still(latency_s=0.0, lag_s=0.05)
    arm.send_twist([0.2, 0, 0])
    arm.wait_until(0.5)
    arm.send_twist([0.5, 0, 0])  # never takes effect: latency 0 but stopped at once
    arm.stop()
    v = arm.tool_velocity[0]
    arm.wait_until(0.55)
    assert arm.tool_velocity[0] == pytest.approx(v * np.exp(-1.0), rel=1e-9)
    assert arm.stops == [0.5] and np.allclose(arm.velocity, 0)
    times, sent = arm.commands()
    np.testing.assert_allclose(times, [0.0, 0.5])
    np.testing.assert_allclose(sent[:, 0], [0.2, 0.5])


def test_feedback_noise_is_bounded_and_samples_are_numbered():
    arm = KinematicArm(start=(0, 0, 0.5), noise_m=0.002, noise_bound_m=0.003, seed=1)
    errors = []
    for k in range(2000):
        pose = arm.read_pose()
        assert pose.sequence == k + 1
        errors.append(pose.position - [0, 0, 0.5])
    errors = np.array(errors)
    assert 0.0029 < np.abs(errors).max() <= 0.003 + 1e-12  # clipped at the bound (1e-12: rounding)
    assert 0.0015 < errors.std() < 0.002  # the Gaussian's 2 mm, thinned by the clip


def test_dropped_samples_repeat_the_previous_one_sequence_included():
    arm = _still(drop_prob=0.3, seed=2)
    poses = []
    for k in range(2000):
        arm.wait_until(0.001 * (k + 1))
        poses.append(arm.read_pose())
    repeated = [b.sequence == a.sequence for a, b in zip(poses, poses[1:])]
    assert all(b is a for (a, b), r in zip(zip(poses, poses[1:]), repeated) if r)  # the same sample, stamp too
    assert 0.25 < np.mean(repeated) < 0.35
    fresh = [poses[0]] + [b for b, r in zip(poses[1:], repeated) if not r]
    assert [p.sequence for p in fresh] == list(range(1, len(fresh) + 1))  # a new sample advances it by one
    assert all(b.stamp > a.stamp for a, b in zip(fresh, fresh[1:]))


def test_a_stalled_feedback_repeats_its_last_sample():
    arm = _still(stall_after_s=0.1)
    arm.wait_until(0.09)
    last = arm.read_pose()
    arm.wait_until(0.5)
    assert arm.read_pose() is last and last.stamp == pytest.approx(0.09)


def test_a_timed_hang_on_the_simulated_clock_keeps_the_previous_twist_meanwhile():
    arm = _still(latency_s=0.0, hang_send_after_s=0.1, hang_s=0.2)
    arm.send_twist([0.1, 0, 0])
    arm.wait_until(0.1)
    arm.send_twist([0.0, 0.1, 0])  # hangs 0.2 s, then is delivered
    assert arm.now() == pytest.approx(0.3) and arm.hangs == [(pytest.approx(0.1), pytest.approx(0.3))]
    np.testing.assert_allclose(arm.position, [0.03, 0.0, 0.5], atol=1e-12)  # 0.3 s at 0.1 m/s along x
    arm.send_twist([0.0, 0.0, 0.0])  # one hang only
    assert arm.now() == pytest.approx(0.3) and len(arm.hangs) == 1
    times, _ = arm.commands()
    np.testing.assert_allclose(times, [0.0, 0.3, 0.3])


def test_on_the_wall_clock_a_hung_send_blocks_until_released_while_another_thread_stops_the_arm():
    arm = _still(latency_s=0.0, realtime=True, hang_send_after_s=0.0)
    assert arm.realtime and KinematicArm.realtime is False and MujocoArm.realtime is False
    sender = threading.Thread(target=arm.send_twist, args=([0.1, 0, 0],))
    sender.start()
    time.sleep(0.05)
    assert sender.is_alive()  # the call hangs
    arm.stop()  # a watchdog thread is not blocked by it
    assert len(arm.stops) == 1 and not arm.sent
    arm.release()
    sender.join(timeout=1.0)
    assert not sender.is_alive() and len(arm.sent) == 1
    (began, ended), sent_at = arm.hangs[0], arm.sent[0][0]
    assert ended - began >= 0.05 and sent_at >= ended - 1e-9 and arm.stops[0] < sent_at


def test_on_the_wall_clock_the_motion_follows_the_clock_and_wait_until_sleeps():
    arm = _still(latency_s=0.01, realtime=True)
    began = time.monotonic()
    arm.send_twist([0.1, 0, 0])
    sent_at = arm.sent[0][0]
    arm.wait_until(sent_at + 0.1)
    assert time.monotonic() - began >= 0.1 - 1e-3  # it slept
    pose = arm.read_pose()
    assert pose.stamp >= sent_at + 0.1
    # The sample is the motion integrated to its own stamp: 0.1 m/s from sent_at + latency.
    assert pose.position[0] == pytest.approx(0.1 * (pose.stamp - sent_at - 0.01), abs=1e-9)
    times, _ = arm.trace()
    np.testing.assert_allclose(np.diff(times), 0.001, atol=1e-9)  # every step recorded, lazily


def test_on_the_wall_clock_concurrent_stops_and_sends_are_safe():
    arm = _still(latency_s=0.0, realtime=True)
    done = threading.Event()

    def watchdog():
        while not done.is_set():
            arm.stop()
            time.sleep(0.001)

    thread = threading.Thread(target=watchdog)
    thread.start()
    t = arm.now()
    for _ in range(40):
        arm.send_twist([0.01, 0, 0])
        t += 0.005
        arm.wait_until(t)
        arm.read_pose()
    done.set()
    thread.join()
    times, positions = arm.trace()
    assert np.all(np.diff(times) > 0) and np.all(np.isfinite(positions)) and len(arm.stops) > 10


def test_bad_settings_are_refused_naming_them():
    with pytest.raises(ValueError, match="drop_prob"):
        KinematicArm(drop_prob=1.0)
    with pytest.raises(ValueError, match="lag_s"):
        KinematicArm(lag_s=-0.01)
