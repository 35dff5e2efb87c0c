"""The policy's onset read from the demo: how much the demonstrator's first period grows from rest.

A person starting a rhythmic motion from rest often grows it over the first period: a stirring
spoon spirals out from the tray's centre. A skill models this with its onset
(:mod:`viptl.policy.skill`): the oscillation about the moving centre is multiplied by the
quintic ease-in ``S(min(u / onset, 1))``, u the time in periods. Over the first period such a
motion's mean excursion about its centre is ``m(onset)`` times the limit cycle's, where

    m(o) = integral_0^1 S(min(u / o, 1)) du = 1 - o / 2                            (o <= 1)
         = o * (5/2 w^4 - 3 w^5 + w^6),  w = 1 / o                                  (o > 1)

(``S`` is symmetric about its midpoint, so its mean over [0, o] is 1/2). :func:`estimate_onset`
measures the same ratio on the demo's keypoint tracks, the method's own view of the demo: the
mean L1 excursion of the keypoints about their mean over the first counted cycle, divided by the
median of the later cycles' (the steady motion's), and inverts ``m``. Keypoints that do not move
add nothing to either excursion; a first cycle that moves as much as the later ones (or more)
gives onset 0, the paper's policy. Only the demo is read (never the hidden exemplary motion).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from viptl.periodicity.base import PeriodEstimate

__all__ = ["ONSET_MAX", "OnsetEstimate", "cycle_excursions", "estimate_onset", "mean_ease", "onset_from_ratio"]

ONSET_MAX = 1.0
"""The largest onset read from a demo, periods: a first cycle that moves less than ``m(1) = 1/2`` of the
later ones' reads as this (the ease then spans the whole first period)."""


def mean_ease(onset: float) -> float:
    """m(onset): the mean of the ease-in ``S(min(u / onset, 1))`` over the first period, u in [0, 1] (module doc)."""
    onset = float(onset)
    if not (np.isfinite(onset) and onset >= 0.0):
        raise ValueError(f"onset must be a finite number of periods >= 0, got {onset}")
    if onset <= 1.0:
        return 1.0 - onset / 2.0
    w = 1.0 / onset
    return onset * (2.5 * w**4 - 3.0 * w**5 + w**6)


def onset_from_ratio(ratio: float, onset_max: float = ONSET_MAX) -> float:
    """The onset (periods) whose first-period mean excursion is ``ratio`` of the limit cycle's: m^-1, clipped to
    [0, onset_max].

    ``ratio >= 1`` gives 0; a ratio below ``m(onset_max)`` gives ``onset_max``.
    """
    if not np.isfinite(ratio) or ratio < 0.0:
        raise ValueError(f"ratio must be a finite number >= 0, got {ratio}")
    if not (np.isfinite(onset_max) and onset_max > 0.0):
        raise ValueError(f"onset_max must be a number of periods > 0, got {onset_max}")
    if ratio >= 1.0:
        return 0.0
    if ratio <= mean_ease(onset_max):
        return float(onset_max)
    if ratio >= 0.5:  # the closed form for onsets up to one period
        return min(2.0 * (1.0 - ratio), float(onset_max))
    low, high = 1.0, float(onset_max)  # m decreases monotonically: bisect
    for _ in range(60):
        middle = 0.5 * (low + high)
        low, high = (middle, high) if mean_ease(middle) > ratio else (low, middle)
    return 0.5 * (low + high)


@dataclass(frozen=True)
class OnsetEstimate:
    """What :func:`estimate_onset` found.

    Attributes:
        onset: periods (>= 0); ``None`` when the demo has fewer than two whole cycles to compare, or
            its keypoints do not move in the later ones.
        ratio: the first cycle's mean keypoint excursion over the later cycles' median (None without one).
        excursions: mean L1 excursion of the keypoints about their cycle mean, per counted cycle
            (keypoint units: image fractions summed over keypoints and both coordinates).
        cycle_starts: the demo frame at which each compared cycle starts.
    """

    onset: float | None
    ratio: float | None
    excursions: list[float] = field(default_factory=list)
    cycle_starts: list[int] = field(default_factory=list)

    def record(self) -> dict:
        """A JSON-ready dict of the estimate."""
        return {
            "onset_periods": self.onset,
            "first_cycle_ratio": self.ratio,
            "cycle_excursions": self.excursions,
            "cycle_starts": self.cycle_starts,
        }


def cycle_excursions(keypoints: np.ndarray, periods: PeriodEstimate) -> tuple[list[int], list[float]]:
    """The demo's counted cycles and how much its keypoints move in each.

    Args:
        keypoints: (F, K, 2) keypoints of every demo frame.
        periods: the demo's period estimate (demo frames): the cycles are ``round(period_frames)``
            frames long, from ``periods.first_frame``, as many whole ones as fit before the repeating
            part's end.

    Returns:
        (starts, excursions): the demo frame at which each whole cycle starts, and each cycle's mean
        L1 excursion of the keypoints about their mean over the cycle (keypoint units: image
        fractions summed over keypoints and both coordinates).
    """
    keypoints = np.asarray(keypoints, dtype=float)
    if keypoints.ndim != 3 or keypoints.shape[-1] != 2 or len(keypoints) < 2:
        raise ValueError(f"keypoints must be (F >= 2, K, 2) tracks of the demo's frames, got shape {keypoints.shape}.")
    if not np.isfinite(keypoints).all():
        raise ValueError("The demo's keypoint tracks contain NaN or infinite values; nothing can be read from them.")
    length = int(round(periods.period_frames))
    if length < 2:
        raise ValueError(f"A period of {periods.period_frames:g} frames is too short to measure an excursion over.")
    stop = len(keypoints) if periods.stop_frame is None else min(int(periods.stop_frame), len(keypoints))
    starts = [
        s
        for s in (int(periods.first_frame + round(c * periods.period_frames)) for c in range(periods.n_periods))
        if s + length <= stop
    ]
    flat = keypoints.reshape(len(keypoints), -1)
    excursions = []
    for s in starts:
        cycle = flat[s : s + length]
        excursions.append(float(np.abs(cycle - cycle.mean(axis=0)).sum(axis=1).mean()))
    return starts, excursions


def estimate_onset(keypoints: np.ndarray, periods: PeriodEstimate) -> OnsetEstimate:
    """The demonstrator's onset (module doc) from the demo's keypoint tracks.

    Args:
        keypoints: (F, K, 2) keypoints of every demo frame (any units; image fractions from the model).
        periods: the demo's period estimate (demo frames): the cycles are ``round(period_frames)``
            frames long, from ``periods.first_frame``, as many whole ones as fit before the repeating
            part's end.

    Returns:
        The estimate; its ``onset`` is at most :data:`ONSET_MAX`, None when fewer than two whole
        cycles fit or the later ones do not move, and 0 when shorter than one demo frame
        (``1 / period_frames`` periods): the demo cannot show so short an onset, and the ratio is
        then within its noise of 1.
    """
    starts, excursions = cycle_excursions(keypoints, periods)
    flat = np.asarray(keypoints, dtype=float).reshape(len(keypoints), -1)
    if len(starts) < 2:
        return OnsetEstimate(onset=None, ratio=None, excursions=excursions, cycle_starts=starts)
    steady = float(np.median(excursions[1:]))
    # Still in the steady cycles (to rounding): nothing to compare with.
    if steady <= 1e-9 * max(1.0, float(np.abs(flat).max())):
        return OnsetEstimate(onset=None, ratio=None, excursions=excursions, cycle_starts=starts)
    ratio = excursions[0] / steady
    onset = onset_from_ratio(ratio, ONSET_MAX)
    if onset < 1.0 / periods.period_frames:
        onset = 0.0  # shorter than one demo frame: the demo cannot show it (a ratio within noise of 1)
    return OnsetEstimate(onset=onset, ratio=ratio, excursions=excursions, cycle_starts=starts)
