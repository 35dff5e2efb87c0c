"""The period-estimator protocol, what an estimator returns, and the single-period clip it defines.

A period estimator (the ``periodicity`` config group: :mod:`~viptl.periodicity.selfsim`, the
default; :mod:`~viptl.periodicity.repnet`; :mod:`~viptl.periodicity.fixed`) has one method::

    estimate_frames(frames: np.ndarray) -> PeriodEstimate   # frames (F, H, W, 3) uint8 RGB

and raises ``ValueError`` with the reason when the video shows no usable repetition. The run
takes ``n_periods`` as the demo's n_rep and cuts V_H*, the single-period clip, with
:func:`single_period_clip`.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PeriodAlternative:
    """A whole multiple or divisor of the estimated period whose evidence comes close to the period's.

    Attributes:
        period_frames: the alternative period, frames.
        n_periods: the whole periods the video would show at it.
        periods_exact: cycles counted at it, a float.
        support: its evidence, in the estimator's units (:attr:`PeriodEstimate.support`).
    """

    period_frames: float
    n_periods: int
    periods_exact: float
    support: float


@dataclass(frozen=True)
class PeriodEstimate:
    """What the estimator found.

    Attributes:
        period_frames: the period in frames (sub-frame precision; the median local period).
        n_periods: whole periods in the video (a partial last period is not counted).
        periods_exact: cycles counted, a float (e.g. 3.4).
        confidence: the autocorrelation at the period, in [-1, 1] (1 = exact repetition).
        start_frame: first frame of the most representative single period.
        first_frame: first frame of the part of the video that repeats.
        stop_frame: one past the last frame that repeats (None: the end of the video).
        support: the evidence for the period, in [-1, 1]: for ``periodicity=selfsim`` the median over
            the repeating frames of how well the window around each frame matches itself a local
            period later (None: an estimator that does not measure it).
        alternatives: multiples or divisors of the period whose evidence is close to ``support``
            (empty: the count is not in doubt); the run's log warns about them.
    """

    period_frames: float
    n_periods: int
    periods_exact: float
    confidence: float
    start_frame: int = 0
    first_frame: int = 0
    stop_frame: int | None = None
    support: float | None = None
    alternatives: tuple[PeriodAlternative, ...] = ()

    def period_s(self, fps: float) -> float:
        """The period in seconds for a video at ``fps`` frames per second."""
        return self.period_frames / fps


def single_period_clip(n_frames: int, estimate: PeriodEstimate, start: int | None = None) -> slice:
    """The frames of one period of a video of ``n_frames`` frames: ``slice(start, start + round(period_frames))``.

    ``start`` defaults to the estimate's ``start_frame`` (its most representative period).
    """
    start = estimate.start_frame if start is None else start
    length = int(round(estimate.period_frames))
    if start < 0 or start + length > n_frames:
        raise ValueError(f"A period of {length} frames from frame {start} does not fit in {n_frames} frames.")
    return slice(start, start + length)
