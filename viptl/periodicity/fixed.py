"""A period count given by the user instead of estimated: the "known n_rep" ablation.

``periodicity=fixed periodicity.n_periods=4`` skips estimation and trusts the count; the period
is then the video's length divided by it. Useful to separate the periodicity estimator's errors
from the rest of the method, and for real demos whose count the user knows.
"""

from __future__ import annotations

import numpy as np

from viptl.periodicity.base import PeriodEstimate


class FixedPeriods:
    """Returns ``n_periods`` whole periods for any video.

    Args:
        n_periods: the number of periods the demo shows (>= 2: a period needs a repetition).
    """

    def __init__(self, n_periods: int) -> None:
        if isinstance(n_periods, bool) or not isinstance(n_periods, (int, np.integer)) or n_periods < 2:
            raise ValueError(f"periodicity.n_periods must be an integer >= 2 (the demo's periods), got {n_periods!r}.")
        self.n_periods = int(n_periods)

    def estimate_frames(self, frames: np.ndarray) -> PeriodEstimate:
        """The given count for a video (F, H, W, 3); period = F / n_periods frames."""
        n = len(frames)
        if n < 2 * self.n_periods:
            raise ValueError(f"The demo has {n} frames: too few for {self.n_periods} periods of at least 2 frames.")
        return PeriodEstimate(
            period_frames=n / self.n_periods,
            n_periods=self.n_periods,
            periods_exact=float(self.n_periods),
            confidence=1.0,
        )
