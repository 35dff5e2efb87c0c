"""Where the cold start of ``python run.py`` goes: seconds per stage, measured on short pieces.

    python -m benchmarks.cold_start_profile                 # wiping, 20 s of play per embodiment, 30 training steps
    python -m benchmarks.cold_start_profile --play-seconds 60 --train-steps 50 --threads 1 2
    python -m benchmarks.cold_start_profile task=rope --device cuda

Figures: ``benchmarks/results/cold_start.md``.

A fresh clone's ``python run.py`` generates the demo, the robot's and the human's play (10 min
each, in two processes), trains the keypoint model (1,200 steps), computes the robot play's
keypoints, counts the demo's periods, imagines 5,000 trajectories and runs 50 trials. Running all
of it takes minutes, so each stage is measured on a short piece with the default config's
settings (composed from ``conf/`` as ``run.py`` does, overrides applied) and scaled to the
default size where the cost is linear in it:

* **demo** and **play**: the backend is :class:`MujocoBackend` with timers around
  ``Physics.step`` (MuJoCo's ``mj_step``), the renderer's ``update_scene``, its RGB ``render``
  and its segmentation ``render`` (the agent-mask pass), and ``render_frame`` as a whole (the
  rest of it: the mask from the segmentation image); "control" is the rest of ``execute`` (the
  Python control loop, the workspace clip, interpolation). Play also times the
  trajectory sampling, ``PlayData.save`` (compressed npz) and ``load``. Nothing in the simulator
  or the renderer is changed: the frames are those the run makes.
* **keypoint training**: the play just generated (both embodiments) feeds the config's
  :class:`TransporterTraining` sampler; ``--train-steps`` steps of the same loop as
  ``TransporterTraining._train`` (Adam, cosine schedule, masked loss) are timed phase by phase
  (pair sampling; the forward pass, loss and backward pass of its ``TrainingStep``, with the
  branches side by side where the training runs them so; optimiser step; on CUDA each phase ends
  with a synchronisation), at each of ``--threads`` torch thread counts, on ``--device``
  (``perception.device``), and once more through ``TransporterTraining.train`` itself as a check.
* **play keypoints**: the detector's inference on ``--device`` over frames of the play's size (an
  untrained model costs what a trained one does), scaled to the default play's frame count.
* **imagined warm start**: the config's ``optimizer.imagined`` on a synthetic robot play of the
  default length (a random walk with keypoints that see it), which costs what real play does.
* **periodicity**: the config's estimator on the generated demo.

Prints one table: stage, seconds measured, what was measured, and the seconds scaled to the
default run (play and training for the default durations and steps; one-off costs, such as the
backend's build and the renderer's GL context, are not scaled).
"""

from __future__ import annotations

import functools
import math
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import ROOT, compose
from viptl.backends.base import Backend
from viptl.backends.mujoco.backend import MujocoBackend
from viptl.backends.mujoco.frames import FrameDrawer
from viptl.core.allocator import keep_freed_memory
from viptl.data.play import PlayData
from viptl.methods.warm_start import WarmStartData
from viptl.perception.detector import KeypointDetector
from viptl.perception.step import TrainingStep, side_by_side_fits
from viptl.perception.transporter import Transporter


def _timed(fn, timers: dict, key: str):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            timers[key] += time.perf_counter() - start
            timers[key + " calls"] += 1

    return wrapper


class TimedBackend(MujocoBackend):
    """:class:`MujocoBackend` with timers around physics steps and the renderer's calls (``timers``, seconds).

    It draws every frame on the stepping thread, each pass timed on its own; a run's ``execute``
    draws them on a thread beside the physics (:class:`~viptl.backends.mujoco.frames.FrameThread`),
    so a stage's wall time here is that of drawing and stepping one after the other.
    """

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.timers: dict[str, float] = defaultdict(float)
        self.physics.step = _timed(self.physics.step, self.timers, "physics (mj_step)")

    def _timed_drawer(self) -> None:
        start = time.perf_counter()
        self._drawer = FrameDrawer(self.physics.model, self._look)
        self.timers["render: renderer creation (GL context, once per backend)"] += time.perf_counter() - start
        renderer, timers = self._drawer.renderer, self.timers
        render = renderer.render

        def timed_render(*args, **kwargs):
            key = "render: segmentation pass" if renderer._segmentation_rendering else "render: RGB pass"
            return _timed(render, timers, key)(*args, **kwargs)

        renderer.render = timed_render
        self._drawer.update_scene = _timed(self._drawer.update_scene, timers, "render: update_scene")

    def render_frame(self):
        def render_frame():
            if self._drawer is None:
                self._timed_drawer()
            return super(TimedBackend, self).render_frame()

        return _timed(render_frame, self.timers, "render_frame")()

    def execute(self, trajectory):
        return _timed(functools.partial(Backend.execute, self), self.timers, "execute")(trajectory)


def timed_factory(cfg):
    factory = instantiate(cfg.backend)
    backends: list[TimedBackend] = []

    def make(**kwargs):
        backend = TimedBackend(*factory.args, **{**factory.keywords, **kwargs})
        backends.append(backend)
        return backend

    return make, backends


def backend_breakdown(backends: list[TimedBackend]) -> dict[str, float]:
    total: dict[str, float] = defaultdict(float)
    for b in backends:
        for k, v in b.timers.items():
            total[k] += v
    renders = sum(
        total[k]
        for k in (
            "render: update_scene",
            "render: RGB pass",
            "render: segmentation pass",
            "render: renderer creation (GL context, once per backend)",
        )
    )
    total["render: mask from segmentation + copies"] = total["render_frame"] - renders
    total["control loop (Python, rest of execute)"] = (
        total["execute"] - total["physics (mj_step)"] - total["render_frame"]
    )
    return total


ROWS: list[tuple[str, float, str, float | None]] = []


def row(stage: str, seconds: float, what: str, scaled: float | None = None) -> None:
    ROWS.append((stage, seconds, what, scaled))
    scaled_s = "" if scaled is None else f" -> {scaled:.1f} s at the default size"
    print(f"  {stage}: {seconds:.2f} s ({what}){scaled_s}", flush=True)


def profile_backend(label: str, timers: dict[str, float], wall: float, scale: float, frames: int) -> None:
    keys = [
        "physics (mj_step)",
        "render: update_scene",
        "render: RGB pass",
        "render: segmentation pass",
        "render: mask from segmentation + copies",
        "control loop (Python, rest of execute)",
    ]
    for k in keys:
        share = 100 * timers[k] / wall if wall else 0.0
        calls = int(timers.get(k + " calls", 0)) or frames
        per = 1e3 * timers[k] / max(calls, 1)
        unit = "call" if k + " calls" in timers else "frame"
        row(f"{label} / {k}", timers[k], f"{share:.0f} % of the stage, {per:.3f} ms per {unit}", timers[k] * scale)
    once = "render: renderer creation (GL context, once per backend)"
    row(f"{label} / {once}", timers[once], "not scaled", timers[once])


def stage_demo_and_play(cfg, args):
    task = instantiate(cfg.task)
    make, backends = timed_factory(cfg)
    print("\n[demo]")
    demo_source = instantiate(cfg.demo)
    start = time.perf_counter()
    demo = demo_source.load(task, make, int(cfg.backend.image_size))
    wall = time.perf_counter() - start
    row("demo (generated, human)", wall, f"{len(demo.video)} frames")
    profile_backend("demo", backend_breakdown(backends), wall, 1.0, len(demo.video))

    plays = []
    default_s = float(OmegaConf.to_container(cfg.play)["duration_s"])
    play_cfg = OmegaConf.to_container(cfg.play)
    play_cfg["duration_s"] = args.play_seconds
    scale = default_s / args.play_seconds
    for embodiment in ("robot", "human"):
        print(f"\n[play: {embodiment}, {args.play_seconds:g} s; scaled x{scale:g} to {default_s:g} s]")
        generator = instantiate(OmegaConf.create(play_cfg))
        backends.clear()
        traj_timers = defaultdict(float)
        generator.trajectory = _timed(generator.trajectory, traj_timers, "trajectory")
        start = time.perf_counter()
        play = generator.generate(task, make, embodiment)
        wall = time.perf_counter() - start
        timers = backend_breakdown(backends)
        once = timers["render: renderer creation (GL context, once per backend)"]
        build = wall - timers["execute"] - traj_timers["trajectory"]
        row(
            f"play {embodiment}",
            wall,
            f"{len(play.video)} frames at {play.video.fps:g} fps, "
            f"{len(play.video) / wall:.1f} frames/s; scaled: all but the backend's build and renderer creation",
            (wall - once - build) * scale + once + build,
        )
        profile_backend(f"play {embodiment}", timers, wall, scale, len(play.video))
        row(
            f"play {embodiment} / random trajectories (PCHIP)",
            traj_timers["trajectory"],
            "RandomPlay.trajectory",
            traj_timers["trajectory"] * scale,
        )
        row(
            f"play {embodiment} / backend build and the rest of generate",
            build,
            "scene compile, concatenation; not scaled",
            build,
        )
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "play.npz"
            start = time.perf_counter()
            play.save(path)
            saved = time.perf_counter() - start
            start = time.perf_counter()
            PlayData.load(path)
            loaded = time.perf_counter() - start
            size = path.stat().st_size / 1e6
        row(f"play {embodiment} / save (npz compressed)", saved, f"{size:.1f} MB", saved * scale)
        row(f"play {embodiment} / load", loaded, "PlayData.load", loaded * scale)
        plays.append(play)
    return task, demo, plays


def _sync(device: torch.device) -> None:
    """Wait for the device's queued work, so that a CPU clock read after it times it (a no-op on the CPU)."""
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def train_loop(training, sampler, steps: int, threads: int) -> dict[str, float]:
    """The loop of ``TransporterTraining._train`` on ``training.torch_device`` at ``threads`` torch threads, with a
    timer around each phase; its step runs the branches side by side where the training's would."""
    t: dict[str, float] = defaultdict(float)
    device = training.torch_device
    torch.manual_seed(training.seed)
    rng = np.random.default_rng(training.seed)
    model = Transporter(training.n_keypoints, training.sigma).to(device).train()
    opt = torch.optim.Adam(model.parameters(), lr=training.lr, weight_decay=training.weight_decay)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: 0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * min(s, training.steps) / training.steps))
    )
    side_by_side = side_by_side_fits(device, threads)
    step_phase = "forward, loss and backward" + (" (branches side by side)" if side_by_side else "")
    with TrainingStep(model, side_by_side, threads) as training_step:
        for _ in range(steps):
            _sync(device)
            c0 = time.perf_counter()
            source, target, mask = (
                None if x is None else x.to(device, non_blocking=True) for x in sampler.sample(training.batch_size, rng)
            )
            _sync(device)
            c1 = time.perf_counter()
            training_step(source, target, mask)
            _sync(device)
            c2 = time.perf_counter()
            opt.step()
            sched.step()
            _sync(device)
            c3 = time.perf_counter()
            for key, dt in (("pair sampling", c1 - c0), (step_phase, c2 - c1), ("optimiser step", c3 - c2)):
                t[key] += dt
    return t


def stage_training(cfg, args, plays):
    training = instantiate(cfg.perception)
    default_steps = int(cfg.perception.steps)
    print(
        f"\n[keypoint training on {training.torch_device}: {training.image_size} px, batch {training.batch_size}, "
        f"K={training.n_keypoints}; {args.train_steps} steps, scaled to {default_steps}]"
    )
    start = time.perf_counter()
    sampler = training.sampler(plays)
    built = time.perf_counter() - start
    frames_default = sum(len(p.video) for p in plays) * float(cfg.play.duration_s) / args.play_seconds
    row(
        "training / sampler (resize frames and masks)",
        built,
        f"{len(sampler.frames)} frames",
        built * frames_default / len(sampler.frames),
    )
    previous = torch.get_num_threads()
    for threads in args.threads:
        torch.set_num_threads(threads)
        train_loop(training, sampler, 3, threads)  # warm-up (allocator, oneDNN primitives)
        phases = train_loop(training, sampler, args.train_steps, threads)
        total = sum(phases.values())
        row(
            f"training, {threads} thread(s)",
            total,
            f"{args.train_steps / total:.2f} steps/s, {1e3 * total / args.train_steps:.0f} ms/step",
            total * default_steps / args.train_steps,
        )
        for key, v in phases.items():
            row(
                f"training, {threads} thread(s) / {key}",
                v,
                f"{100 * v / total:.0f} %, {1e3 * v / args.train_steps:.1f} ms/step",
                v * default_steps / args.train_steps,
            )
        check = instantiate(cfg.perception, steps=args.train_steps, threads=threads)
        _, report = check.train(plays, progress=False)
        row(
            f"training, {threads} thread(s), TransporterTraining.train (check)",
            report.seconds,
            f"{args.train_steps / report.seconds:.2f} steps/s",
            report.seconds * default_steps / args.train_steps,
        )
    torch.set_num_threads(previous)
    return training


def stage_play_keypoints(cfg, args, training, plays):
    robot = plays[0]
    n_default = int(round(float(cfg.play.duration_s) * float(cfg.play.fps)))
    model = Transporter(training.n_keypoints, training.sigma)
    detector = KeypointDetector(model, training.image_size, device=training.torch_device)
    print(f"\n[play keypoints on {detector.device}: {len(robot.video)} frames, scaled to {n_default}]")
    previous = torch.get_num_threads()
    for threads in args.threads:
        torch.set_num_threads(threads)
        detector(robot.video.frames[:8])
        start = time.perf_counter()
        kp = detector(robot.video.frames)  # returns numpy arrays: the device's work is done
        wall = time.perf_counter() - start
        row(
            f"play keypoints, {threads} thread(s)",
            wall,
            f"{1e3 * wall / len(kp):.2f} ms/frame",
            wall * n_default / len(kp),
        )
    torch.set_num_threads(previous)
    return detector


def stage_imagined(cfg, detector, demo, args):
    fps = float(cfg.play.fps)
    n = int(round(float(cfg.play.duration_s) * fps))
    episode_len = int(round(float(cfg.play.episode_s) * fps))
    rng = np.random.default_rng(0)
    task = instantiate(cfg.task)
    low, high = task.waypoint_bounds.low, task.waypoint_bounds.high
    ee = np.clip(np.cumsum(rng.normal(0, 0.01, (n, 3)), axis=0) * [1, 1, 0.2] + (low + high) / 2, low, high)
    kp = np.stack([(ee[:, :2] - low[:2]) / (high[:2] - low[:2])] * detector.n_keypoints, axis=1)
    clip = kp[100:120]
    data = WarmStartData(
        ee_positions=ee, episode=np.arange(n) // episode_len, play_keypoints=kp, clip_keypoints=clip, period_frames=20.0
    )
    for option in ("viptl", "viptl_paper"):
        imagined = instantiate(load_optimizer_cfg(option, args.overrides).imagined)
        start = time.perf_counter()
        imagined.imagine(data, task.n_waypoints, low, high, seed=0)
        wall = time.perf_counter() - start
        row(f"imagined warm start ({option})", wall, f"{imagined.n_imagined} imagined from {n} synthetic play frames")
    print("\n[periodicity]")
    estimator = instantiate(cfg.periodicity)
    start = time.perf_counter()
    estimate = estimator.estimate_frames(demo.video.frames)
    row("periodicity (demo)", time.perf_counter() - start, f"{type(estimator).__name__}, {estimate.n_periods} periods")


def load_optimizer_cfg(option: str, overrides: list[str]):
    return compose([f"optimizer={option}", *overrides]).optimizer


def stage_imports() -> None:
    print("\n[imports]")
    for module in ("viptl.run.experiment",):
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", f"import {module}"], check=True, cwd=ROOT)
        row(
            f"import {module} (fresh interpreter)",
            time.perf_counter() - start,
            "paid by run.py and by each play worker process",
        )


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_argument("--play-seconds", type=float, default=20.0, help="seconds of play per embodiment")
    parser.add_argument("--train-steps", type=int, default=30)
    parser.add_argument(
        "--threads", type=int, nargs="+", default=[1, 2], help="torch threads for training and inference"
    )
    parser.add_device()
    args = parser.parse_args()
    keep_freed_memory()  # as a run's process does (viptl.run.experiment.run)
    args.overrides = [f"perception.device={args.device}", *args.overrides]
    cfg = compose(args.overrides)
    print(
        f"torch {torch.__version__}, {os.cpu_count()} CPUs, MUJOCO_GL={os.environ.get('MUJOCO_GL')}, "
        f"load average {os.getloadavg()[0]:.1f}"
    )
    stage_imports()
    torch.set_num_threads(1)
    _, demo, plays = stage_demo_and_play(cfg, args)
    training = stage_training(cfg, args, plays)
    detector = stage_play_keypoints(cfg, args, training, plays)
    torch.set_num_threads(1)
    stage_imagined(cfg, detector, demo, args)
    print(f"\nload average at the end {os.getloadavg()[0]:.1f}\n")
    print("| stage | measured s | what | s at the default size |")
    print("|---|---|---|---|")
    for stage, seconds, what, scaled in ROWS:
        print(f"| {stage} | {seconds:.2f} | {what} | {'' if scaled is None else f'{scaled:.1f}'} |")


if __name__ == "__main__":
    main()
