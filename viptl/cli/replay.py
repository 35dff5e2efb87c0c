"""Reuse a learned skill: execute a run's best rDMP with other periods, amplitude and speed.

    python -m viptl.cli.replay outputs/runs/<run> periods=6 amplitude=1.5 speed=0.5

No retraining: the run's ``best_policy.npz`` is rolled out with ``periods`` repetitions, its
oscillation scaled by ``amplitude`` about the moving centre (the drift per period is kept) and
its frequency multiplied by ``speed``, on the run's own task and backend (``config.yaml``).
The replay goes to ``<run>/replay_p<periods>_a<amplitude>_s<speed>/``: ``replay.mp4`` (the
task camera), ``replay.rrd`` (a Rerun recording: camera, paths as replayed and as learned,
tracking error over time; ``rerun replay.rrd``), ``trajectory.npz`` (reference and executed
end-effector positions, metres) and ``replay.json`` (the settings, duration, stability, the executed path's length,
the largest tracking error and how far the scaled reference leaves the workspace, where the backend clips it).
"""

from __future__ import annotations

import json
import logging
import sys
from pathlib import Path

import numpy as np

import viptl  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from viptl.core.types import Video
from viptl.data.video import write_video
from viptl.policy.skill import RhythmicSkill

log = logging.getLogger(__name__)

SETTINGS = {"periods": int, "amplitude": float, "speed": float}
USAGE = "usage: python -m viptl.cli.replay <run dir> [periods=N] [amplitude=A] [speed=S]"


def parse_settings(args: list[str]) -> dict:
    """``["periods=6", "speed=0.5"]`` -> ``{"periods": 6, "speed": 0.5}`` with clear errors."""
    out: dict = {}
    for arg in args:
        key, sep, value = arg.partition("=")
        if not sep or key not in SETTINGS:
            raise ValueError(f"Unknown replay setting '{arg}': use {', '.join(f'{k}=...' for k in SETTINGS)}.\n{USAGE}")
        try:
            out[key] = SETTINGS[key](value)
        except ValueError as err:
            raise ValueError(
                f"{key} must be {'an integer' if SETTINGS[key] is int else 'a number'}, got '{value}'."
            ) from err
    if out.get("periods", 1) < 1:
        raise ValueError(f"periods must be >= 1, got {out['periods']}.")
    if out.get("amplitude", 1.0) < 0 or out.get("speed", 1.0) <= 0:
        raise ValueError("amplitude must be >= 0 and speed > 0.")
    return out


def replay(run_dir: str | Path, periods: int | None = None, amplitude: float = 1.0, speed: float = 1.0) -> Path:
    """Execute the run's best skill with the given settings; returns the replay folder.

    Args:
        run_dir: a run folder holding ``config.yaml`` and ``best_policy.npz``.
        periods: repetitions (default: the number the run learned with).
        amplitude: scale of the oscillation (1 = as learned).
        speed: frequency multiplier (1 = as learned; 0.5 = half as fast, twice as long).
    """
    from hydra.utils import instantiate
    from omegaconf import OmegaConf

    run_dir = Path(run_dir)
    if (
        (run_dir / "config.yaml").is_file()
        and (run_dir / "episodes").is_dir()
        and not (run_dir / "best_policy.npz").exists()
    ):
        raise ValueError(
            f"{run_dir} is a closed-loop controller's run (optimizer=mbil): it learned no skill to replay, only its "
            "executions (recording.rrd, trials.csv; episodes/ holds what it observed). "
            "Replay works on policy-search runs."
        )
    for name in ("config.yaml", "best_policy.npz"):
        if not (run_dir / name).is_file():
            raise FileNotFoundError(
                f"{run_dir / name} does not exist: give the folder of a run (it holds config.yaml and best_policy.npz)."
            )
    cfg = OmegaConf.load(run_dir / "config.yaml")
    skill = RhythmicSkill.load(run_dir / "best_policy.npz")
    periods = skill.n_periods if periods is None else periods
    task = instantiate(cfg.task)
    trajectory = skill.trajectory(n_periods=periods, amplitude=amplitude, speed=speed)
    with instantiate(cfg.backend)(task=task) as backend:
        rollout = backend.execute(trajectory)
    out = run_dir / f"replay_p{periods}_a{amplitude:g}_s{speed:g}"
    out.mkdir(exist_ok=True)
    if len(rollout.frames):
        write_video(out / "replay.mp4", Video(frames=rollout.frames, fps=backend.fps))
    np.savez_compressed(
        out / "trajectory.npz", reference=trajectory.positions, executed=rollout.ee_positions, dt=trajectory.dt
    )
    path_m = float(np.linalg.norm(np.diff(rollout.ee_positions, axis=0), axis=1).sum())
    outside = float(np.abs(task.workspace.clip(trajectory.positions) - trajectory.positions).max())
    if outside > 1e-6:
        log.warning(
            "replay: the scaled reference leaves the task's workspace by up to %.1f mm; the backend keeps "
            "the end effector inside it, so the executed motion is clipped there",
            outside * 1000,
        )
    record = {
        "run": str(run_dir),
        "periods": periods,
        "amplitude": amplitude,
        "speed": speed,
        "period_s": skill.period_s / speed,
        "duration_s": trajectory.duration,
        "stable": rollout.stable,
        "frames": len(rollout.frames),
        "executed_path_m": path_m,
        "reference_outside_workspace_m": outside,
        "max_tracking_error_m": _max_error(rollout.ee_positions, trajectory.positions),
    }
    (out / "replay.json").write_text(json.dumps(record, indent=2))
    if (
        cfg.get("logger", {}).get("_target_", "").endswith("RerunRecorder")
    ):  # the run's logger=none records nothing here either
        from viptl.recording.rerun_recorder import record_replay

        learned = skill.trajectory()
        record_replay(
            out / "replay.rrd",
            trajectory.positions,
            rollout.ee_positions,
            trajectory.dt,
            rollout.frames,
            rollout.frame_times,
            learned.positions,
            skill.waypoints,
            record,
        )
    log.info("replay: %d periods x %.2f s, amplitude %g -> %s", periods, record["period_s"], amplitude, out)
    return out


def _max_error(executed: np.ndarray, reference: np.ndarray) -> float:
    """Largest per-axis deviation (m) of the executed positions from the reference over their common steps."""
    n = min(len(executed), len(reference))
    return float(np.abs(executed[:n] - reference[:n]).max())


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__.strip() + "\n\n" + USAGE)
        return 0 if argv else 2
    logging.basicConfig(level=logging.INFO, format="[%(asctime)s][%(name)s][%(levelname)s] - %(message)s")
    try:
        settings = parse_settings(argv[1:])
        out = replay(argv[0], **settings)
    except (ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
