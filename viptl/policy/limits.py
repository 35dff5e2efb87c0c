"""What an executed reference must respect, and how a skill is made to respect it.

Executable by construction: given the backend's speed bound and the workspace box
(:class:`MotionLimits`), :meth:`~viptl.policy.rhythmic.RhythmicPolicy.fit` shrinks the motion about
its initial centre by the largest factor ``scale`` in (0, 1] that keeps the reference's peak speed
below ``speed_margin * max_speed`` (:func:`feasible_scale`), and projects every position onto the
box. The rDMP is linear in its forcing amplitude and its goal shift, so scaling both by ``scale``
scales the excursion ``y(t) - goal`` and the velocities exactly (one rollout gives the factor in
closed form); the projection is 1-Lipschitz per coordinate, so it cannot raise a speed. The plan is
then the motion: a velocity-bounded controller follows it without clipping.

Two parts of a skill that are not its cycle are lengthened instead of shrinking the whole motion
for them: an onset whose ease-in is faster than the cycle itself (:func:`lengthen_onset`), and an
approach too fast for the bound (:func:`lengthen_approach`).
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from viptl.policy.rdmp import RDMPRollout

if TYPE_CHECKING:
    from viptl.policy.skill import RhythmicSkill

__all__ = [
    "ONSET_SPEED_ALLOWANCE",
    "MotionLimits",
    "feasible_scale",
    "lengthen_approach",
    "lengthen_onset",
    "peak_speed",
]

ONSET_SPEED_ALLOWANCE = 1.25
"""How much an onset's ease-in may raise a skill's peak speed before :func:`lengthen_onset` lengthens it:
the bound then scales the skill by at most 1 / 1.25 = 0.8 for its ease."""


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


def peak_speed(rollout: RDMPRollout, dt: float, sampled: bool) -> float:
    """Peak speed of a rollout, m/s: of its analytic velocity, and with ``sampled`` also of its positions'
    finite differences over ``dt`` (an ease-in shorter than a few samples is a jump between two samples
    that the velocity at the samples does not show)."""
    peak = float(np.linalg.norm(rollout.dy, axis=1).max())
    if sampled:
        peak = max(peak, float((np.linalg.norm(np.diff(rollout.y, axis=0), axis=1) / dt).max(initial=0.0)))
    return peak


def feasible_scale(peak: float, bound: float) -> float:
    """The factor in (0, 1] that brings a motion's peak speed ``peak`` (m/s) down to ``bound`` (m/s); 1 if it is
    within it already (or still)."""
    return min(1.0, bound / peak) if peak > 0 else 1.0


def _lengthened(value: float, peak: float, peak_at: Callable[[float], float], allowed: float) -> tuple[float, float]:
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


def lengthen_onset(skill: RhythmicSkill, peak: float, bound: float) -> float:
    """Lengthen ``skill.onset`` (in place) until its ease-in no longer raises the peak speed; return the peak (m/s).

    A short ease-in grows the oscillation faster than the cycle itself moves (its rate peaks at
    15/8 of the excursion per ease duration): an onset of 1e-4 periods is a jump from the centre
    to the cycle. Left as it is, the speed bound would shrink the *whole* skill to make that jump
    feasible. Instead the onset is lengthened (:func:`_lengthened`) to the shortest whose eased
    motion's peak speed is no more than :data:`ONSET_SPEED_ALLOWANCE` times the larger of the
    steady motion's and ``bound``, so the bound scales the skill mostly for the speed of its cycle.

    Args:
        skill: the fitted skill, its ``scale`` still 1 and without its approach.
        peak: its peak speed with its onset (:func:`peak_speed`, sampled), m/s.
        bound: the speed the plan may use, m/s.
    """
    if peak <= bound:
        return peak
    steady = copy.copy(skill)
    steady.onset = 0.0
    # An ease that raises the peak by up to a quarter is left as it is; lengthening it that far would
    # reshape the motion's first periods.
    allowed = ONSET_SPEED_ALLOWANCE * max(peak_speed(steady.rollout(), skill.dt, False), bound)

    def peak_at(onset: float) -> float:
        skill.onset = onset
        return peak_speed(skill.rollout(), skill.dt, True)

    skill.onset, peak = _lengthened(skill.onset, peak, peak_at, allowed * (1.0 + 1e-6))
    return peak


def lengthen_approach(skill: RhythmicSkill, approach: float, max_speed: float) -> None:
    """Give ``skill`` the approach ``approach`` (periods), lengthened (in place) until the blended
    reference's peak speed (of its samples' differences too) is within ``max_speed`` (m/s).

    The blend moves at ``S'(t / A) / A`` times the distance from the start to the motion (S' peaks
    at 15/8) plus ``S`` times the motion's own speed, which the scale keeps within the bound; so a
    long enough blend always fits, and the blend never shrinks the motion. A blend too fast is
    lengthened to the shortest that fits, within 1.1 % (:func:`_lengthened`).
    """
    skill.approach = approach
    if approach == 0.0:
        return

    def peak_at(duration: float) -> float:
        skill.approach = duration
        return peak_speed(skill.rollout(), skill.dt, True)

    skill.approach, _ = _lengthened(approach, peak_at(approach), peak_at, max_speed * (1.0 + 1e-9))
