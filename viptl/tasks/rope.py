"""Rope winding: wind a rope around a fixed vertical spool by circling the spool's axis.

Physics model (MuJoCo 4): the rope is a 1-D flex (``flexcomp dim="1"``), a discrete elastic rod
(``<elasticity>``: bending and twist) kept inextensible by edge equality constraints, colliding
with the table, the spool and itself. Elasticity requires the ``discrete`` integrator. Both rope
ends are attached by ``connect`` equalities, to the spool's body and to the end effector.

The rope end at the spool is deliberately *not* a pinned vertex: a pinned vertex has no degrees
of freedom, so a contact between the spool and the rope's first element (near that vertex) has an
almost vanishing Jacobian, on which the Newton solver can diverge within a single step, silently
(no MuJoCo warning). A connected end keeps its vertex's degrees of freedom.
"""

from __future__ import annotations

import numpy as np

from viptl.tasks.base import Box, FlexBand, SceneSpec, Task, check_camera, far_side_camera_xml

TABLE_TOP_Z = 0.40
"""Height of the table surface in metres (world frame)."""

ROPE_MASS = 0.04
"""Total mass of the rope in kg (spread evenly over its vertices)."""

ROPE_YOUNG = 1e7
"""Young's modulus of the rope's bending/twist elasticity in Pa.

With a 5 mm radius the rope bends around a 2 cm spool under its own drag (1e8 is too stiff to wrap,
per the project's MuJoCo notes).
"""

ROPE_FRICTION = 0.6
"""Friction of the rope. Contacts take the larger of the two friction coefficients (MuJoCo's
default mixing), so rope-table contacts use the table's 1.0 and rope-rope contacts 0.6."""

SPOOL_FRICTION = 0.8
"""Friction of rope-spool contacts (the spool's contact priority makes its parameters win)."""

# Newton with pyramidal cones: it converges in a few iterations per step (at most 7 over the
# exemplary episode), so the iteration caps only bound the cost of a pathological step. CG costs
# ~40 % more per step and elliptic cones ~15 % more, with the rope sinking deeper into the spool.
# PGS is unsupported with flexes under ``discrete``.
_ROPE_OPTION = 'integrator="discrete" solver="Newton" cone="pyramidal" iterations="50" ls_iterations="20"'


def wrap_angle(vertices: np.ndarray, axis_xy: np.ndarray) -> float:
    """Winding angle (radians) of a polyline about a vertical axis.

    The sum, along the polyline from its first vertex to its last, of the change in the angle
    ``atan2(y - ay, x - ax)`` of successive vertices about the vertical axis through ``axis_xy``,
    each change wrapped into [-pi, pi): the cumulative, unwrapped angle the polyline sweeps about
    the axis. Positive is counter-clockwise seen from above (+z), the direction of the exemplary
    winding: n turns of a helix about the axis give 2 pi n, a radial straight line 0. Heights are
    ignored. The result is continuous in the vertices except where a segment passes across the
    axis itself (through the spool), where it jumps by 2 pi.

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
    steps = np.diff(np.arctan2(rel[:, 1], rel[:, 0]))
    return float(((steps + np.pi) % (2 * np.pi) - np.pi).sum())


class RopeTask(Task):
    """A rope lies on a table, one end fixed at the foot of a vertical spool, the other held.

    Layout, seen from above with the spool's axis at ``spool_xy``: the rope leaves the spool's
    surface along +x, folds back in a U-turn ``fold_width`` wide and returns toward the spool,
    ending at the held end, the home position, ``circle_radius`` from the axis. Folded like this
    the rope lies within a narrow angle about the axis: its initial winding angle is
    ``atan(fold_width / sqrt(circle_radius^2 - fold_width^2))`` (0.43 rad by default), far below a
    turn; and its slack (rope beyond the straight distance to the hand) is what winding consumes,
    2 pi (spool_radius + rope_radius) per turn.

    The exemplary motion circles the spool's axis counter-clockwise seen from above, starting at
    rest at the home position: the angular speed eases in over the first half period and then
    stays at one turn per period. Per turn the circle's radius shrinks by ``radius_shrink`` and
    its height rises by ``rise``, so that the rope wraps the spool in a helix. With the defaults
    the hand turns 2.75 times in 3 periods and the rope ends wound 2.8 turns (the winding angle
    includes the straight stretch from the spool to the hand), loosely coiled at the spool's foot
    and pulled taut in the last half turn. It is hidden from every method: only the score, the
    oracle ``trajectory`` objective and human demonstrations read it.

    Args:
        n_waypoints: L, waypoints per period.
        n_periods: turns per execution.
        period_s: seconds per turn.
        circle_radius: distance of the home position (the held end) from the spool's axis, m;
            the radius of the first exemplary turn.
        radius_shrink: decrease of the exemplary circle's radius per turn, m.
        rise: rise of the exemplary circle per turn, m.
        hold_height: height of the held end above the table at home, m.
        spool_xy: (x, y) of the spool's axis on the table, m.
        spool_radius: radius of the spool, m.
        spool_height: height of the spool above the table, m.
        rope_length: length of the rope, m. It must exceed what the winding consumes: with the
            defaults, ropes of 0.5 to 0.7 m wind cleanly (0.45 m ends taut early and slips a turn).
        rope_count: number of rope vertices (the flex's resolution).
        rope_radius: radius of the rope, m.
        rope_render_radius: radius the rope is drawn with in the camera's frames, m (None: as
            simulated). Only its look: the physics keeps ``rope_radius``, which winds cheaply
            around a 2 cm spool. The camera's 0.69 m field is 11 mm a pixel at the keypoint
            model's 64 px, so a 1 cm thick rope is one pixel wide, barely visible; a person filming
            a winding would use a rope the camera sees. Drawn 5 cm thick it is 4-5 pixels wide.
        rope_tip_length: length of rope at the held end drawn in ``rope_tip_rgba``, m (None: the
            whole rope in one colour). Only its look, like ``rope_render_radius``. Wound, a
            one-coloured rope is a coil at the spool whatever circle the hand draws, and its
            keypoints gather on the coil; the marked end runs from the coil to the hand, so its
            length and direction are the hand's radius and angle.
        rope_tip_rgba: colour of the marked end (red, green, blue, alpha in [0, 1]).
        fold_width: width of the rope's initial U-turn, m.
        workspace_low, workspace_high: corners of the box the end effector is kept in, m.
        waypoint_low, waypoint_high: corners of the box each waypoint is searched in, m; it must
            contain the exemplary circles.
        play_low, play_high: corners of the box random play moves in, m: around the spool and
            low, so the held rope is dragged over the table and around the spool.
        camera_xy: (x, y) on the table the camera looks at, m.
        camera_fovy: the camera's vertical field of view, degrees.
        camera_elevation: angle of the camera's line of sight above the table, degrees; 90 looks
            straight down. Below 90 the camera sits on the far side (+y), opposite the agent,
            ``camera_distance`` from its target, and the hand's height shows in the frames.
        camera_distance: distance of the camera from its target, m.
        approach: periods over which a skill blends from home onto its motion, the default of
            ``policy.approach`` (:class:`~viptl.tasks.base.Task`). The end effector holds the
            rope, so the move from home to a skill's first position, which the backend makes
            before t = 0 without one, drags the rope unrecorded, and the objective then reads
            its effect with none of its cause; a quarter period blends it in on camera. This
            holds for a demonstration that starts as the scene does, the hand at home: a
            demonstrator who starts mid-cycle moved the rope there off camera, as a skill
            without an approach does, and the run then uses none
            (``policy.approach_from_demo``, :mod:`viptl.policy.demo_start`).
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
        spool_height: float = 0.12,
        rope_length: float = 0.6,
        rope_count: int = 31,
        rope_radius: float = 0.005,
        rope_render_radius: float | None = 0.025,
        rope_tip_length: float | None = 0.2,
        rope_tip_rgba: tuple[float, float, float, float] = (0.85, 0.1, 0.75, 1.0),
        fold_width: float = 0.05,
        workspace_low: tuple[float, float, float] = (-0.3, -0.25, 0.405),
        workspace_high: tuple[float, float, float] = (0.3, 0.25, 0.6),
        waypoint_low: tuple[float, float, float] = (-0.25, -0.17, 0.41),
        waypoint_high: tuple[float, float, float] = (0.09, 0.17, 0.5),
        play_low: tuple[float, float, float] = (-0.25, -0.17, 0.41),
        play_high: tuple[float, float, float] = (0.09, 0.17, 0.47),
        camera_xy: tuple[float, float] = (-0.03, 0.05),
        camera_fovy: float = 42.0,
        camera_elevation: float = 90.0,
        camera_distance: float = 0.9,
        approach: float = 0.25,
    ) -> None:
        lengths = {
            "circle_radius": circle_radius,
            "spool_radius": spool_radius,
            "spool_height": spool_height,
            "rope_length": rope_length,
            "rope_radius": rope_radius,
            "fold_width": fold_width,
        }
        for key, value in lengths.items():
            if not value > 0:
                raise ValueError(f"{key} must be positive (metres), got {value}.")
        if radius_shrink < 0 or rise < 0 or hold_height < 0:
            raise ValueError(
                f"radius_shrink, rise and hold_height must be >= 0 (metres), "
                f"got {radius_shrink}, {rise}, {hold_height}."
            )
        if rope_count < 3:
            raise ValueError(f"rope_count must be >= 3, got {rope_count}.")
        if rope_length / (rope_count - 1) <= 2 * rope_radius:
            raise ValueError(
                f"The rope's vertex spacing ({rope_length / (rope_count - 1):.4f} m) must exceed its diameter "
                f"({2 * rope_radius:.4f} m): use fewer vertices or a thinner rope."
            )
        final_radius = circle_radius - n_periods * radius_shrink
        if final_radius <= spool_radius + 2 * rope_radius:
            raise ValueError(
                f"The last exemplary turn ({final_radius:.3f} m from the axis) would hit the spool: "
                "reduce radius_shrink or n_periods, or enlarge circle_radius."
            )
        if hold_height + n_periods * rise >= spool_height:
            raise ValueError("The exemplary helix would rise above the spool: reduce rise or n_periods.")
        check_camera(camera_elevation, camera_distance, camera_fovy)
        self.camera_elevation = float(camera_elevation)
        self.camera_distance = float(camera_distance)
        self.camera_xy = np.asarray(camera_xy, dtype=float)
        if self.camera_xy.shape != (2,):
            raise ValueError(f"camera_xy must have 2 coordinates, got {camera_xy}.")
        self.camera_fovy = float(camera_fovy)
        self.spool_xy = np.asarray(spool_xy, dtype=float)
        if self.spool_xy.shape != (2,):
            raise ValueError(f"spool_xy must have 2 coordinates, got {spool_xy}.")
        self.circle_radius = float(circle_radius)
        self.radius_shrink = float(radius_shrink)
        self.rise = float(rise)
        self.hold_height = float(hold_height)
        self.spool_radius = float(spool_radius)
        self.spool_height = float(spool_height)
        self.rope_length = float(rope_length)
        self.rope_count = int(rope_count)
        self.rope_radius = float(rope_radius)
        if rope_render_radius is not None and not rope_render_radius > 0:
            raise ValueError(f"rope_render_radius must be positive (metres) or null, got {rope_render_radius}.")
        self.rope_render_radius = None if rope_render_radius is None else float(rope_render_radius)
        self.fold_width = float(fold_width)
        self._layout = self._initial_layout()
        spacing = self.rope_length / (self.rope_count - 1)
        if rope_tip_length is not None and not spacing <= rope_tip_length <= self.rope_length:
            raise ValueError(
                f"rope_tip_length must span at least one rope element ({spacing:.3f} m) and at most the rope "
                f"({self.rope_length} m), or be null, got {rope_tip_length}."
            )
        self.rope_tip_length = None if rope_tip_length is None else float(rope_tip_length)
        self.rope_tip_rgba = tuple(float(c) for c in rope_tip_rgba)
        if len(self.rope_tip_rgba) != 4 or not all(0 <= c <= 1 for c in self.rope_tip_rgba):
            raise ValueError(f"rope_tip_rgba must be 4 values in [0, 1], got {rope_tip_rgba}.")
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
            play_region=Box(np.array(play_low), np.array(play_high)),
            approach=approach,
        )
        if not np.all(self.waypoint_bounds.contains(self.exemplary_trajectory(0.01).positions)):
            raise ValueError("The waypoint bounds must contain the exemplary circles around the spool.")

    # --------------------------------------------------------------------------- geometry
    def _initial_layout(self) -> np.ndarray:
        """(rope_count, 3) initial rope vertices in metres, from the spool's surface to home.

        Out along +x from the spool's surface to a reach D, a half-circle U-turn of diameter
        ``fold_width``, back along -x to home; D makes the path exactly ``rope_length`` long, and
        the vertices are evenly spaced along it.
        """
        r_start = self.spool_radius + self.rope_radius  # the fixed end touches the spool
        half = self.fold_width / 2
        if self.fold_width >= self.circle_radius:
            raise ValueError(
                f"fold_width ({self.fold_width} m) must be smaller than circle_radius ({self.circle_radius} m)."
            )
        x_home = np.sqrt(self.circle_radius**2 - self.fold_width**2)
        if x_home <= r_start + self.rope_radius:
            raise ValueError("circle_radius is too small for the fold: the held end would lie against the spool.")
        # (D - r_start) out + pi * half around + (D - x_home) back = rope_length
        reach = (self.rope_length + r_start + x_home - np.pi * half) / 2
        if reach <= x_home:
            raise ValueError("rope_length is too short for this layout: lengthen the rope or narrow the fold.")
        out_len, turn_len = reach - r_start, np.pi * half
        s = np.linspace(0.0, self.rope_length, self.rope_count)
        x = np.empty_like(s)
        y = np.empty_like(s)
        out = s <= out_len
        x[out], y[out] = r_start + s[out], 0.0
        turn = (s > out_len) & (s <= out_len + turn_len)
        a = (s[turn] - out_len) / half  # angle travelled around the U-turn, 0 .. pi
        x[turn], y[turn] = reach + half * np.sin(a), half - half * np.cos(a)
        back = s > out_len + turn_len
        x[back], y[back] = reach - (s[back] - out_len - turn_len), self.fold_width
        z = np.full_like(s, TABLE_TOP_Z + self.rope_radius + 0.001)  # 1 mm above the table
        return np.stack([x + self.spool_xy[0], y + self.spool_xy[1], z], axis=1)

    # ----------------------------------------------------------------------------------- scene
    def scene(self) -> SceneSpec:
        points = " ".join(f"{v:.8f}" for v in self._layout.ravel())
        elements = " ".join(f"{i} {i + 1}" for i in range(self.rope_count - 1))
        sx, sy = self.spool_xy
        h = self.spool_height
        # The camera looks at the spool and the area the rope sweeps (its U-turn reaches ~0.35 m
        # in +x, its loops ~0.25 m around the spool while it is wound).
        cam_x, cam_y = self.camera_xy
        world = (
            f"""
    <geom name="table" type="box" size="0.45 0.42 0.02" pos="0 0 {TABLE_TOP_Z - 0.02}" material="table"/>
    {self._camera_xml()}
    <light name="top_light" pos="{cam_x} {cam_y} {TABLE_TOP_Z + 1.5}" dir="0 0 -1" diffuse="0.8 0.8 0.8" """
            f"""castshadow="false"/>
    <body name="spool" pos="{sx} {sy} {TABLE_TOP_Z}">
      <geom name="spool" type="cylinder" size="{self.spool_radius} {h / 2}" pos="0 0 {h / 2}" material="spool"
            friction="{SPOOL_FRICTION} 0.01 0.001" solref="0.004 1" priority="1"/>
      <geom name="spool_cap" type="cylinder" size="{self.spool_radius * 0.55} 0.001" pos="0 0 {h + 0.001}"
            material="spool_cap" contype="0" conaffinity="0"/>
    </body>
    <flexcomp name="rope" type="direct" dim="1" point="{points}" element="{elements}"
              radius="{self.rope_radius}" rgba="0.15 0.9 0.1 1" mass="{ROPE_MASS}">
      <edge equality="true" solref="0.002 1"/>
      <elasticity young="{ROPE_YOUNG}" poisson="0.3" damping="0.002"/>
      <contact condim="3" friction="{ROPE_FRICTION}" solref="0.005 1" selfcollide="auto"/>
    </flexcomp>"""
        )
        held = self.rope_count - 1
        # Both ends by connect equalities at their initial positions (see the module docstring);
        # solref 0.004 s keeps the held end within ~5 mm of the hand (0.02 s lags by centimetres).
        equality = (
            '<connect name="rope_anchor" body1="rope_0" body2="spool" anchor="0 0 0" solref="0.004 1"/>'
            f'<connect name="rope_hold" body1="rope_{held}" body2="{{ee}}" anchor="0 0 0" solref="0.004 1"/>'
        )
        assets = (
            """
    <texture name="wood" type="2d" builtin="checker" rgb1="0.62 0.48 0.33" rgb2="0.55 0.42 0.28" width="64" """
            """height="64"/>
    <material name="table" texture="wood" texrepeat="6 6"/>
    <material name="spool" rgba="0.12 0.22 0.72 1" specular="0.3"/>
    <material name="spool_cap" rgba="0.9 0.9 0.92 1"/>"""
        )
        render_radius = {} if self.rope_render_radius is None else {"rope": self.rope_render_radius}
        bands = ()
        if self.rope_tip_length is not None:
            # Drawn 2 mm thicker than the rope so that it shows over it.
            n_tip = int(round(self.rope_tip_length / (self.rope_length / (self.rope_count - 1))))
            drawn = self.rope_radius if self.rope_render_radius is None else self.rope_render_radius
            bands = (
                FlexBand("rope", self.rope_count - 1 - n_tip, self.rope_count - 1, drawn + 0.002, self.rope_tip_rgba),
            )
        return SceneSpec(
            assets=assets,
            world=world,
            equality=equality,
            camera="top",
            option=_ROPE_OPTION,
            flex_render_radius=render_radius,
            flex_bands=bands,
        )

    def _camera_xml(self) -> str:
        """The camera, ``camera_distance`` from its target on the +y side at ``camera_elevation``."""
        target = np.array([*self.camera_xy, TABLE_TOP_Z])
        if self.camera_elevation == 90.0:
            # Straight down, as pos + xyaxes: the scene's XML is hashed into the keys of the cached
            # play data and keypoint models, so this text must stay as it is for the default view.
            cam_x, cam_y = self.camera_xy
            return (
                f'<camera name="top" pos="{cam_x} {cam_y} {TABLE_TOP_Z + self.camera_distance}" xyaxes="1 0 0 0 1 0" '
                f'fovy="{self.camera_fovy:g}"/>'
            )
        return far_side_camera_xml(target, self.camera_elevation, self.camera_distance, self.camera_fovy)

    # ------------------------------------------------------------------------------ accessors
    @staticmethod
    def rope_vertices(physics) -> np.ndarray:
        """(rope_count, 3) rope vertex positions in metres, from the spool's end to the held end."""
        return physics.flex_vertices("rope")

    def spool_wrap_angle(self, physics) -> float:
        """Winding angle (radians) of the rope about the spool's axis, counted from the spool's end.

        See :func:`wrap_angle`: positive counter-clockwise seen from above (the exemplary
        direction); 2 pi per turn, including the straight stretch from the spool to the hand.
        """
        return wrap_angle(self.rope_vertices(physics), self.spool_xy)

    def object_state(self, physics) -> np.ndarray:
        """(rope_count, 3) rope vertex positions in metres."""
        return self.rope_vertices(physics)

    def effect(self, initial: np.ndarray, final: np.ndarray) -> float:
        """Winding angle (radians) of the rope about the spool in ``final`` (``initial`` unused).

        The rope starts almost unwound (0.43 rad by default); the effect is the final winding
        itself, as ``spool_wrap_angle`` reads it.
        """
        return wrap_angle(final, self.spool_xy)

    # ------------------------------------------------------------------------- hidden motion
    def _turned(self, t: np.ndarray) -> np.ndarray:
        """Angle (radians) the exemplary motion has turned about the spool's axis by time ``t`` (s).

        The angular speed eases in as ``omega (1 - cos(pi t / r)) / 2`` over the first half period
        ``r = period_s / 2`` and then stays at ``omega = 2 pi / period_s``: from then on every
        period is one turn, a quarter turn behind a motion that would have started at full speed.
        """
        t = np.asarray(t, dtype=float)
        omega = 2 * np.pi / self.period_s
        ramp = self.period_s / 2
        eased = omega * (t / 2 - ramp / (2 * np.pi) * np.sin(np.pi * np.minimum(t, ramp) / ramp))
        return np.where(t < ramp, eased, omega * (t - ramp / 2))

    def exemplary_motion(self, t: np.ndarray) -> np.ndarray:
        """Circles about the spool's axis from home: (T, 3) positions in metres at times ``t`` (s).

        Counter-clockwise seen from above, at rest at t = 0 (see :meth:`_turned`). The radius
        shrinks by ``radius_shrink`` and the height rises by ``rise`` per turn for the first
        ``n_periods`` turns; past them the motion keeps circling at the last radius and height
        (so a longer demonstration neither hits the spool nor rises off it, though the rope,
        wound tight, then no longer winds: the hand drags it taut around the spool).
        """
        turned = self._turned(t)
        turns = np.minimum(turned / (2 * np.pi), self.n_periods)
        radius = self.circle_radius - self.radius_shrink * turns
        angle = self._start_angle + turned
        x = self.spool_xy[0] + radius * np.cos(angle)
        y = self.spool_xy[1] + radius * np.sin(angle)
        z = self.home[2] + self.rise * turns
        return np.stack([x, y, z], axis=1)
