"""Does the safety box hold on the simulated arm? The old one-period rule against the stop-distance rule.

    python -m benchmarks.kinova_safety                          # 4 latencies x 2 lags x 2 noises, 120 s each
    python -m benchmarks.kinova_safety --seconds 300 --noise-bound-mm 0   # unbounded Gaussian noise
    python -m benchmarks.kinova_safety --out benchmarks/results/kinova_safety.md   # also append the tables

Figures: ``benchmarks/results/kinova_safety.md``.

Each row drives :class:`~viptl.backends.kinova.simulated.KinematicArm` (command latency, first-order
velocity lag, Gaussian feedback noise of the given standard deviation, clipped at
``--noise-bound-mm``; ``--drop`` of the samples dropped) through a minimal 40 Hz loop for
``--seconds`` simulated seconds: random targets (held 0.2-0.8 s, approached at 0.1-3 m/s, up to
0.3 m outside the box) and random sinusoidal references (feed-forward + feedback, up to twice
``max_speed``, partly outside the box); each period the wanted twist is limited from the measured
position and sent. Three limiters see the same arm and the same random draws:

* ``old``: the rule this replaced, reimplemented here as the reference: the change limited to
  ``max_accel * dt``, then each axis to ``(face - p) / dt`` (from outside only back), then the
  speed scaled down to ``max_speed``;
* ``new``: :class:`~viptl.backends.kinova.safety.SafetyFilter` with the arm's own model
  (``reaction_s`` = latency + 2 lag, the default 5 mm margin);
* ``new, defaults``: the same with the defaults (``reaction_s`` 0.1 s), whatever the arm: where the
  arm is slower than that, outside the model, next to :meth:`SafetyLimits.overshoot_bound`;
* ``steady only``: the arm's own model, but only the steady bound v (reaction_s + dt) + v^2 / (2 a)
  <= d with a = ``max_accel`` (no account of the commands in flight, no sqrt(3) for braking on
  three axes at once): what the rule would be without the two.

Columns: the largest excursion of the true position outside the box at any 1 ms step (mm;
negative: the closest it came to a face), the largest commanded speed (m/s) and the largest change
of command per period over dt (m/s^2). The second table is what the new rule gives up near a face:
the steady speed it allows toward a face d away against the old rule's min(max_speed, d / dt).
Box 0.5 x 0.4 x 0.3 m, max_speed 0.5 m/s, max_accel 5 m/s^2 (the backend's defaults).
"""

from __future__ import annotations

import sys
import time
from datetime import datetime

import numpy as np

from benchmarks.cli import BenchmarkParser
from viptl.backends.kinova.safety import SafetyFilter, SafetyLimits
from viptl.backends.kinova.simulated import KinematicArm

DT = 0.025
LOW, HIGH = np.array([-0.25, -0.2, 0.05]), np.array([0.25, 0.2, 0.35])
MAX_SPEED, MAX_ACCEL = 0.5, 5.0


class SteadyOnly(SafetyFilter):
    """Only the steady bound, braking at ``max_accel`` on every axis: the rule without its two safeguards."""

    def __init__(self, limits: SafetyLimits, dt: float) -> None:
        class Limits(SafetyLimits):
            brake_accel = property(lambda self: self.max_accel)

        fields = ("low", "high", "max_speed", "max_accel", "reaction_s", "margin_m")
        super().__init__(Limits(**{name: getattr(limits, name) for name in fields}), dt)

    def __call__(self, velocity: np.ndarray, position: np.ndarray, age_s: float = 0.0) -> np.ndarray:
        nothing = np.zeros((0, 3))  # no command in flight: the second bound is never below the first
        self.previous = self.limits.clip(velocity, self.previous, position, self.dt, recent=nothing, age_s=age_s)
        return self.previous


class OldRule:
    """The one-period rule the stop-distance rule replaced (the reference)."""

    def __init__(self) -> None:
        self.previous = np.zeros(3)

    def __call__(self, velocity: np.ndarray, position: np.ndarray, age_s: float = 0.0) -> np.ndarray:
        v = np.asarray(velocity, dtype=float)
        change = v - self.previous
        norm = float(np.linalg.norm(change))
        if norm > MAX_ACCEL * DT:
            v = self.previous + change * (MAX_ACCEL * DT / norm)
        v = np.clip(v, np.minimum((LOW - position) / DT, 0.0), np.maximum((HIGH - position) / DT, 0.0))
        speed = float(np.linalg.norm(v))
        if speed > MAX_SPEED:
            v = v * (MAX_SPEED / speed)
        self.previous = v
        return v


def plan(seconds: float, seed: int) -> list[tuple[int, object]]:
    """The segments driven: (periods, wanted(k, p) -> m/s), the same for every limiter."""
    rng = np.random.default_rng(seed)
    segments, total = [], 0
    while total * DT < seconds:
        periods = int(rng.uniform(0.2, 0.8) / DT)
        if rng.random() < 0.6:
            target, speed = rng.uniform(LOW - 0.3, HIGH + 0.3), rng.uniform(0.1, 3.0)

            def wanted(k, p, target=target, speed=speed):
                step = 10.0 * (target - p)
                return step * min(1.0, speed / max(np.linalg.norm(step), 1e-12))
        else:
            centre = rng.uniform(LOW - 0.05, HIGH + 0.05)
            amplitude, omega = rng.uniform(0.02, 0.3, 3), rng.uniform(1.0, 10.0, 3)
            amplitude = amplitude * min(1.0, rng.uniform(0.1, 2.0) * MAX_SPEED / np.linalg.norm(amplitude * omega))
            reference = centre + amplitude * np.sin(
                omega * (np.arange(periods + 1)[:, None] * DT) + rng.uniform(0, 2 * np.pi, 3)
            )

            def wanted(k, p, reference=reference):
                return (reference[k + 1] - reference[k]) / DT + 10.0 * (reference[k] - p)

        segments.append((periods, wanted))
        total += periods
    return segments


def drive(limiter, arm: KinematicArm, segments) -> dict[str, float]:
    """Run the plan through ``limiter``; the excursion (mm), largest speed (m/s) and acceleration (m/s^2)."""
    t = arm.now()
    for periods, wanted in segments:
        for k in range(periods):
            pose = arm.read_pose()
            arm.send_twist(limiter(wanted(k, pose.position), pose.position, age_s=arm.now() - pose.stamp))
            t += DT
            arm.wait_until(t)
    _, positions = arm.trace()
    _, commands = arm.commands()
    commands = np.vstack([np.zeros(3), commands])
    return {
        "out": 1000 * float(np.maximum(positions - HIGH, LOW - positions).max()),
        "speed": float(np.linalg.norm(commands, axis=1).max()),
        "accel": float(np.linalg.norm(np.diff(commands, axis=0), axis=1).max() / DT),
    }


def main() -> None:
    parser = BenchmarkParser(__doc__, overrides=False)
    parser.add_argument("--latencies-ms", type=float, nargs="+", default=[0, 20, 50, 100])
    parser.add_argument("--lags-ms", type=float, nargs="+", default=[0, 30], help="first-order lag time constants")
    parser.add_argument("--noises-mm", type=float, nargs="+", default=[0.5, 2.0], help="noise standard deviations")
    parser.add_argument("--noise-bound-mm", type=float, default=5.0, help="noise clipped here (0: not clipped)")
    parser.add_argument("--drop", type=float, default=0.0, help="share of feedback samples dropped")
    parser.add_argument("--seconds", type=float, default=120.0, help="simulated seconds per row")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_out(None, "markdown file the tables are appended to")
    args = parser.parse_args()
    if args.seconds <= 0 or not 0 <= args.drop < 1 or args.noise_bound_mm < 0:
        parser.error("--seconds must be positive, --drop in [0, 1) and --noise-bound-mm >= 0")
    bound = args.noise_bound_mm / 1000 if args.noise_bound_mm > 0 else None
    defaults = SafetyLimits(LOW, HIGH, MAX_SPEED, MAX_ACCEL)
    lines = [
        f"{datetime.now():%Y-%m-%d %H:%M}; {args.seconds:.0f} simulated s per row, seed {args.seed}, feedback noise "
        f"clipped at {'no bound' if bound is None else f'{args.noise_bound_mm:g} mm'}, {100 * args.drop:g} % of "
        f"samples dropped; control period {1000 * DT:.0f} ms, margin {1000 * defaults.margin_m:g} mm",
        "",
        "| latency, ms | lag, ms | noise, mm | old: outside, mm | old: speed | old: accel | new: outside, mm "
        "| new: speed | new: accel | new, defaults: outside, mm | its bound, mm | steady only: outside, mm |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    print("\n".join(lines), flush=True)
    began = time.perf_counter()
    for latency in args.latencies_ms:
        for lag in args.lags_ms:
            for noise in args.noises_mm:
                segments = plan(args.seconds, args.seed)
                model = SafetyLimits(LOW, HIGH, MAX_SPEED, MAX_ACCEL, reaction_s=(latency + 2 * lag) / 1000)
                rows = {}
                for name, limiter in (
                    ("old", OldRule()),
                    ("new", SafetyFilter(model, DT)),
                    ("defaults", SafetyFilter(defaults, DT)),
                    ("steady", SteadyOnly(model, DT)),
                ):
                    arm = KinematicArm(
                        start=(LOW + HIGH) / 2,
                        latency_s=latency / 1000,
                        lag_s=lag / 1000,
                        noise_m=noise / 1000,
                        noise_bound_m=bound,
                        drop_prob=args.drop,
                        seed=args.seed,
                    )
                    rows[name] = drive(limiter, arm, segments)
                worst = np.inf if bound is None else bound
                over = 1000 * defaults.overshoot_bound((latency + 2 * lag) / 1000, worst)
                old, new, dflt = rows["old"], rows["new"], rows["defaults"]
                row = (
                    f"| {latency:g} | {lag:g} | {noise:g} | {old['out']:.1f} | {old['speed']:.2f} | {old['accel']:.1f} "
                    f"| {new['out']:.1f} | {new['speed']:.2f} | {new['accel']:.1f} | {dflt['out']:.1f} | "
                    f"{'-' if not np.isfinite(over) else f'{over:.1f}'} | {rows['steady']['out']:.1f} |"
                )
                lines.append(row)
                print(row, flush=True)
    distances = np.array([0.005, 0.01, 0.02, 0.05, 0.1, 0.2])
    old_speed = np.minimum(MAX_SPEED, distances / DT)
    speed_lines = [
        "",
        "Steady speed toward a face d away (m/s), old min(max_speed, d / dt) and new (``approach_speed``, capped at "
        "max_speed), for the default reaction 0.1 s; the new rule starts slowing a full-speed approach "
        f"{1000 * defaults.stopping_distance(MAX_SPEED, DT):.0f} mm from a face, the old "
        f"{1000 * MAX_SPEED * DT:.1f} mm.",
        "",
        "| d, mm | " + " | ".join(f"{1000 * d:g}" for d in distances) + " |",
        "|---|" + "---|" * len(distances),
        "| old | " + " | ".join(f"{v:.2f}" for v in old_speed) + " |",
        "| new | "
        + " | ".join(f"{v:.2f}" for v in np.minimum(MAX_SPEED, defaults.approach_speed(distances, DT)))
        + " |",
        "",
        f"{time.perf_counter() - began:.0f} s in all.",
    ]
    lines += speed_lines
    print("\n".join(speed_lines), flush=True)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        with open(args.out, "a") as f:
            command = " ".join(["python -m benchmarks.kinova_safety", *sys.argv[1:]])
            f.write(f"\n## {command}\n\n" + "\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
