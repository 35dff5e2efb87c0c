"""BO against random search with the same budget, on the real trial loop.

    python benchmarks/bo_vs_random.py                  # wiping, oracle objective, seeds 0 1 2, 50 trials
    python benchmarks/bo_vs_random.py --trials 20 --workers 1 -- task.n_periods=2

Each job is an ordinary run (the configs of ``conf/``, composed like ``run.py`` does) written to
``outputs/benchmarks/bo_vs_random/<optimizer>_seed<k>``. Prints, per seed, the best score (of the
best trial by objective) after 10, 25 and 50 trials, the median seconds per trial and per
proposal, and whether BO beats random search at the last trial on every seed.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _job(args: tuple[str, int, int, str, str, list[str], str]) -> str:
    optimizer, seed, trials, task, objective, extra, out_root = args
    import logging

    import torch
    from hydra import compose, initialize_config_dir

    from viptl.run.config import register_configs
    from viptl.run.experiment import run

    torch.set_num_threads(1)
    logging.basicConfig(level=logging.INFO, format=f"[{optimizer} seed {seed}] %(message)s")
    register_configs()
    overrides = [f"optimizer={optimizer}", f"seed={seed}", f"trials={trials}", f"task={task}", f"objective={objective}", *extra]
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides)
    out = Path(out_root) / f"{optimizer}_seed{seed}"
    run(cfg, output_dir=out)
    return str(out)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--task", default="wiping")
    parser.add_argument("--objective", default="trajectory")
    parser.add_argument("--optimizers", nargs="+", default=["bo", "random"])
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    parser.add_argument("--out", default=str(ROOT / "outputs" / "benchmarks" / "bo_vs_random"))
    parser.add_argument("overrides", nargs="*", help="extra config overrides, after --")
    args = parser.parse_args()

    from viptl.run.folder import read_trials

    jobs = [(o, s, args.trials, args.task, args.objective, args.overrides, args.out) for o in args.optimizers for s in args.seeds]
    with ProcessPoolExecutor(max_workers=args.workers, mp_context=get_context("spawn")) as pool:
        folders = list(pool.map(_job, jobs))

    checkpoints = [c for c in (10, 25, 50) if c <= args.trials] or [args.trials]
    if checkpoints[-1] != args.trials:
        checkpoints.append(args.trials)
    results: dict[tuple[str, int], list[dict]] = {}
    for (opt, seed, *_), folder in zip(jobs, folders):
        results[(opt, seed)] = read_trials(Path(folder) / "trials.csv")

    print(f"\nBest score (best trial by objective) — task={args.task}, objective={args.objective}, {args.trials} trials")
    header = f"{'optimizer':<10}{'seed':>5}" + "".join(f"{'@' + str(c):>9}" for c in checkpoints) + f"{'s/trial':>10}{'s/propose':>11}"
    print(header)
    print("-" * len(header))
    for (opt, seed), rows in results.items():
        best_at = "".join(f"{rows[c - 1]['best_score']:>9.3f}" for c in checkpoints)
        per_trial = statistics.median(r["seconds"] for r in rows)
        per_ask = statistics.median(r["propose_seconds"] for r in rows[10:] or rows)
        print(f"{opt:<10}{seed:>5}{best_at}{per_trial:>10.2f}{per_ask:>11.3f}")

    if {"bo", "random"} <= set(args.optimizers):
        wins = [results[("bo", s)][-1]["best_score"] > results[("random", s)][-1]["best_score"] for s in args.seeds]
        verdict = "met" if all(wins) else "MISSED"
        print(f"\nTarget 'BO beats random search at trial {args.trials} on every seed': {verdict} ({sum(wins)}/{len(wins)} seeds)")
    print("(s/propose: median seconds of one ask() after the initial design)")


if __name__ == "__main__":
    main()
