"""The backend interface: execute an end-effector trajectory, return what was observed."""

from __future__ import annotations

import abc

from viptl.types import Rollout, Trajectory


class Backend(abc.ABC):
    """Executes end-effector reference trajectories on a (simulated or real) robot.

    Attributes every backend sets:
        fps: frame rate of the rollouts' videos (frames per second).
        max_speed: bound on the end-effector speed (m/s); trajectory generators stay below it.
        control_dt: control period (s); rollouts record positions at this period.
    """

    fps: float
    max_speed: float
    control_dt: float

    @abc.abstractmethod
    def execute(self, trajectory: Trajectory) -> Rollout:
        """Move to the trajectory's start, then track it; return positions, frames and masks."""

    def close(self) -> None:
        """Release renderers, connections and other resources (idempotent)."""

    def __enter__(self) -> "Backend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
