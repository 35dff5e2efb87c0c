"""A period count (and optionally the period) given by the user instead of estimated: the "known n_rep" ablation.

``periodicity=fixed periodicity.n_periods=4`` skips estimation and trusts the count; the period
is then the video's length divided by it. ``periodicity.period_frames=22.5`` gives the period too
(demo frames: seconds times the video's frame rate), for a demo whose pace is known (a metronome,
a measured cycle) or to measure what the estimator's period error costs: the keypoint objective
aligns the demo and the execution by phase at this period, so an error of e (relative) puts the
last of n periods e n periods out of step. Useful to separate the periodicity estimator's errors
from the rest of the method, and for real demos whose count the user knows.
"""

from __future__ import annotations

import math

import numpy as np

from viptl.periodicity.base import PeriodEstimate


class FixedPeriods:
    """Returns ``n_periods`` periods for any video: whole ones over the video, or of a given length.

    Args:
        n_periods: the number of periods the demo shows (>= 2: a period needs a repetition).
        period_frames: the period in demo frames (> 1; sub-frame values are kept); the periods are
            taken from the first frame on, so the video must hold ``n_periods * period_frames``
            frames. None: the video's length divided by ``n_periods`` (a video that also shows a
            lead-in or a tail gets too long a period).
    """

    def __init__(self, n_periods: int, period_frames: float | None = None) -> None:
        if isinstance(n_periods, bool) or not isinstance(n_periods, (int, np.integer)) or n_periods < 2:
            raise ValueError(f"periodicity.n_periods must be an integer >= 2 (the demo's periods), got {n_periods!r}.")
        if period_frames is not None and not (
            isinstance(period_frames, (int, float, np.integer, np.floating))
            and not isinstance(period_frames, bool)
            and math.isfinite(period_frames)
            and period_frames > 1
        ):
            raise ValueError(
                f"periodicity.period_frames must be the period in demo frames, a number > 1 (seconds x the video's "
                f"frame rate), or null for the video's length / n_periods; got {period_frames!r}."
            )
        self.n_periods = int(n_periods)
        self.period_frames = None if period_frames is None else float(period_frames)

    def estimate_frames(self, frames: np.ndarray) -> PeriodEstimate:
        """The given count (and period) for a video (F, H, W, 3); without ``period_frames``, period = F / n_periods."""
        n = len(frames)
        if n < 2 * self.n_periods:
            raise ValueError(f"The demo has {n} frames: too few for {self.n_periods} periods of at least 2 frames.")
        if self.period_frames is None:
            return PeriodEstimate(
                period_frames=n / self.n_periods,
                n_periods=self.n_periods,
                periods_exact=float(self.n_periods),
                confidence=1.0,
            )
        # The last period ends at frame n_periods * P. A video sampled at its frame rate ends up to one frame
        # before its last period does (its last frame is n - 1), so the periods may end up to frame n.
        if self.n_periods * self.period_frames > n:
            raise ValueError(
                f"The demo has {n} frames: too few for periodicity.n_periods={self.n_periods} periods of "
                f"periodicity.period_frames={self.period_frames:g} frames ({self.n_periods * self.period_frames:.1f} "
                f"frames); lower one of them."
            )
        stop = min(n, int(math.ceil(self.n_periods * self.period_frames)) + 1)
        return PeriodEstimate(
            period_frames=self.period_frames,
            n_periods=self.n_periods,
            periods_exact=float(self.n_periods),
            confidence=1.0,
            first_frame=0,
            stop_frame=stop,
        )
