"""Camera frames of a MuJoCo scene: how it is drawn, and a thread that draws an episode's frames
beside its physics.

A frame is drawn with the look of the scene: flexes drawn thicker than they are simulated (their
radii swapped in for the drawing only, or held by a copy of the model, so no physics step ever
sees them) and the task's flex bands (stretches of a rope in their own colour) added to the
scene before it is rendered.

MuJoCo's physics step and its renderer both release the GIL, so an open-loop episode, whose
observations nobody reads while it runs, can step its physics on one core while a
:class:`FrameThread` draws its frames on another: the thread is handed a copy of the state at
each frame (``mj_copyData``, tens of microseconds) and draws from it the same frame the stepping
thread would have drawn.
"""

from __future__ import annotations

import contextlib
import copy
import queue
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass

import mujoco
import numpy as np

_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)  # a plain int: comparing an array with the enum is ~1000x slower
_FLEX = int(mujoco.mjtObj.mjOBJ_FLEX)


@dataclass(frozen=True)
class Band:
    """A resolved flex band: the flex's id, its vertices' rows in ``data.flexvert_xpos``, the capsules'
    radius (metres) and (4,) float32 rgba."""

    flex: int
    rows: np.ndarray
    radius: float
    rgba: np.ndarray


@dataclass(frozen=True)
class Look:
    """How a scene's frames are drawn: the camera, the frame side, the flexes' drawn radii and bands, the agent.

    Attributes:
        camera: id of the camera the frames are taken by.
        image_size: side of the square frames, pixels.
        flex_radius: (nflex,) radii the flexes are drawn with, metres; None draws them as simulated.
        bands: the flex bands drawn over the flexes.
        agent_geoms: ids of the geoms whose pixels make the agent mask.
    """

    camera: int
    image_size: int
    flex_radius: np.ndarray | None
    bands: tuple[Band, ...]
    agent_geoms: np.ndarray

    @contextlib.contextmanager
    def on(self, model: mujoco.MjModel):
        """``model`` with the flexes' drawn radii for the ``with`` block, then as simulated again."""
        if self.flex_radius is None:
            yield model
            return
        simulated = model.flex_radius.copy()
        model.flex_radius[:] = self.flex_radius
        try:
            yield model
        finally:
            model.flex_radius[:] = simulated

    def copied(self, model: mujoco.MjModel) -> mujoco.MjModel:
        """A copy of ``model`` as it is now, with the flexes' drawn radii (for a thread that draws while the
        caller steps ``model``)."""
        drawn = copy.copy(model)
        if self.flex_radius is not None:
            drawn.flex_radius[:] = self.flex_radius
        return drawn


class FrameDrawer:
    """Draws camera frames (RGB, and the agent mask on request) of a scene's state.

    It owns one renderer, toggled into segmentation mode for the mask (switching between two GL
    contexts costs more than both renders together), whose GL context belongs to the thread that
    creates the drawer: draw and close it on that thread.

    Args:
        model: the compiled scene (its textures and meshes go to the GL context).
        look: how the frames are drawn.
    """

    def __init__(self, model: mujoco.MjModel, look: Look) -> None:
        self.look = look
        self.renderer: mujoco.Renderer | None = mujoco.Renderer(model, look.image_size, look.image_size)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._camera.fixedcamid = look.camera
        self._option = mujoco.MjvOption()

    def draw(self, model: mujoco.MjModel, data: mujoco.MjData, masks: bool) -> tuple[np.ndarray, np.ndarray | None]:
        """The camera's view of ``data``: RGB (H, W, 3) uint8 and, with ``masks``, the agent mask (H, W) bool
        (a second, segmentation render); else None. The scene's look is read from ``model``, which must
        carry the drawn radii (:meth:`Look.on`, :meth:`Look.copied`)."""
        renderer = self.renderer
        if renderer is None:
            raise RuntimeError("draw() after close(): the drawer's renderer is released.")
        self.update_scene(model, data)
        rgb = renderer.render()
        if not masks:
            return rgb, None
        renderer.enable_segmentation_rendering()
        try:
            seg = renderer.render()
        finally:
            renderer.disable_segmentation_rendering()
        return rgb, (seg[..., 1] == _GEOM) & np.isin(seg[..., 0], self.look.agent_geoms)

    def update_scene(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Fill the renderer's scene with the camera's view of ``data`` and the bands' capsules (no GL)."""
        scene = self.renderer.scene
        mujoco.mjv_updateScene(model, data, self._option, None, self._camera, mujoco.mjtCatBit.mjCAT_ALL, scene)
        vertices = data.flexvert_xpos
        for band in self.look.bands:
            points = vertices[band.rows]
            for a, b in zip(points[:-1], points[1:]):
                if scene.ngeom >= scene.maxgeom:
                    raise RuntimeError(f"The scene holds at most {scene.maxgeom} geoms; a flex band did not fit.")
                geom = scene.geoms[scene.ngeom]
                mujoco.mjv_initGeom(
                    geom, mujoco.mjtGeom.mjGEOM_CAPSULE, np.zeros(3), np.zeros(3), np.eye(3).ravel(), band.rgba
                )
                mujoco.mjv_connector(geom, mujoco.mjtGeom.mjGEOM_CAPSULE, band.radius, a, b)
                # Segmentation reads the capsule as the flex it is drawn on (segid: its slot).
                geom.objtype, geom.objid, geom.segid = _FLEX, band.flex, scene.ngeom
                scene.ngeom += 1

    def close(self) -> None:
        if self.renderer is not None:
            self.renderer.close()
        self.renderer = None


class FrameThread:
    """Draws frames on a thread of its own while the caller goes on stepping the physics.

    :meth:`draw` copies the state into one of ``slots`` buffers and returns at once with a
    :class:`~concurrent.futures.Future` of the frame; frames are drawn in the order asked. When
    every buffer waits to be drawn, :meth:`draw` waits for the oldest one (the physics is never
    more than ``slots`` frames ahead of the drawing). The thread draws with a copy of the model
    taken by :meth:`begin` (at the start of each episode), so the caller may step and edit its
    model meanwhile.

    Args:
        model: the compiled scene.
        look: how the frames are drawn.
        slots: state buffers (>= 1).
    """

    def __init__(self, model: mujoco.MjModel, look: Look, slots: int = 4) -> None:
        if slots < 1:
            raise ValueError(f"A frame thread needs at least one state buffer, got slots={slots}.")
        self._model = model
        self._look = look
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="viptl-frames")
        # The drawer's GL context is made on, and only ever used by, the executor's one thread.
        self._drawer: FrameDrawer | None = self._executor.submit(FrameDrawer, model, look).result()
        self._drawn_model = look.copied(model)
        self._free: queue.Queue[mujoco.MjData] = queue.Queue()
        for _ in range(slots):
            self._free.put(mujoco.MjData(model))

    def begin(self) -> None:
        """Draw the frames asked from now on with the model's look as it is now (its drawn copy is renewed)."""
        drawn = self._look.copied(self._model)
        self._executor.submit(setattr, self, "_drawn_model", drawn)  # after the frames asked before

    def draw(self, data: mujoco.MjData, masks: bool) -> Future:
        """A Future of the camera's view of ``data`` as it is now (see :meth:`FrameDrawer.draw`)."""
        if self._drawer is None:
            raise RuntimeError("draw() after close(): the frame thread has stopped.")
        state = self._free.get()
        mujoco.mj_copyData(state, self._model, data)
        return self._executor.submit(self._draw, state, masks)

    def _draw(self, state: mujoco.MjData, masks: bool) -> tuple[np.ndarray, np.ndarray | None]:
        try:
            return self._drawer.draw(self._drawn_model, state, masks)
        finally:
            self._free.put(state)

    def close(self) -> None:
        """Draw what was asked, release the renderer on its thread and stop the thread (idempotent)."""
        if self._drawer is None:
            return
        drawer, self._drawer = self._drawer, None
        try:
            self._executor.submit(drawer.close).result()
        finally:
            self._executor.shutdown(wait=True)
