"""The method-independent evaluation score.

Every trial of every method is scored the same way, from the executed end-effector trajectory
alone:

    d     = mean_t || p_R'(t) - p_E(t) ||_1          (metres; p_R' resampled to len(p_E))
    d_0   = mean_t || home      - p_E(t) ||_1          (standing still at the start)
    score = clip(1 - d / d_0, 0, 1)

so 1 is the exemplary motion itself and 0 is no better than standing still at the home position.
The map is linear in d, fixed per task (d_0 depends only on the task) and documented here so a
score can be recomputed from ``trials.csv`` and the task alone.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def resample(positions: np.ndarray, length: int) -> np.ndarray:
    """Resample a trajectory (T, D) to ``length`` samples at equal fractions of its progress.

    Linear interpolation over the normalised time [0, 1]; the first and last samples are kept.
    """
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or len(positions) < 1:
        raise ValueError(f"Expected positions of shape (T, D) with T >= 1, got {positions.shape}.")
    if length < 1:
        raise ValueError(f"Cannot resample to {length} samples.")
    if len(positions) == 1:
        return np.repeat(positions, length, axis=0)
    src = np.linspace(0.0, 1.0, len(positions))
    dst = np.linspace(0.0, 1.0, length)
    return np.stack([np.interp(dst, src, positions[:, k]) for k in range(positions.shape[1])], axis=1)


def l1_distance(executed: np.ndarray, exemplary: np.ndarray) -> float:
    """Mean over time of the L1 norm between ``executed`` (T, D), resampled, and ``exemplary`` (T_E, D). Metres."""
    exemplary = np.asarray(exemplary, dtype=float)
    executed = resample(executed, len(exemplary))
    if executed.shape != exemplary.shape:
        raise ValueError(f"Dimension mismatch: executed {executed.shape} vs exemplary {exemplary.shape}.")
    return float(np.abs(executed - exemplary).sum(axis=1).mean())


@dataclass(frozen=True)
class Score:
    """A trial's evaluation: ``score`` in [0, 1], the distance ``distance`` and reference ``reference`` (m)."""

    score: float
    distance: float
    reference: float

    @property
    def unclipped(self) -> float:
        """1 - d / d_0 before clipping: negative when worse than standing still."""
        return 1.0 - self.distance / self.reference


def score_trajectory(executed: np.ndarray, exemplary: np.ndarray, home: np.ndarray) -> Score:
    """Score an executed end-effector trajectory (T, 3) against the exemplary one (T_E, 3).

    Args:
        executed: executed positions in metres, any length T >= 1.
        exemplary: the hidden exemplary positions in metres.
        home: (3,) the start position; standing still there scores 0.
    """
    exemplary = np.asarray(exemplary, dtype=float)
    still = np.broadcast_to(np.asarray(home, dtype=float), exemplary.shape)
    reference = l1_distance(still, exemplary)
    if reference <= 0:
        raise ValueError("The exemplary trajectory never leaves the home position: the score is undefined.")
    distance = l1_distance(executed, exemplary)
    return Score(score=float(np.clip(1.0 - distance / reference, 0.0, 1.0)), distance=distance, reference=reference)
