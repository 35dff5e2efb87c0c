"""FixedPeriods (viptl.periodicity.fixed): a count, and optionally the period, given instead of estimated."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.periodicity.base import single_period_clip
from viptl.periodicity.fixed import FixedPeriods
from viptl.policy.onset import cycle_excursions


def _frames(n: int) -> np.ndarray:
    return np.zeros((n, 8, 8, 3), dtype=np.uint8)


def test_without_a_period_the_video_is_divided_into_the_count():
    estimate = FixedPeriods(4).estimate_frames(_frames(90))
    assert estimate.period_frames == pytest.approx(22.5)
    assert (estimate.n_periods, estimate.first_frame, estimate.stop_frame) == (4, 0, None)


def test_a_given_period_is_kept_to_the_sub_frame_and_bounds_the_repeating_part():
    # 4 periods of 22.508 frames end at frame 90.03: a 91-frame video (frames 0..90) holds them.
    estimate = FixedPeriods(4, period_frames=22.508).estimate_frames(_frames(91))
    assert estimate.period_frames == 22.508
    assert estimate.n_periods == 4 and estimate.periods_exact == 4.0
    assert (estimate.first_frame, estimate.stop_frame) == (0, 91)
    # A video sampled at its frame rate ends up to a frame before its last period: 3 periods of 22.508 frames
    # (67.52) in 68 frames (0..67) are accepted.
    assert FixedPeriods(3, period_frames=22.508).estimate_frames(_frames(68)).stop_frame == 68
    # A longer video (a tail after the last period) is cut where the periods end.
    tail = FixedPeriods(3, period_frames=20.0).estimate_frames(_frames(100))
    assert tail.stop_frame == 61
    assert single_period_clip(100, tail) == slice(0, 20)


def test_the_cycles_read_from_a_given_period_follow_it_not_the_video_length():
    # Keypoints that move only from frame 61 on (a still tail after 3 periods of 20 frames) must not count:
    # the cycles are 0, 20, 40, each 20 frames long.
    keypoints = np.zeros((100, 1, 2))
    t = np.arange(61)
    keypoints[:61, 0, 0] = np.sin(2 * np.pi * t / 20.0)
    starts, excursions = cycle_excursions(keypoints, FixedPeriods(3, period_frames=20.0).estimate_frames(_frames(100)))
    assert starts == [0, 20, 40]
    assert np.allclose(excursions, excursions[0], rtol=1e-6)
    # The video-length period (100 / 3 frames) would cut the cycles elsewhere.
    assert cycle_excursions(keypoints, FixedPeriods(3).estimate_frames(_frames(100)))[0] == [0, 33, 67]


@pytest.mark.parametrize("period", [0.5, 1.0, -3.0, float("nan"), float("inf"), True, "22"])
def test_a_period_that_is_not_a_number_of_frames_above_one_is_refused(period):
    with pytest.raises(ValueError, match="periodicity.period_frames"):
        FixedPeriods(4, period_frames=period)


def test_a_video_too_short_for_the_given_periods_is_refused_with_both_settings_named():
    with pytest.raises(ValueError, match=r"n_periods=4 periods of periodicity.period_frames=25 frames"):
        FixedPeriods(4, period_frames=25.0).estimate_frames(_frames(91))
    with pytest.raises(ValueError, match="too few"):
        FixedPeriods(3, period_frames=22.7).estimate_frames(_frames(68))  # 68.1 frames: more than a frame past the end


@pytest.mark.parametrize("count", [1, 0, 2.5, True])
def test_a_count_below_two_or_not_an_integer_is_refused(count):
    with pytest.raises(ValueError, match="periodicity.n_periods"):
        FixedPeriods(count)
