"""ViPTL against its baselines: best-so-far hidden score after 10, 25 and 50 trials, success, tracking.

    python -m benchmarks.compare_optimizers                 # every task x 10 methods x seeds 0-2 (+ demo seeds 1, 2)
    python -m benchmarks.compare_optimizers --optimizers viptl cmaes lognei   # three searches, one warm start
    python -m benchmarks.compare_optimizers --optimizers direct direct_2x mbil --demo-seeds
    python -m benchmarks.compare_optimizers objective=trajectory --out outputs/benchmarks/compare_oracle
    python -m benchmarks.compare_optimizers --tasks wiping --seeds 0 --trials 20 --device cuda
    python -m benchmarks.compare_optimizers --report-only   # re-print the table from finished runs

Figures: ``benchmarks/results/compare_optimizers_keypoint.md`` (the keypoint objective),
``compare_optimizers_oracle.md`` (``objective=trajectory``), ``compare_baselines_keypoint.md``
(Direct Imitation, MBIL) and ``compare_optimizers_keypoint_warm_start.md`` (viptl's warm start).

Every run is ``python run.py task=T optimizer=O seed=S trials=N threads=1 perception.device=D``
with the default (keypoint) objective unless an override says otherwise, in its own folder under
``--out`` (default ``outputs/benchmarks/compare_optimizers``), ``--jobs`` at a time (one torch
thread each). For the optimizers of ``--demo-seed-optimizers`` (viptl and viptl_paper) it adds one
run per task and demo seed of ``--demo-seeds`` (1 and 2: demos of another speed and phase) with
``demo.seed=D`` at optimizer seed 0. Finished runs (a ``summary.json``) are not run again, so an
interrupted benchmark resumes where it stopped. Runs go seed by seed, so a partial benchmark has
whole seeds.

The figure of a run after k trials is the hidden score of the execution it would keep: the
best trial by objective among the first k (``best_score`` in ``trials.csv``), against its demo's
exemplary trajectory. The table gives its mean +- std over the runs, the share of runs whose
kept execution (after the last trial) achieved the task's effect, the largest tracking error
of the kept executions (mm: executed vs planned position), the median seconds per trial, and
"objective ~ score": the median over runs of Spearman's rank correlation between the objective and
the hidden score over the trials each run made (near 1: the objective ranked what the method
tried as the score does, so the search limits it; low: the objective does; "-" where every trial
scored alike, e.g. Direct Imitation's). Targets, for every task: viptl >= 0.85 after 50 trials and
>= 0.7 after 10 over its 5 runs (3 seeds + 2 demo seeds), the effect in >= 4 of 5, ahead of bo,
turbo and random by >= 0.1 after 50 trials; kept skills tracked within 10 mm. With
``objective=trajectory``: viptl >= 0.9 after 50.

The methods are the options of ``conf/optimizer/``: the searches (viptl, viptl_paper, bo, turbo,
random), two strong generic searches started from viptl's own warm start (cmaes: CMA-ES; lognei:
BoTorch's default GP and qLogNEI; their first ``n_warm`` trials are viptl's, so their rows against
viptl's compare what each search does after the same start) and the paper's other baselines,
Direct Imitation on the play data (direct) and on twice as much (direct_2x:
``optimizer.data_scale=2``), which execute one predicted skill at every trial, and MBIL (mbil), a
closed-loop controller whose trials have no planned skill (its tracking column is the distance
between the executed and the commanded positions).
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from scipy.stats import spearmanr

from benchmarks.cli import BenchmarkParser, option_of
from benchmarks.compose import ROOT
from viptl.run.folder import read_trials

CHECKPOINTS = (10, 25, 50)


def run_dir(out: Path, task: str, optimizer: str, seed: int, demo_seed: int = 0) -> Path:
    return out / task / (f"{optimizer}_seed{seed}" + (f"_demo{demo_seed}" if demo_seed else ""))


def launch(
    out: Path, task: str, optimizer: str, seed: int, demo_seed: int, trials: int, device: str, overrides: list[str]
) -> str:
    name = f"{task} {optimizer} seed {seed}" + (f" demo seed {demo_seed}" if demo_seed else "")
    return launch_run(
        run_dir(out, task, optimizer, seed, demo_seed),
        name,
        [
            f"task={task}",
            f"optimizer={optimizer}",
            f"seed={seed}",
            f"trials={trials}",
            f"perception.device={device}",
            *([f"demo.seed={demo_seed}"] if demo_seed else []),
            *overrides,
        ],
    )


def launch_run(folder: Path, name: str, overrides: list[str]) -> str:
    """``python run.py threads=1 <overrides>`` into ``folder`` (its output in ``folder/stdout.log``), unless it
    finished before; an interrupted run goes on where it stopped (``resume=true``). Returns a line of status."""
    if (folder / "summary.json").exists():
        return f"{name}: done before"
    folder.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "run.py", "threads=1", *overrides, f"hydra.run.dir={folder}", "resume=true"]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    started = time.perf_counter()
    with open(folder / "stdout.log", "a") as log:
        result = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, env=env)
    status = "ok" if result.returncode == 0 else f"FAILED (exit {result.returncode}, see {folder / 'stdout.log'})"
    return f"{name}: {status} in {time.perf_counter() - started:.0f} s"


def read_run(folder: Path) -> dict | None:
    """A finished run: best-so-far scores, seconds per trial, the kept execution's success and tracking (m),
    and how well its objective ranked the trials it ran (``rank_corr``); else None."""
    if not (folder / "summary.json").exists():
        return None
    rows = read_trials(folder / "trials.csv")
    best = rows[-1]["best_trial"]
    kept = rows[int(best) - 1] if np.isfinite(best) else {}  # NaN: every trial failed
    return {
        "best_score": np.array([r["best_score"] for r in rows]),
        "seconds": np.array([r["seconds"] for r in rows]),
        "success": kept.get("success", float("nan")),
        "tracking_m": kept.get("tracking_m", float("nan")),
        "rank_corr": rank_correlation([r["objective"] for r in rows], [r["score"] for r in rows]),
    }


def rank_correlation(objective, score) -> float:
    """Spearman's rank correlation of the trials' objective and hidden score (NaN where either is constant
    or missing): 1 means the objective ranked the motions the method tried as the score does."""
    objective, score = np.asarray(objective, dtype=float), np.asarray(score, dtype=float)
    ok = np.isfinite(objective) & np.isfinite(score)
    objective, score = objective[ok], score[ok]
    if len(objective) < 3 or np.ptp(objective) == 0 or np.ptp(score) == 0:
        return float("nan")
    return float(spearmanr(objective, score)[0])


def plan(tasks, optimizers, seeds, demo_seeds, demo_seed_optimizers) -> list[tuple[str, str, int, int]]:
    """(task, optimizer, seed, demo seed) of every run, seed by seed, then the other demos."""
    jobs = [(t, o, s, 0) for s in seeds for t in tasks for o in optimizers]
    jobs += [(t, o, 0, d) for d in demo_seeds for t in tasks for o in optimizers if o in demo_seed_optimizers]
    return jobs


def table(out: Path, jobs: list[tuple[str, str, int, int]], trials: int) -> str:
    checkpoints = [k for k in CHECKPOINTS if k <= trials] or [trials]
    head = (
        "| task | optimizer | runs | "
        + " | ".join(f"score @{k}" for k in checkpoints)
        + " | success | max tracking mm | s/trial | objective ~ score |"
    )
    lines = [head, "|" + "---|" * (7 + len(checkpoints))]
    groups: dict[tuple[str, str], list[tuple[int, int]]] = {}
    for task, optimizer, seed, demo_seed in jobs:
        groups.setdefault((task, optimizer), []).append((seed, demo_seed))
    for (task, optimizer), members in groups.items():
        runs = [r for s, d in members if (r := read_run(run_dir(out, task, optimizer, s, d))) is not None]
        if not runs:
            lines.append(
                f"| {task} | {optimizer} | 0 of {len(members)} | "
                + " | ".join("-" for _ in checkpoints)
                + " | - | - | - | - |"
            )
            continue
        cells = []
        for k in checkpoints:
            values = [r["best_score"][k - 1] for r in runs if len(r["best_score"]) >= k]
            cells.append(f"{np.mean(values):.3f} ± {np.std(values):.3f}" if values else "-")
        success = [r["success"] for r in runs if np.isfinite(r["success"])]
        tracking = [r["tracking_m"] for r in runs if np.isfinite(r["tracking_m"])]
        seconds = np.median(np.concatenate([r["seconds"] for r in runs]))
        corr = [r["rank_corr"] for r in runs if np.isfinite(r["rank_corr"])]
        corr_cell = f"{np.median(corr):.2f}" if corr else "-"
        lines.append(
            f"| {task} | {optimizer} | {len(runs)} of {len(members)} | "
            + " | ".join(cells)
            + f" | {int(sum(success))}/{len(success)} | {1000 * max(tracking):.1f} | {seconds:.1f} | {corr_cell} |"
            if tracking
            else f"| {task} | {optimizer} | {len(runs)} of {len(members)} | "
            + " | ".join(cells)
            + f" | - | - | {seconds:.1f} | {corr_cell} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks()
    parser.add_argument(
        "--optimizers",
        nargs="+",
        type=option_of("optimizer"),
        default=["viptl", "viptl_paper", "bo", "turbo", "random", "cmaes", "lognei", "direct", "direct_2x", "mbil"],
        help="optimizer options (conf/optimizer/): the search methods and the paper's baselines",
    )
    parser.add_seeds([0, 1, 2])
    parser.add_argument(
        "--demo-seeds", nargs="*", type=int, default=[1, 2], help="extra demos (demo.seed), at optimizer seed 0"
    )
    parser.add_argument(
        "--demo-seed-optimizers",
        nargs="*",
        type=option_of("optimizer"),
        default=["viptl", "viptl_paper"],
        help="the optimizers that also run on the extra demos",
    )
    parser.add_trials(50)
    parser.add_device()
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (one torch thread each)")
    parser.add_out(ROOT / "outputs" / "benchmarks" / "compare_optimizers", "run folders and table.md")
    parser.add_argument("--report-only", action="store_true", help="print the table of finished runs and exit")
    args = parser.parse_args()

    jobs = plan(args.tasks, args.optimizers, args.seeds, args.demo_seeds, args.demo_seed_optimizers)
    if not args.report_only:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            for line in pool.map(lambda j: launch(args.out, *j, args.trials, args.device, args.overrides), jobs):
                print(line, flush=True)
                (args.out / "table.md").write_text(
                    table(args.out, jobs, args.trials) + "\n"
                )  # partial results as they come
    text = table(args.out, jobs, args.trials)
    print()
    print(text)
    (args.out / "table.md").parent.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(text + "\n")
    print(
        "\nTargets: viptl >= 0.85 after 50 trials and >= 0.7 after 10 on every task, success in >= 4 of 5 runs, "
        "ahead of bo, turbo and random by >= 0.1 after 50 trials; max tracking <= 10 mm (oracle objective: >= 0.9). "
        f"Table: {args.out / 'table.md'}"
    )


if __name__ == "__main__":
    main()
