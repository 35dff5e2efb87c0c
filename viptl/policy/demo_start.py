"""Whether the demo starts as the robot's scene does: the policy's approach read from the demo.

A task whose skills blend from home onto their motion (``task.approach`` > 0, the rope: the held
rope is dragged by any unrecorded move before t = 0) assumes that the demonstrator started there
too, the scene as it is at rest. A person who starts filming mid-cycle moved the scene off camera
first, as a skill without an approach does; blending from home then spends the approach far from
what the demo shows. :func:`read_demo_start` tells the two apart on the method's own view, the
keypoints:

    distance  = || k_demo(first frame) - k_rest ||_1
    excursion = mean over the demo's first counted cycle of || k(t) - mean_cycle k ||_1

``k_rest`` is the scene as the robot starts it: the median keypoints of the first frames of the
robot's play episodes (every episode starts from the reset scene, the robot at home). The demo
starts at rest when ``distance < excursion``: its first frame differs from the resting scene by
less than the frames of the motion it starts with differ from their centre, a difference that
motion alone accounts for. A first frame further away shows a scene already changed. The first
cycle is the scale, not the later ones: a scene that changes as the task goes on (a rope winding
onto a spool, its coil then barely moving) keeps moving less, and the demo's start is compared
with the motion it begins. Only the demo and the play data are read (never the hidden exemplary
motion).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from viptl.periodicity.base import PeriodEstimate
from viptl.policy.onset import cycle_excursions

__all__ = ["DemoStart", "read_demo_start", "rest_keypoints"]


def rest_keypoints(play_keypoints: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """(K, 2) keypoints of the scene at rest: the median over play episodes of each episode's first frame.

    Args:
        play_keypoints: (F, K, 2) keypoints of every frame of the robot's play.
        episode: (F,) episode index of every play frame (the scene is reset between episodes).
    """
    play_keypoints = np.asarray(play_keypoints, dtype=float)
    episode = np.asarray(episode)
    if play_keypoints.ndim != 3 or play_keypoints.shape[-1] != 2 or len(play_keypoints) == 0:
        raise ValueError(f"play_keypoints must be (F >= 1, K, 2), got shape {play_keypoints.shape}.")
    if episode.shape != (len(play_keypoints),):
        raise ValueError(
            f"episode must give one index per play frame ({len(play_keypoints)}), got shape {episode.shape}."
        )
    first = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
    return np.median(play_keypoints[first], axis=0)


@dataclass(frozen=True)
class DemoStart:
    """What :func:`read_demo_start` found.

    Attributes:
        at_rest: whether the demo's first frame shows the scene as the robot starts it; None when
            the demo has no whole counted cycle or its keypoints do not move (nothing to compare with).
        distance: L1 distance of the first frame's keypoints from the resting scene's (keypoint units:
            image fractions summed over keypoints and both coordinates).
        excursion: the first counted cycle's excursion about its centre, the same units (None without a cycle).
    """

    at_rest: bool | None
    distance: float
    excursion: float | None

    def record(self) -> dict:
        """A JSON-ready dict of the reading."""
        return {
            "starts_at_rest": self.at_rest,
            "first_frame_distance": self.distance,
            "motion_excursion": self.excursion,
        }


def read_demo_start(keypoints: np.ndarray, rest: np.ndarray, periods: PeriodEstimate) -> DemoStart:
    """Whether the demo starts at rest (module doc).

    Args:
        keypoints: (F, K, 2) keypoints of every demo frame.
        rest: (K, 2) keypoints of the scene at rest (:func:`rest_keypoints`).
        periods: the demo's period estimate (demo frames).
    """
    keypoints = np.asarray(keypoints, dtype=float)
    rest = np.asarray(rest, dtype=float)
    _, excursions = cycle_excursions(keypoints, periods)
    if rest.shape != keypoints.shape[1:]:
        raise ValueError(f"rest must be ({keypoints.shape[1]}, 2) keypoints like the demo's, got shape {rest.shape}.")
    distance = float(np.abs(keypoints[0] - rest).sum())
    if not excursions:
        return DemoStart(at_rest=None, distance=distance, excursion=None)
    excursion = excursions[0]
    if excursion <= 1e-9:
        return DemoStart(at_rest=None, distance=distance, excursion=excursion)
    return DemoStart(at_rest=distance < excursion, distance=distance, excursion=excursion)
