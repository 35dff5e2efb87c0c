"""The keypoint objective: how far the robot video's object keypoints are from the demo's.

D(V_H, V_R) = mean over N_s time-aligned frames and over the K keypoints of the L1 distance
|dx| + |dy| between keypoint coordinates normalised to [0, 1] (fractions of the image width and
height). Frames are aligned by fraction of progress: N_s frames at equal fractions of each
video, first frame to last. N_s = ``samples_per_period`` * n_rep (10 n_rep in the paper). The
optimiser maximises -D, so the best value is 0 (identical keypoint tracks).
"""

from __future__ import annotations

import numpy as np

from viptl.data.demo import Demo
from viptl.objectives.base import CompositeForm, Objective
from viptl.perception.detector import KeypointDetector
from viptl.tasks.base import Task
from viptl.types import Rollout


def progress_indices(n_frames: int, n_samples: int) -> np.ndarray:
    """(n_samples,) frame indices at equal fractions of progress 0 ... 1 through ``n_frames`` frames."""
    if n_frames < 1:
        raise ValueError("A video with no frames has no keypoints to compare.")
    if n_samples < 2:
        raise ValueError(f"Need at least 2 samples to align two videos, got {n_samples}.")
    return np.rint(np.linspace(0.0, n_frames - 1, n_samples)).astype(int)


def keypoint_distance(keypoints_a: np.ndarray, keypoints_b: np.ndarray, n_samples: int) -> float:
    """D between two keypoint tracks (F_a, K, 2) and (F_b, K, 2) in [0, 1]: see the module docstring.

    Returns the mean L1 distance, in units of the image side (0 for identical tracks; at most 2).
    """
    a, b = np.asarray(keypoints_a, dtype=float), np.asarray(keypoints_b, dtype=float)
    if a.ndim != 3 or b.ndim != 3 or a.shape[1:] != b.shape[1:] or a.shape[2] != 2:
        raise ValueError(f"Keypoint tracks must be (F, K, 2) with the same K, got {a.shape} and {b.shape}.")
    sa = a[progress_indices(len(a), n_samples)]
    sb = b[progress_indices(len(b), n_samples)]
    return float(np.abs(sa - sb).sum(axis=-1).mean())


class KeypointObjective(Objective):
    """Value = -D(demo, execution) on the keypoints of a trained model (the method's objective).

    Args:
        task: the task.
        demo: the human demonstration video.
        keypoints: a source of the keypoint model (``get()`` -> KeypointDetector), loaded on first use.
        samples_per_period: N_s / n_rep.
        n_rep: periods in the demo (the periodicity estimate, passed by the experiment); None
            uses ``task.n_periods``.
    """

    def __init__(self, task: Task, demo: Demo, keypoints, samples_per_period: int = 10, n_rep: int | None = None) -> None:
        if samples_per_period < 1:
            raise ValueError(f"objective.samples_per_period must be >= 1, got {samples_per_period}.")
        if n_rep is not None and n_rep < 1:
            raise ValueError(f"n_rep must be >= 1 (periods in the demo) or None, got {n_rep}.")
        if demo is None or keypoints is None:
            raise ValueError("The keypoint objective needs the demo video and a keypoint model.")
        self.task = task
        self.n_rep = int(task.n_periods if n_rep is None else n_rep)
        self.n_samples = max(2, samples_per_period * self.n_rep)
        self.detector: KeypointDetector = keypoints.get() if hasattr(keypoints, "get") else keypoints
        self.demo_keypoints = self.detector(demo.video.frames)  # (F_H, K, 2)
        demo_samples = self.demo_keypoints[progress_indices(len(self.demo_keypoints), self.n_samples)]
        # D = sum |robot - demo| / (N_s K) over the sampled coordinates: the features are the robot's.
        self.form = CompositeForm(target=demo_samples.reshape(-1), offset=0.0, weight=1.0 / (self.n_samples * demo_samples.shape[1]))

    def __call__(self, rollout: Rollout) -> float:
        if len(rollout.frames) == 0:
            raise ValueError("The keypoint objective needs the execution's frames: set backend.render=true.")
        robot = self.detector(rollout.frames)
        self.last_keypoints = robot
        self.last_features = np.asarray(robot, dtype=float)[progress_indices(len(robot), self.n_samples)].reshape(-1)
        return -keypoint_distance(self.demo_keypoints, robot, self.n_samples)
