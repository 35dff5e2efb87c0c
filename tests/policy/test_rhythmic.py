"""Tests for viptl.policy.rhythmic (waypoint policy on a rhythmic DMP)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from viptl.policy.rdmp import RhythmicDMP
from viptl.policy.rhythmic import RhythmicPolicy, RhythmicSkill, periodic_curve, shift_phase
from viptl.core.types import Trajectory

# One period of a wiping-like loop (m); it ends 20 mm further along x and y than it starts.
WAYPOINTS = np.array(
    [
        [0.50, 0.00, 0.20],
        [0.60, 0.08, 0.20],
        [0.50, 0.12, 0.25],
        [0.40, 0.08, 0.20],
        [0.52, 0.02, 0.20],
    ]
)
SHIFT = WAYPOINTS[-1] - WAYPOINTS[0]
PERIOD_S = 1.0
DT = 0.002
PER = round(PERIOD_S / DT)  # samples per period
N_PERIODS = 4


def drift_removed(waypoints: np.ndarray) -> np.ndarray:
    """w_i = v_i - (i - 1) / (L - 1) * (v_L - v_1), written out independently of the module."""
    n = len(waypoints)
    return np.array([waypoints[i] - i / (n - 1) * (waypoints[-1] - waypoints[0]) for i in range(n)])


@pytest.fixture(scope="module")
def policy() -> RhythmicPolicy:
    return RhythmicPolicy(n_waypoints=5, n_periods=N_PERIODS, period_s=PERIOD_S, dt=DT)


@pytest.fixture(scope="module")
def skill(policy: RhythmicPolicy) -> RhythmicSkill:
    return policy.fit(WAYPOINTS)


# ---------------------------------------------------------------------- periodic_curve


def test_periodic_curve_passes_through_drift_removed_waypoints() -> None:
    per_segment = 40
    n_segments = len(WAYPOINTS) - 1
    curve, shift = periodic_curve(WAYPOINTS, per_segment * n_segments)
    np.testing.assert_allclose(shift, SHIFT, atol=1e-15)
    assert curve.shape == (per_segment * n_segments, 3)
    closed = drift_removed(WAYPOINTS)
    np.testing.assert_allclose(closed[-1], closed[0], atol=1e-15)
    # Waypoint i sits at phase 2 pi i / (L - 1), i.e. sample per_segment * i; the last one
    # (phase 2 pi) is the wrap back to sample 0.
    np.testing.assert_allclose(curve[::per_segment], closed[:-1], atol=1e-12)
    np.testing.assert_allclose(curve[0], WAYPOINTS[0], atol=1e-15)


def _derivative_jumps(curve: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Jumps of the periodic central 1st and 2nd differences between neighbouring samples.

    Returns (J1, J2), each (n,): J[k] = |d[k] - d[k-1]| (index 0 is the wrap).
    """
    h = 2.0 * math.pi / len(curve)
    ahead, behind = np.roll(curve, -1, axis=0), np.roll(curve, 1, axis=0)
    d1 = (ahead - behind) / (2 * h)
    d2 = (ahead - 2 * curve + behind) / h**2
    return (
        np.linalg.norm(d1 - np.roll(d1, 1, axis=0), axis=1),
        np.linalg.norm(d2 - np.roll(d2, 1, axis=0), axis=1),
    )


def test_periodic_curve_is_c2_across_the_wrap() -> None:
    n = 4000
    curve, _ = periodic_curve(WAYPOINTS, n)
    j1, j2 = _derivative_jumps(curve)
    # A C2 curve has 1st/2nd derivative changes of O(h) per sample everywhere; the wrap
    # (index 0, and the samples next to it) must look like any interior sample.
    assert j1[:3].max() <= 1.5 * j1[3:-3].max()
    assert j2[:3].max() <= 1.5 * j2[3:-3].max()
    assert np.linalg.norm(curve[0] - curve[-1]) <= 1.5 * np.linalg.norm(np.diff(curve, axis=0), axis=1).max()
    # Sensitivity check: a non-periodic (not-a-knot) spline through the same closed points is
    # C0 at the wrap only, and the same measure flags it by orders of magnitude.
    closed = drift_removed(WAYPOINTS)
    knots = np.linspace(0.0, 2.0 * math.pi, len(WAYPOINTS))
    open_curve = CubicSpline(knots, closed, axis=0)(2.0 * math.pi * np.arange(n) / n)
    _, open_j2 = _derivative_jumps(open_curve)
    assert open_j2[:3].max() > 100.0 * j2[3:-3].max()


def test_periodic_curve_validation() -> None:
    with pytest.raises(ValueError, match="at least 3 waypoints"):
        periodic_curve(WAYPOINTS[:2], 100)
    with pytest.raises(ValueError, match=r"\(L, 3\)"):
        periodic_curve(WAYPOINTS[:, :2], 100)
    bad = WAYPOINTS.copy()
    bad[2, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        periodic_curve(bad, 100)
    with pytest.raises(ValueError, match="n_samples must be >= 1"):
        periodic_curve(WAYPOINTS, 0)


# ---------------------------------------------------------------------- skill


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
    assert np.linalg.norm(start - WAYPOINTS[0]) < 0.02 * extent  # measured 0.011 of the extent


def test_closed_waypoints_are_followed_period_after_period(policy: RhythmicPolicy) -> None:
    closed = drift_removed(WAYPOINTS)  # v_L == v_1: no drift
    curve, _ = periodic_curve(closed, PER)
    positions = policy.fit(closed).trajectory().positions
    for k in range(N_PERIODS):
        rel_err = np.abs(positions[k * PER : (k + 1) * PER] - curve).max() / np.ptp(curve, axis=0).max()
        assert rel_err < 0.01, (k, rel_err)  # measured 0.004 with N = 50 bases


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
    # phase steps, about 1e-8 of the 0.2 m extent (measured 2.4e-9 m).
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


def test_skill_validation(skill: RhythmicSkill) -> None:
    with pytest.raises(ValueError, match="speed must be > 0"):
        skill.trajectory(speed=0.0)
    with pytest.raises(ValueError, match="amplitude must be >= 0"):
        skill.trajectory(amplitude=-1.0)
    with pytest.raises(ValueError, match="fitted RhythmicDMP"):
        RhythmicSkill(RhythmicDMP(), WAYPOINTS, SHIFT, 1.0, 2, 0.01)


# ---------------------------------------------------------------------- policy


def test_policy_trajectory_equals_fit_then_trajectory(policy: RhythmicPolicy) -> None:
    direct = policy.trajectory(WAYPOINTS).positions
    np.testing.assert_array_equal(direct, policy.fit(WAYPOINTS).trajectory().positions)


def test_params_round_trip(policy: RhythmicPolicy) -> None:
    assert policy.n_params == 15
    x = np.arange(15.0)
    waypoints = policy.waypoints_from_params(x)
    assert waypoints.shape == (5, 3)
    np.testing.assert_array_equal(waypoints[1], [3.0, 4.0, 5.0])  # row-major: v_2 = x[3:6]
    np.testing.assert_array_equal(policy.params_from_waypoints(waypoints), x)
    with pytest.raises(ValueError, match="15 parameters"):
        policy.waypoints_from_params(np.zeros(14))


def test_policy_rejects_wrong_waypoint_count(policy: RhythmicPolicy) -> None:
    with pytest.raises(ValueError, match=r"expected waypoints of shape \(5, 3\).*got shape \(6, 3\)"):
        policy.fit(np.vstack([WAYPOINTS, WAYPOINTS[:1]]))
    with pytest.raises(ValueError, match=r"got shape \(5, 2\)"):
        policy.fit(WAYPOINTS[:, :2])


def test_policy_rejects_nan_waypoints(policy: RhythmicPolicy) -> None:
    bad = WAYPOINTS.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match=r"NaN or infinite values \(rows \[3\]\)"):
        policy.fit(bad)
    with pytest.raises(ValueError, match="NaN"):
        policy.trajectory(np.where(np.isnan(bad), np.inf, bad))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_waypoints": 2}, "n_waypoints must be >= 3"),
        ({"n_periods": 0}, "n_periods must be >= 1"),
        ({"period_s": -1.0}, "period_s must be > 0"),
        ({"dt": 0.0}, "dt must be > 0"),
        ({"dt": 5.0}, "must be shorter than the trajectory"),
        ({"n_basis": 1}, "n_basis must be >= 2"),
        ({"samples_per_period": 30}, "samples_per_period must be >= 100"),
        ({"width": -3.0}, "width must be > 0"),
    ],
)
def test_policy_constructor_validation(kwargs: dict, message: str) -> None:
    args = {"n_waypoints": 5, "n_periods": 2, "period_s": 1.0, "dt": 0.01, **kwargs}
    with pytest.raises(ValueError, match=message):
        RhythmicPolicy(**args)


def test_policy_passes_dmp_settings_through() -> None:
    policy = RhythmicPolicy(5, 2, 1.0, 0.01, n_basis=30, alpha_z=20.0, alpha_g=3.0, width=50.0)
    dmp = policy.fit(WAYPOINTS).dmp
    assert (dmp.n_basis, dmp.alpha_z, dmp.beta_z, dmp.alpha_g, dmp.width) == (30, 20.0, 5.0, 3.0, 50.0)
    assert dmp.tau == pytest.approx(1.0 / (2.0 * math.pi))


def test_policy_acceleration_is_continuous_at_period_boundaries() -> None:
    """Across a goal change the acceleration step shrinks with dt (continuous), unlike a jump."""

    def boundary_step(dt: float) -> float:
        skill = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=PERIOD_S, dt=dt).fit(WAYPOINTS)
        ddy = skill.rollout().ddy
        j = round(PERIOD_S / dt)  # the goal target changes at t = 1 s (sample j)
        return float(np.abs(np.diff(ddy[j - 1 : j + 2], axis=0)).max())

    coarse, fine = boundary_step(0.002), boundary_step(0.001)
    assert 0.35 < fine / coarse < 0.65, (coarse, fine)  # O(dt): only the jerk changes
    # An unfiltered goal step of the same size would change the acceleration at once by
    # alpha_z * beta_z * |shift| / tau^2 (about 120 m/s^2 here), whatever dt.
    tau = PERIOD_S / (2 * math.pi)
    jump = 25.0 * 25.0 / 4 * np.abs(SHIFT).max() / tau**2
    assert coarse < 0.01 * jump


# ------------------------------------------------------------------ executable by construction
def _fast_waypoints() -> np.ndarray:
    """A wide period (0.4 m strokes in 1 s): far above 0.5 m/s as it is."""
    return np.array([[-0.2, 0.0, 0.1], [0.0, 0.1, 0.1], [0.2, 0.0, 0.1], [0.0, -0.1, 0.1], [-0.2, 0.05, 0.1]])


def test_feasible_motion_respects_the_speed_bound_and_the_box(tmp_path):
    from viptl.policy.rhythmic import MotionLimits

    limits = MotionLimits(0.5, np.array([-0.15, -0.3, 0.0]), np.array([0.3, 0.3, 0.3]))
    free = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01).fit(_fast_waypoints())
    skill = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits, speed_margin=0.9,
                           workspace="scale").fit(_fast_waypoints())
    y_free, y = free.trajectory().positions, skill.trajectory().positions
    speed = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.01  # noqa: E731
    assert speed(y_free).max() > 1.0 and 0 < skill.scale < 1
    assert speed(y).max() <= 0.9 * 0.5 * 1.001
    assert np.all(y >= limits.low - 1e-9) and np.all(y <= limits.high + 1e-9)
    # The plan is the free motion shrunk about its initial centre: oscillation and drift alike.
    centre = free.dmp.goal
    np.testing.assert_allclose(y, centre + skill.scale * (y_free - centre), atol=1e-9)
    # The largest such factor: the speed bound or the box is active.
    speed_active = np.isclose(speed(y).max(), 0.45, rtol=0.02)
    box_active = np.isclose(y.min(axis=0), limits.low, atol=1e-6).any() or np.isclose(y.max(axis=0), limits.high, atol=1e-6).any()
    assert speed_active or box_active
    # The factor travels with the saved skill.
    loaded = RhythmicSkill.load(skill.save(tmp_path / "skill"))
    assert loaded.scale == skill.scale
    np.testing.assert_allclose(loaded.trajectory().positions, y)


def test_the_workspace_is_respected_by_projection_without_shrinking_the_motion(tmp_path):
    from viptl.policy.rhythmic import MotionLimits

    # A slow motion (no speed limit binds) that pokes out of the box along x only.
    limits = MotionLimits(0.5, np.array([-0.015, -0.3, 0.0]), np.array([0.3, 0.3, 0.3]))
    slow = 0.1 * _fast_waypoints() + np.array([0.0, 0.0, 0.05])
    free = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01).fit(slow).trajectory().positions
    assert free[:, 0].min() < limits.low[0] - 0.002  # it does leave the box
    clip = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits).fit(slow)
    scale = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits, workspace="scale").fit(slow)
    # Projection: the motion keeps its size (scale 1) and is the free motion clipped to the box.
    assert clip.scale == 1.0 and scale.scale < 1.0
    y = clip.trajectory().positions
    np.testing.assert_allclose(y, np.clip(free, limits.low, limits.high), atol=1e-12)
    assert np.all(y >= limits.low - 1e-12) and np.all(y <= limits.high + 1e-12)
    # Clipping does not raise a speed, and the rollout's velocity is 0 along the face it reaches.
    speed = lambda p: np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.01  # noqa: E731
    assert speed(y).max() <= speed(free).max() + 1e-12
    r = clip.rollout()
    on_face = np.isclose(r.y[:, 0], limits.low[0])
    assert on_face.any() and np.all(r.dy[on_face, 0] == 0.0)
    # A fast motion is slowed to the bound as before, then projected.
    fast = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits).fit(_fast_waypoints())
    assert speed(fast.trajectory().positions).max() <= 0.45 * 1.001 and fast.scale < 1.0
    # The box travels with the saved skill.
    loaded = RhythmicSkill.load(clip.save(tmp_path / "clipped"))
    np.testing.assert_array_equal(loaded.box_low, limits.low)
    np.testing.assert_allclose(loaded.trajectory().positions, y)
    with pytest.raises(ValueError, match="policy.workspace"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, workspace="shrink")


def test_feasible_leaves_a_slow_motion_alone_and_can_be_switched_off():
    from viptl.policy.rhythmic import MotionLimits

    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0))
    slow = 0.1 * _fast_waypoints()
    assert RhythmicPolicy(n_waypoints=5, n_periods=2, period_s=1.0, dt=0.01, limits=limits).fit(slow).scale == 1.0
    off = RhythmicPolicy(n_waypoints=5, n_periods=2, period_s=1.0, dt=0.01, limits=limits, feasible=False)
    assert off.fit(_fast_waypoints()).scale == 1.0
    with pytest.raises(ValueError, match="speed_margin"):
        RhythmicPolicy(n_waypoints=5, n_periods=2, period_s=1.0, dt=0.01, speed_margin=0.0)


# ------------------------------------------------------------------------------------ onset
def test_ease_in_is_a_c2_step_from_zero_to_one():
    from viptl.policy.rhythmic import ease_in

    u = np.linspace(-0.5, 1.5, 4001)
    s, ds, dds = ease_in(u)
    assert s[0] == 0.0 and s[-1] == 1.0 and ease_in(np.array(0.5))[0] == pytest.approx(0.5)
    assert np.all(np.diff(s) >= 0)
    h = u[1] - u[0]
    np.testing.assert_allclose(np.gradient(s, h)[1:-1], ds[1:-1], atol=2e-3)
    np.testing.assert_allclose(np.gradient(ds, h)[1:-1], dds[1:-1], atol=2e-2)
    # Slope and curvature vanish at both ends, so position, velocity and acceleration stay continuous.
    for end in (0.0, 1.0):
        _, d1, d2 = ease_in(np.array([end]))
        assert d1[0] == 0.0 and d2[0] == 0.0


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
    np.testing.assert_allclose(fast.y[PER // 2 :: 2][: len(r.y[PER::4])], r0.y[PER::4][: len(fast.y[PER // 2 :: 2])], atol=1e-3)


def test_a_searched_onset_is_the_last_parameter(tmp_path: Path) -> None:
    from viptl.policy.rhythmic import MotionLimits

    searched = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, search_onset=True, onset_max=0.8, onset=0.25)
    assert searched.n_params == 16
    box = np.stack([np.full(15, -1.0), np.full(15, 1.0)])
    bounds = searched.parameter_bounds(box)
    assert bounds.shape == (2, 16) and bounds[0, -1] == 0.0 and bounds[1, -1] == 0.8
    x = searched.params_from_waypoints(WAYPOINTS)
    assert x[-1] == 0.25  # the fixed onset is where searches start
    x[-1] = 0.6
    skill = searched.skill_from_params(x)
    assert skill.onset == 0.6
    np.testing.assert_array_equal(skill.waypoints, WAYPOINTS)
    loaded = RhythmicSkill.load(skill.save(tmp_path / "eased"))
    assert loaded.onset == 0.6
    np.testing.assert_allclose(loaded.trajectory().positions, skill.trajectory().positions)
    # Without search_onset the vector is the waypoints and the fixed onset applies.
    fixed = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, onset=0.5)
    assert fixed.n_params == 15 and fixed.skill_from_params(WAYPOINTS.ravel()).onset == 0.5
    np.testing.assert_array_equal(fixed.parameter_bounds(box), box)
    # Feasibility holds for the eased motion too.
    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0))
    eased = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits, onset=1.0).fit(_fast_waypoints())
    y = eased.trajectory().positions
    assert 0 < eased.scale < 1 and (np.linalg.norm(np.diff(y, axis=0), axis=1) / 0.01).max() <= 0.45 * 1.001
    # An onset shorter than a sample (0.003 periods = 3 ms at dt = 10 ms) jumps from the centre to the
    # cycle between two samples, where the analytic velocity is 0: the sampled positions are bounded too
    # (a searched onset found this: a stirring skill planned such a jump and was tracked to 38 mm).
    for waypoints in (WAYPOINTS, _fast_waypoints()):
        abrupt = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits, onset=0.003).fit(waypoints)
        y = abrupt.trajectory().positions
        assert (np.linalg.norm(np.diff(y, axis=0), axis=1) / 0.01).max() <= 0.45 * 1.001
        # ... by lengthening the ease-in, not by shrinking the whole skill for it: the skill keeps at
        # least 0.8 (1 / ONSET_SPEED_ALLOWANCE) of the scale it has without an onset (a demo-read onset
        # of 1.5e-4 periods once shrank a wiping skill to 4 % of its size).
        steady = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits).fit(waypoints)
        assert steady.scale / 1.25 * (1 - 1e-6) <= abrupt.scale <= steady.scale * (1 + 1e-9)
        # The shortest such ease (within 1.1 %): 5 % shorter, it too would be lengthened.
        assert abrupt.onset > 0.003
        shorter = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits, onset=0.95 * abrupt.onset)
        assert shorter.fit(waypoints).onset > 0.95 * abrupt.onset
    # An onset long enough for the bound is kept as it is.
    assert RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=limits, onset=0.5).fit(WAYPOINTS).onset == 0.5
    for kwargs, message in (({"onset": -0.1}, "policy.onset"), ({"onset_max": 0.0}, "policy.onset_max")):
        with pytest.raises(ValueError, match=message):
            RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, **kwargs)
    with pytest.raises(ValueError, match="onset must be"):
        RhythmicSkill(dmp=skill.dmp, waypoints=WAYPOINTS, shift=SHIFT, period_s=1.0, n_periods=3, dt=0.01, onset=-1.0)


def test_a_spin_up_starts_the_pace_from_rest_and_falls_onto_the_waypoints_cycle(policy: RhythmicPolicy) -> None:
    plain = policy.fit(WAYPOINTS).rollout()
    spun = policy.fit(WAYPOINTS, spin_up=0.5).rollout()
    assert spun.y.shape == plain.y.shape  # the duration is kept
    # It starts at rest a quarter period (spin_up / 2) ahead of v_1 along the cycle ...
    ahead = np.array([np.interp(PER // 4, np.arange(len(plain.y)), plain.y[:, k]) for k in range(3)])
    np.testing.assert_allclose(spun.y[0], shift_phase(WAYPOINTS, 0.25)[0], atol=2e-3)  # (the DMP fit, not an interpolation)
    assert np.linalg.norm(spun.y[0] - ahead) < 0.15 * np.linalg.norm(plain.y[0] - ahead)  # (the plain DMP's start-up aside)
    assert np.linalg.norm(spun.dy[0]) == 0.0 and np.linalg.norm(spun.ddy[0]) < 1e-9
    # ... and once its first-period transient is gone, is the waypoints' own motion: exactly for a
    # closed loop, and within a fraction of the drift when the goal steps by it (at the moved
    # motion's period boundaries, a quarter period off the waypoints').
    np.testing.assert_allclose(spun.y[2 * PER :], plain.y[2 * PER :], atol=0.2 * np.linalg.norm(SHIFT))
    loop = np.concatenate([WAYPOINTS[:-1], WAYPOINTS[:1]])
    np.testing.assert_allclose(policy.fit(loop, spin_up=0.5).rollout().y[2 * PER :], policy.fit(loop).rollout().y[2 * PER :], atol=1e-3)
    # Before R, its phase time follows w = R (5/2 u^4 - 3 u^5 + u^6): at u = 1/2, R * 5/64, on the
    # DMP of the moved waypoints.
    moved = RhythmicPolicy(n_waypoints=5, n_periods=N_PERIODS, period_s=PERIOD_S, dt=DT).fit(shift_phase(WAYPOINTS, 0.25)).rollout()
    expected = np.array([np.interp(0.5 * 5 / 64 * PER, np.arange(len(moved.y)), moved.y[:, k]) for k in range(3)])
    np.testing.assert_allclose(spun.y[PER // 4], expected, atol=1e-6)
    np.testing.assert_allclose(spun.y[PER // 2 :], moved.y[PER // 4 : -PER // 4], atol=1e-9)  # R / 2 behind, exactly
    # The warp never raises a speed; velocities and accelerations are those of the positions.
    assert np.linalg.norm(spun.dy, axis=1).max() <= np.linalg.norm(moved.dy, axis=1).max() * (1 + 1e-9)
    np.testing.assert_allclose(np.diff(spun.y, axis=0) / DT, 0.5 * (spun.dy[1:] + spun.dy[:-1]), atol=2e-3)
    np.testing.assert_allclose(np.diff(spun.dy, axis=0) / DT, 0.5 * (spun.ddy[1:] + spun.ddy[:-1]), atol=0.05 * np.abs(spun.ddy).max())
    # Zero is the plain motion, exactly.
    np.testing.assert_array_equal(policy.fit(WAYPOINTS, spin_up=0.0).rollout().y, plain.y)


def test_a_searched_spin_up_follows_a_searched_onset_and_is_saved(tmp_path: Path) -> None:
    both = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, search_onset=True, onset=0.25,
                          search_spin_up=True, spin_up=0.1, spin_up_max=0.7)
    assert both.extra_names == ("onset", "spin_up") and both.n_params == 17
    bounds = both.parameter_bounds(np.stack([np.full(15, -1.0), np.full(15, 1.0)]))
    np.testing.assert_array_equal(bounds[:, 15:], [[0.0, 0.0], [1.0, 0.7]])
    x = both.params_from_waypoints(WAYPOINTS)
    np.testing.assert_array_equal(x[15:], [0.25, 0.1])  # searches start at the fixed values
    x[15:] = [0.4, 0.6]
    skill = both.skill_from_params(x)
    assert (skill.onset, skill.spin_up) == (0.4, 0.6)
    loaded = RhythmicSkill.load(skill.save(tmp_path / "spun"))
    assert loaded.spin_up == 0.6
    np.testing.assert_allclose(loaded.trajectory().positions, skill.trajectory().positions)
    only = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, search_spin_up=True)
    assert only.extra_names == ("spin_up",) and only.skill_from_params(np.append(WAYPOINTS.ravel(), 0.3)).spin_up == 0.3
    fixed = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, spin_up=0.3)
    assert fixed.n_params == 15 and fixed.skill_from_params(WAYPOINTS.ravel()).spin_up == 0.3
    with pytest.raises(ValueError, match="spin_up must be a number of periods >= 0"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, spin_up=-0.1)
    with pytest.raises(ValueError, match="spin_up_max must be a number of periods > 0"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, spin_up_max=0.0)


def test_shift_phase_moves_the_waypoints_along_their_motion():
    """A drifting ellipse sampled at L phases, shifted by delta, is the ellipse sampled at phases + delta
    (to the periodic spline's interpolation error); 0 and 1 are exact."""
    from viptl.policy.rhythmic import shift_phase

    drift = np.array([0.06, -0.01, 0.01])

    def motion(phase):
        return np.stack([0.1 * np.cos(2 * np.pi * phase), 0.05 * np.sin(2 * np.pi * phase), 0 * phase], 1) + phase[:, None] * drift

    fractions = np.arange(7) / 6
    waypoints = motion(fractions)
    np.testing.assert_allclose(shift_phase(waypoints, 0.0), waypoints, atol=1e-12)
    np.testing.assert_allclose(shift_phase(waypoints, 1.0), waypoints + drift, atol=1e-12)
    for delta in (0.05, -0.3, 1.25):
        np.testing.assert_allclose(shift_phase(waypoints, delta), motion(fractions + delta), atol=1e-3)  # 7 knots: < 1 mm
    with pytest.raises(ValueError, match="delta"):
        shift_phase(waypoints, float("nan"))
    with pytest.raises(ValueError, match="waypoints"):
        shift_phase(waypoints[:2], 0.1)


def test_fit_waypoints_recovers_the_motion_it_is_sampled_from():
    """Observations of a waypoint motion (shift_phase's: loop + drift) at scattered phases over later
    periods give back its waypoints at phase 0 exactly; with noise the fit averages it (error well under
    the noise per observation) and reports it as the RMS residual; a dense drifting ellipse is fitted as
    closely as its waypoints can represent it."""
    from viptl.policy.rhythmic import fit_waypoints, shift_phase

    rng = np.random.default_rng(3)
    waypoints = np.array([[0.0, 0.0, 0.4], [0.1, 0.05, 0.42], [0.05, 0.12, 0.41], [-0.06, 0.08, 0.4], [0.03, 0.01, 0.4]])
    phases = rng.uniform(1.0, 4.0, 60)  # periods 2-4 only: the fit carries the drift back to period 1
    observed = np.stack([shift_phase(waypoints, p)[0] for p in phases])
    fitted, rmse = fit_waypoints(observed, phases, 5)
    np.testing.assert_allclose(fitted, waypoints, atol=1e-9)
    assert rmse < 1e-9
    noisy, rmse = fit_waypoints(observed + rng.normal(0.0, 0.003, observed.shape), phases, 5)
    assert np.abs(noisy - waypoints).mean() < 0.002 and np.abs(noisy - waypoints).max() < 0.005  # 3 mm per observation
    assert 0.0035 < rmse < 0.0065  # sqrt(3) x 3 mm, less the L dof fitted
    drift = np.array([0.04, 0.0, 0.0])
    dense = np.linspace(0.0, 3.0, 300, endpoint=False)
    ellipse = np.stack([0.1 * np.cos(2 * np.pi * dense), 0.05 * np.sin(2 * np.pi * dense), 0.4 + 0 * dense], 1) + dense[:, None] * drift
    fitted, rmse = fit_waypoints(ellipse, dense, 7)
    np.testing.assert_allclose(fitted[-1] - fitted[0], drift, atol=1e-3)
    assert rmse < 1e-3  # 6 knots a period of a 10 cm ellipse: under a millimetre
    # Observed as the policy executes it with an onset (the loop grown from its centre by the ease-in):
    # read with that onset, the same waypoints come back from the first frame on.
    skill_phases = np.linspace(0.0, 3.0, 240, endpoint=False)
    policy = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=1.0 / 80, onset=0.8)
    executed = policy.fit(waypoints).trajectory().positions[: len(skill_phases)]
    eased, _ = fit_waypoints(executed, skill_phases, 5, onset=0.8)
    plain, _ = fit_waypoints(executed, skill_phases, 5)
    assert np.abs(eased - waypoints).max() < 0.2 * np.abs(plain - waypoints).max()
    with pytest.raises(ValueError, match="onset"):
        fit_waypoints(observed, phases, 5, onset=-1.0)
    with pytest.raises(ValueError, match="spread over the whole period"):
        fit_waypoints(observed[:30], np.mod(phases[:30], 0.3), 5)  # a third of the loop seen
    with pytest.raises(ValueError, match="phases"):
        fit_waypoints(observed, phases[:-1], 5)
    with pytest.raises(ValueError, match="finite"):
        fit_waypoints(np.full_like(observed, np.nan), phases, 5)


def test_an_approach_starts_the_reference_at_the_robots_start_and_blends_onto_the_motion(tmp_path: Path) -> None:
    from viptl.policy.rhythmic import MotionLimits, ease_in

    start = np.array([0.47, -0.03, 0.19])
    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0), start=start)
    # A 2 s period: the motion is slow enough for the bound as it is (scale 1), the approach too.
    plain = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=2.0, dt=DT, limits=limits).fit(WAYPOINTS)
    blended = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=2.0, dt=DT, limits=limits, approach=0.5).fit(WAYPOINTS)
    assert blended.approach == 0.5 and blended.scale == plain.scale == 1.0  # slow enough as asked: kept, the motion not shrunk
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
    np.testing.assert_allclose(np.diff(b.dy, axis=0) / DT, 0.5 * (b.ddy[1:] + b.ddy[:-1]), atol=0.05 * np.abs(b.ddy).max())
    # Replayed twice as fast, the approach takes half the time and still starts at the start.
    fast = blended.rollout(speed=2.0)
    np.testing.assert_allclose(fast.y[0], start, atol=1e-12)
    np.testing.assert_allclose(fast.y[PER // 2 :], plain.rollout(speed=2.0).y[PER // 2 :], atol=1e-12)
    loaded = RhythmicSkill.load(blended.save(tmp_path / "approach"))
    assert loaded.approach == 0.5
    np.testing.assert_allclose(loaded.start, start)
    np.testing.assert_array_equal(loaded.trajectory().positions, blended.trajectory().positions)


def test_an_approach_too_fast_for_the_bound_is_lengthened_not_the_motion_shrunk() -> None:
    from viptl.policy.rhythmic import MotionLimits

    far = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0), start=np.array([0.6, -0.4, 0.1]))
    plain = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=far).fit(_fast_waypoints())
    blended = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=far, approach=0.05).fit(_fast_waypoints())
    y = blended.trajectory().positions
    # 0.8 m in 50 ms would be 30 m/s: the blend is lengthened until the samples move at most 0.5 m/s ...
    assert blended.approach > 0.05 and (np.linalg.norm(np.diff(y, axis=0), axis=1) / 0.01).max() <= 0.5 * (1 + 1e-6)
    assert blended.scale == plain.scale and 0 < plain.scale < 1  # ... the motion keeps its size
    # ... to the shortest that fits (within 1.1 %): 5 % shorter it is too fast.
    shorter = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, dt=0.01, limits=far, approach=0.95 * blended.approach)
    assert shorter.fit(_fast_waypoints()).approach > 0.95 * blended.approach


def test_an_approach_needs_the_start_and_zero_is_the_paper_execution() -> None:
    from viptl.policy.rhythmic import MotionLimits

    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0))
    with pytest.raises(ValueError, match="robot's start position"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, limits=limits, approach=0.25).fit(WAYPOINTS)
    with pytest.raises(ValueError, match="robot's start position"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, approach=0.25).fit(WAYPOINTS)
    with pytest.raises(ValueError, match="policy.approach must be a number of periods >= 0"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, approach=-0.1)
    with pytest.raises(ValueError, match="MotionLimits.start must be a finite"):
        MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0), start=np.array([0.0, np.nan, 0.0]))
    skill = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, limits=limits).fit(WAYPOINTS)
    with pytest.raises(ValueError, match="needs the start position"):
        RhythmicSkill(dmp=skill.dmp, waypoints=WAYPOINTS, shift=SHIFT, period_s=1.0, n_periods=3, dt=0.01, approach=0.2)
    with_start = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0), start=np.zeros(3))
    off = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, limits=with_start).fit(WAYPOINTS)
    np.testing.assert_array_equal(off.trajectory().positions, skill.trajectory().positions)  # approach 0: the start is not used
