"""The arm interface the Kinova backend drives: send a Cartesian twist, read the tool pose, stop.

Everything the control loop needs from a robot is these calls, so the loop, the safety layer
and the watchdog are tested against simulated arms (:mod:`viptl.backends.kinova.simulated`),
and the Kortex adapter (:mod:`viptl.backends.kinova.kortex`) is the only code that talks to the
hardware.

Units: positions in metres, linear velocities in m/s, in the robot's base frame; times in
seconds of :func:`time.monotonic` (or of a simulated arm's own clock).
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ToolPose:
    """A feedback sample.

    Attributes:
        position: (3,) the tool's position in the base frame, metres.
        stamp: when the sample was received, seconds of the arm's clock (:meth:`Arm.now`).
        sequence: the arm's own counter of feedback samples (Kortex: the cyclic feedback's frame
            id); it advances with every new measurement, so a sample whose sequence did not advance
            is a repeat of a stale one, whatever ``stamp`` says. None: the arm has no counter (then
            ``stamp`` is its measurement time).
    """

    position: np.ndarray
    stamp: float
    sequence: int | None = None


@dataclass(frozen=True)
class ArmStatus:
    """What the arm says of itself before it may move.

    Attributes:
        ready: whether it accepts twists now (Kortex: servoing ready, no fault).
        state: its state's name (Kortex: the ``ArmState`` enum name).
        faults: the names of its active faults; empty when there is none.
    """

    ready: bool
    state: str
    faults: tuple[str, ...] = ()


class Arm(abc.ABC):
    """A robot arm under Cartesian velocity control.

    A twist persists until the next one or :meth:`stop` (as on the Kinova Gen3), so the caller
    must keep sending and must stop. ``realtime`` says whose clock :meth:`now` reads: the wall
    clock (a real arm, which moves whether or not the caller keeps up) or a simulated clock that
    only :meth:`wait_until` advances.
    """

    realtime: bool = True

    @abc.abstractmethod
    def send_twist(self, linear: np.ndarray) -> None:
        """Command the tool's linear velocity (3,) m/s in the base frame (angular velocity zero)."""

    @abc.abstractmethod
    def read_pose(self) -> ToolPose:
        """The latest tool pose feedback."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Stop the arm now (zero twist)."""

    def status(self) -> ArmStatus:
        """The arm's state and faults (read before any twist); a simulated arm is always ready."""
        return ArmStatus(ready=True, state="SIMULATED")

    def apply_limits(self, low: np.ndarray, high: np.ndarray, max_speed: float) -> None:
        """Set the box (3,) + (3,) m, base frame, and the speed bound (m/s) on the arm itself where it can
        (Kortex: protection zones around the box and the twist linear soft limit), so that a process that
        dies cannot take the arm out of them. Nothing by default (a simulated arm has no firmware)."""

    def clear_limits(self) -> None:
        """Remove what :meth:`apply_limits` set (idempotent). Nothing by default."""

    def now(self) -> float:
        """The arm's clock, seconds (wall-clock monotonic time for a real arm)."""
        return time.monotonic()

    def wait_until(self, t: float) -> None:
        """Block until the arm's clock reads ``t`` (a real arm sleeps; a simulated one advances)."""
        delay = t - time.monotonic()
        if delay > 0:
            time.sleep(delay)

    def close(self) -> None:
        """Stop and release the connection (idempotent)."""
        self.stop()
