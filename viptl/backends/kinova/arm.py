"""The arm interface the Kinova backend drives: send a Cartesian twist, read the tool pose, stop.

Everything the control loop needs from a robot is these calls, so the loop, the safety layer
and the watchdog are tested against a simulated arm, and the Kortex adapter
(:mod:`viptl.backends.kinova.kortex`) is the only code that talks to the hardware.

Units: positions in metres, linear velocities in m/s, in the robot's base frame; times in
seconds of :func:`time.monotonic` (or of the simulated arm's own clock).
"""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ToolPose:
    """A feedback sample: the tool's position (3,) m in the base frame, and when it was measured (s)."""

    position: np.ndarray
    stamp: float


class Arm(abc.ABC):
    """A robot arm under Cartesian velocity control.

    A twist persists until the next one or :meth:`stop` (as on the Kinova Gen3), so the caller
    must keep sending and must stop.
    """

    @abc.abstractmethod
    def send_twist(self, linear: np.ndarray) -> None:
        """Command the tool's linear velocity (3,) m/s in the base frame (angular velocity zero)."""

    @abc.abstractmethod
    def read_pose(self) -> ToolPose:
        """The latest tool pose feedback."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop the arm now (zero twist)."""

    def now(self) -> float:
        """The arm's clock, seconds (wall-clock monotonic time for a real arm)."""
        import time

        return time.monotonic()

    def wait_until(self, t: float) -> None:
        """Block until the arm's clock reads ``t`` (a real arm sleeps; a simulated one advances)."""
        import time

        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def close(self) -> None:
        """Stop and release the connection (idempotent)."""
        self.stop()
