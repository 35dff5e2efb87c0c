"""The wall time of a sweep: ``python run.py -m experiment=paper_sim`` (72 runs of 50 trials) on this machine.

    python -m benchmarks.sweep_time                             # the paper's study; resumes one left unfinished
    python -m benchmarks.sweep_time --report-only               # the table of the runs finished so far
    python -m benchmarks.sweep_time task=wiping optimizer=viptl,bo   # a smaller sweep: overrides go to run.py

Runs the sweep as a user types it, into ``--dir`` (``hydra.sweep.dir``), with ``resume=true``, so a
sweep stopped half-way goes on where it stopped (finished runs are not run again) and the figure is
taken over as many sittings as it needs. The table reads every run folder of the sweep: its
``run.json`` (started, finished, status), per optimizer and task the runs finished and their median
minutes; and for the whole sweep the span from the first run's start to the last run's finish, the
sum of the runs' minutes over the cores (what two jobs at a time cannot beat), and, where runs are
left, an estimate of the whole sweep (every unfinished run costing the median of its optimizer's
finished runs on its task, else on any task), marked as such. Cache entries written while the
sweep ran are counted: on a filled cache there are none, and the figure is the target's.

Target (issue 39): the paper's study ≤ 45 min on 2 cores, on a filled cache.
"""

from __future__ import annotations

import itertools
import os
import statistics
import subprocess
import sys
import time
from collections import defaultdict
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import yaml

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import ROOT
from viptl.run.folder import read_run_record

TARGET_MIN = 45.0


@dataclass(frozen=True)
class RunTime:
    """One run folder of a sweep: what it ran and, once finished, when."""

    task: str
    optimizer: str
    seed: int
    status: str
    started: float | None
    finished: float | None
    resumed: bool = False

    @property
    def minutes(self) -> float | None:
        """Minutes from start to finish of a run finished in one go (None for one unfinished or resumed)."""
        if self.status != "complete" or self.resumed or self.started is None or self.finished is None:
            return None
        return (self.finished - self.started) / 60


def _time(stamp: str | None) -> float | None:
    return None if not stamp else datetime.fromisoformat(stamp).timestamp()


def read_runs(sweep: Path) -> list[RunTime]:
    """Every run folder of ``sweep`` that has a ``run.json``, in the sweep's order."""
    runs = []
    for path in sorted(sweep.glob("*/run.json"), key=lambda p: int(p.parent.name.split("_")[0])):
        info = read_run_record(path.parent)
        if not info:  # unreadable
            continue
        runs.append(
            RunTime(
                task=info["task"],
                optimizer=info["optimizer"],
                seed=int(info["seed"]),
                status=info.get("status", "unknown"),
                started=_time(info.get("started")),
                finished=_time(info.get("finished")),
                resumed=bool(info.get("resumes")),
            )
        )
    return runs


def planned_runs(sweep: Path) -> list[tuple[str, str, int]]:
    """(task, optimizer, seed) of every run the sweep launches, from Hydra's ``multirun.yaml``.

    The sweeper's lists, each replaced by a list given on the command line (``task=wiping,rope``);
    empty when Hydra has not written the file yet.
    """
    path = sweep / "multirun.yaml"
    if not path.exists():
        return []
    config = yaml.safe_load(path.read_text())
    params = {k: str(v).split(",") for k, v in (config["hydra"]["sweeper"].get("params") or {}).items()}
    for override in config["hydra"]["overrides"]["task"]:
        key, _, value = override.partition("=")
        if key in ("task", "optimizer", "seed"):
            params[key] = value.split(",")
    # A group not swept runs its one choice; the seed, its one value.
    single = {**config["hydra"].get("runtime", {}).get("choices", {}), "seed": config.get("seed", 0)}
    values = {key: params.get(key, [str(single.get(key, ""))]) for key in ("task", "optimizer", "seed")}
    return [(t, o, int(s)) for t, o, s in itertools.product(values["task"], values["optimizer"], values["seed"])]


def _median(values: list[float]) -> float | None:
    return statistics.median(values) if values else None


def table(runs: list[RunTime], planned: list[tuple[str, str, int]], jobs: int) -> str:
    """The markdown tables: minutes per optimizer and task, then the sweep's span, sum and estimate."""
    tasks = list(dict.fromkeys([t for t, _, _ in planned] + [r.task for r in runs]))
    optimizers = list(dict.fromkeys([o for _, o, _ in planned] + [r.optimizer for r in runs]))
    done = [r for r in runs if r.minutes is not None]
    minutes: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in done:
        minutes[(r.task, r.optimizer)].append(r.minutes)

    lines = [
        "| optimizer | " + " | ".join(f"{t}: runs, median min" for t in tasks) + " | sum min |",
        "|---|" + "---|" * (len(tasks) + 1),
    ]
    for o in optimizers:
        cells = []
        for t in tasks:
            m = minutes.get((t, o), [])
            n_planned = sum(1 for p in planned if p[:2] == (t, o)) or len(m)
            cells.append(f"{len(m)}/{n_planned}, {_median(m):.2f}" if m else f"0/{n_planned}, -")
        total = sum(sum(minutes.get((t, o), [])) for t in tasks)
        lines.append(f"| {o} | " + " | ".join(cells) + f" | {total:.1f} |")

    out = ["\n".join(lines), ""]
    finished_keys = {(r.task, r.optimizer, r.seed) for r in done}
    left = [p for p in planned if p not in finished_keys]
    run_sum = sum(r.minutes for r in done)
    summary = [f"- runs finished in one go: {len(done)} of {len(planned) or len(runs)}"]
    resumed = sum(1 for r in runs if r.resumed)
    if resumed:
        summary.append(f"- runs resumed (their time is not counted; the estimate prices them as runs left): {resumed}")
    if done:
        span = (max(r.finished for r in done) - min(r.started for r in done)) / 60
        summary.append(f"- span, first start to last finish: **{span:.1f} min**")
        summary.append(f"- the runs' minutes summed: {run_sum:.1f} min ({run_sum / jobs:.1f} min over {jobs} jobs)")
    if left and done:
        guess = 0.0
        for t, o, _ in left:
            same = minutes.get((t, o)) or [r.minutes for r in done if r.optimizer == o]
            guess += _median(same) if same else _median([r.minutes for r in done])
        estimate = (run_sum + guess) / jobs
        summary.append(
            f"- **estimate** of the whole sweep ({len(left)} runs left at their optimizer's median): "
            f"{estimate:.0f} min over {jobs} jobs (target ≤ {TARGET_MIN:.0f} min)"
        )
    elif done:
        summary.append(f"- target ≤ {TARGET_MIN:.0f} min: {'met' if span <= TARGET_MIN else 'missed'}")
    out.append("\n".join(summary))
    return "\n".join(out)


def cache_entries_since(cache: Path, since: float) -> int:
    """Files of the artefact cache written at or after ``since`` (seconds since the epoch), locks left out."""
    if not cache.exists():
        return 0
    return sum(1 for p in cache.rglob("*") if p.is_file() and p.suffix != ".lock" and p.stat().st_mtime >= since)


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_argument(
        "--dir",
        type=Path,
        default=ROOT / "outputs" / "benchmarks" / "sweep_time" / "paper_sim",
        help="the sweep's folder (hydra.sweep.dir; default: %(default)s)",
    )
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="the jobs the launcher runs at once")
    parser.add_argument("--report-only", action="store_true", help="print the table of the runs finished so far")
    args = parser.parse_args()
    sweep = args.dir.resolve()
    if not args.report_only:
        command = [
            sys.executable,
            "run.py",
            "-m",
            "experiment=paper_sim",
            f"hydra.sweep.dir={sweep}",
            "resume=true",
            *args.overrides,
        ]
        print("$ " + " ".join(command[1:]), flush=True)
        started = time.time()
        result = subprocess.run(command, cwd=ROOT)
        wall = (time.time() - started) / 60
        built = cache_entries_since(ROOT / "outputs" / "cache", started)
        print(f"\nthis sitting: {wall:.1f} min, exit status {result.returncode}, {built} cache entries written")
    print(table(read_runs(sweep), planned_runs(sweep), args.jobs))


if __name__ == "__main__":
    main()
