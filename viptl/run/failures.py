"""Failed trials: what counts as one, what the optimizer is told instead, and when failures end a run.

A trial fails when the backend raises, when the simulation diverges (MuJoCo's bad-acceleration,
-velocity or -position warnings, or bodies thrown away: the state it ends in is not the result of
the motion), when the objective raises, or when it returns NaN or an infinite value. The trial is
written to ``trials.csv`` with its status and error, and the run goes on.

The optimizer is told the failed point with the **worst observation so far** (its value and its
features). Excluding the point instead would let a deterministic optimizer propose the same
point again; a large constant penalty would dominate the GP's standardised targets and flatten
its model of the region that matters. Before any trial has been told there is no worst value:
such a failure is not told, and the optimizers, whose initial designs advance by ask, propose
their next initial point. ``max_consecutive_failures`` failures in a row are tolerated; one
more stops the run with the last error (counted afresh after a resume).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from viptl.backends.base import Backend
from viptl.core.types import Rollout, Trajectory
from viptl.methods.closed_loop import ClosedLoopController
from viptl.objectives.base import Objective
from viptl.run.executions import Executions
from viptl.search.base import Optimizer

DIVERGENCE_WARNINGS = frozenset(
    {"bad_qacc", "bad_qvel", "bad_qpos", "non_finite_qpos", "huge_position", "huge_velocity"}
)
"""Simulator warnings after which an execution is a failed trial (``contact_full`` and
``constraint_full`` only drop contacts and are recorded in ``stable``)."""


@dataclass(frozen=True)
class Outcome:
    """What one execution gave: the rollout (None if the backend raised), the objective value
    (None if there is none), the trial's status (:data:`viptl.run.folder.TRIAL_STATUSES`) and error."""

    rollout: Rollout | None
    value: float | None
    status: str
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def execute(executions: Executions, objective: Objective, trajectory: Trajectory) -> Outcome:
    """Execute ``trajectory`` on the backend of ``executions`` (which reuses a deterministic backend's rollout of
    a trajectory executed before) and evaluate ``objective``, turning every failure into an :class:`Outcome`.

    KeyboardInterrupt (Ctrl-C, SIGTERM) is not a failed trial: it propagates.
    """
    try:
        rollout = executions.execute(trajectory)
    except Exception as err:  # noqa: BLE001 - any backend failure is a recorded trial
        backend = type(executions.backend).__name__
        return Outcome(None, None, "error", f"backend {backend}: {type(err).__name__}: {err}")
    return evaluate(rollout, objective)


def run_episode(
    controller: ClosedLoopController, backend: Backend, objective: Objective, trial: int
) -> tuple[Outcome, dict | None]:
    """Let ``controller`` run trial ``trial`` on ``backend`` and evaluate ``objective``, as :func:`execute` does.

    Returns the outcome and the episode's data for the controller's update: None when the
    controller raised or the simulation diverged (a diverged episode's observations are not the
    result of the motion, so nothing is learnt from them).
    """
    try:
        episode = controller.run_episode(backend, trial)
    except Exception as err:  # noqa: BLE001 - a controller or backend failure is a recorded trial
        return Outcome(
            None, None, "error", f"controller {type(controller).__name__}: {type(err).__name__}: {err}"
        ), None
    outcome = evaluate(episode.rollout, objective)
    return outcome, (None if outcome.status == "diverged" else episode.data)


def evaluate(rollout: Rollout, objective: Objective) -> Outcome:
    """The outcome of an executed ``rollout``: diverged, the objective's failure, or its value."""
    diverged = sorted(DIVERGENCE_WARNINGS & set(rollout.sim_warnings))
    if diverged:
        detail = ", ".join(f"{k} x{rollout.sim_warnings[k]}" for k in diverged)
        return Outcome(rollout, None, "diverged", f"the simulation diverged ({detail})")
    try:
        value = float(objective(rollout))
    except Exception as err:  # noqa: BLE001
        return Outcome(rollout, None, "error", f"objective {type(objective).__name__}: {type(err).__name__}: {err}")
    if not np.isfinite(value):
        return Outcome(rollout, value, "nonfinite", f"objective {type(objective).__name__} returned {value}")
    return Outcome(rollout, value, "ok")


def penalty(optimizer: Optimizer) -> tuple[float, np.ndarray | None] | None:
    """What a failed trial is told: the worst observation so far (value, features), or None before any."""
    if optimizer.n_observed == 0:
        return None
    worst = int(np.argmin(optimizer.Y))  # the first on ties
    _, value, features = optimizer.observation(worst)
    return value, features


class TooManyFailures(RuntimeError):
    """More consecutive failed trials than ``max_consecutive_failures``."""


class FailureCount:
    """Counts consecutive failed trials; :meth:`add` raises :class:`TooManyFailures` past ``limit``.

    Args:
        limit: failures in a row that are tolerated (>= 0).
    """

    def __init__(self, limit: int) -> None:
        if isinstance(limit, bool) or not isinstance(limit, int) or limit < 0:
            raise ValueError(f"max_consecutive_failures must be an integer >= 0, got {limit!r}.")
        self.limit = limit
        self.consecutive = 0
        self.total = 0

    def add(self, trial: int, outcome: Outcome) -> None:
        if outcome.ok:
            self.consecutive = 0
            return
        self.consecutive += 1
        self.total += 1
        if self.consecutive > self.limit:
            raise TooManyFailures(
                f"{self.consecutive} consecutive trials failed (max_consecutive_failures={self.limit}); the last, "
                f"trial {trial}: {outcome.error}. Every trial is in trials.csv; fix the cause and continue the run "
                "with resume=<run folder> (a larger max_consecutive_failures is accepted on resume)."
            )
