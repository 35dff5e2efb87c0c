"""A fitted periodic skill: the rDMP's rollout with its onset, approach, feasibility scale and box.

A :class:`RhythmicSkill` is what :meth:`~viptl.policy.rhythmic.RhythmicPolicy.fit` returns: a
fitted 3-D :class:`~viptl.policy.rdmp.RhythmicDMP` rolled out for ``n_periods`` periods. The first
period oscillates about the closed curve's centre; the goal then steps by ``shift`` at each of the
following period boundaries, through the DMP's first-order goal filter, so positions and
accelerations stay continuous. On that rollout, in this order:

- Onset (``onset``, periods; 0: starts on the limit cycle). A person starting a rhythmic motion
  from rest often grows it over the first period (a stirring spoon spirals out from the centre).
  The oscillation about the moving centre is multiplied by the quintic ease-in
  ``S(u) = 10 u^3 - 15 u^4 + 6 u^5`` (:func:`~viptl.policy.waypoints.ease_in`),
  ``u = t / (onset * period)`` clipped to [0, 1] (C2), so the motion starts at rest at its centre
  and reaches the limit cycle after ``onset`` periods.
- Approach (``approach``, periods; 0: starts on the rDMP's first position, the backend moving the
  robot there before t = 0, unrecorded, dragging whatever the end effector holds). With
  ``approach > 0`` the reference starts at rest at ``start`` (the robot's start position, the
  task's home) and blends onto the motion over ``A = approach * period`` seconds:
  ``start + S(t / A) (y(t) - start)`` (C2), so the move is part of the execution, seen by the
  objective and scored like the rest. The duration is unchanged.
- Scale and box: the motion about its initial centre (oscillation and drift) is shrunk by
  ``scale`` for the speed bound, and positions are projected onto ``[box_low, box_high]``
  (:mod:`viptl.policy.limits`).

:meth:`RhythmicSkill.save` writes it to a ``.npz`` file of plain arrays (format
:data:`FORMAT_VERSION`); :meth:`RhythmicSkill.load` reads it back, with identical trajectories.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from viptl.core.checks import integer, positive
from viptl.core.types import Trajectory
from viptl.policy.rdmp import RDMPRollout, RhythmicDMP, tau_for_period
from viptl.policy.waypoints import ease_in

__all__ = ["FORMAT_VERSION", "RhythmicSkill"]

FORMAT_VERSION = 2
"""Version of the file :meth:`RhythmicSkill.save` writes; :meth:`RhythmicSkill.load` reads only this one."""

_DMP_PREFIX = "dmp__"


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
            was shrunk by to respect the backend's speed bound; 1 when the waypoints' motion was
            feasible as it is (:mod:`viptl.policy.limits`).
        onset: periods (>= 0) over which the oscillation grows from rest (module doc); 0 starts
            on the limit cycle.
        approach: periods (>= 0) over which the reference blends from ``start`` onto the rDMP's
            motion (module doc); 0 starts on the rDMP's first position.
        start: (3,) metres, where the reference starts when ``approach > 0`` (the robot's start
            position), else None.
        box_low, box_high: (3,) corners of the box the positions are projected onto (metres),
            or None (no projection).
    """

    dmp: RhythmicDMP
    waypoints: np.ndarray
    shift: np.ndarray
    period_s: float
    n_periods: int
    dt: float
    scale: float = 1.0
    onset: float = 0.0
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
        self.approach = float(self.approach)
        if not (np.isfinite(self.approach) and self.approach >= 0.0):
            raise ValueError(f"approach must be a finite number of periods >= 0, got {self.approach}")
        if self.start is not None:
            self.start = np.array(self.start, dtype=float).reshape(-1)
            if self.start.shape != (3,) or not np.all(np.isfinite(self.start)):
                raise ValueError(f"start must be a finite (3,) position in metres, got {self.start}")
        if self.approach > 0.0 and self.start is None:
            raise ValueError(
                "a skill with approach > 0 needs the start position it approaches from (start, (3,) metres)"
            )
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
        return self._project(self._approached(self._eased(n_periods, base, speed, tau, amplitude), base, speed))

    def _project(self, result: RDMPRollout) -> RDMPRollout:
        """Positions projected onto the box (when the skill has one); velocity and acceleration 0 where clipped."""
        if self.box_low is None:
            return result
        outside = (result.y < self.box_low) | (result.y > self.box_high)
        if not outside.any():
            return result
        return RDMPRollout(
            t=result.t,
            y=np.clip(result.y, self.box_low, self.box_high),
            dy=np.where(outside, 0.0, result.dy),
            ddy=np.where(outside, 0.0, result.ddy),
            goal=result.goal,
        )

    def _eased(self, n_periods: int, base: float, speed: float, tau: float, amplitude: float) -> RDMPRollout:
        """The rDMP's rollout with the onset's ease-in applied (module doc), before any projection."""
        full = self.dmp.rollout(
            n_periods,
            self.dt,
            tau=tau,
            amplitude=amplitude * self.scale,
            goal_shift=self.scale * self.shift,
            first_shift_period=0,
        )
        if self.onset == 0.0:
            return full
        # The centre's own motion (no forcing), and the oscillation about it grown by the ease-in.
        centre = self.dmp.rollout(
            n_periods, self.dt, tau=tau, amplitude=0.0, goal_shift=self.scale * self.shift, first_shift_period=0
        )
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

    def _approached(self, result: RDMPRollout, base: float, speed: float) -> RDMPRollout:
        """``result`` blended from rest at ``start`` onto its motion over the approach (module doc):
        ``start + S(t / A) (y - start)``, so y(0) = start, y'(0) = 0, and the motion is ``result``'s
        from A on."""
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
        first-order goal filter (rate ``alpha_g`` about 1/pi per radian, a time constant of half a
        period) turns that staircase into a smooth drift whose steady-state lag is half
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
            "format_version": np.array(FORMAT_VERSION),
            "waypoints": self.waypoints,
            "shift": self.shift,
            "period_s": np.array(self.period_s),
            "n_periods": np.array(self.n_periods),
            "dt": np.array(self.dt),
            "scale": np.array(self.scale),
            "onset": np.array(self.onset),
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
            ValueError: if the file is not a saved skill or has another format version than
                :data:`FORMAT_VERSION`.
            FileNotFoundError: if neither ``path`` nor ``path + '.npz'`` exists.
        """
        path = Path(path)
        if not path.exists() and path.suffix != ".npz":
            candidate = path.with_name(path.name + ".npz")
            if candidate.exists():
                path = candidate
        with np.load(path, allow_pickle=False) as data:
            contents: dict[str, Any] = {key: data[key] for key in data.files}
        required = ("format_version", "waypoints", "shift", "period_s", "n_periods", "dt", "scale", "onset", "approach")
        missing = [key for key in required if key not in contents]
        if missing:
            raise ValueError(f"{path} is not a saved RhythmicSkill (missing {missing})")
        version = integer("format_version", contents["format_version"])
        if version != FORMAT_VERSION:
            raise ValueError(
                f"{path} is a skill file of format version {version}; this viptl reads version "
                f"{FORMAT_VERSION} only: fit the skill again from its waypoints (RhythmicPolicy.fit) and save it"
            )
        dmp_params = {key[len(_DMP_PREFIX) :]: value for key, value in contents.items() if key.startswith(_DMP_PREFIX)}
        return cls(
            dmp=RhythmicDMP.from_dict(dmp_params),
            waypoints=contents["waypoints"],
            shift=contents["shift"],
            period_s=float(contents["period_s"]),
            n_periods=integer("n_periods", contents["n_periods"]),
            dt=float(contents["dt"]),
            scale=float(contents["scale"]),
            onset=float(contents["onset"]),
            approach=float(contents["approach"]),
            start=contents.get("start"),
            box_low=contents.get("box_low"),
            box_high=contents.get("box_high"),
        )
