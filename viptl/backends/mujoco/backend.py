"""Execute end-effector trajectories in MuJoCo with a velocity-bounded kinematic end effector."""

from __future__ import annotations

import logging

import mujoco
import numpy as np

from viptl.backends.base import Backend, EpisodeLog, Observation
from viptl.backends.mujoco.frames import Band, FrameDrawer, FrameThread, Look
from viptl.backends.mujoco.physics import Physics
from viptl.backends.mujoco.scene import build_scene_xml
from viptl.core.types import Rollout, Trajectory
from viptl.tasks.base import FlexBand, Task

log = logging.getLogger(__name__)


class MujocoBackend(Backend):
    """Simulates the task with the end effector as a kinematic (mocap) body.

    Like the real arm under Cartesian velocity control, the end effector receives one velocity
    command per control step, ``v = (p_ref(t + dt) - p) / dt`` clipped to ``max_speed``, and
    is kept inside the task's workspace box. An episode (:meth:`begin_episode`) starts at the
    task's home position, moves to its start (same velocity bound) and settles; the recording
    (positions, frames) starts there, at t = 0, and every :meth:`step` adds one control period
    (see :mod:`viptl.backends.base`; :meth:`execute` tracks a whole trajectory this way).

    Args:
        task: the task whose scene is simulated.
        timestep: physics step in seconds; None uses the task's (``SceneSpec.timestep``).
        control_dt: control period in seconds (a multiple of ``timestep``); executed positions
            are recorded at this period.
        max_speed: bound on the end-effector speed in m/s.
        fps: frame rate of the rendered video.
        image_size: side of the square frames in pixels.
        settle_s: seconds to hold still at the trajectory's start before tracking it.
        render: render frames and agent masks (False skips rendering for speed).
        masks: with ``render``, draw each frame's agent mask too (a second, segmentation render of
            the frame, about as costly as the first). The demo and the play need them (the
            keypoint model's loss leaves the agent's pixels out); a run's trials use none, and the
            run builds their backend without them (their rollouts' ``agent_masks`` are None).
        embodiment: who holds the objects: "robot" (a gripper) or "human" (a hand); the task's
            attachment is the same for both.
    """

    deterministic = True  # every episode starts from the reset scene; MuJoCo's steps are deterministic

    def __init__(
        self,
        task: Task,
        timestep: float | None = None,
        control_dt: float = 0.01,
        max_speed: float = 0.5,
        fps: float = 10.0,
        image_size: int = 96,
        settle_s: float = 0.3,
        render: bool = True,
        embodiment: str = "robot",
        masks: bool = True,
    ) -> None:
        spec = task.scene()
        if timestep is None:
            timestep = spec.timestep
        substeps = control_dt / timestep
        if timestep <= 0 or control_dt <= 0 or abs(substeps - round(substeps)) > 1e-6:
            raise ValueError(f"control_dt ({control_dt} s) must be a positive multiple of timestep ({timestep} s).")
        if max_speed <= 0 or fps <= 0 or image_size < 16 or settle_s < 0:
            raise ValueError(
                f"Need max_speed > 0, fps > 0, image_size >= 16 and settle_s >= 0; "
                f"got {max_speed}, {fps}, {image_size}, {settle_s}."
            )
        self.task = task
        self.timestep = float(timestep)
        self.control_dt = float(control_dt)
        self.substeps = int(round(substeps))
        self.max_speed = float(max_speed)
        self.fps = float(fps)
        self.image_size = int(image_size)
        self.settle_s = float(settle_s)
        self.render = bool(render)
        self.masks = bool(masks)
        self.embodiment = embodiment
        self.physics = Physics(build_scene_xml(task, self.timestep, self.image_size, embodiment, spec))
        camera = mujoco.mj_name2id(self.physics.model, mujoco.mjtObj.mjOBJ_CAMERA, spec.camera)
        if camera < 0:
            raise KeyError(f"The task's scene names camera '{spec.camera}', which it does not have.")
        self._look = Look(
            camera=camera,
            image_size=self.image_size,
            flex_radius=self._flex_render_radius(spec.flex_render_radius),
            bands=self._flex_bands(spec.flex_bands),
            agent_geoms=self.physics.agent_geom_ids(),
        )
        self._drawer: FrameDrawer | None = None  # frames drawn on the calling thread (step by step)
        self._frame_thread: FrameThread | None = None  # frames drawn beside the physics (execute)
        self._beside = False  # whether the episode in progress draws its frames on the frame thread
        self._episode: EpisodeLog | None = None

    # ---------------------------------------------------------------------------- rendering
    def _flex_render_radius(self, radii: dict[str, float]) -> np.ndarray | None:
        """(nflex,) radii the flexes are drawn with, or None where every flex is drawn as simulated."""
        if not radii:
            return None
        model = self.physics.model
        drawn = model.flex_radius.copy()
        for name, radius in radii.items():
            idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, name)
            if idx < 0:
                raise KeyError(f"flex_render_radius names flex '{name}', which the scene does not have.")
            if not radius > 0:
                raise ValueError(f"The render radius of flex '{name}' must be positive (metres), got {radius}.")
            drawn[idx] = radius
        return drawn

    def _flex_bands(self, bands: tuple[FlexBand, ...]) -> tuple[Band, ...]:
        """The task's flex bands, checked against the scene and resolved to vertex rows."""
        model = self.physics.model
        resolved = []
        for band in bands:
            idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, band.flex)
            if idx < 0:
                raise KeyError(f"A flex band names flex '{band.flex}', which the scene does not have.")
            if model.flex_dim[idx] != 1:
                raise ValueError(f"Flex bands draw stretches of 1-D flexes; '{band.flex}' is {model.flex_dim[idx]}-D.")
            count = int(model.flex_vertnum[idx])
            if not 0 <= band.first < band.last < count:
                raise ValueError(
                    f"The band on flex '{band.flex}' spans vertices {band.first}..{band.last}; "
                    f"it needs 0 <= first < last < {count} (the flex's vertex count)."
                )
            if not band.radius > 0:
                raise ValueError(f"The band on flex '{band.flex}' needs a positive radius (metres), got {band.radius}.")
            rgba = np.asarray(band.rgba, dtype=np.float32)
            if rgba.shape != (4,) or np.any(rgba < 0) or np.any(rgba > 1):
                raise ValueError(
                    f"The band on flex '{band.flex}' needs an rgba of 4 values in [0, 1], got {band.rgba}."
                )
            start = int(model.flex_vertadr[idx])
            rows = np.arange(start + band.first, start + band.last + 1)
            resolved.append(Band(flex=idx, rows=rows, radius=float(band.radius), rgba=rgba))
        return tuple(resolved)

    def render_frame(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The current camera view: RGB (H, W, 3) uint8 and the agent mask (H, W) bool (None without ``masks``)."""
        if self._drawer is None:
            self._drawer = FrameDrawer(self.physics.model, self._look)
        with self._look.on(self.physics.model) as drawn:
            return self._drawer.draw(drawn, self.physics.data, self.masks)

    # ------------------------------------------------------------------------------ control
    def _command(self, target: np.ndarray) -> None:
        """Move toward ``target`` for one control step at bounded speed, over the physics substeps."""
        physics = self.physics
        target = self.task.workspace.clip(target)
        delta = target - physics.ee_position
        dist = float(np.linalg.norm(delta))
        max_step = self.max_speed * self.control_dt
        if dist > max_step:
            delta *= max_step / dist
        velocity = delta / self.control_dt
        for _ in range(self.substeps):
            physics.ee_position = self.task.workspace.clip(physics.ee_position + velocity * self.timestep)
            physics.step()

    def _move_to(self, target: np.ndarray) -> None:
        target = self.task.workspace.clip(np.asarray(target, dtype=float))
        distance = float(np.linalg.norm(target - self.physics.ee_position))
        n_steps = int(np.ceil(distance / (self.max_speed * self.control_dt))) + int(
            np.ceil(self.settle_s / self.control_dt)
        )
        for _ in range(n_steps):
            self._command(target)

    def reset(self) -> None:
        """Put the scene back into its initial state with the end effector at the task's home."""
        self.physics.reset()
        self.physics.ee_position = self.task.home
        mujoco.mj_forward(self.physics.model, self.physics.data)

    # ------------------------------------------------------------------------------ episodes
    def begin_episode(self, start: np.ndarray) -> Observation:
        start = self._target(start, "begin_episode: start")
        self.reset()
        initial_state = np.array(self.task.object_state(self.physics), dtype=float, copy=True)
        self._move_to(start)
        self._episode = EpisodeLog(self.control_dt, self.fps, targets=[start], initial_state=initial_state)
        return self._observe()

    def step(self, target: np.ndarray) -> Observation:
        if self._episode is None:
            raise RuntimeError("step() before begin_episode(): an episode starts at a position.")
        target = self._target(target, "step: target")
        self._command(target)
        self._episode.targets.append(target)
        self._episode.step += 1
        return self._observe()

    def end_episode(self) -> Rollout:
        episode = self._episode
        if episode is None:
            raise RuntimeError("end_episode() without an episode: call begin_episode() first.")
        self._episode = None
        warnings = self.physics.instability_warnings()
        if warnings:
            log.warning("MuJoCo reported instability during the episode: %s", warnings)
        final = np.array(self.task.object_state(self.physics), dtype=float, copy=True)
        return episode.rollout(self.image_size, warnings, final)

    def _target(self, target: np.ndarray, what: str) -> np.ndarray:
        target = np.array(target, dtype=float).reshape(-1)
        if target.shape != (3,) or not np.all(np.isfinite(target)):
            raise ValueError(f"{what} must be a finite (3,) position in metres, got {target}.")
        return target

    def _observe(self) -> Observation:
        """Record the current step's position (and frame, when one is due) into the episode."""
        episode = self._episode
        frame_time = episode.frame_due() if self.render else None
        if frame_time is None:
            frame = None
        elif self._beside:
            frame = self._frame_thread.draw(self.physics.data, self.masks)  # a Future: the rollout waits for it
        else:
            frame = self.render_frame()
        return episode.record(self.physics.ee_position.copy(), frame, frame_time)

    def execute(self, trajectory: Trajectory) -> Rollout:
        """Move to the trajectory's start, then track it; its rollout (see :meth:`Backend.execute`).

        No one reads the observations of an open-loop episode while it runs, so its frames are
        drawn on a second thread beside the physics (:class:`~viptl.backends.mujoco.frames.FrameThread`):
        the same frames as step by step.
        """
        if not self.render:
            return super().execute(trajectory)
        if self._frame_thread is None:
            self._frame_thread = FrameThread(self.physics.model, self._look)
        self._frame_thread.begin()
        self._beside = True
        try:
            return super().execute(trajectory)
        finally:
            self._beside = False

    def close(self) -> None:
        for owner in (self._drawer, self._frame_thread):
            if owner is not None:
                owner.close()
        self._drawer = self._frame_thread = None
