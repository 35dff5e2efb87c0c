"""The Kinova Gen3 backend: Cartesian twists streamed at a fixed rate with feedback on the tool pose.

``backend=kinova`` drives the arm through the episode API of :mod:`viptl.backends.base`, so
every method (the searches' open-loop trajectories, MBIL's closed loop) runs on it unchanged:

* :meth:`KinovaBackend.begin_episode` refuses a start outside the workspace box, moves there at
  ``move_speed`` (the same loop, a lower speed cap), holds still for ``settle_s`` and takes the
  first frame: t = 0.
* :meth:`KinovaBackend.step` is one control period of ``1 / control_hz`` s toward the target:
  the command is ``v = (target - previous target) / dt + feedback_gain * (previous target -
  measured position)`` (feed-forward of the reference plus a proportional correction of the
  tracking error; with no latency the error decays by ``1 - feedback_gain * dt`` per period),
  passed through the safety layer (:mod:`viptl.backends.kinova.safety`: box, speed,
  acceleration), sent, and the loop waits for the period's end and reads the feedback; a camera
  frame is taken every ``1 / fps`` s.
* :meth:`KinovaBackend.end_episode` stops the arm.
* :meth:`KinovaBackend.execute` first checks the whole reference against the box and refuses it
  before any motion if it leaves it.

**Watchdog.** The arm keeps the last twist until told otherwise, so the loop checks itself at
every period: if the feedback did not advance since the previous period (stalled for more than
``feedback_timeout_s``, default one period) or a period started more than ``max_lateness_s``
after its time (default half a period: the caller was too slow), the arm is stopped and
:class:`WatchdogError` raised. A real arm also gets a background thread that stops it when no
period has been commanded for ``max_lateness_s`` beyond the period (a hung process). Any
exception or Ctrl-C inside an episode stops the arm; :meth:`close` (the end of a run, ``with``)
stops it and closes the session.

**Arms.** ``arm=kortex`` is the real Gen3 (:mod:`viptl.backends.kinova.kortex`, needs Kinova's
``kortex_api`` wheel) with the RealSense D435 (:mod:`viptl.backends.kinova.camera`), whose agent
mask is what stands more than ``robot_mask_height_m`` above the table (``table_depth``).
``arm=sim`` is the dry-run mode: the task's MuJoCo scene stands in for the arm and the camera
(:class:`~viptl.backends.kinova.simulated.MujocoArm`, with ``sim_latency_s`` and ``sim_noise_m``),
so a full run goes through this control loop and writes the same run folder as a MuJoCo run.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field

import numpy as np

from viptl.backends.base import Backend, EpisodeLog, Observation, control_reference
from viptl.backends.kinova.arm import Arm, ToolPose
from viptl.backends.kinova.safety import SafetyLimits, UnsafeTrajectory
from viptl.core.types import Rollout, Trajectory

log = logging.getLogger(__name__)

ARMS = ("kortex", "sim")


class WatchdogError(RuntimeError):
    """The control loop lost its timing or its feedback; the arm was stopped."""


@dataclass
class _Episode:
    """The control loop's state in an episode, beside what it records (``log``)."""

    log: EpisodeLog
    t0: float
    pose: ToolPose
    previous_target: np.ndarray
    command: np.ndarray = field(default_factory=lambda: np.zeros(3))


class _BackgroundWatchdog:
    """Stops a real arm when no control period has been commanded for ``timeout_s`` (a hung caller)."""

    def __init__(self, arm: Arm, timeout_s: float) -> None:
        self.arm, self.timeout_s = arm, timeout_s
        self.tripped = False
        self._last = arm.now()
        self._active = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="kinova-watchdog", daemon=True)
        self._thread.start()

    def kick(self, active: bool = True) -> None:
        with self._lock:
            self._last, self._active = self.arm.now(), active

    def _run(self) -> None:
        while not self._stop.wait(self.timeout_s / 4):
            with self._lock:
                late = self._active and self.arm.now() - self._last > self.timeout_s
            if late:
                self.arm.stop()
                with self._lock:
                    self.tripped, self._active = True, False
                log.error("watchdog: no control period for %.3f s; the arm was stopped", self.timeout_s)

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=1.0)


class KinovaBackend(Backend):
    """Kinova Gen3 (or its dry-run stand-in) under Cartesian velocity control; see the module docstring.

    Args:
        task: the task (its workspace is the default box, its home the rest position).
        arm: "kortex" (the real arm) or "sim" (dry run: the task's MuJoCo scene).
        address: the arm's IP address (``kortex``).
        port: its TCP port (10000).
        username: the session's user; None: ``$VIPTL_KINOVA_USERNAME``, else Kinova's default. The
            password is read only from ``$VIPTL_KINOVA_PASSWORD`` (never a config key: the config is
            written to the run folder).
        control_hz: twists per second (the Gen3 servos single-level twists at about 40 Hz).
        max_speed: the safety layer's speed bound, m/s.
        max_accel: the safety layer's acceleration bound, m/s^2.
        workspace_low, workspace_high: (3,) corners of the box in the base frame, metres; None: the
            task's workspace. Calibrate them to the table (README: "Real robot").
        feedback_gain: the proportional gain on the tracking error, 1/s.
        move_speed: speed cap while moving to an episode's start, m/s.
        start_tolerance_m: how close to the start the move must get, m.
        move_timeout_s: the move to the start fails after this long, s.
        settle_s: time held still at the start before t = 0, s.
        feedback_timeout_s: feedback older than this stops the arm, s; None: one control period.
        max_lateness_s: a period starting later than this stops the arm, s; None: half a period.
        fps: camera frames per second recorded in an episode.
        image_size: side of the square frames, pixels.
        render: take frames (False: positions only).
        embodiment: "robot"; "human" only with ``arm=sim`` (a simulated hand for play and demos).
        camera_serial: the RealSense's serial number (None: the first camera).
        table_depth: the empty table's depth for the robot mask: metres (a camera looking straight
            down) or the path of a ``.npy`` depth image from the calibration (``python -m viptl.cli.record
            table``); needed with ``arm=kortex`` and rendering.
        robot_mask_height_m: what stands higher than this above the table is masked as the robot, m.
        camera_extrinsics: path of a ``.npy`` 4 x 4 transform from the base frame to the camera
            frame (hand-eye calibration); with ``robot_mask_radius_px``, the robot mask is kept only
            within that radius of the tool's projection (the known arm pose); None: depth alone.
        robot_mask_radius_px: the radius of that disc, pixels of the square frame.
        sim_latency_s: ``arm=sim``: delay from a twist to its effect, s.
        sim_noise_m: ``arm=sim``: feedback noise per axis, m.
    """

    def __init__(
        self,
        task,
        arm: str = "kortex",
        address: str = "192.168.1.10",
        port: int = 10000,
        username: str | None = None,
        control_hz: float = 40.0,
        max_speed: float = 0.5,
        max_accel: float = 5.0,
        workspace_low: list[float] | None = None,
        workspace_high: list[float] | None = None,
        feedback_gain: float = 10.0,
        move_speed: float = 0.1,
        start_tolerance_m: float = 0.003,
        move_timeout_s: float = 30.0,
        settle_s: float = 0.3,
        feedback_timeout_s: float | None = None,
        max_lateness_s: float | None = None,
        fps: float = 10.0,
        image_size: int = 96,
        render: bool = True,
        embodiment: str = "robot",
        camera_serial: str | None = None,
        table_depth: float | str | None = None,
        robot_mask_height_m: float = 0.03,
        camera_extrinsics: str | None = None,
        robot_mask_radius_px: float | None = None,
        sim_latency_s: float = 0.02,
        sim_noise_m: float = 0.0005,
        _arm: Arm | None = None,
    ) -> None:
        if arm not in ARMS:
            raise ValueError(f"backend.arm must be one of {ARMS} ('sim' is the dry run), got {arm!r}.")
        if not (
            control_hz > 0
            and fps > 0
            and feedback_gain >= 0
            and move_speed > 0
            and settle_s >= 0
            and move_timeout_s > 0
        ):
            raise ValueError(
                "backend: control_hz, fps, move_speed and move_timeout_s must be positive, feedback_gain and "
                f"settle_s >= 0; got {control_hz}, {fps}, {move_speed}, {move_timeout_s}, {feedback_gain}, {settle_s}."
            )
        if embodiment != "robot" and arm != "sim":
            raise ValueError(
                f"backend=kinova drives the robot; embodiment={embodiment!r} exists only in the dry run "
                "(backend.arm=sim). Human play and demos on the real setup are recorded: "
                "python -m viptl.cli.record play --agent human / demo."
            )
        self.task = task
        self.arm_kind = arm
        self.control_dt = 1.0 / float(control_hz)
        self.fps = float(fps)
        self.max_speed = float(max_speed)
        self.image_size = int(image_size)
        self.render = bool(render)
        low = task.workspace.low if workspace_low is None else workspace_low
        high = task.workspace.high if workspace_high is None else workspace_high
        self.limits = SafetyLimits(
            low=np.asarray(low, float), high=np.asarray(high, float), max_speed=max_speed, max_accel=max_accel
        )
        self.box = (self.limits.low, self.limits.high)
        self.feedback_gain = float(feedback_gain)
        self.move_speed = min(float(move_speed), self.max_speed)
        self.start_tolerance_m, self.move_timeout_s, self.settle_s = (
            float(start_tolerance_m),
            float(move_timeout_s),
            float(settle_s),
        )
        self.feedback_timeout_s = self.control_dt if feedback_timeout_s is None else float(feedback_timeout_s)
        self.max_lateness_s = 0.5 * self.control_dt if max_lateness_s is None else float(max_lateness_s)
        self._table_depth, self._robot_mask_height_m = table_depth, float(robot_mask_height_m)
        if (camera_extrinsics is None) != (robot_mask_radius_px is None):
            raise ValueError(
                "backend.camera_extrinsics and backend.robot_mask_radius_px go together (the disc around the "
                "tool's projection needs both), or leave both null."
            )
        self._extrinsics = None if camera_extrinsics is None else np.load(camera_extrinsics)
        if self._extrinsics is not None and self._extrinsics.shape != (4, 4):
            raise ValueError(f"backend.camera_extrinsics must hold a 4 x 4 transform, got {self._extrinsics.shape}.")
        self._mask_radius_px = robot_mask_radius_px
        self._camera = None
        if _arm is not None:
            self.arm = _arm
        elif arm == "sim":
            from viptl.backends.kinova.simulated import MujocoArm

            self.arm = MujocoArm(
                task, latency_s=sim_latency_s, noise_m=sim_noise_m, image_size=image_size, embodiment=embodiment
            )
        else:
            from viptl.backends.kinova.kortex import KortexArm

            self.arm = KortexArm(address=address, port=port, username=username)
            self.arm.connect()
            if self.render:
                self._camera = self._open_camera(camera_serial)
        self._watchdog = (
            _BackgroundWatchdog(self.arm, self.control_dt + self.max_lateness_s) if arm == "kortex" else None
        )
        self._episode: _Episode | None = None

    @staticmethod
    def check_config(section) -> None:
        """Refuse ``arm=kortex`` without Kinova's ``kortex_api`` installed, before the run builds anything."""
        if section.get("arm", "kortex") == "kortex":
            from viptl.backends.kinova.kortex import check_kortex_available

            check_kortex_available()

    @staticmethod
    def check_inputs(cfg) -> None:
        """On the real arm, the run's demo and play must be recordings: refuse a config that would
        generate them (by driving the arm for ten minutes of play, or a simulated hand that is not there)."""
        if cfg.backend.get("arm", "kortex") != "kortex":
            return
        if not str(cfg.play.get("_target_", "")).endswith("RecordedPlay"):
            raise ValueError(
                "backend=kinova with the real arm learns from recorded play: record it with "
                "`python -m viptl.cli.record play --agent robot|human ...` and set play=recorded play.robot=<file> "
                "play.human=<file> (README: Real robot)."
            )
        if not cfg.demo.get("path"):
            raise ValueError(
                "backend=kinova with the real arm needs a recorded demo: "
                "`python -m viptl.cli.record demo --out demo.mp4 "
                "backend=kinova`, then demo.path=demo.mp4."
            )

    def _open_camera(self, serial: str | None):
        from viptl.backends.kinova.camera import RealSenseCamera

        if self._table_depth is None:
            raise ValueError(
                "backend.table_depth is needed for the robot mask with a real camera: the empty table's depth in "
                "metres, or the .npy of `python -m viptl.cli.record table`."
            )
        if isinstance(self._table_depth, str):
            self._table_depth = np.load(self._table_depth)
        camera = RealSenseCamera(image_size=self.image_size, serial=serial)
        camera.start()
        return camera

    # ---------------------------------------------------------------------------- sensing
    def _frame(self) -> tuple[np.ndarray, np.ndarray]:
        if hasattr(self.arm, "frame"):
            return self.arm.frame()
        from viptl.backends.kinova.camera import robot_mask

        shot = self._camera.read()
        near = {}
        if self._extrinsics is not None and self._episode is not None:  # only near the tool where the arm is known
            near = dict(
                tool_pixel=self._camera.project(self._episode.pose.position, self._extrinsics),
                radius_px=self._mask_radius_px,
            )
        return shot.rgb, robot_mask(shot.depth, self._table_depth, self._robot_mask_height_m, **near)

    def _read(self, previous: ToolPose | None) -> ToolPose:
        """The feedback; stops the arm and raises when it has not advanced (stalled) or is too old."""
        pose = self.arm.read_pose()
        stale = previous is not None and pose.stamp <= previous.stamp
        old = self.arm.now() - pose.stamp > self.feedback_timeout_s
        if stale or old or not np.all(np.isfinite(pose.position)):
            self.arm.stop()
            what = "did not advance for a control period" if stale else ("is too old" if old else "is not finite")
            raise WatchdogError(
                f"The arm's pose feedback {what} (last sample at {pose.stamp:.3f} s, now {self.arm.now():.3f} s); "
                "the arm was stopped. Check the connection to the arm."
            )
        return pose

    def _observe(self, episode: _Episode) -> Observation:
        frame_time = episode.log.frame_due() if self.render else None
        frame = self._frame() if frame_time is not None else None
        return episode.log.record(episode.pose.position, frame, frame_time)

    # ---------------------------------------------------------------------------- motion
    def _period(
        self, velocity: np.ndarray, previous: np.ndarray, pose: ToolPose, deadline: float, limits: SafetyLimits
    ) -> tuple[np.ndarray, ToolPose]:
        """Send one safe command, wait for the period's end, read the feedback: (command sent, new pose)."""
        late = self.arm.now() - (deadline - self.control_dt)
        if late > self.max_lateness_s or (self._watchdog is not None and self._watchdog.tripped):
            self.arm.stop()
            raise WatchdogError(
                f"A control period started {1000 * late:.0f} ms late (bound {1000 * self.max_lateness_s:.0f} ms); "
                "the arm was stopped. The caller between two steps was too slow."
            )
        command = limits.clip(velocity, previous, pose.position, self.control_dt)
        self.arm.send_twist(command)
        if self._watchdog is not None:
            self._watchdog.kick()
        self.arm.wait_until(deadline)
        return command, self._read(pose)

    def _move_to(self, start: np.ndarray) -> ToolPose:
        """Stream twists toward ``start`` at ``move_speed`` until within tolerance, then hold still ``settle_s``."""
        slow = SafetyLimits(self.limits.low, self.limits.high, self.move_speed, self.limits.max_accel)
        pose, command = self._read(None), np.zeros(3)
        t, began = self.arm.now(), self.arm.now()
        while np.linalg.norm(start - pose.position) > self.start_tolerance_m or np.linalg.norm(command) > 0.01:
            if self.arm.now() - began > self.move_timeout_s:
                self.arm.stop()
                raise RuntimeError(
                    f"The arm did not reach the start {np.round(start, 3).tolist()} m within {self.move_timeout_s} s "
                    f"(it is at {np.round(pose.position, 3).tolist()} m); it was stopped."
                )
            wanted = self.feedback_gain * (start - pose.position)
            t += self.control_dt
            command, pose = self._period(wanted, command, pose, t, slow)
        for _ in range(int(np.ceil(self.settle_s / self.control_dt))):
            t += self.control_dt
            command, pose = self._period(np.zeros(3), command, pose, t, slow)
        return pose

    def begin_episode(self, start: np.ndarray) -> Observation:
        start = np.array(start, dtype=float).reshape(-1)
        if start.shape != (3,) or not np.all(np.isfinite(start)):
            raise ValueError(f"begin_episode: start must be a finite (3,) position in metres, got {start}.")
        self.limits.check_trajectory(start[None], self.control_dt)
        if self._watchdog is not None and self._watchdog.tripped:  # a new episode starts from rest, the arm stopped
            log.warning("watchdog: the previous episode was stopped by the watchdog; starting a new one")
            self._watchdog.tripped = False
        try:
            if hasattr(self.arm, "reset"):
                self.arm.reset()
            initial = self.arm.object_state() if hasattr(self.arm, "object_state") else None
            pose = self._move_to(start)
        except BaseException:
            self.arm.stop()
            raise
        record = EpisodeLog(self.control_dt, self.fps, targets=[start], initial_state=initial)
        self._episode = _Episode(log=record, t0=self.arm.now(), pose=pose, previous_target=start)
        return self._observe(self._episode)

    def step(self, target: np.ndarray) -> Observation:
        episode = self._episode
        if episode is None:
            raise RuntimeError("step() before begin_episode(): an episode starts at a position.")
        target = np.array(target, dtype=float).reshape(-1)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            self.arm.stop()
            raise ValueError(
                f"step: target must be a finite (3,) position in metres, got {target}; the arm was stopped."
            )
        target = np.clip(target, self.limits.low, self.limits.high)
        try:
            wanted = (target - episode.previous_target) / self.control_dt + self.feedback_gain * (
                episode.previous_target - episode.pose.position
            )
            deadline = episode.t0 + (episode.log.step + 1) * self.control_dt
            episode.command, episode.pose = self._period(wanted, episode.command, episode.pose, deadline, self.limits)
        except BaseException:
            self.arm.stop()
            self._episode = None
            raise
        episode.previous_target = target
        episode.log.targets.append(target)
        episode.log.step += 1
        return self._observe(episode)

    def end_episode(self) -> Rollout:
        episode = self._episode
        if episode is None:
            raise RuntimeError("end_episode() without an episode: call begin_episode() first.")
        self._episode = None
        self.arm.stop()
        if self._watchdog is not None:
            self._watchdog.kick(active=False)
        warnings = self.arm.instability_warnings() if hasattr(self.arm, "instability_warnings") else {}
        final = self.arm.object_state() if hasattr(self.arm, "object_state") else None
        return episode.log.rollout(self.image_size, warnings, final)

    def execute(self, trajectory: Trajectory) -> Rollout:
        """Refuse a reference that leaves the box (before any motion), then track it period by period."""
        self.limits.check_trajectory(control_reference(trajectory, self.control_dt), self.control_dt)
        return super().execute(trajectory)

    def close(self) -> None:
        try:
            self.arm.stop()
        finally:
            self._episode = None
            if self._watchdog is not None:
                self._watchdog.close()
            if self._camera is not None:
                self._camera.stop()
                self._camera = None
            self.arm.close()


__all__ = ["KinovaBackend", "UnsafeTrajectory", "WatchdogError"]
