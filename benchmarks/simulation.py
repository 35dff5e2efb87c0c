"""Simulation speed per task: physics, rendering, play-data generation and one trial.

    python -m benchmarks.simulation                         # every task, 10 min of play per embodiment
    python -m benchmarks.simulation --tasks rope --play-minutes 1 backend.image_size=64

No results file yet (``benchmarks/results/README.md``): the trial's parts are in ``trial_profile.md``.

Prints, per task at the default settings of ``conf/``: physics steps per second (and the
real-time factor), milliseconds to render one frame plus its agent mask at the default image
size, seconds to generate ``--play-minutes`` of play data per embodiment (and the figure scaled
to ten minutes when fewer are run: marked "scaled"), and seconds per trial (executing the
exemplary-length episode with rendering). Targets: one trial <= 5 s and ten minutes of play
<= 5 min per embodiment. Nothing is cached: play is generated afresh.
"""

from __future__ import annotations

import os
import time

from hydra.utils import instantiate

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import compose


def measure(task_name: str, play_minutes: float, overrides: list[str]) -> dict[str, float]:
    cfg = compose([f"task={task_name}", *overrides])
    task = instantiate(cfg.task)
    factory = instantiate(cfg.backend)
    out: dict[str, float] = {}
    with factory(task=task) as backend:
        physics = backend.physics
        backend.reset()
        n = 2000
        t0 = time.perf_counter()
        physics.step(n)
        dt = time.perf_counter() - t0
        out["steps_per_s"] = n / dt
        out["rtf"] = n * backend.timestep / dt
        backend.render_frame()  # create the renderers
        n_frames, render_s = 50, 0.0
        for _ in range(n_frames):
            backend.physics.ee_position = backend.physics.ee_position + 0.002  # the scene changes
            physics.step(5)
            t0 = time.perf_counter()
            backend.render_frame()
            render_s += time.perf_counter() - t0
        out["render_ms"] = render_s * 1000 / n_frames
        trajectory = task.exemplary_trajectory(backend.control_dt)
        backend.execute(trajectory)  # warm
        t0 = time.perf_counter()
        backend.execute(trajectory)
        out["trial_s"] = time.perf_counter() - t0
    play = instantiate(cfg.play, duration_s=60.0 * play_minutes)
    for embodiment in ("robot", "human"):
        t0 = time.perf_counter()
        play.generate(task, factory, embodiment)
        out[f"play_{embodiment}_s"] = (time.perf_counter() - t0) * 10.0 / play_minutes
    return out


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks()
    parser.add_argument("--play-minutes", type=float, default=10.0, help="minutes of play generated per embodiment")
    args = parser.parse_args()
    scaled = " (scaled from %g min)" % args.play_minutes if args.play_minutes != 10 else ""
    print(f"{os.cpu_count()} CPUs; defaults of conf/ plus {args.overrides or 'no overrides'}")
    header = (
        f"{'task':<10}{'steps/s':>9}{'RTF':>6}{'render ms':>11}{'trial s':>9}{'play robot s':>14}{'play human s':>14}"
    )
    print(header + "   (play: seconds per 10 min of play" + scaled + ")")
    print("-" * len(header))
    misses = []
    for name in args.tasks:
        r = measure(name, args.play_minutes, args.overrides)
        print(
            f"{name:<10}{r['steps_per_s']:>9.0f}{r['rtf']:>6.1f}{r['render_ms']:>11.2f}{r['trial_s']:>9.2f}"
            f"{r['play_robot_s']:>14.0f}{r['play_human_s']:>14.0f}",
            flush=True,
        )
        if r["trial_s"] > 5:
            misses.append(f"{name}: trial {r['trial_s']:.1f} s > 5 s")
        for e in ("robot", "human"):
            if r[f"play_{e}_s"] > 300:
                misses.append(f"{name}: {e} play {r[f'play_{e}_s']:.0f} s > 300 s")
    print("targets (trial <= 5 s, 10 min of play <= 300 s):", "met" if not misses else "MISSED: " + "; ".join(misses))


if __name__ == "__main__":
    main()
