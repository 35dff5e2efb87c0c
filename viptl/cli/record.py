"""Record the data a real-robot run learns from: a human demo, play data, the empty table.

    python -m viptl.cli.record demo  --seconds 20 --out demo.mp4            backend=kinova
    python -m viptl.cli.record play  --agent robot --minutes 10 --out play_robot.npz backend=kinova
    python -m viptl.cli.record play  --agent human --minutes 10 --out play_human.npz backend=kinova
    python -m viptl.cli.record table --out table_depth.npy                  backend=kinova

Trailing ``key=value`` arguments are config overrides, as for ``run.py`` (``task=rope``,
``backend.address=...``). What is written is what the simulator writes: a demo video that
``demo.path=`` reads, play files in the cached play's format that ``play=recorded
play.robot=... play.human=...`` reads, and the table's depth image for ``backend.table_depth=``.

* ``play --agent robot`` drives the arm with the task-agnostic random policy of ``play=random``
  (its motions inside the task's play region, which must lie inside the safety box), through the
  backend's safety layer, and stores every frame's end-effector position.
* ``play --agent human`` and ``demo`` film the person at the camera's frame rate ``backend.fps``
  (no masks: ``perception.human_masks=skin`` or ``mediapipe`` finds the hand).
* With ``backend.arm=sim`` (or ``backend=mujoco``) the simulated robot and hand act instead, so
  the tool can be tried without hardware.

A real demo has no hidden exemplary trajectory: runs on it record no score (the cells stay
empty), as for every demo read from a file.
"""

from __future__ import annotations

import argparse
import logging
import sys
import time
from datetime import datetime
from pathlib import Path

import numpy as np

log = logging.getLogger("viptl.cli.record")

CONF = Path(__file__).resolve().parents[2] / "conf"  # the repository's conf/, as run.py composes it


def compose(overrides: list[str]):
    """The run.py config with ``overrides`` (Hydra's compose API on ``conf/``)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir

    from viptl.run.config import register_configs

    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return hydra_compose(config_name="config", overrides=overrides)


def _real(cfg) -> bool:
    return str(cfg.backend._target_).endswith("KinovaBackend") and cfg.backend.get("arm") == "kortex"


def _camera(cfg):
    from viptl.backends.kinova.camera import RealSenseCamera

    return RealSenseCamera(image_size=int(cfg.backend.image_size), serial=cfg.backend.get("camera_serial"))


def film(camera, seconds: float, fps: float, clock=time.monotonic, sleep=time.sleep) -> np.ndarray:
    """(F, S, S, 3) uint8 RGB frames: one every ``1 / fps`` s for ``seconds`` (the camera's latest frame each time)."""
    if not (seconds > 0 and fps > 0):
        raise ValueError(f"Need seconds > 0 and fps > 0, got {seconds} and {fps}.")
    n = int(round(seconds * fps))
    frames, start = [], clock()
    for k in range(n):
        delay = start + k / fps - clock()
        if delay > 0:
            sleep(delay)
        frames.append(camera.read().rgb)
        if k % int(max(1, 10 * fps)) == 0:
            log.info("recording: %.0f of %.0f s", k / fps, seconds)
    return np.stack(frames)


def record_demo(cfg, out: Path, seconds: float) -> Path:
    from hydra.utils import instantiate

    from viptl.artifacts.chain import Artifacts
    from viptl.core.types import Video
    from viptl.data.video import write_video

    if _real(cfg):
        with _camera(cfg) as camera:
            log.info("demo: recording %.0f s; perform the task's motion now", seconds)
            frames = film(camera, seconds, float(cfg.backend.fps))
        write_video(out, Video(frames=frames, fps=float(cfg.backend.fps)))
    else:  # the simulated human demonstrates (what demo=human generates)
        task = instantiate(cfg.task)
        demo = Artifacts.from_config(cfg, task).demo()
        write_video(out, demo.video)
    return out


def record_play(cfg, out: Path, agent: str, minutes: float) -> Path:
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    from viptl.core.types import Video
    from viptl.data.play import PlayData

    if agent not in ("robot", "human"):
        raise ValueError(f"--agent must be robot or human, got {agent!r}.")
    if not minutes > 0:
        raise ValueError(f"--minutes must be positive, got {minutes}.")
    task = instantiate(cfg.task)
    if agent == "human" and _real(cfg):
        with _camera(cfg) as camera:
            log.info("play (human): recording %.1f min; interact with the objects at random", minutes)
            frames = film(camera, 60.0 * minutes, float(cfg.backend.fps))
        play = PlayData(
            video=Video(frames=frames, fps=float(cfg.backend.fps)),
            embodiment="human",
            episode=np.zeros(len(frames), dtype=np.int32),
        )
    else:
        settings = OmegaConf.to_container(cfg.play, resolve=True)
        if "duration_s" not in settings:
            raise ValueError("record play drives the random play policy: use play=random (the default).")
        settings["duration_s"] = 60.0 * minutes
        generator = instantiate(OmegaConf.create(settings))
        play = generator.generate(task, instantiate(cfg.backend), agent)
    play.save(out)
    return out


def record_table(cfg, out: Path, n_frames: int) -> Path:
    from viptl.backends.kinova.camera import calibrate_table

    if not _real(cfg):
        raise ValueError("record table calibrates a real camera: use backend=kinova (backend.arm=kortex).")
    with _camera(cfg) as camera:
        depth = calibrate_table(camera, n_frames=n_frames)
    np.save(out, depth)
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m viptl.cli.record", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="what", required=True)
    demo = sub.add_parser("demo", help="film a human demonstration")
    demo.add_argument("--seconds", type=float, default=20.0)
    play = sub.add_parser("play", help="record play data of the robot (random policy) or of a person")
    play.add_argument("--agent", choices=("robot", "human"), required=True)
    play.add_argument("--minutes", type=float, default=10.0)
    table = sub.add_parser("table", help="the empty table's depth, for the robot mask (backend.table_depth)")
    table.add_argument("--frames", type=int, default=30)
    for p in (demo, play, table):
        p.add_argument(
            "--out", type=Path, default=None, help="the file to write (default: outputs/recordings/<what>_<time>)"
        )
        p.add_argument("overrides", nargs="*", help="config overrides, e.g. backend=kinova task=rope")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    suffix = {"demo": ".mp4", "play": ".npz", "table": ".npy"}[args.what]
    name = args.what + (f"_{args.agent}" if args.what == "play" else "")
    out = args.out or Path("outputs/recordings") / f"{name}_{datetime.now():%Y-%m-%d_%H-%M-%S}{suffix}"
    if out.exists():
        print(f"error: {out} exists; give another --out (recordings are never overwritten)", file=sys.stderr)
        return 2
    if out.suffix != suffix:
        print(f"error: --out for {args.what} must end in {suffix}, got {out}", file=sys.stderr)
        return 2
    out.parent.mkdir(parents=True, exist_ok=True)
    try:
        cfg = compose(args.overrides)
        from hydra.utils import get_class

        get_class(cfg.backend._target_).check_config(cfg.backend)
        if args.what == "demo":
            written = record_demo(cfg, out, args.seconds)
        elif args.what == "play":
            written = record_play(cfg, out, args.agent, args.minutes)
        else:
            written = record_table(cfg, out, args.frames)
    except KeyboardInterrupt:
        print("interrupted: nothing was written", file=sys.stderr)
        return 130
    except (ValueError, ImportError, FileNotFoundError, RuntimeError, ConnectionError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(f"wrote {written}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
