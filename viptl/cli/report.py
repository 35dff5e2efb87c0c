"""Compare the runs below a folder: a table, best-so-far curves and the runs left out.

    python -m viptl.cli.report outputs/multirun/<date>_<time>        # writes <dir>/report/
    python -m viptl.cli.report outputs/benchmarks/compare_optimizers --out /tmp/report

Every folder below ``<dir>`` that holds a ``trials.csv`` is a run (see :mod:`viptl.run.folder`).
Complete runs are grouped by (task, optimizer, objective) -- the Hydra option names from
``run.json`` (a method trained on n > 1 times the play data is ``<option>_<n>x``, see
:func:`method_label`) -- and their seeds averaged. A folder without ``run.json`` is named as it
is by ``summary.json`` (``rope``, ``TuRBO``, ``KeypointObjective``) or, when the run wrote none,
by the class names of ``config.yaml``'s ``_target_`` entries (``RopeTask``, ...).

The score is the best-so-far score: the hidden evaluation score (0..1) of the best trial by
objective so far (``best_score``). Runs on a demo read from a file have no score (empty cells):
their groups show "absent", never 0. The success rate is the share of runs whose kept execution
(the best trial by objective) achieved the task's effect (``success`` in ``trials.csv``).

Writes to the output folder: ``report.md`` (table, figures, warnings, runs not included),
``report.csv`` (one row per group) and ``<task>.png`` (mean +- std curves per group). Failed
and incomplete runs are listed, never averaged. Exit code 2 when there is nothing to report.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import socket
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from omegaconf import OmegaConf

from viptl.core.tree import flatten
from viptl.run.folder import read_trials

GROUPS = ("task", "optimizer", "objective")
LINE_STYLES = ("-", "--", "-.", ":")
CHECKPOINTS = (10, 25, 50)  # trials at which the table reports the best-so-far score
# config keys allowed to differ within a group: they change no trial (viptl.run.resume.RESUMABLE_KEYS but trials)
IGNORED_KEYS = re.compile(r"^(seed|paths(\..*)?|resume|workers|max_consecutive_failures)$")
RUN_FOLDER_HELP = "a run folder is one holding trials.csv, next to run.json, summary.json and config.yaml"


class ReportError(Exception):
    """Nothing to report (missing folder, no runs); the message says what was expected."""


@dataclass
class RunResult:
    """One run folder as read back.

    ``status`` is ``complete``, ``failed``, ``interrupted`` or ``incomplete`` (killed, or still
    running). ``failed_trials`` counts the trials whose status is not ok. ``best_so_far`` (n_trials,) is the
    ``best_score`` column (0..1; NaN where the run has no score) and ``seconds`` (n_trials,) the
    wall seconds of each trial. ``kept_success`` (n_trials,) is 1/0 when the execution kept after
    each trial achieved the task's effect, NaN where ``trials.csv`` does not say.
    ``config`` is ``config.yaml`` flattened to dotted keys (``optimizer.beta``).
    """

    path: Path
    task: str
    optimizer: str
    objective: str
    seed: int | None
    status: str
    trials_planned: int | None
    trials_done: int
    best_so_far: np.ndarray
    seconds: np.ndarray
    error: str | None = None
    config: dict[str, Any] = field(default_factory=dict)
    kept_success: np.ndarray = field(default_factory=lambda: np.zeros(0))
    failed_trials: int = 0

    @property
    def scored(self) -> bool:
        """False for a run without an exemplary trajectory (a demo read from a file)."""
        return bool(np.isfinite(self.best_so_far).any())

    @property
    def key(self) -> tuple[str, str, str]:
        return (self.task, self.optimizer, self.objective)


@dataclass
class GroupSummary:
    """The complete runs of one (task, optimizer, objective); curves are (max trials,), trial k at [k-1]."""

    task: str
    optimizer: str
    objective: str
    runs: list[RunResult]
    mean: np.ndarray  # best-so-far score at each trial over the runs that reached it
    std: np.ndarray  # population std (ddof=0) of the same
    count: np.ndarray  # how many runs reached each trial
    final: tuple[float, float]  # mean, std of each run's score at its last trial (NaN: no score)
    median_seconds: float  # median wall seconds per trial over all the group's trials
    success: tuple[int, int] = (0, 0)  # (runs whose kept execution achieved the effect, runs that say)

    @property
    def seeds(self) -> list[int | None]:
        return sorted((r.seed for r in self.runs), key=lambda s: (s is None, s))

    def at(self, trial: int) -> tuple[float, float] | None:
        """(mean, std) of the best-so-far score at ``trial`` (1-based), None if no run got there (NaN: no score)."""
        return (float(self.mean[trial - 1]), float(self.std[trial - 1])) if trial <= len(self.mean) else None

    @property
    def success_rate(self) -> str:
        """``"k/n"`` runs whose kept execution achieved the task's effect, or "—" when no run records it."""
        return "—" if self.success[1] == 0 else f"{self.success[0]}/{self.success[1]}"


@dataclass
class Summary:
    groups: list[GroupSummary]  # sorted by task, optimizer, objective
    excluded: list[RunResult]  # failed and incomplete runs
    warnings: list[str]


# ------------------------------------------------------------------------------ reading runs
def find_runs(root: str | Path, exclude: str | Path | None = None) -> list[RunResult]:
    """Every run folder below ``root`` (``root`` included), sorted by path; ``exclude``'s subtree is skipped."""
    root = Path(root)
    if not root.is_dir():
        problem = "is not a folder" if root.exists() else "does not exist"
        raise ReportError(f"{root} {problem}: give an outputs or multirun folder; {RUN_FOLDER_HELP}.")
    skip = Path(exclude).resolve() if exclude is not None else None
    skip = None if skip == root.resolve() else skip  # --out <dir> itself: nothing to skip
    folders = [
        p.parent for p in sorted(root.rglob("trials.csv")) if skip is None or not p.resolve().is_relative_to(skip)
    ]
    if not folders:
        raise ReportError(f"No run folders below {root}: {RUN_FOLDER_HELP} (one per run).")
    return [read_run(folder) for folder in folders]


def read_run(folder: Path) -> RunResult:
    """Read one run folder; tolerant of a missing or half-written file (a killed run)."""
    meta = _read_json(folder / "run.json")
    summary = _read_json(folder / "summary.json")
    tree = _read_config(folder / "config.yaml")
    config = flatten(tree)
    best, seconds, kept_success, failed_trials = _read_trials(folder / "trials.csv")
    names = {g: meta.get(g) or summary.get(g) or _class_name(tree.get(g)) for g in GROUPS}
    names["optimizer"] = method_label(names["optimizer"], config)
    planned = _first(meta.get("trials"), config.get("trials"), summary.get("trials"))
    seed = _first(meta.get("seed"), config.get("seed"), summary.get("seed"))
    status = meta.get("status") or ("complete" if summary else "incomplete")
    error = meta.get("error")
    if status == "complete" and (not len(best) or (planned is not None and len(best) < int(planned))):
        status, error = "incomplete", f"marked complete but trials.csv has {len(best)} of {planned} rows"
    elif status == "interrupted":
        error = f"{error or 'interrupted'}; continue it with resume={folder}"
    elif status not in ("complete", "failed"):
        gone = _gone(meta)
        status, error = (
            "incomplete",
            (f"{gone}; continue it with resume={folder}" if gone and gone != STILL_RUNNING else gone or error),
        )
    return RunResult(
        path=folder,
        seed=None if seed is None else int(seed),
        status=status,
        trials_planned=None if planned is None else int(planned),
        trials_done=len(best),
        best_so_far=best,
        seconds=seconds,
        error=error,
        config=config,
        kept_success=kept_success,
        failed_trials=failed_trials,
        **names,
    )


STILL_RUNNING = "still running"


def _gone(meta: dict) -> str | None:
    """A note when a run marked running on this host has no live process (killed, or the machine stopped)."""
    pid, host = meta.get("pid"), meta.get("host")
    if not pid or host != socket.gethostname():
        return None
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return f"marked running, but its process {pid} on {host} is gone (killed?)"
    except PermissionError:
        pass  # alive, another user's
    return STILL_RUNNING


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {}


def _read_config(path: Path) -> dict:
    try:
        return OmegaConf.to_container(OmegaConf.load(path), resolve=False)
    except Exception:  # missing or unreadable: the names then come from run.json / summary.json
        return {}


def _read_trials(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(best_score, seconds, kept execution's success) per trial, and the number of failed trials.

    An empty score cell (no exemplary trajectory, or no successful trial yet), an empty success
    cell or a missing success column reads as NaN; a cut-off last line is not read
    (:func:`viptl.run.folder.read_trials`).
    """
    rows = read_trials(path)
    success = [r.get("success", float("nan")) for r in rows]
    kept = []
    nan = float("nan")
    for r in rows:
        k = r.get("best_trial", nan)
        kept.append(success[int(k) - 1] if np.isfinite(k) and 1 <= k <= len(success) else float("nan"))
    best = [r.get("best_score", nan) for r in rows]
    seconds = [r.get("seconds", nan) for r in rows]
    failed = sum(r["status"] != "ok" for r in rows)
    return np.asarray(best, dtype=float), np.asarray(seconds, dtype=float), np.asarray(kept, dtype=float), failed


def _first(*values):
    return next((v for v in values if v is not None), None)


def method_label(option: str, config: dict[str, Any]) -> str:
    """The optimizer option's name, with ``_<n>x`` when the method trains on n > 1 stretches of play
    (``optimizer.data_scale``), so ``optimizer=direct optimizer.data_scale=2`` and ``optimizer=direct_2x``
    are one group, "direct_2x", and never averaged with ``direct``."""
    scale = config.get("optimizer.data_scale")
    if scale is None or scale == 1:
        return option
    suffix = f"_{int(scale) if float(scale).is_integer() else scale}x"
    return option if option.endswith(suffix) else option + suffix


def _class_name(node: Any) -> str:
    """The class name that ``node``'s ``_target_`` names (``viptl.search.turbo.TuRBO`` -> ``TuRBO``), or "unknown"."""
    target = node.get("_target_") if isinstance(node, dict) else None
    return "unknown" if target is None else str(target).rsplit(".", 1)[-1]


# -------------------------------------------------------------------------------- summarising
def summarise(runs: list[RunResult], root: str | Path | None = None) -> Summary:
    """Group the complete runs, compute their curves and collect the warnings (paths relative to ``root``)."""
    complete = [r for r in runs if r.status == "complete"]
    excluded = [r for r in runs if r.status != "complete"]
    by_key: dict[tuple[str, str, str], list[RunResult]] = {}
    for run in complete:
        by_key.setdefault(run.key, []).append(run)
    groups, warnings = [], []
    for key in sorted(by_key):
        members = by_key[key]
        groups.append(_summarise_group(key, members))
        warnings += _group_warnings(key, members, Path(root) if root is not None else None)
    return Summary(groups=groups, excluded=excluded, warnings=warnings)


def _summarise_group(key: tuple[str, str, str], runs: list[RunResult]) -> GroupSummary:
    n = max(r.trials_done for r in runs)
    scores = np.full((len(runs), n), np.nan)
    for i, run in enumerate(runs):
        scores[i, : run.trials_done] = run.best_so_far
    reached = ~np.isnan(scores)
    count = reached.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):  # no run scored: NaN ("absent"), never 0
        mean = np.where(reached, scores, 0.0).sum(axis=0) / count
        std = np.sqrt(np.where(reached, (scores - mean) ** 2, 0.0).sum(axis=0) / count)
    finals = np.array([r.best_so_far[-1] for r in runs])
    finals = finals[np.isfinite(finals)]
    final = (float(finals.mean()), float(finals.std())) if len(finals) else (float("nan"), float("nan"))
    kept = np.array([r.kept_success[-1] if len(r.kept_success) else np.nan for r in runs])
    known = kept[np.isfinite(kept)]
    seconds = np.concatenate([r.seconds for r in runs])
    return GroupSummary(
        *key,
        runs=runs,
        mean=mean,
        std=std,
        count=count,
        final=final,
        median_seconds=float(np.median(seconds)),
        success=(int(known.sum()), len(known)),
    )


def _group_warnings(key: tuple[str, str, str], runs: list[RunResult], root: Path | None) -> list[str]:
    name = "/".join(key)
    out = []
    seeds = [r.seed for r in runs]
    for r in runs:
        if r.failed_trials:
            out.append(
                f"{name}: {_relative(r.path, root)} has {r.failed_trials} failed trial(s) of {r.trials_done} "
                "(see the status and error columns of its trials.csv)"
            )
    for seed in sorted({s for s in seeds if seeds.count(s) > 1}, key=str):
        paths = ", ".join(_relative(r.path, root) for r in runs if r.seed == seed)
        out.append(f"{name}: seed {seed} appears {seeds.count(seed)} times ({paths}); all are averaged")
    keys = sorted({k for r in runs for k in r.config if not IGNORED_KEYS.match(k)})
    differing = [k for k in keys if len({repr(r.config.get(k, "<missing>")) for r in runs}) > 1]
    if differing:
        more = f" and {len(differing) - 5} more" if len(differing) > 5 else ""
        out.append(
            f"{name}: the runs' configs differ in {', '.join(differing[:5])}{more} "
            "(besides seed and paths): check that no ablation is mixed in"
        )
    return out


# ----------------------------------------------------------------------------------- writing
def write_report(root: str | Path, out: str | Path | None = None) -> dict[str, Path]:
    """Read the runs below ``root`` and write the report to ``out`` (default ``<root>/report``).

    Returns the written paths: ``{"markdown": ..., "csv": ..., "<task>": <task>.png, ...}``.
    """
    return _write(Path(root), out)[1]


def _write(root: Path, out: str | Path | None) -> tuple[Summary, dict[str, Path]]:
    out = Path(out) if out is not None else root / "report"
    runs = find_runs(root, exclude=out)
    summary = summarise(runs, root)
    out.mkdir(parents=True, exist_ok=True)
    written = {"markdown": out / "report.md", "csv": out / "report.csv"}
    colours = _colours(summary)
    for task in sorted({g.task for g in summary.groups}):
        written[task] = plot_task(task, [g for g in summary.groups if g.task == task], out, colours)
    written["markdown"].write_text(markdown(root, runs, summary, written))
    write_csv(summary, written["csv"])
    return summary, written


def markdown_table(groups: list[GroupSummary]) -> str:
    """The results table, one row per group."""
    head = [
        "task",
        "optimizer",
        "objective",
        "seeds",
        *(f"score @{k}" for k in CHECKPOINTS),
        "final",
        "success",
        "s/trial",
    ]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g in groups:
        cells = [
            g.task,
            g.optimizer,
            g.objective,
            f"{len(g.runs)} ({', '.join(map(str, g.seeds))})",
            *(_mean_std(g.at(k)) for k in CHECKPOINTS),
            _mean_std(g.final),
            g.success_rate,
            f"{g.median_seconds:.2f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown(root: Path, runs: list[RunResult], summary: Summary, written: dict[str, Path]) -> str:
    n_in = sum(len(g.runs) for g in summary.groups)
    text = [
        f"# Run comparison: {root}",
        "",
        f"{len(runs)} run folders: {n_in} complete and included, {len(summary.excluded)} not included.",
        "",
        "Score: best-so-far evaluation score (0..1) of the best trial by objective so far, mean ± std "
        "(population) over the runs that reached the trial; final = each run's last trial; "
        '"absent" = the runs\' demo has no exemplary trajectory (a video file), so nothing was scored; '
        "success = runs whose kept execution achieved the task's effect (task.effect above its threshold); "
        "s/trial = median wall seconds per trial.",
        "",
        markdown_table(summary.groups) if summary.groups else "No complete runs.",
        "",
        "## Figures",
        "",
    ]
    text += [f"![{task}]({path.name})" for task, path in written.items() if path.suffix == ".png"] or ["None."]
    text += ["", "## Warnings", ""] + ([f"- {w}" for w in summary.warnings] or ["None."])
    text += ["", "## Runs not included", ""]
    if summary.excluded:
        text += ["| run | task | optimizer | objective | seed | status | trials | error / note |", "|" + "---|" * 8]
        for r in summary.excluded:
            cells = [
                _relative(r.path, root),
                r.task,
                r.optimizer,
                r.objective,
                str(_first(r.seed, "?")),
                r.status,
                f"{r.trials_done} / {r.trials_planned if r.trials_planned is not None else '?'}",
                r.error or "",
            ]
            text.append("| " + " | ".join(c.replace("|", "\\|").replace("\n", " ") for c in cells) + " |")
    else:
        text.append("None: every run folder is complete and included.")
    return "\n".join(text) + "\n"


def write_csv(summary: Summary, path: Path) -> None:
    """One row per group; empty cells where no run reached a checkpoint."""
    header = ["task", "optimizer", "objective", "n_runs", "seeds"]
    header += [f"score_at_{k}_{s}" for k in CHECKPOINTS for s in ("mean", "std")]
    header += ["final_mean", "final_std", "success_runs", "success_known", "median_s_per_trial"]
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(header)
        for g in summary.groups:
            at = [v for k in CHECKPOINTS for v in (g.at(k) or ("", ""))]
            writer.writerow(
                [
                    g.task,
                    g.optimizer,
                    g.objective,
                    len(g.runs),
                    ";".join(map(str, g.seeds)),
                    *(_number(v) for v in [*at, *g.final]),
                    *g.success,
                    _number(g.median_seconds),
                ]
            )


def plot_task(task: str, groups: list[GroupSummary], out: Path, colours: dict) -> Path:
    """``<out>/<task>.png``: best-so-far score per trial, mean line and ± std band per group."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg  # the Agg backend, no pyplot state
    from matplotlib.figure import Figure
    from matplotlib.ticker import MaxNLocator

    fig = Figure(figsize=(6.4, 4.2), dpi=120)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for g in groups:
        trials = np.arange(1, len(g.mean) + 1)
        colour, style = colours[(g.optimizer, g.objective)]
        ax.plot(trials, g.mean, color=colour, lw=1.8, ls=style, label=f"{g.optimizer} ({g.objective}), n={len(g.runs)}")
        ax.fill_between(
            trials, np.clip(g.mean - g.std, 0, 1), np.clip(g.mean + g.std, 0, 1), color=colour, alpha=0.2, lw=0
        )
    ax.set(
        title=task,
        xlabel="trial",
        ylabel="score of the best trial so far (by objective)",
        ylim=(-0.02, 1.02),
        xlim=(1, max(len(g.mean) for g in groups)),
    )
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = out / (re.sub(r"[^\w.-]", "_", task) + ".png")
    fig.savefig(path)
    return path


def _colours(summary: Summary) -> dict[tuple[str, str], tuple[Any, str]]:
    """A colour and a line style per (optimizer, objective), the same in every task's figure.

    The line styles keep methods with the same curve (all at 0, say) visible on top of each other.
    """
    from matplotlib import colormaps

    pairs = sorted({(g.optimizer, g.objective) for g in summary.groups})
    cmap = colormaps["tab10" if len(pairs) <= 10 else "tab20"]
    return {pair: (cmap(i % cmap.N), LINE_STYLES[i % len(LINE_STYLES)]) for i, pair in enumerate(pairs)}


def _mean_std(value: tuple[float, float] | None) -> str:
    if value is None:
        return "—"
    return "absent" if not np.isfinite(value[0]) else f"{value[0]:.3f} ± {value[1]:.3f}"


def _number(value) -> str:
    return "" if value == "" or not np.isfinite(value) else f"{value:.6g}"


def _relative(path: Path, root: Path | None) -> str:
    if root is None:
        return str(path)
    try:
        return str(path.relative_to(root)) or "."
    except ValueError:
        return str(path)


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit code (0 written, 2 nothing to report)."""
    parser = argparse.ArgumentParser(prog="python -m viptl.cli.report", description=__doc__.split("\n")[0])
    parser.add_argument("dir", type=Path, help="an outputs or Hydra multirun folder holding run folders")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: <dir>/report)")
    args = parser.parse_args(argv)
    try:
        summary, written = _write(args.dir, args.out)
    except ReportError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(summary.groups) if summary.groups else "No complete runs.")
    for warning in summary.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    if summary.excluded:
        print(f"{len(summary.excluded)} run(s) not included: see {written['markdown']}", file=sys.stderr)
    for path in written.values():
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
