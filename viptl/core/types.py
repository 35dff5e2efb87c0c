"""Small value types passed between viptl's components."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Trajectory:
    """End-effector reference positions (T, 3) in metres, sampled every dt seconds from t = 0."""

    positions: np.ndarray
    dt: float

    @property
    def duration(self) -> float:
        return (len(self.positions) - 1) * self.dt

    @property
    def times(self) -> np.ndarray:
        return np.arange(len(self.positions)) * self.dt


@dataclass(frozen=True)
class Rollout:
    """What a backend observed while executing a trajectory.

    Attributes:
        ee_positions: (T, 3) executed end-effector positions in metres, one per control step of
            ``dt`` seconds, starting when the reference trajectory starts (t = 0).
        dt: control period in seconds.
        frames: (F, H, W, 3) uint8 RGB frames from the task camera, at ``fps``.
        agent_masks: (F, H, W) bool, True where the agent (robot or hand) is visible; None when the
            backend drew the frames without masks (a run's trials, ``MujocoBackend(masks=False)``).
        frame_times: (F,) seconds since t = 0 of each frame.
        sim_warnings: simulator warning counts raised during the episode (empty when clean).
        reference: (T, 3) the reference positions the controller tracked, metres, one per
            control step (None when the backend does not report it).
        initial_object_state, final_object_state: ``task.object_state`` when the episode began
            (the scene reset, before moving to the trajectory's start) and when it ended, for
            ``task.effect`` (None when the backend cannot observe the objects).
    """

    ee_positions: np.ndarray
    dt: float
    frames: np.ndarray
    agent_masks: np.ndarray | None
    frame_times: np.ndarray
    sim_warnings: dict[str, int] = field(default_factory=dict)
    reference: np.ndarray | None = None
    initial_object_state: np.ndarray | None = None
    final_object_state: np.ndarray | None = None

    @property
    def stable(self) -> bool:
        """True when the simulator reported no instability during the episode."""
        return not self.sim_warnings

    @property
    def tracking_error(self) -> float | None:
        """Largest distance (m) between the executed and the reference position at a control step; None if unknown."""
        if self.reference is None or len(self.reference) != len(self.ee_positions):
            return None
        return float(np.linalg.norm(self.ee_positions - self.reference, axis=1).max())


@dataclass(frozen=True)
class Video:
    """A video: ``frames`` (F, H, W, 3) uint8 RGB at ``fps`` frames per second.

    ``agent_masks`` (F, H, W) bool marks the agent's pixels (robot or hand) where known
    (simulation); None for videos read from files.
    """

    frames: np.ndarray
    fps: float
    agent_masks: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.frames.ndim != 4 or self.frames.shape[-1] != 3 or self.frames.dtype != np.uint8:
            raise ValueError(f"Video frames must be (F, H, W, 3) uint8, got {self.frames.shape} {self.frames.dtype}.")
        if self.fps <= 0:
            raise ValueError(f"fps must be positive, got {self.fps}.")
        if self.agent_masks is not None and self.agent_masks.shape != self.frames.shape[:3]:
            raise ValueError(f"Masks {self.agent_masks.shape} do not match frames {self.frames.shape[:3]}.")

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def duration_s(self) -> float:
        return len(self.frames) / self.fps
