"""The backend interface: a robot that is commanded one control step at a time and observed.

An **episode** is ``begin_episode(start)`` (reset the scene, move to ``start`` at bounded speed,
settle: t = 0), then ``step(target)`` once per control period, then ``end_episode()``, which
returns everything observed as a :class:`~viptl.types.Rollout`. Every ``step`` returns an
:class:`Observation`: the end effector's position and, when a camera frame is due (every
``1 / fps`` seconds from t = 0), the frame and the agent mask. Closed-loop controllers
(:mod:`viptl.controllers`) drive a backend through these calls; :meth:`Backend.execute` tracks a
whole reference trajectory through the same calls, so an open-loop trial and a closed-loop one
are recorded the same way, and a real robot implements the three calls once for both.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from viptl.types import Rollout, Trajectory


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


def control_reference(trajectory: Trajectory, control_dt: float) -> np.ndarray:
    """(n, 3) the trajectory's positions at every control step 0, control_dt, ... <= its duration (linear interpolation).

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
