"""The method on demonstrators outside the ranges it was tuned in, on seeds it was not tuned on.

    python -m benchmarks.generalisation                       # every task x 8 variants, viptl + the oracle ceiling
    python -m benchmarks.generalisation --tasks rope --variants phase_0.5 phase_0.85
    python -m benchmarks.generalisation --no-oracle --demo-seeds 11 12   # two demonstrators per variant
    python -m benchmarks.generalisation --known-period --no-oracle   # and each run again at the demo's true period
    python -m benchmarks.generalisation --report-only

Figures: ``benchmarks/results/generalisation.md``.

The generated demo (``conf/demo/human.yaml``, ``viptl.data.demo.DemoSource``) draws its speed from
0.85-1.15 of the task's, its starting phase from 0-0.25 of a period, 3 mm of hand jitter and the
task's number of periods: the ranges every setting of the method was measured in. Each variant
moves one of these outside that range (``VARIANTS``): a slow and a fast demonstrator (speed 0.7
and 1.4), one who starts half-way or late in the cycle (phase 0.5 and 0.85), 3 and 6 periods, and
a shaky hand (8 mm of jitter); ``in_range`` keeps the default ranges, the reference row on the same
seeds. Each run is ``python run.py task=T optimizer=viptl`` with the method's defaults, at
optimizer seed ``--seed`` (default 5) and demo seed ``--demo-seeds`` (default 11): seeds the
comparison benchmark (seeds 0-2, demo seeds 0-2) and the method's tuning never used.

The oracle ceiling of a variant (``--no-oracle`` skips it) is the same run with the hidden score
as its objective (``objective=trajectory``): how far the search and the policy class get on that
demo when the objective is not the limit. A variant that the oracle learns and the keypoint
objective does not is the perception's or the objective's failure; one that neither learns is the
policy's or the demo's (a count of periods or a clip the rDMP cannot follow).

The known-period diagnosis of a variant (``--known-period``) is the same keypoint run with the
demo's true count and period given (``periodicity=fixed periodicity.n_periods=N
periodicity.period_frames=P``, P the task's period at the demonstrator's speed, in video frames,
read from the demo generator here, like the oracle's score, never by the method): what the
periodicity estimator's error costs on that demo. The keypoint objective aligns the demo and the
execution by phase at the estimated period, and Direct Imitation's first trial averages the demo's
cycles at it, so a period error of e (relative) puts the last of n periods e n periods out of step.

Columns: the hidden score of the kept execution (best trial by objective among the first k) at
trials 10 / 25 / 50, whether it achieved the task's effect, the periods the demo shows and the
periods counted (``periodicity.json``), the estimated period's error against the true one, the
oracle's score at trial 50 and the known-period run's. A variant whose demo is the in-range one
(``periods_3`` on the rope, a task of 3 periods) is marked ``= in_range`` and counted once in the
summary. Targets (issue:
generalisation), over every variant of a task together: viptl >= 0.88 mean at trial 50 and >= 0.8
at trial 10, no run below 0.7, the effect achieved in every run.

Runs go into ``--out`` (default ``outputs/benchmarks/generalisation``) as
``<task>/<variant>_<objective>_seed<S>_demo<D>/``, ``--jobs`` at a time (one torch thread each),
every viptl run before any oracle run; finished runs are not run again, and the table is rewritten
after every run, so an interrupted benchmark keeps its rows.
"""

from __future__ import annotations

import functools
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from benchmarks.cli import BenchmarkParser
from benchmarks.compare_optimizers import CHECKPOINTS, launch_run, read_run
from benchmarks.compose import ROOT

VARIANTS: dict[str, list[str]] = {
    "in_range": [],
    "speed_0.7": ["demo.speed_range=[0.7,0.7]"],
    "speed_1.4": ["demo.speed_range=[1.4,1.4]"],
    "phase_0.5": ["demo.phase_range=[0.5,0.5]"],
    "phase_0.85": ["demo.phase_range=[0.85,0.85]"],
    "periods_3": ["demo.n_periods=3"],
    "periods_6": ["demo.n_periods=6"],
    "jitter_8mm": ["demo.jitter_m=0.008"],
}
"""Demo variants: the overrides of ``conf/demo/human.yaml`` that take the demonstrator outside the tuned ranges."""

OBJECTIVES = {"keypoint": [], "oracle": ["objective=trajectory"], "knownperiod": []}
"""Run kinds and their overrides (the known-period run's periodicity ones depend on the demo: :func:`known_period`)."""


def run_dir(out: Path, task: str, variant: str, objective: str, seed: int, demo_seed: int) -> Path:
    return out / task / f"{variant}_{objective}_seed{seed}_demo{demo_seed}"


def plan(tasks, variants, seed, demo_seeds, oracle: bool, known: bool = False) -> list[tuple[str, str, str, int, int]]:
    """(task, variant, kind, seed, demo seed) of every run: every keypoint run first, then the known-period runs,
    then the oracles; tasks alternate, so parallel jobs build different tasks' artefacts rather than wait for the
    same one."""
    kinds = ["keypoint"] + (["knownperiod"] if known else []) + (["oracle"] if oracle else [])
    return [(t, v, o, seed, d) for o in kinds for d in demo_seeds for v in variants for t in tasks]


@functools.lru_cache(maxsize=None)  # the table asks again at every rewrite; one composition per demo
def generated_hand(task_name: str, variant: str, demo_seed: int, overrides: tuple[str, ...] = ()) -> tuple:
    """(task, hand, fps): what the demo generator draws for ``variant`` at ``demo_seed``, without simulating.

    ``hand`` is ``DemoSource.human_trajectory``'s (trajectory, periods, speed, starting phase); ``fps`` the
    backend's frame rate, the demo video's.
    """
    from hydra.utils import instantiate

    from benchmarks.compose import compose

    cfg = compose([f"task={task_name}", f"demo.seed={demo_seed}", *VARIANTS[variant], *overrides])
    task, source = instantiate(cfg.task), instantiate(cfg.demo)
    return task, source.human_trajectory(task, np.random.default_rng(source.seed)), float(cfg.backend.fps)


def known_period(task_name: str, variant: str, demo_seed: int, overrides: tuple[str, ...] = ()) -> tuple[int, float]:
    """(periods, period in video frames) the generated demo of ``variant`` at ``demo_seed`` really shows.

    The demo generator's own draw: the task's period at the demonstrator's speed, times the backend's
    frame rate. Ground truth, for the diagnosis only.
    """
    task, (_, n_periods, speed, _), fps = generated_hand(task_name, variant, demo_seed, overrides)
    return n_periods, task.period_s / speed * fps


def repeats_in_range(task_name: str, variant: str, demo_seed: int, overrides: tuple[str, ...] = ()) -> bool:
    """Whether ``variant``'s demo is the in-range demo itself (e.g. ``periods_3`` on a task of 3 periods).

    Compared on the generated hand's motion (every draw the demo is made of), so such a run is a second
    run of the in-range row's demo and stays out of the summary.
    """
    if variant == "in_range":
        return False
    _, (motion, *_), _ = generated_hand(task_name, variant, demo_seed, overrides)
    _, (reference, *_), _ = generated_hand(task_name, "in_range", demo_seed, overrides)
    return np.array_equal(motion.positions, reference.positions)


def period_error(folder: Path, task: str, variant: str, demo_seed: int, overrides: tuple[str, ...]) -> float | None:
    """The estimated period's relative error against the demo's true one (``periodicity.json``), or None."""
    path = folder / "periodicity.json"
    estimated = json.loads(path.read_text()).get("period_frames") if path.exists() else None
    if estimated is None:
        return None
    _, true = known_period(task, variant, demo_seed, overrides)
    return estimated / true - 1.0


def counted_periods(folder: Path) -> tuple[int | None, int | None]:
    """(periods the demo shows, periods the estimator counted) from the run's ``periodicity.json``."""
    path = folder / "periodicity.json"
    if not path.exists():
        return None, None
    record = json.loads(path.read_text())
    return record.get("true_periods"), record.get("n_periods")


def table(out: Path, jobs: list[tuple[str, str, str, int, int]], trials: int, overrides: tuple[str, ...] = ()) -> str:
    checkpoints = [k for k in CHECKPOINTS if k <= trials] or [trials]
    lines = [
        "| task | variant | demo seed | "
        + " | ".join(f"score @{k}" for k in checkpoints)
        + " | effect | periods shown / counted | period error | oracle @last | known period @last |",
        "|" + "---|" * (8 + len(checkpoints)),
    ]
    summary: dict[str, list[dict]] = {}
    for task, variant, objective, seed, demo_seed in jobs:
        if objective != "keypoint":
            continue
        folder = run_dir(out, task, variant, objective, seed, demo_seed)
        run = read_run(folder)
        oracle = read_run(run_dir(out, task, variant, "oracle", seed, demo_seed))
        oracle_cell = f"{oracle['best_score'][-1]:.3f}" if oracle else "-"
        known = read_run(run_dir(out, task, variant, "knownperiod", seed, demo_seed))
        known_cell = f"{known['best_score'][-1]:.3f}" if known else "-"
        shown, counted = counted_periods(folder)
        periods = f"{shown} / {counted}" if counted is not None else "-"
        error = period_error(folder, task, variant, demo_seed, overrides)
        error_cell = f"{100 * error:+.2f} %" if error is not None else "-"
        extra = f" | {periods} | {error_cell} | {oracle_cell} | {known_cell} |"
        repeat = repeats_in_range(task, variant, demo_seed, overrides)
        name = f"{variant} (= in_range)" if repeat else variant
        if run is None:
            blank = " | ".join("-" for _ in checkpoints)
            lines.append(f"| {task} | {name} | {demo_seed} | {blank} | -" + extra)
            continue
        scores = run["best_score"]
        cells = [f"{scores[k - 1]:.3f}" if len(scores) >= k else "-" for k in checkpoints]
        effect = "-" if not np.isfinite(run["success"]) else ("yes" if run["success"] else "**no**")
        lines.append(f"| {task} | {name} | {demo_seed} | " + " | ".join(cells) + f" | {effect}" + extra)
        if not repeat:
            summary.setdefault(task, []).append(run)
    lines += ["", "Summary: each demo once (a variant marked ``= in_range`` repeats the in-range row's demo)."]
    lines += ["", "| task | runs | mean @10 | mean @last | lowest @last | effect |", "|---|---|---|---|---|---|"]
    for task, runs in summary.items():
        first = [r["best_score"][min(10, len(r["best_score"])) - 1] for r in runs]
        last = [r["best_score"][-1] for r in runs]
        effects = [r["success"] for r in runs if np.isfinite(r["success"])]
        lines.append(
            f"| {task} | {len(runs)} | {np.mean(first):.3f} | {np.mean(last):.3f} | {np.min(last):.3f} | "
            f"{int(sum(effects))}/{len(effects)} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks()
    parser.add_argument(
        "--variants", nargs="+", choices=list(VARIANTS), default=list(VARIANTS), help="demo variants (VARIANTS)"
    )
    parser.add_argument("--seed", type=int, default=5, help="optimizer seed (the comparison benchmark uses 0-2)")
    parser.add_argument(
        "--demo-seeds", nargs="+", type=int, default=[11], help="demo seeds (the comparison benchmark uses 0-2)"
    )
    parser.add_argument("--no-oracle", action="store_true", help="skip the oracle ceiling (objective=trajectory)")
    parser.add_argument(
        "--known-period", action="store_true", help="also run each variant at the demo's true count and period"
    )
    parser.add_trials(50)
    parser.add_device()
    parser.add_argument("--jobs", type=int, default=2, help="runs at a time (one torch thread each)")
    parser.add_out(ROOT / "outputs" / "benchmarks" / "generalisation", "run folders and table.md")
    parser.add_argument("--report-only", action="store_true", help="print the table of finished runs and exit")
    args = parser.parse_args()

    jobs = plan(
        args.tasks, args.variants, args.seed, args.demo_seeds, oracle=not args.no_oracle, known=args.known_period
    )
    args.out.mkdir(parents=True, exist_ok=True)
    extra = tuple(args.overrides)
    # Composed here, before the runs' threads start (Hydra's compose is not thread-safe).
    known = {job: known_period(job[0], job[1], job[4], extra) for job in jobs if job[2] == "knownperiod"}

    def launch(job: tuple[str, str, str, int, int]) -> str:
        task, variant, objective, seed, demo_seed = job
        overrides = [
            f"task={task}",
            "optimizer=viptl",
            f"seed={seed}",
            f"demo.seed={demo_seed}",
            f"trials={args.trials}",
            f"perception.device={args.device}",
            *VARIANTS[variant],
            *OBJECTIVES[objective],
            *args.overrides,
        ]
        if objective == "knownperiod":
            n_periods, period_frames = known[job]
            overrides += [
                "periodicity=fixed",
                f"periodicity.n_periods={n_periods}",
                f"periodicity.period_frames={period_frames!r}",
            ]
        name = f"{task} {variant} {objective} seed {seed} demo seed {demo_seed}"
        return launch_run(run_dir(args.out, *job), name, overrides)

    if not args.report_only:
        with ThreadPoolExecutor(max_workers=args.jobs) as pool:
            for line in pool.map(launch, jobs):
                print(line, flush=True)
                (args.out / "table.md").write_text(table(args.out, jobs, args.trials, extra) + "\n")
    text = table(args.out, jobs, args.trials, extra)
    print()
    print(text)
    (args.out / "table.md").write_text(text + "\n")
    print(
        "\nTargets per task, the variants together: viptl >= 0.88 mean at trial 50 and >= 0.8 at trial 10, "
        f"no run below 0.7, the effect in every run. Table: {args.out / 'table.md'}"
    )


if __name__ == "__main__":
    main()
