"""What ``logger=rerun`` costs: milliseconds per trial, file size, and reading the file back.

    python -m benchmarks.recording                      # 50 trials, N_s = 40, 96 px camera, K = 8
    python -m benchmarks.recording --trials 10 --image-size 32

Figures: ``benchmarks/results/recording.md``.

Feeds :class:`viptl.recording.rerun_recorder.RerunRecorder` trials of the size a default run
makes (n_rep = 4: N_s = 40 aligned frame pairs of a 96 px camera, 80 robot frames, K = 8
keypoints, an 800-step end-effector path, 7 waypoints), with random pixels (JPEG's worst case
for size) and with a smooth synthetic image (closer to the simulator's), and prints the mean ms
per trial spent in the recorder, the file's size per trial, and the seconds
:func:`viptl.recording.read.read_recording` takes to index the file, to be compared with the
seconds of a trial (``python -m benchmarks.simulation``). It composes no config, so it takes no
Hydra overrides.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from benchmarks.cli import BenchmarkParser
from viptl.core.types import Rollout, Video
from viptl.recording.base import RunStart
from viptl.recording.read import read_recording
from viptl.recording.rerun_recorder import RerunRecorder
from viptl.run.folder import TrialRecord


def frames(kind: str, n: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """(n, size, size, 3) uint8: uniform noise, or a smooth gradient with a moving blob."""
    if kind == "noise":
        return rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8)
    y, x = np.mgrid[0:size, 0:size] / size
    out = np.empty((n, size, size, 3), np.uint8)
    for i in range(n):
        cx, cy = 0.5 + 0.3 * np.cos(i / 5), 0.5 + 0.3 * np.sin(i / 7)
        blob = np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / 0.01)
        out[i] = np.stack([120 + 100 * blob, 90 + 60 * x, 70 + 80 * y], -1).clip(0, 255).astype(np.uint8)
    return out


def bench(kind: str, trials: int, size: int, n_samples: int, image_size: int) -> dict:
    rng = np.random.default_rng(0)
    demo = Video(frames=frames(kind, 77, size, rng), fps=10.0)
    robot_frames = frames(kind, 80, size, rng)
    k = 8
    with tempfile.TemporaryDirectory() as tmp:
        recorder = RerunRecorder(tmp, image_size=image_size)
        recorder.start(
            RunStart(
                info={"task": "wiping", "optimizer": "viptl", "objective": "keypoint", "seed": 0, "trials": trials},
                demo=demo,
                demo_keypoints=rng.random((77, k, 2)),
                n_samples=n_samples,
                exemplary=rng.random((800, 3)),
                waypoint_bounds=np.zeros((2, 21)),
                periodicity={"n_periods": 4},
                play={"robot": {"frames": 6000}},
                play_ee_positions=rng.random((6000, 3)),
            )
        )
        spent = []
        for trial in range(1, trials + 1):
            rollout = Rollout(
                ee_positions=rng.random((800, 3)),
                dt=0.01,
                frames=robot_frames,
                agent_masks=np.zeros(robot_frames.shape[:3], bool),
                frame_times=np.arange(80) / 10.0,
            )
            record = TrialRecord(
                trial=trial,
                params=rng.random(21),
                objective=-rng.random(),
                score=rng.random(),
                distance=0.1,
                best_trial=trial,
                best_objective=-0.1,
                best_score=0.5,
                seconds=2.0,
                propose_seconds=0.1,
                stable=True,
            )
            t0 = time.perf_counter()
            recorder.trial(record, rng.random((7, 3)), rollout, rng.random((80, k, 2)))
            spent.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        recorder.close()
        close_s = time.perf_counter() - t0
        path = Path(tmp) / "recording.rrd"
        size_mb = path.stat().st_size / 1e6
        t0 = time.perf_counter()
        contents = read_recording(path)
        read_s = time.perf_counter() - t0
    assert contents.trials == list(range(1, trials + 1))
    return {
        "ms_per_trial": 1000 * float(np.mean(spent)),
        "close_s": close_s,
        "mb": size_mb,
        "kb_per_trial": 1000 * size_mb / trials,
        "read_s": read_s,
    }


def main() -> None:
    parser = BenchmarkParser(__doc__, overrides=False)
    parser.add_argument("--trials", type=int, default=50)
    parser.add_argument("--camera-size", type=int, default=96, help="side of the camera frames, pixels")
    parser.add_argument("--image-size", type=int, default=64, help="logger.image_size")
    parser.add_argument("--samples", type=int, default=40, help="N_s aligned frame pairs per trial")
    args = parser.parse_args()
    print(f"{args.trials} trials, N_s = {args.samples}, camera {args.camera_size} px -> recorded {args.image_size} px")
    print("| frames | ms/trial (recorder) | close s | file MB | KB/trial | read back s |")
    print("|---|---|---|---|---|---|")
    for kind in ("smooth", "noise"):
        r = bench(kind, args.trials, args.camera_size, args.samples, args.image_size)
        print(
            f"| {kind} | {r['ms_per_trial']:.1f} | {r['close_s']:.2f} | {r['mb']:.2f} | {r['kb_per_trial']:.0f} | "
            f"{r['read_s']:.2f} |"
        )


if __name__ == "__main__":
    main()
