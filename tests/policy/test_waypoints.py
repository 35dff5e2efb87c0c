"""Tests for viptl.policy.waypoints (the drift-free periodic loop through the waypoints, and its fits)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from tests.policy.helpers import SHIFT, WAYPOINTS, drift_removed
from viptl.policy.rhythmic import RhythmicPolicy
from viptl.policy.waypoints import ease_in, fit_waypoints, periodic_curve, shift_phase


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


def test_shift_phase_moves_the_waypoints_along_their_motion():
    """A drifting ellipse sampled at L phases, shifted by delta, is the ellipse sampled at phases + delta
    (to the periodic spline's interpolation error); 0 and 1 are exact."""
    drift = np.array([0.06, -0.01, 0.01])

    def motion(phase):
        ellipse = np.stack([0.1 * np.cos(2 * np.pi * phase), 0.05 * np.sin(2 * np.pi * phase), 0 * phase], 1)
        return ellipse + phase[:, None] * drift

    fractions = np.arange(7) / 6
    waypoints = motion(fractions)
    np.testing.assert_allclose(shift_phase(waypoints, 0.0), waypoints, atol=1e-12)
    np.testing.assert_allclose(shift_phase(waypoints, 1.0), waypoints + drift, atol=1e-12)
    for delta in (0.05, -0.3, 1.25):
        # 7 knots: within 1 mm.
        np.testing.assert_allclose(shift_phase(waypoints, delta), motion(fractions + delta), atol=1e-3)
    with pytest.raises(ValueError, match="delta"):
        shift_phase(waypoints, float("nan"))
    with pytest.raises(ValueError, match="waypoints"):
        shift_phase(waypoints[:2], 0.1)


def test_fit_waypoints_recovers_the_motion_it_is_sampled_from():
    """Observations of a waypoint motion (shift_phase's: loop + drift) at scattered phases over later
    periods give back its waypoints at phase 0 exactly; with noise the fit averages it (error well under
    the noise per observation) and reports it as the RMS residual; a dense drifting ellipse is fitted as
    closely as its waypoints can represent it."""
    rng = np.random.default_rng(3)
    waypoints = np.array(
        [[0.0, 0.0, 0.4], [0.1, 0.05, 0.42], [0.05, 0.12, 0.41], [-0.06, 0.08, 0.4], [0.03, 0.01, 0.4]]
    )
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
    ellipse = np.stack([0.1 * np.cos(2 * np.pi * dense), 0.05 * np.sin(2 * np.pi * dense), 0.4 + 0 * dense], 1)
    ellipse = ellipse + dense[:, None] * drift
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


def test_ease_in_is_a_c2_step_from_zero_to_one():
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
