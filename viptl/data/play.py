"""Task-agnostic play data: random interaction videos of the human and of the robot.

The random policy moves the end effector smoothly through the task's ``play_region`` (where the
objects are), mostly low so that it touches them, and now and then sweeps straight across the
region near its bottom. Play is cut into episodes (the scene is reset between them) so that
objects do not end up in states no task starts from; frames carry their episode index so that
later consumers never stitch across a reset.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.interpolate import PchipInterpolator

from viptl.backends.base import Backend
from viptl.core.types import Trajectory, Video
from viptl.tasks.base import Task

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlayData:
    """Play video of one embodiment.

    Attributes:
        video: frames and agent masks at ``video.fps`` (no masks: a real human recording, whose
            hand masks ``perception.human_masks`` finds).
        embodiment: "robot" or "human".
        episode: (F,) episode index of every frame (the scene was reset between episodes).
        ee_positions: (F, 3) end-effector positions in metres at every frame (robot only; None
            for the human, whose hand pose is not observed).
    """

    video: Video
    embodiment: str
    episode: np.ndarray
    ee_positions: np.ndarray | None = None

    def save(self, path: str | Path) -> None:
        """Write to a compressed ``.npz`` (masks bit-packed; none for a real recording without masks)."""
        masks = self.video.agent_masks
        arrays = {
            "frames": self.video.frames,
            "fps": np.array(self.video.fps),
            "embodiment": np.array(self.embodiment),
            "episode": self.episode,
        }
        if masks is not None:
            arrays.update(masks=np.packbits(masks, axis=-1), mask_width=np.array(masks.shape[-1]))
        if self.ee_positions is not None:
            arrays["ee_positions"] = self.ee_positions
        with open(path, "wb") as f:
            np.savez_compressed(f, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "PlayData":
        with np.load(path, allow_pickle=False) as data:
            masks = (
                np.unpackbits(data["masks"], axis=-1, count=int(data["mask_width"])).astype(bool)
                if "masks" in data.files
                else None
            )
            video = Video(frames=data["frames"], fps=float(data["fps"]), agent_masks=masks)
            ee = data["ee_positions"] if "ee_positions" in data.files else None
            return cls(video=video, embodiment=str(data["embodiment"]), episode=data["episode"], ee_positions=ee)

    @staticmethod
    def load_episodes(path: str | Path) -> np.ndarray:
        """(F,) the episode index of every frame of the play saved at ``path``, without reading its frames."""
        with np.load(path, allow_pickle=False) as data:
            return data["episode"]

    def tracks(self) -> "PlayTracks":
        """What this play holds besides its frames (:class:`PlayTracks`)."""
        masks = self.video.agent_masks
        return PlayTracks(
            embodiment=self.embodiment,
            fps=self.video.fps,
            episode=self.episode,
            ee_positions=self.ee_positions,
            image_size=tuple(int(v) for v in self.video.frames.shape[1:3]),
            agent_pixel_fraction=None if masks is None else float(masks.mean()),
        )

    @classmethod
    def concatenate(cls, parts: Sequence["PlayData"]) -> "PlayData":
        """One play from parts of it (each a run of whole episodes of one embodiment), in episode order."""
        if not parts:
            raise ValueError("No play parts to join.")
        if len({p.embodiment for p in parts}) > 1 or len({p.video.fps for p in parts}) > 1:
            raise ValueError("Play parts to join must be of one embodiment and frame rate.")
        parts = sorted(parts, key=lambda p: int(p.episode[0]))
        masks = [p.video.agent_masks for p in parts]
        has_ee = [p.ee_positions is not None for p in parts]
        if len(set(has_ee)) > 1 or len({m is None for m in masks}) > 1:
            raise ValueError("Play parts to join must all have (or all lack) masks and end-effector positions.")
        video = Video(
            frames=np.concatenate([p.video.frames for p in parts]),
            fps=parts[0].video.fps,
            agent_masks=None if masks[0] is None else np.concatenate(masks),
        )
        return cls(
            video=video,
            embodiment=parts[0].embodiment,
            episode=np.concatenate([p.episode for p in parts]),
            ee_positions=np.concatenate([p.ee_positions for p in parts]) if has_ee[0] else None,
        )


@dataclass(frozen=True)
class PlayTracks:
    """A play file's contents besides its frames, read without decompressing them (:meth:`load`).

    A run whose artefacts are cached reads no play frame: the warm start stitches end-effector
    positions and the recording shows the play's summary, while the frames (about 0.2 GB a play at
    96 px) are only read to train a model or detect keypoints.

    Attributes:
        embodiment: "robot" or "human".
        fps: frame rate of the play video, frames/s.
        episode: (F,) episode index of every frame.
        ee_positions: (F, 3) end-effector positions in metres (robot), or None.
        image_size: (H, W) of the frames, pixels.
        agent_pixel_fraction: fraction of all frames' pixels the agent's masks cover; None without masks.
    """

    embodiment: str
    fps: float
    episode: np.ndarray
    ee_positions: np.ndarray | None
    image_size: tuple[int, int]
    agent_pixel_fraction: float | None

    @classmethod
    def load(cls, path: str | Path) -> "PlayTracks":
        """The tracks of the play :meth:`PlayData.save` wrote at ``path``: the frames' shape from their header, the
        masks' coverage from their packed bits."""
        with np.load(path, allow_pickle=False) as data:
            with data.zip.open("frames.npy") as f:  # the header only, not the frames
                version = np.lib.format.read_magic(f)
                if version == (1, 0):
                    frames_shape = np.lib.format.read_array_header_1_0(f)[0]
                else:
                    frames_shape = np.lib.format.read_array_header_2_0(f)[0]
            fraction = None
            if "masks" in data.files:  # bit-packed along the width, padded with zeros
                fraction = float(np.bitwise_count(data["masks"]).sum()) / float(np.prod(frames_shape[:3]))
            return cls(
                embodiment=str(data["embodiment"]),
                fps=float(data["fps"]),
                episode=data["episode"],
                ee_positions=data["ee_positions"] if "ee_positions" in data.files else None,
                image_size=(int(frames_shape[1]), int(frames_shape[2])),
                agent_pixel_fraction=fraction,
            )


def play_summary(play: PlayData | PlayTracks) -> dict:
    """What a play data set holds: frames, fps, minutes, episodes and (robot) the end-effector range in metres."""
    if isinstance(play, PlayData):
        play = play.tracks()
    out = {
        "embodiment": play.embodiment,
        "frames": len(play.episode),
        "fps": play.fps,
        "minutes": round(len(play.episode) / play.fps / 60.0, 2),
        "episodes": int(len(np.unique(play.episode))),
        "image_size": list(play.image_size),
    }
    if play.agent_pixel_fraction is not None:
        out["agent_pixel_fraction"] = round(play.agent_pixel_fraction, 4)
    if play.ee_positions is not None:
        out["ee_low_m"] = np.round(play.ee_positions.min(axis=0), 3).tolist()
        out["ee_high_m"] = np.round(play.ee_positions.max(axis=0), 3).tolist()
        steps = np.linalg.norm(np.diff(play.ee_positions, axis=0), axis=1)[np.diff(play.episode) == 0]
        out["ee_path_m"] = round(float(steps.sum()), 2)
    return out


class RandomPlay:
    """Generates play data with a smooth random policy.

    Args:
        duration_s: seconds of play per embodiment (600 = the paper's ten minutes).
        fps: frame rate of the play videos.
        episode_s: seconds per episode; the scene is reset between episodes.
        knot_interval_s: (min, max) seconds between the random via-points of the motion.
        speed_fraction: the motion's speed stays below this fraction of the backend's bound.
        sweep_prob: probability that a via-point starts a straight sweep across the region.
        low_bias: exponent > 1 concentrates heights near the bottom of the region (contact).
        seed: seed of the random motions (robot and human play use different streams, so the
            two videos are unpaired).
    """

    def __init__(
        self,
        duration_s: float = 600.0,
        fps: float = 10.0,
        episode_s: float = 30.0,
        knot_interval_s: tuple[float, float] = (0.4, 1.2),
        speed_fraction: float = 0.8,
        sweep_prob: float = 0.15,
        low_bias: float = 2.0,
        seed: int = 0,
    ) -> None:
        if duration_s <= 0 or fps <= 0 or episode_s <= 0:
            raise ValueError("play.duration_s, play.fps and play.episode_s must be positive.")
        if not 0 < knot_interval_s[0] <= knot_interval_s[1]:
            raise ValueError(f"play.knot_interval_s must satisfy 0 < min <= max, got {list(knot_interval_s)}.")
        if not 0 < speed_fraction <= 1 or not 0 <= sweep_prob <= 1 or low_bias < 1:
            raise ValueError("Need 0 < play.speed_fraction <= 1, 0 <= play.sweep_prob <= 1 and play.low_bias >= 1.")
        self.duration_s = float(duration_s)
        self.fps = float(fps)
        self.episode_s = float(min(episode_s, duration_s))
        self.knot_interval_s = (float(knot_interval_s[0]), float(knot_interval_s[1]))
        self.speed_fraction = float(speed_fraction)
        self.sweep_prob = float(sweep_prob)
        self.low_bias = float(low_bias)
        self.seed = int(seed)

    def _point(self, task: Task, rng: np.random.Generator) -> np.ndarray:
        low, high = task.play_region.low, task.play_region.high
        p = rng.uniform(low, high)
        p[2] = low[2] + (high[2] - low[2]) * rng.uniform() ** self.low_bias
        return p

    def trajectory(
        self, task: Task, duration_s: float, max_speed: float, rng: np.random.Generator, dt: float = 0.01
    ) -> Trajectory:
        """A smooth random end-effector reference of ``duration_s`` seconds through the play region.

        Via-points are joined by a shape-preserving cubic (PCHIP: no overshoot outside the
        region); each interval is stretched so the straight-line speed stays below
        ``speed_fraction * max_speed``.
        """
        region = task.play_region
        limit = self.speed_fraction * max_speed
        knots = [task.home.copy()]
        times = [0.0]
        while times[-1] < duration_s:
            if rng.uniform() < self.sweep_prob:
                # A straight sweep through the objects: across the region, near its bottom.
                axis = rng.integers(2)
                start = self._point(task, rng)
                start[2] = region.low[2]
                end = start.copy()
                start[axis], end[axis] = (
                    (region.low[axis], region.high[axis])
                    if rng.uniform() < 0.5
                    else (region.high[axis], region.low[axis])
                )
                new = [start, end]
            else:
                new = [self._point(task, rng)]
            for point in new:
                gap = rng.uniform(*self.knot_interval_s)
                gap = max(gap, 1.5 * float(np.linalg.norm(point - knots[-1])) / limit)
                knots.append(point)
                times.append(times[-1] + gap)
        spline = PchipInterpolator(np.array(times), np.array(knots), axis=0)
        t = np.arange(int(round(duration_s / dt)) + 1) * dt
        return Trajectory(positions=region.clip(spline(t)), dt=dt)

    @property
    def n_episodes(self) -> int:
        """Episodes per embodiment: ``duration_s`` cut into ``episode_s`` stretches (the last may be shorter)."""
        return int(np.ceil(self.duration_s / self.episode_s - 1e-9))

    def plan(self, task: Task, embodiment: str, max_speed: float) -> list[Trajectory]:
        """The reference of every episode of ``embodiment``'s play (``n_episodes``), drawn from its own stream.

        The motions are drawn before anything is simulated and every episode starts from the reset
        scene, so an episode's frames do not depend on which process simulates it, or after what.
        """
        stream = {"robot": 0, "human": 1}.get(embodiment)
        if stream is None:
            raise ValueError(f"Unknown embodiment '{embodiment}'; play data exists for 'robot' and 'human'.")
        rng = np.random.default_rng([self.seed, stream])
        lengths = [min(self.episode_s, self.duration_s - k * self.episode_s) for k in range(self.n_episodes)]
        return [self.trajectory(task, length, max_speed, rng) for length in lengths]

    def generate(
        self,
        task: Task,
        backend_factory: Callable[..., Backend],
        embodiment: str,
        episodes: Sequence[int] | None = None,
    ) -> PlayData:
        """Play for ``duration_s`` seconds with ``embodiment``; returns frames, masks and positions.

        Args:
            episodes: simulate only these episodes (indices into :meth:`plan`, in this order): a
                part of the play, which :meth:`PlayData.concatenate` joins with the other parts into
                the whole. None: every episode.
        """
        if episodes is not None and not all(0 <= k < self.n_episodes for k in episodes):
            raise ValueError(f"Play has episodes 0..{self.n_episodes - 1}; asked for {list(episodes)}.")
        frames, masks, ee, episode = [], [], [], []
        started = time.perf_counter()
        with backend_factory(task=task, embodiment=embodiment, fps=self.fps, render=True) as backend:
            plan = self.plan(task, embodiment, backend.max_speed)
            chosen = range(self.n_episodes) if episodes is None else episodes
            for done, k in enumerate(chosen, start=1):
                rollout = backend.execute(plan[k])
                if not rollout.stable:
                    log.warning("play episode %d (%s) was unstable: %s", k, embodiment, rollout.sim_warnings)
                idx = np.minimum(np.round(rollout.frame_times / rollout.dt).astype(int), len(rollout.ee_positions) - 1)
                frames.append(rollout.frames)
                masks.append(rollout.agent_masks)
                ee.append(rollout.ee_positions[idx])
                episode.append(np.full(len(rollout.frames), k, dtype=np.int32))
                log.info(
                    "play (%s): episode %d (%d/%d of this process), %.0f s",
                    embodiment,
                    k,
                    done,
                    len(chosen),
                    time.perf_counter() - started,
                )
        video = Video(frames=np.concatenate(frames), fps=self.fps, agent_masks=np.concatenate(masks))
        return PlayData(
            video=video,
            embodiment=embodiment,
            episode=np.concatenate(episode),
            ee_positions=np.concatenate(ee) if embodiment == "robot" else None,
        )
