"""The period read from the demonstrator's hand (viptl.periodicity.hand), on mask videos whose hand path is known."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from viptl.periodicity.base import PeriodEstimate
from viptl.periodicity.hand import MIN_VISIBLE, hand_centroids, hand_period, refine_with_hand


def _disc_masks(xs: np.ndarray, ys: np.ndarray, size: int = 64, radius: float = 6.0) -> np.ndarray:
    """(F, size, size) bool: a disc centred at (xs, ys) (image fractions) in each frame, drawn at sub-pixel precision
    by supersampling 4 x 4 per pixel."""
    fine = (np.arange(4 * size) + 0.5) / (4 * size)
    gx, gy = np.meshgrid(fine, fine)
    masks = []
    for x, y in zip(xs, ys):
        inside = (gx - x) ** 2 + (gy - y) ** 2 <= (radius / size) ** 2
        masks.append(inside.reshape(size, 4, size, 4).mean(axis=(1, 3)) >= 0.5)
    return np.array(masks)


def _stroke(period: float, n_frames: int, drift: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A hand's path: a stroke of ``period`` frames with a second harmonic, drifting ``drift`` (image fractions)."""
    t = np.arange(n_frames)
    phase = 2 * np.pi * t / period
    xs = 0.5 + 0.25 * np.sin(phase) + drift * t / n_frames
    ys = 0.5 + 0.12 * np.sin(2 * phase + 0.4) + 0.05 * np.cos(phase)
    return xs, ys


def _estimate(period: float, first: int = 0, stop: int | None = None) -> PeriodEstimate:
    return PeriodEstimate(
        period_frames=period,
        n_periods=4,
        periods_exact=4.1,
        confidence=0.8,
        start_frame=5,
        first_frame=first,
        stop_frame=stop,
    )


def test_the_centroid_of_a_disc_is_where_it_was_drawn():
    xs, ys = np.array([0.3, 0.62]), np.array([0.4, 0.55])
    centroids, visible = hand_centroids(_disc_masks(xs, ys))
    assert np.allclose(centroids, np.stack([xs, ys], 1), atol=0.004) and visible.all()
    empty = np.zeros((1, 8, 8), dtype=bool)
    assert not hand_centroids(empty)[1][0]


@pytest.mark.parametrize("period, offset", [(22.508, -0.022), (19.21, 0.015), (28.57, -0.04)])
def test_the_hands_period_is_found_to_a_thousandth_from_an_estimate_a_few_per_cent_off(period, offset):
    xs, ys = _stroke(period, int(4 * period) + 1, drift=0.05)
    found = hand_period(_disc_masks(xs, ys), _estimate(period * (1 + offset)))
    assert found.reason == "" and found.explained > 0.95 and found.visible == 1.0
    assert found.period_frames == pytest.approx(period, rel=1e-3)


def test_only_the_repeating_part_is_fitted():
    # A still lead-in of 12 frames (the hand waiting) before 4 periods: the estimate's repeating part excludes it.
    period = 21.3
    xs, ys = _stroke(period, int(4 * period) + 1)
    xs, ys = np.concatenate([np.full(12, xs[0]), xs]), np.concatenate([np.full(12, ys[0]), ys])
    found = hand_period(_disc_masks(xs, ys), _estimate(0.985 * period, first=12))
    assert found.period_frames == pytest.approx(period, rel=1e-3)


def test_refining_changes_the_period_only():
    period = 22.508
    xs, ys = _stroke(period, 91)
    estimate = _estimate(22.02, first=2, stop=90)
    refined, found = refine_with_hand(estimate, _disc_masks(xs, ys))
    assert refined.period_frames == found.period_frames == pytest.approx(period, rel=1e-3)
    assert found.estimated_frames == 22.02
    assert (refined.n_periods, refined.periods_exact, refined.start_frame, refined.first_frame, refined.stop_frame) == (
        4,
        4.1,
        5,
        2,
        90,
    )


def test_without_masks_the_estimate_is_kept_and_the_reason_given():
    estimate = _estimate(22.0)
    refined, found = refine_with_hand(estimate, None)
    assert refined is estimate and found.period_frames is None and "no agent masks" in found.reason


def test_a_hand_mostly_out_of_view_keeps_the_estimate():
    period = 20.0
    xs, ys = _stroke(period, 81)
    masks = _disc_masks(xs, ys)
    hidden = int(np.ceil((1 - MIN_VISIBLE) * 81)) + 1
    masks[-hidden:] = False  # the last frames: inside the fitted part (the first period is left out)
    found = hand_period(masks, _estimate(20.3))
    assert found.period_frames is None and "visible in" in found.reason and found.visible < MIN_VISIBLE


def test_a_still_hand_and_a_hand_that_does_not_repeat_keep_the_estimate():
    still = _disc_masks(np.full(80, 0.5), np.full(80, 0.5))
    assert hand_period(still, _estimate(20.0)).reason == "the hand does not move"
    rng = np.random.default_rng(3)
    walk = 0.5 + np.cumsum(rng.normal(0, 0.01, (80, 2)), axis=0)  # a random walk: no period anywhere
    found = hand_period(_disc_masks(walk[:, 0], walk[:, 1]), _estimate(20.0))
    assert found.period_frames is None and ("explains only" in found.reason or "edge" in found.reason)


def test_a_period_outside_the_searched_range_is_not_taken_from_its_edge():
    # The hand repeats every 30 frames, the estimate says 20: no peak within 20 x (1 +- 6 %).
    xs, ys = _stroke(30.0, 121)
    found = hand_period(_disc_masks(xs, ys), _estimate(20.0))
    assert found.period_frames is None


def test_a_hand_that_eases_into_its_first_turn_gives_the_steady_period_when_three_periods_are_counted():
    # The rope's demonstrator: the angular speed grows over the first half period, then stays (phase lags by a
    # quarter turn). Fitting every frame reads the slow start as a longer period; the steady cycles do not.
    period, n = 21.7, 5
    t = np.arange(int(n * period) + 1, dtype=float)
    ramp = period / 2
    omega = 2 * np.pi / period
    turned = np.where(t < ramp, omega * (t / 2 - ramp / (2 * np.pi) * np.sin(np.pi * t / ramp)), omega * (t - ramp / 2))
    masks = _disc_masks(0.5 + 0.25 * np.cos(turned), 0.5 + 0.25 * np.sin(turned))
    counted = PeriodEstimate(period_frames=0.99 * period, n_periods=n, periods_exact=5.0, confidence=0.9)
    steady = hand_period(masks, counted).period_frames
    every_frame = hand_period(masks, dataclasses.replace(counted, n_periods=2)).period_frames  # two: nothing left out
    assert steady == pytest.approx(period, rel=5e-4)
    assert abs(every_frame / period - 1) > 2 * abs(steady / period - 1)
