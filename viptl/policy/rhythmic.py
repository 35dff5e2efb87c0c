"""Waypoint-parameterised periodic end-effector policy built on a rhythmic DMP.

A candidate skill is given by L waypoints ``v_1 .. v_L`` (metres) describing one period of the
motion; its flat parameter vector is their 3 L coordinates. :meth:`RhythmicPolicy.fit` closes
them into a drift-free loop (:func:`~viptl.policy.waypoints.periodic_curve`), fits a
:class:`~viptl.policy.rdmp.RhythmicDMP` to it and returns the :class:`~viptl.policy.skill.RhythmicSkill`
that rolls it out for ``n_periods`` periods, the goal stepping by the drift ``v_L - v_1`` per
period. The skill may grow from rest (``onset``) and start where the robot stands (``approach``);
with ``limits`` it is executable by construction: slowed to the speed bound and projected onto the
workspace box (:mod:`viptl.policy.limits`).

Typical use with an optimiser that proposes flat parameter vectors::

    policy = RhythmicPolicy(n_waypoints=6, n_periods=4, period_s=1.5, dt=0.002)
    skill = policy.skill_from_params(x)           # x: (3 L,) metres
    trajectory = skill.trajectory()               # viptl.core.types.Trajectory, (T, 3) metres
    faster = skill.trajectory(speed=1.5)          # 1.5x the frequency, 1/1.5 the duration
"""

from __future__ import annotations

import numpy as np

from viptl.core.checks import integer, positive
from viptl.core.types import Trajectory
from viptl.policy.limits import MotionLimits, feasible_scale, lengthen_approach, lengthen_onset, peak_speed
from viptl.policy.rdmp import RhythmicDMP, tau_for_period
from viptl.policy.skill import RhythmicSkill
from viptl.policy.waypoints import periodic_curve

__all__ = ["RhythmicPolicy"]


class RhythmicPolicy:
    """Maps L waypoints (one period) to a multi-period end-effector skill.

    Args:
        n_waypoints: number L of waypoints per period (>= 3), first and last included.
        n_periods: number of periods of the generated trajectory (>= 1).
        period_s: period in seconds (> 0).
        dt: output sampling interval in seconds (> 0).
        n_basis: number of DMP basis functions.
        alpha_z: DMP spring-damper gain (1/rad); ``beta_z = alpha_z / 4``.
        alpha_g: DMP goal-filter rate (1/rad). 0.3183 is 1/pi to 4 digits, the value every figure
            was measured with: a time constant of half a period, so the filtered per-period goal
            staircase tracks the waypoints' linear drift.
        samples_per_period: samples of the closed spline the DMP is fitted on (>= 2 * n_basis).
        width: von Mises concentration of the DMP bases; ``None`` uses
            :func:`~viptl.policy.rdmp.default_width`.
        limits: the speed bound, box and start position the reference must respect (the run
            passes the backend's ``max_speed``, the task's workspace and home); None fits the
            waypoints' motion as it is.
        feasible: with ``limits``, shrink every fitted motion about its initial centre until its
            peak speed is within ``speed_margin * limits.max_speed`` and project its positions onto
            the box (:mod:`viptl.policy.limits`); False executes the motion as the waypoints give
            it, and the backend then clips speed and position.
        speed_margin: fraction (0, 1] of ``limits.max_speed`` the plan may use, so finite
            differences of the sampled reference stay below the bound too.
        onset: periods (>= 0) over which the oscillation grows from rest at its centre
            (:mod:`viptl.policy.skill`); 0 starts on the limit cycle. With ``limits``, an onset
            whose ease-in would be the skill's fastest part is lengthened
            (:func:`~viptl.policy.limits.lengthen_onset`).
        onset_from_demo: the run replaces ``onset`` by the demonstrator's onset read from the demo's
            keypoint tracks (:func:`viptl.policy.onset.estimate_onset`; the run folder's
            ``onset.json``), or keeps ``onset`` when the demo has too few cycles to tell.
        approach: periods (>= 0) over which the reference blends from the robot's start position
            (``limits.start``, which it then needs) onto the rDMP's motion (:mod:`viptl.policy.skill`);
            0 starts on the rDMP's first position, the backend moving the robot there before t = 0.
            None: the task's ``task.approach``, which the run passes; 0 when built without a task.
            A blend too fast for the speed bound is lengthened
            (:func:`~viptl.policy.limits.lengthen_approach`).
        approach_from_demo: with ``approach`` None, the run keeps the task's approach only when the
            demo's first frame shows the scene as the robot starts it, and uses 0 when the
            demonstrator started mid-cycle (:func:`viptl.policy.demo_start.read_demo_start`; the
            run folder's ``demo_start.json``). False: the task's approach whatever the demo shows.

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
        alpha_g: float = 0.3183,
        samples_per_period: int = 200,
        width: float | None = None,
        limits: MotionLimits | None = None,
        feasible: bool = True,
        speed_margin: float = 0.9,
        onset: float = 0.0,
        onset_from_demo: bool = True,
        approach: float | None = None,
        approach_from_demo: bool = True,
    ) -> None:
        self.n_waypoints = integer("n_waypoints", n_waypoints)
        if self.n_waypoints < 3:
            raise ValueError(f"n_waypoints must be >= 3 to define a periodic curve, got {self.n_waypoints}")
        self.n_periods = integer("n_periods", n_periods, 1)
        self.period_s = positive("period_s", period_s)
        self.dt = positive("dt", dt)
        if self.dt >= self.n_periods * self.period_s:
            raise ValueError(
                f"dt = {self.dt:g} s must be shorter than the trajectory ({self.n_periods} x {self.period_s:g} s)"
            )
        self.n_basis = integer("n_basis", n_basis)
        self.alpha_z = positive("alpha_z", alpha_z)
        self.alpha_g = positive("alpha_g", alpha_g)
        self.samples_per_period = integer("samples_per_period", samples_per_period)
        # Build a DMP once so invalid n_basis / width are reported here, not on the first fit.
        self.width = RhythmicDMP(n_basis=self.n_basis, width=width, alpha_z=self.alpha_z, alpha_g=self.alpha_g).width
        if not 0.0 < speed_margin <= 1.0:
            raise ValueError(
                f"policy.speed_margin must lie in (0, 1] (a fraction of the speed bound), got {speed_margin}"
            )
        self.feasible = bool(feasible)
        self.speed_margin = float(speed_margin)
        self.limits = limits
        if not (np.isfinite(onset) and onset >= 0.0):
            raise ValueError(f"policy.onset must be a number of periods >= 0, got {onset}")
        approach = 0.0 if approach is None else approach
        if not (np.isfinite(approach) and approach >= 0.0):
            raise ValueError(f"policy.approach must be a number of periods >= 0, got {approach}")
        self.onset = float(onset)
        self.onset_from_demo = bool(onset_from_demo)
        self.approach = float(approach)
        self.approach_from_demo = bool(approach_from_demo)
        if self.samples_per_period < max(2 * self.n_basis, 8):
            raise ValueError(
                f"samples_per_period must be >= {max(2 * self.n_basis, 8)} (2 * n_basis), got {self.samples_per_period}"
            )

    @property
    def n_params(self) -> int:
        """Length of the flat parameter vector: the 3 L waypoint coordinates."""
        return 3 * self.n_waypoints

    def waypoints_from_params(self, x: np.ndarray) -> np.ndarray:
        """Reshape a flat parameter vector into waypoints.

        Args:
            x: (3 L,) parameters ``[v_1x, v_1y, v_1z, v_2x, ...]`` in metres.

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
        return x.reshape(self.n_waypoints, 3).copy()

    def params_from_waypoints(self, waypoints: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`waypoints_from_params`: (L, 3) metres -> (3 L,) metres."""
        return self._check_waypoints(waypoints).ravel().copy()

    def skill_from_params(self, x: np.ndarray) -> RhythmicSkill:
        """Shorthand for ``fit(waypoints_from_params(x))``: the skill a (3 L,) parameter vector describes."""
        return self.fit(self.waypoints_from_params(x))

    def fit(self, waypoints: np.ndarray, onset: float | None = None) -> RhythmicSkill:
        """Fit a skill to one period of waypoints.

        Args:
            waypoints: (L, 3) waypoints ``v_1 .. v_L`` in metres, L = ``n_waypoints``.
            onset: periods over which the oscillation grows from rest; None: the policy's ``onset``.
                With ``limits``, an onset whose ease-in would be the skill's fastest part beyond the
                speed bound is lengthened to the shortest the bound allows (the skill's ``onset``).

        Returns:
            The fitted :class:`~viptl.policy.skill.RhythmicSkill`.

        Raises:
            ValueError: if the shape is not (n_waypoints, 3), a value is not finite, or the policy
                has an approach but no start position.
        """
        waypoints = self._check_waypoints(waypoints)
        if self.approach > 0.0 and (self.limits is None or self.limits.start is None):
            raise ValueError(
                f"policy.approach={self.approach:g} blends the reference from the robot's start position, which "
                "this policy was not given: pass limits=MotionLimits(..., start=task.home), or set policy.approach=0"
            )
        curve, shift = periodic_curve(waypoints, self.samples_per_period)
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
            start=None if self.limits is None else self.limits.start,
        )  # without its approach: the scale is the motion's, and the approach is then fitted to the bound
        if self.limits is None or not self.feasible:
            skill.approach = self.approach
            return skill
        full = skill.rollout()
        bound = self.speed_margin * self.limits.max_speed
        peak = peak_speed(full, skill.dt, skill.onset > 0.0)
        if skill.onset > 0.0:
            peak = lengthen_onset(skill, peak, bound)
        skill.scale = feasible_scale(peak, bound)
        skill.box_low, skill.box_high = self.limits.low.copy(), self.limits.high.copy()
        lengthen_approach(skill, self.approach, self.limits.max_speed)
        return skill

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
            f"onset={self.onset:g}, approach={self.approach:g})"
        )
