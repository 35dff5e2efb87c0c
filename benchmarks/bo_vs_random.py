"""BO against random search with the same budget, on the real trial loop.

    python -m benchmarks.bo_vs_random                   # wiping, oracle objective, seeds 0 1 2, 50 trials
    python -m benchmarks.bo_vs_random --trials 20 --workers 1 task.n_periods=2

No results file yet (``benchmarks/results/README.md``).

Each job is an ordinary run (the configs of ``conf/``, composed as ``run.py`` composes them, Hydra
overrides of the command line added) written to ``<--out>/<task>/<optimizer>_seed<k>``. Prints,
per task and seed, the best score (of the best trial by objective) after 10, 25 and 50 trials,
the median seconds per trial and per proposal, and whether BO beats random search at the last
trial on every seed.
"""

from __future__ import annotations

import os
import statistics
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from benchmarks.cli import BenchmarkParser, option_of
from benchmarks.compose import ROOT


def _job(args: tuple[str, int, int, str, str, str, list[str], str]) -> str:
    optimizer, seed, trials, task, objective, device, extra, out_root = args
    import logging

    import torch

    from benchmarks.compose import compose
    from viptl.run.experiment import run

    torch.set_num_threads(1)
    logging.basicConfig(level=logging.INFO, format=f"[{task} {optimizer} seed {seed}] %(message)s")
    cfg = compose(
        [
            f"optimizer={optimizer}",
            f"seed={seed}",
            f"trials={trials}",
            f"task={task}",
            f"objective={objective}",
            f"perception.device={device}",
            *extra,
        ]
    )
    out = Path(out_root) / task / f"{optimizer}_seed{seed}"
    run(cfg, output_dir=out)
    return str(out)


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks(["wiping"])
    parser.add_seeds([0, 1, 2])
    parser.add_trials(50)
    parser.add_device()
    parser.add_out(ROOT / "outputs" / "benchmarks" / "bo_vs_random", "run folders")
    parser.add_argument(
        "--objective",
        default="trajectory",
        type=option_of("objective"),
        help="objective option of conf/objective/ (default: %(default)s, the oracle)",
    )
    parser.add_argument("--optimizers", nargs="+", default=["bo", "random"], type=option_of("optimizer"))
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="runs at a time")
    args = parser.parse_args()

    from viptl.run.folder import read_trials

    jobs = [
        (o, s, args.trials, t, args.objective, args.device, args.overrides, str(args.out))
        for t in args.tasks
        for o in args.optimizers
        for s in args.seeds
    ]
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=get_context("spawn")) as pool:
        folders = list(pool.map(_job, jobs))

    checkpoints = [c for c in (10, 25, 50) if c <= args.trials] or [args.trials]
    if checkpoints[-1] != args.trials:
        checkpoints.append(args.trials)
    results: dict[tuple[str, str, int], list[dict]] = {}
    for (opt, seed, _, task, *_), folder in zip(jobs, folders):
        results[(task, opt, seed)] = read_trials(Path(folder) / "trials.csv")

    for task in args.tasks:
        print(f"\nBest score (best trial by objective) — task={task}, objective={args.objective}, {args.trials} trials")
        header = (
            f"{'optimizer':<10}{'seed':>5}"
            + "".join(f"{'@' + str(c):>9}" for c in checkpoints)
            + f"{'s/trial':>10}{'s/propose':>11}"
        )
        print(header)
        print("-" * len(header))
        for (row_task, opt, seed), rows in results.items():
            if row_task != task:
                continue
            best_at = "".join(f"{rows[c - 1]['best_score']:>9.3f}" for c in checkpoints)
            per_trial = statistics.median(r["seconds"] for r in rows)
            per_ask = statistics.median(r["propose_seconds"] for r in rows[10:] or rows)
            print(f"{opt:<10}{seed:>5}{best_at}{per_trial:>10.2f}{per_ask:>11.3f}")
        if {"bo", "random"} <= set(args.optimizers):
            wins = [
                results[(task, "bo", s)][-1]["best_score"] > results[(task, "random", s)][-1]["best_score"]
                for s in args.seeds
            ]
            verdict = "met" if all(wins) else "MISSED"
            print(
                f"\nTarget 'BO beats random search at trial {args.trials} on every seed': {verdict} "
                f"({sum(wins)}/{len(wins)} seeds)"
            )
    print("(s/propose: median seconds of one ask() after the initial design)")


if __name__ == "__main__":
    main()
