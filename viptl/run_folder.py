"""The run folder: everything needed to re-plot or resume a run lives in it.

Files:
    config.yaml       the resolved config of the run
    trials.csv        one row per trial, appended (and flushed) as soon as the trial ends
    best_policy.npz   the best trial's waypoints and fitted rDMP, rewritten whenever it improves
    periodicity.json  the demo's estimated periods (n_rep, period length, confidence)
    demo.mp4          the demonstration; demo_period.mp4 its single-period clip V_H*
    imagined_candidates.npz  (optimizer=viptl) the warm start's candidates, best first
    summary.json      the final figures, written at the end
    run.json          what the run is (task, optimizer, objective, seed, trials) and its status:
                      "running", then "complete" or "failed" (with the error and traceback)
    recording.rrd     (logger=rerun) the Rerun recording of every trial
"""

from __future__ import annotations

import csv
import json
import os
import socket
import traceback
from datetime import datetime, timezone
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf


@dataclass(frozen=True)
class TrialRecord:
    """One trial. Times in seconds; ``best_*`` refer to the best trial by objective so far.

    ``score``, ``distance`` (m) and ``best_score`` are None when the demo has no exemplary
    trajectory (a video file): ``trials.csv`` leaves those cells empty, never 0. ``effect`` is
    ``task.effect`` of the execution (task units: m, rad, mixing index), ``success`` whether it
    passed ``task.effect_threshold``; ``tracking_m`` the largest distance between the executed
    and the planned position (m).
    """

    trial: int
    params: np.ndarray
    objective: float
    score: float | None
    distance: float | None
    best_trial: int
    best_objective: float
    best_score: float | None
    seconds: float
    propose_seconds: float
    stable: bool
    effect: float | None = None
    success: bool | None = None
    tracking_m: float | None = None


def param_names(n_params: int, onset: bool = False) -> list[str]:
    """Column names of the flattened waypoints, ``w1_x, w1_y, w1_z, w2_x, ...``, then ``onset`` when it is searched."""
    n_waypoint = n_params - int(onset)
    if n_waypoint % 3 or n_waypoint < 0:
        return [f"p{i}" for i in range(n_params)]
    return [f"w{i // 3 + 1}_{'xyz'[i % 3]}" for i in range(n_waypoint)] + (["onset"] if onset else [])


class RunFolder:
    """Writes a run's artefacts under ``root`` (Hydra's output directory)."""

    def __init__(self, root: str | os.PathLike, n_params: int, onset: bool = False) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.trials_path = self.root / "trials.csv"
        self.best_policy_path = self.root / "best_policy.npz"
        self.summary_path = self.root / "summary.json"
        self._columns = (
            ["trial"]
            + param_names(n_params, onset)
            + ["objective", "score", "distance", "best_trial", "best_objective", "best_score", "seconds", "propose_seconds",
               "stable", "effect", "success", "tracking_m"]
        )
        self._n_params = n_params
        with open(self.trials_path, "w", newline="") as f:
            csv.writer(f).writerow(self._columns)

    def write_config(self, cfg: DictConfig) -> None:
        OmegaConf.save(cfg, self.root / "config.yaml", resolve=True)

    def append(self, record: TrialRecord) -> None:
        params = np.asarray(record.params, dtype=float)
        if params.shape != (self._n_params,):
            raise ValueError(f"Expected {self._n_params} parameters, got shape {params.shape}.")
        row = (
            [record.trial]
            + [f"{v:.6g}" for v in params]
            + [f"{record.objective:.6g}", _cell(record.score), _cell(record.distance), record.best_trial,
               f"{record.best_objective:.6g}", _cell(record.best_score), f"{record.seconds:.4g}",
               f"{record.propose_seconds:.4g}", int(record.stable), _cell(record.effect),
               "" if record.success is None else int(record.success), _cell(record.tracking_m)]
        )
        with open(self.trials_path, "a", newline="") as f:
            csv.writer(f).writerow(row)

    def write_summary(self, summary: dict) -> None:
        self.write_json(self.summary_path.name, summary)

    def write_json(self, name: str, contents: dict) -> Path:
        """Write ``contents`` to ``<root>/<name>`` atomically (a reader never sees half a file)."""
        path = self.root / name
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(json.dumps(contents, indent=2, default=_jsonable))
        os.replace(tmp, path)
        return path


class RunStatus:
    """Keeps ``<run>/run.json`` up to date: written as "running" on creation, then complete or failed.

    Args:
        folder: the run folder.
        identity: task, optimizer, objective (option names), seed, trials, ... (kept as given).
    """

    def __init__(self, folder: RunFolder, identity: dict) -> None:
        self._folder = folder
        self._record = {
            "status": "running", **identity, "started": _now(), "finished": None,
            "host": socket.gethostname(), "pid": os.getpid(), "error": None, "traceback": None,
        }
        self._write()

    def complete(self) -> None:
        self._record.update(status="complete", finished=_now())
        self._write()

    def failed(self, err: BaseException) -> None:
        """Record ``err`` (KeyboardInterrupt included: the run did not finish)."""
        self._record.update(
            status="failed", finished=_now(), error=f"{type(err).__name__}: {err}",
            traceback="".join(traceback.format_exception(type(err), err, err.__traceback__))[-8000:],
        )
        self._write()

    def _write(self) -> None:
        self._folder.write_json("run.json", self._record)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _cell(value: float | None) -> str:
    """A CSV cell: the number, or empty for a value that does not exist (never 0)."""
    return "" if value is None else f"{value:.6g}"


def read_trials(path: str | os.PathLike) -> list[dict[str, float]]:
    """Read a ``trials.csv`` back as a list of rows (numbers as floats, ``trial`` as int).

    An empty cell (a score without an exemplary trajectory, a column an older run lacks) reads
    as NaN.
    """
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    out = []
    for row in rows:
        parsed = {k: float(v) if v not in ("", None) else float("nan") for k, v in row.items()}
        parsed["trial"] = int(parsed["trial"])
        out.append(parsed)
    return out


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)
    raise TypeError(f"Cannot serialise {type(value).__name__} to JSON.")
