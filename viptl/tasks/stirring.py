"""Stirring: circle a spoon through two colours of granular food in a tray until they mix.

Physics model (chosen for the simulation budget, see ``StirringTask``): the food is a monolayer of
spheres that slide in the tray's plane (two slide joints each, no floor contact), pulled gently
toward the tray centre as if the tray floor were a shallow bowl, with viscous drag for floor
friction and frictionless sphere-sphere contacts. The spoon is the task's tool, a rigid part of
the end effector, and pushes the grains; the embodiments are visual only.
"""

from __future__ import annotations

import functools

import numpy as np

from viptl.tasks.base import Box, SceneSpec, Task, check_camera, far_side_camera_xml

TABLE_TOP_Z = 0.40
"""Height of the table surface in metres (world frame)."""

TRAY_FLOOR_THICKNESS = 0.008
"""The tray floor is a plate of this thickness lying on the table, metres."""

FLOOR_Z = TABLE_TOP_Z + TRAY_FLOOR_THICKNESS
"""Height of the tray floor (the surface the grains lie on) in metres."""

WALL_THICKNESS = 0.02
"""Thickness of the tray walls, metres (thick, so that squeezed grains cannot be pushed through)."""

SPOON_TIP_OFFSET = (0.0, 0.11, -0.15)
"""Position (m) of the spoon tip (the centre of the bottom of its head) in the end-effector frame.

The handle rises from the head toward -y to the grasp point (the end-effector origin), so the hand
or gripper sits beside the head rather than above it and hides little of the food from the top camera.
"""

SPOON_HEAD_RADIUS = 0.015
"""Radius of the spoon's head (a flat-bottomed vertical cylinder that pushes the grains), metres."""

SPOON_HEAD_HEIGHT = 0.03
"""Height of the spoon's head above its tip, metres."""

SPOON_HANDLE_RADIUS = 0.005

GRAIN_DENSITY = 1000.0
"""kg/m^3 (food is about as dense as water); a 6 mm grain weighs 0.9 g."""

GRAIN_GAP = 0.0005
"""Gap between neighbouring grains of the initial lattice, metres."""

GRAIN_COLOURS = ("0.95 0.55 0.10 1", "0.22 0.62 0.18 1")
"""RGBA of the two grain groups: orange (label 0, the -x half) and green (label 1, the +x half)."""

SETTLE_S = 3.0
"""Simulated seconds the grains settle for (at construction) before they become the initial state."""

_GRAIN_OPTION = 'integrator="implicitfast" solver="CG" iterations="50" tolerance="1e-6"'


def mixing_index(positions: np.ndarray, labels: np.ndarray, k: int = 6) -> float:
    """How mixed two groups of grains are, from the labels of each grain's nearest neighbours.

    For every grain, the fraction of its ``k`` nearest neighbours (Euclidean, in the coordinates
    given) that carry the other label, averaged over the grains and divided by the same average
    expected if the labels were assigned at random (``n_other / (n - 1)`` for each grain).

    0 means no grain has a neighbour of the other colour; two separated halves score about
    ``(boundary grains) / n`` (≈ 0.1 for the default tray); a random mixture scores ≈ 1; a
    perfectly interleaved (alternating) arrangement scores above 1.

    Args:
        positions: (G, D) grain positions (e.g. x, y in metres).
        labels: (G,) group label of each grain; exactly two distinct values.
        k: neighbours per grain (at most G - 1).
    """
    positions = np.asarray(positions, dtype=float)
    labels = np.asarray(labels)
    if positions.ndim != 2 or len(positions) != len(labels):
        raise ValueError(f"Need positions (G, D) and labels (G,), got {positions.shape} and {labels.shape}.")
    values, counts = np.unique(labels, return_counts=True)
    if len(values) != 2:
        raise ValueError(f"The mixing index needs exactly two labels, got {values.tolist()}.")
    n = len(labels)
    k = min(int(k), n - 1)
    if k < 1:
        raise ValueError("The mixing index needs at least one neighbour per grain.")
    dist = np.linalg.norm(positions[:, None, :] - positions[None, :, :], axis=-1)
    np.fill_diagonal(dist, np.inf)
    neighbours = np.argpartition(dist, k - 1, axis=1)[:, :k]
    observed = (labels[neighbours] != labels[:, None]).mean(axis=1)
    n_other = np.where(labels == values[0], counts[1], counts[0])
    expected = n_other / (n - 1)
    return float(observed.mean() / expected.mean())


@functools.lru_cache(maxsize=1)
def _icosphere() -> tuple[str, str]:
    """Vertices and faces (MJCF strings) of a unit icosphere with 80 faces.

    The grains are drawn with this mesh: MuJoCo's built-in sphere has ~900 triangles, and 200 of
    them cost ~11 ms per frame in the software renderer against ~2 ms for this mesh.
    """
    t = (1 + 5**0.5) / 2
    verts = [
        np.array(p, dtype=float)
        for p in (
            (-1, t, 0),
            (1, t, 0),
            (-1, -t, 0),
            (1, -t, 0),
            (0, -1, t),
            (0, 1, t),
            (0, -1, -t),
            (0, 1, -t),
            (t, 0, -1),
            (t, 0, 1),
            (-t, 0, -1),
            (-t, 0, 1),
        )
    ]
    faces = [
        (0, 11, 5),
        (0, 5, 1),
        (0, 1, 7),
        (0, 7, 10),
        (0, 10, 11),
        (1, 5, 9),
        (5, 11, 4),
        (11, 10, 2),
        (10, 7, 6),
        (7, 1, 8),
        (3, 9, 4),
        (3, 4, 2),
        (3, 2, 6),
        (3, 6, 8),
        (3, 8, 9),
        (4, 9, 5),
        (2, 4, 11),
        (6, 2, 10),
        (8, 6, 7),
        (9, 8, 1),
    ]
    verts = [v / np.linalg.norm(v) for v in verts]
    midpoints: dict[tuple[int, int], int] = {}

    def mid(a: int, b: int) -> int:
        key = (min(a, b), max(a, b))
        if key not in midpoints:
            v = verts[a] + verts[b]
            verts.append(v / np.linalg.norm(v))
            midpoints[key] = len(verts) - 1
        return midpoints[key]

    split = []
    for a, b, c in faces:
        ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
        split += [(a, ab, ca), (b, bc, ab), (c, ca, bc), (ab, bc, ca)]
    vertex = " ".join(f"{x:.5f}" for v in verts for x in v)
    face = " ".join(str(i) for f in split for i in f)
    return vertex, face


def _hex_lattice(half: float, spacing: float) -> np.ndarray:
    """(P, 2) points of a hexagonal lattice inside the square [-half, half]^2, rows along x.

    The rows are shifted by a quarter spacing so that no point lies on x = 0 (the colour border).
    """
    row_step = spacing * np.sqrt(3) / 2
    points = []
    for j in range(int(np.floor(2 * half / row_step)) + 1):
        y = -half + j * row_step
        offset = (0.5 * (j % 2) + 0.25) * spacing
        for x in np.arange(-half + offset, half + 1e-12, spacing):
            points.append((x, y))
    return np.array(points)


@functools.lru_cache(maxsize=16)
def _settled_xy(assets: str, world: str, tool: str, home: tuple[float, float, float], n_grains: int) -> tuple:
    """Grain positions (x, y) after ``SETTLE_S`` s of simulation with the spoon held at ``home``.

    Cached per scene, so that building a task again (or the same task for another embodiment)
    costs nothing. The positions are written back into the MJCF as the grains' initial poses.
    """
    import mujoco  # the task is a description; only settling its initial state needs a simulator

    x, y, z = home
    xml = f"""
<mujoco model="stirring_settle">
  <compiler autolimits="true"/>
  <option timestep="0.002" {_GRAIN_OPTION}/>
  <asset>{assets}
  </asset>
  <worldbody>{world}
    <body name="ee" mocap="true" pos="{x} {y} {z}">{tool}
    </body>
  </worldbody>
</mujoco>"""
    model = mujoco.MjModel.from_xml_string(xml)
    data = mujoco.MjData(model)
    ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"grain_{i}") for i in range(n_grains)]
    mujoco.mj_forward(model, data)
    mujoco.mj_step(model, data, nstep=int(round(SETTLE_S / model.opt.timestep)))
    if data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number or not np.all(np.isfinite(data.qpos)):
        raise RuntimeError("The grains did not settle stably; check the grain and tray parameters.")
    return tuple(map(tuple, data.xpos[ids, :2].round(6)))


class StirringTask(Task):
    """Two colours of granular food fill a square tray; the end effector holds a spoon in them.

    The food is ``n_grains`` spheres of radius ``grain_radius``, orange in the -x half and green in
    the +x half. To fit the budget (a few hundred grains at well under a millisecond per physics
    step) they form one layer that moves in the tray's plane only: each grain has two slide joints
    (x, y) and no floor contact, viscous drag (``grain_damping``) stands for floor friction, and a
    weak spring toward the tray centre stands for a shallow bowl of curvature ``bowl_curvature``
    (the horizontal pull of gravity on a floor ``z = curvature * r^2 / 2``). The bowl lets the food
    flow back behind the spoon, so stirring swirls and mixes it instead of digging a trench.
    Grains cannot be crushed into the floor or thrown out of the tray. The initial state is the
    lattice settled for ``SETTLE_S`` s around the spoon at home, so an episode starts at rest.

    The spoon (the task's ``tool``) is a blue vertical cylinder head with a handle rising toward
    -y to the grasp point (``SPOON_TIP_OFFSET``). Positions, boxes and the trajectory are those of
    the end effector (the grasp point); the spoon tip is at ``ee + SPOON_TIP_OFFSET``.

    The exemplary motion circles the spoon head counter-clockwise around the tray centre, one
    circle per period, with a radius that grows smoothly from 0 to ``circle_radius`` during the
    first period, so it starts at rest at home. It is hidden from every method: only the score and
    the oracle ``trajectory`` objective read it.

    Args:
        n_waypoints: L, waypoints per period (5 in the paper).
        n_periods: circles per execution.
        period_s: seconds per circle.
        circle_radius: radius of the exemplary circles of the spoon head, metres.
        tray_size: inner side of the square tray, metres.
        wall_height: height of the tray walls above its floor, metres.
        grain_radius: radius of the food grains, metres.
        n_grains: number of grains (at most what one layer of the tray holds).
        bowl_curvature: curvature (1/m) of the bowl the centring spring mimics; 0 makes the floor flat.
        grain_damping: viscous drag on each grain's planar motion, N s/m.
        workspace_low, workspace_high: corners of the box the end effector is kept in, metres.
        waypoint_low, waypoint_high: corners of the box each waypoint is searched in, metres.
        play_low, play_high: corners of the box random play moves the end effector in, metres
            (the spoon head in the food).
        camera_elevation: angle of the camera's line of sight above the table, degrees. It sits on
            the tray's far side (+y), opposite the agent, and looks at ``camera_target_xy`` on
            the table from ``camera_distance``. 90 looks straight down, where the hand hides about
            a third of the tray. At 55 the hand, 15 cm above the food, projects beyond the tray's
            near wall, so both embodiments' videos show the whole tray.
        camera_distance: distance of the camera from its target, metres.
        camera_target_xy: (x, y) on the table the camera looks at, metres.
        camera_fovy: the camera's vertical field of view, degrees.
        approach: periods over which a skill blends from home onto its motion, the default of
            ``policy.approach`` (:class:`~viptl.tasks.base.Task`).

    The default boxes fit the default tray, grains and spoon; the constructor refuses boxes that
    would let the spoon head reach the walls, the floor or above the wall tops, and names the
    allowed ranges.
    """

    name = "stirring"
    effect_threshold = 0.1
    """Increase of the mixing index (dimensionless, see ``effect``) that counts as stirring."""

    def __init__(
        self,
        n_waypoints: int = 5,
        n_periods: int = 4,
        period_s: float = 2.0,
        circle_radius: float = 0.05,
        tray_size: float = 0.2,
        wall_height: float = 0.035,
        grain_radius: float = 0.006,
        n_grains: int = 200,
        bowl_curvature: float = 1.0,
        grain_damping: float = 0.005,
        workspace_low: tuple[float, float, float] = (-0.068, -0.178, 0.561),
        workspace_high: tuple[float, float, float] = (0.068, -0.042, 0.588),
        waypoint_low: tuple[float, float, float] = (-0.065, -0.175, 0.561),
        waypoint_high: tuple[float, float, float] = (0.065, -0.045, 0.578),
        play_low: tuple[float, float, float] = (-0.06, -0.17, 0.561),
        play_high: tuple[float, float, float] = (0.06, -0.05, 0.567),
        camera_elevation: float = 55.0,
        camera_distance: float = 1.2,
        camera_target_xy: tuple[float, float] = (0.0, -0.03),
        camera_fovy: float = 17.0,
        approach: float = 0.0,
    ) -> None:
        check_camera(camera_elevation, camera_distance, camera_fovy)
        self.camera_target_xy = np.asarray(camera_target_xy, dtype=float)
        if self.camera_target_xy.shape != (2,):
            raise ValueError(f"camera_target_xy must have 2 coordinates, got {camera_target_xy}.")
        self.camera_elevation = float(camera_elevation)
        self.camera_distance = float(camera_distance)
        self.camera_fovy = float(camera_fovy)
        if grain_radius <= 0 or tray_size <= 0 or wall_height <= 0:
            raise ValueError(
                f"grain_radius, tray_size and wall_height must be positive, "
                f"got {grain_radius}, {tray_size}, {wall_height}."
            )
        if n_grains < 2:
            raise ValueError(f"Need at least 2 grains (two colours), got n_grains={n_grains}.")
        if bowl_curvature < 0 or grain_damping <= 0:
            raise ValueError(f"Need bowl_curvature >= 0 and grain_damping > 0, got {bowl_curvature}, {grain_damping}.")
        if wall_height <= 2 * grain_radius:
            raise ValueError(f"The walls ({wall_height} m) must be taller than a grain ({2 * grain_radius} m).")
        self.circle_radius = float(circle_radius)
        self.tray_size = float(tray_size)
        self.wall_height = float(wall_height)
        self.grain_radius = float(grain_radius)
        self.n_grains = int(n_grains)
        self.bowl_curvature = float(bowl_curvature)
        self.grain_damping = float(grain_damping)
        self.tip_offset = np.array(SPOON_TIP_OFFSET)
        # The spoon head stands half a grain radius above the floor: its side covers the grains'
        # equators, so it pushes them horizontally (planar grains cannot be crushed in any case).
        home_tip = np.array([0.0, 0.0, FLOOR_Z + 0.5 * grain_radius])
        workspace = Box(np.array(workspace_low), np.array(workspace_high))
        self._check_spoon_stays_in_tray(workspace)
        home = home_tip - self.tip_offset
        if not workspace.contains(home):
            raise ValueError(
                f"The home position {home.round(4).tolist()} (the spoon head at the tray centre, half a grain radius "
                f"above the floor) lies outside the workspace box: the default boxes fit the default grain radius only."
            )
        super().__init__(
            n_waypoints=n_waypoints,
            n_periods=n_periods,
            period_s=period_s,
            workspace=workspace,
            waypoint_bounds=Box(np.array(waypoint_low), np.array(waypoint_high)),
            home=home,
            play_region=Box(np.array(play_low), np.array(play_high)),
            approach=approach,
        )
        circles = self.exemplary_motion(np.linspace(0.0, 2 * self.period_s, 400))
        if not np.all(self.waypoint_bounds.contains(circles)):
            raise ValueError("The waypoint bounds must contain the exemplary circles (circle_radius around home).")
        self.grain_labels, lattice = self._initial_lattice()
        settled = _settled_xy(
            self._assets_xml(), self._world_xml(lattice), self._tool_xml(), tuple(self.home.tolist()), self.n_grains
        )
        self._initial_xy = np.array(settled)

    # --------------------------------------------------------------------------- geometry
    @property
    def tip_limit(self) -> float:
        """Largest |x| or |y| (m, from the tray centre) of the spoon tip that keeps the head a
        grain diameter plus 4 mm from the walls, so it cannot pin grains against them."""
        return self.tray_size / 2 - SPOON_HEAD_RADIUS - 2 * self.grain_radius - 0.004

    def spoon_tip(self, ee_positions: np.ndarray) -> np.ndarray:
        """Spoon-tip positions (..., 3) in metres for end-effector positions (..., 3)."""
        return np.asarray(ee_positions) + self.tip_offset

    def _check_spoon_stays_in_tray(self, workspace: Box) -> None:
        low = self.spoon_tip(workspace.low)
        high = self.spoon_tip(workspace.high)
        lim = self.tip_limit
        if np.any(np.abs(np.concatenate([low[:2], high[:2]])) > lim + 1e-9):
            raise ValueError(
                f"The workspace lets the spoon head reach the tray walls: its tip must keep |x|, |y| <= {lim:.4f} m, "
                f"i.e. end-effector x in [{-lim:.4f}, {lim:.4f}] and y in "
                f"[{-lim - self.tip_offset[1]:.4f}, {lim - self.tip_offset[1]:.4f}]."
            )
        z_min = FLOOR_Z + 0.25 * self.grain_radius
        z_max = FLOOR_Z + self.wall_height
        if low[2] < z_min - 1e-9 or high[2] > z_max + 1e-9:
            raise ValueError(
                f"The workspace must keep the spoon tip between {z_min:.4f} m (just above the tray floor) and "
                f"{z_max:.4f} m (the wall tops): end-effector z in [{z_min - self.tip_offset[2]:.4f}, "
                f"{z_max - self.tip_offset[2]:.4f}]."
            )
        reach = self.circle_radius
        if reach <= 0 or reach > lim + 1e-9:
            raise ValueError(
                f"circle_radius must lie in (0, {lim:.4f}] m so the circles stay in the tray, got {reach}."
            )

    def _initial_lattice(self) -> tuple[np.ndarray, np.ndarray]:
        """Labels (G,) and (G, 2) lattice positions: the G lattice points nearest the tray centre,
        clear of the walls and of the spoon head at home."""
        r = self.grain_radius
        points = _hex_lattice(self.tray_size / 2 - r - GRAIN_GAP, 2 * r + GRAIN_GAP)
        home_tip = self.spoon_tip(self.home)[:2]
        clear = np.linalg.norm(points - home_tip, axis=1) > SPOON_HEAD_RADIUS + r + GRAIN_GAP
        points = points[clear]
        if len(points) < self.n_grains:
            raise ValueError(
                f"One layer of {2 * r} m grains in a {self.tray_size} m tray holds at most {len(points)} grains, "
                f"got n_grains={self.n_grains}."
            )
        order = np.argsort(np.hypot(points[:, 0], points[:, 1]), kind="stable")
        points = points[order[: self.n_grains]]
        labels = (points[:, 0] > 0).astype(int)
        return labels, points

    # ----------------------------------------------------------------------------------- scene
    def _tool_xml(self) -> str:
        tx, ty, tz = self.tip_offset
        top = tz + SPOON_HEAD_HEIGHT
        # The handle runs from the head's top through the grasp point and a little beyond it.
        direction = -np.array([tx, ty, top]) / np.linalg.norm([tx, ty, top])
        end = 0.03 * direction
        contact = 'condim="1" priority="2" solref="0.005 1"'
        return f"""
      <geom name="tool_head" type="cylinder" size="{SPOON_HEAD_RADIUS} {SPOON_HEAD_HEIGHT / 2}"
            pos="{tx} {ty} {tz + SPOON_HEAD_HEIGHT / 2}" rgba="0.12 0.22 0.62 1" {contact}/>
      <geom name="tool_handle" type="capsule" size="{SPOON_HANDLE_RADIUS}"
            fromto="{tx} {ty} {top} {end[0]:.5f} {end[1]:.5f} {end[2]:.5f}" rgba="0.12 0.22 0.62 1" {contact}/>"""

    def _camera_xml(self) -> str:
        """The camera on the tray's far side (+y), looking at its target at ``camera_elevation``."""
        target = np.array([*self.camera_target_xy, TABLE_TOP_Z])
        return far_side_camera_xml(target, self.camera_elevation, self.camera_distance, self.camera_fovy)

    def _world_xml(self, grain_xy: np.ndarray) -> str:
        r = self.grain_radius
        a = self.tray_size / 2
        w = WALL_THICKNESS / 2
        h = self.wall_height / 2
        span = a + WALL_THICKNESS
        walls = "".join(
            f'\n    <geom name="tray_wall_{i}" type="box" size="{sx} {sy} {h}" pos="{px} {py} {FLOOR_Z + h}"'
            ' material="tray_wall"'
            f' condim="1" priority="1" solref="0.005 1"/>'
            for i, (sx, sy, px, py) in enumerate(
                [(span, w, 0, a + w), (span, w, 0, -a - w), (w, span, a + w, 0), (w, span, -a - w, 0)]
            )
        )
        mass = GRAIN_DENSITY * 4 / 3 * np.pi * r**3
        # The horizontal pull of gravity on a bowl floor z = c rho^2 / 2 is m g c rho: a spring k = m g c.
        stiffness = mass * 9.81 * self.bowl_curvature
        grains = []
        for i, ((x, y), label) in enumerate(zip(grain_xy, self.grain_labels)):
            joints = "".join(
                f'<joint name="grain_{i}_{axis}" type="slide" axis="{vec}" damping="{self.grain_damping}"'
                f' stiffness="{stiffness:.6g}" springref="{-q:.6f}"/>'
                for axis, vec, q in (("x", "1 0 0", x), ("y", "0 1 0", y))
            )
            grains.append(
                f'\n    <body name="grain_{i}" pos="{x:.6f} {y:.6f} {FLOOR_Z + r}">{joints}'
                f'<geom name="grain_{i}" type="sphere" size="{r}" mass="{mass:.6g}" condim="1" group="3" '
                f'material="grain_{label}"/>'
                f'<geom name="grain_{i}_visual" type="mesh" mesh="grain" mass="0" contype="0" conaffinity="0" '
                f'material="grain_{label}"/></body>'
            )
        return (
            f"""
    <geom name="table" type="box" size="0.45 0.42 0.02" pos="0 0 {TABLE_TOP_Z - 0.02}" material="table" """
            f"""contype="0" conaffinity="0"/>
    <geom name="tray_floor" type="box" size="{span} {span} {TRAY_FLOOR_THICKNESS / 2}" """
            f"""pos="0 0 {TABLE_TOP_Z + TRAY_FLOOR_THICKNESS / 2}"
          material="tray_floor" contype="0" conaffinity="0"/>{walls}
    {self._camera_xml()}
    <light name="top_light" pos="0 0 {TABLE_TOP_Z + 1.5}" dir="0 0 -1" """
            f"""diffuse="0.8 0.8 0.8" castshadow="false"/>{"".join(grains)}"""
        )

    def _assets_xml(self) -> str:
        vertex, face = _icosphere()
        r = self.grain_radius
        return (
            f"""
    <mesh name="grain" vertex="{vertex}" face="{face}" scale="{r} {r} {r}"/>
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.48 0.33" rgb2="0.55 0.42 0.28" width="64" """
            f"""height="64"/>
    <material name="table" texture="wood" texrepeat="6 6"/>
    <material name="tray_floor" rgba="0.93 0.93 0.9 1"/>
    <material name="tray_wall" rgba="0.2 0.26 0.38 1"/>
    <material name="grain_0" rgba="{GRAIN_COLOURS[0]}"/>
    <material name="grain_1" rgba="{GRAIN_COLOURS[1]}"/>"""
        )

    def scene(self) -> SceneSpec:
        return SceneSpec(
            assets=self._assets_xml(),
            world=self._world_xml(self._initial_xy),
            equality="",
            camera="top",
            option=_GRAIN_OPTION,
            tool=self._tool_xml(),
        )

    # ------------------------------------------------------------------------------ accessors
    def granule_positions(self, physics) -> np.ndarray:
        """(G, 3) grain centres in metres (world frame), from a MuJoCo ``Physics``."""
        ids = [physics.body_id(f"grain_{i}") for i in range(self.n_grains)]
        return physics.data.xpos[ids].copy()

    def object_state(self, physics) -> np.ndarray:
        """(G, 3) grain centres in metres; row i is grain i, of colour ``grain_labels[i]``."""
        return self.granule_positions(physics)

    @property
    def initial_positions(self) -> np.ndarray:
        """(G, 3) grain centres of the settled initial state, metres."""
        return np.column_stack([self._initial_xy, np.full(self.n_grains, FLOOR_Z + self.grain_radius)])

    def mixing(self, positions: np.ndarray) -> float:
        """Mixing index (see ``mixing_index``) of grain positions (G, >=2) in the tray plane."""
        return mixing_index(np.asarray(positions)[:, :2], self.grain_labels)

    def effect(self, initial: np.ndarray, final: np.ndarray) -> float:
        """Increase of the mixing index of the two colours, in the tray plane (dimensionless).

        Mixing needs displacement, but displacement alone (pushing the food aside, turning it as a
        whole) does not mix it, so the effect counts only the change of which colour neighbours
        which. The settled initial state scores ≈ 0.1, a random mixture ≈ 1; four default circles
        raise it by ≈ 0.4 (two by ≈ 0.2), standing still by 0.
        """
        return self.mixing(final) - self.mixing(initial)

    @staticmethod
    def mean_displacement(initial: np.ndarray, final: np.ndarray) -> float:
        """Mean grain displacement between two ``object_state`` arrays, metres."""
        return float(np.linalg.norm(np.asarray(final) - np.asarray(initial), axis=1).mean())

    def in_tray(self, positions: np.ndarray) -> np.ndarray:
        """(G,) bool: grain centres (G, 3) inside the tray (within a grain radius of its inner walls)."""
        positions = np.asarray(positions)
        lim = self.tray_size / 2 - self.grain_radius + 0.002
        return np.all(np.abs(positions[:, :2]) <= lim, axis=1) & (
            np.abs(positions[:, 2] - FLOOR_Z - self.grain_radius) < 0.002
        )

    # ------------------------------------------------------------------------- hidden motion
    def exemplary_motion(self, t: np.ndarray) -> np.ndarray:
        """Circles of the spoon around the tray centre: (T, 3) positions in metres at times ``t`` (s).

        Counter-clockwise seen from above, one circle per period, at constant height. The radius
        grows as ``circle_radius * (1 - cos(pi t / period_s)) / 2`` over the first period and then
        stays at ``circle_radius``, so the motion starts at rest at home (the tray centre) and is
        exactly periodic from the second period on, for any t >= 0.
        """
        t = np.asarray(t, dtype=float)
        phase = 2 * np.pi * t / self.period_s
        ramp = np.where(t < self.period_s, (1 - np.cos(np.pi * np.minimum(t, self.period_s) / self.period_s)) / 2, 1.0)
        radius = self.circle_radius * ramp
        x = self.home[0] + radius * np.cos(phase)
        y = self.home[1] + radius * np.sin(phase)
        z = np.full_like(t, self.home[2])
        return np.stack([x, y, z], axis=1)
