"""Simulated arms behind the :class:`~viptl.backends.kinova.arm.Arm` interface, for dry runs and tests.

* :class:`KinematicArm`: a tool point that follows the commanded twist after a latency and a
  first-order velocity lag, with noisy feedback that can drop samples, stall or hang an RPC; it
  records the true position at every step, every command and every stop, so tests can check the
  safety layer and the watchdog against the truth. On its own clock by default (no waiting); with
  ``realtime=True`` it runs on the wall clock and sleeps like a real arm, for timing the control
  loop.
* :class:`MujocoArm` (``backend.arm=sim``): the task's MuJoCo scene, whose kinematic end effector
  follows the twists, with the scene's camera standing in for the RealSense. A run with it goes
  through the Kinova backend's control loop, safety layer and watchdog end to end, and writes
  the same run folder as a MuJoCo run.

On their own clock (``realtime = False``) both advance it in :meth:`wait_until` and never sleep, so
a dry run is as fast as the simulation.
"""

from __future__ import annotations

import threading
import time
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

    def next_change(self) -> float:
        """When the next pending twist takes effect (inf: none pending)."""
        return self._pending[0][0] if self._pending else np.inf

    def advance(self, t: float) -> None:
        while self._pending and self._pending[0][0] <= t + 1e-12:
            self.velocity = self._pending.popleft()[1]

    def stop(self) -> None:
        self._pending.clear()
        self.velocity = np.zeros(3)


class KinematicArm(Arm):
    """A tool point under velocity control: latency, first-order lag, noisy and faulty feedback, a recorded truth.

    The twist sent takes effect ``latency_s`` later; the tool's velocity follows the twist in effect
    with a first-order lag of time constant ``lag_s`` (dv/dt = (twist - v) / lag_s; 0: at once),
    integrated exactly between twist changes. :meth:`stop` sets the twist in effect to zero at once
    and drops the pending ones (the velocity still decays through the lag). A feedback sample is
    the true position plus Gaussian noise, stamped with the arm's clock and numbered by
    ``sequence``; a dropped or stalled sample repeats the previous one, ``sequence`` included.

    Args:
        start: (3,) initial position, metres.
        latency_s: delay between sending a twist and its effect, s.
        noise_m: standard deviation of the feedback's position noise per axis, m.
        noise_bound_m: the noise is clipped to +-this per axis, m (a bounded feedback error, as the
            safety layer's ``margin_m`` assumes); None: not clipped.
        dt: step of the recorded trace of true positions, s.
        lag_s: time constant of the velocity's first-order lag, s (0: none).
        drop_prob: probability that a feedback read repeats the previous sample (a dropped sample).
        stall_after_s: from this time on the feedback repeats its last sample (stamp and sequence
            included), as a stalled connection would; None: never.
        hang_send_after_s: the first :meth:`send_twist` at or after this time hangs (the RPC blocks)
            before it is delivered; None: never.
        hang_s: how long that call hangs, s of the arm's clock; None: until :meth:`release`. On the
            simulated clock a timed hang advances the clock (the arm keeps the previous twist meanwhile).
        realtime: run on the wall clock: :meth:`now` is ``time.monotonic() - epoch``, seconds since the arm was made,
            :meth:`wait_until` sleeps and the motion is integrated up to the wall clock on every call;
            thread-safe (a watchdog thread may :meth:`stop` while the control thread sends).
        seed: seed of the feedback noise and the drops.

    Attributes:
        sent: every twist delivered: (time, (3,) m/s).
        stops: the times :meth:`stop` was called.
        hangs: (start, end) times of each hung :meth:`send_twist`.
        epoch: ``time.monotonic()`` when the arm was made (its clock's zero in ``realtime`` mode).
    """

    realtime = False

    def __init__(
        self,
        start=(0.0, 0.0, 0.5),
        latency_s: float = 0.02,
        noise_m: float = 0.0005,
        noise_bound_m: float | None = None,
        dt: float = 0.001,
        lag_s: float = 0.0,
        drop_prob: float = 0.0,
        stall_after_s: float | None = None,
        hang_send_after_s: float | None = None,
        hang_s: float | None = None,
        realtime: bool = False,
        seed: int = 0,
    ) -> None:
        checks = {
            "noise_m": noise_m >= 0,
            "dt": dt > 0,
            "lag_s": lag_s >= 0,
            "drop_prob": 0 <= drop_prob < 1,
            "hang_s": hang_s is None or hang_s >= 0,
            "noise_bound_m": noise_bound_m is None or noise_bound_m >= 0,
        }
        bad = [name for name, ok in checks.items() if not ok]
        if bad:
            raise ValueError(
                f"KinematicArm: {', '.join(bad)} out of range (noise_m, noise_bound_m, lag_s, hang_s >= 0, dt > 0, "
                f"0 <= drop_prob < 1); got noise_m={noise_m}, dt={dt}, lag_s={lag_s}, drop_prob={drop_prob}, "
                f"hang_s={hang_s}."
            )
        self._x = np.array(start, dtype=float).reshape(3)
        self._v = np.zeros(3)
        self._twist = _TwistLatency(latency_s)
        self.noise_m, self.dt, self.lag_s, self.drop_prob = float(noise_m), float(dt), float(lag_s), float(drop_prob)
        self.noise_bound_m = noise_bound_m
        self.stall_after_s, self.hang_send_after_s, self.hang_s = stall_after_s, hang_send_after_s, hang_s
        self.realtime = bool(realtime)
        self._rng = np.random.default_rng(seed)
        self._drops = np.random.default_rng([seed, 1])
        self._lock = threading.RLock()
        self._released = threading.Event()
        self.epoch = time.monotonic()
        self._t = 0.0
        self._k = 0  # index of the last recorded step (time k * dt)
        self._trace_t: list[np.ndarray] = [np.zeros(1)]
        self._trace_x: list[np.ndarray] = [self._x[None].copy()]
        self._sequence = 0
        self._last: ToolPose | None = None
        self.sent: list[tuple[float, np.ndarray]] = []
        self.stops: list[float] = []
        self.hangs: list[tuple[float, float]] = []

    # ---------------------------------------------------------------------------- the motion
    def _clock(self) -> float:
        return time.monotonic() - self.epoch if self.realtime else self._t

    def _integrate(self, end: float) -> None:
        """Move from ``self._t`` to ``end`` under the twist in effect (no change in between), recording steps."""
        t0, u, tau = self._t, self._twist.velocity, self.lag_s
        first, last = self._k + 1, int(np.floor(end / self.dt + 1e-9))
        grid = np.arange(first, last + 1) * self.dt
        grid = grid[grid > t0]
        s = np.append(grid, end) - t0
        if tau > 0:
            decay = np.exp(-s / tau)
            x = self._x + np.outer(s, u) + np.outer(tau * (1.0 - decay), self._v - u)
            self._v = u + (self._v - u) * decay[-1]
        else:
            x = self._x + np.outer(s, u)
            self._v = u.copy()
        if len(grid):
            self._trace_t.append(grid)
            self._trace_x.append(x[:-1])
            self._k = last
        self._x, self._t = x[-1], float(end)

    def _advance(self, t: float) -> None:
        """Bring the motion up to time ``t`` of the arm's clock (nothing if it is there already)."""
        while True:
            self._twist.advance(self._t)
            if self._t >= t - 1e-12:
                return
            self._integrate(min(t, self._twist.next_change()))

    def now(self) -> float:
        return self._clock()

    def wait_until(self, t: float) -> None:
        if self.realtime:
            while (delay := t - self._clock()) > 0:
                time.sleep(delay)
        with self._lock:
            self._advance(max(t, self._clock()) if self.realtime else t)

    # ---------------------------------------------------------------------------- the interface
    def send_twist(self, linear: np.ndarray) -> None:
        with self._lock:
            self._advance(self._clock())
            due = self.hang_send_after_s is not None and self._t >= self.hang_send_after_s
            if due:
                self.hang_send_after_s = None  # one hang
        if due:
            self._hang()
        linear = np.array(linear, dtype=float).reshape(3)
        with self._lock:
            self._advance(self._clock())
            self.sent.append((self._t, linear))
            self._twist.send(self._t, linear)

    def _hang(self) -> None:
        began = self._clock()
        if self.hang_s is None:
            self._released.wait()
        elif self.realtime:
            self._released.wait(self.hang_s)
        else:
            with self._lock:
                self._advance(self._t + self.hang_s)
        self.hangs.append((began, self._clock()))

    def release(self) -> None:
        """End a hung :meth:`send_twist` (its twist is then delivered)."""
        self._released.set()

    def read_pose(self) -> ToolPose:
        with self._lock:
            self._advance(self._clock())
            if self._last is not None:
                stalled = self.stall_after_s is not None and self._t >= self.stall_after_s
                if stalled or (self.drop_prob > 0 and self._drops.random() < self.drop_prob):
                    return self._last
            noise = self._rng.normal(0.0, self.noise_m, 3) if self.noise_m > 0 else np.zeros(3)
            if self.noise_bound_m is not None:
                noise = np.clip(noise, -self.noise_bound_m, self.noise_bound_m)
            self._sequence += 1
            self._last = ToolPose(position=self._x + noise, stamp=self._t, sequence=self._sequence)
            return self._last

    def stop(self) -> None:
        with self._lock:
            self._advance(self._clock())
            self.stops.append(self._t)
            self._twist.stop()

    # ---------------------------------------------------------------------------- the truth
    @property
    def position(self) -> np.ndarray:
        """(3,) the tool's true position now, m."""
        with self._lock:
            self._advance(self._clock())
            return self._x.copy()

    @property
    def velocity(self) -> np.ndarray:
        """(3,) the twist in effect now (sent, past its latency), m/s."""
        with self._lock:
            self._advance(self._clock())
            return self._twist.velocity.copy()

    @property
    def tool_velocity(self) -> np.ndarray:
        """(3,) the tool's true velocity now (the twist in effect through the lag), m/s."""
        with self._lock:
            self._advance(self._clock())
            return self._v.copy()

    def trace(self) -> tuple[np.ndarray, np.ndarray]:
        """The true positions recorded so far: times (N,) s, every ``dt`` from 0, and positions (N, 3) m."""
        with self._lock:
            self._advance(self._clock())
            times, positions = np.concatenate(self._trace_t), np.concatenate(self._trace_x)
            self._trace_t, self._trace_x = [times], [positions]
            return times.copy(), positions.copy()

    def commands(self) -> tuple[np.ndarray, np.ndarray]:
        """Every twist delivered: times (M,) s and velocities (M, 3) m/s (stops not included: see ``stops``)."""
        with self._lock:
            if not self.sent:
                return np.zeros(0), np.zeros((0, 3))
            return np.array([t for t, _ in self.sent]), np.array([v for _, v in self.sent])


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

    realtime = False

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
        self._sequence = 0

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
        self._sequence += 1
        return ToolPose(position=self.scene.physics.ee_position + noise, stamp=self._t, sequence=self._sequence)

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
