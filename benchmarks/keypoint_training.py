"""Keypoint-training speed per device: steps/s of the Transporter at the default config's settings.

    python -m benchmarks.keypoint_training                      # the CPU
    python -m benchmarks.keypoint_training --device cpu cuda    # the CPU and the GPU, one row each
    python -m benchmarks.keypoint_training --steps 100 perception.image_size=128 perception.batch_size=32

Figures: ``benchmarks/results/keypoint_training.md``.

The settings are those of the composed config (``perception.image_size``, ``batch_size``,
``n_keypoints``, ``sigma``, ``mask_agents``, ``threads``; Hydra overrides change them), and the
frames are synthetic play of the backend's frame size and rate, made here (a square gliding over
a table, a masked agent blob wandering about, in the human's and the robot's video), so nothing
is simulated or downloaded. What a step costs does not depend on what the frames show. Per
``--device`` (``perception.device``), one short training of ``--warmup`` steps warms it up (CUDA
context, kernels, allocator), then a training of ``--steps`` steps is timed with
:class:`~viptl.perception.training.TransporterTraining`'s own clock (the optimisation loop, pair
sampling included, without building the sampler); it prints steps/s and ms/step, and the seconds
the default ``perception.steps`` would take at that rate. A CPU training pinned to one thread on a
machine with two cores or more runs the model's two branches on two threads
(:mod:`viptl.perception.step`; the same weights), and its row says so.
"""

from __future__ import annotations

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from benchmarks.cli import BenchmarkParser
from benchmarks.compose import compose
from viptl.core.allocator import keep_freed_memory
from viptl.core.types import Video
from viptl.data.play import PlayData
from viptl.perception.step import side_by_side_fits


def synthetic_play(embodiment: str, n_frames: int, size: int, fps: float, seed: int) -> PlayData:
    """(n_frames, size, size, 3) frames of a square on a circle and a masked agent blob, in episodes of 50 frames."""
    rng = np.random.default_rng(seed)
    frames = np.empty((n_frames, size, size, 3), np.uint8)
    frames[:] = (90, 90, 110)
    masks = np.zeros((n_frames, size, size), bool)
    side, blob = max(2, size // 10), max(2, size // 6)
    t = np.arange(n_frames) / 50.0
    centre = size / 2 + 0.3 * size * np.stack([np.cos(2 * np.pi * t), np.sin(2 * np.pi * t)], -1)
    agent = rng.integers(0, size - blob, size=(n_frames, 2))
    for i in range(n_frames):
        x, y = (centre[i] - side / 2).astype(int)
        frames[i, y : y + side, x : x + side] = (230, 40, 40)
        ax, ay = agent[i]
        frames[i, ay : ay + blob, ax : ax + blob] = (40, 220, 60)
        masks[i, ay : ay + blob, ax : ax + blob] = True
    return PlayData(
        video=Video(frames=frames, fps=fps, agent_masks=masks), embodiment=embodiment, episode=np.arange(n_frames) // 50
    )


def measure(perception: dict, device: str, play: list[PlayData], steps: int, warmup: int) -> dict:
    """Steps/s of ``steps`` training steps on ``device``, after a ``warmup``-step training there."""
    settings = {**perception, "device": device}
    if warmup > 0:
        instantiate(OmegaConf.create({**settings, "steps": warmup})).train(play, progress=False)
    training = instantiate(OmegaConf.create({**settings, "steps": steps}))
    _, report = training.train(play, progress=False)
    if training.torch_device.type == "cuda":
        name = torch.cuda.get_device_name(training.torch_device)
    else:
        name = f"CPU, {training.threads or torch.get_num_threads()} torch thread(s)"
        if side_by_side_fits(training.torch_device, training.threads):
            name += ", the two branches side by side"
    return {
        "device": str(training.torch_device),
        "name": name,
        "steps_per_s": steps / report.seconds,
        "ms_per_step": 1000 * report.seconds / steps,
        "final_loss": report.final_loss,
    }


def main() -> None:
    parser = BenchmarkParser(__doc__)
    parser.add_argument("--steps", type=int, default=30, help="timed training steps per device")
    parser.add_argument("--warmup", type=int, default=3, help="steps of the untimed warm-up training per device")
    parser.add_device(nargs="+")
    parser.add_argument("--frames", type=int, default=300, help="synthetic play frames per embodiment")
    args = parser.parse_args()
    keep_freed_memory()  # as a run's process does (viptl.run.experiment.run)
    if args.steps < 1 or args.warmup < 0:
        parser.error("--steps must be >= 1 and --warmup >= 0")

    cfg = compose(args.overrides)
    perception = OmegaConf.to_container(cfg.perception, resolve=True)
    size, fps = int(cfg.backend.image_size), float(cfg.backend.fps)
    play = [synthetic_play(e, args.frames, size, fps, seed=k) for k, e in enumerate(perception["embodiments"])]

    print(
        f"Keypoint training: {perception['image_size']} px, batch {perception['batch_size']}, "
        f"{perception['n_keypoints']} keypoints, {'+'.join(perception['embodiments'])} play of {args.frames} frames at "
        f"{size} px; {args.steps} timed steps after {args.warmup} warm-up steps; torch {torch.__version__}"
    )
    print(f"| device | what | steps/s | ms/step | {perception['steps']} steps (perception.steps), s |")
    print("|---|---|---|---|---|")
    for device in args.device:
        m = measure(perception, device, play, args.steps, args.warmup)
        print(
            f"| {m['device']} | {m['name']} | {m['steps_per_s']:.2f} | {m['ms_per_step']:.1f} | "
            f"{perception['steps'] * m['ms_per_step'] / 1000:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
