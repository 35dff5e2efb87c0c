"""The recorder interface the experiment calls, and the recorder that records nothing.

A recorder is built with the run folder, whether the run is resumed (a recording then adds to
what the earlier processes recorded) and the run's id. The experiment calls
:meth:`Recorder.start` once per segment (the demo, the hidden exemplary trajectory for display,
the periodicity estimate, the play data summary), :meth:`Recorder.trial` after every trial and
:meth:`Recorder.close` at the end, also when the run fails, so that what was recorded up to the
failure stays readable.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from viptl.core.types import Rollout, Video
from viptl.run.folder import TrialRecord


@dataclass(frozen=True)
class RunStart:
    """What a recorder gets before the first trial.

    Attributes:
        info: the run's identity: task, optimizer, objective (config-group option names), seed, trials.
        demo: the human demonstration video.
        demo_keypoints: (F_H, K, 2) the demo's keypoints as (x, y) fractions of the image in [0, 1],
            or None when the objective uses no keypoints.
        n_samples: N_s, the number of time-aligned frames the objective compares per execution.
        exemplary: (T, 3) the demo's exemplary end-effector trajectory tau_E in metres (display
            only); None for a demo read from a file.
        waypoint_bounds: (2, L, 3) lower and upper waypoint bounds in metres.
        periodicity: the periodicity record (``periodicity.json``).
        play: per embodiment ("robot", "human") a summary dict of the play data the run used
            (:func:`viptl.data.play.play_summary`); empty when the run used none.
        play_ee_positions: (F, 3) robot play end-effector positions in metres, or None.
        demo_sample_frames: (N_s,) the demo frames (fractional) the objective samples, or None:
            equal fractions of progress.
        robot_sample_times: (N_s,) seconds into each execution of the robot's samples, or None:
            equal fractions of progress.
        effect_threshold: the task's effect that counts as success (task units), drawn with the
            effect; None when not known.
    """

    info: dict
    demo: Video
    demo_keypoints: np.ndarray | None
    n_samples: int
    exemplary: np.ndarray | None
    waypoint_bounds: np.ndarray
    periodicity: dict
    play: dict[str, dict] = field(default_factory=dict)
    play_ee_positions: np.ndarray | None = None
    demo_sample_frames: np.ndarray | None = None
    robot_sample_times: np.ndarray | None = None
    effect_threshold: float | None = None


class Recorder(abc.ABC):
    """Receives a run's data as it happens. ``path`` is the recording file (None: nothing written)."""

    path: Path | None = None

    @abc.abstractmethod
    def start(self, run: RunStart) -> None:
        """Record the run's inputs, before the first trial."""

    @abc.abstractmethod
    def trial(
        self,
        record: TrialRecord,
        waypoints: np.ndarray | None,
        rollout: Rollout | None,
        robot_keypoints: np.ndarray | None,
    ) -> None:
        """Record one finished trial (a failed one too: ``record.status``, ``record.error``).

        Args:
            record: the trial's row of ``trials.csv`` (objective, score, best so far, times).
            waypoints: (L, 3) the single-period waypoints the optimizer proposed, metres; None for a
                closed-loop controller's trial (it proposes none).
            rollout: what the backend observed (executed end-effector path, frames); None when
                the trial raised before there was one, or for a trial executed before a resume
                whose row is in ``trials.csv`` but not in the earlier recording segments.
            robot_keypoints: (F_R, K, 2) keypoints of ``rollout.frames`` in [0, 1], or None.
        """

    @abc.abstractmethod
    def close(self) -> None:
        """Flush and close the recording (safe to call twice)."""

    def recorded_trials(self) -> set[int]:
        """The trials the earlier segments of this recording hold (a resumed run logs the others again)."""
        return set()

    def __enter__(self) -> "Recorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class NullRecorder(Recorder):
    """``logger=none``: records nothing."""

    def __init__(
        self, folder: str | Path | None = None, resumed: bool = False, recording_id: str | None = None
    ) -> None:
        self.path = None

    def start(self, run: RunStart) -> None:
        pass

    def trial(
        self,
        record: TrialRecord,
        waypoints: np.ndarray | None,
        rollout: Rollout | None,
        robot_keypoints: np.ndarray | None,
    ) -> None:
        pass

    def close(self) -> None:
        pass
