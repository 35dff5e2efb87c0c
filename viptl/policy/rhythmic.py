"""Waypoint-parameterised periodic end-effector policy built on a rhythmic DMP.

A candidate skill is given by L waypoints ``v_1 .. v_L`` (metres) describing one period of the
motion, from its start ``v_1`` to its end ``v_L``. The motion may drift: ``shift = v_L - v_1``
is the displacement per period (for example wiping along a table). :func:`periodic_curve`
removes that drift linearly, closes the loop with a periodic cubic spline and samples it; a
:class:`~viptl.policy.rdmp.RhythmicDMP` is fitted to the closed curve and rolled out for several
periods. The first period oscillates about the closed curve's centre; the goal then steps by
``shift`` at each of the following period boundaries (``n_periods - 1`` steps in all), through
the DMP's first-order goal filter, so positions and accelerations stay continuous.

Onset (``onset``, in periods; 0 by default, the paper's policy): a person starting a rhythmic
motion from rest often grows it over the first period (a stirring spoon spirals out from the
centre). With ``onset > 0`` the oscillation about the moving centre is multiplied by the quintic
ease-in ``S(u) = 10 u^3 - 15 u^4 + 6 u^5``, ``u = t / (onset * period)`` clipped to [0, 1]
(C2: positions, velocities and accelerations stay continuous), so the motion starts at rest at
its centre and reaches the limit cycle after ``onset`` periods. With ``search_onset`` the onset
is the last entry of the parameter vector, searched in ``[0, onset_max]`` like the waypoints.

Spin-up (``spin_up``, in periods; 0 by default): a person may also start the rhythm itself from
rest, its *pace* growing rather than its size (a hand winding a rope sets off slowly along its
circle). With ``spin_up > 0`` the skill's time is warped: the motion is at phase time ``w(t)``
with ``dw/dt = S(t / R)``, ``R = spin_up * period``, so it starts at rest and moves at the full
pace after ``R``, ``R / 2`` behind a motion started at full pace (``w(t) = R (5/2 u^4 - 3 u^5 +
u^6)``, ``u = t / R``, up to R, then ``t - R / 2``; positions, velocities and accelerations stay
continuous). The DMP is fitted to the waypoints moved ``spin_up / 2`` periods ahead along their
motion (:func:`shift_phase`), so the spin-up changes only how the motion starts, not the cycle
the waypoints describe: it starts at rest ``spin_up / 2`` periods ahead of ``v_1`` along that
cycle and is the waypoints' own motion from ``R`` on (up to the DMP's first-period transient),
so a search can move the spin-up without moving the cycle. The warp never raises a speed
(``dw/dt <= 1``). With ``search_spin_up`` the spin-up is a search parameter in
``[0, spin_up_max]``, after the onset when both are searched. The hidden exemplary motion is
never read for it.

Approach (``approach``, in periods; 0 by default, the paper's execution, and in the configs the
task's ``task.approach``, a quarter period on the rope): where the skill starts. The robot
stands at its start position (the task's home, :attr:`MotionLimits.start`) when a skill begins;
with ``approach = 0`` the backend first moves it from there to the rDMP's first position,
before t = 0 and unrecorded, and that move drags whatever the end effector holds (measured on
the rope: the oracle search's kept skill starts 11.6 cm from home, and its first keypoints read
0.37 from the demo's, whose hand sets off from home, against 0.05 for the exemplary motion).
With ``approach > 0`` the reference starts at rest at the start position itself and blends onto
the rDMP's motion over ``approach`` periods: ``start + S(t / A) (y(t) - start)``, ``A =
approach * period`` (C2, the quintic ease-in ``S`` below), so the move is part of the
execution, seen by the objective and scored like the rest. The duration is unchanged; a blend
too fast for the speed bound is lengthened (:meth:`RhythmicPolicy.fit`).

Executable by construction: given the backend's speed bound and the workspace box
(:class:`MotionLimits`), :meth:`RhythmicPolicy.fit` shrinks the motion about its initial
centre by the largest factor ``scale`` in (0, 1] that keeps the reference's peak speed below
``speed_margin * max_speed``, and (``workspace="clip"``, default) projects every position onto
the box. The rDMP is linear in its forcing amplitude and its goal shift, so scaling both by
``scale`` scales the excursion ``y(t) - goal`` and the velocities exactly (one rollout gives the
factor in closed form); the projection is 1-Lipschitz per coordinate, so it cannot raise a
speed. The plan is then the motion: a velocity-bounded controller follows it without clipping.
An onset too short for the bound (an ease-in faster than the cycle itself) is lengthened to the
shortest the bound allows rather than shrinking the whole motion for it.
``workspace="scale"`` instead makes the box part of the one shrinking factor (the earlier rule:
a motion that pokes out of the box anywhere shrinks as a whole).

Typical use with an optimiser that proposes flat parameter vectors::

    policy = RhythmicPolicy(n_waypoints=6, n_periods=4, period_s=1.5, dt=0.002)
    skill = policy.fit(policy.waypoints_from_params(x))
    trajectory = skill.trajectory()               # viptl.core.types.Trajectory, (T, 3) metres
    faster = skill.trajectory(speed=1.5)          # 1.5x the frequency, 1/1.5 the duration
"""

from __future__ import annotations

import copy
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.interpolate import CubicSpline

from viptl.core.checks import integer, positive
from viptl.policy.rdmp import RDMPRollout, RhythmicDMP, tau_for_period
from viptl.core.types import Trajectory

__all__ = ["MotionLimits", "RhythmicPolicy", "RhythmicSkill", "ease_in", "feasible_scale", "fit_waypoints", "periodic_curve", "shift_phase"]

_SKILL_FORMAT_VERSION = 1
_DMP_PREFIX = "dmp__"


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
    """The periodic cubic spline (of the phase in radians) through the drift-free waypoints (L, 3), and the drift (3,) m.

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


def fit_waypoints(positions: np.ndarray, phases: np.ndarray, n_waypoints: int, onset: float = 0.0) -> tuple[np.ndarray, float]:
    """The waypoints whose motion best fits positions observed at known phases, least squares.

    The motion is :func:`shift_phase`'s: the periodic cubic spline through the drift-free waypoints
    plus the drift ``shift = v_L - v_1`` per period, at phase ``p`` (periods; 0 is ``v_1``'s, 2.5 is
    half-way through the third period) ``loop(p mod 1) + p * shift``. Periodic cubic-spline
    interpolation is linear in the values it interpolates, so the position is linear in the L - 1
    loop values and the drift, and the L unknowns of each coordinate solve one linear least-squares
    problem over the N observations. Fitting many cycles averages their noise, and the drift
    carries the fit back (or on) to the period that starts at phase 0 even when no observation lies
    in it.

    With ``onset`` > 0 the observations are read as the policy executes such a motion (see the
    module doc): the oscillation about the centre grown by the ease-in over the first ``onset``
    periods, ``c + p * shift + S(p / onset) * (loop(p mod 1) - c)`` with ``c`` the loop's mean
    (for phases p >= 0), still linear in the unknowns; so a demo that starts from rest can be fitted
    from its first frame.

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
        raise ValueError(f"positions must be (N, 3) metres and phases (N,) periods, got {positions.shape} and {phases.shape}")
    if not (np.all(np.isfinite(positions)) and np.all(np.isfinite(phases))):
        raise ValueError("positions and phases must be finite")
    if not (math.isfinite(onset) and onset >= 0.0):
        raise ValueError(f"onset must be a duration in periods >= 0, got {onset!r}")
    knots = 2.0 * math.pi * np.arange(n_waypoints) / (n_waypoints - 1)
    unit = np.vstack([np.eye(n_waypoints - 1), np.eye(n_waypoints - 1)[:1]])  # loop value k at knot k; the last knot closes the loop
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


@dataclass(frozen=True)
class MotionLimits:
    """What an executed reference must respect.

    Attributes:
        max_speed: the largest end-effector speed the plan may ask for, m/s.
        low, high: (3,) corners of the box every position must stay in, metres.
        start: (3,) where the end effector stands when a skill begins (the task's home), metres, or
            None (unknown: a policy with ``approach > 0`` then cannot be fitted).
    """

    max_speed: float
    low: np.ndarray
    high: np.ndarray
    start: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not self.max_speed > 0:
            raise ValueError(f"MotionLimits.max_speed must be > 0 m/s, got {self.max_speed}.")
        low, high = np.asarray(self.low, dtype=float), np.asarray(self.high, dtype=float)
        if low.shape != (3,) or high.shape != (3,) or not np.all(low < high):
            raise ValueError(f"MotionLimits needs a box with low < high on 3 axes, got {low} and {high}.")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        if self.start is not None:
            start = np.asarray(self.start, dtype=float)
            if start.shape != (3,) or not np.all(np.isfinite(start)):
                raise ValueError(f"MotionLimits.start must be a finite (3,) position in metres, got {self.start}.")
            object.__setattr__(self, "start", start)


ONSET_SPEED_ALLOWANCE = 1.25
"""How much an onset's ease-in may raise a skill's peak speed before :meth:`RhythmicPolicy.fit` lengthens it."""


def _peak_speed(rollout: RDMPRollout, dt: float, sampled: bool) -> float:
    """Peak speed of a rollout, m/s: of its analytic velocity, and with ``sampled`` also of its positions'
    finite differences over ``dt`` (an ease-in shorter than a few samples is a jump between two samples
    that the velocity at the samples does not show)."""
    peak = float(np.linalg.norm(rollout.dy, axis=1).max())
    if sampled:
        peak = max(peak, float((np.linalg.norm(np.diff(rollout.y, axis=0), axis=1) / dt).max(initial=0.0)))
    return peak


def _lengthened(value: float, peak: float, peak_at, allowed: float) -> tuple[float, float]:
    """The shortest duration from ``value`` on whose peak speed fits: ``(duration, its peak)``.

    ``value`` (whose peak speed is ``peak``, m/s) doubles until ``peak_at(duration) <= allowed``,
    then is bisected geometrically, six times, between the last duration too short and the first
    that fits: within a factor 2 ** (1 / 64) (1.1 %) of the shortest. A ``value`` that fits is
    returned as it is.
    """
    short = value
    for _ in range(60):  # grow until it fits ...
        if peak <= allowed:
            break
        short, value = value, 2.0 * value
        peak = peak_at(value)
    for _ in range(6 if value > short else 0):  # ... then bisect
        middle = np.sqrt(short * value)
        middle_peak = peak_at(middle)
        if middle_peak <= allowed:
            value, peak = middle, middle_peak
        else:
            short = middle
    return value, peak


def feasible_scale(centre: np.ndarray, excursion: np.ndarray, velocity: np.ndarray, limits: MotionLimits) -> float:
    """The largest k in [0, 1] such that ``centre + k * excursion`` stays in the box and ``k * velocity`` under the speed bound.

    Args:
        centre: (3,) the point the motion is scaled about, metres (inside the box, else 0 is returned).
        excursion: (T, 3) positions minus ``centre``, metres.
        velocity: (T, 3) velocities, m/s.
        limits: the bounds.
    """
    centre = np.asarray(centre, dtype=float)
    if not np.all((centre >= limits.low) & (centre <= limits.high)):
        return 0.0
    k = 1.0
    peak = float(np.linalg.norm(velocity, axis=1).max())
    if peak > limits.max_speed:
        k = limits.max_speed / peak
    with np.errstate(divide="ignore"):
        up = np.where(excursion > 0, (limits.high - centre) / excursion, np.inf)
        down = np.where(excursion < 0, (limits.low - centre) / excursion, np.inf)
    return float(max(0.0, min(k, up.min(), down.min())))


@dataclass(eq=False)
class RhythmicSkill:
    """A periodic skill fitted from waypoints.

    Attributes:
        dmp: the fitted 3-D :class:`RhythmicDMP` (fitted at ``tau = period_s / (2 pi)``).
        waypoints: (L, 3) waypoints in metres it was fitted from.
        shift: (3,) goal displacement per period in metres (``v_L - v_1``).
        period_s: nominal period in seconds.
        n_periods: nominal number of periods of :meth:`trajectory`.
        dt: output sampling interval in seconds.
        scale: the factor in (0, 1] the motion about its initial centre (oscillation and drift)
            was shrunk by to respect the backend's limits; 1 when the waypoints' motion was
            feasible as it is (see :class:`RhythmicPolicy`).
        onset: periods (>= 0) over which the oscillation grows from rest (module doc); 0 starts
            on the limit cycle.
        spin_up: periods (>= 0) over which the pace grows from rest (module doc); 0 starts at
            full pace. With a spin-up the DMP was fitted to ``waypoints`` moved ``spin_up / 2``
            periods ahead along their motion.
        approach: periods (>= 0) over which the reference blends from ``start`` onto the rDMP's
            motion (module doc); 0 starts on the rDMP's first position.
        start: (3,) metres, where the reference starts when ``approach > 0`` (the robot's start
            position), else None.
        box_low, box_high: (3,) corners of the box the positions are projected onto (metres),
            or None (no projection; see ``RhythmicPolicy(workspace="clip")``).
    """

    dmp: RhythmicDMP
    waypoints: np.ndarray
    shift: np.ndarray
    period_s: float
    n_periods: int
    dt: float
    scale: float = 1.0
    onset: float = 0.0
    spin_up: float = 0.0
    approach: float = 0.0
    start: np.ndarray | None = None
    box_low: np.ndarray | None = None
    box_high: np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.dmp, RhythmicDMP) or not self.dmp.is_fitted:
            raise ValueError("dmp must be a fitted RhythmicDMP")
        if self.dmp.n_dims != 3:
            raise ValueError(f"dmp must be 3-dimensional, got D = {self.dmp.n_dims}")
        self.waypoints = np.array(self.waypoints, dtype=float)
        shape_ok = self.waypoints.ndim == 2 and self.waypoints.shape[1] == 3
        if not shape_ok or not np.all(np.isfinite(self.waypoints)):
            raise ValueError(f"waypoints must be a finite (L, 3) array, got shape {self.waypoints.shape}")
        self.shift = np.array(self.shift, dtype=float)
        if self.shift.shape != (3,) or not np.all(np.isfinite(self.shift)):
            raise ValueError(f"shift must be a finite (3,) array, got shape {self.shift.shape}")
        self.period_s = positive("period_s", self.period_s)
        self.n_periods = integer("n_periods", self.n_periods, 1)
        self.dt = positive("dt", self.dt)
        self.scale = float(self.scale)
        if not 0.0 <= self.scale <= 1.0:
            raise ValueError(f"scale must lie in [0, 1], got {self.scale}")
        self.onset = float(self.onset)
        if not (np.isfinite(self.onset) and self.onset >= 0.0):
            raise ValueError(f"onset must be a finite number of periods >= 0, got {self.onset}")
        self.spin_up = float(self.spin_up)
        if not (np.isfinite(self.spin_up) and self.spin_up >= 0.0):
            raise ValueError(f"spin_up must be a finite number of periods >= 0, got {self.spin_up}")
        self.approach = float(self.approach)
        if not (np.isfinite(self.approach) and self.approach >= 0.0):
            raise ValueError(f"approach must be a finite number of periods >= 0, got {self.approach}")
        if self.start is not None:
            self.start = np.array(self.start, dtype=float).reshape(-1)
            if self.start.shape != (3,) or not np.all(np.isfinite(self.start)):
                raise ValueError(f"start must be a finite (3,) position in metres, got {self.start}")
        if self.approach > 0.0 and self.start is None:
            raise ValueError("a skill with approach > 0 needs the start position it approaches from (start, (3,) metres)")
        if (self.box_low is None) != (self.box_high is None):
            raise ValueError("box_low and box_high must be given together")
        if self.box_low is not None:
            self.box_low = np.asarray(self.box_low, dtype=float).reshape(3)
            self.box_high = np.asarray(self.box_high, dtype=float).reshape(3)
            if not np.all(self.box_low < self.box_high):
                raise ValueError(f"the box needs low < high, got {self.box_low} and {self.box_high}")

    def rollout(
        self,
        n_periods: int | None = None,
        period_s: float | None = None,
        amplitude: float = 1.0,
        speed: float = 1.0,
    ) -> RDMPRollout:
        """Roll out the skill with positions, velocities, accelerations and the moving goal.

        Args:
            n_periods: number of periods (default: the skill's ``n_periods``).
            period_s: base period in seconds (default: the skill's ``period_s``).
            amplitude: scale (>= 0) of the oscillation about the (moving) centre; the drift per
                period is not scaled. Both come on top of the skill's feasibility ``scale``.
            speed: frequency multiplier (> 0); the executed period is ``period_s / speed``. No
                refitting is involved: the DMP's time constant is scaled.

        Returns:
            The :class:`RDMPRollout`, sampled every ``dt`` seconds, positions in metres.

        Raises:
            ValueError: on invalid arguments.
        """
        n_periods = self.n_periods if n_periods is None else integer("n_periods", n_periods, 1)
        base = self.period_s if period_s is None else positive("period_s", period_s)
        speed = positive("speed", speed)
        tau = tau_for_period(base / speed)
        return self._project(self._approached(self._spun(self._eased(n_periods, base, speed, tau, amplitude), base, speed), base, speed))

    def _project(self, result: RDMPRollout) -> RDMPRollout:
        """Positions projected onto the box (when the skill has one); velocity and acceleration 0 where clipped."""
        if self.box_low is None:
            return result
        outside = (result.y < self.box_low) | (result.y > self.box_high)
        if not outside.any():
            return result
        return RDMPRollout(
            t=result.t, y=np.clip(result.y, self.box_low, self.box_high), dy=np.where(outside, 0.0, result.dy),
            ddy=np.where(outside, 0.0, result.ddy), goal=result.goal,
        )

    def _eased(self, n_periods: int, base: float, speed: float, tau: float, amplitude: float) -> RDMPRollout:
        """The rDMP's rollout with the onset's ease-in applied (module doc), before any projection."""
        full = self.dmp.rollout(
            n_periods, self.dt, tau=tau, amplitude=amplitude * self.scale, goal_shift=self.scale * self.shift,
            first_shift_period=0,
        )
        if self.onset == 0.0:
            return full
        # The centre's own motion (no forcing), and the oscillation about it grown by the ease-in.
        centre = self.dmp.rollout(n_periods, self.dt, tau=tau, amplitude=0.0, goal_shift=self.scale * self.shift, first_shift_period=0)
        duration = self.onset * base / speed
        a, da, dda = ease_in(full.t / duration)
        da, dda = da / duration, dda / duration**2
        e, de, dde = full.y - centre.y, full.dy - centre.dy, full.ddy - centre.ddy
        return RDMPRollout(
            t=full.t,
            y=centre.y + a[:, None] * e,
            dy=centre.dy + a[:, None] * de + da[:, None] * e,
            ddy=centre.ddy + a[:, None] * dde + 2.0 * da[:, None] * de + dda[:, None] * e,
            goal=full.goal,
        )

    def _spun(self, result: RDMPRollout, base: float, speed: float) -> RDMPRollout:
        """``result`` time-warped by the spin-up (module doc): y(w(t)), y'(w) w', y''(w) w'^2 + y'(w) w''."""
        if self.spin_up == 0.0:
            return result
        duration = self.spin_up * base / speed  # R, seconds
        u = np.clip(result.t / duration, 0.0, 1.0)
        w = np.where(result.t < duration, duration * u**4 * (2.5 - 3.0 * u + u**2), result.t - duration / 2.0)
        rate, slope, _ = ease_in(u)
        rate = np.where(result.t < duration, rate, 1.0)
        accel = slope / duration

        def at(values: np.ndarray) -> np.ndarray:
            return np.stack([np.interp(w, result.t, values[:, k]) for k in range(values.shape[1])], axis=1)

        dy = at(result.dy)
        return RDMPRollout(
            t=result.t, y=at(result.y), dy=dy * rate[:, None],
            ddy=at(result.ddy) * (rate**2)[:, None] + dy * accel[:, None], goal=at(result.goal),
        )

    def _approached(self, result: RDMPRollout, base: float, speed: float) -> RDMPRollout:
        """``result`` blended from rest at ``start`` onto its motion over the approach (module doc):
        ``start + S(t / A) (y - start)``, so y(0) = start, y'(0) = 0, and the motion is ``result``'s from A on."""
        if self.approach == 0.0:
            return result
        duration = self.approach * base / speed  # A, seconds
        grown, slope, curvature = ease_in(result.t / duration)
        grown, slope, curvature = grown[:, None], (slope / duration)[:, None], (curvature / duration**2)[:, None]
        away = result.y - self.start
        return RDMPRollout(
            t=result.t,
            y=self.start + grown * away,
            dy=grown * result.dy + slope * away,
            ddy=grown * result.ddy + 2.0 * slope * result.dy + curvature * away,
            goal=result.goal,
        )

    def trajectory(
        self,
        n_periods: int | None = None,
        period_s: float | None = None,
        amplitude: float = 1.0,
        speed: float = 1.0,
    ) -> Trajectory:
        """End-effector reference of the skill.

        The goal target steps by ``shift`` at the start of every period, t = 0 included, and the
        first-order goal filter (rate ``alpha_g`` = 1/pi per radian by default, a time constant
        of half a period) turns that staircase into a smooth drift whose steady-state lag is half
        a step: the centre advances about ``shift`` during each period, as the waypoints
        ``v_1 .. v_L = v_1 + shift`` of one period describe, ``n_periods * shift`` in total.

        Args:
            n_periods: number of periods (default: the skill's ``n_periods``).
            period_s: base period in seconds (default: the skill's ``period_s``).
            amplitude: scale (>= 0) of the oscillation about the moving centre.
            speed: frequency multiplier (> 0); duration scales as ``1 / speed``.

        Returns:
            A :class:`~viptl.core.types.Trajectory` with positions (T, 3) in metres every ``dt``
            seconds, ``T = round(n_periods * period_s / speed / dt) + 1``.
        """
        result = self.rollout(n_periods=n_periods, period_s=period_s, amplitude=amplitude, speed=speed)
        return Trajectory(positions=result.y, dt=self.dt)

    def save(self, path: str | Path) -> Path:
        """Write the skill to a ``.npz`` file (plain numeric arrays, no pickling).

        Args:
            path: destination; ``.npz`` is appended when the name has another suffix or none.

        Returns:
            The path actually written.
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays: dict[str, np.ndarray] = {
            "format_version": np.array(_SKILL_FORMAT_VERSION),
            "waypoints": self.waypoints,
            "shift": self.shift,
            "period_s": np.array(self.period_s),
            "n_periods": np.array(self.n_periods),
            "dt": np.array(self.dt),
            "scale": np.array(self.scale),
            "onset": np.array(self.onset),
            "spin_up": np.array(self.spin_up),
            "approach": np.array(self.approach),
        }
        if self.start is not None:
            arrays["start"] = self.start
        if self.box_low is not None:
            arrays["box_low"], arrays["box_high"] = self.box_low, self.box_high
        for key, value in self.dmp.to_dict().items():
            arrays[_DMP_PREFIX + key] = np.asarray(value)
        tmp = path.with_name(f".{path.name}.tmp")  # renamed into place: a kill never leaves half a file
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RhythmicSkill:
        """Read a skill written by :meth:`save`.

        Args:
            path: file written by :meth:`save` (the ``.npz`` suffix may be omitted).

        Returns:
            The skill; its trajectories are identical to the saved one's.

        Raises:
            ValueError: if the file is not a saved skill or has an unknown format version.
            FileNotFoundError: if neither ``path`` nor ``path + '.npz'`` exists.
        """
        path = Path(path)
        if not path.exists() and path.suffix != ".npz":
            candidate = path.with_name(path.name + ".npz")
            if candidate.exists():
                path = candidate
        with np.load(path, allow_pickle=False) as data:
            contents: dict[str, Any] = {key: data[key] for key in data.files}
        required = ("format_version", "waypoints", "shift", "period_s", "n_periods", "dt")
        missing = [key for key in required if key not in contents]
        if missing:
            raise ValueError(f"{path} is not a saved RhythmicSkill (missing {missing})")
        version = integer("format_version", contents["format_version"])
        if version != _SKILL_FORMAT_VERSION:
            raise ValueError(
                f"{path} has skill format version {version}; this code reads {_SKILL_FORMAT_VERSION}"
            )
        dmp_params = {
            key[len(_DMP_PREFIX) :]: value for key, value in contents.items() if key.startswith(_DMP_PREFIX)
        }
        return cls(
            dmp=RhythmicDMP.from_dict(dmp_params),
            waypoints=contents["waypoints"],
            shift=contents["shift"],
            period_s=float(contents["period_s"]),
            n_periods=integer("n_periods", contents["n_periods"]),
            dt=float(contents["dt"]),
            scale=float(contents["scale"]) if "scale" in contents else 1.0,
            onset=float(contents["onset"]) if "onset" in contents else 0.0,
            spin_up=float(contents["spin_up"]) if "spin_up" in contents else 0.0,
            approach=float(contents["approach"]) if "approach" in contents else 0.0,
            start=contents.get("start"),
            box_low=contents.get("box_low"),
            box_high=contents.get("box_high"),
        )


class RhythmicPolicy:
    """Maps L waypoints (one period) to a multi-period end-effector trajectory.

    Args:
        n_waypoints: number L of waypoints per period (>= 3), first and last included.
        n_periods: number of periods of the generated trajectory (>= 1).
        period_s: period in seconds (> 0).
        dt: output sampling interval in seconds (> 0).
        n_basis: number of DMP basis functions.
        alpha_z: DMP spring-damper gain (1/rad); ``beta_z = alpha_z / 4``.
        alpha_g: DMP goal-filter rate (1/rad). The default 1/pi (time constant: half a period)
            makes the filtered per-period goal staircase track the waypoints' linear drift.
        samples_per_period: samples of the closed spline the DMP is fitted on
            (>= 2 * n_basis).
        width: von Mises concentration of the DMP bases; ``None`` uses
            :func:`~viptl.policy.rdmp.default_width`.
        limits: the speed bound and box the reference must respect (the experiment passes the
            backend's ``max_speed`` and the task's workspace); None fits the waypoints' motion
            as it is.
        feasible: with ``limits``, shrink every fitted motion until it respects them (see the
            module docstring); False executes the motion as the waypoints give it, and the
            backend then clips speed and position (the paper's setting, and what the GP then
            models is the clipping).
        speed_margin: fraction (0, 1] of ``limits.max_speed`` the plan may use, so finite
            differences of the sampled reference stay below the bound too.
        workspace: how ``limits``' box is respected: "clip" (default) projects every position onto
            it (per coordinate, a 1-Lipschitz map, so the speed bound still holds and the plan is
            still the motion; the velocity drops to 0 along a face it reaches), "scale" shrinks
            the whole motion about its centre until it fits (one factor with the speed bound's;
            on random waypoints the box then binds always and shrinks the motion to a median 0.35
            of its size, flattening the search space).
        onset: periods (>= 0) over which the oscillation grows from rest (module doc); 0 (the
            paper's policy) starts on the limit cycle. With ``search_onset``: the value every imagined
            candidate starts the search with.
        search_onset: make the onset a search parameter: the last entry of the parameter
            vector (:attr:`n_params` = 3 L + 1), bounded by ``[0, onset_max]``.
        onset_max: the largest searched onset, periods (> 0); with ``onset_from_demo`` also the
            largest onset the demo can give.
        onset_from_demo: the experiment replaces ``onset`` by the demonstrator's onset read from
            the demo's keypoint tracks (:func:`viptl.policy.onset.estimate_onset`; the run folder's
            ``onset.json``), or keeps ``onset`` when the demo has too few cycles to tell. A skill
            lengthens an onset too short for the speed bound (:meth:`fit`; ``best_policy.npz``
            holds the one executed).
        spin_up: periods (>= 0) over which the pace grows from rest (module doc); 0 (the paper's
            policy) starts at full pace. With ``search_spin_up``: the value every imagined
            candidate starts the search with.
        search_spin_up: make the spin-up a search parameter: the last entry of the parameter
            vector (after the onset when that is searched too), bounded by ``[0, spin_up_max]``.
        spin_up_max: the largest searched spin-up, periods (> 0).
        approach: periods (>= 0) over which the reference blends from the robot's start position
            (``limits.start``, which it then needs) onto the rDMP's motion (module doc); 0 (the
            paper's execution) starts on the rDMP's first position, the backend moving the robot
            there before t = 0. A blend too fast for the speed bound is lengthened (:meth:`fit`).

    Raises:
        ValueError: on invalid arguments.
    """

    def __init__(
        self,
        n_waypoints: int,
        n_periods: int,
        period_s: float,
        dt: float = 0.01,
        n_basis: int = 50,
        alpha_z: float = 25.0,
        alpha_g: float = 1.0 / np.pi,
        samples_per_period: int = 200,
        width: float | None = None,
        limits: MotionLimits | None = None,
        feasible: bool = True,
        speed_margin: float = 0.9,
        workspace: str = "clip",
        onset: float = 0.0,
        search_onset: bool = False,
        onset_max: float = 1.0,
        onset_from_demo: bool = False,
        spin_up: float = 0.0,
        search_spin_up: bool = False,
        spin_up_max: float = 1.0,
        approach: float = 0.0,
    ) -> None:
        self.n_waypoints = integer("n_waypoints", n_waypoints)
        if self.n_waypoints < 3:
            raise ValueError(f"n_waypoints must be >= 3 to define a periodic curve, got {self.n_waypoints}")
        self.n_periods = integer("n_periods", n_periods, 1)
        self.period_s = positive("period_s", period_s)
        self.dt = positive("dt", dt)
        if self.dt >= self.n_periods * self.period_s:
            raise ValueError(
                f"dt = {self.dt:g} s must be shorter than the trajectory "
                f"({self.n_periods} x {self.period_s:g} s)"
            )
        self.n_basis = integer("n_basis", n_basis)
        self.alpha_z = positive("alpha_z", alpha_z)
        self.alpha_g = positive("alpha_g", alpha_g)
        self.samples_per_period = integer("samples_per_period", samples_per_period)
        # Build a DMP once so invalid n_basis / width are reported here, not on the first fit.
        self.width = RhythmicDMP(
            n_basis=self.n_basis, width=width, alpha_z=self.alpha_z, alpha_g=self.alpha_g
        ).width
        if not 0.0 < speed_margin <= 1.0:
            raise ValueError(f"policy.speed_margin must lie in (0, 1] (a fraction of the speed bound), got {speed_margin}")
        self.feasible = bool(feasible)
        self.speed_margin = float(speed_margin)
        self.limits = limits
        if not (np.isfinite(onset) and onset >= 0.0):
            raise ValueError(f"policy.onset must be a number of periods >= 0, got {onset}")
        if not (np.isfinite(onset_max) and onset_max > 0.0):
            raise ValueError(f"policy.onset_max must be a number of periods > 0, got {onset_max}")
        if not (np.isfinite(spin_up) and spin_up >= 0.0):
            raise ValueError(f"policy.spin_up must be a number of periods >= 0, got {spin_up}")
        if not (np.isfinite(spin_up_max) and spin_up_max > 0.0):
            raise ValueError(f"policy.spin_up_max must be a number of periods > 0, got {spin_up_max}")
        if not (np.isfinite(approach) and approach >= 0.0):
            raise ValueError(f"policy.approach must be a number of periods >= 0, got {approach}")
        if workspace not in ("clip", "scale"):
            raise ValueError(f"policy.workspace must be 'clip' or 'scale', got {workspace!r}")
        self.workspace = workspace
        self.onset = float(onset)
        self.search_onset = bool(search_onset)
        self.onset_max = float(onset_max)
        self.onset_from_demo = bool(onset_from_demo)
        self.spin_up = float(spin_up)
        self.search_spin_up = bool(search_spin_up)
        self.spin_up_max = float(spin_up_max)
        self.approach = float(approach)
        if self.samples_per_period < max(2 * self.n_basis, 8):
            raise ValueError(
                f"samples_per_period must be >= {max(2 * self.n_basis, 8)} (2 * n_basis), "
                f"got {self.samples_per_period}"
            )

    @property
    def n_params(self) -> int:
        """Length of the flat parameter vector: 3 L, plus one per searched extra (:attr:`extra_names`)."""
        return 3 * self.n_waypoints + len(self.extra_names)

    @property
    def extra_names(self) -> tuple[str, ...]:
        """Names of the searched parameters after the waypoints, in order: ``onset`` with ``search_onset``, ``spin_up`` with ``search_spin_up``."""
        return ("onset",) * self.search_onset + ("spin_up",) * self.search_spin_up

    def parameter_bounds(self, waypoint_bounds: np.ndarray) -> np.ndarray:
        """The search box (2, n_params): the task's waypoint bounds (2, 3 L), metres, then ``[0, onset_max]`` and ``[0, spin_up_max]`` periods for the searched extras."""
        waypoint_bounds = np.asarray(waypoint_bounds, dtype=float)
        if waypoint_bounds.shape != (2, 3 * self.n_waypoints):
            raise ValueError(f"expected waypoint bounds of shape (2, {3 * self.n_waypoints}), got {waypoint_bounds.shape}")
        tops = {"onset": self.onset_max, "spin_up": self.spin_up_max}
        extra = np.array([[0.0, tops[name]] for name in self.extra_names]).reshape(-1, 2).T
        return np.concatenate([waypoint_bounds, extra], axis=1)

    def skill_from_params(self, x: np.ndarray) -> RhythmicSkill:
        """Fit the skill a flat parameter vector describes: its waypoints, and its searched onset and spin-up."""
        waypoints = self.waypoints_from_params(x)
        extra = dict(zip(self.extra_names, np.asarray(x, dtype=float).reshape(-1)[3 * self.n_waypoints :]))
        return self.fit(waypoints, onset=float(extra.get("onset", self.onset)), spin_up=float(extra.get("spin_up", self.spin_up)))

    def waypoints_from_params(self, x: np.ndarray) -> np.ndarray:
        """Reshape a flat parameter vector into waypoints.

        Args:
            x: (n_params,) parameters ``[v_1x, v_1y, v_1z, v_2x, ...]`` in metres (and, with
                ``search_onset``, the onset in periods last).

        Returns:
            (L, 3) waypoints in metres (a copy).

        Raises:
            ValueError: if ``x`` has the wrong size.
        """
        x = np.asarray(x, dtype=float)
        if x.ndim != 1 or x.size != self.n_params:
            raise ValueError(
                f"expected a flat vector of {self.n_params} parameters (3 x {self.n_waypoints} waypoints), "
                f"got shape {x.shape}"
            )
        return x[: 3 * self.n_waypoints].reshape(self.n_waypoints, 3).copy()

    @property
    def extra_defaults(self) -> np.ndarray:
        """(e,) default values of the parameters after the waypoints (:attr:`extra_names`; periods): the fixed ``onset`` and ``spin_up``."""
        return np.array([{"onset": self.onset, "spin_up": self.spin_up}[name] for name in self.extra_names], dtype=float)

    def params_from_waypoints(self, waypoints: np.ndarray, onset: float | None = None) -> np.ndarray:
        """Inverse of :meth:`waypoints_from_params`: (L, 3) metres -> (n_params,) (the searched extras last: ``onset``, default the fixed one, and the fixed ``spin_up``)."""
        flat = self._check_waypoints(waypoints).ravel().copy()
        values = {"onset": self.onset if onset is None else float(onset), "spin_up": self.spin_up}
        return np.concatenate([flat, np.array([values[name] for name in self.extra_names], dtype=float)])

    def fit(self, waypoints: np.ndarray, onset: float | None = None, spin_up: float | None = None) -> RhythmicSkill:
        """Fit a skill to one period of waypoints.

        Args:
            waypoints: (L, 3) waypoints ``v_1 .. v_L`` in metres, L = ``n_waypoints``.
            onset: periods over which the oscillation grows from rest; None: the policy's ``onset``.
                With ``limits``, an onset whose ease-in would be the skill's fastest part beyond the
                speed bound is lengthened to the shortest the bound allows (the skill's ``onset``).
            spin_up: periods over which the pace grows from rest; None: the policy's ``spin_up``.

        Returns:
            The fitted :class:`RhythmicSkill`.

        Raises:
            ValueError: if the shape is not (n_waypoints, 3) or a value is not finite.
        """
        waypoints = self._check_waypoints(waypoints)
        if self.approach > 0.0 and (self.limits is None or self.limits.start is None):
            raise ValueError(
                f"policy.approach={self.approach:g} blends the reference from the robot's start position, which this policy "
                "was not given: pass limits=MotionLimits(..., start=task.home), or set policy.approach=0"
            )
        spin_up = self.spin_up if spin_up is None else float(spin_up)  # validated by the skill
        # With a spin-up the motion starts spin_up / 2 periods ahead and falls back onto the waypoints' cycle.
        curve, shift = periodic_curve(shift_phase(waypoints, spin_up / 2.0) if spin_up > 0.0 else waypoints, self.samples_per_period)
        dmp = RhythmicDMP(n_basis=self.n_basis, width=self.width, alpha_z=self.alpha_z, alpha_g=self.alpha_g)
        dmp.fit(curve, tau=tau_for_period(self.period_s))
        skill = RhythmicSkill(
            dmp=dmp,
            waypoints=waypoints,
            shift=shift,
            period_s=self.period_s,
            n_periods=self.n_periods,
            dt=self.dt,
            onset=self.onset if onset is None else onset,
            spin_up=spin_up,
            start=None if self.limits is None else self.limits.start,
        )  # without its approach: the scale is the motion's, and the approach is then fitted to the bound
        if self.limits is None or not self.feasible:
            skill.approach = self.approach
            return skill
        full = skill.rollout()
        if self.workspace == "scale":
            bound = MotionLimits(self.speed_margin * self.limits.max_speed, self.limits.low, self.limits.high)
            skill.scale = feasible_scale(dmp.goal, full.y - dmp.goal, full.dy, bound)
            self._lengthen_approach(skill)
            return skill
        bound = self.speed_margin * self.limits.max_speed
        peak = _peak_speed(full, skill.dt, skill.onset > 0.0)
        if skill.onset > 0.0:
            peak = self._lengthen_onset(skill, peak, bound)
        skill.scale = min(1.0, bound / peak) if peak > 0 else 1.0
        skill.box_low, skill.box_high = self.limits.low.copy(), self.limits.high.copy()
        self._lengthen_approach(skill)
        return skill

    def _lengthen_approach(self, skill: RhythmicSkill) -> None:
        """Give ``skill`` the policy's approach, lengthened (in place) until the blended reference's peak
        speed (of its samples' differences too) is within the backend's bound ``limits.max_speed``.

        The blend moves at ``S'(t / A) / A`` times the distance from the start to the motion (S' peaks
        at 15/8) plus ``S`` times the motion's own speed, which the scale keeps within
        ``speed_margin`` of the bound; so a long enough blend always fits, and the blend never
        shrinks the motion. A blend too fast is lengthened to the shortest that fits, within 1.1 %
        (:func:`_lengthened`).
        """
        skill.approach = self.approach
        if self.approach == 0.0:
            return

        def peak_at(approach: float) -> float:
            skill.approach = approach
            return _peak_speed(skill.rollout(), skill.dt, True)

        skill.approach, _ = _lengthened(self.approach, peak_at(self.approach), peak_at, self.limits.max_speed * (1.0 + 1e-9))

    def _lengthen_onset(self, skill: RhythmicSkill, peak: float, bound: float) -> float:
        """Lengthen ``skill.onset`` (in place) until its ease-in no longer raises the peak speed; return the peak (m/s).

        A short ease-in grows the oscillation faster than the cycle itself moves (its rate peaks at
        15/8 of the excursion per ease duration): an onset of 1e-4 periods is a jump from the centre
        to the cycle. Left as it is, the speed bound would shrink the *whole* skill to make that jump
        feasible (measured: a wiping skill to 4 % of its size). Instead the onset doubles until the
        eased motion's peak speed is no more than ``ONSET_SPEED_ALLOWANCE`` (1.25) times the larger of
        the steady motion's and the bound, then
        is bisected (geometrically, six times) between the last too-short onset and that one: the
        shortest such ease-in, within 1.1 %, so the bound scales the skill mostly for the speed of its
        cycle (by at most 0.8 for the ease).
        """
        if peak <= bound:
            return peak
        steady = copy.copy(skill)
        steady.onset = 0.0
        # An ease that raises the peak by up to a quarter is left as it is (the bound then scales the
        # skill by at most 0.8 for it); lengthening it that far would reshape the motion's first periods.
        allowed = ONSET_SPEED_ALLOWANCE * max(_peak_speed(steady.rollout(), skill.dt, False), bound)

        def peak_at(onset: float) -> float:
            skill.onset = onset
            return _peak_speed(skill.rollout(), skill.dt, True)

        skill.onset, peak = _lengthened(skill.onset, peak, peak_at, allowed * (1.0 + 1e-6))
        return peak

    def trajectory(self, waypoints: np.ndarray) -> Trajectory:
        """Shorthand for ``fit(waypoints).trajectory()``.

        Args:
            waypoints: (L, 3) waypoints in metres.

        Returns:
            Positions (T, 3) in metres every ``dt`` seconds over ``n_periods`` periods.
        """
        return self.fit(waypoints).trajectory()

    def _check_waypoints(self, waypoints: np.ndarray) -> np.ndarray:
        waypoints = np.array(waypoints, dtype=float)
        if waypoints.shape != (self.n_waypoints, 3):
            raise ValueError(
                f"expected waypoints of shape ({self.n_waypoints}, 3) (n_waypoints = {self.n_waypoints}), "
                f"got shape {waypoints.shape}"
            )
        if not np.all(np.isfinite(waypoints)):
            bad = sorted({int(i) for i in np.argwhere(~np.isfinite(waypoints))[:, 0]})
            raise ValueError(f"waypoints contain NaN or infinite values (rows {bad})")
        return waypoints

    def __repr__(self) -> str:
        return (
            f"RhythmicPolicy(n_waypoints={self.n_waypoints}, n_periods={self.n_periods}, "
            f"period_s={self.period_s:g}, dt={self.dt:g}, n_basis={self.n_basis}, alpha_z={self.alpha_z:g}, "
            f"alpha_g={self.alpha_g:g}, samples_per_period={self.samples_per_period}, width={self.width:g}, "
            f"onset={'searched' if self.search_onset else self.onset}, "
            f"spin_up={'searched' if self.search_spin_up else self.spin_up}, approach={self.approach:g})"
        )
