"""Closed-loop controllers: methods that act on an observation at every step and learn between trials.

The experiment runs two kinds of methods (``optimizer=`` chooses either):

* a **policy search** (:class:`viptl.search.base.Optimizer`) proposes the parameters of a
  skill (``ask``), the skill's whole trajectory is executed open loop, and the objective's value
  is told back (``tell``);
* a **closed-loop controller** (:class:`ClosedLoopController`, here) is handed the backend for a
  trial and decides every command itself from what it observes
  (:meth:`~viptl.backends.base.Backend.step` returns the observations); after the trial it
  learns from what it recorded (:meth:`ClosedLoopController.update`).

Both trials end in a :class:`~viptl.core.types.Rollout` that the objective, the score, the task's
effect and the recorder read the same way. What a controller learns from a trial
(:attr:`Episode.data`, plain arrays) is saved in the run folder (``episodes/trial_NNNN.npz``),
so a resumed run rebuilds the controller by replaying its updates (:mod:`viptl.run.resume`).

Here: the :class:`ClosedLoopController` interface, the :class:`Episode` a trial returns, and the
episode files (:func:`episode_path`, :func:`save_episode_data`, :func:`load_episode_data`).
MBIL (:mod:`viptl.methods.mbil`) is the controller ``optimizer=`` selects.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from viptl.backends.base import Backend
from viptl.core.types import Rollout


@dataclass(frozen=True)
class Episode:
    """One closed-loop trial: what the backend recorded and what the controller learns from.

    Attributes:
        rollout: the episode as the backend recorded it (``Backend.end_episode``).
        data: named arrays the controller's :meth:`~ClosedLoopController.update` takes (saved with the trial).
    """

    rollout: Rollout
    data: dict[str, np.ndarray] = field(default_factory=dict)


class ClosedLoopController(abc.ABC):
    """A method that drives the backend itself during a trial (see the module docstring).

    Subclasses take ``seed`` and, as the experiment provides them, the run-time arguments
    ``warm_start`` (:class:`~viptl.run.warm_start.WarmStartSource`), ``keypoints`` (the keypoint
    model's source), ``duration_s`` (seconds an episode lasts: the demo's periods at the policy's
    period) and ``limits`` (:class:`~viptl.policy.limits.MotionLimits`: speed bound and workspace).
    """

    @abc.abstractmethod
    def run_episode(self, backend: Backend, trial: int) -> Episode:
        """Run trial ``trial`` (1-based) on ``backend``: ``begin_episode``, ``step`` ..., ``end_episode``."""

    @abc.abstractmethod
    def update(self, data: dict[str, np.ndarray], trial: int) -> None:
        """Learn from trial ``trial``'s :attr:`Episode.data` (called after every trial that finished,
        and again, in order, for every recorded trial when a run is resumed)."""

    def describe(self) -> dict:
        """JSON-ready figures about the controller for the run's summary (none by default)."""
        return {}

    def save_artifacts(self, folder: Path) -> list[Path]:
        """Write what the controller built before the trials into the run folder; the files written."""
        return []


def episode_path(folder: Path, trial: int) -> Path:
    """Where trial ``trial``'s episode data are kept in the run folder ``folder``."""
    return Path(folder) / "episodes" / f"trial_{trial:04d}.npz"


def save_episode_data(folder: Path, trial: int, data: dict[str, np.ndarray]) -> Path:
    """Write ``data`` atomically to :func:`episode_path` (a kill leaves the old file or none)."""
    path = episode_path(folder, trial)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    with open(tmp, "wb") as f:
        np.savez(f, **{k: np.asarray(v) for k, v in data.items()})
    tmp.replace(path)
    return path


def load_episode_data(folder: Path, trial: int) -> dict[str, np.ndarray] | None:
    """Trial ``trial``'s episode data, or None when the trial saved none (it failed before)."""
    path = episode_path(folder, trial)
    if not path.is_file():
        return None
    with np.load(path, allow_pickle=False) as f:
        return {k: f[k] for k in f.files}
