"""Is the objective or the search the limit? The objective along the segment from a run's kept skill to tau_E's.

    python -m benchmarks.objective_line outputs/benchmarks/compare_optimizers/rope/viptl_seed0
    python -m benchmarks.objective_line RUN [RUN ...] --steps 10 paths.cache_dir=/work/bench/cache

Figures: ``benchmarks/results/objective_line.md``.

For each run folder this rebuilds the run's demo, objective and policy from its ``config.yaml``
(dotlist overrides change them, e.g. the cache folder, and ``--device`` sets
``perception.device``, where the keypoint model runs), and executes the skills
whose waypoints lie on the straight segment from the run's kept skill (``best_policy.npz``,
alpha = 0) to the ceiling's (alpha = 1: one steady period of the demo's exemplary trajectory
tau_E, as :mod:`benchmarks.ceiling` fits it), with the kept skill's onset. Each is scored twice:
the run's objective (what the method sees) and the hidden score (evaluation only: no method
reads tau_E). Printed per run: both at every alpha, Spearman's rank correlation of the two along
the segment, and the objective's gain from the kept skill to the ceiling's.

Reading it: if the objective improves toward alpha = 1 as the score does, a better skill lies
downhill from the kept one and the search stopped short of it; if the ceiling's objective is no
better than the kept skill's (or a barrier lies between them), the objective cannot tell the
demonstrator's motion from the kept one and no search on it will find the former.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from hydra.utils import instantiate
from omegaconf import OmegaConf
from scipy.stats import spearmanr

from benchmarks.ceiling import steady_waypoints
from benchmarks.cli import BenchmarkParser
from viptl.artifacts.chain import Artifacts, KeypointModelSource
from viptl.policy.limits import MotionLimits
from viptl.policy.skill import RhythmicSkill
from viptl.run.assemble import make_objective
from viptl.score import Evaluator


def line(run: Path, overrides: list[str], steps: int) -> list[tuple[float, float, float]]:
    """(alpha, objective, score) at ``steps + 1`` points from the kept skill (0) to the ceiling's (1)."""
    for name in ("config.yaml", "best_policy.npz"):
        if not (run / name).is_file():
            raise SystemExit(f"{run / name} does not exist: give the folder of a finished run.")
    cfg = OmegaConf.merge(OmegaConf.load(run / "config.yaml"), OmegaConf.from_dotlist(overrides))
    task = instantiate(cfg.task)
    artifacts = Artifacts.from_config(cfg, task)
    demo = artifacts.demo()
    evaluate = Evaluator.for_demo(task, demo, cfg.policy.dt)
    if not evaluate.available:
        raise SystemExit(f"{run}: the demo has no exemplary trajectory (a file demo); there is no ceiling to go to.")
    periods = instantiate(cfg.periodicity).estimate_frames(demo.video.frames)
    n_rep = periods.n_periods
    objective = make_objective(cfg, task, demo, KeypointModelSource(artifacts), periods)
    kept = RhythmicSkill.load(run / "best_policy.npz")
    ceiling = steady_waypoints(task, demo)
    points = []
    with instantiate(cfg.backend)(task=task) as backend:
        limits = MotionLimits(backend.max_speed, task.workspace.low, task.workspace.high, start=task.home)
        policy = instantiate(cfg.policy)(
            n_waypoints=task.n_waypoints, n_periods=n_rep, period_s=task.period_s, limits=limits
        )
        for alpha in np.linspace(0.0, 1.0, steps + 1):
            waypoints = (1.0 - alpha) * kept.waypoints + alpha * ceiling
            rollout = backend.execute(policy.fit(waypoints, onset=kept.onset).trajectory())
            points.append((float(alpha), float(objective(rollout)), evaluate(rollout.ee_positions).score))
    return points


def main(argv: list[str] | None = None) -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_argument(
        "runs", nargs="+", type=Path, metavar="RUN", help="folders of finished runs (config.yaml, best_policy.npz)"
    )
    parser.add_argument("--steps", type=int, default=10, help="segments between the kept skill and the ceiling's")
    parser.add_device()
    args = parser.parse_args(argv)
    overrides = [f"perception.device={args.device}", *args.overrides]
    runs = args.runs
    if args.steps < 2:
        raise SystemExit(f"--steps must be >= 2 (points between the kept skill and the ceiling's), got {args.steps}.")
    print(
        "| run | "
        + " | ".join(f"a={a:g}" for a in np.linspace(0, 1, args.steps + 1))
        + " | objective ~ score | objective gain |"
    )
    print("|---" * (args.steps + 4) + "|")
    for run in runs:
        points = line(run, overrides, args.steps)
        alpha, value, score = (np.array(c) for c in zip(*points))
        cells = " | ".join(f"{v:+.4f} ({s:.2f})" for v, s in zip(value, score))
        rho = spearmanr(value, score)[0] if np.ptp(value) > 0 and np.ptp(score) > 0 else float("nan")
        print(f"| {run} | {cells} | {rho:.2f} | {value[-1] - value[0]:+.4f} |", flush=True)


if __name__ == "__main__":
    main()
