"""Tests for viptl.policy.skill (the fitted skill's rollout, onset, approach, and its file)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from tests.policy.helpers import DT, N_PERIODS, PER, PERIOD_S, SHIFT, WAYPOINTS, drift_removed
from viptl.core.types import Trajectory
from viptl.policy.limits import MotionLimits
from viptl.policy.rdmp import RhythmicDMP
from viptl.policy.rhythmic import RhythmicPolicy
from viptl.policy.skill import FORMAT_VERSION, RhythmicSkill
from viptl.policy.waypoints import ease_in, periodic_curve


def test_trajectory_shape_and_sampling(skill: RhythmicSkill) -> None:
    trajectory = skill.trajectory()
    assert isinstance(trajectory, Trajectory)
    assert trajectory.positions.shape == (N_PERIODS * PER + 1, 3)
    assert trajectory.dt == DT
    assert trajectory.duration == pytest.approx(N_PERIODS * PERIOD_S)
    assert np.all(np.isfinite(trajectory.positions))


def test_trajectory_starts_near_first_waypoint(skill: RhythmicSkill) -> None:
    curve, _ = periodic_curve(WAYPOINTS, 500)
    extent = np.ptp(curve, axis=0).max()
    start = skill.trajectory().positions[0]
    assert np.linalg.norm(start - WAYPOINTS[0]) < 0.02 * extent  # 0.011 of the extent here


def test_closed_waypoints_are_followed_period_after_period(policy: RhythmicPolicy) -> None:
    closed = drift_removed(WAYPOINTS)  # v_L == v_1: no drift
    curve, _ = periodic_curve(closed, PER)
    positions = policy.fit(closed).trajectory().positions
    for k in range(N_PERIODS):
        rel_err = np.abs(positions[k * PER : (k + 1) * PER] - curve).max() / np.ptp(curve, axis=0).max()
        assert rel_err < 0.01, (k, rel_err)  # 0.004 here, with N = 50 bases


def test_drift_follows_the_waypoints_line(skill: RhythmicSkill) -> None:
    """With v_L != v_1 the motion is the closed curve plus a drift of about shift per period."""
    curve, _ = periodic_curve(WAYPOINTS, PER)
    positions = skill.trajectory().positions[: N_PERIODS * PER]
    t = np.arange(len(positions)) * DT
    ideal = np.tile(curve, (N_PERIODS, 1)) + (t / PERIOD_S)[:, None] * SHIFT
    # The filtered staircase lags and leads the straight drift by a fraction of one step.
    err = np.abs(positions - ideal).max(axis=0)
    assert np.all(err < 0.01 * np.ptp(curve, axis=0).max() + 0.35 * np.abs(SHIFT)), err


def test_per_period_drift_equals_last_minus_first_waypoint(policy: RhythmicPolicy) -> None:
    n_periods = 8
    long_skill = RhythmicPolicy(n_waypoints=5, n_periods=n_periods, period_s=PERIOD_S, dt=DT).fit(WAYPOINTS)
    positions = long_skill.trajectory().positions
    q = math.exp(-2 * math.pi * long_skill.dmp.alpha_g)  # goal-filter residual after one period
    for k in range(5, n_periods - 1):  # steady state: the filter transient has decayed as q^k
        drift = positions[(k + 1) * PER : (k + 2) * PER] - positions[k * PER : (k + 1) * PER]
        np.testing.assert_allclose(drift, np.broadcast_to(SHIFT, drift.shape), atol=3 * q**k * np.abs(SHIFT).max())
    # A goal step at the start of each period (t = 0 included): after n periods the first-order
    # filter has covered n - q (1 - q^n) / (1 - q) steps (a geometric sum of the residuals).
    covered = n_periods - q * (1 - q**n_periods) / (1 - q)
    np.testing.assert_allclose(positions[-1] - positions[0], covered * SHIFT, atol=2e-4)


def test_speed_scales_time_without_refitting(skill: RhythmicSkill) -> None:
    normal = skill.trajectory()
    fast = skill.trajectory(speed=2.0)
    assert fast.duration == pytest.approx(normal.duration / 2.0)
    assert len(fast.positions) == (len(normal.positions) - 1) // 2 + 1
    # Time scaling: fast(t) == normal(2 t), up to the RK4 error of the two (different) internal
    # phase steps, about 1e-8 of the 0.2 m extent (2.4e-9 m here).
    np.testing.assert_allclose(fast.positions, normal.positions[::2], atol=1e-8)
    slow = skill.trajectory(period_s=2.0, n_periods=2)
    assert slow.duration == pytest.approx(4.0)
    np.testing.assert_allclose(slow.positions[::2], normal.positions[: len(slow.positions[::2])], atol=1e-8)


def test_amplitude_scales_the_excursion_about_the_drifting_centre(skill: RhythmicSkill) -> None:
    # The system is linear: y(r) = centre motion + r * excursion, with the centre motion y(0).
    centre = skill.rollout(amplitude=0.0).y
    one = skill.rollout(amplitude=1.0).y
    two = skill.rollout(amplitude=2.0).y
    np.testing.assert_allclose(two - centre, 2.0 * (one - centre), atol=1e-12)


def test_save_load_round_trip(skill: RhythmicSkill, tmp_path: Path) -> None:
    written = skill.save(tmp_path / "skill")
    assert written == tmp_path / "skill.npz" and written.exists()
    loaded = RhythmicSkill.load(tmp_path / "skill")  # suffix may be omitted
    np.testing.assert_array_equal(loaded.waypoints, skill.waypoints)
    np.testing.assert_array_equal(loaded.shift, skill.shift)
    assert (loaded.period_s, loaded.n_periods, loaded.dt) == (skill.period_s, skill.n_periods, skill.dt)
    np.testing.assert_array_equal(loaded.trajectory().positions, skill.trajectory().positions)
    np.testing.assert_array_equal(
        loaded.trajectory(amplitude=0.7, speed=1.3).positions,
        skill.trajectory(amplitude=0.7, speed=1.3).positions,
    )
    with np.load(written, allow_pickle=False) as data:  # plain arrays only
        assert "waypoints" in data.files and "dmp__weights" in data.files


def test_load_rejects_foreign_files(tmp_path: Path) -> None:
    path = tmp_path / "other.npz"
    np.savez(path, something=np.zeros(3))
    with pytest.raises(ValueError, match="not a saved RhythmicSkill"):
        RhythmicSkill.load(path)


def test_load_refuses_another_format_version_with_what_to_do(skill: RhythmicSkill, tmp_path: Path) -> None:
    written = skill.save(tmp_path / "skill")
    with np.load(written, allow_pickle=False) as data:
        arrays = {key: data[key] for key in data.files}
    assert int(arrays["format_version"]) == FORMAT_VERSION
    np.savez(tmp_path / "older.npz", **{**arrays, "format_version": np.array(FORMAT_VERSION - 1)})
    refusal = f"format version {FORMAT_VERSION - 1}; .* reads version {FORMAT_VERSION} only: fit"
    with pytest.raises(ValueError, match=refusal):
        RhythmicSkill.load(tmp_path / "older.npz")


def test_skill_validation(skill: RhythmicSkill) -> None:
    with pytest.raises(ValueError, match="speed must be > 0"):
        skill.trajectory(speed=0.0)
    with pytest.raises(ValueError, match="amplitude must be >= 0"):
        skill.trajectory(amplitude=-1.0)
    with pytest.raises(ValueError, match="fitted RhythmicDMP"):
        RhythmicSkill(RhythmicDMP(), WAYPOINTS, SHIFT, 1.0, 2, 0.01)
    with pytest.raises(ValueError, match="onset must be"):
        RhythmicSkill(dmp=skill.dmp, waypoints=WAYPOINTS, shift=SHIFT, period_s=1.0, n_periods=3, dt=0.01, onset=-1.0)


def test_an_onset_grows_the_oscillation_from_rest_at_its_centre(policy: RhythmicPolicy) -> None:
    plain = policy.fit(WAYPOINTS)
    eased = policy.fit(WAYPOINTS, onset=1.0)
    r, r0 = eased.rollout(), plain.rollout()
    # It starts at the motion's centre, at rest.
    np.testing.assert_allclose(r.y[0], plain.dmp.goal, atol=1e-12)
    np.testing.assert_allclose(r.dy[0], 0.0, atol=1e-9)
    # After the onset (one period) it is the plain motion.
    np.testing.assert_allclose(r.y[PER:], r0.y[PER:], atol=1e-12)
    # Halfway through the onset the excursion about the centre is half the plain one's (S(1/2) = 1/2).
    centre = plain.dmp.rollout(N_PERIODS, DT, amplitude=0.0, goal_shift=plain.shift, first_shift_period=0).y
    half = PER // 2
    np.testing.assert_allclose(r.y[half] - centre[half], 0.5 * (r0.y[half] - centre[half]), atol=1e-12)
    # During the onset its velocities and accelerations are those of its positions (finite differences,
    # independent of the product rule; away from t = 0 and the period boundary, where the goal step's
    # jerk jump makes central differences of the plain motion err too).
    inside = slice(5, PER - 5)
    np.testing.assert_allclose(np.gradient(r.y, DT, axis=0)[inside], r.dy[inside], atol=2e-3 * np.abs(r.dy).max())
    np.testing.assert_allclose(np.gradient(r.dy, DT, axis=0)[inside], r.ddy[inside], atol=4e-3 * np.abs(r.ddy).max())
    # And the end of the onset adds no acceleration jump to what the period boundary's goal step gives.
    jumps = np.abs(np.diff(r.ddy, axis=0)).max(axis=1)[PER - 3 : PER + 3]
    plain_jumps = np.abs(np.diff(r0.ddy, axis=0)).max(axis=1)[PER - 3 : PER + 3]
    np.testing.assert_allclose(jumps, plain_jumps, atol=0.02 * plain_jumps.max())
    # Speeding the skill up scales the onset with the period.
    fast = eased.rollout(speed=2.0)
    n = min(len(r.y[PER::4]), len(fast.y[PER // 2 :: 2]))
    np.testing.assert_allclose(fast.y[PER // 2 :: 2][:n], r0.y[PER::4][:n], atol=1e-3)


def test_an_approach_starts_the_reference_at_the_robots_start_and_blends_onto_the_motion(tmp_path: Path) -> None:
    start = np.array([0.47, -0.03, 0.19])
    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0), start=start)
    # A 2 s period: the motion is slow enough for the bound as it is (scale 1), the approach too.
    plain = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=2.0, dt=DT, limits=limits).fit(WAYPOINTS)
    blended = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=2.0, dt=DT, limits=limits, approach=0.5).fit(
        WAYPOINTS
    )
    # Slow enough as asked: kept, the motion not shrunk.
    assert blended.approach == 0.5 and blended.scale == plain.scale == 1.0
    p, b = plain.rollout(), blended.rollout()
    assert b.y.shape == p.y.shape  # the duration is kept
    np.testing.assert_allclose(b.y[0], start, atol=1e-12)  # no move before t = 0: the robot is already there
    assert np.linalg.norm(b.dy[0]) < 1e-12 and np.linalg.norm(b.ddy[0]) < 1e-12  # at rest
    blend = PER  # A = 0.5 x 2 s = 1 s
    np.testing.assert_allclose(b.y[blend:], p.y[blend:], atol=1e-12)  # from A on, the motion itself
    # Half-way through A it is S(1/2) = 1/2 of the way from the start to the motion.
    np.testing.assert_allclose(b.y[blend // 2], 0.5 * (start + p.y[blend // 2]), atol=1e-12)
    assert ease_in(0.5)[0] == 0.5
    # C2: velocities and accelerations are those of the positions.
    np.testing.assert_allclose(np.diff(b.y, axis=0) / DT, 0.5 * (b.dy[1:] + b.dy[:-1]), atol=2e-3)
    np.testing.assert_allclose(
        np.diff(b.dy, axis=0) / DT, 0.5 * (b.ddy[1:] + b.ddy[:-1]), atol=0.05 * np.abs(b.ddy).max()
    )
    # Replayed twice as fast, the approach takes half the time and still starts at the start.
    fast = blended.rollout(speed=2.0)
    np.testing.assert_allclose(fast.y[0], start, atol=1e-12)
    np.testing.assert_allclose(fast.y[PER // 2 :], plain.rollout(speed=2.0).y[PER // 2 :], atol=1e-12)
    loaded = RhythmicSkill.load(blended.save(tmp_path / "approach"))
    assert loaded.approach == 0.5
    np.testing.assert_allclose(loaded.start, start)
    np.testing.assert_array_equal(loaded.trajectory().positions, blended.trajectory().positions)
