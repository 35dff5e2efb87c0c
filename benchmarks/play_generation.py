"""Play data of both embodiments: generated one after the other vs in parallel processes.

    python benchmarks/play_generation.py                          # every task, 60 s of play each
    python benchmarks/play_generation.py --tasks wiping --seconds 600   # the default run's 10 min

The cold start of ``python run.py`` generates the robot's and the human's play before it trains
the keypoint model; the two are independent simulations, so the artefact chain generates them in
parallel processes (``workers``, default one per core). Per task this builds both plays into a
fresh cache twice, with ``workers=1`` and with ``--workers`` (default 2), and prints the wall
seconds of each, the speed-up, and whether the two caches hold identical frames.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import viptl  # noqa: E402,F401  (sets MUJOCO_GL before mujoco is imported)
import numpy as np  # noqa: E402
from hydra import compose, initialize_config_dir  # noqa: E402
from hydra.utils import instantiate  # noqa: E402

from viptl.artifacts.chain import Artifacts  # noqa: E402
from viptl.run.config import register_configs  # noqa: E402


def measure(task_name: str, seconds: float, workers: int, overrides: list[str]) -> dict:
    register_configs()
    times, plays = {}, {}
    for n in (1, workers):
        with tempfile.TemporaryDirectory(prefix="viptl-play-") as cache:
            with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
                cfg = compose(config_name="config", overrides=[
                    f"task={task_name}", f"play.duration_s={seconds}", f"paths.cache_dir={cache}", f"workers={n}", *overrides,
                ])
            task = instantiate(cfg.task)
            started = time.perf_counter()
            plays[n] = Artifacts.from_config(cfg, task).plays(["robot", "human"])
            times[n] = time.perf_counter() - started
    same = all(np.array_equal(a.video.frames, b.video.frames) for a, b in zip(plays[1], plays[workers]))
    return {"serial_s": times[1], "parallel_s": times[workers], "speedup": times[1] / times[workers], "identical": same}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", nargs="+", default=["wiping", "rope", "stirring"])
    parser.add_argument("--seconds", type=float, default=60.0, help="seconds of play per embodiment")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("overrides", nargs="*", help="config overrides, e.g. backend.image_size=64")
    args = parser.parse_args()
    print(f"| task | play s per embodiment | one after the other, s | {args.workers} processes, s | speed-up | identical |")
    print("|---|---|---|---|---|---|")
    for task in args.tasks:
        m = measure(task, args.seconds, args.workers, args.overrides)
        print(f"| {task} | {args.seconds:g} | {m['serial_s']:.1f} | {m['parallel_s']:.1f} | {m['speedup']:.2f} | {m['identical']} |", flush=True)


if __name__ == "__main__":
    main()
