"""The task frame and the robot's base frame: where a task's coordinates are on the real table.

viptl's tasks, waypoints, trajectories and play regions are in the *task frame*: the simulated
scene's coordinates, metres, z up. The arm takes twists and reports its tool in its *base frame*.
:class:`TaskFrame` is the rigid transform between them, ``p_base = R p_task + t``, measured once
for a setup (the tool jogged to the task frame's origin and to a point along its x axis, or a
hand-eye calibration) and given as ``backend.task_to_base``: a 4 x 4 homogeneous matrix as 16
numbers (row-major) or the path of a ``.npy`` file holding it. The Kinova backend speaks the task
frame to the rest of viptl and the base frame to the arm; its safety box is in the base frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

ORTHONORMAL_TOL = 1e-6
"""How far R^T R may be from the identity (per entry) for R to count as a rotation."""


@dataclass(frozen=True)
class TaskFrame:
    """``p_base = rotation @ p_task + translation``: a rigid transform (a rotation, no scaling or mirror).

    Attributes:
        rotation: (3, 3) orthonormal, determinant +1.
        translation: (3,) metres: the task frame's origin in the base frame.
    """

    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        rotation = np.asarray(self.rotation, dtype=float)
        translation = np.asarray(self.translation, dtype=float).reshape(-1)
        if rotation.shape != (3, 3) or translation.shape != (3,) or not np.all(np.isfinite(rotation)):
            raise ValueError(f"A task frame needs a (3, 3) rotation and a (3,) translation, got {rotation.shape}.")
        if not np.all(np.isfinite(translation)):
            raise ValueError(f"The task frame's translation must be finite metres, got {translation.tolist()}.")
        if np.abs(rotation.T @ rotation - np.eye(3)).max() > ORTHONORMAL_TOL or np.linalg.det(rotation) < 0:
            raise ValueError(
                "backend.task_to_base must be a rigid transform: its 3 x 3 block a rotation (orthonormal, "
                f"determinant +1), got {np.round(rotation, 4).tolist()} (determinant {np.linalg.det(rotation):.4f}). "
                "Check the calibration: no scaling, no mirroring, rows and columns of unit length."
            )
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "translation", translation)

    @classmethod
    def identity(cls) -> TaskFrame:
        """The task frame is the base frame (the dry run's simulated arm)."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_config(cls, value) -> TaskFrame:
        """The frame of ``backend.task_to_base``: 16 numbers (a 4 x 4 matrix, row-major) or a ``.npy`` path.

        Raises:
            ValueError: naming what is wrong and what to give instead.
        """
        if isinstance(value, (str, Path)):
            path = Path(value).expanduser()
            if not path.is_file():
                raise ValueError(f"backend.task_to_base={value}: no such file (a .npy holding the 4 x 4 transform).")
            matrix = np.load(path)
        else:
            matrix = np.asarray(list(value), dtype=float)
        matrix = np.asarray(matrix, dtype=float)
        if matrix.size != 16:
            raise ValueError(
                f"backend.task_to_base must be a 4 x 4 homogeneous matrix (16 numbers, row-major, or a .npy of it), "
                f"got {matrix.size} number(s)."
            )
        matrix = matrix.reshape(4, 4)
        if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0]):
            raise ValueError(f"backend.task_to_base's last row must be [0, 0, 0, 1], got {matrix[3].tolist()}.")
        return cls(matrix[:3, :3], matrix[:3, 3])

    @property
    def is_identity(self) -> bool:
        return bool(np.allclose(self.rotation, np.eye(3)) and np.allclose(self.translation, 0.0))

    def to_base(self, points: np.ndarray) -> np.ndarray:
        """Positions (..., 3) from the task frame to the base frame, metres."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def to_task(self, points: np.ndarray) -> np.ndarray:
        """Positions (..., 3) from the base frame to the task frame, metres."""
        return (np.asarray(points, dtype=float) - self.translation) @ self.rotation

    def box_to_base(self, low: np.ndarray, high: np.ndarray) -> np.ndarray:
        """(8, 3) the corners of the task-frame box [low, high], in the base frame."""
        low, high = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
        corners = np.array([[(low, high)[(i >> axis) & 1][axis] for axis in range(3)] for i in range(8)])
        return self.to_base(corners)
