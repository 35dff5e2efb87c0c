"""The keypoint objective: how far the robot video's object keypoints are from the demo's.

D(V_H, V_R) = mean over N_s time-aligned frames and over the K keypoints of the L1 distance
|dx| + |dy| between keypoint coordinates normalised to [0, 1] (fractions of the image width and
height). N_s = ``samples_per_period`` * n_rep (10 n_rep in the paper). The optimiser maximises
-D, so the best value is 0 (identical keypoint tracks).

How the two videos are aligned (``alignment``):

- ``"period"`` (default, the method's): by phase. The N_s samples are at equal phases phi in
  [0, Phi] periods from each video's first frame: demo frame ``phi * P_H`` (P_H: the demo's
  estimated period in frames, ``period_frames``) and robot time ``phi * task.period_s`` (the
  rollout's frame times), keypoints interpolated linearly between the two nearest frames.
  Phi = min(n_rep, (F_H - 1) / P_H): as many periods as the demo video shows. A video of whole
  periods sampled at its frame rate ends up to one frame before its last period does (a 7.68 s
  demo at 10 fps has its last frame at 7.6 s: 98.9 % of the way), while the robot's video holds
  the end; aligning the two by frame fraction then asks the robot to lag the demonstrator by up
  to 1.1 % of the motion, 0.044 of a period at the end of four, and ranks the motion that
  imitates the demo exactly below ones that lag it.
- ``"progress"`` (the paper's; the preset ``objective=keypoint_paper``): at equal fractions of
  progress through each video, first frame to last (nearest frames).
"""

from __future__ import annotations

import numpy as np

from viptl.core.types import Rollout
from viptl.data.demo import Demo
from viptl.objectives.base import CompositeForm, Objective
from viptl.perception.detector import KeypointDetector
from viptl.tasks.base import Task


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


def interpolate_frames(track: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """A per-frame track (F, ...) (keypoints (F, K, 2), positions (F, 3)) at fractional frame ``positions`` (S,):
    (S, ...), linear between neighbours, clamped to [0, F - 1]."""
    track = np.asarray(track, dtype=float)
    positions = np.clip(np.asarray(positions, dtype=float), 0.0, len(track) - 1)
    low = np.floor(positions).astype(int)
    high = np.minimum(low + 1, len(track) - 1)
    weight = (positions - low).reshape(-1, *([1] * (track.ndim - 1)))
    return (1.0 - weight) * track[low] + weight * track[high]


class KeypointObjective(Objective):
    """Value = -D(demo, execution) on the keypoints of a trained model (the method's objective).

    Args:
        task: the task.
        demo: the human demonstration video.
        keypoints: a source of the keypoint model (``get()`` -> KeypointDetector), loaded on first use.
        samples_per_period: N_s / n_rep.
        n_rep: periods in the demo (the periodicity estimate, passed by the experiment); None
            uses ``task.n_periods``.
        period_frames: the demo's estimated period, demo frames (passed by the experiment); None
            takes the demo video as n_rep whole periods, (F_H - 1) / n_rep frames each.
        alignment: "period" (by phase at the estimated period) or "progress" (the paper's, by
            frame fraction); see the module docstring.
    """

    def __init__(
        self,
        task: Task,
        demo: Demo,
        keypoints,
        samples_per_period: int = 10,
        n_rep: int | None = None,
        period_frames: float | None = None,
        alignment: str = "period",
    ) -> None:
        if samples_per_period < 1:
            raise ValueError(f"objective.samples_per_period must be >= 1, got {samples_per_period}.")
        if n_rep is not None and n_rep < 1:
            raise ValueError(f"n_rep must be >= 1 (periods in the demo) or None, got {n_rep}.")
        if demo is None or keypoints is None:
            raise ValueError("The keypoint objective needs the demo video and a keypoint model.")
        if alignment not in ("period", "progress"):
            raise ValueError(f"objective.alignment must be 'period' or 'progress', got {alignment!r}.")
        if period_frames is not None and not (np.isfinite(period_frames) and period_frames > 0):
            raise ValueError(f"period_frames must be a positive number of demo frames, got {period_frames}.")
        self.task = task
        self.alignment = alignment
        self.n_rep = int(task.n_periods if n_rep is None else n_rep)
        self.n_samples = max(2, samples_per_period * self.n_rep)
        self.detector: KeypointDetector = keypoints.get() if hasattr(keypoints, "get") else keypoints
        self.demo_keypoints = self.detector(demo.video.frames)  # (F_H, K, 2)
        last = len(self.demo_keypoints) - 1
        self.period_frames = float(last / self.n_rep if period_frames is None else period_frames)
        # Phases (periods from the first frame) of the samples, for alignment="period".
        self.phases = np.linspace(0.0, min(float(self.n_rep), last / self.period_frames), self.n_samples)
        if alignment == "period":
            demo_samples = interpolate_frames(self.demo_keypoints, self.phases * self.period_frames)
        else:
            demo_samples = self.demo_keypoints[progress_indices(len(self.demo_keypoints), self.n_samples)]
        # D = sum |robot - demo| / (N_s K) over the sampled coordinates: the features are the robot's.
        self.form = CompositeForm(
            target=demo_samples.reshape(-1), offset=0.0, weight=1.0 / (self.n_samples * demo_samples.shape[1])
        )

    def __call__(self, rollout: Rollout) -> float:
        if len(rollout.frames) == 0:
            raise ValueError("The keypoint objective needs the execution's frames: set backend.render=true.")
        robot = self.detector(rollout.frames)
        self.last_keypoints = robot
        samples = self.robot_samples(robot, rollout.frame_times)
        self.last_features = samples.reshape(-1)
        return -float(np.abs(samples.reshape(-1) - self.form.target).reshape(self.n_samples, -1, 2).sum(axis=-1).mean())

    @property
    def demo_sample_frames(self) -> np.ndarray:
        """(N_s,) the demo frames the samples are taken at (fractional with alignment="period")."""
        if self.alignment == "period":
            return self.phases * self.period_frames
        return progress_indices(len(self.demo_keypoints), self.n_samples).astype(float)

    @property
    def robot_sample_times(self) -> np.ndarray | None:
        """(N_s,) seconds into the execution of the robot's samples (alignment="period"), or None (by progress)."""
        return self.phases * self.task.period_s if self.alignment == "period" else None

    def robot_samples(self, keypoints: np.ndarray, frame_times: np.ndarray) -> np.ndarray:
        """(N_s, K, 2) the robot video's keypoints (F_R, K, 2) at the samples, its frames taken at ``frame_times``
        (F_R,) s."""
        keypoints = np.asarray(keypoints, dtype=float)
        if self.alignment == "progress":
            return keypoints[progress_indices(len(keypoints), self.n_samples)]
        times = np.asarray(frame_times, dtype=float)
        if times.shape != (len(keypoints),) or (len(times) > 1 and np.any(np.diff(times) <= 0)):
            raise ValueError(
                f"The rollout's frame_times must be ({len(keypoints)},) increasing seconds, got shape {times.shape}."
            )
        # Fractional frame of each sample's time (its phase x the period the robot runs at), past the
        # last frame clamped to it: an execution shorter than the demo's periods is compared as it ended.
        position = np.interp(self.phases * self.task.period_s, times, np.arange(len(times)), right=len(times) - 1)
        return interpolate_frames(keypoints, position)
