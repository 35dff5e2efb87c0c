"""The real-robot safety layer: a workspace box, and speed and acceleration limits, enforced in our code.

**The model.** The tool follows the commanded twist after a delay: command latency, the arm's own
velocity lag and the age of the feedback add up to at most ``reaction_s``. A first-order lag of
time constant tau never takes the tool further than the delayed command would (its position is a
running average of the commanded one), but its feedback trails the command by about tau times
the speed, more while braking: count it as 2 tau (sqrt(2) tau is the least that covers a stop
braking at the acceleration limit). The measured position is off the true one by at most
``margin_m`` per axis (feedback noise). Commands are sent every ``dt`` seconds; each holds until
the next.

**The rule.** Every twist sent passes :meth:`SafetyLimits.clip`. A non-finite command becomes zero
(brake). On each axis the speed toward each face is bounded by the speed from which the arm can
still stop before it: with d the distance from the measured position to the face less
``margin_m``, T = ``reaction_s`` + dt and a = ``max_accel`` / sqrt(3) (the deceleration each axis
is sure of when all three brake at once within the acceleration limit), v <= a (sqrt(T^2 + 2 d /
a) - T), the largest v with v T + v^2 / (2 a) <= d (:meth:`SafetyLimits.approach_speed`); at d
<= 0 (within the margin, or outside the box) no motion toward that face, only back. That bound
reads the commands in flight as equal to the one being chosen: true in a steady approach, not
while braking, when they are faster. So the speed is also bounded by the same stop counted from
where the commands already sent will take the tool: v dt + v^2 / (2 a) <= d - (how far the
commands sent within the last ``reaction_s`` may still move it toward the face). In a steady
approach the two bounds are the same number; braking, the second is the smaller. A sample
repeated after dropped ones is older than ``reaction_s`` allows: its extra age (``age_s``)
lengthens both. Then the acceleration limit, strict: the change from the previous command is at
most ``max_accel * dt`` in norm; and the speed limit, strict: the norm at most ``max_speed``
(:func:`limit_command` finds a command that meets all three, as near the wanted one as it can).

**The guarantee.** For an arm within the model (reaction <= ``reaction_s``, feedback error <=
``margin_m``), fed every period through :meth:`~SafetyLimits.clip` with the commands actually
sent (:class:`SafetyFilter` keeps them) and the sample's age, the tool never leaves the box: the
commands sent always leave a stop before each face less the margin, and along an approach the
second bound falls by less than ``max_accel * dt / sqrt(3)`` per period on each axis, so a command
meeting all the limits always exists and none overrides the box. Outside the model the excursion
is at most :meth:`SafetyLimits.overshoot_bound`: ``max_speed`` times the unmodelled reaction time,
plus the feedback error beyond the margin. Not covered: a process that dies (the arm keeps its
last twist until the firmware's own timeout and limits:
:meth:`~viptl.backends.kinova.arm.Arm.apply_limits`), a wrong box, and the parts of the arm other
than the tool point. A reference trajectory that leaves the box is refused before any motion
(:meth:`SafetyLimits.check_trajectory`), with what to change.

Units: metres, m/s, m/s^2, seconds; positions in the robot's base frame.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from itertools import islice

import numpy as np

# Defaults for a Kinova Gen3 under high-level twist control at 40 Hz. The Kortex API's twist
# command, the arm's Cartesian velocity controller and the feedback round trip add up to tens of
# milliseconds; 0.1 s bounds them with room until they are measured on the arm. 5 mm allows for
# feedback noise (the Gen3's is far below a millimetre) and the model's residuals, and is what the
# README puts between the box floor and the table.
DEFAULT_REACTION_S = 0.1
DEFAULT_MARGIN_M = 0.005


class UnsafeTrajectory(ValueError):
    """A reference that would take the arm out of the workspace box (refused before motion)."""


def stop_speed(distance: np.ndarray, horizon_s: np.ndarray | float, max_accel: float) -> np.ndarray:
    """The largest speed v with v T + v^2 / (2 a) <= d: an arm that keeps it for T, then brakes at a, stops within d.

    Args:
        distance: (...) d, metres; d <= 0 gives 0.
        horizon_s: T, seconds (>= 0), a number or an array that broadcasts with ``distance``.
        max_accel: a, m/s^2 (> 0).

    Returns:
        (...) v = a (sqrt(T^2 + 2 d / a) - T), m/s.
    """
    d = np.maximum(np.asarray(distance, dtype=float), 0.0)
    t = np.asarray(horizon_s, dtype=float)
    # a (sqrt(T^2 + 2 d / a) - T) = 2 d / (sqrt(T^2 + 2 d / a) + T), which keeps its precision at small d.
    root = np.sqrt(t * t + (2.0 / max_accel) * d) + t
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(d > 0, 2.0 * d / root, 0.0)


def _ray_in_ball(origin: np.ndarray, direction: np.ndarray, centre: np.ndarray, radius: float) -> float:
    """The largest s in [0, 1] with ``origin + s * direction`` in the ball (``origin`` inside it)."""
    a = float(direction @ direction)
    if a == 0.0:
        return 1.0
    o = origin - centre
    b = float(direction @ o)
    c = float(o @ o) - radius * radius
    return float(np.clip((-b + np.sqrt(max(b * b - a * c, 0.0))) / a, 0.0, 1.0))


def limit_command(
    wanted: np.ndarray, previous: np.ndarray, lower: np.ndarray, upper: np.ndarray, step: float, max_speed: float
) -> np.ndarray:
    """A command (3,) m/s in the bounds [lower, upper] (which contain 0), within ``step`` of ``previous`` and at most
    ``max_speed``, as near ``wanted`` as the cheap candidates below allow.

    Candidates, the first that meets all three: the wanted command clipped to the bounds; that scaled
    to ``max_speed``; the change from ``previous`` toward it cut to ``step`` (the usual acceleration
    limit); that scaled to ``max_speed``; else the point farthest toward the clipped command, on the
    segment from ``previous`` clipped to the bounds, that the two limits allow. When ``previous`` is
    more than ``step`` from the bounds (or faster than ``max_speed``), no command meets the three: the
    bounds are given up and the command moves toward them by ``step`` (the change limit holds, and the
    speed limit unless ``previous`` was faster than it).

    Args:
        wanted: (3,) m/s, finite.
        previous: (3,) the previous command, m/s.
        lower, upper: (3,) per-axis bounds, m/s, lower <= 0 <= upper.
        step: the largest change from ``previous``, m/s.
        max_speed: the largest norm, m/s.
    """
    tight = 1.0 - 1e-12  # candidates built on a sphere land a rounding error inside it

    def fits(u: np.ndarray) -> bool:
        e = u - previous
        return bool((u >= lower).all() and (u <= upper).all() and e @ e <= step * step and u @ u <= max_speed**2)

    def radial(u: np.ndarray) -> np.ndarray:
        speed = float(np.sqrt(u @ u))
        return u if speed <= max_speed else u * (max_speed * tight / speed)

    clipped = np.clip(wanted, lower, upper)
    change = clipped - previous
    norm = float(np.linalg.norm(change))
    toward = clipped if norm <= step else previous + change * (step * tight / norm)
    for candidate in (clipped, radial(clipped), toward, radial(toward)):
        if fits(candidate):
            return candidate
    anchor = np.clip(previous, lower, upper)  # within the bounds and no faster than ``previous``
    if np.linalg.norm(anchor - previous) > step or anchor @ anchor > max_speed**2:
        goal = radial(anchor)
        change = goal - previous
        norm = float(np.linalg.norm(change))
        return goal if norm <= step else previous + change * (step * tight / norm)
    direction = clipped - anchor
    s = min(
        _ray_in_ball(anchor, direction, previous, step * tight), _ray_in_ball(anchor, direction, np.zeros(3), max_speed)
    )
    return anchor + s * tight * direction


@dataclass(frozen=True)
class SafetyLimits:
    """The box the tool must stay in, the speed and acceleration it may use, and the arm's model.

    Attributes:
        low, high: (3,) corners of the workspace box, metres (the table area plus a height band).
        max_speed: bound on the commanded linear speed, m/s.
        max_accel: bound on the change of the commanded velocity (its norm), m/s^2; each axis's
            approach bound brakes at ``brake_accel`` = max_accel / sqrt(3).
        reaction_s: bound on the time from a command to its full effect (command latency + velocity
            lag, a first-order lag counted twice its time constant, + feedback age), seconds.
        margin_m: allowance for the feedback's position error, metres (the tool is kept this far
            inside each face as measured).
    """

    low: np.ndarray
    high: np.ndarray
    max_speed: float
    max_accel: float
    reaction_s: float = DEFAULT_REACTION_S
    margin_m: float = DEFAULT_MARGIN_M

    def __post_init__(self) -> None:
        low, high = np.asarray(self.low, dtype=float).reshape(-1), np.asarray(self.high, dtype=float).reshape(-1)
        if low.shape != (3,) or high.shape != (3,) or not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
            raise ValueError(f"The workspace box needs finite (3,) corners in metres, got low={low} high={high}.")
        if np.any(low >= high):
            raise ValueError(
                f"The workspace box needs low < high on every axis, got low={low.tolist()} high={high.tolist()}."
            )
        if not (
            np.isfinite(self.max_speed) and self.max_speed > 0 and np.isfinite(self.max_accel) and self.max_accel > 0
        ):
            raise ValueError(
                f"max_speed and max_accel must be positive, got {self.max_speed} m/s and {self.max_accel} m/s^2."
            )
        if not (np.isfinite(self.reaction_s) and self.reaction_s >= 0):
            raise ValueError(
                f"reaction_s must be a finite time >= 0 in seconds (command latency + velocity lag + feedback age), "
                f"got {self.reaction_s}."
            )
        if not (np.isfinite(self.margin_m) and self.margin_m >= 0):
            raise ValueError(f"margin_m must be a finite distance >= 0 in metres, got {self.margin_m}.")
        if np.any(2 * self.margin_m >= high - low):
            raise ValueError(
                f"margin_m = {self.margin_m} m leaves no room inside the box (sides {(high - low).round(4).tolist()} "
                "m): lower margin_m below half the smallest side, or widen the box."
            )
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)
        for name in ("max_speed", "max_accel", "reaction_s", "margin_m"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def brake_accel(self) -> float:
        """The deceleration (m/s^2) each axis's approach bound counts on: all three at once fit ``max_accel``."""
        return self.max_accel / np.sqrt(3.0)

    def contains(self, position: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Whether positions (..., 3) lie inside the box (to ``tol`` metres)."""
        p = np.asarray(position, dtype=float)
        return np.all((p >= self.low - tol) & (p <= self.high + tol), axis=-1)

    def check_trajectory(self, positions: np.ndarray, dt: float) -> None:
        """Refuse a reference (T, 3) metres, sampled every ``dt`` s, that is not finite or leaves the box.

        Raises:
            UnsafeTrajectory: naming the first sample outside, by how much, and the box.
        """
        positions = np.asarray(positions, dtype=float)
        if positions.ndim != 2 or positions.shape[1] != 3:
            raise UnsafeTrajectory(f"A trajectory needs positions of shape (T, 3) metres, got {positions.shape}.")
        if not np.all(np.isfinite(positions)):
            raise UnsafeTrajectory("The trajectory contains NaN or infinite positions; nothing was sent to the arm.")
        outside = ~self.contains(positions)
        if np.any(outside):
            k = int(np.argmax(outside))
            over = np.maximum(self.low - positions[k], positions[k] - self.high).max()
            raise UnsafeTrajectory(
                f"The trajectory leaves the workspace box at t = {k * dt:.2f} s (sample {k} of {len(positions)}, "
                f"{1000 * over:.0f} mm outside, at {np.round(positions[k], 3).tolist()} m); "
                f"box low={self.low.tolist()} high={self.high.tolist()} (backend.workspace). "
                "Nothing was sent to the arm: keep the trajectory inside "
                "the box, or recalibrate the box if the table allows it."
            )

    # ------------------------------------------------------------------------ the guarantee
    def approach_speed(self, distance: np.ndarray, dt: float) -> np.ndarray:
        """The speed (...) m/s the rule allows toward a face ``distance`` (...) m away, in a steady approach.

        a (sqrt(T^2 + 2 d / a) - T) with d = distance - ``margin_m``, T = ``reaction_s`` + dt, a =
        :attr:`brake_accel`; 0 within the margin. ``max_speed`` is not applied.
        """
        return stop_speed(np.asarray(distance, dtype=float) - self.margin_m, self.reaction_s + dt, self.brake_accel)

    def stopping_distance(self, speed: np.ndarray, dt: float) -> np.ndarray:
        """How far (...) m from a face the rule starts slowing an approach at ``speed`` (...) m/s.

        v T + v^2 / (2 a) + ``margin_m`` with T = ``reaction_s`` + dt, a = :attr:`brake_accel`: the
        inverse of :meth:`approach_speed`.
        """
        v = np.abs(np.asarray(speed, dtype=float))
        return v * (self.reaction_s + dt) + v * v / (2 * self.brake_accel) + self.margin_m

    def overshoot_bound(self, reaction_s: float, feedback_error_m: float) -> float:
        """The farthest (m) the tool can pass a face of the box on an arm with this reaction time and feedback error.

        0 for an arm within the model (``reaction_s <= self.reaction_s`` and ``feedback_error_m <=
        margin_m``). Beyond it: the commands sent during the unmodelled part of the reaction time are
        missing from the rule's account of what is in flight, at most ``max_speed`` times that time,
        and the feedback error beyond the margin is read as distance left.

        Args:
            reaction_s: the arm's actual time from a command to its full effect (a first-order lag
                counted twice its time constant, as in the module docstring), s.
            feedback_error_m: the largest error of its position feedback per axis, m.
        """
        late = max(0.0, float(reaction_s) - self.reaction_s)
        noise = max(0.0, float(feedback_error_m) - self.margin_m)
        return self.max_speed * late + noise

    # ------------------------------------------------------------------------ the rule
    def in_flight_weights(self, n: int, dt: float, age_s: float = 0.0) -> np.ndarray:
        """(n,) the share of each of the last ``n`` commands (most recent first) that may not have moved the tool yet.

        A command sent m periods ago holds for one period and shows in the feedback at most R =
        ``reaction_s`` + ``age_s`` after it was sent: at most clip(R / dt + 1 - m, 0, 1) of its period is
        still to come.
        """
        m = np.arange(1, n + 1, dtype=float)
        return np.clip((self.reaction_s + age_s) / dt + 1.0 - m, 0.0, 1.0)

    def in_flight_count(self, dt: float, age_s: float = 0.0) -> int:
        """How many past commands may still be in flight (the length of ``recent`` :meth:`clip` reads)."""
        return int(np.ceil((self.reaction_s + age_s) / dt - 1e-9))

    def clip(
        self,
        velocity: np.ndarray,
        previous: np.ndarray,
        position: np.ndarray,
        dt: float,
        recent: np.ndarray | None = None,
        age_s: float = 0.0,
    ) -> np.ndarray:
        """The command (3,) m/s actually sent for ``velocity``, given the previous commands and the tool's position.

        See the module docstring for the rule and its order.

        Args:
            velocity: (3,) the wanted twist, m/s (non-finite: brake).
            previous: (3,) the command sent last period, m/s.
            position: (3,) the measured tool position, m.
            dt: the control period, s.
            recent: (n, 3) the commands sent before this one, most recent first (``recent[0]`` is
                ``previous``), m/s; at least :meth:`in_flight_count` of them count. None: ``previous``
                stands for all of them (true while the speed is steady; :class:`SafetyFilter` passes the
                real ones, which the guarantee needs when the arm brakes).
            age_s: how much older the position is than the feedback ``reaction_s`` allows for, s (a
                sample repeated because newer ones were dropped: now - its stamp); the commands sent
                within ``reaction_s + age_s`` count as in flight, and the first bound's T grows by it.

        Raises:
            ValueError: a non-finite ``position`` or a ``dt`` that is not positive.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"clip: the control period dt must be positive seconds, got {dt}.")
        p = np.asarray(position, dtype=float).reshape(3)
        if not np.all(np.isfinite(p)):
            raise ValueError(f"clip: the measured position {p.tolist()} is not finite; stop the arm.")
        v = np.asarray(velocity, dtype=float).reshape(3)
        if not np.all(np.isfinite(v)):
            v = np.zeros(3)
        previous = np.asarray(previous, dtype=float).reshape(3)
        if not np.all(np.isfinite(previous)):
            previous = np.zeros(3)
        age = max(0.0, float(age_s)) if np.isfinite(age_s) else 0.0
        n = self.in_flight_count(dt, age)
        if recent is None:
            recent = np.tile(previous, (n, 1))
        recent = np.asarray(recent, dtype=float).reshape(-1, 3)[:n]
        if not np.all(np.isfinite(recent)):
            recent = np.where(np.isfinite(recent), recent, 0.0)
        weights = self.in_flight_weights(len(recent), dt, age)[:, None] * dt
        toward_high = (np.maximum(recent, 0.0) * weights).sum(axis=0)  # (3,) m the tool may still move up
        toward_low = (np.maximum(-recent, 0.0) * weights).sum(axis=0)
        d_high = self.high - self.margin_m - p
        d_low = p - (self.low + self.margin_m)
        horizon, a = self.reaction_s + age + dt, self.brake_accel
        caps = stop_speed(
            np.stack([d_high, d_high - toward_high, d_low, d_low - toward_low]),
            np.array([[horizon], [dt], [horizon], [dt]]),
            a,
        )
        upper, lower = np.minimum(caps[0], caps[1]), -np.minimum(caps[2], caps[3])
        return limit_command(v, previous, lower, upper, self.max_accel * dt, self.max_speed)


class SafetyFilter:
    """:meth:`SafetyLimits.clip` with the commands actually sent: what the control loop calls every period.

    Args:
        limits: the box, limits and model.
        dt: the control period, s.

    Attributes:
        previous: (3,) the last command returned, m/s.
    """

    MAX_AGE_S = 1.0  # how stale a sample's extra age may be counted; older feedback stops the arm anyway

    def __init__(self, limits: SafetyLimits, dt: float) -> None:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"SafetyFilter: the control period dt must be positive seconds, got {dt}.")
        self.limits, self.dt = limits, float(dt)
        self._recent: deque[np.ndarray] = deque(maxlen=limits.in_flight_count(self.dt, self.MAX_AGE_S) + 1)
        self.previous = np.zeros(3)

    def __call__(self, velocity: np.ndarray, position: np.ndarray, age_s: float = 0.0) -> np.ndarray:
        """The command (3,) m/s to send now for ``velocity`` (3,) m/s at the measured ``position`` (3,) m.

        Call once per period and send what it returns (it is recorded as sent). ``age_s``: as for
        :meth:`SafetyLimits.clip` (now - the sample's stamp, for a sample repeated after drops).
        """
        n = self.limits.in_flight_count(self.dt, max(0.0, age_s) if np.isfinite(age_s) else 0.0)
        recent = np.array(list(islice(self._recent, n))) if self._recent and n else np.zeros((0, 3))
        command = self.limits.clip(velocity, self.previous, position, self.dt, recent=recent, age_s=age_s)
        self._recent.appendleft(command)
        self.previous = command
        return command

    def stopped(self) -> None:
        """The arm was told to stop: the next command starts from zero (the commands before it still count)."""
        self.previous = np.zeros(3)

    @property
    def recent(self) -> np.ndarray:
        """(n, 3) the last commands returned, most recent first (as many as ``MAX_AGE_S`` may need), m/s."""
        return np.array(self._recent) if self._recent else np.zeros((0, 3))
