"""What every task defines: its workspace, its search space, its scene and its hidden evaluation motion.

A task is pure description: it knows nothing of the optimiser, and it reads the simulation only
through named accessors (``cloth_vertices(physics)``), never through raw ``qpos`` indices.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field

import numpy as np

from viptl.core.types import Trajectory


@dataclass(frozen=True)
class Box:
    """An axis-aligned box in metres: ``low`` (3,) and ``high`` (3,)."""

    low: np.ndarray
    high: np.ndarray

    def __post_init__(self) -> None:
        low = np.asarray(self.low, dtype=float)
        high = np.asarray(self.high, dtype=float)
        if low.shape != (3,) or high.shape != (3,):
            raise ValueError(f"Box corners must have 3 coordinates each, got {low.shape} and {high.shape}.")
        if not np.all(low < high):
            raise ValueError(f"Box needs low < high on every axis, got low={low.tolist()} high={high.tolist()}.")
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def clip(self, points: np.ndarray) -> np.ndarray:
        """Project points (..., 3) onto the box."""
        return np.clip(points, self.low, self.high)

    def contains(self, points: np.ndarray, atol: float = 1e-9) -> np.ndarray:
        """Boolean (...) mask of the points (..., 3) inside the box (with tolerance ``atol`` m)."""
        points = np.asarray(points)
        return np.all((points >= self.low - atol) & (points <= self.high + atol), axis=-1)

    @property
    def centre(self) -> np.ndarray:
        return (self.low + self.high) / 2


def check_camera(elevation_deg: float, distance: float, fovy_deg: float) -> None:
    """Refuse a camera that cannot be placed: ``camera_elevation`` outside (0, 90] degrees, ``camera_distance``
    not > 0 (metres) or ``camera_fovy`` outside (0, 180) degrees (the task keys of :func:`far_side_camera_xml`)."""
    if not 0 < elevation_deg <= 90:
        raise ValueError(f"camera_elevation must lie in (0, 90] degrees, got {elevation_deg}.")
    if not distance > 0 or not 0 < fovy_deg < 180:
        raise ValueError(
            f"Need camera_distance > 0 (metres) and camera_fovy in (0, 180) degrees, got {distance}, {fovy_deg}."
        )


def far_side_camera_xml(
    target: np.ndarray, elevation_deg: float, distance: float, fovy_deg: float, name: str = "top"
) -> str:
    """MJCF of a camera on the +y side of ``target`` (the side opposite the agent) looking at it.

    Args:
        target: (3,) point the camera looks at, metres.
        elevation_deg: angle of the line of sight above the table plane, degrees in (0, 90];
            90 looks straight down.
        distance: distance of the camera from ``target``, metres.
        fovy_deg: vertical field of view, degrees.
        name: the camera's name.

    Image x runs along world +x; image y is the line of sight's back direction crossed with it
    (world +y when looking straight down).
    """
    e = np.radians(elevation_deg)
    back = np.array([0.0, np.cos(e), np.sin(e)])  # from the target to the camera
    pos = np.asarray(target, dtype=float) + distance * back
    up = np.cross(back, [1.0, 0.0, 0.0])
    return (
        f'<camera name="{name}" pos="{pos[0]:.6f} {pos[1]:.6f} {pos[2]:.6f}" '
        f'xyaxes="1 0 0 {up[0]:.6f} {up[1]:.6f} {up[2]:.6f}" fovy="{fovy_deg:g}"/>'
    )


@dataclass(frozen=True)
class FlexBand:
    """A stretch of a 1-D flex drawn in its own colour: a look, not a part of the physics.

    The vertices ``first`` .. ``last`` (inclusive, in the flex's order) are drawn as a chain of
    capsules of ``radius`` metres in ``rgba`` over the flex itself; draw it a little thicker
    than the flex is drawn so that it shows on top. Segmentation reads the capsules as the flex
    itself, so agent masks are unchanged.
    """

    flex: str
    first: int
    last: int
    radius: float
    rgba: tuple[float, float, float, float]


@dataclass(frozen=True)
class SceneSpec:
    """MJCF fragments a task contributes to a simulated scene.

    Attributes:
        assets: XML inserted inside ``<asset>`` (textures, materials).
        world: XML inserted inside ``<worldbody>`` (table, objects, camera).
        equality: XML inserted inside ``<equality>``; the placeholder ``{ee}`` is replaced by the
            name of the end-effector body, so the task can attach objects to whichever agent holds them.
        camera: name of the camera whose frames the objectives see.
        option: attributes of ``<option>`` the task's physics needs (integrator, solver), e.g.
            ``'integrator="implicitfast" solver="Newton"'``; the backend adds the timestep.
        tool: XML of geoms rigidly attached to the end effector (a spoon), in the end-effector
            frame, inserted as children of the agent's mocap body for every embodiment. Tool
            geoms must be named ``tool*``: they belong to the task, not to the agent mask.
        timestep: the physics step (seconds) the task's objects are tuned and tested at; the
            backend uses it unless told otherwise (``backend.timestep``).
        flex_render_radius: flex name -> radius in metres the flex is *drawn* with, where it
            differs from its physical radius (a rope thin in physics, visible to a camera). Only
            the rendered frames and masks see it: the physics never does.
        flex_bands: stretches of flexes drawn in another colour (a rope whose held end is
            marked), see :class:`FlexBand`. Like ``flex_render_radius``, only the frames see them.
    """

    assets: str
    world: str
    equality: str
    camera: str
    option: str = ""
    tool: str = ""
    timestep: float = 0.002
    flex_render_radius: dict[str, float] = field(default_factory=dict)
    flex_bands: tuple["FlexBand", ...] = ()


class Task(abc.ABC):
    """A periodic manipulation task.

    Every task also names its object state (``object_state``) and the effect the skill should
    have on it (``effect`` above ``effect_threshold``), so that tests can check, for every task
    alike, that the exemplary motion achieves the effect and standing still does not.

    Args:
        n_waypoints: L, the number of single-period waypoints the policy is given.
        n_periods: how many periods one execution lasts.
        period_s: duration of one period in seconds.
        workspace: box the end effector is kept inside (metres).
        waypoint_bounds: box each waypoint is searched in (metres); inside ``workspace``.
        home: (3,) end-effector start position in metres; every episode starts here.
        play_region: box (metres) where task-agnostic random play moves the end effector: where
            the objects are, so that play interacts with them. Defaults to ``waypoint_bounds``.
        approach: periods (>= 0) over which this task's skills blend from ``home`` onto their
            motion: the run passes it as ``policy.approach`` when that is null, its default
            (:class:`viptl.policy.rhythmic.RhythmicPolicy`). 0 starts a
            skill on its first position, the backend moving the end effector there from home
            before t = 0, unrecorded and unscored.
    """

    name: str = "task"
    effect_threshold: float = 0.0
    """``effect(...)`` above this means the skill's effect happened (task units, see ``effect``)."""

    def __init__(
        self,
        n_waypoints: int,
        n_periods: int,
        period_s: float,
        workspace: Box,
        waypoint_bounds: Box,
        home: np.ndarray,
        play_region: Box | None = None,
        approach: float = 0.0,
    ) -> None:
        if n_waypoints < 3:
            raise ValueError(f"A rhythmic policy needs at least 3 waypoints per period, got n_waypoints={n_waypoints}.")
        if n_periods < 1:
            raise ValueError(f"n_periods must be >= 1, got {n_periods}.")
        if period_s <= 0:
            raise ValueError(f"period_s must be positive (seconds), got {period_s}.")
        if not (np.isfinite(approach) and approach >= 0):
            raise ValueError(f"task.approach must be a number of periods >= 0, got {approach}.")
        home = np.asarray(home, dtype=float)
        if not workspace.contains(waypoint_bounds.low) or not workspace.contains(waypoint_bounds.high):
            raise ValueError("The waypoint bounds must lie inside the workspace box.")
        if not workspace.contains(home):
            raise ValueError(f"The home position {home.tolist()} lies outside the workspace box.")
        self.n_waypoints = n_waypoints
        self.n_periods = n_periods
        self.period_s = float(period_s)
        self.workspace = workspace
        self.waypoint_bounds = waypoint_bounds
        self.home = home
        self.approach = float(approach)
        self.play_region = waypoint_bounds if play_region is None else play_region
        if not workspace.contains(self.play_region.low) or not workspace.contains(self.play_region.high):
            raise ValueError("The play region must lie inside the workspace box.")

    @property
    def duration_s(self) -> float:
        """Length of one execution in seconds (n_periods * period_s)."""
        return self.n_periods * self.period_s

    @property
    def parameter_bounds(self) -> np.ndarray:
        """(2, 3L) bounds of the flattened waypoints ``[x1, y1, z1, x2, ...]`` in metres."""
        return np.stack(
            [np.tile(self.waypoint_bounds.low, self.n_waypoints), np.tile(self.waypoint_bounds.high, self.n_waypoints)]
        )

    @abc.abstractmethod
    def scene(self) -> SceneSpec:
        """MJCF fragments of the task's objects for the MuJoCo backend."""

    @abc.abstractmethod
    def object_state(self, physics) -> np.ndarray:
        """The manipulated objects' state as an array (e.g. cloth vertices (V, 3), metres)."""

    @abc.abstractmethod
    def effect(self, initial: np.ndarray, final: np.ndarray) -> float:
        """How much of the task's effect happened between two ``object_state`` arrays."""

    @abc.abstractmethod
    def exemplary_motion(self, t: np.ndarray) -> np.ndarray:
        """The hidden exemplary motion: (T, 3) positions in metres at times ``t`` (T,) in seconds.

        Defined for any t >= 0 (it continues past ``duration_s``, e.g. for longer human demos).
        For evaluation, the oracle ``trajectory`` objective and human demonstrations only: no
        method may read it.
        """

    def exemplary_trajectory(self, dt: float) -> Trajectory:
        """The exemplary motion sampled every ``dt`` s over ``duration_s`` (evaluation only)."""
        t = np.arange(int(round(self.duration_s / dt)) + 1) * dt
        return Trajectory(positions=self.exemplary_motion(t), dt=dt)
