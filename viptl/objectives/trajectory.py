"""The oracle objective: the evaluation score itself, read from the hidden exemplary trajectory.

It is an upper-bound reference for the video-based objectives, not a method: it reads what
only the evaluation may read.
"""

from __future__ import annotations

from viptl.metrics import score_trajectory
from viptl.objectives.base import Objective
from viptl.tasks.base import Task
from viptl.types import Rollout


class TrajectoryObjective(Objective):
    """Value = 1 - d / d_0, the score before clipping (see ``viptl.metrics``).

    Unclipped so the optimiser still sees a slope among trials worse than standing still.

    Args:
        task: the task whose exemplary trajectory is the target.
        dt: sampling period in seconds of the exemplary trajectory used for the comparison.
        demo, keypoints, n_rep: unused (every objective is given them; this one reads no video and
            compares against the task's own number of periods).
    """

    def __init__(self, task: Task, demo: object = None, keypoints: object = None, n_rep: int | None = None, dt: float = 0.01) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be positive (seconds), got {dt}.")
        self.task = task
        self._exemplary = task.exemplary_trajectory(dt).positions

    def __call__(self, rollout: Rollout) -> float:
        return score_trajectory(rollout.ee_positions, self._exemplary, self.task.home).unclipped
