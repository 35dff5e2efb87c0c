"""Imagined trajectories and the viptl optimizer's warm start, against hand-made play data."""

from __future__ import annotations

import numpy as np
import pytest

from tests.search.helpers import HIGH, LOW, random_walk_play
from viptl.methods.imagined import ImaginedTrajectories, displacement_scale, segment_starts
from viptl.methods.viptl_paper import ViPTLPaperOptimizer
from viptl.methods.warm_start import WarmStartData
from viptl.objectives.keypoint import keypoint_distance, progress_indices
from viptl.periodicity.base import PeriodEstimate
from viptl.run.warm_start import play_period_frames

pytestmark = pytest.mark.usefixtures("one_torch_thread")


_play = random_walk_play


def test_segments_never_cross_an_episode_reset():
    episode = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 2, 2, 2])
    np.testing.assert_array_equal(segment_starts(episode, 3), [0, 1, 4, 7, 8, 9])
    np.testing.assert_array_equal(segment_starts(episode, 5), [7])
    assert segment_starts(episode, 13).size == 0
    # Non-contiguous ids are still split at every change.
    np.testing.assert_array_equal(segment_starts(np.array([0, 0, 1, 1, 0, 0]), 2), [0, 2, 4])


def test_displacement_scale_is_the_median_travel_of_a_segment():
    ee = np.zeros((7, 3))
    ee[:, 0] = [0.0, 0.1, 0.3, 0.6, 1.0, 1.5, 2.1]
    # Segments of 3 frames from 0..4: travels 0.3, 0.5, 0.7, 0.9, 1.1 -> median 0.7.
    assert displacement_scale(ee, np.arange(5), 3) == pytest.approx(0.7)


def test_stitching_respects_d_seg_segment_count_and_episodes():
    data = _play()
    imagined = ImaginedTrajectories(n_segments=6, segment_steps=8, n_imagined=300, n_top=10)
    segments, displacement, d_seg, _ = imagined.stitch(data.ee_positions, data.episode, np.random.default_rng(1))
    assert segments.shape == (300, 6)
    starts = segment_starts(data.episode, 8)
    assert displacement == pytest.approx(displacement_scale(data.ee_positions, starts, 8))
    assert d_seg == pytest.approx(displacement / 6)
    assert np.isin(segments, starts).all()  # every segment lies inside one episode
    ends = data.ee_positions[segments[:, :-1] + 7]
    next_starts = data.ee_positions[segments[:, 1:]]
    gaps = np.linalg.norm(ends - next_starts, axis=-1)
    assert gaps.max() <= d_seg + 1e-12
    assert len(np.unique(segments[:, 0])) > 50  # first segments are spread over the play


def test_distances_are_the_keypoint_distance_of_the_imagined_video():
    data = _play()
    imagined = ImaginedTrajectories(n_segments=4, segment_steps=5, n_imagined=50, n_top=5)
    segments, *_ = imagined.stitch(data.ee_positions, data.episode, np.random.default_rng(2))
    frames = imagined.frame_indices(segments)
    assert frames.shape == (50, 20)
    np.testing.assert_array_equal(frames[0], np.concatenate([np.arange(s, s + 5) for s in segments[0]]))
    got = imagined.distances(frames, data)
    expected = [keypoint_distance(data.clip_keypoints, data.play_keypoints[f], 10) for f in frames]
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_imagine_keeps_the_closest_and_turns_them_into_waypoints():
    data = _play()
    imagined = ImaginedTrajectories(n_segments=4, segment_steps=5, n_imagined=200, n_top=7)
    result = imagined.imagine(data, n_waypoints=5, low=LOW, high=HIGH, seed=3)
    # The same draws, scored independently: the result holds the 7 smallest distances, ascending.
    segments, *_ = imagined.stitch(data.ee_positions, data.episode, np.random.default_rng(3))
    every = np.array(
        [keypoint_distance(data.clip_keypoints, data.play_keypoints[f], 10) for f in imagined.frame_indices(segments)]
    )
    np.testing.assert_allclose(result.distances, np.sort(every)[:7], rtol=1e-12)
    assert result.waypoints.shape == (7, 5, 3) and result.segments.shape == (7, 4)
    # Waypoint i is the end effector at progress (i - 1) / (L - 1) of the imagined trajectory.
    frames = imagined.frame_indices(result.segments[:1])[0]
    np.testing.assert_allclose(result.waypoints[0], data.ee_positions[frames[progress_indices(20, 5)]])
    assert result.summary()["candidates"] == 7 and result.summary()["imagined"] == 200


def test_a_play_stretch_that_is_the_demo_is_found():
    """If the clip is exactly one stretch of play, the best imagined trajectory reproduces it closely."""
    data = _play(n_frames=400, episode_len=400, seed=4)
    start = 123
    clip = data.play_keypoints[start : start + 40]
    planted = WarmStartData(data.ee_positions, data.episode, data.play_keypoints, clip)
    imagined = ImaginedTrajectories(n_segments=4, segment_steps=10, n_imagined=3000, n_top=3, d_seg_fraction=1.0)
    result = imagined.imagine(planted, n_waypoints=7, low=LOW, high=HIGH, seed=0)
    random_level = np.median(
        imagined.distances(
            imagined.frame_indices(imagined.stitch(data.ee_positions, data.episode, np.random.default_rng(9))[0]),
            planted,
        )
    )
    assert result.distances[0] < 0.25 * random_level
    true_waypoints = data.ee_positions[start + progress_indices(40, 7)]
    assert (
        np.abs(result.waypoints[0] - true_waypoints).sum(axis=1).mean()
        < 0.5 * np.abs(data.ee_positions[progress_indices(400, 7)] - true_waypoints).sum(axis=1).mean() + 0.02
    )


def test_bad_inputs_are_refused_with_what_to_change():
    data = _play()
    # Episodes of one segment each: no play continues a segment, and nothing else starts within 1 nm.
    short = _play(episode_len=5)
    with pytest.raises(ValueError, match="d_seg_fraction"):
        ImaginedTrajectories(
            n_segments=5, segment_steps=5, n_imagined=5, n_top=1, d_seg_fraction=1e-7, max_dead_ends=50
        ).stitch(short.ee_positions, short.episode, np.random.default_rng(0))
    with pytest.raises(ValueError, match="play.duration_s"):
        ImaginedTrajectories(segment_steps=200).stitch(
            data.ee_positions[:150], np.zeros(150, int), np.random.default_rng(0)
        )
    with pytest.raises(ValueError, match="n_top"):
        ImaginedTrajectories(n_imagined=10, n_top=20)
    with pytest.raises(ValueError, match="segment_steps"):
        ImaginedTrajectories(segment_steps=1)
    with pytest.raises(ValueError, match="disagree"):
        WarmStartData(data.ee_positions, data.episode[:-1], data.play_keypoints, data.clip_keypoints)


# ---------------------------------------------------------------------------- time scale
@pytest.mark.parametrize(
    "period, n_segments, expected",
    [(20, 10, 3), (40, 10, 5), (25, 10, 4), (24.9, 10, 3), (5, 10, 2), (3, 4, 2), (60, 4, 16)],
)
def test_segment_steps_derived_from_the_period(period, n_segments, expected):
    """T_s = max(2, 1 + round half up(P / N)): N (T_s - 1) frame intervals are within N / 2 frames of P."""
    imagined = ImaginedTrajectories(n_segments=n_segments)
    assert imagined.segment_steps is None
    steps = imagined.segment_steps_for(period)
    assert steps == expected
    if expected > 2:
        assert abs(n_segments * (steps - 1) - period) <= n_segments / 2
    assert ImaginedTrajectories(n_segments=n_segments, segment_steps=10).segment_steps_for(period) == 10


def test_candidate_duration_follows_the_period_estimate():
    """Doubling the demo period in play frames doubles the play a candidate spans (the join frames counted once)."""
    imagined = ImaginedTrajectories(n_segments=4, n_imagined=200, n_top=5, d_seg_fraction=1.0)
    spans = {}
    for period in (12.0, 24.0):
        result = imagined.imagine(_play(period_frames=period), n_waypoints=5, low=LOW, high=HIGH, seed=0)
        steps = result.segment_steps
        assert steps == 1 + round(period / 4)
        frames = imagined.at_time_scale(period).frame_indices(result.segments)
        assert frames.shape == (5, 4 * steps)
        # Each segment covers steps - 1 play frame intervals; the next starts where it ended.
        np.testing.assert_array_equal(frames[:, steps - 1 :: steps] - frames[:, ::steps], steps - 1)
        spans[period] = result.span_frames
        assert result.summary()["segment_steps"] == steps and result.summary()["period_frames"] == period
        assert result.segment_steps_derived
    assert spans == {12.0: 12, 24.0: 24}
    assert imagined.segment_steps is None  # imagine() does not fix the setting


def test_the_paper_setting_ignores_the_period_and_a_missing_period_uses_the_clip():
    paper = ImaginedTrajectories(n_segments=4, segment_steps=5, n_imagined=50, n_top=5)
    result = paper.imagine(_play(period_frames=40.0), n_waypoints=5, low=LOW, high=HIGH, seed=0)
    assert result.segment_steps == 5 and not result.segment_steps_derived and result.span_frames == 16
    assert result.period_frames == 40.0  # recorded all the same
    derived = ImaginedTrajectories(n_segments=4, n_imagined=50, n_top=5, d_seg_fraction=1.0)
    data = _play()  # no period given: the clip's 20 frames
    assert data.play_period_frames == 20.0
    assert derived.imagine(data, n_waypoints=5, low=LOW, high=HIGH, seed=0).segment_steps == 6


def test_the_period_in_play_frames_converts_frame_rates():
    periods = PeriodEstimate(period_frames=21.0, n_periods=4, periods_exact=4.2, confidence=0.9)
    assert play_period_frames(periods, demo_fps=10.0, play_fps=20.0) == pytest.approx(42.0)  # 2.1 s at 20 fps
    assert play_period_frames(periods, demo_fps=30.0, play_fps=10.0) == pytest.approx(7.0)


def test_bad_periods_are_refused():
    data = _play()
    for bad in (0.0, -3.0, float("nan")):
        with pytest.raises(ValueError, match="period_frames"):
            WarmStartData(data.ee_positions, data.episode, data.play_keypoints, data.clip_keypoints, period_frames=bad)
    with pytest.raises(ValueError, match="segment_steps"):
        ImaginedTrajectories().segment_steps_for(0.0)
    with pytest.raises(ValueError, match="at_time_scale"):
        ImaginedTrajectories().frame_indices(np.zeros((1, 10), int))
    with pytest.raises(ValueError, match="or null"):
        ImaginedTrajectories(segment_steps=1)


# ---------------------------------------------------------------------------- the optimizer
BOUNDS = np.stack([np.tile(LOW, 5), np.tile(HIGH, 5)])
SMALL = dict(
    n_pool_random=128,
    n_pool_local=64,
    n_pool_candidates=64,
    imagined=ImaginedTrajectories(n_segments=4, segment_steps=5, n_imagined=200, n_top=12),
)


def test_the_first_trials_are_the_best_candidates_in_order():
    opt = ViPTLPaperOptimizer(BOUNDS, seed=0, warm_start=_play, n_warm=4, n_initial=6, **SMALL)
    flat = opt.candidates.waypoints.reshape(12, -1)
    asked = []
    for _ in range(6):
        x = opt.ask()
        asked.append(x)
        opt.tell(x, -float(np.abs(x).sum()))
    np.testing.assert_allclose(asked[:4], flat[:4])
    # Trials 5 and 6 are the random rest of the initial design: not candidates.
    for x in asked[4:]:
        assert np.abs(flat - x).max(axis=1).min() > 1e-6
    assert opt.describe()["warm_start"]["candidates"] == 12


def test_later_pools_hold_the_candidates_and_samples_near_them():
    opt = ViPTLPaperOptimizer(BOUNDS, seed=1, warm_start=_play(), n_warm=2, n_initial=2, candidate_scale=0.02, **SMALL)
    for _ in range(2):
        x = opt.ask()
        opt.tell(x, 0.0)
    pool = opt.candidate_pool().numpy()
    assert pool.shape == (128 + 64 + 12 + 64, 15)
    cand = opt.to_unit(opt.candidates.waypoints.reshape(12, -1))
    near = pool[-64:]
    # Each extra sample is within a few candidate_scale of some candidate, far closer than random points are.
    nearest = np.abs(near[:, None] - cand[None]).max(axis=-1).min(axis=1)
    assert nearest.max() < 5 * 0.02 + 1e-9
    np.testing.assert_allclose(pool[-64 - 12 : -64], cand)


def test_the_candidates_file_records_the_time_scale(tmp_path):
    opt = ViPTLPaperOptimizer(BOUNDS, seed=0, warm_start=_play(), n_warm=4, **SMALL)
    (path,) = opt.save_artifacts(tmp_path)
    with np.load(path) as saved:
        assert int(saved["segment_steps"]) == 5 and int(saved["span_frames"]) == 16 and int(saved["n_warm"]) == 4
        assert float(saved["period_frames"]) == 20.0 and not bool(saved["segment_steps_derived"])
        np.testing.assert_array_equal(saved["waypoints"], opt.candidates.waypoints)
    assert opt.describe()["warm_start"]["segment_steps"] == 5


def test_observed_points_are_not_proposed_again():
    """A candidate that already ran (and looks best) is not re-run: the simulator is deterministic."""
    opt = ViPTLPaperOptimizer(BOUNDS, seed=2, warm_start=_play(), n_warm=3, n_initial=3, **SMALL)
    for k in range(3):
        x = opt.ask()
        opt.tell(x, 1.0 if k == 0 else -1.0)
    for _ in range(3):
        x = opt.ask()
        assert np.abs(opt.X - x).max(axis=1).min() > 1e-9
        opt.tell(x, -1.0)


def test_viptl_needs_its_warm_start():
    with pytest.raises(ValueError, match="optimizer=bo"):
        ViPTLPaperOptimizer(BOUNDS, seed=0)
    with pytest.raises(ValueError, match="n_warm"):
        ViPTLPaperOptimizer(BOUNDS, seed=0, warm_start=_play(), n_warm=20, **SMALL)


def test_imagined_videos_are_compared_with_the_whole_period_of_the_clip():
    """One period of play, both ends included, that is the demo's cycle scores 0 against V_H* closed by the next
    cycle's first frame; against V_H*'s P frames alone (a period less one frame) it does not."""
    period = 20
    phase = np.arange(period + 1) / period
    track = np.stack([0.5 + 0.3 * np.cos(2 * np.pi * phase), 0.5 + 0.3 * np.sin(2 * np.pi * phase)], axis=-1)[:, None]
    ee = np.zeros((period + 1, 3))
    common = dict(
        ee_positions=ee, episode=np.zeros(period + 1, int), play_keypoints=track, clip_keypoints=track[:period]
    )
    closed = WarmStartData(**common, closing_keypoints=track[period])
    unclosed = WarmStartData(**common)
    imagined = ImaginedTrajectories(samples_per_period=6)
    frames = np.arange(period + 1)[None]  # the imagined video: play frames 0 ... P
    assert imagined.distances(frames, closed)[0] == pytest.approx(0.0, abs=1e-12)
    assert imagined.distances(frames, unclosed)[0] > 0.01
