"""Sweeping: push grains spread on a table into a dustpan zone with a brush, in lifted strokes.

Physics model (chosen for the simulation budget, as stirring's food, see ``SweepingTask``): the
grains are spheres that slide in the table's plane (two slide joints each, no table contact),
with viscous drag for table friction and frictionless sphere-sphere contacts. A brush blade lower
than a grain's top pushes it; a brush lifted above the grains passes over them. The brush is the
task's tool, a rigid part of the end effector; the embodiments are visual only. The dustpan zone
is a flat, lip-less area marked on the table: it holds no physics, the effect only counts the
grains inside it. The grains start apart, so nothing needs settling, and the scene runs at the
default 2 ms step (``SceneSpec.timestep``) with the CG solver, as stirring's grains (Newton slows
down with many touching spheres).
"""

from __future__ import annotations

import numpy as np

from viptl.tasks.base import Box, SceneSpec, Task, check_camera, far_side_camera_xml

TABLE_TOP_Z = 0.40
"""Height of the table surface in metres (world frame)."""

BRUSH_OFFSET = (0.0, 0.06, -0.10)
"""Position (m) of the brush's bottom centre (the middle of the bristles' lower face) in the
end-effector frame.

The short handle rises from the brush's back toward -y to the grasp point (the end-effector
origin), so the hand or gripper sits above the brush on the agent's side. The far-side camera
then sees it below the brush in the frame, over the strips the earlier strokes have swept (the
strokes shift toward +y), not over the grains still to sweep.
"""

BRISTLE_DEPTH = 0.02
"""Extent of the bristle block along x, the stroke direction, metres: its +x face pushes the grains."""

BRISTLE_HEIGHT = 0.02
"""Height of the bristle block, metres (above a grain's diameter, so it pushes grains with its face)."""

BACK_DEPTH = 0.04
"""Extent of the brush's back along x, metres: broader than the bristles, it is what the camera sees
of the brush from above (the brush's length runs along the camera's line of sight)."""

BACK_HEIGHT = 0.012
"""Height of the brush's back on top of the bristles, metres."""

HANDLE_RADIUS = 0.005
"""Radius of the brush's handle, metres."""

GRAIN_DENSITY = 1000.0
"""kg/m^3 (lentils and crumbs are about as dense as water); a 14 mm grain weighs 1.4 g."""

GRAIN_RGBA = "0.95 0.78 0.12 1"
"""Colour of the grains (yellow), red, green, blue, alpha in [0, 1]."""

MAT_MARGIN = 0.03
"""The light mat under the grains and the zone extends this far beyond both, metres."""

_GRAIN_OPTION = 'integrator="implicitfast" solver="CG" iterations="50" tolerance="1e-6"'


def fraction_inside(positions: np.ndarray, low_xy: np.ndarray, high_xy: np.ndarray) -> float:
    """Fraction of points whose (x, y) lie inside the rectangle ``low_xy`` .. ``high_xy``.

    Args:
        positions: (G, >=2) points, metres; only the first two coordinates are read.
        low_xy, high_xy: (2,) corners of the rectangle, metres.

    Returns:
        The fraction in [0, 1] (0 for no points).
    """
    positions = np.asarray(positions, dtype=float)
    if positions.ndim != 2 or positions.shape[1] < 2:
        raise ValueError(f"positions must be a (G, 2) or (G, 3) array, got shape {positions.shape}.")
    if len(positions) == 0:
        return 0.0
    xy = positions[:, :2]
    inside = np.all((xy >= np.asarray(low_xy)) & (xy <= np.asarray(high_xy)), axis=1)
    return float(inside.mean())


def hex_lattice(low_xy: np.ndarray, high_xy: np.ndarray, spacing: float) -> np.ndarray:
    """(P, 2) points of a hexagonal lattice with ``spacing`` m between neighbours, rows along x,
    inside the rectangle ``low_xy`` .. ``high_xy`` (metres), its first point at ``low_xy``."""
    low_xy, high_xy = np.asarray(low_xy, dtype=float), np.asarray(high_xy, dtype=float)
    row_step = spacing * np.sqrt(3) / 2
    points = []
    for j in range(int(np.floor((high_xy[1] - low_xy[1]) / row_step + 1e-9)) + 1):
        y = low_xy[1] + j * row_step
        for x in np.arange(low_xy[0] + 0.5 * (j % 2) * spacing, high_xy[0] + 1e-9, spacing):
            points.append((x, y))
    return np.array(points).reshape(-1, 2)


class SweepingTask(Task):
    """Grains lie spread on a table; a brush held by the end effector sweeps them into a zone at +x.

    The grains are spheres of radius ``grain_radius`` on a hexagonal lattice of ``grain_spacing``
    filling the rectangle ``spread_low`` .. ``spread_high`` (their centres, x, y in metres), apart
    from each other so that the initial state is at rest. They slide in the table's plane only
    (see the module docstring), with viscous drag ``grain_damping`` standing for table friction.
    The dustpan zone is the rectangle ``zone_low`` .. ``zone_high`` on the table, beyond the
    grains along +x: a flat, marked area without a lip.

    The brush (the task's ``tool``) is a bristle block ``brush_width`` long along y and
    ``BRISTLE_DEPTH`` along x under a broader back, its handle rising toward -y to the grasp point.
    Positions, boxes and the trajectory are those of the end effector (the grasp point); the
    brush's bottom centre is at ``ee + BRUSH_OFFSET``.

    The exemplary motion is a sweeping stroke per period. With ``theta = 2 pi t / period_s`` and
    ``b(t) = ee(t) + BRUSH_OFFSET`` the brush's bottom centre:

        b_x = stroke_start_x + stroke_length (1 - cos theta) / 2
        b_y = start_y + stroke_shift t / period_s
        b_z = TABLE_TOP_Z + brush_clearance + lift_height ((1 - sin theta) / 2)^2

    During the first half period the brush is down (``brush_clearance`` above the table at mid
    stroke) and pushes toward the zone; during the second it rises to ``lift_height`` above that
    and returns over the grains (returned at push height, its back would push the grains in its
    way back, away from the zone); it comes down again at the start of the next stroke, shifted
    by ``stroke_shift`` along y so that successive strokes cover the spread. It starts at home, at
    rest along x, behind the grains and ``lift_height / 4`` above the push height, the brush
    coming down toward them. It is hidden from every method: only the score, the oracle
    ``trajectory`` objective and human demonstrations read it.

    Args:
        n_waypoints: L, waypoints per period (7: a push, a lift and a return).
        n_periods: strokes per execution.
        period_s: seconds per stroke (push and return).
        stroke_start_x: x of the brush's centre where a stroke starts (home), metres; behind the
            grains.
        stroke_length: length of the push along +x, metres; its end lies in the zone.
        start_y: y of the brush's centre at home, metres.
        stroke_shift: drift of the strokes along y per period, metres.
        lift_height: how far the brush rises above its push height on the return, metres.
        brush_clearance: height of the bristles above the table at mid push, metres.
        brush_width: length of the bristle block along y, metres.
        grain_radius: radius of the grains, metres.
        grain_spacing: distance between neighbouring grains of the initial lattice, metres
            (> 2 grain_radius: they start apart).
        spread_low, spread_high: (x, y) corners of the rectangle the grain centres start in, metres.
        zone_low, zone_high: (x, y) corners of the dustpan zone on the table, metres.
        grain_damping: viscous drag on each grain's planar motion, N s/m.
        workspace_low, workspace_high: corners of the box the end effector is kept in, metres;
            its floor keeps the bristles above the table.
        waypoint_low, waypoint_high: corners of the box each waypoint is searched in, metres; it
            must contain the exemplary motion.
        play_low, play_high: corners of the box random play moves the end effector in, metres:
            over the grains and the zone, the bristles low enough to push grains.
        camera_elevation: angle of the camera's line of sight above the table, degrees. It sits
            on the far side (+y), opposite the agent, and looks at ``camera_target_xy`` on the
            table from ``camera_distance``. The strokes run along the frame's x; the lift moves
            the brush along the frame's y by ``cos(elevation)`` of its height (straight down, 90,
            it would not show). The agent, above the brush on its own side, appears below the
            brush in the frame, over the strips already swept (``BRUSH_OFFSET``).
        camera_distance: distance of the camera from its target, metres.
        camera_target_xy: (x, y) on the table the camera looks at, metres.
        camera_fovy: the camera's vertical field of view, degrees.
        approach: periods over which a skill blends from home onto its motion, the default of
            ``policy.approach`` (:class:`~viptl.tasks.base.Task`). 0: the brush is rigid and
            nothing held trails behind it, so the move from home to a skill's first position
            drags nothing unseen (as stirring's spoon).

    The defaults lay out 48 grains in a 9 x 10 cm spread and a zone 8 x 20 cm, 3 cm beyond it.
    """

    name = "sweeping"
    effect_threshold = 0.5
    """Rise of the fraction of grains inside the zone (dimensionless, see ``effect``) that counts as sweeping."""

    def __init__(
        self,
        n_waypoints: int = 7,
        n_periods: int = 4,
        period_s: float = 2.0,
        stroke_start_x: float = -0.105,
        stroke_length: float = 0.155,
        start_y: float = -0.045,
        stroke_shift: float = 0.03,
        lift_height: float = 0.06,
        brush_clearance: float = 0.003,
        brush_width: float = 0.07,
        grain_radius: float = 0.007,
        grain_spacing: float = 0.016,
        spread_low: tuple[float, float] = (-0.08, -0.05),
        spread_high: tuple[float, float] = (0.01, 0.05),
        zone_low: tuple[float, float] = (0.04, -0.09),
        zone_high: tuple[float, float] = (0.12, 0.11),
        grain_damping: float = 0.03,
        workspace_low: tuple[float, float, float] = (-0.13, -0.15, 0.501),
        workspace_high: tuple[float, float, float] = (0.13, 0.05, 0.575),
        waypoint_low: tuple[float, float, float] = (-0.11, -0.115, 0.502),
        waypoint_high: tuple[float, float, float] = (0.055, 0.025, 0.565),
        play_low: tuple[float, float, float] = (-0.105, -0.12, 0.502),
        play_high: tuple[float, float, float] = (0.09, 0.02, 0.516),
        camera_elevation: float = 45.0,
        camera_distance: float = 1.0,
        camera_target_xy: tuple[float, float] = (-0.01, -0.03),
        camera_fovy: float = 18.0,
        approach: float = 0.0,
    ) -> None:
        check_camera(camera_elevation, camera_distance, camera_fovy)
        self.camera_target_xy = np.asarray(camera_target_xy, dtype=float)
        if self.camera_target_xy.shape != (2,):
            raise ValueError(f"camera_target_xy must have 2 coordinates, got {camera_target_xy}.")
        self.camera_elevation = float(camera_elevation)
        self.camera_distance = float(camera_distance)
        self.camera_fovy = float(camera_fovy)
        for key, value in (
            ("stroke_length", stroke_length),
            ("lift_height", lift_height),
            ("brush_width", brush_width),
            ("grain_radius", grain_radius),
            ("grain_damping", grain_damping),
        ):
            if not value > 0:
                raise ValueError(f"{key} must be positive, got {value}.")
        if brush_clearance < 0:
            raise ValueError(f"brush_clearance must be >= 0 (metres above the table), got {brush_clearance}.")
        if not grain_spacing > 2 * grain_radius:
            raise ValueError(
                f"grain_spacing ({grain_spacing} m) must exceed a grain's diameter ({2 * grain_radius} m): "
                "the grains start apart."
            )
        if brush_clearance + lift_height / 4 <= 2 * grain_radius:
            raise ValueError(
                f"At home the brush hovers brush_clearance + lift_height / 4 = {brush_clearance + lift_height / 4} m "
                f"above the table, which must clear the grains' tops ({2 * grain_radius} m)."
            )
        self.stroke_start_x = float(stroke_start_x)
        self.stroke_length = float(stroke_length)
        self.start_y = float(start_y)
        self.stroke_shift = float(stroke_shift)
        self.lift_height = float(lift_height)
        self.brush_clearance = float(brush_clearance)
        self.brush_width = float(brush_width)
        self.grain_radius = float(grain_radius)
        self.grain_spacing = float(grain_spacing)
        self.grain_damping = float(grain_damping)
        self.spread_low = np.asarray(spread_low, dtype=float)
        self.spread_high = np.asarray(spread_high, dtype=float)
        if self.spread_low.shape != (2,) or not np.all(self.spread_low < self.spread_high):
            raise ValueError(f"Need spread_low < spread_high, (x, y) each, got {spread_low} and {spread_high}.")
        self.zone_low = np.asarray(zone_low, dtype=float)
        self.zone_high = np.asarray(zone_high, dtype=float)
        if self.zone_low.shape != (2,) or not np.all(self.zone_low < self.zone_high):
            raise ValueError(f"Need zone_low < zone_high, (x, y) each, got {zone_low} and {zone_high}.")
        self.offset = np.array(BRUSH_OFFSET)
        # Rounded to the micrometre the scene's XML writes, so the array is the simulated initial state.
        self._initial_xy = hex_lattice(self.spread_low, self.spread_high, self.grain_spacing).round(6)
        if fraction_inside(self._initial_xy, self.zone_low - grain_radius, self.zone_high + grain_radius) > 0:
            raise ValueError("The grains' spread must lie outside the zone (by a grain radius): move spread or zone.")
        behind = self.stroke_start_x + BRISTLE_DEPTH / 2 + self.grain_radius
        if behind >= self._initial_xy[:, 0].min():
            raise ValueError(
                f"stroke_start_x ({self.stroke_start_x} m) must put the brush behind the grains: its front face "
                f"at x = {behind - self.grain_radius:.4f} m reaches the first grains at x = "
                f"{self._initial_xy[:, 0].min() - self.grain_radius:.4f} m."
            )
        home_brush = np.array(
            [self.stroke_start_x, self.start_y, TABLE_TOP_Z + self.brush_clearance + self.lift_height / 4]
        )
        workspace = Box(np.array(workspace_low), np.array(workspace_high))
        lowest = workspace.low[2] + self.offset[2]
        if lowest < TABLE_TOP_Z:
            raise ValueError(
                f"The workspace lets the bristles into the table: end-effector z must stay >= "
                f"{TABLE_TOP_Z - self.offset[2]:.4f} m, got workspace_low z = {workspace.low[2]}."
            )
        super().__init__(
            n_waypoints=n_waypoints,
            n_periods=n_periods,
            period_s=period_s,
            workspace=workspace,
            waypoint_bounds=Box(np.array(waypoint_low), np.array(waypoint_high)),
            home=home_brush - self.offset,
            play_region=Box(np.array(play_low), np.array(play_high)),
            approach=approach,
        )
        if not np.all(self.waypoint_bounds.contains(self.exemplary_trajectory(0.01).positions)):
            raise ValueError("The waypoint bounds must contain the exemplary strokes.")

    # --------------------------------------------------------------------------- geometry
    @property
    def n_grains(self) -> int:
        """Number of grains (the lattice points of the spread)."""
        return len(self._initial_xy)

    def brush_bottom(self, ee_positions: np.ndarray) -> np.ndarray:
        """Brush bottom-centre positions (..., 3) in metres for end-effector positions (..., 3)."""
        return np.asarray(ee_positions) + self.offset

    @property
    def initial_positions(self) -> np.ndarray:
        """(G, 3) grain centres of the initial state, metres."""
        return np.column_stack([self._initial_xy, np.full(self.n_grains, TABLE_TOP_Z + self.grain_radius)])

    # ----------------------------------------------------------------------------------- scene
    def _tool_xml(self) -> str:
        bx, by, bz = self.offset
        half_w = self.brush_width / 2
        back_top = bz + BRISTLE_HEIGHT + BACK_HEIGHT
        # The handle runs from the back's top centre through the grasp point and a little beyond it.
        direction = -np.array([bx, by, back_top]) / np.linalg.norm([bx, by, back_top])
        end = 0.03 * direction
        contact = 'condim="1" priority="2" solref="0.005 1"'
        return f"""
      <geom name="tool_bristles" type="box" size="{BRISTLE_DEPTH / 2} {half_w} {BRISTLE_HEIGHT / 2}"
            pos="{bx} {by} {bz + BRISTLE_HEIGHT / 2}" rgba="0.1 0.1 0.1 1" {contact}/>
      <geom name="tool_back" type="box" size="{BACK_DEPTH / 2} {half_w + 0.004} {BACK_HEIGHT / 2}"
            pos="{bx} {by} {bz + BRISTLE_HEIGHT + BACK_HEIGHT / 2}" rgba="0.12 0.22 0.62 1" {contact}/>
      <geom name="tool_handle" type="capsule" size="{HANDLE_RADIUS}"
            fromto="{bx} {by} {back_top} {end[0]:.5f} {end[1]:.5f} {end[2]:.5f}" rgba="0.12 0.22 0.62 1" {contact}/>"""

    def _camera_xml(self) -> str:
        """The camera on the far side (+y), looking at its target at ``camera_elevation``."""
        target = np.array([*self.camera_target_xy, TABLE_TOP_Z])
        return far_side_camera_xml(target, self.camera_elevation, self.camera_distance, self.camera_fovy)

    def _world_xml(self) -> str:
        r = self.grain_radius
        mass = GRAIN_DENSITY * 4 / 3 * np.pi * r**3
        grains = []
        for i, (x, y) in enumerate(self._initial_xy):
            joints = "".join(
                f'<joint name="grain_{i}_{axis}" type="slide" axis="{vec}" damping="{self.grain_damping}"/>'
                for axis, vec in (("x", "1 0 0"), ("y", "0 1 0"))
            )
            grains.append(
                f'\n    <body name="grain_{i}" pos="{x:.6f} {y:.6f} {TABLE_TOP_Z + r}">{joints}'
                f'<geom name="grain_{i}" type="sphere" size="{r}" mass="{mass:.6g}" condim="1" group="3" '
                f'material="grain"/>'
                f'<geom name="grain_{i}_visual" type="mesh" mesh="grain" mass="0" contype="0" conaffinity="0" '
                f'material="grain"/></body>'
            )
        low = np.minimum(self.spread_low, self.zone_low) - MAT_MARGIN
        high = np.maximum(self.spread_high, self.zone_high) + MAT_MARGIN
        mat_c, mat_h = (low + high) / 2, (high - low) / 2
        zone_c, zone_h = (self.zone_low + self.zone_high) / 2, (self.zone_high - self.zone_low) / 2
        visual = 'contype="0" conaffinity="0"'
        return (
            f"""
    <geom name="table" type="box" size="0.45 0.42 0.02" pos="0 0 {TABLE_TOP_Z - 0.02}" material="table" {visual}/>
    <geom name="mat" type="box" size="{mat_h[0]:.6f} {mat_h[1]:.6f} 0.0005" """
            f"""pos="{mat_c[0]:.6f} {mat_c[1]:.6f} {TABLE_TOP_Z + 0.0005}" material="mat" {visual}/>
    <geom name="zone" type="box" size="{zone_h[0]:.6f} {zone_h[1]:.6f} 0.0005" """
            f"""pos="{zone_c[0]:.6f} {zone_c[1]:.6f} {TABLE_TOP_Z + 0.0015}" material="zone" {visual}/>
    {self._camera_xml()}
    <light name="top_light" pos="0 0 {TABLE_TOP_Z + 1.5}" dir="0 0 -1" diffuse="0.8 0.8 0.8" """
            f"""castshadow="false"/>{"".join(grains)}"""
        )

    def _assets_xml(self) -> str:
        r = self.grain_radius
        # MuJoCo's subdivided icosahedron (80 faces): 1/10 the triangles of a sphere geom, cheaper to draw.
        return (
            f"""
    <mesh name="grain" builtin="sphere" params="1" scale="{r} {r} {r}"/>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.48 0.33" rgb2="0.55 0.42 0.28" width="64" """
            f"""height="64"/>
    <material name="table" texture="wood" texrepeat="6 6"/>
    <material name="mat" rgba="0.9 0.9 0.87 1"/>
    <material name="zone" rgba="0.3 0.3 0.32 1"/>
    <material name="grain" rgba="{GRAIN_RGBA}"/>"""
        )

    def scene(self) -> SceneSpec:
        return SceneSpec(
            assets=self._assets_xml(),
            world=self._world_xml(),
            equality="",
            camera="top",
            option=_GRAIN_OPTION,
            tool=self._tool_xml(),
        )

    # ------------------------------------------------------------------------------ accessors
    def grain_positions(self, physics) -> np.ndarray:
        """(G, 3) grain centres in metres (world frame), from a MuJoCo ``Physics``."""
        ids = [physics.body_id(f"grain_{i}") for i in range(self.n_grains)]
        return physics.data.xpos[ids].copy()

    def object_state(self, physics) -> np.ndarray:
        """(G, 3) grain centres in metres; row i is grain i."""
        return self.grain_positions(physics)

    def in_zone(self, positions: np.ndarray) -> float:
        """Fraction of the grains (G, >=2) whose centres lie inside the zone (dimensionless)."""
        return fraction_inside(positions, self.zone_low, self.zone_high)

    def effect(self, initial: np.ndarray, final: np.ndarray) -> float:
        """Rise of the fraction of grains whose centres lie inside the zone (dimensionless, in [-1, 1]).

        The grains start outside the zone, so this is the fraction swept in: 0 standing still, 1
        when every grain has been swept in. It counts where the grains end, not how far they
        moved: grains pushed anywhere but into the zone add nothing. The default four strokes
        sweep in nearly all of them, a single stroke about a third.
        """
        return self.in_zone(final) - self.in_zone(initial)

    # ------------------------------------------------------------------------- hidden motion
    def exemplary_motion(self, t: np.ndarray) -> np.ndarray:
        """Sweeping strokes: (T, 3) end-effector positions in metres at times ``t`` (s).

        The brush's bottom centre follows the formula of the class docstring (down and toward
        the zone in the first half of each period, lifted back in the second, shifting along y),
        and the end effector is ``BRUSH_OFFSET`` from it.
        """
        t = np.asarray(t, dtype=float)
        theta = 2 * np.pi * t / self.period_s
        x = self.stroke_start_x + self.stroke_length * (1 - np.cos(theta)) / 2
        y = self.start_y + self.stroke_shift * t / self.period_s
        z = TABLE_TOP_Z + self.brush_clearance + self.lift_height * ((1 - np.sin(theta)) / 2) ** 2
        return np.stack([x, y, z], axis=1) - self.offset
