"""Period counting on generated demos with known periods.

    python benchmarks/periodicity.py                        # 20 demos per task
    python benchmarks/periodicity.py --tasks wiping --demos 5

For each task, ``--demos`` human demos are generated with the default demo config but their own
seed (so their own speed in ``demo.speed_range`` and phase in ``demo.phase_range``) and a number
of periods cycling through 2 ... 6. The config's estimator (``periodicity=selfsim``, the
training-free default, unless overridden) counts the periods from the
frames alone; the benchmark prints the share of demos whose count is exact and the mean and
largest relative error of the period length (true period = frames / true periods). Targets:
exact count on >= 95 % of demos, period error <= 5 %. The ground truth is read here only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import viptl  # noqa: E402,F401  (sets MUJOCO_GL before mujoco is imported)
import numpy as np  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.utils import instantiate  # noqa: E402

from viptl.config import register_configs  # noqa: E402


def _cfg(overrides: list[str]):
    register_configs()
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="config", overrides=overrides)


def measure(task_name: str, n_demos: int, overrides: list[str]) -> dict:
    exact, errors, refused = 0, [], 0
    for k in range(n_demos):
        n_periods = 2 + k % 5
        cfg = _cfg([f"task={task_name}", f"demo.n_periods={n_periods}", f"demo.seed={100 + k}", *overrides])
        task = instantiate(cfg.task)
        estimator = instantiate(cfg.periodicity)  # periodicity=selfsim by default, as in run.py
        demo = instantiate(cfg.demo).load(task, instantiate(cfg.backend), cfg.backend.image_size)
        true_period = len(demo.video) / demo.true_periods
        try:
            est = estimator.estimate_frames(demo.video.frames)
        except ValueError as e:
            refused += 1
            print(f"  {task_name} demo {k}: {n_periods} periods, speed {demo.speed:.2f}: refused ({e})", flush=True)
            continue
        exact += est.n_periods == demo.true_periods
        errors.append(abs(est.period_frames - true_period) / true_period)
        print(f"  {task_name} demo {k}: {n_periods} periods, speed {demo.speed:.2f}: counted {est.n_periods}, "
              f"period {est.period_frames:.2f} vs {true_period:.2f} frames", flush=True)
    return {"demos": n_demos, "exact": exact / n_demos, "refused": refused,
            "mean_err": float(np.mean(errors)) if errors else float("nan"),
            "max_err": float(np.max(errors)) if errors else float("nan")}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=["wiping", "rope", "stirring"])
    parser.add_argument("--demos", type=int, default=20)
    parser.add_argument("overrides", nargs="*", help="config overrides, e.g. demo.jitter_m=0.01")
    args = parser.parse_args()
    rows = {task: measure(task, args.demos, args.overrides) for task in args.tasks}
    print("\n| task | demos | exact count | refused | mean period error | max period error |")
    print("|---|---|---|---|---|---|")
    for task, m in rows.items():
        print(f"| {task} | {m['demos']} | {m['exact']:.0%} | {m['refused']} | {m['mean_err']:.1%} | {m['max_err']:.1%} |")
    print("\nTargets: exact count on >= 95 % of demos, period error <= 5 %.")


if __name__ == "__main__":
    main()
