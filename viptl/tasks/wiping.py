"""Wiping: drag a cloth over a table in back-and-forth strokes that shift to cover the table."""

from __future__ import annotations

import numpy as np

from viptl.tasks.base import Box, SceneSpec, Task

TABLE_TOP_Z = 0.40
"""Height of the table surface in metres (world frame)."""
TABLE_HALF_XY = (0.45, 0.42)
"""Half-sides of the table's top in x and y, metres (centred on the world's origin)."""
HIDDEN_GEOM_GROUP = 4
"""A geom group the renderer does not draw (MuJoCo draws groups 0-2 by default)."""


class WipingTask(Task):
    """A square cloth lies on a table; the end effector holds a patch at its centre.

    The exemplary motion is a stroke along x (``x = cx - A cos(2 pi t / T)``, starting at rest at
    the home position) while y drifts by ``stroke_shift`` per period, so that n_periods strokes
    sweep the table. It is hidden from every method: only the score and the oracle
    ``trajectory`` objective read it.

    Args:
        n_waypoints: L, waypoints per period (7 in the paper).
        n_periods: strokes per execution.
        period_s: seconds per stroke (out and back).
        stroke_amplitude: A, half the stroke length along x, metres.
        stroke_shift: drift along y per period, metres.
        start_y: y of the home position, where the cloth's centre lies and the strokes start,
            metres. The default centres the default 4 strokes on the table; it does not follow
            ``n_periods``, so that the scene (and the play data made in it) is the same whatever
            the number of strokes a run executes.
        hold_height: height of the end effector above the table while wiping, metres.
        cloth_size: side of the square cloth, metres.
        cloth_count: vertices per side of the cloth grid (odd, so a centre vertex exists).
        workspace_low, workspace_high: corners of the box the end effector is kept in, metres.
        waypoint_low, waypoint_high: corners of the box each waypoint is searched in, metres.
        play_low, play_high: corners of the box random play moves in, metres: over the table,
            low enough to keep the cloth in contact (lifted higher, a limp cloth bunches up).
        approach: periods over which a skill blends from home onto its motion, the default of
            ``policy.approach`` (:class:`~viptl.tasks.base.Task`).
    """

    name = "wiping"
    effect_threshold = 0.08
    """Mean cloth-vertex displacement (m) in the table plane that counts as wiping."""

    def __init__(
        self,
        n_waypoints: int = 7,
        n_periods: int = 4,
        period_s: float = 2.0,
        stroke_amplitude: float = 0.12,
        stroke_shift: float = 0.06,
        start_y: float = -0.12,
        hold_height: float = 0.025,
        cloth_size: float = 0.2,
        cloth_count: int = 9,
        workspace_low: tuple[float, float, float] = (-0.3, -0.25, 0.415),
        workspace_high: tuple[float, float, float] = (0.3, 0.25, 0.6),
        waypoint_low: tuple[float, float, float] = (-0.2, -0.2, 0.42),
        waypoint_high: tuple[float, float, float] = (0.2, 0.2, 0.5),
        play_low: tuple[float, float, float] = (-0.2, -0.2, 0.42),
        play_high: tuple[float, float, float] = (0.2, 0.2, 0.46),
        approach: float = 0.0,
    ) -> None:
        if cloth_count < 3 or cloth_count % 2 == 0:
            raise ValueError(f"cloth_count must be odd and >= 3 so the cloth has a centre vertex, got {cloth_count}.")
        self.stroke_amplitude = float(stroke_amplitude)
        self.stroke_shift = float(stroke_shift)
        self.hold_height = float(hold_height)
        self.cloth_size = float(cloth_size)
        self.cloth_count = int(cloth_count)
        home = np.array([-stroke_amplitude, float(start_y), TABLE_TOP_Z + hold_height])
        super().__init__(
            n_waypoints=n_waypoints,
            n_periods=n_periods,
            period_s=period_s,
            workspace=Box(np.array(workspace_low), np.array(workspace_high)),
            waypoint_bounds=Box(np.array(waypoint_low), np.array(waypoint_high)),
            home=home,
            play_region=Box(np.array(play_low), np.array(play_high)),
            approach=approach,
        )
        # The cloth touches the table through a plane (scene()), which would also hold up a cloth hanging over
        # the table's edge: the cloth, held at its centre anywhere in the workspace, must stay on the table.
        corners = np.array([self.workspace.low, self.workspace.high])[:, :2]
        reach = np.abs(corners).max(axis=0) + cloth_size / np.sqrt(2)
        if np.any(reach > TABLE_HALF_XY):
            raise ValueError(
                f"A {cloth_size} m cloth held at its centre anywhere in the workspace x, y in "
                f"[{workspace_low[0]}, {workspace_high[0]}] x [{workspace_low[1]}, {workspace_high[1]}] m could reach "
                f"{reach[0]:.3f} / {reach[1]:.3f} m from the table's centre, beyond its half-sides {TABLE_HALF_XY}: "
                "narrow the workspace or use a smaller cloth."
            )

    # ----------------------------------------------------------------------------------- scene
    def scene(self) -> SceneSpec:
        n = self.cloth_count
        spacing = self.cloth_size / (n - 1)
        # The cloth lies flat just above the table, centred under the home position. The box is what
        # the camera sees; the cloth touches the table through ``table_top``, an invisible plane at
        # the box's top face. The cloth never reaches the box's edges (checked in __init__), so the
        # plane gives the same contacts, and MuJoCo collides a cloth triangle with a plane
        # analytically rather than with a box's convex solver: a third of a trial's physics
        # (benchmarks/results/trial_profile.md).
        hx, hy = TABLE_HALF_XY
        cloth_z = TABLE_TOP_Z + 0.006
        cx, cy = self.home[0], self.home[1]
        world = f"""
    <geom name="table" type="box" size="{hx} {hy} 0.02" pos="0 0 {TABLE_TOP_Z - 0.02}" material="table"
          contype="0" conaffinity="0"/>
    <geom name="table_top" type="plane" size="{hx} {hy} 0.01" pos="0 0 {TABLE_TOP_Z}" friction="0.4"
          group="{HIDDEN_GEOM_GROUP}" rgba="0 0 0 0"/>
    <camera name="top" pos="0 0 {TABLE_TOP_Z + 0.9}" xyaxes="1 0 0 0 1 0" fovy="42"/>
    <light name="top_light" pos="0 0 {TABLE_TOP_Z + 1.5}" dir="0 0 -1" diffuse="0.8 0.8 0.8" castshadow="false"/>
    <flexcomp name="cloth" type="grid" dim="2" count="{n} {n} 1" spacing="{spacing} {spacing} {spacing}"
              pos="{cx} {cy} {cloth_z}" radius="0.004" rgba="0.15 0.35 0.85 1" mass="0.05">
      <edge equality="true"/>
      <contact condim="3" friction="0.4" solref="0.01 1" selfcollide="none"/>
    </flexcomp>"""
        centre = n // 2
        held = [ix * n + iy for ix in (centre - 1, centre, centre + 1) for iy in (centre - 1, centre, centre + 1)]
        equality = "".join(
            f'<connect name="hold_{i}" body1="cloth_{i}" body2="{{ee}}" anchor="0 0 0" solref="0.01 1"/>' for i in held
        )
        assets = (
            """
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.48 0.33" rgb2="0.55 0.42 0.28" width="64" """
            """height="64"/>
    <material name="table" texture="wood" texrepeat="6 6"/>"""
        )
        return SceneSpec(
            assets=assets,
            world=world,
            equality=equality,
            camera="top",
            option='integrator="implicitfast" solver="Newton"',
            # 5 ms: stable with the edge equality and implicitfast, 2.8x cheaper than 2 ms, with
            # the same cloth behaviour in the tests.
            timestep=0.005,
        )

    # ------------------------------------------------------------------------------ accessors
    @staticmethod
    def cloth_vertices(physics) -> np.ndarray:
        """(n*n, 3) cloth vertex positions in metres, from a MuJoCo ``Physics``."""
        return physics.flex_vertices("cloth")

    def object_state(self, physics) -> np.ndarray:
        """(n*n, 3) cloth vertex positions in metres."""
        return self.cloth_vertices(physics)

    def effect(self, initial: np.ndarray, final: np.ndarray) -> float:
        """Mean displacement of the cloth's vertices in the table plane, metres."""
        return float(np.linalg.norm(final[:, :2] - initial[:, :2], axis=1).mean())

    # ------------------------------------------------------------------------- hidden motion
    def exemplary_motion(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        phase = 2 * np.pi * t / self.period_s
        x = -self.stroke_amplitude * np.cos(phase)
        y = self.home[1] + self.stroke_shift * t / self.period_s
        z = np.full_like(t, self.home[2])
        return np.stack([x, y, z], axis=1)
