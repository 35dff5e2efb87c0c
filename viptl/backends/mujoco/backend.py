"""Execute end-effector trajectories in MuJoCo with a velocity-bounded kinematic end effector."""

from __future__ import annotations

import logging

import mujoco
import numpy as np

from viptl.backends.base import Backend, EpisodeLog, Observation
from viptl.backends.mujoco.physics import Physics
from viptl.backends.mujoco.scene import build_scene_xml
from viptl.core.types import Rollout
from viptl.tasks.base import FlexBand, Task

log = logging.getLogger(__name__)

_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)  # a plain int: comparing an array with the enum is ~1000x slower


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
        self._camera = spec.camera
        self._render_radius = self._flex_render_radius(spec.flex_render_radius)
        self._bands = self._flex_bands(spec.flex_bands)
        self._agent_geoms = self.physics.agent_geom_ids()
        self._rgb: mujoco.Renderer | None = None
        self._episode: EpisodeLog | None = None

    # ---------------------------------------------------------------------------- rendering
    def _renderer(self) -> mujoco.Renderer:
        # One renderer (one GL context) toggled into segmentation mode for the mask: switching
        # between two contexts costs more than both renders together.
        if self._rgb is None:
            self._rgb = mujoco.Renderer(self.physics.model, self.image_size, self.image_size)
        return self._rgb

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

    def _flex_bands(self, bands: tuple[FlexBand, ...]) -> list[tuple[int, np.ndarray, float, np.ndarray]]:
        """Each band as (flex id, indices into ``data.flexvert_xpos``, radius in metres, (4,) float32 rgba)."""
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
            resolved.append((idx, np.arange(start + band.first, start + band.last + 1), float(band.radius), rgba))
        return resolved

    def _draw_bands(self, scene: mujoco.MjvScene) -> None:
        """Append the bands' capsules to ``scene`` (after ``update_scene``, before ``render``)."""
        vertices = self.physics.data.flexvert_xpos
        for flex, indices, radius, rgba in self._bands:
            points = vertices[indices]
            for a, b in zip(points[:-1], points[1:]):
                if scene.ngeom >= scene.maxgeom:
                    raise RuntimeError(f"The scene holds at most {scene.maxgeom} geoms; a flex band did not fit.")
                geom = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(
                    geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), rgba
                )
                mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, radius, a, b)
                # Segmentation reads the capsule as the flex it is drawn on (segid: its slot).
                geom.objtype, geom.objid, geom.segid = int(mujoco.mjtObj.mjOBJ_FLEX), flex, scene.ngeom
                scene.ngeom += 1

    def _update_scene(self, renderer: mujoco.Renderer) -> None:
        # The scene's geometry is read from the model here, so a flex drawn thicker than it is
        # simulated only needs its radius swapped for this call; no physics step ever sees it.
        if self._render_radius is None:
            renderer.update_scene(self.physics.data, camera=self._camera)
        else:
            simulated = self.physics.model.flex_radius.copy()
            self.physics.model.flex_radius[:] = self._render_radius
            try:
                renderer.update_scene(self.physics.data, camera=self._camera)
            finally:
                self.physics.model.flex_radius[:] = simulated
        self._draw_bands(renderer.scene)

    def render_frame(self) -> tuple[np.ndarray, np.ndarray | None]:
        """The current camera view: RGB (H, W, 3) uint8 and the agent mask (H, W) bool (None without ``masks``)."""
        renderer = self._renderer()
        self._update_scene(renderer)
        rgb = renderer.render().copy()
        if not self.masks:
            return rgb, None
        renderer.enable_segmentation_rendering()
        try:
            seg = renderer.render()
        finally:
            renderer.disable_segmentation_rendering()
        mask = (seg[..., 1] == _GEOM) & np.isin(seg[..., 0], self._agent_geoms)
        return rgb, mask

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
        frame = self.render_frame() if frame_time is not None else None
        return episode.record(self.physics.ee_position.copy(), frame, frame_time)

    def close(self) -> None:
        if self._rgb is not None:
            self._rgb.close()
        self._rgb = None
