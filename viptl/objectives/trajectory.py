"""The oracle objective: the evaluation score itself, read from the hidden exemplary trajectory.

It is an upper-bound reference for the video-based objectives, not a method: it reads what
only the evaluation may read.
"""

from __future__ import annotations

import numpy as np

from viptl.core.types import Rollout
from viptl.objectives.base import CompositeForm, Objective
from viptl.score import Evaluator, resample
from viptl.tasks.base import Task


class TrajectoryObjective(Objective):
    """Value = 1 - d / d_0 against the demo's tau_E, the score before clipping (see ``viptl.score``).

    Unclipped so the optimiser still sees a slope among trials worse than standing still.

    Args:
        task: the task.
        demo: the generated demonstration whose tau_E is the target (a demo read from a video
            file has none, so this objective cannot be used with it).
        dt: sampling period in seconds of tau_E used for the comparison.
        keypoints, n_rep: unused (every objective is given them; this one reads no video).
    """

    def __init__(
        self, task: Task, demo=None, keypoints: object = None, n_rep: int | None = None, dt: float = 0.01
    ) -> None:
        if dt <= 0:
            raise ValueError(f"dt must be positive (seconds), got {dt}.")
        if demo is None or not demo.has_exemplary:
            raise ValueError(
                "objective=trajectory compares executions with the generated demo's exemplary trajectory; "
                "a demo read from a video file (demo.path) has none. Use objective=keypoint with it."
            )
        self.task = task
        self._evaluate = Evaluator.for_demo(task, demo, dt)
        exemplary = self._evaluate.exemplary
        reference = self._evaluate(np.broadcast_to(task.home, exemplary.shape)).distance  # d_0
        # 1 - d / d_0 with d = sum |p_R' - p_E| / T_E: the features are the resampled executed path.
        self.form = CompositeForm(target=exemplary.reshape(-1), offset=1.0, weight=1.0 / (len(exemplary) * reference))

    def __call__(self, rollout: Rollout) -> float:
        self.last_features = resample(rollout.ee_positions, len(self._evaluate.exemplary)).reshape(-1)
        return self._evaluate(rollout.ee_positions).unclipped
