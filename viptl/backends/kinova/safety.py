"""The real-robot safety layer: a workspace box and speed and acceleration limits, enforced in our code.

Whatever a trajectory or a controller asks for, every twist sent to the arm passes
:meth:`SafetyLimits.clip`:

1. a non-finite command becomes zero (stop);
2. the change from the previous command is limited to ``max_accel * dt`` (acceleration);
3. each component is limited so that ``position + v * dt`` stays inside the box [low, high]
   (a face is approached, never crossed; from outside the box only motion back toward it is
   allowed);
4. the speed is scaled down to ``max_speed`` (direction kept).

Steps 3 and 4 only shrink the command toward zero, so the box and the speed bound always hold;
the acceleration bound yields to them (the arm may brake harder than ``max_accel`` at a face).
A reference trajectory that leaves the box is refused before any motion
(:meth:`SafetyLimits.check_trajectory`), with what to change.

Units: metres, m/s, m/s^2, seconds; positions in the robot's base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


class UnsafeTrajectory(ValueError):
    """A reference that would take the arm out of the workspace box (refused before motion)."""


@dataclass(frozen=True)
class SafetyLimits:
    """The box the tool must stay in and the speed and acceleration it may use.

    Attributes:
        low, high: (3,) corners of the workspace box, metres (the table area plus a height band).
        max_speed: bound on the tool's linear speed, m/s.
        max_accel: bound on the change of the commanded velocity, m/s^2.
    """

    low: np.ndarray
    high: np.ndarray
    max_speed: float
    max_accel: float

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, dtype=float).reshape(-1), np.asarray(self.high, dtype=float).reshape(-1)
        if low.shape != (3,) or high.shape != (3,) or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"The workspace box needs finite (3,) corners in metres, got low={low} high={high}.")
        if np.any(low >= high):
            raise ValueError(
                f"The workspace box needs low < high on every axis, got low={low.tolist()} high={high.tolist()}."
            )
        if not (
            np.isfinite(self.max_speed) and self.max_speed > 0 and np.isfinite(self.max_accel) and self.max_accel > 0
        ):
            raise ValueError(
                f"max_speed and max_accel must be positive, got {self.max_speed} m/s and {self.max_accel} m/s^2."
            )
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def contains(self, position: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether positions (..., 3) lie inside the box (to ``tol`` metres)."""
        p = np.asarray(position, dtype=float)
        return np.all((p >= self.low - tol) & (p <= self.high + tol), axis=-1)

    def check_trajectory(self, positions: np.ndarray, dt: float) -> None:
        """Refuse a reference (T, 3) metres, sampled every ``dt`` s, that is not finite or leaves the box.

        Raises:
            UnsafeTrajectory: naming the first sample outside, by how much, and the box.
        """
        positions = np.asarray(positions, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise UnsafeTrajectory(f"A trajectory needs positions of shape (T, 3) metres, got {positions.shape}.")
        if not np.all(np.isfinite(positions)):
            raise UnsafeTrajectory("The trajectory contains NaN or infinite positions; nothing was sent to the arm.")
        outside = ~self.contains(positions)
        if np.any(outside):
            k = int(np.argmax(outside))
            over = np.maximum(self.low - positions[k], positions[k] - self.high).max()
            raise UnsafeTrajectory(
                f"The trajectory leaves the workspace box at t = {k * dt:.2f} s (sample {k} of {len(positions)}, "
                f"{1000 * over:.0f} mm outside, at {np.round(positions[k], 3).tolist()} m); "
                f"box low={self.low.tolist()} high={self.high.tolist()} (backend.workspace). "
                "Nothing was sent to the arm: keep the trajectory inside "
                "the box, or recalibrate the box if the table allows it."
            )

    def clip(self, velocity: np.ndarray, previous: np.ndarray, position: np.ndarray, dt: float) -> np.ndarray:
        """The command (3,) m/s actually sent for ``velocity``, given the previous command and the tool's position.

        See the module docstring for the order of the limits.
        """
        v = np.asarray(velocity, dtype=float).reshape(3)
        if not np.all(np.isfinite(v)):
            v = np.zeros(3)
        previous = np.nan_to_num(np.asarray(previous, dtype=float).reshape(3))
        change = v - previous
        norm = float(np.linalg.norm(change))
        if norm > self.max_accel * dt:
            v = previous + change * (self.max_accel * dt / norm)
        p = np.asarray(position, dtype=float).reshape(3)
        lower = np.minimum((self.low - p) / dt, 0.0)  # from outside the box: only back toward it
        upper = np.maximum((self.high - p) / dt, 0.0)
        v = np.clip(v, lower, upper)
        speed = float(np.linalg.norm(v))
        if speed > self.max_speed:
            v = v * (self.max_speed / speed)
        return v
