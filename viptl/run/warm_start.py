"""What methods that learn from play read from a run: robot play, its keypoints, the demo's keypoints and period.

The imagined warm start (``optimizer=viptl``, ``viptl_paper``), Direct Imitation
(``optimizer=direct``) and MBIL (``optimizer=mbil``) all read their inputs through a
:class:`WarmStartSource`.

The period reaches the optimizer in robot-play frames (``WarmStartData.period_frames``), which
sets the imagined trajectories' time scale (``optimizer.imagined.segment_steps=null``).

Kept out of the optimiser so that :mod:`viptl.methods` never touches the data or the cache:
the experiment hands a method that asks for ``warm_start`` a :class:`WarmStartSource`, which loads
the inputs when the method calls it (other methods never do, so they cost nothing).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from viptl.artifacts.chain import Artifacts, KeypointModelSource
from viptl.data.demo import Demo
from viptl.methods.warm_start import DemoCycles, WarmStartData
from viptl.periodicity.base import PeriodEstimate, single_period_clip


class WarmStartSource:
    """Builds :class:`WarmStartData` on call: cached robot play, its cached keypoints, V_H*'s keypoints.

    Args:
        artifacts: the run's artefact chain (robot play and its keypoints).
        demo: the human demonstration.
        periods: the demo's period estimate; V_H* is its single-period clip (:func:`single_period_clip`).
        keypoints: the run's keypoint model source.
        onset: the policy's onset, periods (read from the demo; :class:`DemoCycles`).
    """

    def __init__(
        self,
        artifacts: Artifacts,
        demo: Demo,
        periods: PeriodEstimate,
        keypoints: KeypointModelSource,
        onset: float = 0.0,
    ) -> None:
        self._artifacts, self._demo, self._periods, self._keypoints = artifacts, demo, periods, keypoints
        self._onset = float(onset)
        self._demo_keypoints: np.ndarray | None = None

    def __call__(self, play_sets: int = 1) -> WarmStartData:
        """The warm start's inputs; ``play_sets`` > 1 adds as many more stretches of robot play.

        Set k >= 1 is the config's play generated with ``play.seed + k`` (cached like the first);
        its keypoints come from the same keypoint model, trained on the config's play only.
        Episodes stay apart (set k's episode ids follow set k - 1's).
        """
        return self._data(self._play_seeds(play_sets))

    def fitted_regressor(self, settings: dict, play_sets: int, fit: Callable[[], dict]) -> dict:
        """The state of a keypoint -> position network fitted on ``play_sets`` stretches of robot play: ``fit()``'s,
        computed once per play, model and ``settings`` and cached (:meth:`Artifacts.regressor`)."""
        return self._artifacts.regressor(settings, self._play_seeds(play_sets), fit)

    def _play_seeds(self, play_sets: int) -> list[int | None]:
        """The play seed of each of ``play_sets`` stretches of robot play (None: the config's play)."""
        if int(play_sets) != play_sets or play_sets < 1:
            raise ValueError(
                f"play_sets must be an integer >= 1 (how many stretches of robot play), got {play_sets!r}."
            )
        base = self._artifacts.keys.play_seed
        return [None if k == 0 else base + k for k in range(int(play_sets))]

    def _data(self, play_seeds: list[int | None]) -> WarmStartData:
        detector = self._keypoints.get()
        positions, episodes, keypoints = [], [], []
        for seed in play_seeds:
            play = self._artifacts.play_tracks("robot", seed)
            if play.ee_positions is None:
                raise ValueError(
                    "The robot play data has no end-effector positions; it cannot be stitched into trajectories."
                )
            offset = 0 if not episodes else int(episodes[-1].max()) + 1
            positions.append(play.ee_positions)
            episodes.append(play.episode + offset)
            keypoints.append(self._artifacts.play_keypoints(detector, "robot", seed))
        frames = self._demo.video.frames
        cut = single_period_clip(len(frames), self._periods)
        whole = self.demo_keypoints()
        cycles = DemoCycles(
            whole, self._periods.period_frames, self._periods.first_frame, self._periods.stop_frame, self._onset
        )
        return WarmStartData(
            ee_positions=np.concatenate(positions),
            episode=np.concatenate(episodes),
            play_keypoints=np.concatenate(keypoints),
            clip_keypoints=whole[cut],
            period_frames=play_period_frames(self._periods, self._demo.video.fps, play.fps),
            closing_keypoints=whole[cut.stop] if cut.stop < len(frames) else None,
            demo_cycles=cycles,
        )

    def demo_keypoints(self) -> np.ndarray:
        """(F_H, K, 2) keypoints in [0, 1] of every frame of the whole demo (all its periods; detected once)."""
        if self._demo_keypoints is None:
            self._demo_keypoints = self._keypoints.get()(self._demo.video.frames)
        return self._demo_keypoints


def play_period_frames(periods: PeriodEstimate, demo_fps: float, play_fps: float) -> float:
    """P, the demo's estimated period in robot-play frames: period (s) x play fps (frames/s).

    Args:
        periods: the demo's period estimate (its ``period_frames`` are demo frames).
        demo_fps: the demo video's frame rate, frames/s.
        play_fps: the robot play video's frame rate, frames/s.
    """
    return periods.period_s(demo_fps) * play_fps
