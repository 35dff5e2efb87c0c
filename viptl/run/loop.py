"""The trial loop, with its two strategies.

Every trial is: act (a strategy executes something on the backend) -> score it against the
hidden exemplary trajectory and measure the task's effect -> learn (the strategy tells its
method what it observed) -> record the row, the best skill and the recording. The strategies:

- :class:`SkillSearch` (an :class:`~viptl.search.base.Optimizer`): ask for waypoints, turn them
  into a skill, execute its trajectory open loop, tell the optimizer the objective (a failed
  trial: the worst observation so far, :func:`viptl.run.failures.penalty`). A trajectory executed
  before on a deterministic backend is not simulated again (:mod:`viptl.run.executions`).
- :class:`ClosedLoop` (a :class:`~viptl.methods.closed_loop.ClosedLoopController`, e.g. MBIL): the
  controller drives the backend step by step, then updates from the episode's data (saved first,
  so a resume replays the same updates).

"Best" is always the best successful trial by objective value (what the method can see); its
score is what the run reports.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from viptl.core.failpoints import failpoint
from viptl.methods.closed_loop import ClosedLoopController, save_episode_data
from viptl.recording.base import Recorder
from viptl.run import failures
from viptl.run.assemble import Components
from viptl.run.executions import Executions
from viptl.run.folder import RunFolder, TrialRecord, param_names
from viptl.run.resume import Replay, replay, replay_controller
from viptl.search.base import Optimizer

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Best:
    """The best successful trial so far, by objective value.

    Attributes:
        objective: its objective value (maximised).
        score: its hidden score in [0, 1] (None: the demo has no exemplary trajectory).
        trial: its number, from 1.
        effect: the task's effect of its execution (task units; None when not observed).
    """

    objective: float
    score: float | None
    trial: int
    effect: float | None

    @classmethod
    def of_rows(cls, rows: list[dict]) -> Best | None:
        """The best successful row of ``trials.csv`` (the first on ties, as the loop keeps it), or None."""
        ok = [r for r in rows if r["status"] == "ok"]
        if not ok:
            return None
        r = max(ok, key=lambda r: (r["objective"], -r["trial"]))
        return cls(float(r["objective"]), _finite(r["score"]), int(r["trial"]), _finite(r["effect"]))


@dataclass(frozen=True)
class Attempt:
    """What a strategy's trial did, before it learns from it.

    Attributes:
        trial: the trial's number, from 1.
        params: (3 L,) the proposed waypoints, metres; (0,) for a closed-loop controller.
        propose_s: seconds the proposal took (0 for a controller).
        skill: the executed skill (:class:`~viptl.policy.skill.RhythmicSkill`), None for a controller.
        outcome: the execution's outcome (rollout, objective value, status).
        episode: the episode's data for a controller's update (None: nothing to learn from).
    """

    trial: int
    params: np.ndarray
    propose_s: float
    skill: Any
    outcome: failures.Outcome
    episode: dict | None = None


class Strategy(Protocol):
    """How one trial acts and learns; :class:`SkillSearch` or :class:`ClosedLoop`."""

    columns: list[str]

    def act(self, trial: int) -> Attempt: ...

    def learn(self, attempt: Attempt) -> tuple[float | None, np.ndarray | None]: ...

    def resume(self, rows: list[dict], best: Best | None) -> Replay: ...

    def failure_note(self, told: float | None) -> str: ...


class SkillSearch:
    """Propose waypoints, execute the skill they make open loop, tell the optimizer.

    Args:
        optimizer: the ask/tell search.
        components: the run's components (policy, backend, objective).
        folder: the run folder (``best_policy.npz``, ``features.jsonl``).
    """

    def __init__(self, optimizer: Optimizer, components: Components, folder: RunFolder) -> None:
        self.optimizer, self.components, self.folder = optimizer, components, folder
        self.columns = param_names(components.bounds.shape[1])
        self.executions = Executions(components.backend)

    def act(self, trial: int) -> Attempt:
        t0 = time.perf_counter()
        x = self.optimizer.ask()
        propose_s = time.perf_counter() - t0
        skill = self.components.policy.skill_from_params(x)
        outcome = failures.execute(self.executions, self.components.objective, skill.trajectory())
        return Attempt(trial, x, propose_s, skill, outcome)

    def learn(self, attempt: Attempt) -> tuple[float | None, np.ndarray | None]:
        """Tell the optimizer the trial's value and features (a failed trial: the worst so far, if any)."""
        if attempt.outcome.ok:
            told, features = attempt.outcome.value, self.components.objective.last_features
        else:
            told, features = failures.penalty(self.optimizer) or (None, None)
        if told is not None:
            self.optimizer.tell(attempt.params, told, features=features)
        return told, features

    def resume(self, rows: list[dict], best: Best | None) -> Replay:
        """Replay the recorded trials into the optimizer; rewrite the best skill from its row."""
        replayed = replay(self.optimizer, rows, self.columns, self.folder.features_path)
        if best is not None:  # rewritten from its row: the kill may have come between the two
            params = np.array([rows[best.trial - 1][c] for c in self.columns])
            self.components.policy.skill_from_params(params).save(self.folder.best_policy_path)
        return replayed

    def failure_note(self, told: float | None) -> str:
        return "; told the optimizer " + (
            "nothing (no trial told yet)" if told is None else f"the worst value so far, {told:.4f}"
        )


class ClosedLoop:
    """Let the controller drive the backend for one episode, then update it from what it observed.

    Args:
        controller: the closed-loop controller.
        components: the run's components (backend, objective).
        folder: the run folder (``episodes/trial_NNNN.npz``).
    """

    def __init__(self, controller: ClosedLoopController, components: Components, folder: RunFolder) -> None:
        self.controller, self.components, self.folder = controller, components, folder
        self.columns = []

    def act(self, trial: int) -> Attempt:
        outcome, episode = failures.run_episode(
            self.controller, self.components.backend, self.components.objective, trial
        )
        return Attempt(trial, np.zeros(0), 0.0, None, outcome, episode)

    def learn(self, attempt: Attempt) -> tuple[float | None, np.ndarray | None]:
        """Save the episode's data, then update the controller from it (a diverged or failed episode teaches
        nothing)."""
        if attempt.episode is not None:
            save_episode_data(self.folder.root, attempt.trial, attempt.episode)
            self.controller.update(attempt.episode, attempt.trial)
        return (attempt.outcome.value if attempt.outcome.ok else None), None

    def resume(self, rows: list[dict], best: Best | None) -> Replay:
        return replay_controller(self.controller, rows, self.folder.root)

    def failure_note(self, told: float | None) -> str:
        return ""


def strategy_for(components: Components, folder: RunFolder) -> Strategy:
    """The strategy of the run's method: closed loop for a controller, a skill search otherwise."""
    if components.closed_loop:
        return ClosedLoop(components.method, components, folder)
    return SkillSearch(components.method, components, folder)


def run_trials(
    components: Components,
    strategy: Strategy,
    folder: RunFolder,
    recorder: Recorder,
    trials: range,
    best: Best | None,
    failure_limit: failures.FailureCount,
) -> Best | None:
    """Run ``trials`` (trial numbers), writing each row as it ends; return the best trial afterwards.

    Raises:
        failures.TooManyFailures: more consecutive failed trials than the run tolerates.
    """
    task = components.task
    for trial in trials:
        t0 = time.perf_counter()
        attempt = strategy.act(trial)
        outcome, rollout = attempt.outcome, attempt.outcome.rollout
        score = _guarded(components.evaluate, rollout.ee_positions) if rollout is not None else None
        effect = _guarded(task_effect, task, rollout) if rollout is not None else None
        told, features = strategy.learn(attempt)
        if outcome.ok and (best is None or outcome.value > best.objective):
            best = Best(outcome.value, None if score is None else score.score, trial, effect)
        failpoint("trial")
        record = TrialRecord(
            trial=trial,
            params=attempt.params,
            objective=outcome.value,
            score=None if score is None else score.score,
            distance=None if score is None else score.distance,
            best_trial=_field(best, "trial"),
            best_objective=_field(best, "objective"),
            best_score=_field(best, "score"),
            seconds=time.perf_counter() - t0,
            propose_seconds=attempt.propose_s,
            stable=rollout is not None and rollout.stable,
            effect=effect,
            success=None if effect is None else bool(effect > task.effect_threshold),
            tracking_m=None if rollout is None else rollout.tracking_error,
            status=outcome.status,
            told=told,
            error=outcome.error,
        )
        folder.append(record, features=features if told is not None else None)
        if outcome.ok and best.trial == trial and attempt.skill is not None:
            attempt.skill.save(folder.best_policy_path)
        waypoints = None if attempt.skill is None else attempt.skill.waypoints
        recorder.trial(record, waypoints, rollout, components.objective.last_keypoints if outcome.ok else None)
        _log_trial(record, attempt, best, trials.stop - 1, strategy)
        failure_limit.add(trial, outcome)
    return best


def _log_trial(record: TrialRecord, attempt: Attempt, best: Best | None, last: int, strategy: Strategy) -> None:
    outcome = attempt.outcome
    if outcome.ok:
        log.info(
            "trial %d/%d  objective=%.4f score=%s effect=%s%s  best score=%s (trial %d)  %.1f s",
            record.trial,
            last,
            outcome.value,
            _fmt(record.score),
            _fmt(record.effect),
            "" if attempt.skill is None else f" (scale {attempt.skill.scale:.2f})",
            _fmt(best.score),
            best.trial,
            record.seconds,
        )
    else:
        log.warning(
            "trial %d/%d FAILED (%s): %s%s",
            record.trial,
            last,
            outcome.status,
            outcome.error,
            strategy.failure_note(record.told),
        )


def record_missing_trials(recorder: Recorder, rows: list[dict], columns: list[str], n_waypoints: int) -> None:
    """Log into a resumed run's new segment the trials that ``trials.csv`` has and earlier segments lack."""
    if not rows:
        return
    recorded = recorder.recorded_trials()
    for row in rows:
        if row["trial"] not in recorded:
            waypoints = np.array([row[c] for c in columns[: 3 * n_waypoints]]).reshape(-1, 3) if columns else None
            recorder.trial(record_of(row, columns), waypoints, None, None)


def record_of(row: dict, columns: list[str]) -> TrialRecord:
    """A :class:`TrialRecord` back from its ``trials.csv`` row."""
    opt = lambda key: None if not np.isfinite(row.get(key, float("nan"))) else float(row[key])  # noqa: E731
    success = opt("success")
    best_trial = opt("best_trial")
    return TrialRecord(
        trial=int(row["trial"]),
        params=np.array([row[c] for c in columns]),
        objective=opt("objective"),
        score=opt("score"),
        distance=opt("distance"),
        best_trial=None if best_trial is None else int(best_trial),
        best_objective=opt("best_objective"),
        best_score=opt("best_score"),
        seconds=float(row["seconds"]),
        propose_seconds=float(row["propose_seconds"]),
        stable=bool(row["stable"]),
        effect=opt("effect"),
        success=None if success is None else bool(success),
        tracking_m=opt("tracking_m"),
        status=row["status"],
        told=opt("told"),
        error=row.get("error") or None,
    )


def summary(
    components: Components,
    cfg,
    best: Best | None,
    rows: list[dict],
    seconds: float,
    resumes: int,
    recording: Path | None,
) -> dict:
    """``summary.json``: the run's final figures, its keypoint model, periodicity and the method's state."""
    task, keypoints = components.task, components.keypoints
    return {
        "task": task.name,
        "optimizer": type(components.method).__name__,
        "objective": type(components.objective).__name__,
        "seed": int(cfg.seed),
        "trials": int(cfg.trials),
        "best_trial": _field(best, "trial"),
        "best_objective": _field(best, "objective"),
        "best_score": _field(best, "score"),
        "best_effect": _field(best, "effect"),
        "best_success": None if best is None or best.effect is None else bool(best.effect > task.effect_threshold),
        "effect_threshold": task.effect_threshold,
        "failed_trials": sum(r["status"] != "ok" for r in rows),
        "seconds": seconds,
        "resumes": resumes,
        "demo": {
            "source": components.demo.source,
            "frames": len(components.demo.video),
            "fps": components.demo.video.fps,
        },
        "keypoint_model": keypoints.path,
        "keypoint_device": keypoints.device,  # perception.device as resolved on this machine
        "keypoint_selection": keypoints.selection,  # perception.candidates > 1: the seeds, their errors, the one kept
        "periodicity": components.periodicity,
        "optimizer_state": components.method.describe(),
        "recording": None if recording is None else recording.name,
    }


def task_effect(task, rollout) -> float | None:
    """``task.effect`` of an execution (task units), or None when the backend did not observe the objects."""
    if rollout.initial_object_state is None or rollout.final_object_state is None:
        return None
    return float(task.effect(rollout.initial_object_state, rollout.final_object_state))


def _guarded(compute, *args):
    """``compute(*args)``, or None when it raises: a failed trial still records what can be measured."""
    try:
        return compute(*args)
    except Exception:  # noqa: BLE001
        log.debug("could not evaluate a failed trial's execution", exc_info=True)
        return None


def _field(best: Best | None, name: str):
    return None if best is None else getattr(best, name)


def _finite(value: float) -> float | None:
    return None if not np.isfinite(value) else float(value)


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"
