"""The human demonstration: generated in simulation, or read from a video file.

A generated demo is the human hand performing the task's exemplary motion the way a person
would: at its own speed, starting at another point of the cycle, with a little hand jitter, for
``n_periods`` periods. The true number of periods, the speed and the starting phase are stored
with it as ground truth for evaluation, tests and benchmarks; no method may read them (methods
estimate the periods from the frames). From them :meth:`Demo.exemplary_trajectory` gives the
demo's exemplary trajectory tau_E: what the demonstrator did, without its jitter, which the
evaluation score compares every execution with (``viptl.score``).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from viptl.backends.base import Backend
from viptl.core.types import Trajectory, Video
from viptl.data.video import MIN_FRAMES, read_video
from viptl.tasks.base import Task

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Demo:
    """A human demonstration video.

    Attributes:
        video: the frames (and agent masks, when simulated).
        source: "generated" or the path of the video file.
        true_periods: ground-truth number of periods (generated demos only); hidden from methods.
        speed: the demonstrator's speed relative to the task's nominal period (generated only).
        phase_s: where in the task's cycle the demo starts, seconds of the task's exemplary
            motion (``task.exemplary_motion(phase_s + speed * t)`` at demo time t; generated only).
    """

    video: Video
    source: str
    true_periods: int | None = None
    speed: float | None = None
    phase_s: float | None = None

    @property
    def has_exemplary(self) -> bool:
        """True when the demo's exemplary trajectory is known (a generated demo), so executions can be scored."""
        return self.true_periods is not None and self.speed is not None and self.phase_s is not None

    def exemplary_trajectory(self, task: Task, dt: float) -> Trajectory | None:
        """tau_E, the demonstrator's own motion without its jitter, for the demo's true periods (evaluation only).

        ``task.exemplary_motion(phase_s + speed * t)`` for demo time t in [0, true_periods *
        period_s / speed], sampled every ``dt`` seconds of demo time and clipped to the
        workspace, exactly as the hand's reference was made before its jitter was added. The
        score compares it with an execution by fraction of progress (``viptl.score``), so the
        robot may take its own time per period. None for a demo read from a file (nothing is
        known of what its demonstrator did): its executions have no score.

        Returns:
            Positions (T, 3) in metres every ``dt`` seconds, or None.
        """
        if not self.has_exemplary:
            return None
        if dt <= 0:
            raise ValueError(f"dt must be positive (seconds), got {dt}.")
        duration = self.true_periods * task.period_s / self.speed
        t = np.arange(int(round(duration / dt)) + 1) * dt
        return Trajectory(positions=task.workspace.clip(task.exemplary_motion(self.speed * t + self.phase_s)), dt=dt)

    def save(self, path) -> None:
        """Write to a compressed ``.npz`` (frames, masks when known, metadata)."""
        arrays = {"frames": self.video.frames, "fps": np.array(self.video.fps), "source": np.array(self.source)}
        if self.video.agent_masks is not None:
            arrays["masks"] = self.video.agent_masks
        if self.true_periods is not None:
            arrays["true_periods"] = np.array(self.true_periods)
            arrays["speed"] = np.array(self.speed)
        if self.phase_s is not None:
            arrays["phase_s"] = np.array(self.phase_s)
        with open(path, "wb") as f:
            np.savez_compressed(f, **arrays)

    @classmethod
    def load(cls, path) -> "Demo":
        with np.load(path, allow_pickle=False) as d:
            masks = d["masks"] if "masks" in d.files else None
            video = Video(frames=d["frames"], fps=float(d["fps"]), agent_masks=masks)
            periods = int(d["true_periods"]) if "true_periods" in d.files else None
            speed = float(d["speed"]) if "speed" in d.files else None
            phase = float(d["phase_s"]) if "phase_s" in d.files else None
            return cls(video=video, source=str(d["source"]), true_periods=periods, speed=speed, phase_s=phase)


class DemoSource:
    """Where the demonstration comes from: a video file, or the simulated human.

    Args:
        path: a video file (mp4, avi; anything OpenCV reads). None generates the demo in the
            simulator with the human hand.
        n_periods: periods the generated human performs (>= 2); None uses the task's n_periods.
        speed_range: the human's speed is drawn uniformly from this range (1 = the task's period).
        phase_range: the demo starts this fraction of a period into the cycle, drawn uniformly.
        jitter_m: amplitude of the smooth hand jitter, metres (per axis).
        jitter_hz: highest frequency of the jitter, Hz.
        seed: seed of the demonstrator's variation (independent of the experiment seed, so
            every optimizer and seed of a sweep sees the same demo).
        dt: sampling period of the hand's reference trajectory, seconds.
    """

    def __init__(
        self,
        path: str | None = None,
        n_periods: int | None = None,
        speed_range: tuple[float, float] = (0.85, 1.15),
        phase_range: tuple[float, float] = (0.0, 0.25),
        jitter_m: float = 0.003,
        jitter_hz: float = 2.0,
        seed: int = 0,
        dt: float = 0.01,
    ) -> None:
        if n_periods is not None and n_periods < 2:
            raise ValueError(f"A demonstration must show at least 2 periods, got demo.n_periods={n_periods}.")
        lo, hi = speed_range
        if not 0 < lo <= hi:
            raise ValueError(f"demo.speed_range must satisfy 0 < low <= high, got {list(speed_range)}.")
        if not 0 <= phase_range[0] <= phase_range[1] <= 1:
            raise ValueError(f"demo.phase_range must lie in [0, 1], got {list(phase_range)}.")
        if jitter_m < 0 or jitter_hz <= 0 or dt <= 0:
            raise ValueError("demo.jitter_m must be >= 0, demo.jitter_hz and demo.dt > 0.")
        self.path = path
        self.n_periods = n_periods
        self.speed_range = (float(lo), float(hi))
        self.phase_range = (float(phase_range[0]), float(phase_range[1]))
        self.jitter_m = float(jitter_m)
        self.jitter_hz = float(jitter_hz)
        self.seed = int(seed)
        self.dt = float(dt)

    def human_trajectory(self, task: Task, rng: np.random.Generator) -> tuple[Trajectory, int, float, float]:
        """The hand's reference: (trajectory, true number of periods, speed, starting phase in seconds)."""
        n_periods = self.n_periods or task.n_periods
        if n_periods < 2:
            raise ValueError(f"A demonstration must show at least 2 periods; the task has n_periods={n_periods}.")
        speed = rng.uniform(*self.speed_range)
        phase = rng.uniform(*self.phase_range) * task.period_s
        duration = n_periods * task.period_s / speed
        t = np.arange(int(round(duration / self.dt)) + 1) * self.dt
        positions = task.exemplary_motion(speed * t + phase)
        positions = positions + self._jitter(t, rng)
        return Trajectory(positions=task.workspace.clip(positions), dt=self.dt), n_periods, speed, phase

    def _jitter(self, t: np.ndarray, rng: np.random.Generator, n_components: int = 6) -> np.ndarray:
        """Smooth jitter (T, 3): a sum of random low-frequency sinusoids of amplitude ~jitter_m."""
        if self.jitter_m == 0:
            return np.zeros((len(t), 3))
        freqs = rng.uniform(0.2, self.jitter_hz, size=(n_components, 3))
        phases = rng.uniform(0, 2 * np.pi, size=(n_components, 3))
        amps = self.jitter_m / np.sqrt(n_components / 2)
        return amps * np.sin(2 * np.pi * freqs[None] * t[:, None, None] + phases[None]).sum(axis=1)

    def load(self, task: Task, backend_factory: Callable[..., Backend], image_size: int) -> Demo:
        """The demo: read from ``path``, or performed by the simulated human.

        Args:
            task: the task demonstrated.
            backend_factory: builds a backend for the task with ``embodiment="human"``.
            image_size: frame size in pixels for videos read from files.
        """
        if self.path:
            video = read_video(self.path, image_size=image_size, min_frames=MIN_FRAMES)
            log.info("demo: %d frames at %.1f fps from %s", len(video), video.fps, self.path)
            return Demo(video=video, source=str(self.path))
        rng = np.random.default_rng(self.seed)
        trajectory, n_periods, speed, phase = self.human_trajectory(task, rng)
        with backend_factory(task=task, embodiment="human") as backend:
            rollout = backend.execute(trajectory)
        if len(rollout.frames) < MIN_FRAMES:
            raise ValueError(f"The generated demo has only {len(rollout.frames)} frames; raise backend.fps.")
        video = Video(frames=rollout.frames, fps=backend.fps, agent_masks=rollout.agent_masks)
        log.info(
            "demo: generated, %d periods at speed %.2f from phase %.3f, %d frames at %.1f fps",
            n_periods,
            speed,
            phase / task.period_s,
            len(video),
            video.fps,
        )
        return Demo(video=video, source="generated", true_periods=n_periods, speed=speed, phase_s=phase)
