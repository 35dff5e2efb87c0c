"""Milliseconds per single-step MPC of the MBIL baseline (sample candidates, predict them, choose), one torch thread.

    python -m benchmarks.mpc_step                                   # 5000 candidates, hidden 64 / 128 / 256
    python -m benchmarks.mpc_step --hidden 128 --layers 3 --candidates 2000 perception.n_keypoints=8
    python -m benchmarks.mpc_step --out benchmarks/results/mpc_step.md   # also append the table there

Figures: ``benchmarks/results/mpc_step.md``.

One MPC step is what the MBIL controller (:mod:`viptl.methods.mbil`) does at every decision:
:func:`~viptl.methods.keypoint_dynamics.sample_actions` (``--candidates`` displacements in
a ball, here of radius ``backend.max_speed * backend.control_dt``, clipped to the task's workspace;
the radius does not change the cost),
the model's prediction for all of them, and the choice of the one closest to the target
keypoints. Two ways of predicting are timed: ``predict`` (what
:func:`~viptl.methods.keypoint_dynamics.mpc_choose` calls: one batched float32 forward
pass of the full inputs) and ``predictor`` (:meth:`KeypointDynamics.predictor`: the current
keypoints, end effector and standardisation folded into the first and last layers once per
step, then the forward pass on the actions alone, and the same L1 choice in numpy). The
``predictor`` column includes building the folded predictor, which a step must redo since the
keypoints change.

K is the composed config's ``perception.n_keypoints``, and the workspace, step radius and control
period come from the config too (Hydra overrides change them). The model is fitted
for a few steps on synthetic transitions (what a step costs does not depend on the weights).
``torch.set_num_threads(--threads)`` (default 1, as a controller sharing the cores with the
simulation would run). Each row: ``--warmup`` untimed steps, then ``--steps`` timed ones, each
with new keypoints, end effector and target; median and 95th percentile in ms, and whether the
95th percentile is under the control period. The last column is the CPU time other processes
used during the row, in % of one core (from /proc/stat, less this process's own): above 0, the
row shared the cores and its times are inflated.
"""

from __future__ import annotations

import os
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np
import torch

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import compose
from viptl.methods.keypoint_dynamics import KeypointDynamics, Transitions, mpc_choose, sample_actions


def synthetic(
    k: int, n: int, low: np.ndarray, high: np.ndarray, max_step: float, rng: np.random.Generator
) -> Transitions:
    """``n`` transitions of keypoints moving linearly with the end effector."""
    kp = rng.uniform(0.2, 0.8, (n, k, 2))
    ee = rng.uniform(low, high, (n, 3))
    actions = rng.uniform(-max_step, max_step, (n, 3))
    a_map = rng.uniform(-1, 1, (2 * k, 3))
    return Transitions(kp, ee, actions, kp + (actions @ a_map.T).reshape(n, k, 2))


def cpu_busy_s() -> float | None:
    """Seconds of CPU time all processes have used since boot (Linux /proc/stat), or None elsewhere."""
    try:
        fields = Path("/proc/stat").read_text().splitlines()[0].split()[1:]
    except OSError:
        return None
    user, nice, system, _idle, _iowait, irq, softirq, steal = (int(v) for v in fields[:8])
    return (user + nice + system + irq + softirq + steal) / os.sysconf("SC_CLK_TCK")


def time_steps(
    model: KeypointDynamics,
    way: str,
    n_candidates: int,
    steps: int,
    warmup: int,
    max_step: float,
    low: np.ndarray,
    high: np.ndarray,
    seed: int,
) -> dict[str, np.ndarray]:
    """Per-step seconds of the whole step and of its parts (sample, predict + choose)."""
    rng = np.random.default_rng(seed)
    k = model.n_keypoints
    total, sample, rest = [], [], []
    for i in range(warmup + steps):
        kp, target = rng.uniform(0.2, 0.8, (k, 2)), rng.uniform(0.2, 0.8, (k, 2))
        ee = rng.uniform(low, high)
        t0 = time.perf_counter()
        actions = sample_actions(rng, n_candidates, max_step, ee, low, high)
        t1 = time.perf_counter()
        if way == "predict":
            best, _, _ = mpc_choose(model, kp, ee, target, actions)
        else:
            predicted = model.predictor(kp, ee)(actions)
            best = int(np.argmin(np.abs(predicted - target).mean(axis=(1, 2))))
        t2 = time.perf_counter()
        assert 0 <= best < n_candidates
        if i >= warmup:
            total.append(t2 - t0)
            sample.append(t1 - t0)
            rest.append(t2 - t1)
    return {"total": np.array(total), "sample": np.array(sample), "rest": np.array(rest)}


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_argument("--candidates", type=int, default=5000, help="candidate actions per MPC step")
    parser.add_argument("--hidden", type=int, nargs="+", default=[64, 128, 256], help="hidden sizes, one row pair each")
    parser.add_argument("--layers", type=int, default=2, help="hidden layers")
    parser.add_argument("--steps", type=int, default=200, help="timed MPC steps per row")
    parser.add_argument("--warmup", type=int, default=20, help="untimed MPC steps before each row")
    parser.add_argument("--threads", type=int, default=1, help="torch threads")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_out(None, "markdown file the table is appended to")
    args = parser.parse_args()
    if args.candidates < 1 or args.steps < 1 or args.warmup < 0 or args.threads < 1:
        parser.error("--candidates, --steps and --threads must be >= 1 and --warmup >= 0")

    cfg = compose(args.overrides)
    k = int(cfg.perception.n_keypoints)
    period = float(cfg.backend.control_dt)
    max_step = float(cfg.backend.max_speed) * period
    low, high = np.array(cfg.task.workspace_low, float), np.array(cfg.task.workspace_high, float)
    torch.set_num_threads(args.threads)

    lines = [
        f"{datetime.now():%Y-%m-%d %H:%M}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
        f"{torch.get_num_threads()} torch thread(s), 1-min load {os.getloadavg()[0]:.1f} at the start",
        "",
        f"K = {k} keypoints (perception.n_keypoints), {args.candidates} candidates per step in a ball of "
        f"{1000 * max_step:.1f} mm (backend.max_speed x control_dt), {args.layers} hidden layers; "
        f"{args.steps} timed steps after {args.warmup} warm-up steps per row; control period {1000 * period:.0f} ms",
        "",
        "| hidden | prediction | step median, ms | step p95, ms | sample median, ms | predict + choose median, ms "
        "| p95 under the period | other processes' CPU, % of a core |",
        "|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    data = synthetic(k, 2000, low, high, max_step, np.random.default_rng(args.seed))
    for hidden in args.hidden:
        model = KeypointDynamics(k, hidden=hidden, layers=args.layers, seed=args.seed)
        model.fit(data, 20)
        for way in ("predict", "predictor"):
            busy0, own0, wall0 = cpu_busy_s(), time.process_time(), time.perf_counter()
            t = time_steps(model, way, args.candidates, args.steps, args.warmup, max_step, low, high, args.seed)
            busy1, own1, wall1 = cpu_busy_s(), time.process_time(), time.perf_counter()
            others = (
                "-" if busy0 is None else f"{100 * max(0.0, (busy1 - busy0) - (own1 - own0)) / (wall1 - wall0):.0f}"
            )
            med, p95 = 1000 * np.median(t["total"]), 1000 * np.percentile(t["total"], 95)
            row = (
                f"| {hidden} | {way} | {med:.2f} | {p95:.2f} | {1000 * np.median(t['sample']):.2f} | "
                f"{1000 * np.median(t['rest']):.2f} | {'yes' if p95 < 1000 * period else 'no'} | {others} |"
            )
            lines.append(row)
            print(row, flush=True)

    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        new = not args.out.exists()
        with open(args.out, "a") as f:
            if new:
                f.write("# Single-step MPC time (python -m benchmarks.mpc_step)\n")
            command = " ".join(["python -m benchmarks.mpc_step", *sys.argv[1:]])
            f.write(f"\n## {command}\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
