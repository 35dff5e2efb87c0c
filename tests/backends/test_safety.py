"""The safety layer's box, speed and acceleration limits: hand-computed bounds, the rule on its own, and a fuzz
of the simulated arm with latency, lag, noise and dropped feedback that must never leave the box."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.backends.kinova.safety import SafetyFilter, SafetyLimits, limit_command, stop_speed
from viptl.backends.kinova.simulated import KinematicArm

DT = 0.025


A = 4.0  # the braking deceleration per axis of _limits(): max_accel = 4 sqrt(3) m/s^2
STEP = 4.0 * np.sqrt(3.0) * 0.025  # its largest change of the command per period, 0.1732 m/s


def _limits(**kwargs) -> SafetyLimits:
    """A 2 m x 2 m x 1 m box; each axis brakes at 4 m/s^2, reaction 0.225 s makes T = reaction + dt = 0.25 s."""
    args = dict(low=[-1.0, -1.0, 0.0], high=[1.0, 1.0, 1.0], max_speed=2.0, max_accel=A * np.sqrt(3.0))
    args.update(reaction_s=0.225, margin_m=0.005)
    args.update(kwargs)
    return SafetyLimits(**args)


def _bisect_stop_speed(d: float, horizon: float, a: float) -> float:
    """The largest v with v T + v^2 / (2 a) <= d, by bisection (independent of the closed form)."""
    lo, hi = 0.0, 100.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mid * horizon + mid * mid / (2 * a) <= d else (lo, mid)
    return lo


# ------------------------------------------------------------------------ hand-computed values
def test_the_stop_speed_by_hand():
    # v T + v^2 / (2 a) = d: T = 0.25 s, a = 4 m/s^2: v = 1 m/s gives 0.25 + 0.125 = 0.375 m.
    assert stop_speed(0.375, 0.25, 4.0) == pytest.approx(1.0, abs=1e-12)
    # T = 0: v = sqrt(2 a d) = sqrt(2 * 4 * 0.5) = 2 m/s.
    assert stop_speed(0.5, 0.0, 4.0) == pytest.approx(2.0, abs=1e-12)
    # At the face and beyond it: no speed toward it.
    np.testing.assert_array_equal(stop_speed(np.array([0.0, -0.1]), 0.25, 4.0), [0.0, 0.0])
    # Small d: v -> d / T (the old one-period rule has T = dt).
    assert stop_speed(1e-9, 0.25, 4.0) == pytest.approx(4e-9, rel=1e-6)


def test_a_steady_approach_is_capped_at_the_stop_speed():
    """A face 0.375 m + margin away, the commands in flight all 1 m/s: the cap is 1 m/s (both bounds agree)."""
    limits = _limits()
    p = np.array([1.0 - 0.375 - 0.005, 0.0, 0.5])
    steady = np.tile([1.0, 0.0, 0.0], (9, 1))  # reaction 0.225 s = 9 periods
    v = limits.clip([2.0, 0.0, 0.0], previous=[1.0, 0.0, 0.0], position=p, dt=DT, recent=steady)
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=1e-9)
    assert limits.approach_speed(0.38, DT) == pytest.approx(1.0, abs=1e-12)
    assert limits.stopping_distance(1.0, DT) == pytest.approx(0.38, abs=1e-12)


def test_braking_counts_the_faster_commands_still_in_flight():
    """The same position, the last command 0.9 m/s and the eight before it 1.2 m/s: in flight
    0.025 * (0.9 + 8 * 1.2) = 0.2625 m, so v dt + v^2 / (2 a) <= 0.375 - 0.2625 = 0.1125 m:
    v^2 + 0.2 v - 0.9 = 0, v = (-0.2 + sqrt(3.64)) / 2 = 0.853939 m/s, below the steady bound's 1 m/s."""
    limits = _limits()
    p = np.array([1.0 - 0.375 - 0.005, 0.0, 0.5])
    recent = np.array([[0.9, 0, 0]] + [[1.2, 0, 0]] * 8)
    v = limits.clip([2.0, 0.0, 0.0], previous=[0.9, 0.0, 0.0], position=p, dt=DT, recent=recent)
    np.testing.assert_allclose(v, [(-0.2 + np.sqrt(3.64)) / 2, 0.0, 0.0], atol=1e-9)


def test_within_the_margin_and_outside_the_box_only_motion_back():
    limits = _limits()
    at_margin = np.array([1.0 - 0.005, 0.0, 0.5])
    np.testing.assert_allclose(limits.clip([1.0, 0, 0], np.zeros(3), at_margin, DT), 0.0, atol=1e-15)
    # Back, from rest: the acceleration limit, 4 sqrt(3) m/s^2 * 25 ms.
    np.testing.assert_allclose(limits.clip([-1.0, 0, 0], np.zeros(3), at_margin, DT), [-STEP, 0, 0], atol=1e-9)
    outside = np.array([1.2, 0.0, -0.3])  # beyond +x and below the floor
    np.testing.assert_allclose(limits.clip([1.0, 0, -1.0], np.zeros(3), outside, DT), 0.0, atol=1e-15)
    back = limits.clip([-1.0, 0, 1.0], np.zeros(3), outside, DT)
    np.testing.assert_allclose(back, [-STEP / np.sqrt(2), 0, STEP / np.sqrt(2)], atol=1e-9)


def test_the_in_flight_share_of_each_past_command():
    # reaction 30 ms at 25 ms: the last command is all to come, the one before it its last 5 ms (0.2).
    np.testing.assert_allclose(_limits(reaction_s=0.03).in_flight_weights(3, DT), [1.0, 0.2, 0.0])
    assert _limits(reaction_s=0.03).in_flight_count(DT) == 2
    assert _limits(reaction_s=0.0).in_flight_count(DT) == 0
    # A sample 25 ms staler than usual: one period more counts.
    np.testing.assert_allclose(_limits(reaction_s=0.03).in_flight_weights(3, DT, age_s=0.025), [1.0, 1.0, 0.2])


def test_the_overshoot_bound_outside_the_model():
    limits = SafetyLimits([-1, -1, 0], [1, 1, 1], max_speed=0.5, max_accel=5.0, reaction_s=0.1, margin_m=0.005)
    assert limits.overshoot_bound(reaction_s=0.1, feedback_error_m=0.005) == 0.0
    assert limits.overshoot_bound(reaction_s=0.05, feedback_error_m=0.001) == 0.0
    # 50 ms more than the model at 0.5 m/s: 25 mm; 2 mm of feedback error beyond the margin: 2 mm.
    assert limits.overshoot_bound(reaction_s=0.15, feedback_error_m=0.007) == pytest.approx(0.027)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        (dict(reaction_s=-0.1), "reaction_s"),
        (dict(reaction_s=float("nan")), "reaction_s"),
        (dict(margin_m=-0.001), "margin_m"),
        (dict(margin_m=0.5), "margin_m = 0.5 m leaves no room"),
        (dict(max_accel=0.0), "max_accel"),
        (dict(low=[0, 0, 0], high=[1, 1, 0]), "low < high"),
    ],
)
def test_bad_limits_are_refused_naming_the_key(kwargs, match):
    with pytest.raises(ValueError, match=match):
        _limits(**kwargs)


def test_a_non_finite_position_or_period_is_refused_and_a_non_finite_command_brakes():
    limits = _limits()
    with pytest.raises(ValueError, match="not finite"):
        limits.clip(np.zeros(3), np.zeros(3), [np.nan, 0, 0.5], DT)
    with pytest.raises(ValueError, match="dt"):
        limits.clip(np.zeros(3), np.zeros(3), [0, 0, 0.5], 0.0)
    v = limits.clip([np.nan, 0, 0], [0.5, 0, 0], [0, 0, 0.5], DT)
    np.testing.assert_allclose(v, [0.5 - STEP, 0, 0], atol=1e-9)  # braking at the acceleration limit


# ------------------------------------------------------------------------ the rule on its own
def test_the_rule_on_random_states():
    """Speed and acceleration hold always; the per-face bounds (by bisection) and the stop from the
    commands in flight hold whenever some command can meet them; a command inside every limit is kept."""
    rng = np.random.default_rng(0)
    limits = SafetyLimits([-0.2, -0.2, 0.0], [0.2, 0.2, 0.3], max_speed=0.5, max_accel=5.0, reaction_s=0.08)
    a, step, n = limits.max_accel / np.sqrt(3), limits.max_accel * DT, limits.in_flight_count(DT)
    weights = limits.in_flight_weights(n, DT) * DT
    kept = 0
    for _ in range(2000):
        p = rng.uniform(limits.low - 0.05, limits.high + 0.05)
        recent = rng.uniform(-0.5, 0.5, (n, 3)) * rng.uniform(0, 1)
        previous = recent[0] * min(1.0, 0.5 / np.linalg.norm(recent[0]))
        recent[0] = previous
        wanted = rng.normal(0, 1.0, 3) * rng.choice([0.05, 1.0, 10.0])
        v = limits.clip(wanted, previous, p, DT, recent=recent)
        assert np.linalg.norm(v) <= limits.max_speed * (1 + 1e-9)
        assert np.linalg.norm(v - previous) <= step * (1 + 1e-9)
        # The bounds, axis by axis, computed independently.
        upper, lower = np.zeros(3), np.zeros(3)
        for i in range(3):
            d_hi, d_lo = limits.high[i] - limits.margin_m - p[i], p[i] - limits.low[i] - limits.margin_m
            fly_hi, fly_lo = weights @ np.maximum(recent[:, i], 0), weights @ np.maximum(-recent[:, i], 0)
            upper[i] = min(
                _bisect_stop_speed(d_hi, limits.reaction_s + DT, a), _bisect_stop_speed(d_hi - fly_hi, DT, a)
            )
            lower[i] = -min(
                _bisect_stop_speed(d_lo, limits.reaction_s + DT, a), _bisect_stop_speed(d_lo - fly_lo, DT, a)
            )
        if np.linalg.norm(np.clip(previous, lower, upper) - previous) <= step:  # some command meets them all
            assert np.all(v <= upper + 1e-9) and np.all(v >= lower - 1e-9), (v, lower, upper)
        if np.all(wanted <= upper) and np.all(wanted >= lower):
            if np.linalg.norm(wanted - previous) <= step and np.linalg.norm(wanted) <= limits.max_speed:
                np.testing.assert_allclose(v, wanted, atol=1e-12)
                kept += 1
    assert kept > 50  # the last check ran


def test_the_speed_limit_keeps_the_acceleration_limit_and_the_face():
    """At full speed along -x, drifting out through +z: the command turns back in z at the acceleration
    limit and stays at the speed limit, never toward the face it is beyond."""
    previous = np.array([-0.498, 0.0, 0.044])
    upper, lower = np.array([0.5, 0.5, 0.0]), -np.full(3, 0.5)  # z beyond its face: nothing upward
    v = limit_command(np.array([-3.0, 0.0, -0.1]), previous, lower, upper, step=0.125, max_speed=0.5)
    assert v[2] <= 0 and np.linalg.norm(v) <= 0.5 and np.linalg.norm(v - previous) <= 0.125
    # Previous faster than the limit (the limits were lowered): it slows at the acceleration limit.
    v = limit_command(np.array([1.0, 0, 0]), np.array([0.9, 0, 0]), -np.ones(3), np.ones(3), 0.125, 0.5)
    np.testing.assert_allclose(v, [0.775, 0, 0], atol=1e-9)


# ------------------------------------------------------------------------ the fuzz
BOX_LOW, BOX_HIGH = np.array([-0.25, -0.2, 0.05]), np.array([0.25, 0.2, 0.35])


def _drive(arm: KinematicArm, limits: SafetyLimits, rng: np.random.Generator, seconds: float) -> int:
    """The minimal loop for ``seconds``: random targets (held 0.2-0.8 s, speeds 0.1-3 m/s, up to 0.3 m
    outside the box) and random references (feed-forward + feedback, up to twice ``max_speed``, partly
    outside the box), each period clipped from the measured position, sent, waited for. Returns the
    number of targets and references driven."""
    safety = SafetyFilter(limits, DT)
    t, count = arm.now(), 0
    while arm.now() < seconds:
        count += 1
        periods = int(rng.uniform(0.2, 0.8) / DT)
        if rng.random() < 0.6:  # a target, approached at a random speed
            target, speed = rng.uniform(BOX_LOW - 0.3, BOX_HIGH + 0.3), rng.uniform(0.1, 3.0)

            def wanted(k, p, target=target, speed=speed):
                step = 10.0 * (target - p)
                return step * min(1.0, speed / max(np.linalg.norm(step), 1e-12))
        else:  # a reference: a random sinusoid through a random centre
            centre = rng.uniform(BOX_LOW - 0.05, BOX_HIGH + 0.05)
            amplitude, omega = rng.uniform(0.02, 0.3, 3), rng.uniform(1.0, 10.0, 3)
            amplitude = amplitude * min(
                1.0, rng.uniform(0.1, 2.0) * limits.max_speed / np.linalg.norm(amplitude * omega)
            )
            phase = rng.uniform(0, 2 * np.pi, 3)
            reference = centre + amplitude * np.sin(omega * (np.arange(periods + 1)[:, None] * DT) + phase)

            def wanted(k, p, reference=reference):
                return (reference[k + 1] - reference[k]) / DT + 10.0 * (reference[k] - p)

        for k in range(periods):
            pose = arm.read_pose()
            command = safety(wanted(k, pose.position), pose.position, age_s=arm.now() - pose.stamp)
            arm.send_twist(command)
            t += DT
            arm.wait_until(t)
    return count


def _outside(arm: KinematicArm, limits: SafetyLimits) -> float:
    """How far (m) the true position got outside the box at any recorded step (negative: never)."""
    _, positions = arm.trace()
    return float(np.maximum(positions - limits.high, limits.low - positions).max())


def _check(arm: KinematicArm, limits: SafetyLimits) -> None:
    outside = _outside(arm, limits)
    assert outside <= 1e-9, f"the tool left the box by {1000 * outside:.3f} mm"  # 1e-9: rounding
    _, commands = arm.commands()
    commands = np.vstack([np.zeros(3), commands])  # from rest
    assert np.linalg.norm(commands, axis=1).max() <= limits.max_speed * (1 + 1e-9)
    change = np.linalg.norm(np.diff(commands, axis=0), axis=1).max()
    assert change <= limits.max_accel * DT * (1 + 1e-9), f"acceleration {change / DT:.3f} m/s^2"


@pytest.mark.parametrize("latency_s", [0.0, 0.02, 0.05, 0.1])
@pytest.mark.parametrize("lag_s", [0.0, 0.03])
def test_fuzzed_targets_and_references_never_leave_the_box_nor_exceed_the_limits(latency_s, lag_s):
    """Latency 0-100 ms, a first-order lag, 2 mm feedback noise (bounded by the 5 mm margin), one sample
    in five dropped: not one true position outside the box, not one command above the limits."""
    rng = np.random.default_rng(int(1000 * latency_s + 10000 * lag_s))
    limits = SafetyLimits(BOX_LOW, BOX_HIGH, max_speed=0.5, max_accel=5.0, reaction_s=latency_s + 2 * lag_s)
    arm = KinematicArm(
        start=(BOX_LOW + BOX_HIGH) / 2,
        latency_s=latency_s,
        lag_s=lag_s,
        noise_m=0.002,
        noise_bound_m=limits.margin_m,
        drop_prob=0.2,
        seed=int(rng.integers(1 << 30)),
    )
    driven = _drive(arm, limits, rng, seconds=300.0)
    assert driven > 500  # targets and references in 5 simulated minutes
    _check(arm, limits)


def test_an_arm_slower_than_the_model_leaves_the_box_but_within_the_overshoot_bound():
    """The same fuzz on an arm with 100 ms latency told 50 ms: the fuzz sees it leave the box (it can
    fail), and the excursion stays within :meth:`SafetyLimits.overshoot_bound`."""
    rng = np.random.default_rng(7)
    limits = SafetyLimits(BOX_LOW, BOX_HIGH, max_speed=0.5, max_accel=5.0, reaction_s=0.05)
    arm = KinematicArm(start=(BOX_LOW + BOX_HIGH) / 2, latency_s=0.1, noise_m=0.002, noise_bound_m=0.005, seed=7)
    _drive(arm, limits, rng, seconds=150.0)
    outside = _outside(arm, limits)
    assert 0.001 < outside <= limits.overshoot_bound(reaction_s=0.1, feedback_error_m=0.005)
