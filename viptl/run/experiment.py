"""``run(cfg)``: one experiment, from a composed config to a run folder and the best trial's score.

``run.py`` calls :func:`run`. It checks the config, takes the run folder (a new one, or the one
``resume=`` names, :mod:`viptl.run.resume`), sets torch's threads and keeps freed memory in the
process (:mod:`viptl.core.allocator`), seeds numpy and torch, builds the components
(:func:`viptl.run.assemble.assemble`), replays the recorded trials of a resumed run, runs the
trial loop (:mod:`viptl.run.loop`) and writes ``summary.json``. ``run.json`` says how the run
stands throughout: ``running``, then ``complete``, ``interrupted`` (Ctrl-C or SIGTERM: resumable)
or ``failed`` with the error. A failed trial is recorded and the run goes on
(:mod:`viptl.run.failures`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf

from viptl.core.allocator import keep_freed_memory
from viptl.run import failures
from viptl.run.assemble import assemble, is_closed_loop, recording_start
from viptl.run.config import option_name
from viptl.run.folder import RunFolder, RunLock, RunStatus, holds_run, read_run_record, read_trials
from viptl.run.loop import Best, record_missing_trials, run_trials, strategy_for, summary
from viptl.run.resume import check_run_folder, config_differences, resume_request, saved_config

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
    check_config(cfg)
    failure_limit = failures.FailureCount(cfg.max_consecutive_failures)
    request = resume_request(cfg.resume)
    output_dir = _output_dir(request, output_dir)
    with RunLock(output_dir):
        previous = _previous_run(cfg, output_dir, request)
        if previous is not None and previous.done:
            log.info(
                "resume: %s is complete (%d of %d trials); nothing to run", output_dir, len(previous.rows), cfg.trials
            )
            return previous.best_score
        threads = torch_threads(cfg)
        if threads is not None:
            torch.set_num_threads(threads)
        keep_freed_memory()
        np.random.seed(cfg.seed)
        torch.manual_seed(cfg.seed)

        task = instantiate(cfg.task)
        folder = _open_folder(cfg, output_dir, previous, n_params=0 if is_closed_loop(cfg) else 3 * task.n_waypoints)
        identity = run_identity(cfg)
        rows = [] if previous is None else previous.rows
        status = RunStatus(folder, identity, resumed_at=None if previous is None else len(rows) + 1)
        try:
            with _sigterm_as_interrupt():
                best = _run(cfg, task, folder, identity, threads, status, rows, failure_limit)
        except KeyboardInterrupt as err:
            status.interrupted(err)
            log.warning(
                "interrupted: every finished trial is in %s; continue with resume=%s", folder.trials_path, folder.root
            )
            raise
        except BaseException as err:
            status.failed(err)
            raise
        status.complete()
        return best


def check_config(cfg: DictConfig) -> None:
    """Refuse a config that cannot run, before any folder is written: bad root keys, and what the
    components check themselves (missing weights, drivers or recordings)."""
    if cfg.trials < 1:
        raise ValueError(f"trials must be >= 1, got {cfg.trials}.")
    if cfg.seed < 0:
        raise ValueError(f"seed must be an integer >= 0 (it seeds numpy, torch and the optimizer), got {cfg.seed}.")
    if cfg.workers is not None and cfg.workers < 1:
        raise ValueError(
            f"workers must be >= 1 (processes generating play data) or null for one per core, got {cfg.workers}."
        )
    failures.FailureCount(cfg.max_consecutive_failures)  # checks the limit
    for group in ("objective", "backend", "play"):
        check = getattr(get_class(cfg[group]._target_), "check_config", None)
        if check is not None:
            check(cfg[group])
    inputs = getattr(get_class(cfg.backend._target_), "check_inputs", None)  # a real robot needs recorded data
    if inputs is not None:
        inputs(cfg)


def _output_dir(request, output_dir: str | Path | None) -> Path:
    """The run folder: ``output_dir``, else the folder ``resume=`` names, else Hydra's for this job."""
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
    return Path(output_dir)


def _open_folder(cfg: DictConfig, output_dir: Path, previous: PreviousRun | None, n_params: int) -> RunFolder:
    """A new run folder with the config written, or the previous run's reopened (its half-written tail cut)."""
    if previous is None:
        folder = RunFolder(output_dir, n_params=n_params)
        folder.write_config(cfg)
        return folder
    folder = RunFolder.reopen(output_dir, n_params=n_params)
    if folder.dropped_lines:
        log.warning(
            "resume: dropped %d half-written line(s) at the end of %s", folder.dropped_lines, folder.trials_path
        )
    if previous.trials_changed:
        saved = OmegaConf.load(output_dir / "config.yaml")
        saved.trials = int(cfg.trials)
        folder.write_config(saved)
    folder.summary_path.unlink(missing_ok=True)  # rewritten when the run completes
    return folder


@dataclass(frozen=True)
class PreviousRun:
    """The run a resume continues: its ``trials.csv`` rows, whether it is complete, its best score,
    and whether ``trials`` changed (the saved config is updated then)."""

    rows: list[dict]
    done: bool
    best_score: float | None
    trials_changed: bool


def _previous_run(cfg: DictConfig, folder: Path, request) -> PreviousRun | None:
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
        log.warning(
            "%s holds a run (%s) that finished no trial; starting this one afresh there",
            folder,
            record.get("status", "unknown status"),
        )
        return None
    if request is None:
        raise FileExistsError(
            f"{folder} already holds a run ({record.get('status', 'unknown status')}, "
            f"{len(rows)} trial(s) in trials.csv). "
            f"Continue it with resume={folder} (or resume=true), or give this run another folder (hydra.run.dir=...)."
        )
    if not (folder / "config.yaml").is_file():
        raise ValueError(
            f"resume: {folder} has trials but no config.yaml, so its config cannot be checked; start a new run."
        )
    saved = saved_config(folder)
    differences = config_differences(saved, OmegaConf.to_container(cfg, resolve=True))
    if differences:
        raise ValueError(
            f"resume: the config differs from the run's in {folder / 'config.yaml'} "
            f"in {len(differences)} key(s):\n  "
            + "\n  ".join(differences)
            + "\nA run is continued only with its own config (trials may change). "
            "Drop those overrides, or start a new run."
        )
    if len(rows) > cfg.trials:
        raise ValueError(
            f"resume: {folder} already has {len(rows)} trials, more than trials={cfg.trials}; "
            f"ask for at least {len(rows)}."
        )
    best = Best.of_rows(rows)
    return PreviousRun(
        rows=rows,
        done=record.get("status") == "complete" and len(rows) == cfg.trials,
        best_score=None if best is None else best.score,
        trials_changed=saved.get("trials") != cfg.trials,
    )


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


def _run(
    cfg: DictConfig,
    task,
    folder: RunFolder,
    identity: dict,
    threads: int | None,
    status: RunStatus,
    previous_rows: list[dict],
    failure_limit: failures.FailureCount,
) -> float | None:
    # Play data of the two embodiments are generated in parallel: one process per core, or per
    # torch thread of this job's share when a launcher runs jobs side by side (``threads``).
    components = assemble(cfg, task, folder, play_workers=cfg.workers if cfg.workers is not None else threads)
    strategy = strategy_for(components, folder)
    best = None
    if previous_rows:
        started = time.perf_counter()
        best = Best.of_rows(previous_rows)
        replayed = strategy.resume(previous_rows, best)
        log.info(
            "resume: replayed %d trials into %s in %.1f s (%s); continuing at trial %d of %d",
            replayed.trials,
            type(components.method).__name__,
            time.perf_counter() - started,
            "bit-identical" if replayed.identical else f"max deviation {replayed.max_deviation:.3g}",
            len(previous_rows) + 1,
            cfg.trials,
        )
    recorder = instantiate(cfg.logger)(
        folder=folder.root, resumed=bool(previous_rows) or status.resumed, recording_id=status.run_id
    )
    started = time.perf_counter()
    with components.backend, recorder:
        if recorder.path is not None:
            recorder.start(recording_start(components, identity))
            log.info("recording to %s (open with: rerun %s)", recorder.path, recorder.path)
            record_missing_trials(recorder, previous_rows, strategy.columns, task.n_waypoints)
        best = run_trials(
            components, strategy, folder, recorder, range(len(previous_rows) + 1, cfg.trials + 1), best, failure_limit
        )
    total_s = time.perf_counter() - started
    rows = read_trials(folder.trials_path)
    folder.write_summary(summary(components, cfg, best, rows, total_s, len(status.resumes), recorder.path))
    if best is None:
        log.warning("done: all %d trials failed; run folder %s", cfg.trials, folder.root)
        return None
    log.info(
        "done: best score %s at trial %d/%d (objective %.4f, effect %s), %.0f s; run folder %s",
        _fmt(best.score),
        best.trial,
        cfg.trials,
        best.objective,
        _fmt(best.effect),
        total_s,
        folder.root,
    )
    return best.score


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
            raise ValueError(
                f"threads must be >= 1 (torch CPU threads) or null for torch's default, got {cfg.threads}."
            )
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
    out = {
        g: choices.get(g) or option_name(g, cfg[g]._target_)
        for g in ("task", "optimizer", "objective", "periodicity", "logger")
    }
    return {**out, "seed": int(cfg.seed), "trials": int(cfg.trials)}
