"""Play data of both embodiments: generated in one process vs by parallel processes sharing the episodes.

    python -m benchmarks.play_generation                          # every task, 60 s of play each
    python -m benchmarks.play_generation --tasks wiping --seconds 600   # the default run's 10 min
    python -m benchmarks.play_generation backend.image_size=64

Figures: ``benchmarks/results/cold_start.md``.

The cold start of ``python run.py`` generates the robot's and the human's play before it trains
the keypoint model; their episodes are independent simulations, so the artefact chain shares them
among parallel processes (``workers``, default one per core). Per task this builds both plays into
a fresh cache twice, with ``workers=1`` and with ``--workers`` (default 2), and prints the wall
seconds of each, the speed-up, and whether the two caches hold identical frames.
"""

from __future__ import annotations

import tempfile
import time

import numpy as np
from hydra.utils import instantiate

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import compose
from viptl.artifacts.chain import Artifacts


def measure(task_name: str, seconds: float, workers: int, overrides: list[str]) -> dict:
    times, plays = {}, {}
    for n in (1, workers):
        with tempfile.TemporaryDirectory(prefix="viptl-play-") as cache:
            cfg = compose(
                [
                    f"task={task_name}",
                    f"play.duration_s={seconds}",
                    f"paths.cache_dir={cache}",
                    f"workers={n}",
                    *overrides,
                ]
            )
            task = instantiate(cfg.task)
            started = time.perf_counter()
            plays[n] = Artifacts.from_config(cfg, task).plays(["robot", "human"])
            times[n] = time.perf_counter() - started
    same = all(np.array_equal(a.video.frames, b.video.frames) for a, b in zip(plays[1], plays[workers]))
    return {"serial_s": times[1], "parallel_s": times[workers], "speedup": times[1] / times[workers], "identical": same}


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_tasks()
    parser.add_argument("--seconds", type=float, default=60.0, help="seconds of play per embodiment")
    parser.add_argument("--workers", type=int, default=2, help="processes of the parallel build")
    args = parser.parse_args()
    print(
        f"| task | play s per embodiment | one after the other, s | {args.workers} processes, s | "
        "speed-up | identical |"
    )
    print("|---|---|---|---|---|---|")
    for task in args.tasks:
        m = measure(task, args.seconds, args.workers, args.overrides)
        print(
            f"| {task} | {args.seconds:g} | {m['serial_s']:.1f} | {m['parallel_s']:.1f} | {m['speedup']:.2f} | "
            f"{m['identical']} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
