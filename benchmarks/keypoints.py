"""Quality of the keypoint perception per task: invariance, tracking, objective fidelity, speed.

    python -m benchmarks.keypoints                          # every task, the default config
    python -m benchmarks.keypoints --tasks wiping --policies 20 perception.steps=500 --device cuda

Figures: ``benchmarks/results/keypoints.md``.

Per task, with the keypoint model of the default config (trained on the play data, or loaded
from the cache, exactly as ``run.py`` would, on ``--device``: ``perception.device``):

* agent invariance: one motion executed twice, by the robot and by the human embodiment (the
  object moves identically, see the backend's tests); the mean normalised L1 distance
  |dx| + |dy| between their keypoints (units: image side). Printed beside it for scale: the
  same distance between the robot's own keypoints half a period apart.
* object tracking: mean keypoint displacement from the first frame (a) when the agent makes the
  exemplary motion and moves the object, and (b) when the agent makes the same motion over a
  frozen scene (its body is moved kinematically, no physics step: the object stays still).
  (a) should be large and (b) near 0.
* objective fidelity: the Spearman rank correlation between the objective -D and the hidden
  score (against the demo's tau_E, as every run is scored) over a policy set that spans what an
  optimizer visits: ``--policies`` random policies (waypoints uniform in the task's bounds, as
  BO's first proposals) and as many perturbations of the exemplar's waypoints (the parameters
  whose rDMP plan comes closest to tau_E, see ``exemplar_waypoints``) with Gaussian noise of
  std 2 % ... 20 % of the box (evenly spread). Policies are fitted and executed as ``run.py`` does (n_rep from the
  periodicity estimate, the backend's speed bound). The clipped score in [0, 1] ties every
  policy worse than standing still at 0, so the correlation is computed with the unclipped
  score 1 - d/d0 (the target, >= 0.8) and also printed with the clipped one, and for the random
  and the perturbed halves alone.
* training seconds (from the cache's training report) and inference milliseconds per frame.

It writes ``<--out>/keypoints_<task>.png`` (default ``outputs/benchmarks``): demo frames with their keypoints drawn
(top) next to robot frames of the exemplary motion at the same fractions of progress (bottom).
The exemplary trajectory is read here for evaluation only.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import cv2
import mujoco
import numpy as np
from hydra.utils import instantiate
from scipy.optimize import minimize
from scipy.stats import spearmanr

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import ROOT, compose
from viptl.artifacts.chain import Artifacts
from viptl.objectives.keypoint import KeypointObjective, progress_indices
from viptl.policy.limits import MotionLimits
from viptl.run.assemble import make_objective
from viptl.score import Evaluator

COLOURS = [
    (255, 0, 0),
    (0, 200, 0),
    (0, 80, 255),
    (255, 200, 0),
    (255, 0, 255),
    (0, 220, 220),
    (255, 128, 0),
    (128, 0, 255),
    (255, 255, 255),
    (0, 0, 0),
]


def draw_keypoints(frame: np.ndarray, keypoints: np.ndarray, scale: int = 3) -> np.ndarray:
    """An enlarged copy of ``frame`` (H, W, 3) with ``keypoints`` (K, 2) in [0, 1] drawn as coloured dots."""
    big = cv2.resize(frame, (frame.shape[1] * scale, frame.shape[0] * scale), interpolation=cv2.INTER_NEAREST)
    for k, (x, y) in enumerate(keypoints):
        centre = (int(round(x * big.shape[1])), int(round(y * big.shape[0])))
        cv2.circle(big, centre, 5, COLOURS[k % len(COLOURS)], -1)
        cv2.circle(big, centre, 5, (0, 0, 0), 1)
    return big


def _mean_l1(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a - b).sum(axis=-1).mean())


def _plan_score(policy, x: np.ndarray, evaluate: Evaluator) -> float:
    """Unclipped score of the rDMP *plan* of parameters ``x`` (3 L,) against tau_E (no execution)."""
    return evaluate(policy.fit(policy.waypoints_from_params(x)).trajectory().positions).unclipped


def exemplar_waypoints(task, demo, policy, evaluate: Evaluator, max_evaluations: int = 3000) -> np.ndarray:
    """(3 L,) the exemplar's waypoints: the policy parameters whose rDMP plan comes closest to tau_E.

    tau_E is projected onto what the policy can express (evaluation only): the search starts
    from tau_E sampled at the rDMP's waypoint phases over the demo's first period and over its
    second (the first is not representative where the exemplary motion eases in: stirring's
    circle grows from the tray centre over it, the rope's hand starts at rest), keeps the closer,
    and refines it by a bounded Powell search on the plan's score, 3,000 plans at most (about a
    minute).
    """
    lo, hi = task.parameter_bounds
    period = task.period_s / demo.speed  # one period of the demo, seconds
    t = period * np.arange(task.n_waypoints) / (task.n_waypoints - 1)
    starts = [
        task.waypoint_bounds.clip(task.exemplary_motion(demo.speed * t + demo.phase_s + k * task.period_s)).ravel()
        for k in (0, 1)
    ]
    start = max(starts, key=lambda x: _plan_score(policy, x, evaluate))
    result = minimize(
        lambda x: -_plan_score(policy, np.clip(x, lo, hi), evaluate),
        start,
        method="Powell",
        bounds=list(zip(lo, hi)),
        options={"maxfev": max_evaluations, "xtol": 1e-4, "ftol": 1e-5},
    )
    return np.clip(result.x, lo, hi)


def policy_set(task, centre: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(2 n, 3 L) parameters: n uniform in the bounds, then n perturbations of ``centre`` (3 L,), std 2 % ... 20 %
    of the box."""
    lo, hi = task.parameter_bounds
    uniform = rng.uniform(lo, hi, size=(n, len(lo)))
    fractions = np.linspace(0.02, 0.20, n)[:, None]
    perturbed = np.clip(centre + fractions * (hi - lo) * rng.standard_normal((n, len(lo))), lo, hi)
    return np.concatenate([uniform, perturbed])


def _spearman(a: np.ndarray, b: np.ndarray) -> float:
    return float(spearmanr(a, b).statistic) if np.ptp(a) > 0 and np.ptp(b) > 0 else float("nan")


def measure(task_name: str, n_policies: int, overrides: list[str], out_dir: Path) -> dict:
    cfg = compose([f"task={task_name}", *overrides])
    task = instantiate(cfg.task)
    factory = instantiate(cfg.backend)

    t0 = time.perf_counter()
    artifacts = Artifacts.from_config(cfg, task)
    detector = artifacts.keypoint_model()
    load_s = time.perf_counter() - t0
    report_path = artifacts.training_report_path
    training = json.loads(report_path.read_text()) if report_path.exists() else {}
    demo = artifacts.demo()
    periods = instantiate(cfg.periodicity).estimate_frames(demo.video.frames)
    n_rep = periods.n_periods
    objective = make_objective(cfg, task, demo, detector, periods)
    if not isinstance(objective, KeypointObjective):
        raise SystemExit(f"This benchmark measures the keypoint objective; got objective={cfg.objective._target_}.")
    out: dict = {
        "train_s": training.get("seconds", float("nan")),
        "final_loss": training.get("final_loss", float("nan")),
        "load_s": load_s,
    }

    exemplary = task.exemplary_trajectory(0.01)
    with factory(task=task, embodiment="robot") as robot, factory(task=task, embodiment="human") as human:
        limits = MotionLimits(robot.max_speed, task.workspace.low, task.workspace.high, start=task.home)
        policy = instantiate(cfg.policy)(
            n_waypoints=task.n_waypoints, n_periods=n_rep, period_s=task.period_s, limits=limits
        )
        # Agent invariance: the same motion by both embodiments.
        r = robot.execute(exemplary)
        h = human.execute(exemplary)
        kr, kh = detector(r.frames), detector(h.frames)
        out["invariance"] = _mean_l1(kr, kh)
        half = max(1, int(round(0.5 * task.period_s * robot.fps)))
        out["half_period_self"] = _mean_l1(kr[half:], kr[:-half])
        # Object tracking: the agent makes the exemplary motion (a) moving the object with it and
        # (b) over a frozen scene - its mocap body is moved and only the kinematics recomputed,
        # no physics step, so the object stays exactly in its initial state.
        out["moved_object"] = _mean_l1(kr, kr[:1])
        robot.reset()
        physics = robot.physics
        frozen = []
        for t in r.frame_times:
            physics.ee_position = exemplary.positions[min(int(round(t / exemplary.dt)), len(exemplary.positions) - 1)]
            mujoco.mj_forward(physics.model, physics.data)
            rgb, _ = robot.render_frame()
            frozen.append(rgb)
        ks = detector(np.stack(frozen))
        out["agent_only"] = _mean_l1(ks, ks[:1])

        # Inference speed on the execution's frames.
        t0 = time.perf_counter()
        for _ in range(3):
            detector(r.frames)
        out["infer_ms"] = (time.perf_counter() - t0) * 1000 / (3 * len(r.frames))

        # Objective fidelity over random policies and perturbations of the exemplar.
        evaluate = Evaluator.for_demo(task, demo, dt=0.01)
        centre = exemplar_waypoints(task, demo, policy, evaluate)
        out["centre_plan_score"] = _plan_score(policy, centre, evaluate)
        values, scores, unclipped = [], [], []
        for x in policy_set(task, centre, n_policies, np.random.default_rng(12345)):
            rollout = robot.execute(policy.fit(policy.waypoints_from_params(x)).trajectory())
            values.append(objective(rollout))
            s = evaluate(rollout.ee_positions)
            scores.append(s.score)
            unclipped.append(s.unclipped)
        values, scores, unclipped = map(np.asarray, (values, scores, unclipped))
        out["spearman"] = _spearman(values, unclipped)
        out["spearman_clipped"] = _spearman(values, scores)
        out["spearman_random"] = _spearman(values[:n_policies], unclipped[:n_policies])
        out["spearman_perturbed"] = _spearman(values[n_policies:], unclipped[n_policies:])
        out["policies"] = len(values)
        out["n_rep"] = int(n_rep)
        out["score_range"] = (float(np.min(unclipped)), float(np.max(unclipped)))

    # Picture: demo (top) and the robot's exemplary motion (bottom) at the same fractions of progress.
    idx_d = progress_indices(len(demo.video), 6)
    idx_r = progress_indices(len(r.frames), 6)
    kd = detector(demo.video.frames)
    top = np.concatenate([draw_keypoints(demo.video.frames[i], kd[i]) for i in idx_d], axis=1)
    bottom = np.concatenate([draw_keypoints(r.frames[i], kr[i]) for i in idx_r], axis=1)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"keypoints_{task_name}.png"
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate([top, bottom], axis=0), cv2.COLOR_RGB2BGR))
    out["picture"] = str(path)
    return out


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks()
    parser.add_argument(
        "--policies",
        type=int,
        default=50,
        help="random policies, and as many exemplar perturbations, for the fidelity correlation",
    )
    parser.add_device()
    parser.add_out(ROOT / "outputs" / "benchmarks", "folder of the keypoint pictures")
    args = parser.parse_args()
    overrides = [f"perception.device={args.device}", *args.overrides]
    rows = {}
    for task in args.tasks:
        rows[task] = m = measure(task, args.policies, overrides, args.out)
        print(f"{task}: {json.dumps(m)}", flush=True)
    print()
    print(
        "| task | invariance (robot vs human) | same robot, half a period apart | tracking: object moved | "
        "tracking: agent only | Spearman(-D, score) | (clipped score) | random only | perturbed only | "
        "perturbations' centre (plan score) | train s | infer ms/frame |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for task, m in rows.items():
        print(
            f"| {task} | {m['invariance']:.4f} | {m['half_period_self']:.4f} | {m['moved_object']:.4f} | "
            f"{m['agent_only']:.4f} | {m['spearman']:.3f} (n={m['policies']}) | {m['spearman_clipped']:.3f} | "
            f"{m['spearman_random']:.3f} | {m['spearman_perturbed']:.3f} | {m['centre_plan_score']:.3f} | "
            f"{m['train_s']:.0f} | {m['infer_ms']:.2f} |"
        )
    print("\nDistances are mean |dx| + |dy| per keypoint in units of the image side. Target: Spearman >= 0.8.")


if __name__ == "__main__":
    main()
