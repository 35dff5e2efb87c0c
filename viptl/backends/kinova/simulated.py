"""Simulated arms behind the :class:`~viptl.backends.kinova.arm.Arm` interface, for dry runs and tests.

* :class:`KinematicArm`: a point that follows the commanded twist after a latency, with noisy
  feedback, on its own clock (no waiting); it can be told to stall its feedback, to test the
  watchdog.
* :class:`MujocoArm` (``backend.arm=sim``): the task's MuJoCo scene, whose kinematic end effector
  follows the twists, with the scene's camera standing in for the RealSense. A run with it goes
  through the Kinova backend's control loop, safety layer and watchdog end to end, and writes
  the same run folder as a MuJoCo run.

Both advance a simulated clock in :meth:`wait_until` (they never sleep), so a dry run is as fast
as the simulation.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from viptl.backends.kinova.arm import Arm, ToolPose


class _TwistLatency:
    """Twists take effect ``latency_s`` after they are sent (a queue on the simulated clock)."""

    def __init__(self, latency_s: float) -> None:
        if not latency_s >= 0:
            raise ValueError(f"latency_s must be >= 0, got {latency_s}.")
        self.latency_s = float(latency_s)
        self._pending: deque[tuple[float, np.ndarray]] = deque()
        self.velocity = np.zeros(3)

    def send(self, t: float, linear: np.ndarray) -> None:
        self._pending.append((t + self.latency_s, np.array(linear, dtype=float)))

    def advance(self, t: float) -> None:
        while self._pending and self._pending[0][0] <= t + 1e-12:
            self.velocity = self._pending.popleft()[1]

    def stop(self) -> None:
        self._pending.clear()
        self.velocity = np.zeros(3)


class KinematicArm(Arm):
    """A kinematic tool point under velocity control, simulated in steps of ``dt`` seconds.

    Args:
        start: (3,) initial position, metres.
        latency_s: delay between sending a twist and its effect, s.
        noise_m: standard deviation of the feedback's position noise per axis, m.
        dt: integration step, s.
        stall_after_s: from this time on the feedback repeats its last sample (stamp included), as
            a stalled connection would; None: never.
        seed: seed of the feedback noise.
    """

    def __init__(
        self,
        start=(0.0, 0.0, 0.5),
        latency_s: float = 0.02,
        noise_m: float = 0.0005,
        dt: float = 0.001,
        stall_after_s: float | None = None,
        seed: int = 0,
    ) -> None:
        self.position = np.array(start, dtype=float)
        self._twist = _TwistLatency(latency_s)
        self.noise_m, self.dt = float(noise_m), float(dt)
        self.stall_after_s = stall_after_s
        self._rng = np.random.default_rng(seed)
        self._t = 0.0
        self._last: ToolPose | None = None
        self.sent: list[tuple[float, np.ndarray]] = []  # every twist sent: (time, m/s)
        self.stops: list[float] = []  # when stop() was called

    def now(self) -> float:
        return self._t

    def wait_until(self, t: float) -> None:
        while self._t < t - 1e-12:
            step = min(self.dt, t - self._t)
            self._twist.advance(self._t)
            self.position = self.position + self._twist.velocity * step
            self._t += step

    def send_twist(self, linear: np.ndarray) -> None:
        self.sent.append((self._t, np.array(linear, dtype=float)))
        self._twist.send(self._t, linear)

    def read_pose(self) -> ToolPose:
        if self._last is not None and self.stall_after_s is not None and self._t >= self.stall_after_s:
            return self._last
        noise = self._rng.normal(0.0, self.noise_m, 3) if self.noise_m > 0 else np.zeros(3)
        self._last = ToolPose(position=self.position + noise, stamp=self._t)
        return self._last

    def stop(self) -> None:
        self.stops.append(self._t)
        self._twist.stop()

    @property
    def velocity(self) -> np.ndarray:
        """The twist in effect now, m/s."""
        return self._twist.velocity.copy()


class MujocoArm(Arm):
    """The task's MuJoCo scene driven by twists: the dry-run arm and camera of ``backend=kinova backend.arm=sim``.

    Args:
        task: the task whose scene is simulated.
        latency_s: delay between a twist and its effect, s.
        noise_m: feedback position noise per axis, m.
        image_size: side of the rendered frames, pixels.
        embodiment: "robot" (a gripper) or "human" (a hand), as for the MuJoCo backend.
        seed: seed of the feedback noise.
    """

    def __init__(
        self,
        task,
        latency_s: float = 0.02,
        noise_m: float = 0.0005,
        image_size: int = 96,
        embodiment: str = "robot",
        seed: int = 0,
    ) -> None:
        from viptl.backends.mujoco import MujocoBackend

        self.task = task
        self.scene = MujocoBackend(task, image_size=image_size, embodiment=embodiment, render=True)
        self._twist = _TwistLatency(latency_s)
        self.noise_m = float(noise_m)
        self._rng = np.random.default_rng(seed)
        self._t = 0.0

    def reset(self) -> None:
        """Put the scene back in its initial state with the tool at the task's home (a simulated arm can)."""
        self.scene.reset()
        self._twist.stop()

    def now(self) -> float:
        return self._t

    def wait_until(self, t: float) -> None:
        physics, dt = self.scene.physics, self.scene.timestep
        while self._t < t - 1e-12:
            self._twist.advance(self._t)
            physics.ee_position = self.task.workspace.clip(physics.ee_position + self._twist.velocity * dt)
            physics.step()
            self._t += dt

    def send_twist(self, linear: np.ndarray) -> None:
        self._twist.send(self._t, linear)

    def read_pose(self) -> ToolPose:
        noise = self._rng.normal(0.0, self.noise_m, 3) if self.noise_m > 0 else np.zeros(3)
        return ToolPose(position=self.scene.physics.ee_position + noise, stamp=self._t)

    def stop(self) -> None:
        self._twist.stop()

    def frame(self) -> tuple[np.ndarray, np.ndarray]:
        """The scene camera's RGB (H, W, 3) uint8 and the agent mask (H, W) bool."""
        return self.scene.render_frame()

    def object_state(self) -> np.ndarray:
        """``task.object_state`` of the scene now (for ``task.effect``)."""
        return np.array(self.task.object_state(self.scene.physics), dtype=float, copy=True)

    def instability_warnings(self) -> dict[str, int]:
        return self.scene.physics.instability_warnings()

    def close(self) -> None:
        self.stop()
        self.scene.close()
