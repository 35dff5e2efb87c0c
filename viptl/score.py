"""The method-independent evaluation score (the paper's kappa, defined here and nowhere else).

Every trial of every method is scored the same way, from the executed end-effector trajectory
alone, against the demo's exemplary trajectory tau_E = p_E:

    d     = mean_t || p_R'(t) - p_E(t) ||_1          (metres; p_R' resampled to len(p_E))
    d_0   = mean_t || home      - p_E(t) ||_1          (standing still at the start)
    score = kappa(d) = clip(1 - d / d_0, 0, 1)

so 1 is the exemplary motion itself and 0 is no better than standing still at the home position.
kappa is linear in d and fixed per demo (d_0 depends only on tau_E and the task's home).

tau_E belongs to the demonstration (the paper: "an exemplary robot trajectory that, when
executed, produces the same effect as the human demo"): for a generated demo it is the task's
exemplary motion at the demonstrator's starting phase, for the demo's true number of periods,
without the hand's jitter (:meth:`viptl.data.demo.Demo.exemplary_trajectory`). Both
trajectories are compared at equal fractions of progress, first sample to last, like the
keypoint objective compares videos, so the robot may take its own time per period but must
start where the demonstrator started and repeat as often. A demo read from a file has no tau_E,
and its executions have no score (:class:`Evaluator` returns None; ``trials.csv`` leaves the
cell empty). A score can be recomputed from ``trials.csv``'s run folder, the task and the demo.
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


class Evaluator:
    """Scores executions against one demo's tau_E (see the module docstring).

    Args:
        exemplary: tau_E, (T_E, 3) metres, or None when the demo has none (a video file).
        home: (3,) the task's home position in metres (standing still there scores 0).
    """

    def __init__(self, exemplary: np.ndarray | None, home: np.ndarray) -> None:
        self.exemplary = None if exemplary is None else np.asarray(exemplary, dtype=float)
        self.home = np.asarray(home, dtype=float)

    @classmethod
    def for_demo(cls, task, demo, dt: float) -> "Evaluator":
        """The evaluator of ``demo`` (a :class:`viptl.data.demo.Demo`) on ``task``, tau_E sampled every ``dt`` s."""
        tau = demo.exemplary_trajectory(task, dt)
        return cls(None if tau is None else tau.positions, task.home)

    @property
    def available(self) -> bool:
        """False for a demo without tau_E: nothing can be scored."""
        return self.exemplary is not None

    def __call__(self, executed: np.ndarray) -> "Score | None":
        """The :class:`Score` of executed positions (T, 3) in metres, or None without tau_E."""
        if self.exemplary is None:
            return None
        return score_trajectory(executed, self.exemplary, self.home)


def score_trajectory(executed: np.ndarray, exemplary: np.ndarray, home: np.ndarray) -> Score:
    """Score an executed end-effector trajectory (T, 3) against the exemplary one (T_E, 3).

    Args:
        executed: executed positions in metres, any length T >= 1.
        exemplary: the hidden exemplary positions tau_E in metres (the demo's, see the module docstring).
        home: (3,) the start position; standing still there scores 0.
    """
    exemplary = np.asarray(exemplary, dtype=float)
    still = np.broadcast_to(np.asarray(home, dtype=float), exemplary.shape)
    reference = l1_distance(still, exemplary)
    if reference <= 0:
        raise ValueError("The exemplary trajectory never leaves the home position: the score is undefined.")
    distance = l1_distance(executed, exemplary)
    return Score(score=float(np.clip(1.0 - distance / reference, 0.0, 1.0)), distance=distance, reference=reference)
