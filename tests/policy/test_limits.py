"""Tests for viptl.policy.limits: executable by construction (speed bound, box, lengthened onsets and approaches)."""

from __future__ import annotations

import numpy as np
import pytest

from tests.policy.helpers import WAYPOINTS, fast_waypoints
from viptl.policy.limits import ONSET_SPEED_ALLOWANCE, MotionLimits, feasible_scale
from viptl.policy.rhythmic import RhythmicPolicy
from viptl.policy.skill import RhythmicSkill


def _policy(n_periods: int = 3, **settings) -> RhythmicPolicy:
    """A 5-waypoint policy of 1 s periods sampled every 10 ms."""
    return RhythmicPolicy(n_waypoints=5, n_periods=n_periods, period_s=1.0, dt=0.01, **settings)


def test_a_motion_too_fast_for_the_bound_is_shrunk_about_its_centre_to_the_bound(tmp_path):
    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0))  # a box that does not bind
    free = _policy().fit(fast_waypoints())
    skill = _policy(limits=limits, speed_margin=0.9).fit(fast_waypoints())
    y_free, y = free.trajectory().positions, skill.trajectory().positions
    speed = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.01  # noqa: E731
    assert speed(y_free).max() > 1.0 and 0 < skill.scale < 1
    # The plan is the free motion shrunk about its initial centre, oscillation and drift alike, by the
    # largest factor that keeps it within speed_margin of the bound.
    centre = free.dmp.goal
    np.testing.assert_allclose(y, centre + skill.scale * (y_free - centre), atol=1e-9)
    assert speed(y).max() <= 0.9 * 0.5 * 1.001 and np.isclose(speed(y).max(), 0.45, rtol=0.02)
    # The factor travels with the saved skill.
    loaded = RhythmicSkill.load(skill.save(tmp_path / "skill"))
    assert loaded.scale == skill.scale
    np.testing.assert_allclose(loaded.trajectory().positions, y)


def test_feasible_scale_is_the_bound_over_the_peak_at_most_one():
    assert feasible_scale(2.0, 0.5) == 0.25
    assert feasible_scale(0.4, 0.5) == 1.0 and feasible_scale(0.0, 0.5) == 1.0


def test_the_workspace_is_respected_by_projection_without_shrinking_the_motion(tmp_path):
    # A slow motion (no speed limit binds) that pokes out of the box along x only.
    limits = MotionLimits(0.5, np.array([-0.015, -0.3, 0.0]), np.array([0.3, 0.3, 0.3]))
    slow = 0.1 * fast_waypoints() + np.array([0.0, 0.0, 0.05])
    free = _policy().fit(slow).trajectory().positions
    assert free[:, 0].min() < limits.low[0] - 0.002  # it does leave the box
    clip = _policy(limits=limits).fit(slow)
    # Projection: the motion keeps its size (scale 1) and is the free motion clipped to the box.
    assert clip.scale == 1.0
    y = clip.trajectory().positions
    np.testing.assert_allclose(y, np.clip(free, limits.low, limits.high), atol=1e-12)
    assert np.all(y >= limits.low - 1e-12) and np.all(y <= limits.high + 1e-12)
    # Clipping does not raise a speed, and the rollout's velocity is 0 along the face it reaches.
    speed = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.01  # noqa: E731
    assert speed(y).max() <= speed(free).max() + 1e-12
    r = clip.rollout()
    on_face = np.isclose(r.y[:, 0], limits.low[0])
    assert on_face.any() and np.all(r.dy[on_face, 0] == 0.0)
    # A fast motion is slowed to the bound, then projected.
    fast = _policy(limits=limits).fit(fast_waypoints())
    assert speed(fast.trajectory().positions).max() <= 0.45 * 1.001 and fast.scale < 1.0
    # The box travels with the saved skill.
    loaded = RhythmicSkill.load(clip.save(tmp_path / "clipped"))
    np.testing.assert_array_equal(loaded.box_low, limits.low)
    np.testing.assert_allclose(loaded.trajectory().positions, y)


def test_feasible_leaves_a_slow_motion_alone_and_can_be_switched_off():
    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0))
    slow = 0.1 * fast_waypoints()
    assert _policy(n_periods=2, limits=limits).fit(slow).scale == 1.0
    off = _policy(n_periods=2, limits=limits, feasible=False)
    assert off.fit(fast_waypoints()).scale == 1.0
    with pytest.raises(ValueError, match="speed_margin"):
        _policy(n_periods=2, speed_margin=0.0)


def test_an_eased_motion_respects_the_bound_and_a_too_short_onset_is_lengthened_not_the_motion_shrunk():
    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0))
    eased = _policy(limits=limits, onset=1.0).fit(fast_waypoints())
    y = eased.trajectory().positions
    assert 0 < eased.scale < 1 and (np.linalg.norm(np.diff(y, axis=0), axis=1) / 0.01).max() <= 0.45 * 1.001
    # An onset shorter than a sample (0.003 periods = 3 ms at dt = 10 ms) jumps from the centre to the
    # cycle between two samples, where the analytic velocity is 0: the sampled positions are bounded too.
    for waypoints in (WAYPOINTS, fast_waypoints()):
        abrupt = _policy(limits=limits, onset=0.003).fit(waypoints)
        y = abrupt.trajectory().positions
        assert (np.linalg.norm(np.diff(y, axis=0), axis=1) / 0.01).max() <= 0.45 * 1.001
        # ... by lengthening the ease-in, not by shrinking the whole skill for it: the skill keeps at
        # least 1 / ONSET_SPEED_ALLOWANCE of the scale it has without an onset.
        steady = _policy(limits=limits).fit(waypoints)
        assert steady.scale / ONSET_SPEED_ALLOWANCE * (1 - 1e-6) <= abrupt.scale <= steady.scale * (1 + 1e-9)
        # The shortest such ease (within 1.1 %): 5 % shorter, it too would be lengthened.
        assert abrupt.onset > 0.003
        shorter = _policy(limits=limits, onset=0.95 * abrupt.onset)
        assert shorter.fit(waypoints).onset > 0.95 * abrupt.onset
    # An onset long enough for the bound is kept as it is.
    assert _policy(limits=limits, onset=0.5).fit(WAYPOINTS).onset == 0.5


def test_motion_limits_refuse_an_empty_box_a_zero_speed_and_a_non_finite_start():
    with pytest.raises(ValueError, match="max_speed must be > 0"):
        MotionLimits(0.0, np.full(3, -1.0), np.full(3, 1.0))
    with pytest.raises(ValueError, match="low < high"):
        MotionLimits(0.5, np.full(3, 1.0), np.full(3, -1.0))
    with pytest.raises(ValueError, match="MotionLimits.start must be a finite"):
        MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0), start=np.array([0.0, np.nan, 0.0]))


def test_an_approach_too_fast_for_the_bound_is_lengthened_not_the_motion_shrunk() -> None:
    far = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0), start=np.array([0.6, -0.4, 0.1]))
    plain = _policy(limits=far).fit(fast_waypoints())
    blended = _policy(limits=far, approach=0.05).fit(fast_waypoints())
    y = blended.trajectory().positions
    # 0.8 m in 50 ms would be 30 m/s: the blend is lengthened until the samples move at most 0.5 m/s ...
    assert blended.approach > 0.05 and (np.linalg.norm(np.diff(y, axis=0), axis=1) / 0.01).max() <= 0.5 * (1 + 1e-6)
    assert blended.scale == plain.scale and 0 < plain.scale < 1  # ... the motion keeps its size
    # ... to the shortest that fits (within 1.1 %): 5 % shorter it is too fast.
    shorter = _policy(limits=far, approach=0.95 * blended.approach)
    assert shorter.fit(fast_waypoints()).approach > 0.95 * blended.approach
