"""Imagined trajectories and the viptl optimizer's warm start, against hand-made play data."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.objectives.keypoint import keypoint_distance, progress_indices
from viptl.optimizers.imagined import (
    ImaginedTrajectories,
    WarmStartData,
    displacement_scale,
    segment_starts,
)
from viptl.optimizers.viptl import ViPTLOptimizer

pytestmark = pytest.mark.usefixtures("one_torch_thread")

LOW, HIGH = np.array([-0.2, -0.2, 0.4]), np.array([0.2, 0.2, 0.5])


def _play(n_frames=600, episode_len=100, seed=0) -> WarmStartData:
    """A random walk in the box; keypoints are a fixed function of the end effector (so they 'see' it)."""
    rng = np.random.default_rng(seed)
    steps = rng.normal(0, 0.01, (n_frames, 3))
    ee = np.clip(np.cumsum(steps, axis=0) * [1, 1, 0.2] + (LOW + HIGH) / 2, LOW, HIGH)
    kp = np.stack([(ee[:, :2] - LOW[:2]) / (HIGH[:2] - LOW[:2]), 1 - (ee[:, :2] - LOW[:2]) / (HIGH[:2] - LOW[:2])], axis=1)
    clip = kp[rng.integers(0, n_frames - 30) + np.arange(20)]
    return WarmStartData(ee_positions=ee, episode=np.arange(n_frames) // episode_len, play_keypoints=kp, clip_keypoints=clip)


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
    every = np.array([keypoint_distance(data.clip_keypoints, data.play_keypoints[f], 10) for f in imagined.frame_indices(segments)])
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
    random_level = np.median(imagined.distances(imagined.frame_indices(
        imagined.stitch(data.ee_positions, data.episode, np.random.default_rng(9))[0]), planted))
    assert result.distances[0] < 0.25 * random_level
    true_waypoints = data.ee_positions[start + progress_indices(40, 7)]
    assert np.abs(result.waypoints[0] - true_waypoints).sum(axis=1).mean() < 0.5 * np.abs(
        data.ee_positions[progress_indices(400, 7)] - true_waypoints).sum(axis=1).mean() + 0.02


def test_bad_inputs_are_refused_with_what_to_change():
    data = _play()
    # Episodes of one segment each: no play continues a segment, and nothing else starts within 1 nm.
    short = _play(episode_len=5)
    with pytest.raises(ValueError, match="d_seg_fraction"):
        ImaginedTrajectories(n_segments=5, segment_steps=5, n_imagined=5, n_top=1, d_seg_fraction=1e-7, max_dead_ends=50).stitch(
            short.ee_positions, short.episode, np.random.default_rng(0))
    with pytest.raises(ValueError, match="play.duration_s"):
        ImaginedTrajectories(segment_steps=200).stitch(data.ee_positions[:150], np.zeros(150, int), np.random.default_rng(0))
    with pytest.raises(ValueError, match="n_top"):
        ImaginedTrajectories(n_imagined=10, n_top=20)
    with pytest.raises(ValueError, match="segment_steps"):
        ImaginedTrajectories(segment_steps=1)
    with pytest.raises(ValueError, match="disagree"):
        WarmStartData(data.ee_positions, data.episode[:-1], data.play_keypoints, data.clip_keypoints)


# ---------------------------------------------------------------------------- the optimizer
BOUNDS = np.stack([np.tile(LOW, 5), np.tile(HIGH, 5)])
SMALL = dict(n_pool_random=128, n_pool_local=64, n_pool_candidates=64, imagined=ImaginedTrajectories(
    n_segments=4, segment_steps=5, n_imagined=200, n_top=12))


def test_the_first_trials_are_the_best_candidates_in_order():
    opt = ViPTLOptimizer(BOUNDS, seed=0, warm_start=_play, n_warm=4, n_initial=6, **SMALL)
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
    opt = ViPTLOptimizer(BOUNDS, seed=1, warm_start=_play(), n_warm=2, n_initial=2, candidate_scale=0.02, **SMALL)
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


def test_observed_points_are_not_proposed_again():
    """A candidate that already ran (and looks best) is not re-run: the simulator is deterministic."""
    opt = ViPTLOptimizer(BOUNDS, seed=2, warm_start=_play(), n_warm=3, n_initial=3, **SMALL)
    for k in range(3):
        x = opt.ask()
        opt.tell(x, 1.0 if k == 0 else -1.0)
    for _ in range(3):
        x = opt.ask()
        assert np.abs(opt.X - x).max(axis=1).min() > 1e-9
        opt.tell(x, -1.0)


def test_viptl_needs_its_warm_start():
    with pytest.raises(ValueError, match="optimizer=bo"):
        ViPTLOptimizer(BOUNDS, seed=0)
    with pytest.raises(ValueError, match="n_warm"):
        ViPTLOptimizer(BOUNDS, seed=0, warm_start=_play(), n_warm=20, **SMALL)
