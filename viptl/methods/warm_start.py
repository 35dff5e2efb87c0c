"""What the methods that learn from play read from a run: the robot play, its keypoints, the demo's keypoints and
cycles.

The imagined warm start (``optimizer=viptl``, ``viptl_paper``, and ``cmaes``, ``lognei``, which start from
viptl's), Direct Imitation (``optimizer=direct``) and MBIL (``optimizer=mbil``) take a
:class:`WarmStartData`; the run builds it
(:class:`viptl.run.warm_start.WarmStartSource`) only for a method that asks for ``warm_start``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class DemoCycles:
    """The whole demo's keypoints and where its cycles lie in it, for fits over every period.

    Attributes:
        keypoints: (F_H, K, 2) keypoints of every demo frame, in [0, 1].
        period_frames: the estimated period, demo frames (sub-frame precision).
        first_frame: the repeating part's first frame: phase 0 of the first counted cycle.
        stop_frame: one past the repeating part's last frame (None: the end of the video).
        onset: how long the demonstrator's motion grows from rest, periods (the policy's onset read
            from the demo; 0: none).
    """

    keypoints: np.ndarray
    period_frames: float
    first_frame: int = 0
    stop_frame: int | None = None
    onset: float = 0.0

    def __post_init__(self) -> None:
        if self.keypoints.ndim != 3 or self.keypoints.shape[2] != 2:
            raise ValueError(f"DemoCycles.keypoints must be (F_H, K, 2), got {self.keypoints.shape}.")
        if not (math.isfinite(self.period_frames) and self.period_frames >= 2):
            raise ValueError(
                f"DemoCycles.period_frames must be a number of demo frames >= 2, got {self.period_frames!r}."
            )
        stop = len(self.keypoints) if self.stop_frame is None else self.stop_frame
        if not 0 <= self.first_frame < stop <= len(self.keypoints):
            raise ValueError(
                f"DemoCycles needs 0 <= first_frame < stop_frame <= {len(self.keypoints)} frames, "
                f"got {self.first_frame} "
                f"and {self.stop_frame}."
            )
        if not (math.isfinite(self.onset) and self.onset >= 0):
            raise ValueError(f"DemoCycles.onset must be a duration in periods >= 0, got {self.onset!r}.")

    def phases(self) -> np.ndarray:
        """(F_H,) every frame's phase in periods: ``(f - first_frame) / period_frames`` (negative before the
        repeating part)."""
        return (np.arange(len(self.keypoints)) - self.first_frame) / self.period_frames

    def repeating_frames(self) -> np.ndarray:
        """Indices of the frames of the repeating part, ``first_frame .. stop_frame - 1``."""
        return np.arange(self.first_frame, len(self.keypoints) if self.stop_frame is None else self.stop_frame)


@dataclass(frozen=True)
class WarmStartData:
    """What the imagined warm start reads from a run.

    Attributes:
        ee_positions: (F, 3) robot play end-effector positions in metres, one per play frame.
        episode: (F,) episode index of every play frame (segments never cross a reset).
        play_keypoints: (F, K, 2) keypoints of the robot play frames, in [0, 1].
        clip_keypoints: (P, K, 2) keypoints of the demo's single-period clip V_H*, in [0, 1].
        period_frames: the demo's period in robot-play frames (the estimated period in seconds
            times the play's frame rate; sub-frame precision), which sets T_s when
            ``segment_steps`` is derived. ``None``: the clip's length ``len(clip_keypoints)``,
            i.e. the clip is taken to be at the play's frame rate.
        closing_keypoints: (K, 2) keypoints of the frame after V_H* (the next cycle's first), or
            None when V_H* ends the video. V_H*'s P frames span P - 1 frame intervals, a period less
            one frame; with the closing frame they span the whole period, from phase 0 to 1, as the
            waypoints at progress (i - 1) / (L - 1) and the imagined videos (one period of play,
            both ends included) take it (:attr:`cycle_keypoints`).
        demo_cycles: the whole demo's keypoints and its period estimate (:class:`DemoCycles`), or
            None (then only V_H* is known).
    """

    ee_positions: np.ndarray
    episode: np.ndarray
    play_keypoints: np.ndarray
    clip_keypoints: np.ndarray
    period_frames: float | None = None
    closing_keypoints: np.ndarray | None = None
    demo_cycles: DemoCycles | None = None

    def __post_init__(self) -> None:
        f = len(self.ee_positions)
        if self.ee_positions.ndim != 2 or self.ee_positions.shape[1] != 3:
            raise ValueError(f"ee_positions must be (F, 3) metres, got {self.ee_positions.shape}.")
        if self.episode.shape != (f,) or len(self.play_keypoints) != f:
            raise ValueError(
                f"Robot play arrays disagree: {f} positions, {self.episode.shape} episode ids, "
                f"{len(self.play_keypoints)} keypoint frames."
            )
        if (
            self.play_keypoints.ndim != 3
            or self.clip_keypoints.ndim != 3
            or self.play_keypoints.shape[1:] != self.clip_keypoints.shape[1:]
        ):
            raise ValueError(
                f"Keypoints must be (F, K, 2) with the same K for play and clip, got {self.play_keypoints.shape} "
                f"and {self.clip_keypoints.shape}."
            )
        if self.closing_keypoints is not None and self.closing_keypoints.shape != self.clip_keypoints.shape[1:]:
            raise ValueError(
                f"closing_keypoints must be (K, 2) like one frame of the clip's {self.clip_keypoints.shape}, got "
                f"{self.closing_keypoints.shape}."
            )
        if self.demo_cycles is not None and self.demo_cycles.keypoints.shape[1:] != self.clip_keypoints.shape[1:]:
            raise ValueError(
                f"demo_cycles.keypoints must be (F_H, K, 2) like the clip's {self.clip_keypoints.shape}, got "
                f"{self.demo_cycles.keypoints.shape}."
            )
        if self.period_frames is not None and not (math.isfinite(self.period_frames) and self.period_frames > 0):
            raise ValueError(
                f"period_frames (the demo period in robot-play frames) must be a positive number, got "
                f"{self.period_frames!r}; pass None to use the clip's length."
            )

    @property
    def cycle_keypoints(self) -> np.ndarray:
        """(P + 1, K, 2) V_H* and its closing frame: the whole period, phase 0 to 1; (P, K, 2) V_H* when there is
        none."""
        if self.closing_keypoints is None:
            return self.clip_keypoints
        return np.concatenate([self.clip_keypoints, self.closing_keypoints[None]], axis=0)

    @property
    def play_period_frames(self) -> float:
        """P, the demo's period in robot-play frames: ``period_frames``, or the clip's length if unset."""
        return float(len(self.clip_keypoints)) if self.period_frames is None else float(self.period_frames)
