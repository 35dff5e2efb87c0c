"""Assemble the components a config names and run the trial loop.

``run(cfg)`` is what ``run.py`` calls: it builds the task, backend, policy, objective and
method (``optimizer=``) by Hydra instantiation, runs ``cfg.trials`` trials, scores every trial
against the hidden exemplary trajectory, writes the run folder as it goes, and returns the score of the best trial by objective value (what the run
reports, as the paper evaluates the best execution). A failed trial is recorded and the run
goes on (:mod:`viptl.run.failures`); an interrupted run is continued with ``resume=``
(:mod:`viptl.run.resume`).

A trial of a policy search (an :class:`~viptl.search.base.Optimizer`) is ask -> fit rDMP ->
execute open loop -> objective -> tell; a trial of a closed-loop controller
(:class:`~viptl.methods.closed_loop.ClosedLoopController`, e.g. MBIL) is the controller driving the
backend step by step -> objective -> update. Both are recorded the same way.
"""

from __future__ import annotations

import contextlib
import inspect
import logging
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import torch
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf

from viptl.run import failures
from viptl.artifacts.chain import Artifacts, KeypointModelSource
from viptl.run.config import option_name
from viptl.methods.closed_loop import ClosedLoopController, save_episode_data
from viptl.data.play import play_summary
from viptl.data.video import write_video
from viptl.core.failpoints import failpoint
from viptl.score import Evaluator
from viptl.data.demo import Demo
from viptl.periodicity.base import PeriodEstimate, single_period_clip
from viptl.policy.onset import estimate_onset
from viptl.policy.rhythmic import MotionLimits
from viptl.recording.base import Recorder, RunStart
from viptl.run.resume import check_run_folder, config_differences, replay, replay_controller, resume_request, saved_config
from viptl.run.folder import RunFolder, RunLock, RunStatus, TrialRecord, holds_run, param_names, read_run_record, read_trials
from viptl.core.types import Video
from viptl.run.warm_start import WarmStartSource

log = logging.getLogger(__name__)


def run(cfg: DictConfig, output_dir: str | Path | None = None) -> float | None:
    """Run (or continue) one experiment; return the best trial's score in [0, 1] (None without tau_E).

    The run folder's ``run.json`` says what the run is (task, optimizer, objective, seed) and how
    it stands: ``running``, then ``complete``, ``interrupted`` (Ctrl-C or SIGTERM, resumable) or
    ``failed`` with the error, which is re-raised. A folder that already holds a run is only
    written with ``resume=`` set (``cfg.resume``, :mod:`viptl.run.resume`); one process at a time.

    Args:
        cfg: the composed config (see ``conf/config.yaml`` and ``viptl.run.config``).
        output_dir: the run folder; defaults to ``cfg.resume`` when that names one, else Hydra's
            output directory for this job.
    """
    if cfg.trials < 1:
        raise ValueError(f"trials must be >= 1, got {cfg.trials}.")
    if cfg.seed < 0:
        raise ValueError(f"seed must be an integer >= 0 (it seeds numpy, torch and the optimizer), got {cfg.seed}.")
    if cfg.workers is not None and cfg.workers < 1:
        raise ValueError(f"workers must be >= 1 (processes generating play data) or null for one per core, got {cfg.workers}.")
    failure_limit = failures.FailureCount(cfg.max_consecutive_failures)
    for group in ("objective", "backend", "play"):  # e.g. missing weights, driver or recordings: before any folder
        check = getattr(get_class(cfg[group]._target_), "check_config", None)
        if check is not None:
            check(cfg[group])
    inputs = getattr(get_class(cfg.backend._target_), "check_inputs", None)  # a real robot needs recorded data
    if inputs is not None:
        inputs(cfg)
    request = resume_request(cfg.resume)
    hydra = _hydra()
    if isinstance(request, Path):
        if hydra is not None and str(hydra.mode) == "RunMode.MULTIRUN":
            raise ValueError(
                "resume=<run folder> names one run, but this is a sweep (-m). To continue a sweep, rerun it with "
                "hydra.sweep.dir=<its multirun folder> resume=true: every job continues its own folder."
            )
        check_run_folder(request)
        output_dir = request if output_dir is None else output_dir
    if output_dir is None:
        if hydra is None:
            raise ValueError("run(cfg) outside `python run.py` needs output_dir (the run folder to write).")
        output_dir = hydra.runtime.output_dir
    output_dir = Path(output_dir)
    with RunLock(output_dir):
        previous = _previous_run(cfg, output_dir, request)
        if previous is not None and previous["done"]:
            log.info("resume: %s is complete (%d of %d trials); nothing to run", output_dir, len(previous["rows"]), cfg.trials)
            return previous["best_score"]
        threads = torch_threads(cfg)
        if threads is not None:
            torch.set_num_threads(threads)
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)

        task = instantiate(cfg.task)
        # A closed-loop controller searches no parameters: its rows have none.
        nominal = nominal_policy(cfg, task)
        n_params, extra = (0, ()) if is_closed_loop(cfg) else (nominal.n_params, nominal.extra_names)
        if previous is None:
            folder = RunFolder(output_dir, n_params=n_params, extra=extra)
            folder.write_config(cfg)
        else:
            folder = RunFolder.reopen(output_dir, n_params=n_params, extra=extra)
            if folder.dropped_lines:
                log.warning("resume: dropped %d half-written line(s) at the end of %s", folder.dropped_lines, folder.trials_path)
            if previous["trials_changed"]:
                saved = OmegaConf.load(output_dir / "config.yaml")
                saved.trials = int(cfg.trials)
                folder.write_config(saved)
            folder.summary_path.unlink(missing_ok=True)  # rewritten when the run completes
        identity = run_identity(cfg)
        rows = [] if previous is None else previous["rows"]
        status = RunStatus(folder, identity, resumed_at=None if previous is None else len(rows) + 1)
        try:
            with _sigterm_as_interrupt():
                best = _run(cfg, task, folder, identity, threads, status, rows, failure_limit)
        except KeyboardInterrupt as err:
            status.interrupted(err)
            log.warning("interrupted: every finished trial is in %s; continue with resume=%s", folder.trials_path, folder.root)
            raise
        except BaseException as err:
            status.failed(err)
            raise
        status.complete()
        return best


def _previous_run(cfg: DictConfig, folder: Path, request) -> dict | None:
    """The run already in ``folder`` that this one continues (None: start a new one); refusals as errors.

    Raises:
        FileExistsError: ``folder`` holds a run and ``resume`` is not set.
        ValueError: the config differs from the run's in keys other than :data:`viptl.run.resume.RESUMABLE_KEYS`,
            or asks for fewer trials than were run.
    """
    if not holds_run(folder):
        return None
    record = read_run_record(folder)
    rows = read_trials(folder / "trials.csv") if (folder / "trials.csv").is_file() else []
    if not rows:  # it stopped before its first trial: nothing to continue, nothing to lose
        log.warning("%s holds a run (%s) that finished no trial; starting this one afresh there", folder, record.get("status", "unknown status"))
        return None
    if request is None:
        raise FileExistsError(
            f"{folder} already holds a run ({record.get('status', 'unknown status')}, {len(rows)} trial(s) in trials.csv). "
            f"Continue it with resume={folder} (or resume=true), or give this run another folder (hydra.run.dir=...)."
        )
    if not (folder / "config.yaml").is_file():
        raise ValueError(f"resume: {folder} has trials but no config.yaml, so its config cannot be checked; start a new run.")
    saved = saved_config(folder)
    differences = config_differences(saved, OmegaConf.to_container(cfg, resolve=True))
    if differences:
        raise ValueError(
            f"resume: the config differs from the run's in {folder / 'config.yaml'} in {len(differences)} key(s):\n  "
            + "\n  ".join(differences)
            + "\nA run is continued only with its own config (trials may change). Drop those overrides, or start a new run."
        )
    if len(rows) > cfg.trials:
        raise ValueError(f"resume: {folder} already has {len(rows)} trials, more than trials={cfg.trials}; ask for at least {len(rows)}.")
    best = _best_of(rows)
    return {
        "done": record.get("status") == "complete" and len(rows) == cfg.trials,
        "rows": rows,
        "best_score": None if best is None else best[1],
        "trials_changed": saved.get("trials") != cfg.trials,
    }


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM (a scheduler pre-empting the job) stops the run like Ctrl-C: cleanly, after its last written trial."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"received {signal.Signals(signum).name}")

    previous = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run(cfg: DictConfig, task, folder: RunFolder, identity: dict, threads: int | None, status: RunStatus,
         previous_rows: list[dict], failure_limit: failures.FailureCount) -> float | None:
    estimator = instantiate(cfg.periodicity)
    # Play data of the two embodiments are generated in parallel: one process per core, or per
    # torch thread of this job's share when a launcher runs jobs side by side (``threads``).
    artifacts = Artifacts.from_config(cfg, task, play_workers=cfg.workers if cfg.workers is not None else threads)
    demo = artifacts.demo()
    write_video(folder.root / "demo.mp4", demo.video)
    log.info("demo: %s, %d frames at %.1f fps (%.1f s)", demo.source, len(demo.video), demo.video.fps, demo.video.duration_s)
    periods = estimator.estimate_frames(demo.video.frames)
    periodicity = periodicity_record(periods, demo, type(estimator).__name__)
    folder.write_json("periodicity.json", periodicity)
    clip = single_period_clip(len(demo.video), periods)
    write_video(folder.root / "demo_period.mp4", Video(frames=demo.video.frames[clip], fps=demo.video.fps))
    log.info(
        "periodicity (%s): n_rep=%d periods of %.2f frames (%.2f s), confidence %.2f; single-period clip = frames %d-%d",
        periodicity["estimator"], periods.n_periods, periods.period_frames, periodicity["period_s"], periods.confidence,
        clip.start, clip.stop - 1,
    )
    n_rep = periods.n_periods
    backend = instantiate(cfg.backend)(task=task)
    low, high = backend.box if backend.box is not None else (task.workspace.low, task.workspace.high)
    limits = MotionLimits(backend.max_speed, low, high, start=task.home)
    # The keypoint model is trained (or loaded) only if the objective, the optimizer or the policy's
    # onset_from_demo asks for it.
    keypoints = KeypointModelSource(artifacts)
    policy_factory = instantiate(cfg.policy)
    onset = demo_onset(policy_factory, demo, periods, keypoints, folder)
    policy = policy_factory(n_waypoints=task.n_waypoints, n_periods=n_rep, period_s=task.period_s, limits=limits, **onset)
    bounds = policy.parameter_bounds(task.parameter_bounds)
    objective = make_objective(cfg, task, demo, keypoints, periods)
    factory = instantiate(cfg.optimizer)
    accepts = inspect.signature(factory).parameters
    # What the experiment can give a method at run time; each takes the arguments it names.
    runtime = {
        "bounds": lambda: bounds,
        "seed": lambda: cfg.seed,
        "warm_start": lambda: WarmStartSource(artifacts, demo, periods, keypoints, onset=policy.onset),
        "objective_form": lambda: objective.form,
        "candidate_suffix": lambda: policy.extra_defaults,  # imagined candidates are waypoints: the onset starts at the policy's
        "keypoints": lambda: keypoints,
        "duration_s": lambda: n_rep * task.period_s,  # a closed-loop episode lasts as long as a policy's execution
        "limits": lambda: limits,
    }
    optimizer = factory(**{name: make() for name, make in runtime.items() if name in accepts})
    controller = optimizer if isinstance(optimizer, ClosedLoopController) else None
    optimizer.save_artifacts(folder.root)
    log.info(
        "task=%s (L=%d, %d periods of %.2f s, %d parameters) backend=%s objective=%s optimizer=%s seed=%d trials=%d",
        task.name, task.n_waypoints, n_rep, task.period_s, 0 if controller is not None else bounds.shape[1],
        cfg.backend._target_.rsplit(".", 1)[-1],
        type(objective).__name__, type(optimizer).__name__, cfg.seed, cfg.trials,
    )
    evaluate = Evaluator.for_demo(task, demo, policy.dt)
    if not evaluate.available:
        log.info("the demo (%s) has no exemplary trajectory: executions are not scored (score cells stay empty)", demo.source)
    columns = [] if controller is not None else param_names(bounds.shape[1], policy.extra_names)
    best = None  # (objective, score, trial, effect) of the best successful trial
    if previous_rows:
        started = time.perf_counter()
        if controller is not None:
            replayed = replay_controller(controller, previous_rows, folder.root)
        else:
            replayed = replay(optimizer, previous_rows, columns, folder.features_path)
        best = _best_of(previous_rows)
        if best is not None and controller is None:  # rewritten from its row: the kill may have come between the two
            policy.skill_from_params(np.array([previous_rows[best[2] - 1][c] for c in columns])).save(folder.best_policy_path)
        log.info(
            "resume: replayed %d trials into %s in %.1f s (%s); continuing at trial %d of %d",
            replayed.trials, type(optimizer).__name__, time.perf_counter() - started,
            "bit-identical" if replayed.identical else f"max deviation {replayed.max_deviation:.3g}",
            len(previous_rows) + 1, cfg.trials,
        )
    recorder: Recorder = instantiate(cfg.logger)(folder=folder.root, resumed=bool(previous_rows) or status.resumed, recording_id=status.run_id)
    started = time.perf_counter()
    with backend, recorder:
        if recorder.path is not None:
            used_play = keypoints.path is not None or "warm_start" in accepts
            recorder.start(run_start(artifacts, identity, task, demo, objective, n_rep, evaluate.exemplary, periodicity, used_play))
            log.info("recording to %s (open with: rerun %s)", recorder.path, recorder.path)
            _record_missing_trials(recorder, previous_rows, columns, task.n_waypoints)
        for trial in range(len(previous_rows) + 1, cfg.trials + 1):
            t0 = time.perf_counter()
            if controller is None:  # policy search: propose a skill, execute its trajectory open loop
                x = optimizer.ask()
                propose_s = time.perf_counter() - t0
                skill = policy.skill_from_params(x)
                outcome = failures.execute(backend, objective, skill.trajectory())
            else:  # closed loop: the controller drives the backend step by step
                x, propose_s, skill = np.zeros(0), 0.0, None
                outcome, episode_data = failures.run_episode(controller, backend, objective, trial)
            rollout = outcome.rollout
            score = _guarded(lambda: evaluate(rollout.ee_positions)) if rollout is not None else None
            effect = _guarded(lambda: task_effect(task, rollout)) if rollout is not None else None
            if controller is None:
                told, features = (outcome.value, objective.last_features) if outcome.ok else (failures.penalty(optimizer) or (None, None))
                if told is not None:
                    optimizer.tell(x, told, features=features)
            else:  # it learns from what it observed (saved first, so a resume replays the same updates)
                told, features = (outcome.value if outcome.ok else None), None
                if episode_data is not None:
                    save_episode_data(folder.root, trial, episode_data)
                    controller.update(episode_data, trial)
            if outcome.ok and (best is None or outcome.value > best[0]):
                best = (outcome.value, None if score is None else score.score, trial, effect)
            failpoint("trial")
            record = TrialRecord(
                trial=trial, params=x, objective=outcome.value, score=None if score is None else score.score,
                distance=None if score is None else score.distance, best_trial=_at(best, 2), best_objective=_at(best, 0),
                best_score=_at(best, 1), seconds=time.perf_counter() - t0, propose_seconds=propose_s,
                stable=rollout is not None and rollout.stable, effect=effect,
                success=None if effect is None else bool(effect > task.effect_threshold),
                tracking_m=None if rollout is None else rollout.tracking_error, status=outcome.status,
                told=told, error=outcome.error,
            )
            folder.append(record, features=features if told is not None else None)
            if outcome.ok and best[2] == trial and skill is not None:
                skill.save(folder.best_policy_path)
            recorder.trial(record, None if skill is None else skill.waypoints, rollout, objective.last_keypoints if outcome.ok else None)
            if outcome.ok:
                log.info(
                    "trial %d/%d  objective=%.4f score=%s effect=%s%s  best score=%s (trial %d)  %.1f s",
                    trial, cfg.trials, outcome.value, _fmt(record.score), _fmt(effect),
                    "" if skill is None else f" (scale {skill.scale:.2f})", _fmt(best[1]), best[2], record.seconds,
                )
            elif controller is not None:
                log.warning("trial %d/%d FAILED (%s): %s", trial, cfg.trials, outcome.status, outcome.error)
            else:
                log.warning("trial %d/%d FAILED (%s): %s; told the optimizer %s", trial, cfg.trials, outcome.status, outcome.error,
                            "nothing (no trial told yet)" if told is None else f"the worst value so far, {told:.4f}")
            failure_limit.add(trial, outcome)

    total_s = time.perf_counter() - started
    rows = read_trials(folder.trials_path)
    summary = {
        "task": task.name,
        "optimizer": type(optimizer).__name__,
        "objective": type(objective).__name__,
        "seed": int(cfg.seed),
        "trials": int(cfg.trials),
        "best_trial": _at(best, 2),
        "best_objective": _at(best, 0),
        "best_score": _at(best, 1),
        "best_effect": _at(best, 3),
        "best_success": None if best is None or best[3] is None else bool(best[3] > task.effect_threshold),
        "effect_threshold": task.effect_threshold,
        "failed_trials": sum(r["status"] != "ok" for r in rows),
        "seconds": total_s,
        "resumes": len(status.resumes),
        "demo": {"source": demo.source, "frames": len(demo.video), "fps": demo.video.fps},
        "keypoint_model": keypoints.path,
        "keypoint_device": keypoints.device,  # perception.device as resolved on this machine
        "keypoint_selection": keypoints.selection,  # perception.candidates > 1: the seeds, their errors, the one kept
        "periodicity": periodicity,
        "optimizer_state": optimizer.describe(),
        "recording": None if recorder.path is None else recorder.path.name,
    }
    folder.write_summary(summary)
    if best is None:
        log.warning("done: all %d trials failed; run folder %s", cfg.trials, folder.root)
        return None
    log.info(
        "done: best score %s at trial %d/%d (objective %.4f, effect %s), %.0f s; run folder %s",
        _fmt(best[1]), best[2], cfg.trials, best[0], _fmt(best[3]), total_s, folder.root,
    )
    return best[1]


def _at(best: tuple | None, i: int):
    return None if best is None else best[i]


def _guarded(compute):
    """``compute()``, or None when it raises: a failed trial still records what can be measured."""
    try:
        return compute()
    except Exception:  # noqa: BLE001
        log.debug("could not evaluate a failed trial's execution", exc_info=True)
        return None


def _best_of(rows: list[dict]) -> tuple | None:
    """(objective, score, trial, effect) of the best successful row, the first on ties (as the loop keeps it)."""
    ok = [r for r in rows if r["status"] == "ok"]
    if not ok:
        return None
    r = max(ok, key=lambda r: (r["objective"], -r["trial"]))
    finite = lambda v: None if not np.isfinite(v) else float(v)  # noqa: E731
    return float(r["objective"]), finite(r["score"]), int(r["trial"]), finite(r["effect"])


def _record_missing_trials(recorder: Recorder, rows: list[dict], columns: list[str], n_waypoints: int) -> None:
    """Log into a resumed run's new segment the trials that ``trials.csv`` has and earlier segments lack."""
    if not rows:
        return
    recorded = recorder.recorded_trials()
    for row in rows:
        if row["trial"] not in recorded:
            waypoints = np.array([row[c] for c in columns[: 3 * n_waypoints]]).reshape(-1, 3) if columns else None
            recorder.trial(_record_of(row, columns), waypoints, None, None)


def _record_of(row: dict, columns: list[str]) -> TrialRecord:
    """A :class:`TrialRecord` back from its ``trials.csv`` row."""
    opt = lambda key: None if not np.isfinite(row.get(key, float("nan"))) else float(row[key])  # noqa: E731
    success = opt("success")
    best_trial = opt("best_trial")
    return TrialRecord(
        trial=int(row["trial"]), params=np.array([row[c] for c in columns]), objective=opt("objective"), score=opt("score"),
        distance=opt("distance"), best_trial=None if best_trial is None else int(best_trial), best_objective=opt("best_objective"),
        best_score=opt("best_score"), seconds=float(row["seconds"]), propose_seconds=float(row["propose_seconds"]),
        stable=bool(row["stable"]), effect=opt("effect"), success=None if success is None else bool(success),
        tracking_m=opt("tracking_m"), status=row["status"], told=opt("told"), error=row.get("error") or None,
    )


def is_closed_loop(cfg: DictConfig) -> bool:
    """Whether ``optimizer=`` names a closed-loop controller (:mod:`viptl.methods.closed_loop`) rather than a policy search."""
    return issubclass(get_class(cfg.optimizer._target_), ClosedLoopController)


def nominal_policy(cfg: DictConfig, task):
    """The config's policy at the task's nominal periods: what it searches (``n_params``,
    ``extra_names``) before the demo is read."""
    return instantiate(cfg.policy)(n_waypoints=task.n_waypoints, n_periods=task.n_periods, period_s=task.period_s)


def task_effect(task, rollout) -> float | None:
    """``task.effect`` of an execution (task units), or None when the backend did not observe the objects."""
    if rollout.initial_object_state is None or rollout.final_object_state is None:
        return None
    return float(task.effect(rollout.initial_object_state, rollout.final_object_state))


def _fmt(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def torch_threads(cfg: DictConfig) -> int | None:
    """Torch CPU threads for this run: ``cfg.threads``, or a share of the cores under a parallel launcher.

    With ``threads=null``: under ``hydra/launcher=joblib`` the cores divided by the launcher's
    parallel jobs (``n_jobs``, -1 = one per core); under the submitit launchers the job's
    ``cpus_per_task`` (1 when unset); otherwise None (torch's default, all cores). Parallel jobs
    that each take every core run ~10x slower on a small machine.
    """
    if cfg.threads is not None:
        if cfg.threads < 1:
            raise ValueError(f"threads must be >= 1 (torch CPU threads) or null for torch's default, got {cfg.threads}.")
        return int(cfg.threads)
    hydra = _hydra()
    launcher = None if hydra is None else hydra.launcher
    if launcher is None:
        return None
    target = str(launcher.get("_target_", ""))
    cores = os.cpu_count() or 1
    if target.endswith("JoblibLauncher"):
        n_jobs = int(launcher.get("n_jobs") or 1)
        parallel = cores + 1 + n_jobs if n_jobs < 0 else n_jobs  # joblib: -1 = all cores, -2 = all but one, ...
        threads = max(1, cores // max(1, parallel))
    elif "submitit_launcher" in target:
        threads = int(launcher.get("cpus_per_task") or 1)
    else:
        return None
    log.info("threads=null under %s: torch uses %d thread(s) per job", target.rsplit(".", 1)[-1], threads)
    return threads


def _hydra() -> DictConfig | None:
    """Hydra's own config of this job (``hydra.*``), or None when Hydra did not launch the run."""
    from hydra.core.hydra_config import HydraConfig

    return HydraConfig.get() if HydraConfig.initialized() else None


def run_identity(cfg: DictConfig) -> dict:
    """The run's task, optimizer and objective as config-group option names, its seed and trials.

    Hydra's choices when Hydra composed the run (``python run.py``), else the option whose
    ``_target_`` the config names (:func:`viptl.run.config.option_name`).
    """
    hydra = _hydra()
    choices = {} if hydra is None else dict(hydra.runtime.choices)
    out = {g: choices.get(g) or option_name(g, cfg[g]._target_) for g in ("task", "optimizer", "objective", "periodicity", "logger")}
    return {**out, "seed": int(cfg.seed), "trials": int(cfg.trials)}


def run_start(artifacts: Artifacts, identity, task, demo, objective, n_rep, exemplary, periodicity, used_play: bool) -> RunStart:
    """What the recorder shows before the first trial (play data only if the run used it and it is cached)."""
    play, play_ee = {}, None
    if used_play:
        for embodiment in ("robot", "human"):
            data = artifacts.cached_play(embodiment)
            if data is not None:
                play[embodiment] = play_summary(data)
                if data.ee_positions is not None:
                    play_ee = data.ee_positions
    n_samples = objective.n_samples or max(2, 10 * n_rep)
    return RunStart(
        info=identity, demo=demo.video, demo_keypoints=objective.demo_keypoints, n_samples=n_samples,
        exemplary=exemplary, waypoint_bounds=task.parameter_bounds, periodicity=periodicity, play=play, play_ee_positions=play_ee,
        demo_sample_frames=getattr(objective, "demo_sample_frames", None), robot_sample_times=getattr(objective, "robot_sample_times", None),
    )


def make_objective(cfg: DictConfig, task, demo: Demo, keypoints, periods: PeriodEstimate):
    """The run's objective: ``cfg.objective`` given the task, the demo, the keypoint model and the demo's periods.

    Every objective gets n_rep; one that aligns by phase (``objective=keypoint``) also the demo's
    period in frames.
    """
    factory = instantiate(cfg.objective)
    extra = {"period_frames": periods.period_frames} if "period_frames" in inspect.signature(factory).parameters else {}
    return factory(task=task, demo=demo, keypoints=keypoints, n_rep=periods.n_periods, **extra)


def demo_onset(policy_factory, demo: Demo, periods: PeriodEstimate, keypoints: KeypointModelSource,
               folder: RunFolder) -> dict:
    """The policy's onset read from the demo when ``policy.onset_from_demo`` (else nothing): ``{"onset": periods}``.

    Reads the demo's keypoint tracks (:func:`viptl.policy.onset.estimate_onset`), writes
    ``onset.json`` and logs the estimate. A demo with too few cycles to tell keeps ``policy.onset``.
    """
    arguments = getattr(policy_factory, "keywords", {})
    if not arguments.get("onset_from_demo", False):
        return {}
    configured = float(arguments.get("onset", 0.0))
    estimate = estimate_onset(keypoints.get()(demo.video.frames, demo.video.agent_masks), periods, float(arguments.get("onset_max", 1.0)))
    onset = configured if estimate.onset is None else estimate.onset
    folder.write_json("onset.json", {**estimate.record(), "onset_used_periods": onset})
    if estimate.onset is None:
        log.warning("policy.onset_from_demo: the demo has too few moving cycles (%d) to read an onset from; "
                    "policy.onset=%g is used", len(estimate.cycle_starts), configured)
    else:
        log.info("policy onset from the demo: %.3f periods (first cycle's keypoint excursion %.2f of the later cycles')",
                 onset, estimate.ratio if estimate.ratio is not None else float("nan"))
    return {"onset": onset}


def periodicity_record(periods: PeriodEstimate, demo: Demo, estimator: str) -> dict:
    """What the run folder records about the demo's periods (the true count only for generated demos)."""
    return {
        "estimator": estimator,
        "n_periods": periods.n_periods,
        "period_frames": periods.period_frames,
        "period_s": periods.period_s(demo.video.fps),
        "periods_exact": periods.periods_exact,
        "confidence": periods.confidence,
        "period_start_frame": periods.start_frame,  # the single-period clip (demo_period.mp4) starts here
        "repeating_frames": [periods.first_frame, len(demo.video) if periods.stop_frame is None else periods.stop_frame],
        "demo_frames": len(demo.video),
        "true_periods": demo.true_periods,  # ground truth of a generated demo, for the record only
    }
