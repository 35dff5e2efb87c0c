"""ViPTL against its baselines: best-so-far hidden score after 10, 25 and 50 trials.

    python benchmarks/compare_optimizers.py                       # 3 tasks x 4 optimizers x seeds 0-2, 50 trials
    python benchmarks/compare_optimizers.py --tasks wiping --seeds 0 --trials 20
    python benchmarks/compare_optimizers.py --report-only         # re-print the table from finished runs

Every run is ``python run.py task=T optimizer=O seed=S trials=N threads=1`` with the default
(keypoint) objective, in its own folder under ``--out`` (default
``outputs/benchmarks/compare_optimizers``), ``--jobs`` at a time (one torch thread each).
Finished runs (a ``summary.json``) are not run again, so an interrupted benchmark resumes
where it stopped. Runs go seed by seed, so a partial benchmark has whole seeds.

The figure of a run after k trials is the hidden score of the execution it would keep: the
best trial by objective among the first k (``best_score`` in ``trials.csv``). The table gives
its mean +- std over seeds, and the median seconds per trial. Targets, for every task: viptl
>= 0.8 at trial 50, and viptl ahead of turbo, bo and random at trials 10 and 50.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
CHECKPOINTS = (10, 25, 50)


def run_dir(out: Path, task: str, optimizer: str, seed: int) -> Path:
    return out / task / f"{optimizer}_seed{seed}"


def launch(out: Path, task: str, optimizer: str, seed: int, trials: int, overrides: list[str]) -> str:
    folder = run_dir(out, task, optimizer, seed)
    if (folder / "summary.json").exists():
        return f"{task} {optimizer} seed {seed}: done before"
    folder.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "run.py", f"task={task}", f"optimizer={optimizer}", f"seed={seed}", f"trials={trials}",
           "threads=1", f"hydra.run.dir={folder}", *overrides]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    started = time.perf_counter()
    with open(folder / "stdout.log", "w") as log:
        result = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
    status = "ok" if result.returncode == 0 else f"FAILED (exit {result.returncode}, see {folder / 'stdout.log'})"
    return f"{task} {optimizer} seed {seed}: {status} in {time.perf_counter() - started:.0f} s"


def read_run(folder: Path) -> dict | None:
    """Best-so-far scores (by objective) and seconds per trial of a finished run, or None."""
    if not (folder / "summary.json").exists():
        return None
    with open(folder / "trials.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    return {"best_score": np.array([float(r["best_score"]) for r in rows]), "seconds": np.array([float(r["seconds"]) for r in rows])}


def table(out: Path, tasks: list[str], optimizers: list[str], seeds: list[int], trials: int) -> str:
    checkpoints = [k for k in CHECKPOINTS if k <= trials] or [trials]
    head = "| task | optimizer | seeds | " + " | ".join(f"score @{k}" for k in checkpoints) + " | s/trial |"
    lines = [head, "|" + "---|" * (4 + len(checkpoints))]
    for task in tasks:
        for optimizer in optimizers:
            runs = [r for s in seeds if (r := read_run(run_dir(out, task, optimizer, s))) is not None]
            if not runs:
                lines.append(f"| {task} | {optimizer} | 0 | " + " | ".join("-" for _ in checkpoints) + " | - |")
                continue
            cells = []
            for k in checkpoints:
                values = [r["best_score"][k - 1] for r in runs if len(r["best_score"]) >= k]
                cells.append(f"{np.mean(values):.3f} ± {np.std(values):.3f}" if values else "-")
            seconds = np.median(np.concatenate([r["seconds"] for r in runs]))
            lines.append(f"| {task} | {optimizer} | {len(runs)} | " + " | ".join(cells) + f" | {seconds:.1f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["wiping", "rope", "stirring"])
    parser.add_argument("--optimizers", nargs="+", default=["viptl", "bo", "turbo", "random"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (one torch thread each)")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "benchmarks" / "compare_optimizers")
    parser.add_argument("--report-only", action="store_true", help="print the table of finished runs and exit")
    parser.add_argument("overrides", nargs="*", help="config overrides for every run, e.g. objective=trajectory")
    args = parser.parse_args()

    if not args.report_only:
        jobs = [(t, o, s) for s in args.seeds for t in args.tasks for o in args.optimizers]
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            for line in pool.map(lambda j: launch(args.out, *j, args.trials, args.overrides), jobs):
                print(line, flush=True)
    text = table(args.out, args.tasks, args.optimizers, args.seeds, args.trials)
    print()
    print(text)
    (args.out / "table.md").parent.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(text + "\n")
    print(f"\nTargets: viptl >= 0.8 at trial 50 and ahead of the others at trials 10 and 50 on every task. Table: {args.out / 'table.md'}")


if __name__ == "__main__":
    main()
