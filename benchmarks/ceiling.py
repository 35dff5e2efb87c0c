"""What the policy class can reach: the score of the rDMP fitted to the demonstrator's own motion.

    python -m benchmarks.ceiling                             # every task, demo seeds 0-2
    python -m benchmarks.ceiling --tasks stirring --onsets 0 0.25 0.5 1 policy.n_basis=25

Figures: ``benchmarks/results/what_limits_the_targets.md`` (the policy class, per task).

A search can only find what the policy can express. Per task and demo seed this fits the policy
to waypoints read off the demo's exemplary trajectory tau_E (evaluation only: no method reads
it) and executes it in the simulator, as a run executes a proposal (n_rep = the demo's true
periods, the backend's speed bound, ``policy.feasible``). The waypoints are one steady period of
tau_E (its second period, at the rDMP's waypoint phases), translated back by one period's drift
so the first waypoint is where the demo's first period starts: the first period itself holds the
demonstrator's ease-in, which one period of waypoints cannot express. Each ``--onsets`` value
(periods, ``policy.onset``) is executed and scored; the best is the ceiling with the onset
searched. Printed per run: the score, the task effect and the maximum tracking error (mm).
"""

from __future__ import annotations

import numpy as np
from hydra.utils import instantiate

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import compose
from viptl.artifacts.chain import Artifacts
from viptl.policy.limits import MotionLimits
from viptl.score import Evaluator


def steady_waypoints(task, demo) -> np.ndarray:
    """(L, 3) waypoints of tau_E's second period, shifted back by its drift, metres (evaluation only)."""
    period = task.period_s / demo.speed
    t = period * (1 + np.arange(task.n_waypoints) / (task.n_waypoints - 1))
    waypoints = task.exemplary_motion(demo.speed * t + demo.phase_s)
    return task.waypoint_bounds.clip(waypoints - (waypoints[-1] - waypoints[0]))


def main(argv: list[str] | None = None) -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks()
    parser.add_argument("--demo-seeds", nargs="+", type=int, default=[0, 1, 2], help="demo.seed values")
    parser.add_argument("--onsets", nargs="+", type=float, default=[0.0, 0.5, 1.0], help="policy.onset values, periods")
    args = parser.parse_args(argv)
    print(
        "| task | demo seed | "
        + " | ".join(f"onset {o:g}" for o in args.onsets)
        + " | best | effect (best) | max tracking mm |"
    )
    print("|---" * (len(args.onsets) + 5) + "|")
    for task_name in args.tasks:
        for demo_seed in args.demo_seeds:
            cfg = compose([f"task={task_name}", f"demo.seed={demo_seed}", *args.overrides])
            task = instantiate(cfg.task)
            demo = Artifacts.from_config(cfg, task).demo()
            evaluate = Evaluator.for_demo(task, demo, cfg.policy.dt)
            waypoints = steady_waypoints(task, demo)
            with instantiate(cfg.backend)(task=task, render=False) as backend:
                limits = MotionLimits(backend.max_speed, task.workspace.low, task.workspace.high, start=task.home)
                policy = instantiate(cfg.policy)(
                    n_waypoints=task.n_waypoints, n_periods=demo.true_periods, period_s=task.period_s, limits=limits
                )
                results = []
                for onset in args.onsets:
                    rollout = backend.execute(policy.fit(waypoints, onset=onset).trajectory())
                    effect = task.effect(rollout.initial_object_state, rollout.final_object_state)
                    results.append((evaluate(rollout.ee_positions).score, effect, rollout.tracking_error))
            best = max(range(len(results)), key=lambda i: results[i][0])
            cells = " | ".join(f"{r[0]:.3f}" for r in results)
            print(
                f"| {task_name} | {demo_seed} | {cells} | {results[best][0]:.3f} | {results[best][1]:.3g} | "
                f"{1000 * max(r[2] for r in results):.1f} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
