"""The backend interface: a robot that is commanded one control step at a time and observed.

An **episode** is ``begin_episode(start)`` (reset the scene, move to ``start`` at bounded speed,
settle: t = 0), then ``step(target)`` once per control period, then ``end_episode()``, which
returns everything observed as a :class:`~viptl.core.types.Rollout`. Every ``step`` returns an
:class:`Observation`: the end effector's position and, when a camera frame is due (every
``1 / fps`` seconds from t = 0), the frame and the agent mask. Closed-loop controllers
(:mod:`viptl.methods.closed_loop`) drive a backend through these calls; :meth:`Backend.execute` tracks a
whole reference trajectory through the same calls, so an open-loop trial and a closed-loop one
are recorded the same way, and a real robot implements the three calls once for both.
"""

from __future__ import annotations

import abc
from concurrent.futures import Future
from dataclasses import dataclass, field

import numpy as np

from viptl.core.types import Rollout, Trajectory


@dataclass(frozen=True)
class Observation:
    """What the backend observed after one control step (or at the start of an episode).

    Attributes:
        time: seconds since the episode's t = 0.
        ee_position: (3,) end-effector position in metres.
        frame: (H, W, 3) uint8 RGB camera frame when one was taken at this step, else None.
        agent_mask: (H, W) bool, True where the agent is visible, with ``frame`` (None without).
    """

    time: float
    ee_position: np.ndarray
    frame: np.ndarray | None = None
    agent_mask: np.ndarray | None = None


@dataclass
class EpisodeLog:
    """What an episode in progress has recorded, one entry per control step (the backends' shared bookkeeping).

    Frame j is due at the control step nearest to ``j / fps`` seconds (:meth:`frame_due`).

    Attributes:
        control_dt: the control period, s.
        fps: camera frames per second.
        targets: the start, then each step's commanded target (3,) m (the rollout's ``reference``).
        initial_state: ``task.effect``'s object state when the episode began (None if unobserved).
        step: control steps taken since t = 0.
    """

    control_dt: float
    fps: float
    targets: list[np.ndarray]
    initial_state: np.ndarray | None = None
    step: int = 0
    positions: list[np.ndarray] = field(default_factory=list)
    frames: list[np.ndarray | Future] = field(default_factory=list)
    masks: list[np.ndarray | None] = field(default_factory=list)
    frame_times: list[float] = field(default_factory=list)

    def frame_due(self) -> float | None:
        """The time (s) of the frame due at this step, or None when none is."""
        frame_time = len(self.frame_times) * (1.0 / self.fps)
        return frame_time if self.step == int(np.round(frame_time / self.control_dt)) else None

    def record(
        self,
        position: np.ndarray,
        frame: tuple[np.ndarray, np.ndarray | None] | Future | None = None,
        frame_time: float | None = None,
    ) -> Observation:
        """Add this step's position (and its (rgb, mask) frame taken at ``frame_time``); its observation.

        ``frame`` may be a Future of the (rgb, mask) pair (a frame still being drawn, see
        :class:`viptl.backends.mujoco.frames.FrameThread`): the observation then has no frame, and
        :meth:`rollout` waits for it.
        """
        position = np.array(position, dtype=float)
        self.positions.append(position)
        rgb = mask = None
        if frame is not None:
            if isinstance(frame, Future):
                stored = (frame, None)  # rollout() puts the drawn (rgb, mask) in their place
            else:
                rgb, mask = stored = frame
            self.frames.append(stored[0])
            self.masks.append(stored[1])
            self.frame_times.append(frame_time)
        return Observation(time=self.step * self.control_dt, ee_position=position, frame=rgb, agent_mask=mask)

    def rollout(self, image_size: int, sim_warnings: dict[str, int], final_state: np.ndarray | None) -> Rollout:
        """The finished episode as a :class:`~viptl.core.types.Rollout` (frames (F, S, S, 3); none: (0, S, S, 3))."""
        for i, frame in enumerate(self.frames):
            if isinstance(frame, Future):
                self.frames[i], self.masks[i] = frame.result()
        size = image_size
        return Rollout(
            ee_positions=np.array(self.positions),
            dt=self.control_dt,
            frames=np.stack(self.frames) if self.frames else np.zeros((0, size, size, 3), np.uint8),
            agent_masks=_stacked_masks(self.masks, size),
            frame_times=np.array(self.frame_times, dtype=float),
            sim_warnings=sim_warnings,
            reference=np.array(self.targets),
            initial_object_state=self.initial_state,
            final_object_state=final_state,
        )


def _stacked_masks(masks: list[np.ndarray | None], size: int) -> np.ndarray | None:
    """(F, S, S) bool agent masks of an episode's frames; None when its frames were drawn without them."""
    if not masks:
        return np.zeros((0, size, size), bool)
    if any(m is None for m in masks):
        return None
    return np.stack(masks)


def control_reference(trajectory: Trajectory, control_dt: float) -> np.ndarray:
    """(n, 3) the trajectory's positions at every control step 0, control_dt, ... <= its duration
    (linear interpolation).

    Raises:
        ValueError: positions are not (T >= 2, 3) or not finite.
    """
    positions = np.asarray(trajectory.positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] != 3 or len(positions) < 2:
        raise ValueError(f"A trajectory needs positions of shape (T>=2, 3), got {positions.shape}.")
    if not np.all(np.isfinite(positions)):
        raise ValueError("The trajectory contains NaN or infinite positions.")
    n_control = int(np.floor(trajectory.duration / control_dt + 1e-9)) + 1
    t_control = np.arange(n_control) * control_dt
    return np.stack([np.interp(t_control, trajectory.times, positions[:, k]) for k in range(3)], axis=1)


class Backend(abc.ABC):
    """Executes end-effector motion on a (simulated or real) robot, one control step at a time.

    Attributes every backend sets:
        fps: frame rate of the episodes' videos (frames per second).
        max_speed: bound on the end-effector speed (m/s); every step's command is clipped to it.
        control_dt: control period (s); one :meth:`step` lasts this long.
    """

    fps: float
    max_speed: float
    control_dt: float
    box: tuple[np.ndarray, np.ndarray] | None = None
    """(low, high) (3,) metres the backend keeps the tool in when narrower than the task's workspace (a
    real robot's calibrated safety box); None: the task's workspace. Plans are made to respect it."""
    deterministic: bool = False
    """Whether executing a trajectory always gives the same rollout, bit for bit (a simulator that resets its
    scene before every episode). A run then reuses the rollout of a trajectory it executed before
    (:mod:`viptl.run.executions`); a real arm, or one simulated with latency, is not."""

    @staticmethod
    def check_config(section) -> None:
        """Raise a clear error if the backend's config section cannot work (e.g. a missing driver), cheaply,
        before the run builds anything. Nothing by default."""

    @abc.abstractmethod
    def begin_episode(self, start: np.ndarray) -> Observation:
        """Reset the scene, move the end effector to ``start`` (3,) metres at bounded speed and settle.

        Returns the observation at t = 0 (with the first frame when the backend renders).
        """

    @abc.abstractmethod
    def step(self, target: np.ndarray) -> Observation:
        """Command one control period toward ``target`` (3,) metres (speed-bounded, kept in the workspace).

        Raises:
            RuntimeError: no episode has begun.
            ValueError: ``target`` is not a finite (3,) vector.
        """

    @abc.abstractmethod
    def end_episode(self) -> Rollout:
        """End the episode; its rollout: positions at every step, frames, masks, commands, object states.

        ``Rollout.reference`` holds the start and then each step's commanded target.
        """

    def execute(self, trajectory: Trajectory) -> Rollout:
        """Move to the trajectory's start, then track it (one step per control period); its rollout."""
        reference = control_reference(trajectory, self.control_dt)
        self.begin_episode(reference[0])
        for target in reference[1:]:
            self.step(target)
        return self.end_episode()

    def close(self) -> None:
        """Release renderers, connections and other resources (idempotent)."""

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
