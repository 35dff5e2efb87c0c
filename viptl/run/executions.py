"""A deterministic backend's recent executions, so that a trajectory proposed again is not simulated again.

Some methods propose the same skill more than once: Direct Imitation returns one point for every
trial, and a search may come back to a point it tried. On a backend whose executions are a
function of the trajectory alone (:attr:`viptl.backends.base.Backend.deterministic`: MuJoCo, which
resets the scene before every episode), executing it again gives the same rollout bit for bit,
so the rollout kept from the first execution is returned instead, and the trial costs its
objective and its recording only. A real or latency-simulated arm is never deterministic: every
trajectory given to it is executed.

What is kept: the rollouts of the last ``capacity`` distinct trajectories (frames included, about
2 MB each at 96 px), keyed by the trajectory's positions and control period exactly; a backend
that raised keeps nothing, so a failed execution is tried again.
"""

from __future__ import annotations

import logging
from collections import OrderedDict

import numpy as np

from viptl.backends.base import Backend
from viptl.core.types import Rollout, Trajectory

log = logging.getLogger(__name__)


class Executions:
    """``execute(trajectory)`` on ``backend``, reusing the rollout of an identical trajectory executed before.

    Args:
        backend: the backend; its rollouts are reused only where ``backend.deterministic`` is True.
        capacity: how many distinct trajectories' rollouts are kept (the least recently used go first).

    Attributes:
        reused: how many executions were answered from a kept rollout.
    """

    def __init__(self, backend: Backend, capacity: int = 4) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1 rollout, got {capacity}.")
        self.backend = backend
        self.capacity = int(capacity)
        self.reused = 0
        self._kept: OrderedDict[bytes, Rollout] = OrderedDict()

    @property
    def reusing(self) -> bool:
        """Whether the backend's executions are reused (it is deterministic)."""
        return bool(getattr(self.backend, "deterministic", False))

    def execute(self, trajectory: Trajectory) -> Rollout:
        """The rollout of ``trajectory``: executed on the backend, or the kept one of the same trajectory."""
        if not self.reusing:
            return self.backend.execute(trajectory)
        key = _key(trajectory)
        kept = self._kept.get(key)
        if kept is not None:
            self._kept.move_to_end(key)
            self.reused += 1
            if self.reused == 1:
                log.info(
                    "A trajectory executed before was proposed again: its rollout is reused (%s is "
                    "deterministic), here and at every later repeat.",
                    type(self.backend).__name__,
                )
            return kept
        rollout = self.backend.execute(trajectory)
        self._kept[key] = rollout
        if len(self._kept) > self.capacity:
            self._kept.popitem(last=False)
        return rollout


def _key(trajectory: Trajectory) -> bytes:
    """The trajectory exactly: its control period (8 bytes), then its (T, 3) positions, as bytes."""
    positions = np.ascontiguousarray(trajectory.positions, dtype=np.float64)
    return np.float64(trajectory.dt).tobytes() + positions.tobytes()
