"""What the imagined warm start reads from a run: robot play, its keypoints and the demo's period.

Kept out of the optimiser so that :mod:`viptl.optimizers` never touches the data or the cache:
the experiment hands the ``viptl`` optimizer a :class:`WarmStartSource`, which loads the inputs
when the optimizer asks for them (other optimizers never do, so they cost nothing).
"""

from __future__ import annotations

from omegaconf import DictConfig

from viptl.data.demo import Demo
from viptl.data.store import load_play
from viptl.optimizers.imagined import WarmStartData
from viptl.perception.store import KeypointModelSource, load_play_keypoints
from viptl.periodicity.estimator import PeriodEstimate, single_period_clip
from viptl.tasks.base import Task


class WarmStartSource:
    """Builds :class:`WarmStartData` on call: cached robot play, its cached keypoints, V_H*'s keypoints.

    Args:
        cfg: the run's config (play, backend, perception, paths).
        task: the task.
        demo: the human demonstration.
        periods: the demo's period estimate; V_H* is its first period.
        keypoints: the run's keypoint model source.
    """

    def __init__(self, cfg: DictConfig, task: Task, demo: Demo, periods: PeriodEstimate, keypoints: KeypointModelSource) -> None:
        self._cfg, self._task, self._demo, self._periods, self._keypoints = cfg, task, demo, periods, keypoints

    def __call__(self) -> WarmStartData:
        detector = self._keypoints.get()
        play = load_play(self._cfg, self._task, "robot")
        if play.ee_positions is None:
            raise ValueError("The robot play data has no end-effector positions; it cannot be stitched into trajectories.")
        clip = self._demo.video.frames[single_period_clip(len(self._demo.video), self._periods)]
        return WarmStartData(
            ee_positions=play.ee_positions,
            episode=play.episode,
            play_keypoints=load_play_keypoints(self._cfg, self._task, "robot", detector),
            clip_keypoints=detector(clip),
        )
