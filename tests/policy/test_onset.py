"""The onset read from the demo: the ease's first-period mean, its inverse, and the estimate on tracks."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.periodicity.base import PeriodEstimate
from viptl.policy.onset import ONSET_MAX, estimate_onset, mean_ease, onset_from_ratio
from viptl.policy.waypoints import ease_in


@pytest.mark.parametrize("onset", [0.0, 0.3, 0.8, 1.0, 1.4, 2.5])
def test_mean_ease_is_the_ease_in_averaged_over_the_first_period(onset):
    u = (np.arange(200_000) + 0.5) / 200_000  # midpoint rule over [0, 1]
    expected = 1.0 if onset == 0 else ease_in(u / onset)[0].mean()
    assert mean_ease(onset) == pytest.approx(expected, abs=1e-6)


@pytest.mark.parametrize("onset", [0.05, 0.5, 0.99, 1.2, 1.8])
def test_onset_from_ratio_inverts_mean_ease(onset):
    assert onset_from_ratio(mean_ease(onset), onset_max=2.0) == pytest.approx(onset, abs=1e-9)


def test_onset_from_ratio_clips_to_zero_and_the_maximum():
    assert onset_from_ratio(1.0, 1.0) == 0.0
    assert onset_from_ratio(1.3, 1.0) == 0.0  # a first cycle larger than the steady ones: no onset
    assert onset_from_ratio(0.2, 1.0) == 1.0  # below m(1) = 0.5
    assert onset_from_ratio(0.2) == ONSET_MAX == 1.0  # a demo's onset is at most a period
    with pytest.raises(ValueError, match="ratio"):
        onset_from_ratio(float("nan"), 1.0)
    with pytest.raises(ValueError, match="onset_max"):
        onset_from_ratio(0.7, 0.0)


def circling_tracks(
    onset: float,
    period: float = 20.0,
    n_periods: int = 4,
    lead: int = 0,
    n_keypoints: int = 3,
    noise: float = 0.0,
    seed: int = 0,
) -> np.ndarray:
    """(F, K, 2) keypoints circling (each its own radius and centre), grown by the quintic ease over ``onset`` periods.

    A still keypoint is added (it moves in no cycle). ``lead`` still frames come first.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(int(round(n_periods * period)))
    u = t / period
    grow = np.ones_like(u) if onset == 0 else ease_in(u / onset)[0]
    radii = 0.05 + 0.05 * np.arange(n_keypoints)
    centres = 0.2 + 0.2 * np.arange(n_keypoints)
    angle = 2 * np.pi * u
    tracks = np.stack(
        [
            np.stack([c + r * grow * np.cos(angle), c + r * grow * np.sin(angle)], axis=-1)
            for r, c in zip(radii, centres)
        ],
        axis=1,
    )
    still = np.full((len(t), 1, 2), 0.5)
    tracks = np.concatenate([tracks, still], axis=1)
    tracks = np.concatenate([np.repeat(tracks[:1], lead, axis=0), tracks]) if lead else tracks
    return tracks + noise * rng.standard_normal(tracks.shape)


@pytest.mark.parametrize("onset", [0.0, 0.3, 0.6, 0.9])
def test_the_estimate_recovers_the_onset_of_circling_keypoints(onset):
    tracks = circling_tracks(onset)
    periods = PeriodEstimate(period_frames=20.0, n_periods=4, periods_exact=4.0, confidence=0.9)
    estimate = estimate_onset(tracks, periods)
    # A circle's L1 excursion is not quite constant along the cycle, so the mean of |S| weights it
    # a little unevenly: within 0.05 of a period.
    assert estimate.onset == pytest.approx(onset, abs=0.05)
    assert estimate.cycle_starts == [0, 20, 40, 60]
    assert len(estimate.excursions) == 4


def test_the_estimate_starts_at_the_repeating_part_and_tolerates_noise():
    tracks = circling_tracks(0.7, lead=7, noise=0.002)
    periods = PeriodEstimate(period_frames=20.0, n_periods=4, periods_exact=4.0, confidence=0.9, first_frame=7)
    estimate = estimate_onset(tracks, periods)
    assert estimate.cycle_starts[0] == 7
    assert estimate.onset == pytest.approx(0.7, abs=0.06)


def _shrunk(period: int) -> np.ndarray:
    """Circling tracks (``period`` frames per cycle) whose first cycle is 0.995 of the later ones' size."""
    tracks = circling_tracks(0.0, period=float(period))
    first = tracks[:period]
    tracks[:period] = first.mean(axis=0) + 0.995 * (first - first.mean(axis=0))
    return tracks


def test_an_onset_shorter_than_one_demo_frame_reads_as_zero():
    # A first cycle 0.5 % smaller than the later ones is an onset of 2 (1 - 0.995) = 0.01 periods: a fifth
    # of a frame at 20 frames per period, which the demo cannot show, so it reads 0.
    periods = PeriodEstimate(period_frames=20.0, n_periods=4, periods_exact=4.0, confidence=0.9)
    estimate = estimate_onset(_shrunk(20), periods)
    assert estimate.ratio == pytest.approx(0.995, abs=1e-3) and estimate.onset == 0.0
    # At 400 frames per period the same onset spans four frames and is kept.
    slow = PeriodEstimate(period_frames=400.0, n_periods=4, periods_exact=4.0, confidence=0.9)
    assert estimate_onset(_shrunk(400), slow).onset == pytest.approx(0.01, abs=2e-3)


def test_a_demo_with_one_cycle_or_still_later_cycles_gives_no_onset():
    one = PeriodEstimate(period_frames=20.0, n_periods=1, periods_exact=1.2, confidence=0.9)
    assert estimate_onset(circling_tracks(0.5, n_periods=1), one).onset is None
    still = np.full((80, 2, 2), 0.3)
    four = PeriodEstimate(period_frames=20.0, n_periods=4, periods_exact=4.0, confidence=0.9)
    assert estimate_onset(still, four).onset is None


def test_bad_tracks_are_refused_with_what_is_wrong():
    periods = PeriodEstimate(period_frames=20.0, n_periods=4, periods_exact=4.0, confidence=0.9)
    with pytest.raises(ValueError, match=r"\(F >= 2, K, 2\)"):
        estimate_onset(np.zeros((80, 3)), periods)
    bad = circling_tracks(0.5)
    bad[5, 0, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        estimate_onset(bad, periods)
