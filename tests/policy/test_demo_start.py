"""Whether the demo starts as the scene at rest: the resting scene from play, and the reading on tracks."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.periodicity.base import PeriodEstimate
from viptl.policy.demo_start import read_demo_start, rest_keypoints

PERIOD = 40
PERIODS = PeriodEstimate(period_frames=float(PERIOD), n_periods=3, periods_exact=3.0, confidence=0.9)
RADIUS = 0.1
CENTRE = np.array([0.5, 0.5])


def circle_tracks(start_phase: float) -> np.ndarray:
    """(3 periods, 1, 2): one keypoint circling CENTRE at RADIUS from ``start_phase`` of a turn.

    Its first cycle's mean L1 excursion about the centre is E(|cos| + |sin|) RADIUS = 4 RADIUS / pi.
    """
    u = start_phase + np.arange(3 * PERIOD) / PERIOD
    angle = 2 * np.pi * u
    return (CENTRE + RADIUS * np.stack([np.cos(angle), np.sin(angle)], axis=-1))[:, None, :]


def test_the_resting_scene_is_the_median_of_the_play_episodes_first_frames():
    rng = np.random.default_rng(0)
    episode = np.repeat([0, 1, 2, 3, 4], 7)
    play = rng.uniform(size=(len(episode), 2, 2))
    firsts = np.array([[[0.1, 0.2], [0.3, 0.4]], [[0.12, 0.2], [0.3, 0.9]], [[0.5, 0.5], [0.5, 0.5]]])
    play[[0, 7, 14]] = firsts
    play[[21, 28]] = firsts[0]  # three of five episodes start alike: the median is theirs
    np.testing.assert_allclose(rest_keypoints(play, episode), firsts[0])
    with pytest.raises(ValueError, match="one index per play frame"):
        rest_keypoints(play, episode[:-1])


def test_a_demo_that_starts_where_the_scene_rests_starts_at_rest():
    tracks = circle_tracks(0.0)
    start = read_demo_start(tracks, rest=tracks[0, :, :] + 0.01, periods=PERIODS)
    assert start.at_rest is True
    assert start.distance == pytest.approx(0.02)
    # A 40-frame polygon: the mean of |cos| + |sin| over its vertices, within 0.3 % of the circle's 4 / pi.
    vertices = 2 * np.pi * np.arange(PERIOD) / PERIOD
    assert start.excursion == pytest.approx(RADIUS * np.mean(np.abs(np.cos(vertices)) + np.abs(np.sin(vertices))))
    assert start.excursion == pytest.approx(4 * RADIUS / np.pi, rel=3e-3)


def test_a_demo_that_starts_mid_cycle_away_from_the_resting_scene_does_not():
    rest = circle_tracks(0.0)[0]
    # Half a turn on: the keypoint is 2 RADIUS (in x) from where it rests, more than its excursion 4 RADIUS / pi.
    start = read_demo_start(circle_tracks(0.5), rest=rest, periods=PERIODS)
    assert start.at_rest is False
    assert start.distance == pytest.approx(2 * RADIUS, abs=1e-12)
    # A tenth of a turn on: |cos 36 deg - 1| + sin 36 deg = 0.78 RADIUS, within the excursion.
    assert read_demo_start(circle_tracks(0.1), rest=rest, periods=PERIODS).at_rest is True


def test_nothing_to_compare_leaves_the_reading_undecided():
    still = np.full((3 * PERIOD, 1, 2), 0.4)
    start = read_demo_start(still, rest=np.full((1, 2), 0.9), periods=PERIODS)
    assert start.at_rest is None and start.distance == pytest.approx(1.0)
    # Shorter than one whole cycle: no excursion to compare with.
    short = read_demo_start(circle_tracks(0.0)[: PERIOD - 1], rest=np.zeros((1, 2)), periods=PERIODS)
    assert short.at_rest is None and short.excursion is None
    with pytest.raises(ValueError, match="rest must be"):
        read_demo_start(circle_tracks(0.0), rest=np.zeros((2, 2)), periods=PERIODS)
