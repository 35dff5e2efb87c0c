"""The human demo and the play data, on the wiping task with short episodes."""

import numpy as np
import pytest
from hydra.utils import instantiate

from tests.conftest import compose_config
from viptl.artifacts.chain import Artifacts
from viptl.core.types import Video
from viptl.data.demo import DemoSource
from viptl.data.play import PlayData, PlayTracks, RandomPlay, play_summary
from viptl.data.video import write_video
from viptl.tasks.wiping import WipingTask

SMALL = ["backend.image_size=32", "backend.settle_s=0.05", "task.period_s=1.0", "demo.n_periods=2"]


def test_human_trajectory_varies_speed_phase_and_jitter():
    task = WipingTask(period_s=1.0)
    src = DemoSource(n_periods=3, seed=1)
    traj, n, speed, _ = src.human_trajectory(task, np.random.default_rng(1))
    assert n == 3 and 0.85 <= speed <= 1.15
    assert traj.duration == pytest.approx(3 / speed, abs=0.01)
    # It is the exemplary motion at the demonstrator's speed, started somewhere in the first
    # quarter of the cycle, plus millimetres of jitter.
    diffs = [
        np.abs(traj.positions - task.exemplary_motion(speed * traj.times + p)).max() for p in np.linspace(0, 0.25, 251)
    ]
    assert 1e-3 < min(diffs) < 4 * src.jitter_m
    other, _, speed2, _ = DemoSource(n_periods=3, seed=2).human_trajectory(task, np.random.default_rng(2))
    assert speed2 != speed


def test_demo_needs_two_periods():
    with pytest.raises(ValueError, match="at least 2 periods"):
        DemoSource(n_periods=1)


def test_generated_demo_is_cached_and_has_ground_truth(tmp_path):
    cfg = compose_config(SMALL, cache_dir=tmp_path)
    task = instantiate(cfg.task)
    demo = Artifacts.from_config(cfg, task).demo()
    assert demo.source == "generated" and demo.true_periods == 2
    expected_frames = 2 * 1.0 / demo.speed * cfg.backend.fps
    assert abs(len(demo.video) - expected_frames) <= 2
    assert demo.video.agent_masks is not None and demo.video.agent_masks.any()
    # Skin-coloured hand pixels (red > blue) under the mask: it is the human, not the robot.
    hand = demo.video.frames[demo.video.agent_masks]
    assert (hand[:, 0].astype(int) - hand[:, 2].astype(int)).mean() > 30
    again = Artifacts.from_config(cfg, task).demo()
    np.testing.assert_array_equal(again.video.frames, demo.video.frames)
    assert len(list((tmp_path / "demo").glob("*.npz"))) == 1


def test_demo_from_a_video_file(tmp_path):
    cfg = compose_config(SMALL, cache_dir=tmp_path)
    task = instantiate(cfg.task)
    path = write_video(tmp_path / "human.mp4", Artifacts.from_config(cfg, task).demo().video)
    from_file = Artifacts.from_config(compose_config([*SMALL, f"demo.path={path}"], cache_dir=tmp_path), task).demo()
    assert from_file.source == str(path) and from_file.true_periods is None
    assert from_file.video.frames.shape[1:] == (32, 32, 3)
    with pytest.raises(FileNotFoundError, match="demo.path"):
        Artifacts.from_config(
            compose_config([*SMALL, f"demo.path={tmp_path}/missing.mp4"], cache_dir=tmp_path), task
        ).demo()


def test_play_trajectory_is_smooth_bounded_and_sweeps():
    task = WipingTask()
    play = RandomPlay(sweep_prob=0.3, seed=0)
    traj = play.trajectory(task, 60.0, max_speed=0.5, rng=np.random.default_rng(0))
    assert np.all(task.play_region.contains(traj.positions))
    speed = np.linalg.norm(np.diff(traj.positions, axis=0), axis=1) / traj.dt
    assert speed.max() < 0.5  # below the backend's bound: tracked, not clipped
    # Low most of the time (in contact) and it covers the region.
    z = traj.positions[:, 2]
    assert np.median(z) < task.play_region.centre[2]
    extent = np.ptp(traj.positions[:, :2], axis=0)
    assert np.all(extent > 0.8 * (task.play_region.high - task.play_region.low)[:2])


def test_play_episodes_simulated_apart_in_any_order_join_into_the_whole_play(tmp_path):
    """What lets workers share a play's episodes: each episode's frames do not depend on what ran before it."""
    cfg = compose_config([*SMALL, "play.duration_s=3", "play.episode_s=1", "play.fps=5"], cache_dir=tmp_path)
    task, generator, factory = instantiate(cfg.task), instantiate(cfg.play), instantiate(cfg.backend)
    assert generator.n_episodes == 3
    whole = generator.generate(task, factory, "robot")
    parts = [generator.generate(task, factory, "robot", episodes=e) for e in ([2], [0, 1])]  # the last one first
    joined = PlayData.concatenate(parts)
    np.testing.assert_array_equal(joined.video.frames, whole.video.frames)
    np.testing.assert_array_equal(joined.video.agent_masks, whole.video.agent_masks)
    np.testing.assert_array_equal(joined.ee_positions, whole.ee_positions)
    np.testing.assert_array_equal(joined.episode, whole.episode)
    np.testing.assert_array_equal(np.unique(parts[0].episode), [2])
    with pytest.raises(ValueError, match="episodes 0..2"):
        generator.generate(task, factory, "robot", episodes=[3])
    human = generator.generate(task, factory, "human", episodes=[0])
    with pytest.raises(ValueError, match="one embodiment"):
        PlayData.concatenate([parts[0], human])


@pytest.mark.parametrize("embodiment", ["robot", "human"])
def test_play_data_interacts_and_round_trips(tmp_path, embodiment):
    cfg = compose_config([*SMALL, "play.duration_s=6", "play.episode_s=3", "play.fps=5"], cache_dir=tmp_path)
    task = instantiate(cfg.task)
    play = Artifacts.from_config(cfg, task).play(embodiment)
    assert len(play.video) == 2 * (3 * 5 + 1)  # two episodes of 3 s at 5 fps, t = 0 included
    np.testing.assert_array_equal(np.unique(play.episode), [0, 1])
    assert play.video.agent_masks.shape == play.video.frames.shape[:3]
    if embodiment == "robot":
        assert play.ee_positions.shape == (len(play.video), 3)
        assert np.all(task.workspace.contains(play.ee_positions))
    else:
        assert play.ee_positions is None
    # The objects moved: outside the agent mask, frames change within an episode.
    f0, f1 = play.video.frames[0].astype(int), play.video.frames[15].astype(int)
    still = ~(play.video.agent_masks[0] | play.video.agent_masks[15])
    assert np.abs(f0 - f1)[still].mean() > 1.0
    # Cached: the second call loads the same file.
    again = Artifacts.from_config(cfg, task).play(embodiment)
    np.testing.assert_array_equal(again.video.frames, play.video.frames)
    path = tmp_path / "copy.npz"
    play.save(path)
    np.testing.assert_array_equal(PlayData.load(path).video.agent_masks, play.video.agent_masks)
    assert play_summary(PlayTracks.load(path)) == play_summary(play)


@pytest.mark.parametrize("with_robot_data", [True, False])
def test_play_tracks_read_without_the_frames_agree_with_the_whole_play(tmp_path, with_robot_data):
    """A width that is no multiple of 8 pads the packed masks: the coverage counts only the mask's own bits."""
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(9, 6, 13, 3), dtype=np.uint8)
    masks = rng.random((9, 6, 13)) < 0.3 if with_robot_data else None
    play = PlayData(
        video=Video(frames=frames, fps=5.0, agent_masks=masks),
        embodiment="robot" if with_robot_data else "human",
        episode=np.repeat([0, 1, 2], 3),
        ee_positions=rng.normal(size=(9, 3)) if with_robot_data else None,
    )
    path = tmp_path / "play.npz"
    play.save(path)
    tracks = PlayTracks.load(path)
    assert tracks.image_size == (6, 13) and tracks.fps == 5.0 and tracks.embodiment == play.embodiment
    np.testing.assert_array_equal(tracks.episode, play.episode)
    if with_robot_data:
        assert tracks.agent_pixel_fraction == pytest.approx(masks.sum() / masks.size, abs=0)
        np.testing.assert_array_equal(tracks.ee_positions, play.ee_positions)
    else:
        assert tracks.agent_pixel_fraction is None and tracks.ee_positions is None
    summary = play_summary(tracks)
    assert summary == play_summary(play)
    assert summary["frames"] == 9 and summary["episodes"] == 3 and summary["minutes"] == round(9 / 5 / 60, 2)
