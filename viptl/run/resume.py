"""Resuming an interrupted run: which folder, whether it may be continued, and the optimizer's replay.

``python run.py ... resume=<run folder>`` continues that run; ``resume=true`` continues the run in
the folder Hydra gives the job, if it holds one, and starts it otherwise, which is how a sweep
is resumed (``python run.py -m ... hydra.sweep.dir=<multirun folder> resume=true``: every job
finds its own folder again, complete ones return at once). A run is continued only with the
config it was started with: any key but :data:`RESUMABLE_KEYS` that differs from the folder's
``config.yaml`` is refused, with the differing keys listed.

The optimizer is rebuilt by replaying the recorded trials: for each row of ``trials.csv`` it is
asked for a point, as when the trial ran (its random streams and counters advance the same),
and told the recorded point, value and features (``told``, ``features.jsonl``). Every
optimizer's proposals depend only on its seed and on what it was told, so the replayed asks
equal the recorded points bit for bit and the run goes on exactly as if it had never stopped;
a replay that does not (another machine's floating point, say) is reported with its largest
deviation.
"""

from __future__ import annotations

import contextlib
import logging
import os
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from viptl.core.tree import flatten
from viptl.methods.closed_loop import ClosedLoopController, load_episode_data
from viptl.run.folder import holds_run, read_features, read_trials
from viptl.search.base import Optimizer

log = logging.getLogger(__name__)

RESUMABLE_KEYS = ("trials", "resume", "workers", "max_consecutive_failures", "paths.cache_dir")
"""Keys a resume may change: they decide how far and where the run goes, not what any trial does
(play data are identical for any ``workers``, artefacts are keyed by their inputs, not their
folder)."""

_NEEDED = ("config.yaml", "trials.csv")


def resume_request(value: Any) -> None | str | Path:
    """``cfg.resume`` as None (a new run), ``"auto"`` (``true``: resume this job's folder if it holds a run) or a
    folder.

    Raises:
        ValueError: for a value that is neither a boolean nor a folder path.
    """
    if value is None or value is False:
        return None
    if value is True:
        return "auto"
    if isinstance(value, str):
        text = value.strip()
        if text.lower() in ("", "false", "no", "null", "none"):
            return None
        if text.lower() in ("true", "yes", "auto"):
            return "auto"
        return Path(os.path.expanduser(text))
    raise ValueError(f"resume must be true, false or a run folder's path, got {value!r} ({type(value).__name__}).")


def check_run_folder(path: Path) -> Path:
    """``path`` if it is a run folder that can be resumed; a clear error otherwise.

    Raises:
        ValueError: ``path`` does not exist, is not a folder, or lacks ``config.yaml`` /
            ``trials.csv`` (it is not a run folder, or its run never started).
    """
    if not path.exists():
        raise ValueError(f"resume={path}: no such folder. Give the folder of the run to continue (outputs/runs/<run>).")
    if not path.is_dir():
        raise ValueError(f"resume={path}: not a folder. Give the folder of the run to continue, not a file in it.")
    missing = [name for name in _NEEDED if not (path / name).is_file()]
    if missing:
        what = "is not a run folder" if not holds_run(path) else "holds a run that never got past its start"
        raise ValueError(
            f"resume={path}: {what} (no {' or '.join(missing)}). A run folder has config.yaml, run.json and "
            "trials.csv; for a multirun folder, rerun the sweep with hydra.sweep.dir=<that folder> resume=true."
        )
    return path


def hydra_run_dir(resume: Any, default: str) -> str:
    """Hydra's ``hydra.run.dir`` (resolver ``viptl_run_dir``): the folder ``resume`` names, else ``default``.

    Checked here too, before Hydra creates or writes anything, so that ``resume=<not a run>``
    leaves the disk as it was even when it does not come from the command line (which
    ``run.py`` checks first, with :func:`check_command_line`).
    """
    request = resume_request(resume)
    return str(check_run_folder(request)) if isinstance(request, Path) else default


def hydra_output_subdir(resume: Any) -> str:
    """Hydra's ``hydra.output_subdir`` (resolver ``viptl_hydra_subdir``): ``.hydra``, or a new folder in it for a
    resume.

    A resume writes Hydra's record of its own command beside the original one instead of over it.
    """
    if resume_request(resume) is None:
        return ".hydra"
    return f".hydra/resumed_{datetime.now().strftime('%Y-%m-%d_%H-%M-%S_%f')}"


def check_command_line(argv: list[str]) -> str | None:
    """What is wrong with the run folders a ``run.py`` command line names, before Hydra touches the disk; None if
    nothing.

    ``resume=<folder>`` must be a run folder; ``hydra.run.dir`` / ``hydra.sweep.dir`` must be
    folders that can be created and written, and ``hydra.run.dir`` may name a folder holding a
    run with trials only together with ``resume=``.
    """
    resuming = False
    for arg in argv:
        if arg.startswith("resume="):
            with contextlib.suppress(ValueError):  # an unparsable value is reported below
                resuming = resume_request(arg.partition("=")[2]) is not None
    for arg in argv:
        key, sep, value = arg.partition("=")
        if not sep:
            continue
        if key == "resume":
            try:
                request = resume_request(value)
                if isinstance(request, Path):
                    check_run_folder(request)
            except ValueError as err:
                return str(err)
        elif key in ("hydra.run.dir", "hydra.sweep.dir") and "${" not in value:
            folder = Path(value).expanduser()
            rows = (
                read_trials(folder / "trials.csv")
                if key == "hydra.run.dir" and (folder / "trials.csv").is_file()
                else []
            )
            if rows and not resuming:
                return (
                    f"{folder} already holds a run with {len(rows)} trial(s). Continue it with "
                    f"resume={folder} (or add resume=true), or give this run another folder."
                )
            try:
                Path(value).expanduser().mkdir(parents=True, exist_ok=True)
                if not os.access(Path(value).expanduser(), os.W_OK | os.X_OK):
                    raise PermissionError(f"no permission to write in {value}")
            except OSError as err:
                return (
                    f"{key}={value}: the run folder cannot be created or written ({err}). "
                    "Choose a folder you can write."
                )
    return None


def config_differences(saved: dict, current: dict, allowed: tuple[str, ...] = RESUMABLE_KEYS) -> list[str]:
    """The keys (dotted) whose values differ between two config trees, but for ``allowed``; "key: saved -> current"."""
    flat_saved, flat_current = flatten(saved), flatten(current)
    out = []
    for key in sorted(set(flat_saved) | set(flat_current)):
        if key in allowed or any(key.startswith(a + ".") for a in allowed):
            continue
        a, b = flat_saved.get(key, "<absent>"), flat_current.get(key, "<absent>")
        if a != b:
            out.append(f"{key}: {a!r} -> {b!r}")
    return out


def saved_config(folder: Path) -> dict:
    """The run's ``config.yaml`` as a plain tree."""
    return OmegaConf.to_container(OmegaConf.load(folder / "config.yaml"), resolve=False)


@dataclass(frozen=True)
class Replay:
    """How the optimizer was brought back: ``trials`` replayed, and whether its asks matched the rows.

    ``max_deviation`` is the largest absolute difference between a replayed ask and the recorded
    point (problem units); 0.0 means the replay was bit-identical.
    """

    trials: int
    told: int
    max_deviation: float

    @property
    def identical(self) -> bool:
        return self.max_deviation == 0.0


def replay(optimizer: Optimizer, rows: list[dict], param_columns: list[str], features_path: Path) -> Replay:
    """Ask and tell ``optimizer`` the recorded trials ``rows`` (``trials.csv``) in order.

    A row whose ``told`` cell is empty (a failed trial before any success) is asked but not told,
    as when it ran.

    Raises:
        ValueError: a told row has no features in ``features_path`` although others have (the
            folder was edited by hand or damaged).
    """
    features = dict(read_features(features_path))
    deviation, told = 0.0, 0
    for row in rows:
        asked = optimizer.ask()
        x = np.array([row[c] for c in param_columns], dtype=float)
        deviation = max(deviation, float(np.max(np.abs(asked - x))))
        value = row.get("told", row.get("objective"))
        if value is None or not np.isfinite(value):
            continue
        f = features.get(row["trial"])
        if f is None and features:
            raise ValueError(
                f"{features_path} has no features of trial {row['trial']}, "
                "which trials.csv says was told to the optimizer; "
                "the folder was changed by hand or damaged, and the run cannot be continued exactly. Start a new run."
            )
        optimizer.tell(x, float(value), features=f)
        told += 1
    result = Replay(trials=len(rows), told=told, max_deviation=deviation)
    if rows and not result.identical:
        log.warning(
            "resume: the replayed proposals differ from the recorded points by up to %.3g (not bit-identical: another "
            "machine, thread count or library version?); the optimizer was told the recorded points",
            deviation,
        )
    return result


def replay_controller(controller: ClosedLoopController, rows: list[dict], folder: Path) -> Replay:
    """Update ``controller`` with the episode data of the recorded trials ``rows``, in order, as when they ran.

    A trial without saved data (it failed before recording any) is skipped, as it was then.
    """
    updates = 0
    for row in rows:
        data = load_episode_data(folder, int(row["trial"]))
        if data is not None:
            controller.update(data, int(row["trial"]))
            updates += 1
    return Replay(trials=len(rows), told=updates, max_deviation=0.0)
