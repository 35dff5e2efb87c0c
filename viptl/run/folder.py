"""The run folder: everything needed to re-plot or resume a run lives in it.

Files:
    config.yaml       the resolved config of the run
    trials.csv        one row per trial, appended (one write, flushed to disk) as soon as the trial
                      ends; parameters, objective and the value told to the optimizer at full
                      precision, so that a resumed run tells its optimizer exactly what it was told
    features.jsonl    the objective's features of every trial (``{"trial": k, "features": [...]}``),
                      written just before the trial's row; a resume tells them again
    best_policy.npz   the best trial's waypoints and fitted rDMP, rewritten whenever it improves
    periodicity.json  the demo's estimated periods (n_rep, period length, confidence)
    onset.json        (policy.onset_from_demo) the onset read from the demo's keypoint tracks
    demo_start.json   (policy.approach_from_demo, a task with an approach) whether the demo starts
                      as the scene at rest, and the approach used
    demo.mp4          the demonstration; demo_period.mp4 its single-period clip V_H*
    imagined_candidates.npz  (optimizer=viptl) the warm start's candidates, best first
    summary.json      the final figures, written at the end
    run.json          what the run is (task, optimizer, objective, seed, trials), its status
                      ("running", then "complete", "failed" with the error and traceback, or
                      "interrupted") and its resumes
    recording.rrd     (logger=rerun) the Rerun recording; each resume adds a segment
                      ``recording.2.rrd``, ``recording.3.rrd``, ... of the same recording
    .run.lock         held (``flock``) by the process writing the folder; a second one is refused

A kill can cut the last line of ``trials.csv`` or ``features.jsonl`` in half. Readers skip such a
line (:func:`read_trials`); a resume cuts it off (:meth:`RunFolder.reopen`).
"""

from __future__ import annotations

import csv
import fcntl
import io
import json
import os
import socket
import traceback
import uuid
from dataclasses import asdict, dataclass
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
from omegaconf import DictConfig, OmegaConf

from viptl.core.failpoints import failpoint

TRIAL_STATUSES = ("ok", "diverged", "nonfinite", "error")
"""A trial's ``status``: ``ok``; ``diverged`` (the simulator reported instability); ``nonfinite``
(the objective was NaN or infinite); ``error`` (the backend or the objective raised)."""

TEXT_COLUMNS = ("status", "error")


@dataclass(frozen=True)
class TrialRecord:
    """One trial. Times in seconds; ``best_*`` refer to the best successful trial by objective so far.

    ``score``, ``distance`` (m) and ``best_score`` are None when the demo has no exemplary
    trajectory (a video file): ``trials.csv`` leaves those cells empty, never 0. ``effect`` is
    ``task.effect`` of the execution (task units: m, rad, mixing index), ``success`` whether it
    passed ``task.effect_threshold``; ``tracking_m`` the largest distance between the executed
    and the planned position (m). ``status`` is one of :data:`TRIAL_STATUSES`; a failed trial
    has its ``error`` (one line) and the value ``told`` to the optimizer in its place (None:
    the point was not told). ``objective`` is None when there is none (the trial raised), and
    ``best_*`` are None while no trial has succeeded.
    """

    trial: int
    params: np.ndarray
    objective: float | None
    score: float | None
    distance: float | None
    best_trial: int | None
    best_objective: float | None
    best_score: float | None
    seconds: float
    propose_seconds: float
    stable: bool
    effect: float | None = None
    success: bool | None = None
    tracking_m: float | None = None
    status: str = "ok"
    told: float | None = None
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def param_names(n_params: int) -> list[str]:
    """Column names of the flattened waypoints, ``w1_x, w1_y, w1_z, w2_x, ...`` (``p0, p1, ...`` when
    ``n_params`` is not a multiple of 3)."""
    if n_params % 3:
        return [f"p{i}" for i in range(n_params)]
    return [f"w{i // 3 + 1}_{'xyz'[i % 3]}" for i in range(n_params)]


def trial_columns(n_params: int) -> list[str]:
    """The header of ``trials.csv``."""
    return (
        ["trial"]
        + param_names(n_params)
        + [
            "objective",
            "score",
            "distance",
            "best_trial",
            "best_objective",
            "best_score",
            "seconds",
            "propose_seconds",
            "stable",
            "effect",
            "success",
            "tracking_m",
            "status",
            "told",
            "error",
        ]
    )


def holds_run(root: str | os.PathLike) -> bool:
    """Whether ``root`` holds (the start of) a run: its ``run.json`` or ``trials.csv``."""
    root = Path(root)
    return (root / "run.json").is_file() or (root / "trials.csv").is_file()


class RunFolder:
    """Writes a run's artefacts under ``root`` (Hydra's output directory).

    ``RunFolder(root, ...)`` starts a new run: it writes the header of ``trials.csv`` (and
    empties ``features.jsonl``). :meth:`reopen` continues an interrupted one.

    Args:
        root: the run folder (created if missing).
        n_params: the number of searched parameters (columns after ``trial``): 3 L waypoint
            coordinates, 0 for a closed-loop controller.
    """

    def __init__(self, root: str | os.PathLike, n_params: int, *, _reopen: bool = False) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.trials_path = self.root / "trials.csv"
        self.features_path = self.root / "features.jsonl"
        self.best_policy_path = self.root / "best_policy.npz"
        self.summary_path = self.root / "summary.json"
        self._columns = trial_columns(n_params)
        self._n_params = n_params
        self.dropped_lines = 0
        if not _reopen:
            _write_atomically(self.trials_path, _csv_line(self._columns))
            _write_atomically(self.features_path, "")

    @classmethod
    def reopen(cls, root: str | os.PathLike, n_params: int) -> "RunFolder":
        """Continue the run in ``root``: check the header, cut off a half-written last line.

        Raises:
            ValueError: if ``trials.csv`` is missing or its header is not this run's (another
                task or policy wrote the folder).
        """
        folder = cls(root, n_params, _reopen=True)
        if not folder.trials_path.is_file():
            raise ValueError(f"{folder.trials_path} is missing: {root} is not a run folder that can be resumed.")
        header = next(csv.reader(io.StringIO(folder.trials_path.read_text().split("\n", 1)[0])), [])
        if header != folder._columns:
            first = next(
                (i for i, (a, b) in enumerate(zip(header, folder._columns)) if a != b),
                min(len(header), len(folder._columns)),
            )
            theirs, ours = (
                header[first] if first < len(header) else "(none)",
                folder._columns[first] if first < len(folder._columns) else "(none)",
            )
            raise ValueError(
                f"{folder.trials_path} has {len(header)} columns, this run writes {len(folder._columns)}; column "
                f"{first + 1} is {theirs!r} there and {ours!r} here: it was written by another task or policy "
                "configuration (or an older viptl), and cannot be resumed by this one."
            )
        rows = read_trials(folder.trials_path)
        folder.dropped_lines = _cut_partial_tail(folder.trials_path, keep_lines=1 + len(rows))
        kept = {r["trial"] for r in rows}
        features = [f for f in read_features(folder.features_path) if f[0] in kept]
        _write_atomically(folder.features_path, "".join(_features_line(k, v) for k, v in features))
        return folder

    def write_config(self, cfg: DictConfig) -> None:
        """Write ``config.yaml`` (resolved) atomically."""
        _write_atomically(self.root / "config.yaml", OmegaConf.to_yaml(cfg, resolve=True))

    def append(self, record: TrialRecord, features: np.ndarray | None = None) -> None:
        """Append ``record`` to ``trials.csv`` (after its ``features`` to ``features.jsonl``), each in one write."""
        params = np.asarray(record.params, dtype=float)
        if params.shape != (self._n_params,):
            raise ValueError(f"Expected {self._n_params} parameters, got shape {params.shape}.")
        if record.status not in TRIAL_STATUSES:
            raise ValueError(f"Trial status must be one of {TRIAL_STATUSES}, got {record.status!r}.")
        if features is not None:
            _append_line(self.features_path, _features_line(record.trial, features))
            failpoint("features")
        row = (
            [record.trial]
            + [_exact(v) for v in params]
            + [
                _exact(record.objective),
                _cell(record.score),
                _cell(record.distance),
                _int_cell(record.best_trial),
                _exact(record.best_objective),
                _cell(record.best_score),
                f"{record.seconds:.4g}",
                f"{record.propose_seconds:.4g}",
                int(record.stable),
                _cell(record.effect),
                "" if record.success is None else int(record.success),
                _cell(record.tracking_m),
                record.status,
                _exact(record.told),
                _one_line(record.error),
            ]
        )
        _append_line(self.trials_path, _csv_line(row), failpoint_name="row_write")
        failpoint("row")

    def write_summary(self, summary: dict) -> None:
        self.write_json(self.summary_path.name, summary)

    def write_json(self, name: str, contents: dict) -> Path:
        """Write ``contents`` to ``<root>/<name>`` atomically (a reader never sees half a file)."""
        path = self.root / name
        _write_atomically(path, json.dumps(contents, indent=2, default=_jsonable))
        return path


class RunLock:
    """An exclusive lock on a run folder (``<root>/.run.lock``) for as long as a process writes it.

    The operating system releases it when the process ends, however it ends, so a killed run
    can be resumed at once; a second process that tries to write the folder while the first
    runs is refused.

    Raises:
        RuntimeError: (from the constructor) another live process holds the folder.
    """

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.path = self.root / ".run.lock"
        self._file = open(self.path, "a+")
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._file.seek(0)
            holder = self._file.read().strip() or "another process"
            self._file.close()
            raise RuntimeError(
                f"{self.root} is being written by {holder}: two runs cannot write one run folder at once. "
                "Wait for it to finish (or stop it), or give this run another folder (hydra.run.dir=...)."
            ) from None
        self._file.seek(0)
        self._file.truncate()
        self._file.write(f"pid {os.getpid()} on {socket.gethostname()} since {_now()}\n")
        self._file.flush()

    def release(self) -> None:
        if not self._file.closed:
            fcntl.flock(self._file, fcntl.LOCK_UN)
            self._file.close()

    def __enter__(self) -> "RunLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


class RunStatus:
    """Keeps ``<run>/run.json`` up to date: "running", then complete, failed or interrupted.

    A new run gets a ``run_id`` (its recording's id); a resumed one keeps its record, and each
    resume is appended to ``resumes`` (when, where, from which trial).

    Args:
        folder: the run folder.
        identity: task, optimizer, objective (option names), seed, trials, ... (kept as given).
        resumed_at: the first trial this process runs when it resumes the run (None: a new run).
    """

    def __init__(self, folder: RunFolder, identity: dict, resumed_at: int | None = None) -> None:
        self._folder = folder
        here = {"host": socket.gethostname(), "pid": os.getpid()}
        previous = read_run_record(folder.root) if resumed_at is not None else {}
        if previous:
            self._record = {
                **previous,
                **identity,
                "status": "running",
                "finished": None,
                "error": None,
                "traceback": None,
                **here,
            }
            self._record["resumes"] = [
                *previous.get("resumes", []),
                {"at": _now(), "from_trial": int(resumed_at), **here},
            ]
        else:
            self._record = {
                "status": "running",
                **identity,
                "run_id": uuid.uuid4().hex,
                "started": _now(),
                "finished": None,
                **here,
                "error": None,
                "traceback": None,
                "resumes": [],
            }
        self._write()

    @property
    def resumed(self) -> bool:
        return bool(self._record.get("resumes"))

    @property
    def resumes(self) -> list[dict]:
        return list(self._record.get("resumes", []))

    @property
    def run_id(self) -> str:
        return self._record.get("run_id") or uuid.uuid5(uuid.NAMESPACE_URL, str(self._folder.root.resolve())).hex

    def complete(self) -> None:
        self._record.update(status="complete", finished=_now())
        self._write()

    def interrupted(self, err: BaseException) -> None:
        """Ctrl-C or SIGTERM: the run stopped cleanly after its last written trial and can be resumed."""
        self._record.update(status="interrupted", finished=_now(), error=f"{type(err).__name__}: {err}".rstrip(": "))
        self._write()

    def failed(self, err: BaseException) -> None:
        """Record ``err``, the exception that ended the run."""
        self._record.update(
            status="failed",
            finished=_now(),
            error=f"{type(err).__name__}: {err}",
            traceback="".join(traceback.format_exception(type(err), err, err.__traceback__))[-8000:],
        )
        self._write()

    def _write(self) -> None:
        self._folder.write_json("run.json", self._record)


def read_run_record(root: str | os.PathLike) -> dict:
    """``<root>/run.json`` as a dict ({} when missing or unreadable)."""
    try:
        record = json.loads((Path(root) / "run.json").read_text())
    except (OSError, ValueError):
        return {}
    return record if isinstance(record, dict) else {}


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _cell(value: float | None) -> str:
    """A CSV cell: the number, or empty for a value that does not exist (never 0)."""
    return "" if value is None else f"{value:.6g}"


def _exact(value: float | None) -> str:
    """A CSV cell that reads back as the same float64 (repr is the shortest exact form), or empty."""
    return "" if value is None else repr(float(value))


def _int_cell(value: int | None) -> str:
    return "" if value is None else str(int(value))


def _one_line(text: str | None) -> str:
    return "" if not text else " ".join(str(text).split())[:2000]


def _csv_line(cells: list) -> str:
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(cells)
    return buffer.getvalue()


def _features_line(trial: int, features: np.ndarray) -> str:
    values = [float(v) for v in np.asarray(features, dtype=float).reshape(-1)]
    return json.dumps({"trial": int(trial), "features": values}, allow_nan=True) + "\n"


def _append_line(path: Path, line: str, failpoint_name: str | None = None) -> None:
    """Append one complete line with a single ``write`` and flush it to disk.

    A kill between system calls leaves either all of the line or none of it; a kill inside the
    write (or a full disk) can leave a prefix, which has no newline and is dropped by readers.
    """
    data = line.encode()
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        if failpoint_name is not None:
            failpoint(failpoint_name, before_kill=lambda: os.write(fd, data[: len(data) // 2]))
        written = os.write(fd, data)
        if written != len(data):
            raise OSError(f"short write to {path}: {written} of {len(data)} bytes (disk full?)")
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_atomically(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _complete_text(path: Path) -> str:
    """The text of ``path`` up to its last newline: a line cut off by a kill is left out."""
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    return data[:end].decode(errors="replace")


def _cut_partial_tail(path: Path, keep_lines: int) -> int:
    """Truncate ``path`` after its first ``keep_lines`` lines; return how many (partial) lines went."""
    data = path.read_bytes()
    lines = data.splitlines(keepends=True)
    kept = b"".join(lines[:keep_lines])
    if kept != data:
        with open(path, "r+b") as f:
            f.truncate(len(kept))
            os.fsync(f.fileno())
    return len(lines) - keep_lines


def read_trials(path: str | os.PathLike) -> list[dict[str, float]]:
    """Read a ``trials.csv`` back as a list of rows (numbers as floats, ``trial`` as int).

    An empty cell (a score without an exemplary trajectory, a column an older run lacks, the
    best trial while none has succeeded) reads as NaN; ``status`` and ``error`` stay strings
    (``status`` "ok" for runs older than the column). A last line cut off by a kill, and any
    row that does not parse, end the rows read.
    """
    rows = []
    for row in csv.DictReader(io.StringIO(_complete_text(Path(path)))):
        try:
            parsed = {
                k: v if k in TEXT_COLUMNS else (float(v) if v else float("nan"))
                for k, v in row.items()
                if k is not None
            }
            if None in row or any(v is None for v in row.values()):
                raise ValueError("wrong number of cells")
            parsed["trial"] = int(parsed["trial"])
        except (TypeError, ValueError):
            break
        parsed.setdefault("status", "ok")
        rows.append(parsed)
    return rows


def read_features(path: str | os.PathLike) -> list[tuple[int, np.ndarray]]:
    """``features.jsonl`` as (trial, features (m,)) pairs; a cut-off last line is left out ([] if missing)."""
    path = Path(path)
    if not path.is_file():
        return []
    out = []
    for line in _complete_text(path).splitlines():
        try:
            item = json.loads(line)
            out.append((int(item["trial"]), np.asarray(item["features"], dtype=float)))
        except (ValueError, KeyError, TypeError):
            break
    return out


def _jsonable(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if hasattr(value, "__dataclass_fields__"):
        return asdict(value)
    raise TypeError(f"Cannot serialise {type(value).__name__} to JSON.")
