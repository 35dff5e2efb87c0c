"""The Kinova Gen3 backend: Cartesian twists streamed at a fixed rate with feedback on the tool pose.

``backend=kinova`` drives the arm through the episode API of :mod:`viptl.backends.base`, so
every method (the searches' open-loop trajectories, MBIL's closed loop) runs on it unchanged. It
speaks the task frame to viptl and the robot's base frame to the arm (:mod:`.frame`):

* **Opening** (``with backend:``, the start of a run's trials; nothing connects before): the
  arm connects, says it is ready and has no fault (:meth:`~.arm.Arm.status`, read before any
  twist), gets the box and the speed bound set on itself (:meth:`~.arm.Arm.apply_limits`), and
  makes its **first motion**: from where it stands (which must be inside the box) straight to
  the task's home at ``home_speed``, after the user confirmed it (``confirm``).
* :meth:`KinovaBackend.begin_episode` refuses a start outside the box, moves there at
  ``move_speed``, holds still for ``settle_s`` and takes the first frame: t = 0.
* :meth:`KinovaBackend.step` is one control period of ``1 / control_hz`` s toward the target:
  ``v = (target - previous target) / dt + feedback_gain * (previous target - measured)``, passed
  through the safety layer (:mod:`.safety`: a box that holds under ``reaction_s`` of latency,
  speed, acceleration), sent; then the feedback is read (:mod:`.control`). On a real arm the
  periods run on their own thread and a frame is read from the camera's own thread, so nothing
  the caller does between steps delays a twist.
* :meth:`KinovaBackend.end_episode` stops the arm; :meth:`execute` first refuses a reference
  that leaves the box, before any motion.

**Stopping.** A period that starts late, feedback that has not advanced for
``feedback_timeout_s``, a camera that fails, a hung call (the background :mod:`.watchdog`) or any
exception stops the arm; :meth:`close` (the end of a run) stops it, removes the limits it set on
the arm and closes the session; a process that dies is stopped by the arm's own
connection-inactivity timeout (``connection_timeout_ms``).

**Arms.** ``arm=kortex`` is the real Gen3 (:mod:`.kortex`, Kinova's ``kortex_api``) with the
RealSense D435 (:mod:`.camera`). It refuses to start without its calibration:
``workspace_low``/``workspace_high`` (the box, base frame) and ``task_to_base`` (where the
task's coordinates are). ``arm=sim`` is the dry run: the task's MuJoCo scene stands in for the
arm and the camera (:class:`~.simulated.MujocoArm`), in the task frame, on a simulated clock.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import sys
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from viptl.backends.base import Backend, EpisodeLog, Observation, control_reference
from viptl.backends.kinova.arm import Arm, ToolPose
from viptl.backends.kinova.control import Controller, ControlThread, WatchdogError, _stop
from viptl.backends.kinova.frame import TaskFrame
from viptl.backends.kinova.safety import SafetyLimits, UnsafeTrajectory
from viptl.backends.kinova.watchdog import Watchdog
from viptl.core.types import Rollout, Trajectory

log = logging.getLogger(__name__)

ARMS = ("kortex", "sim")
CALIBRATION_KEYS = ("workspace_low", "workspace_high", "task_to_base")
"""What ``arm=kortex`` needs measured on the setup before it may move (docs/real_robot.md)."""


class ArmNotReady(RuntimeError):
    """The arm reported a state or a fault in which it must not move, or the user did not confirm."""


@dataclass
class _Episode:
    """The control loop's state in an episode, beside what it records (``log``, task frame)."""

    log: EpisodeLog
    t0: float
    pose: ToolPose
    previous_target: np.ndarray  # base frame
    command: np.ndarray = field(default_factory=lambda: np.zeros(3))
    thread: ControlThread | None = None


class KinovaBackend(Backend):
    """Kinova Gen3 (or its dry-run stand-in) under Cartesian velocity control; see the module docstring.

    Args:
        task: the task (its home is where the first motion goes; with ``arm=sim`` its workspace is the box).
        arm: "kortex" (the real arm) or "sim" (dry run: the task's MuJoCo scene).
        address: the arm's IP address (``kortex``).
        port: its TCP port (10000).
        username: the session's user; None: ``$VIPTL_KINOVA_USERNAME``, else Kinova's default. The
            password is read only from ``$VIPTL_KINOVA_PASSWORD`` (never a config key: the config is
            written to the run folder).
        control_hz: twists per second (the Gen3 servos single-level twists at about 40 Hz).
        max_speed: the tool's speed bound, m/s (also set on the arm as its twist soft limit).
        max_accel: the bound on how fast a command may change, m/s^2; also the deceleration the box's
            stopping distance assumes.
        workspace_low, workspace_high: (3,) corners of the safety box in the robot's base frame,
            metres; required with ``arm=kortex`` (measured on the setup); with ``arm=sim`` default the
            task's workspace grown by ``margin_m``.
        task_to_base: the task frame in the base frame: a 4 x 4 homogeneous matrix (16 numbers,
            row-major) or a ``.npy`` holding it; required with ``arm=kortex``; ``arm=sim``: identity.
        reaction_s: the longest time from a command to its full effect on the arm (command latency,
            the arm's velocity lag, feedback delay), s: what the box's stopping distance allows for.
        margin_m: the feedback noise the box allows for, m (the motion stays this far inside it).
        feedback_gain: the proportional gain on the tracking error, 1/s.
        move_speed: speed cap while moving to an episode's start, m/s.
        home_speed: speed cap of the first motion, from where the arm stands to the task's home, m/s.
        confirm: ask on the terminal before the real arm's first motion (``false``: do not ask;
            a run without a terminal needs it).
        start_tolerance_m: how close to the start the move must get, m.
        move_timeout_s: the move to the start fails after this long, s.
        settle_s: time held still at the start before t = 0, s.
        feedback_timeout_s: feedback that has not advanced for this long stops the arm, s; None:
            one and a half control periods.
        max_lateness_s: a period starting later than this stops the arm, s; None: half a period.
        rpc_timeout_ms: ``arm=kortex``: every call to the arm fails after this long, ms.
        connection_timeout_ms: ``arm=kortex``: the arm stops by itself when it has heard nothing from
            this process for this long (the session's connection-inactivity timeout), ms.
        fps: camera frames per second recorded in an episode.
        image_size: side of the square frames, pixels.
        render: take frames (False: positions only).
        embodiment: "robot"; "human" only with ``arm=sim`` (a simulated hand for play and demos).
        camera_serial: the RealSense's serial number (None: the first camera).
        table_depth: the empty table's depth for the robot mask: metres (a camera looking straight
            down) or the path of a ``.npy`` depth image from ``python -m viptl.cli.record table``;
            needed with ``arm=kortex`` and rendering.
        robot_mask_height_m: what stands higher than this above the table is masked as the robot, m.
        camera_extrinsics: path of a ``.npy`` 4 x 4 transform from the base frame to the camera
            frame (hand-eye calibration); with ``robot_mask_radius_px``, the robot mask is kept only
            within that radius of the tool's projection (the known arm pose); None: depth alone.
        robot_mask_radius_px: the radius of that disc, pixels of the square frame.
        max_frame_age_s: ``arm=kortex``: a camera frame older than this stops the arm, s.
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
        task_to_base: list[float] | str | None = None,
        reaction_s: float = 0.1,
        margin_m: float = 0.005,
        feedback_gain: float = 10.0,
        move_speed: float = 0.1,
        home_speed: float = 0.05,
        confirm: bool = True,
        start_tolerance_m: float = 0.003,
        move_timeout_s: float = 30.0,
        settle_s: float = 0.3,
        feedback_timeout_s: float | None = None,
        max_lateness_s: float | None = None,
        rpc_timeout_ms: int = 100,
        connection_timeout_ms: int = 200,
        fps: float = 10.0,
        image_size: int = 96,
        render: bool = True,
        embodiment: str = "robot",
        camera_serial: str | None = None,
        table_depth: float | str | None = None,
        robot_mask_height_m: float = 0.03,
        camera_extrinsics: str | None = None,
        robot_mask_radius_px: float | None = None,
        max_frame_age_s: float = 0.2,
        sim_latency_s: float = 0.02,
        sim_noise_m: float = 0.0005,
        _arm: Arm | None = None,
        _frames=None,
        _confirm: Callable[[str], bool] | None = None,
    ) -> None:
        if arm not in ARMS:
            raise ValueError(f"backend.arm must be one of {ARMS} ('sim' is the dry run), got {arm!r}.")
        positive = dict(
            control_hz=control_hz,
            fps=fps,
            move_speed=move_speed,
            home_speed=home_speed,
            move_timeout_s=move_timeout_s,
            max_frame_age_s=max_frame_age_s,
        )
        bad = [f"{k}={v}" for k, v in positive.items() if not v > 0]
        bad += [f"{k}={v}" for k, v in dict(feedback_gain=feedback_gain, settle_s=settle_s).items() if not v >= 0]
        if bad:
            raise ValueError(
                f"backend: {', '.join(bad)}: control_hz, fps, the speeds, move_timeout_s and max_frame_age_s must be "
                "positive, feedback_gain and settle_s >= 0."
            )
        if embodiment != "robot" and arm != "sim":
            raise ValueError(
                f"backend=kinova drives the robot; embodiment={embodiment!r} exists only in the dry run "
                "(backend.arm=sim). Human play and demos on the real setup are recorded: "
                "python -m viptl.cli.record play --agent human / demo."
            )
        if arm == "kortex":
            missing = [k for k, v in zip(CALIBRATION_KEYS, (workspace_low, workspace_high, task_to_base)) if v is None]
            if missing:
                raise ValueError(_calibration_help(missing))
        if (camera_extrinsics is None) != (robot_mask_radius_px is None):
            raise ValueError(
                "backend.camera_extrinsics and backend.robot_mask_radius_px go together (the disc around the "
                "tool's projection needs both), or leave both null."
            )
        self.task = task
        self.arm_kind = arm
        self.control_dt = 1.0 / float(control_hz)
        self.fps = float(fps)
        self.max_speed = float(max_speed)
        self.image_size = int(image_size)
        self.render = bool(render)
        self.frame = TaskFrame.identity() if task_to_base is None else TaskFrame.from_config(task_to_base)
        # Without a calibrated box (the dry run), the box is the task's workspace grown by the margin: the
        # tool may then use the whole workspace, as in simulation.
        around = self.frame.box_to_base(task.workspace.low, task.workspace.high)
        low = around.min(0) - margin_m if workspace_low is None else workspace_low
        high = around.max(0) + margin_m if workspace_high is None else workspace_high
        self.limits = SafetyLimits(
            low=np.asarray(low, float),
            high=np.asarray(high, float),
            max_speed=max_speed,
            max_accel=max_accel,
            reaction_s=reaction_s,
            margin_m=margin_m,
        )
        self._check_task_inside_box()
        inner = (self.limits.low + self.limits.margin_m, self.limits.high - self.limits.margin_m)
        self._inner = inner  # where the tool can go: the safety layer keeps it margin_m inside the box
        # Plans respect the box the safety layer lets the tool use (task frame; a rotated frame: the
        # task's workspace, checked above to lie inside it).
        self.box = (self.frame.to_task(inner[0]), self.frame.to_task(inner[1])) if self.frame.is_identity else None
        self.feedback_gain = float(feedback_gain)
        self.move_speed = min(float(move_speed), self.max_speed)
        self.home_speed = min(float(home_speed), self.move_speed)
        self.confirm = bool(confirm)
        self.start_tolerance_m, self.move_timeout_s, self.settle_s = (
            float(start_tolerance_m),
            float(move_timeout_s),
            float(settle_s),
        )
        self.feedback_timeout_s = 1.5 * self.control_dt if feedback_timeout_s is None else float(feedback_timeout_s)
        self.max_lateness_s = 0.5 * self.control_dt if max_lateness_s is None else float(max_lateness_s)
        self.rpc_timeout_ms, self.connection_timeout_ms = int(rpc_timeout_ms), int(connection_timeout_ms)
        self.max_frame_age_s = float(max_frame_age_s)
        self._connect = dict(address=address, port=port, username=username)
        self._camera_serial = camera_serial
        self._table_depth, self._robot_mask_height_m = table_depth, float(robot_mask_height_m)
        self._extrinsics = None if camera_extrinsics is None else np.load(camera_extrinsics)
        if self._extrinsics is not None and self._extrinsics.shape != (4, 4):
            raise ValueError(f"backend.camera_extrinsics must hold a 4 x 4 transform, got {self._extrinsics.shape}.")
        self._mask_radius_px = robot_mask_radius_px
        self._confirm = _confirm or _ask_on_terminal
        self._sim = dict(latency_s=sim_latency_s, noise_m=sim_noise_m, image_size=image_size, embodiment=embodiment)
        self.arm: Arm | None = _arm
        self._camera, self._frames = None, _frames  # _frames: tests only, a stand-in for the camera's LatestFrames
        self._watchdog: Watchdog | None = None
        self._controller: Controller | None = None
        self._episode: _Episode | None = None
        self._opened = False

    # --------------------------------------------------------------------------- checks
    @staticmethod
    def check_config(section) -> None:
        """Refuse ``arm=kortex`` without its calibration or Kinova's ``kortex_api``, before the run builds anything."""
        if section.get("arm", "kortex") != "kortex":
            return
        missing = [k for k in CALIBRATION_KEYS if section.get(k) is None]
        if missing:
            raise ValueError(_calibration_help(missing))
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
                "play.human=<file> (docs/real_robot.md)."
            )
        if not cfg.demo.get("path"):
            raise ValueError(
                "backend=kinova with the real arm needs a recorded demo: "
                "`python -m viptl.cli.record demo --out demo.mp4 backend=kinova ...`, then demo.path=demo.mp4."
            )

    def _check_task_inside_box(self) -> None:
        """The task's workspace, mapped into the base frame, must lie inside the box (less its margin)."""
        corners = self.frame.box_to_base(self.task.workspace.low, self.task.workspace.high)
        inner_low, inner_high = self.limits.low + self.limits.margin_m, self.limits.high - self.limits.margin_m
        over = np.maximum(inner_low - corners, corners - inner_high).max()
        if over > 1e-9:
            raise ValueError(
                f"The task's workspace, mapped into the robot's base frame by backend.task_to_base, reaches "
                f"{1000 * over:.0f} mm outside the safety box less its {1000 * self.limits.margin_m:.0f} mm margin "
                f"(box low={np.round(self.limits.low, 3).tolist()} high={np.round(self.limits.high, 3).tolist()}, "
                f"workspace corners {np.round(corners, 3).tolist()} m). Shrink the task's workspace "
                "(task.workspace_low/high) or recalibrate backend.workspace_low/high and backend.task_to_base."
            )

    # --------------------------------------------------------------------------- opening
    def __enter__(self) -> KinovaBackend:
        self.open()
        return self

    def open(self) -> KinovaBackend:
        """Connect, check the arm, set its limits and make the first motion; on any failure, stop and close."""
        if self._opened:
            return self
        try:
            if self.arm is None:
                self.arm = self._make_arm()
            realtime = bool(getattr(self.arm, "realtime", True))
            if realtime:
                self._watchdog = Watchdog(self.arm, self.control_dt + self.max_lateness_s)
            self._controller = Controller(
                self.arm, self.limits, self.control_dt, self.feedback_timeout_s, self.max_lateness_s, self._watchdog
            )
            status = self.arm.status()
            if not status.ready or status.faults:
                raise ArmNotReady(
                    f"The arm is not ready to move (state {status.state}, faults: "
                    f"{', '.join(status.faults) or 'none'}); "
                    "nothing was sent to it. Clear the faults and put it in servoing-ready state (Kinova's Web App), "
                    "then start again."
                )
            self.arm.apply_limits(self.limits.low, self.limits.high, self.max_speed)
            if self.arm_kind == "kortex" and self.render:
                self._open_camera()
            self._first_motion()
        except BaseException:
            self.close()
            raise
        self._opened = True
        return self

    def _make_arm(self) -> Arm:
        if self.arm_kind == "sim":
            from viptl.backends.kinova.simulated import MujocoArm

            return MujocoArm(self.task, **self._sim)
        from viptl.backends.kinova.kortex import KortexArm

        arm = KortexArm(
            rpc_timeout_ms=self.rpc_timeout_ms, connection_timeout_ms=self.connection_timeout_ms, **self._connect
        )
        arm.connect()
        return arm

    def _open_camera(self) -> None:
        from viptl.backends.kinova.camera import LatestFrames, RealSenseCamera, mask_process
        from viptl.backends.kinova.camera_process import SubprocessCamera

        if self._table_depth is None:
            raise ValueError(
                "backend.table_depth is needed for the robot mask with a real camera: the empty table's depth in "
                "metres, or the .npy of `python -m viptl.cli.record table`."
            )
        if isinstance(self._table_depth, str):
            self._table_depth = np.load(self._table_depth)
        # The camera (its wait for frames and the depth alignment, which holds the GIL) runs in a child
        # process, its frames read and masked on a thread: the control periods never wait for it.
        self._camera = SubprocessCamera(
            functools.partial(RealSenseCamera, image_size=self.image_size, serial=self._camera_serial)
        )
        self._camera.start()
        near = {}
        if self._extrinsics is not None:  # the mask only near the tool, where the arm is known
            near = dict(tool_pixel=self._tool_pixel, radius_px=self._mask_radius_px)
        process = mask_process(self._table_depth, self._robot_mask_height_m, **near)
        self._frames = LatestFrames(self._camera, process=process, max_age_s=self.max_frame_age_s)
        self._frames.start()

    def _tool_pixel(self) -> tuple[float, float] | None:
        """The tool's pixel in the square frame from its last measured pose (called on the camera's thread)."""
        episode = self._episode
        return None if episode is None else self._camera.project(episode.pose.position, self._extrinsics)

    def _first_motion(self) -> None:
        """From where the arm stands (inside the box) straight to the task's home, slowly, once confirmed."""
        pose = self._controller.read(None)
        home = self.frame.to_base(self.task.home)
        if not self.limits.contains(pose.position):
            self._controller.stop()
            raise ArmNotReady(
                f"The tool stands at {np.round(pose.position, 3).tolist()} m (base frame), outside the safety box "
                f"low={np.round(self.limits.low, 3).tolist()} high={np.round(self.limits.high, 3).tolist()}; "
                "nothing was sent. Jog it inside the box (Kinova's Web App), then start again."
            )
        distance = float(np.linalg.norm(home - pose.position))
        if self.arm_kind == "kortex" and self.confirm and distance > self.start_tolerance_m:
            question = (
                f"The arm will move {100 * distance:.1f} cm in a straight line from "
                f"{np.round(pose.position, 3).tolist()} "
                f"to the task's home {np.round(home, 3).tolist()} m (base frame) at {self.home_speed:.2f} m/s, inside "
                f"the box low={np.round(self.limits.low, 3).tolist()} high={np.round(self.limits.high, 3).tolist()}. "
                "Is the path clear?"
            )
            if not self._confirm(question):
                raise ArmNotReady("The first motion was not confirmed; nothing was sent to the arm.")
        self._move_to(home, self.home_speed)

    # ---------------------------------------------------------------------------- motion
    def _move_to(self, start: np.ndarray, speed: float) -> ToolPose:
        """Stream twists toward ``start`` (base frame) at ``speed`` until within tolerance, then hold ``settle_s``."""
        slow = dataclasses.replace(self.limits, max_speed=speed)
        if self._watchdog is not None:
            self._watchdog.reset()
        controller = self._controller
        pose, command = controller.read(None), np.zeros(3)
        t = began = self.arm.now()
        try:
            while np.linalg.norm(start - pose.position) > self.start_tolerance_m or np.linalg.norm(command) > 0.01:
                if self.arm.now() - began > self.move_timeout_s:
                    raise RuntimeError(
                        f"The arm did not reach {np.round(start, 3).tolist()} m within {self.move_timeout_s} s "
                        f"(it is at {np.round(pose.position, 3).tolist()} m); it was stopped."
                    )
                t += self.control_dt
                command, pose = controller.period(self.feedback_gain * (start - pose.position), pose, t, slow)
            for _ in range(int(np.ceil(self.settle_s / self.control_dt))):
                t += self.control_dt
                command, pose = controller.period(np.zeros(3), pose, t, slow)
        except BaseException:
            controller.stop()
            raise
        return pose

    def begin_episode(self, start: np.ndarray) -> Observation:
        start = np.array(start, dtype=float).reshape(-1)
        if start.shape != (3,) or not np.all(np.isfinite(start)):
            raise ValueError(f"begin_episode: start must be a finite (3,) position in metres, got {start}.")
        self.open()
        base_start = self.frame.to_base(start)
        self.limits.check_trajectory(base_start[None], self.control_dt)
        base_start = np.clip(base_start, *self._inner)  # a start within margin_m of a face: the nearest reachable
        try:
            if hasattr(self.arm, "reset"):
                self.arm.reset()
            initial = self.arm.object_state() if hasattr(self.arm, "object_state") else None
            pose = self._move_to(base_start, self.move_speed)
            record = EpisodeLog(self.control_dt, self.fps, targets=[start], initial_state=initial)
            episode = _Episode(log=record, t0=self.arm.now(), pose=pose, previous_target=base_start)
            if self.arm.realtime:
                episode.thread = ControlThread(
                    self._controller, self.limits, self.feedback_gain, pose, base_start, episode.t0
                )
            self._episode = episode
            return self._observe(episode)
        except BaseException:
            self._abort()
            raise

    def step(self, target: np.ndarray) -> Observation:
        episode = self._episode
        if episode is None:
            raise RuntimeError("step() before begin_episode(): an episode starts at a position.")
        target = np.array(target, dtype=float).reshape(-1)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            self._abort()
            raise ValueError(
                f"step: target must be a finite (3,) position in metres, got {target}; the arm was stopped."
            )
        try:
            base = np.clip(self.frame.to_base(target), *self._inner)
            if episode.thread is not None:
                episode.pose = episode.thread.post(base)
            else:
                wanted = (base - episode.previous_target) / self.control_dt + self.feedback_gain * (
                    episode.previous_target - episode.pose.position
                )
                deadline = episode.t0 + (episode.log.step + 1) * self.control_dt
                episode.command, episode.pose = self._controller.period(wanted, episode.pose, deadline, self.limits)
            episode.previous_target = base
            episode.log.targets.append(self.frame.to_task(base))
            episode.log.step += 1
            return self._observe(episode)
        except BaseException:
            self._abort()
            raise

    def _observe(self, episode: _Episode) -> Observation:
        frame_time = episode.log.frame_due() if self.render else None
        frame = self._frame() if frame_time is not None else None
        return episode.log.record(self.frame.to_task(episode.pose.position), frame, frame_time)

    def _frame(self) -> tuple[np.ndarray, np.ndarray]:
        if hasattr(self.arm, "frame"):  # the dry run's simulated camera
            return self.arm.frame()
        newest = self._frames.latest()  # never waits for the camera; raises when it failed or went stale
        return newest.rgb, newest.mask

    def _abort(self) -> None:
        """Stop the episode's control thread and the arm (an error is propagating)."""
        episode, self._episode = self._episode, None
        if episode is not None and episode.thread is not None:
            episode.thread.stop()
        if self._controller is not None:
            self._controller.stop()
        elif self.arm is not None:
            _stop(self.arm)
        if self._watchdog is not None:
            self._watchdog.kick(active=False)

    def end_episode(self) -> Rollout:
        episode = self._episode
        if episode is None:
            raise RuntimeError("end_episode() without an episode: call begin_episode() first.")
        self._abort()
        if episode.thread is not None and episode.thread.held:
            log.warning("the caller was late for %d control period(s); the arm held its target", episode.thread.held)
        warnings = self.arm.instability_warnings() if hasattr(self.arm, "instability_warnings") else {}
        final = self.arm.object_state() if hasattr(self.arm, "object_state") else None
        return episode.log.rollout(self.image_size, warnings, final)

    def execute(self, trajectory: Trajectory) -> Rollout:
        """Refuse a reference that leaves the box (before any motion), then track it period by period."""
        reference = self.frame.to_base(control_reference(trajectory, self.control_dt))
        self.limits.check_trajectory(reference, self.control_dt)
        return super().execute(trajectory)

    def close(self) -> None:
        """Stop the arm, remove the limits set on it, stop the camera and the watchdog, close the session."""
        try:
            self._abort()
        finally:
            for release in (self._release_frames, self._release_limits, self._release_watchdog, self._release_arm):
                try:
                    release()
                except Exception:  # noqa: BLE001 - every step runs; none masks an error already propagating
                    log.exception("closing the Kinova backend: %s failed", release.__name__)
            self._opened = False

    def _release_frames(self) -> None:
        camera, self._camera = self._camera, None
        if camera is None:  # no camera of ours (the dry run, or a test's frame source)
            return
        frames, self._frames = self._frames, None
        try:
            if frames is not None:
                frames.stop()
        finally:
            camera.stop()

    def _release_limits(self) -> None:
        if self.arm is not None:
            self.arm.clear_limits()

    def _release_watchdog(self) -> None:
        watchdog, self._watchdog = self._watchdog, None
        if watchdog is not None:
            watchdog.close()

    def _release_arm(self) -> None:
        if self.arm is not None:
            self.arm.close()


def _calibration_help(missing: list[str]) -> str:
    return (
        f"backend=kinova backend.arm=kortex needs the setup's calibration before the arm may move; missing: "
        f"{', '.join('backend.' + k for k in missing)}. Set backend.workspace_low=[x,y,z] and "
        "backend.workspace_high=[x,y,z] (the safety box, metres, in the robot's base frame) and "
        "backend.task_to_base=[16 numbers, row-major 4 x 4] or a .npy path (the task frame in the base frame): "
        "docs/real_robot.md, 'Calibrate'."
    )


def _ask_on_terminal(question: str) -> bool:
    """Ask ``question`` on the terminal; True only for "yes". Without a terminal, refuse (say how to skip)."""
    if not sys.stdin.isatty():
        raise ArmNotReady(
            f"{question}\nThere is no terminal to confirm it on. Confirm the path is clear and start again with "
            "backend.confirm=false."
        )
    return input(f"{question} Type 'yes' to move: ").strip().lower() == "yes"


__all__ = ["ArmNotReady", "KinovaBackend", "UnsafeTrajectory", "WatchdogError"]
