"""The demo's period read from the demonstrator's hand: a sub-frame refinement of an estimated period.

An estimator counts periods from what the whole frame does (:mod:`~viptl.periodicity.selfsim`:
appearance and motion). What the task does to the scene accumulates — a cloth wiped, a rope wound,
grains mixed — so each period looks a little less like the one before, and the self-similarity's
peak leans towards shorter lags, so the estimated period comes out short. The count survives that;
the alignment does not: the keypoint objective compares the demo and the execution by phase at the
period, and the first trial averages the demo's cycles at it, so an error of e (relative) puts the
last of n periods e n periods out of step (figures: ``benchmarks/results/generalisation.md``).

The demonstrator's hand moves at exactly the demonstrator's pace, and the demo's agent masks (the
keypoint model's loss leaves the same pixels out) say where it is. :func:`hand_period` fits the
track of the hand's centroid over the repeating part of the demo with a periodic curve — ``H``
harmonics of the period plus a straight line (a hand that drifts, as a winding rope rises) — by
least squares, for periods within ``±span`` of the estimate on a grid of ``step`` (relative), and
keeps the period whose curve explains most of the track. Where the estimate counts at least three
periods, the first is left out of the fit: a demonstrator who starts from rest speeds up within it
(the rope's hand eases into its turns), and the period wanted is the steady pace. The count, the
repeating part and the single-period clip's start stay the estimator's.

The estimate is kept (and the reason returned) where the hand cannot tell: no masks, the hand
out of view in more than 1 - ``MIN_VISIBLE`` of the repeating frames, a track the periodic curve explains
less than half of, or a best period on the search range's edge (no peak within it).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from viptl.periodicity.base import PeriodEstimate

__all__ = ["HandPeriod", "hand_centroids", "hand_period", "refine_with_hand"]

HARMONICS = 3
"""Harmonics of the period in the fitted curve (a stroke's shape needs more than a sinusoid)."""
SPAN = 0.06
"""Periods searched: the estimate times 1 ± SPAN (a few times the estimators' errors on generated demos)."""
STEP = 2e-4
"""Grid of the search, relative (4.5e-3 frames for a 22.5-frame period)."""
MIN_VISIBLE = 0.8
"""Share of the repeating frames in which the hand must be visible."""
MIN_EXPLAINED = 0.5
"""Share of the hand track's variance (about its straight line) the periodic curve must explain."""


@dataclass(frozen=True)
class HandPeriod:
    """What :func:`hand_period` found.

    Attributes:
        period_frames: the refined period, frames; None where the hand could not tell (``reason`` says why).
        estimated_frames: the estimator's period, frames (the search's centre).
        explained: share of the hand track's variance about its line that the periodic curve explains.
        visible: share of the repeating frames in which the hand is visible.
        reason: why the estimate was kept, or "" where the hand's period is used.
    """

    period_frames: float | None
    estimated_frames: float
    explained: float | None
    visible: float
    reason: str = ""


def hand_centroids(masks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(F, 2) centroid (x, y) of each frame's agent pixels, in image fractions, and (F,) bool: the hand is visible."""
    masks = np.asarray(masks, dtype=bool)
    if masks.ndim != 3:
        raise ValueError(f"Masks must be (F, H, W) bool, got shape {masks.shape}.")
    _, h, w = masks.shape
    area = masks.sum(axis=(1, 2)).astype(float)
    visible = area > 0
    xs = masks.sum(axis=1) @ (np.arange(w) + 0.5) / w  # (F,) sums of x over the agent's pixels
    ys = masks.sum(axis=2) @ (np.arange(h) + 0.5) / h
    centroids = np.stack([xs, ys], axis=1) / np.maximum(area, 1.0)[:, None]
    return centroids, visible


def _design(t: np.ndarray, period: float, harmonics: int) -> np.ndarray:
    """(T, 2 + 2 H) columns: 1, the centred time, then cos and sin of each harmonic of ``period``."""
    centred = (t - t.mean()) / max(float(np.ptp(t)), 1.0)
    columns = [np.ones_like(t), centred]
    for h in range(1, harmonics + 1):
        angle = 2.0 * np.pi * h * t / period
        columns += [np.cos(angle), np.sin(angle)]
    return np.stack(columns, axis=1)


def hand_period(
    masks: np.ndarray | None,
    estimate: PeriodEstimate,
    harmonics: int = HARMONICS,
    span: float = SPAN,
    step: float = STEP,
) -> HandPeriod:
    """The period (frames) at which the hand's centroid repeats, near ``estimate.period_frames`` (module doc).

    Args:
        masks: (F, H, W) bool agent masks of the demo's frames (True on the hand), or None.
        estimate: the estimator's result: its period centres the search, its repeating part
            (``first_frame`` .. ``stop_frame``, less the first period where it counts three or more)
            is where the track is fitted.
        harmonics, span, step: the fitted curve's harmonics, the searched range (relative) and its grid.
    """
    estimated = float(estimate.period_frames)
    if masks is None:
        return HandPeriod(None, estimated, None, 0.0, "the demo has no agent masks")
    centroids, visible = hand_centroids(masks)
    stop = len(centroids) if estimate.stop_frame is None else min(int(estimate.stop_frame), len(centroids))
    first = int(estimate.first_frame)
    if estimate.n_periods >= 3:  # the first cycle is the start from rest: fit the steady ones (module doc)
        first += int(round(estimate.period_frames))
    frames = np.arange(first, stop)
    share = float(visible[frames].mean()) if len(frames) else 0.0
    if share < MIN_VISIBLE:
        return HandPeriod(None, estimated, None, share, f"the hand is visible in {share:.0%} of the repeating frames")
    seen = frames[visible[frames]]
    t, track = seen.astype(float), centroids[seen]
    line = _design(t, estimate.period_frames, 0)
    residual = track - line @ np.linalg.lstsq(line, track, rcond=None)[0]
    variance = float((residual**2).sum())
    if variance <= 1e-12:
        return HandPeriod(None, estimated, None, share, "the hand does not move")
    periods = estimate.period_frames * (1.0 + np.arange(-span, span + 0.5 * step, step))
    explained = np.empty(len(periods))
    for i, period in enumerate(periods):
        design = _design(t, period, harmonics)
        fit = design @ np.linalg.lstsq(design, track, rcond=None)[0]
        explained[i] = 1.0 - float(((track - fit) ** 2).sum()) / variance
    best = int(np.argmax(explained))
    if best in (0, len(periods) - 1):
        edge = "the hand's best period lies on the searched range's edge"
        return HandPeriod(None, estimated, float(explained[best]), share, edge)
    if explained[best] < MIN_EXPLAINED:
        weak = f"a periodic curve explains only {explained[best]:.0%} of the hand's track"
        return HandPeriod(None, estimated, float(explained[best]), share, weak)
    return HandPeriod(float(periods[best]), estimated, float(explained[best]), share)


def refine_with_hand(estimate: PeriodEstimate, masks: np.ndarray | None) -> tuple[PeriodEstimate, HandPeriod]:
    """``estimate`` with the hand's period where the hand tells it (:func:`hand_period`), else unchanged."""
    found = hand_period(masks, estimate)
    if found.period_frames is None:
        return estimate, found
    return dataclasses.replace(estimate, period_frames=found.period_frames), found
