"""Same trials before and after a change: short runs of every method, compared row by row.

A refactor, a speed-up or a clean-up that should change no result is checked by running the
same short runs on the code before and after it and comparing their ``trials.csv`` cell by cell
(every column but the wall-clock ``seconds`` and ``propose_seconds``)::

    git worktree add /tmp/before <commit before>
    (cd /tmp/before && python -m benchmarks.equivalence run --out /tmp/eq/before)
    python -m benchmarks.equivalence run --out /tmp/eq/after
    python -m benchmarks.equivalence compare /tmp/eq/before /tmp/eq/after

``run`` executes, per task, each method of :data:`RUNS` for a few trials on a small cache of its
own under ``<out>/cache`` (90 s of play per embodiment, 150 training steps: the same code paths as
the defaults, at a fraction of the cost), one torch thread, one run after another; Hydra
overrides given on the command line apply to every run. ``compare`` prints one line per run and
exits with 1 when any run differs. About 4 minutes per task on 2 cores. The outcome of a change
goes to ``benchmarks/results/equivalence.md``.
"""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import ROOT

SMALL_CACHE = ("play.duration_s=90", "perception.steps=150", "threads=1", "workers=1")
"""Overrides of every run: a small cache that every method's code paths still go through."""

RUNS: dict[str, tuple[str, ...]] = {
    "viptl": ("optimizer=viptl", "trials=5"),
    "bo": ("optimizer=bo", "trials=5"),
    "mbil": ("optimizer=mbil", "trials=2"),
    "turbo": ("optimizer=turbo", "trials=3"),
    "random": ("optimizer=random", "trials=3"),
    "direct": ("optimizer=direct", "trials=2"),
    "direct2x": ("optimizer=direct_2x", "trials=2"),
    "viptl_paper": ("optimizer=viptl_paper", "trials=3"),
    "oracle": ("objective=trajectory", "optimizer=viptl", "trials=3", "logger=none"),
    "fixed": ("periodicity=fixed", "periodicity.n_periods=3", "optimizer=viptl", "trials=2"),
}
"""Each method's short run: its name (the run folder's suffix) and its overrides."""

WALL_TIMES = {"seconds", "propose_seconds"}
"""Columns of ``trials.csv`` that measure time, not results: never compared."""


def run_all(out: Path, tasks: list[str], overrides: list[str]) -> list[str]:
    """Run every task x method of :data:`RUNS` into ``out/<task>_<name>/``; the names of the runs that failed."""
    out.mkdir(parents=True, exist_ok=True)
    failed = []
    for task in tasks:
        for name, run_overrides in RUNS.items():
            folder = out / f"{task}_{name}"
            where = [f"paths.cache_dir={out / 'cache'}", f"hydra.run.dir={folder}"]
            command = [sys.executable, "run.py", f"task={task}", *SMALL_CACHE, *where, *run_overrides, *overrides]
            with open(out / f"{task}_{name}.log", "w") as log:
                result = subprocess.run(command, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
            print(f"{task}_{name}: {'ok' if result.returncode == 0 else 'FAILED (see its .log)'}", flush=True)
            if result.returncode != 0:
                failed.append(folder.name)
    return failed


def compare(before: Path, after: Path) -> list[str]:
    """One line per run of ``before``: identical, or where its rows differ from ``after``'s."""
    lines = []
    for path in sorted(before.glob("*/trials.csv")):
        other = after / path.parent.name / "trials.csv"
        if not other.is_file():
            lines.append(f"{path.parent.name}: MISSING in {after}")
            continue
        with open(path) as a, open(other) as b:
            rows_a, rows_b = list(csv.DictReader(a)), list(csv.DictReader(b))
        header_a, header_b = list(rows_a[0]) if rows_a else [], list(rows_b[0]) if rows_b else []
        cells = [
            (i + 1, key, x[key], y.get(key))
            for i, (x, y) in enumerate(zip(rows_a, rows_b))
            for key in x
            if key not in WALL_TIMES and x[key] != y.get(key)
        ]
        if header_a != header_b:
            lines.append(f"{path.parent.name}: DIFFERENT columns ({sorted(set(header_a) ^ set(header_b))})")
        elif cells or len(rows_a) != len(rows_b):
            first = cells[0] if cells else None
            counts = f"{len(cells)} cells, {len(rows_a)} vs {len(rows_b)} rows"
            lines.append(f"{path.parent.name}: DIFFERENT ({counts}; first {first})")
        else:
            lines.append(f"{path.parent.name}: identical ({len(rows_a)} rows)")
    return lines


def main(argv: list[str] | None = None) -> int:
    parser = BenchmarkParser(__doc__)
    parser.add_argument("action", choices=("run", "compare"), help="run the short runs, or compare two folders of them")
    parser.add_argument("folders", nargs="*", type=Path, help="compare: the BEFORE and AFTER folders")
    parser.add_tasks(default=["wiping", "rope", "stirring"])
    parser.add_out(None, "run: the folder of the runs (and of their cache)")
    args = parser.parse_args(argv)
    if args.action == "run":
        if args.out is None or args.folders:
            parser.error("run takes --out FOLDER and no positional folders")
        return 1 if run_all(args.out, args.tasks, args.overrides) else 0
    if len(args.folders) != 2:
        parser.error("compare takes two folders: BEFORE AFTER")
    lines = compare(*args.folders)
    print("\n".join(lines) if lines else f"no runs in {args.folders[0]}")
    same = bool(lines) and all(": identical" in line for line in lines)
    print("all identical" if same else "DIFFERENT")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
