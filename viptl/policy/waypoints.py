"""Waypoint geometry: one period of L waypoints as a drift-free periodic loop plus a drift.

L waypoints ``v_1 .. v_L`` (metres) describe one period of a motion, from its start ``v_1`` to its
end ``v_L``; ``shift = v_L - v_1`` is the displacement per period (for example wiping along a
table). The drift is removed linearly and a periodic cubic spline (C2 across the wrap) closes the
loop; the motion at phase ``p`` (periods) is ``loop(p mod 1) + p * shift``.

:func:`periodic_curve` samples the loop (what the rDMP is fitted to), :func:`shift_phase` moves the
waypoints along their motion, :func:`fit_waypoints` solves for the waypoints whose motion fits
observed positions at known phases, and :func:`ease_in` is the quintic C2 step that grows a motion
from rest (the policy's onset and approach).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.interpolate import CubicSpline

from viptl.core.checks import integer

__all__ = ["ease_in", "fit_waypoints", "periodic_curve", "shift_phase"]


def periodic_curve(waypoints: np.ndarray, n_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Close one period of waypoints into a smooth loop.

    With ``shift = v_L - v_1``, the drift is removed linearly, ``w_i = v_i - (i-1)/(L-1) * shift``
    (so ``w_L = w_1``), and a periodic cubic spline (C2 across the wrap) through ``w_i`` at
    phases ``2 pi (i-1)/(L-1)`` is sampled at phases ``2 pi k / n_samples``, k = 0..n_samples-1.

    Args:
        waypoints: (L, 3) waypoints ``v_1 .. v_L`` in metres, L >= 3.
        n_samples: number of samples over the period (>= 1); the sample at phase 2 pi is not
            repeated.

    Returns:
        ``(curve, shift)``: curve (n_samples, 3) in metres, starting at ``v_1``; shift (3,)
        in metres per period.

    Raises:
        ValueError: if ``waypoints`` is not (L, 3) with L >= 3, or is not finite, or if
            ``n_samples`` is not a positive integer.
    """
    n_samples = integer("n_samples", n_samples, 1)
    spline, shift = _drift_free_loop(waypoints)
    phase = 2.0 * math.pi * np.arange(n_samples) / n_samples
    return spline(phase), shift


def _drift_free_loop(waypoints: np.ndarray) -> tuple[CubicSpline, np.ndarray]:
    """The periodic cubic spline (of the phase, radians) through the drift-free waypoints (L, 3), and the drift (3,) m.

    Raises:
        ValueError: if ``waypoints`` is not (L, 3) with L >= 3, or is not finite.
    """
    waypoints = np.asarray(waypoints, dtype=float)
    if waypoints.ndim != 2 or waypoints.shape[1] != 3:
        raise ValueError(f"waypoints must be an (L, 3) array of positions, got shape {waypoints.shape}")
    if len(waypoints) < 3:
        raise ValueError(
            f"a periodic curve needs at least 3 waypoints (start, one intermediate, end), got {len(waypoints)}"
        )
    if not np.all(np.isfinite(waypoints)):
        raise ValueError("waypoints contain NaN or infinite values")
    shift = waypoints[-1] - waypoints[0]
    fraction = np.arange(len(waypoints)) / (len(waypoints) - 1)
    closed = waypoints - fraction[:, None] * shift[None, :]
    closed[-1] = closed[0]  # exact closure; the subtraction above may differ by round-off
    return CubicSpline(2.0 * math.pi * fraction, closed, axis=0, bc_type="periodic"), shift


def shift_phase(waypoints: np.ndarray, delta: float) -> np.ndarray:
    """The waypoints of the same motion ``delta`` periods later along its cycle: (L, 3) metres.

    The motion is :func:`periodic_curve`'s (the drift-free loop through the waypoints plus the drift
    ``shift = v_L - v_1`` per period); waypoint i of the result is that motion at phase
    ``(i - 1) / (L - 1) + delta``: the periodic spline at the shifted phase plus the drift travelled by
    then. ``delta = 0`` returns the waypoints, ``delta = 1`` the waypoints one period on (``+ shift``);
    a positive ``delta`` executes the motion ahead of the original by ``delta`` periods.

    Args:
        waypoints: (L, 3) waypoints ``v_1 .. v_L`` in metres, L >= 3.
        delta: the phase shift in periods (any real).
    """
    if not np.isfinite(delta):
        raise ValueError(f"delta must be a finite number of periods, got {delta}")
    spline, shift = _drift_free_loop(waypoints)
    shifted = np.arange(len(waypoints)) / (len(waypoints) - 1) + float(delta)
    return spline(2.0 * math.pi * np.mod(shifted, 1.0)) + shifted[:, None] * shift[None, :]


def fit_waypoints(
    positions: np.ndarray, phases: np.ndarray, n_waypoints: int, onset: float = 0.0
) -> tuple[np.ndarray, float]:
    """The waypoints whose motion best fits positions observed at known phases, least squares.

    The motion is :func:`shift_phase`'s: the periodic cubic spline through the drift-free waypoints
    plus the drift ``shift = v_L - v_1`` per period, at phase ``p`` (periods; 0 is ``v_1``'s, 2.5 is
    half-way through the third period) ``loop(p mod 1) + p * shift``. Periodic cubic-spline
    interpolation is linear in the values it interpolates, so the position is linear in the L - 1
    loop values and the drift, and the L unknowns of each coordinate solve one linear least-squares
    problem over the N observations. Fitting many cycles averages their noise, and the drift
    carries the fit back (or on) to the period that starts at phase 0 even when no observation lies
    in it.

    With ``onset`` > 0 the observations are read as a skill executes such a motion
    (:mod:`viptl.policy.skill`): the oscillation about the centre grown by the ease-in over the first
    ``onset`` periods, ``c + p * shift + S(p / onset) * (loop(p mod 1) - c)`` with ``c`` the loop's
    mean (for phases p >= 0), still linear in the unknowns; so a demo that starts from rest can be
    fitted from its first frame.

    Args:
        positions: (N, 3) observed positions, metres.
        phases: (N,) their phases, periods (any reals; at least one between each two consecutive
            waypoints' phases, mod 1, and N >= L, so that the fit is determined).
        n_waypoints: L >= 3.
        onset: the ease-in's duration, periods (>= 0; 0: none).

    Returns:
        ``(waypoints, rmse)``: (L, 3) waypoints ``v_1 .. v_L`` in metres (``v_L - v_1`` the fitted
        drift per period), and the root-mean-square distance (m) of the observations from the fitted
        motion.

    Raises:
        ValueError: on shapes that disagree, non-finite values, L < 3, or phases that do not
            determine the fit (too few, or bunched in part of the period).
    """
    n_waypoints = integer("n_waypoints", n_waypoints, 3)
    positions = np.asarray(positions, dtype=float)
    phases = np.asarray(phases, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 3 or phases.shape != (len(positions),):
        raise ValueError(
            f"positions must be (N, 3) metres and phases (N,) periods, got {positions.shape} and {phases.shape}"
        )
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(phases))):
        raise ValueError("positions and phases must be finite")
    if not (math.isfinite(onset) and onset >= 0.0):
        raise ValueError(f"onset must be a duration in periods >= 0, got {onset!r}")
    knots = 2.0 * math.pi * np.arange(n_waypoints) / (n_waypoints - 1)
    # Loop value k at knot k; the last knot closes the loop.
    unit = np.vstack([np.eye(n_waypoints - 1), np.eye(n_waypoints - 1)[:1]])
    spline = CubicSpline(knots, unit, axis=0, bc_type="periodic")
    basis = spline(2.0 * math.pi * np.mod(phases, 1.0))  # (N, L - 1): the loop at each phase, per loop value
    if onset > 0.0:
        grown = ease_in(phases / onset)[0][:, None]
        mean = spline(2.0 * math.pi * np.arange(512) / 512).mean(axis=0)  # the loop's centre, linear in its values
        basis = grown * basis + (1.0 - grown) * mean[None, :]
    design = np.column_stack([basis, phases])
    seen = np.unique(np.minimum((np.mod(phases, 1.0) * (n_waypoints - 1)).astype(int), n_waypoints - 2))
    if len(seen) < n_waypoints - 1 or np.linalg.matrix_rank(design) < n_waypoints:
        raise ValueError(
            f"{len(phases)} observations at these phases do not determine {n_waypoints} waypoints: give at least "
            f"{n_waypoints} observations spread over the whole period (one at least between each two waypoints' phases)"
        )
    solution, *_ = np.linalg.lstsq(design, positions, rcond=None)
    loop, drift = solution[:-1], solution[-1]
    fraction = np.arange(n_waypoints) / (n_waypoints - 1)
    waypoints = np.vstack([loop, loop[:1]]) + fraction[:, None] * drift[None, :]
    rmse = float(np.sqrt(np.mean(np.sum((design @ solution - positions) ** 2, axis=1))))
    return waypoints, rmse


def ease_in(u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The quintic ease-in ``S(u) = 10 u^3 - 15 u^4 + 6 u^5`` on u clipped to [0, 1], with dS/du and d2S/du2."""
    u = np.clip(np.asarray(u, dtype=float), 0.0, 1.0)
    inside = (u > 0.0) & (u < 1.0)
    value = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    slope = np.where(inside, 30.0 * u**2 * (1.0 - u) ** 2, 0.0)
    curvature = np.where(inside, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u), 0.0)
    return value, slope, curvature
