"""Rope winding: wind a rope around a fixed vertical spool by circling the spool's axis."""

from __future__ import annotations

import numpy as np

from viptl.tasks.base import Box, SceneSpec, Task

TABLE_TOP_Z = 0.40
"""Height of the table surface in metres (world frame)."""


def wrap_angle(vertices: np.ndarray, axis_xy: np.ndarray) -> float:
    """Winding angle (radians) of a polyline about a vertical axis.

    The sum, along the polyline from its first vertex to its last, of the change in the angle
    ``atan2(y - ay, x - ax)`` of successive vertices about the axis through ``axis_xy``, each
    change wrapped into [-pi, pi): the cumulative, unwrapped angle the polyline sweeps about the
    axis. Positive is counter-clockwise seen from above (+z), the direction of the exemplary
    winding; n full turns of a helix about the axis give 2 pi n, a straight radial line 0.

    Args:
        vertices: (V, 3) or (V, 2) vertex positions in metres, ordered from the fixed end.
        axis_xy: (2,) position of the vertical axis in the table plane, metres.

    Returns:
        The winding angle in radians (0 for fewer than two vertices).
    """
    vertices = np.asarray(vertices, dtype=float)
    if vertices.ndim != 2 or vertices.shape[1] not in (2, 3):
        raise ValueError(f"vertices must be a (V, 3) or (V, 2) array, got shape {vertices.shape}.")
    axis_xy = np.asarray(axis_xy, dtype=float)
    if axis_xy.shape != (2,):
        raise ValueError(f"axis_xy must have 2 coordinates, got shape {axis_xy.shape}.")
    if len(vertices) < 2:
        return 0.0
    rel = vertices[:, :2] - axis_xy
    angles = np.arctan2(rel[:, 1], rel[:, 0])
    steps = np.diff(angles)
    steps = (steps + np.pi) % (2 * np.pi) - np.pi
    return float(steps.sum())


class RopeTask(Task):
    """A rope lies on a table, one end pinned at the foot of a vertical spool, the other held.

    Layout (seen from above, the spool's axis at ``spool_xy``): the rope leaves the spool along
    +x, folds back in a U-turn of diameter ``fold_width`` and returns toward the spool, ending
    at the held end, the home position, at ``circle_radius`` from the axis. Folded like this it
    lies within a narrow angle about the axis, so its initial winding angle is small (about
    ``atan(fold_width / circle_radius)``).

    The exemplary motion circles the spool's axis counter-clockwise seen from above, starting
    at rest at the home position: the angular speed eases in over the first half period, then
    stays constant, so that ``n_periods`` periods make ``n_periods`` turns. Per turn the circle's
    radius shrinks by ``radius_shrink`` and its height rises by ``rise``, so the rope wraps the
    spool in a helix rather than on top of itself. It is hidden from every method: only the
    score and the oracle ``trajectory`` objective read it.

    Args:
        n_waypoints: L, waypoints per period.
        n_periods: turns per execution.
        period_s: seconds per turn.
        circle_radius: distance of the home position (the held end) from the spool's axis, m;
            the radius of the first exemplary turn.
        radius_shrink: decrease of the exemplary circle's radius per turn, m.
        rise: rise of the exemplary circle per turn, m (about a rope diameter or more).
        hold_height: height of the held end above the table at home, m.
        spool_xy: (x, y) of the spool's axis on the table, m.
        spool_radius: radius of the spool, m.
        spool_height: height of the spool above the table, m.
        rope_length: length of the rope along its initial layout, m.
        rope_count: number of rope vertices (the flex's resolution).
        rope_radius: radius of the rope, m.
        fold_width: diameter of the rope's initial U-turn, m.
        workspace_low, workspace_high: corners of the box the end effector is kept in, m.
        waypoint_low, waypoint_high: corners of the box each waypoint is searched in, m.
        play_low, play_high: corners of the box where task-agnostic random play moves the end
            effector, m; both None (default) means the waypoint box.
    """

    name = "rope"
    effect_threshold = 2 * np.pi
    """Winding angle (radians) of the rope about the spool that counts as winding: one full turn."""

    def __init__(
        self,
        n_waypoints: int = 7,
        n_periods: int = 3,
        period_s: float = 2.0,
        circle_radius: float = 0.12,
        radius_shrink: float = 0.01,
        rise: float = 0.012,
        hold_height: float = 0.01,
        spool_xy: tuple[float, float] = (-0.08, 0.0),
        spool_radius: float = 0.02,
        spool_height: float = 0.10,
        rope_length: float = 0.65,
        rope_count: int = 33,
        rope_radius: float = 0.005,
        fold_width: float = 0.05,
        workspace_low: tuple[float, float, float] = (-0.3, -0.25, 0.405),
        workspace_high: tuple[float, float, float] = (0.3, 0.25, 0.6),
        waypoint_low: tuple[float, float, float] = (-0.25, -0.17, 0.41),
        waypoint_high: tuple[float, float, float] = (0.09, 0.17, 0.5),
        play_low: tuple[float, float, float] | None = None,
        play_high: tuple[float, float, float] | None = None,
    ) -> None:
        positive = {
            "circle_radius": circle_radius,
            "spool_radius": spool_radius,
            "spool_height": spool_height,
            "rope_length": rope_length,
            "rope_radius": rope_radius,
            "fold_width": fold_width,
        }
        for key, value in positive.items():
            if not value > 0:
                raise ValueError(f"{key} must be positive (metres), got {value}.")
        if radius_shrink < 0 or rise < 0 or hold_height < 0:
            raise ValueError(
                f"radius_shrink, rise and hold_height must be >= 0 (metres), got {radius_shrink}, {rise}, {hold_height}."
            )
        if rope_count < 3:
            raise ValueError(f"rope_count must be >= 3, got {rope_count}.")
        if rope_length / (rope_count - 1) <= 2 * rope_radius:
            raise ValueError(
                f"The rope's vertex spacing ({rope_length / (rope_count - 1):.4f} m) must exceed its diameter "
                f"({2 * rope_radius:.4f} m): use fewer vertices or a thinner rope."
            )
        if fold_width >= circle_radius:
            raise ValueError(f"fold_width ({fold_width} m) must be smaller than circle_radius ({circle_radius} m).")
        final_radius = circle_radius - n_periods * radius_shrink
        if final_radius <= spool_radius + 2 * rope_radius:
            raise ValueError(
                f"The last exemplary turn ({final_radius:.3f} m from the axis) would hit the spool: "
                "reduce radius_shrink or n_periods, or enlarge circle_radius."
            )
        if hold_height + n_periods * rise > spool_height:
            raise ValueError("The exemplary helix would rise above the spool: reduce rise or n_periods.")
        if (play_low is None) != (play_high is None):
            raise ValueError("Give both play_low and play_high, or neither.")
        self.circle_radius = float(circle_radius)
        self.radius_shrink = float(radius_shrink)
        self.rise = float(rise)
        self.hold_height = float(hold_height)
        self.spool_xy = np.asarray(spool_xy, dtype=float)
        if self.spool_xy.shape != (2,):
            raise ValueError(f"spool_xy must have 2 coordinates, got {spool_xy}.")
        self.spool_radius = float(spool_radius)
        self.spool_height = float(spool_height)
        self.rope_length = float(rope_length)
        self.rope_count = int(rope_count)
        self.rope_radius = float(rope_radius)
        self.fold_width = float(fold_width)
        self._layout = self._initial_layout()
        home = self._layout[-1].copy()
        home[2] = TABLE_TOP_Z + self.hold_height
        self._start_angle = float(np.arctan2(home[1] - self.spool_xy[1], home[0] - self.spool_xy[0]))
        super().__init__(
            n_waypoints=n_waypoints,
            n_periods=n_periods,
            period_s=period_s,
            workspace=Box(np.array(workspace_low), np.array(workspace_high)),
            waypoint_bounds=Box(np.array(waypoint_low), np.array(waypoint_high)),
            home=home,
            play_region=None if play_low is None else Box(np.array(play_low), np.array(play_high)),
        )
        circles = self.exemplary_trajectory(0.01).positions
        if not np.all(self.waypoint_bounds.contains(circles)):
            raise ValueError("The waypoint bounds must contain the exemplary circles around the spool.")

    # --------------------------------------------------------------------------- geometry
    def _initial_layout(self) -> np.ndarray:
        """(rope_count, 3) initial rope vertices (m): out along +x, a U-turn, back to home.

        The path is parameterised by arc length from the pinned end at the spool's surface;
        its reach D is chosen so the path is exactly ``rope_length`` long.
        """
        r_start = self.spool_radius + self.rope_radius  # the pinned end touches the spool
        half = self.fold_width / 2
        x_home = np.sqrt(self.circle_radius**2 - self.fold_width**2)
        if x_home <= r_start:
            raise ValueError("circle_radius is too small for the fold: the held end would lie inside the spool.")
        # out leg (D - r_start) + U-turn (pi * half) + back leg (D - x_home) = rope_length
        reach = (self.rope_length + r_start + x_home - np.pi * half) / 2
        if reach <= x_home:
            raise ValueError("rope_length is too short for this layout: lengthen the rope or shrink the fold.")
        out_len, turn_len = reach - r_start, np.pi * half
        s = np.linspace(0.0, self.rope_length, self.rope_count)
        x = np.empty_like(s)
        y = np.empty_like(s)
        leg1 = s <= out_len
        x[leg1], y[leg1] = r_start + s[leg1], 0.0
        turn = (s > out_len) & (s <= out_len + turn_len)
        a = (s[turn] - out_len) / half  # angle along the U-turn, 0 .. pi
        x[turn], y[turn] = reach + half * np.sin(a), half - half * np.cos(a)
        leg2 = s > out_len + turn_len
        x[leg2], y[leg2] = reach - (s[leg2] - out_len - turn_len), self.fold_width
        z = np.full_like(s, TABLE_TOP_Z + self.rope_radius + 0.001)
        return np.stack([x + self.spool_xy[0], y + self.spool_xy[1], z], axis=1)

    # ----------------------------------------------------------------------------------- scene
    def scene(self) -> SceneSpec:
        points = " ".join(f"{v:.5f}" for v in self._layout.ravel())
        elements = " ".join(f"{i} {i + 1}" for i in range(self.rope_count - 1))
        sx, sy = self.spool_xy
        held = self.rope_count - 1
        world = f"""
    <geom name="table" type="box" size="0.45 0.42 0.02" pos="0 0 {TABLE_TOP_Z - 0.02}" material="table"/>
    <camera name="top" pos="0 0 {TABLE_TOP_Z + 0.9}" xyaxes="1 0 0 0 1 0" fovy="42"/>
    <light name="top_light" pos="0 0 {TABLE_TOP_Z + 1.5}" dir="0 0 -1" diffuse="0.8 0.8 0.8" castshadow="false"/>
    <geom name="spool" type="cylinder" size="{self.spool_radius} {self.spool_height / 2}"
          pos="{sx} {sy} {TABLE_TOP_Z + self.spool_height / 2}" material="spool" friction="0.8 0.01 0.001"/>
    <geom name="spool_cap" type="cylinder" size="{self.spool_radius * 0.55} 0.002"
          pos="{sx} {sy} {TABLE_TOP_Z + self.spool_height + 0.002}" material="spool_cap" contype="0" conaffinity="0"/>
    <flexcomp name="rope" type="direct" dim="1" point="{points}" element="{elements}"
              radius="{self.rope_radius}" rgba="0.15 0.9 0.1 1" mass="0.04">
      <edge equality="true"/>
      <elasticity young="1e7" poisson="0.3" damping="0.002"/>
      <contact condim="3" friction="0.6" selfcollide="none"/>
      <pin id="0"/>
    </flexcomp>"""
        equality = f'<connect name="hold" body1="rope_{held}" body2="{{ee}}" anchor="0 0 0" solref="0.004 1"/>'
        assets = """
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.48 0.33" rgb2="0.55 0.42 0.28" width="64" height="64"/>
    <material name="table" texture="wood" texrepeat="6 6"/>
    <material name="spool" rgba="0.12 0.22 0.72 1" specular="0.3"/>
    <material name="spool_cap" rgba="0.9 0.9 0.92 1"/>"""
        return SceneSpec(
            assets=assets,
            world=world,
            equality=equality,
            camera="top",
            option='integrator="discrete" solver="Newton"',
        )

    # ------------------------------------------------------------------------------ accessors
    @staticmethod
    def rope_vertices(physics) -> np.ndarray:
        """(rope_count, 3) rope vertex positions in metres, from the pinned end to the held end."""
        return physics.flex_vertices("rope")

    def spool_wrap_angle(self, physics) -> float:
        """Winding angle (radians) of the rope about the spool's axis; see :func:`wrap_angle`."""
        return wrap_angle(self.rope_vertices(physics), self.spool_xy)

    def object_state(self, physics) -> np.ndarray:
        """(rope_count, 3) rope vertex positions in metres."""
        return self.rope_vertices(physics)

    def effect(self, initial: np.ndarray, final: np.ndarray) -> float:
        """Winding angle (radians) of the rope about the spool in ``final``; ``initial`` is not used.

        The initial layout already sweeps a small angle about the axis (well below the
        threshold); the effect is the final winding itself, as ``spool_wrap_angle`` reads it.
        """
        return wrap_angle(final, self.spool_xy)

    # ------------------------------------------------------------------------- hidden motion
    def turned_angle(self, t: np.ndarray) -> np.ndarray:
        """Angle (radians) the exemplary motion has turned about the spool's axis by time ``t`` (s).

        The angular speed eases in as ``omega (1 - cos(pi t / r)) / 2`` over the first half
        period ``r = period_s / 2``, then stays at ``omega = 2 pi / period_s``: from then on every
        period is one full turn, a quarter turn behind a motion that started at full speed.
        """
        t = np.asarray(t, dtype=float)
        omega = 2 * np.pi / self.period_s
        ramp = self.period_s / 2
        eased = omega * (t / 2 - ramp / (2 * np.pi) * np.sin(np.pi * np.minimum(t, ramp) / ramp))
        return np.where(t < ramp, eased, omega * (t - ramp / 2))

    def exemplary_motion(self, t: np.ndarray) -> np.ndarray:
        """Circles about the spool's axis from home: (T, 3) positions in metres at times ``t`` (s).

        Counter-clockwise seen from above, at rest at t = 0 (see :meth:`turned_angle`). The
        radius shrinks by ``radius_shrink`` and the height rises by ``rise`` per turn for the
        first ``n_periods`` turns (the helix); past them the motion keeps circling at the last
        radius and height, so longer demonstrations neither hit the spool nor leave it.
        """
        turned = self.turned_angle(t)
        turns = np.minimum(turned / (2 * np.pi), self.n_periods)
        radius = self.circle_radius - self.radius_shrink * turns
        angle = self._start_angle + turned
        x = self.spool_xy[0] + radius * np.cos(angle)
        y = self.spool_xy[1] + radius * np.sin(angle)
        z = self.home[2] + self.rise * turns
        return np.stack([x, y, z], axis=1)
