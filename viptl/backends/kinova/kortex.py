"""The Kinova Gen3 adapter: :class:`~viptl.backends.kinova.arm.Arm` over Kinova's Kortex API.

This is the only module that talks to the hardware. ``kortex_api`` is imported only when
:meth:`KortexArm.connect` runs, so importing this module (and testing everything else) works
without it; see :data:`INSTALL_HELP` for how to install it.

Kortex names used here were checked against Kinova's own Python examples and reference pages
(github.com/Kinovarobotics/Kinova-kortex2_Gen3_G3L, ``api_python/examples`` and
``api_python/doc/markdown``) and against ``kortex_api``'s own code:

- ``examples/utilities.py`` (``DeviceConnection``): ``TCPTransport()``,
  ``RouterClient(transport, error_callback)``, ``transport.connect(ip, port)``,
  ``Session_pb2.CreateSessionInfo`` (``username``, ``password``, ``session_inactivity_timeout``,
  ``connection_inactivity_timeout``, both in ms), ``SessionManager(router).CreateSession(info)``,
  ``CloseSession(RouterClientSendOptions)`` with ``timeout_ms``, ``transport.disconnect()``,
  and the ``collections`` aliases it sets before importing ``kortex_api`` on Python >= 3.10.
- ``messages/Session/CreateSessionInfo.md``: ``connection_inactivity_timeout`` is the "inactivity
  period (in milliseconds) allowed before the robot stops any movements initiated from this session".
- ``kortex_api``'s ``RouterClient.py`` and generated client stubs (``*ClientRpc.py``): every RPC is
  ``Call(request, deviceId=0, options=RouterClientSendOptions())`` and waits
  ``future.result(options.getTimeoutInSecond())``, so a missing reply raises
  ``concurrent.futures.TimeoutError`` after ``options.timeout_ms`` (default 10000 ms); ``options``
  must be passed by keyword (the second positional argument is ``deviceId``).
  ``SessionManager.py``: ``CreateSession(info, options=...)``, ``CloseSession(options=...)``, and a
  daemon thread that sends ``KeepAlive`` once nothing was sent for 150 ms
  (``m_keepAliveInterval_ms``).
- ``102-Movement_high_level/03-twist_command.py``: ``Base_pb2.TwistCommand`` with
  ``reference_frame``, ``duration = 0`` (until the next command) and
  ``twist.linear_x/y/z`` (m/s), ``twist.angular_x/y/z`` (deg/s); ``BaseClient.SendTwistCommand``;
  ``BaseClient.Stop()``.
- ``102-Movement_high_level/01-move_angular_and_cartesian.py``:
  ``BaseCyclicClient(router).RefreshFeedback().base.tool_pose_x/y/z`` (metres).
  ``messages/BaseCyclic/Feedback.md``: the feedback's ``frame_id``; ``BaseFeedback.md``:
  ``active_state`` (``enums/Common/ArmState.md``, ``ARMSTATE_SERVOING_READY`` = 7) and
  ``fault_bank_a/b``, ``warning_bank_a/b`` ("see Base.SafetyIdentifier":
  ``enums/Base/SafetyIdentifier.md``, one bit per safety).
- ``110-Waypoints/02-send_cartesian_waypoint_trajectory.py``:
  ``Base_pb2.CARTESIAN_REFERENCE_FRAME_BASE``.
- ``100-Overview/02-protection_zones_configuration.py``: ``Base_pb2.ProtectionZone`` (``name``,
  ``is_enabled``, ``shape.shape_type = Base_pb2.RECTANGULAR_PRISM``, ``shape.origin.x/y/z``,
  ``shape.dimensions.append(...)`` x, y, z, ``shape.orientation.rowN.columnN``),
  ``BaseClient.CreateProtectionZone(zone)`` -> handle, ``DeleteProtectionZone(handle)``,
  ``ReadAllProtectionZones().protection_zones``; ``messages/Base/ZoneShape.md`` (metres). Kinova's
  answer in Kinova-kortex2_Gen3_G3L#120: zones are active for twist commands.
- ``summary_pages/ControlConfig.md`` (C++ page; the Python stub ``ControlConfigClientRpc.py`` has the
  same RPCs): ``GetKinematicHardLimits()`` and ``GetKinematicSoftLimits(ControlModeInformation)`` ->
  ``KinematicLimits.twist_linear``, ``SetTwistLinearSoftLimit(TwistLinearSoftLimit)``
  (``control_mode``, ``twist_linear_soft_limit``), ``enums/ControlConfig/ControlMode.md``
  (``CARTESIAN_JOYSTICK`` = 2, ``CARTESIAN_TRAJECTORY`` = 5). Kinova's answer in ros_kortex#315: the
  speed of twist commands is set with ``SetTwistLinearSoftLimit`` (Web App: Speed Limits > Advanced >
  Cartesian Joystick).

Units: positions in metres, linear velocities in m/s, both in the robot's base frame;
timestamps in seconds of :func:`time.monotonic`; timeouts in ms.
"""

from __future__ import annotations

import concurrent.futures
import logging
import math
import numbers
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from viptl.backends.kinova.arm import Arm, ArmStatus, ToolPose
from viptl.backends.kinova.zones import Slab, box_slabs

log = logging.getLogger(__name__)

__all__ = [
    "INSTALL_HELP",
    "KortexArm",
    "KortexLimitsError",
    "KortexTimeoutError",
    "check_kortex_available",
]

WHEEL = "kortex_api-2.6.0.post3-py3-none-any.whl"
WHEEL_URL = "https://artifactory.kinovaapps.com/ui/repos/tree/General/generic-public/kortex/API/2.6.0/" + WHEEL

INSTALL_HELP = f"""\
The Kinova backend needs kortex_api (Kinova's Kortex Python API), which is not installed.
It is not on PyPI (the PyPI packages 'kortex' and 'proto-kortex' are unrelated). Install it by hand:
  1. download {WHEEL} from Kinova's artifactory:
     {WHEEL_URL}
  2. pip install protobuf==3.20.3
  3. pip install --no-deps {WHEEL}
(--no-deps because the wheel pins an old protobuf that does not install on Python 3.10+.)"""

USERNAME_ENV = "VIPTL_KINOVA_USERNAME"
PASSWORD_ENV = "VIPTL_KINOVA_PASSWORD"
_FACTORY_DEFAULT = "admin"  # Kinova's factory account is admin/admin

DEFAULT_RPC_TIMEOUT_MS = 100  # the control calls: SendTwistCommand, Stop, RefreshFeedback
DEFAULT_SETUP_TIMEOUT_MS = 2000  # the calls before and after motion: session, servoing mode, zones, soft limits
DEFAULT_CONNECTION_TIMEOUT_MS = 200  # the firmware stops the arm after this long without a frame from us
KEEP_ALIVE_INTERVAL_MS = 150  # kortex_api's SessionManager sends KeepAlive after this long without traffic
DEFAULT_ZONE_THICKNESS_M = 0.1
ZONE_NAME_PREFIX = "viptl box "
# CloseSession reply timeout, as in Kinova's utilities.py (ms).
_CLOSE_SESSION_TIMEOUT_MS = 1000
# status(): how long to wait for the feedback's frame id to change, and how often to look (s).
_COUNTER_CHECK_S = 0.1
_COUNTER_POLL_S = 0.005
# The control modes whose twist linear soft limit apply_limits sets: the Cartesian joystick limit bounds
# twist commands (ros_kortex#315); the Cartesian trajectory one bounds Cartesian actions (ReachPose).
_SOFT_LIMIT_MODES = ("CARTESIAN_JOYSTICK", "CARTESIAN_TRAJECTORY")
# A reply that never came: concurrent.futures.TimeoutError (the builtin TimeoutError from Python 3.11).
_TIMEOUT_ERRORS = (TimeoutError, concurrent.futures.TimeoutError)
NOT_ADVANCING = "FEEDBACK_NOT_ADVANCING"  # status(): the fault name when the feedback's frame id is stuck


class KortexTimeoutError(TimeoutError):
    """A Kortex call got no reply within its timeout: the arm or the network is hung."""


class KortexLimitsError(RuntimeError):
    """Setting or removing the limits on the arm failed; the message names the step and what to check."""


@dataclass(frozen=True)
class _KortexModules:
    """The Kortex classes and message modules the adapter uses (a test fakes just these)."""

    TCPTransport: Any
    RouterClient: Any
    RouterClientSendOptions: Any
    SessionManager: Any
    Session_pb2: Any
    Base_pb2: Any
    Common_pb2: Any
    ControlConfig_pb2: Any
    BaseClient: Any
    BaseCyclicClient: Any
    ControlConfigClient: Any


def _import_kortex() -> _KortexModules:
    """Import the real ``kortex_api``; ImportError with :data:`INSTALL_HELP` when it is unusable."""
    import collections
    import collections.abc

    # kortex_api's bundled code still uses the pre-3.10 collections aliases; Kinova's
    # utilities.py restores them the same way before importing kortex_api.
    for name in ("MutableMapping", "MutableSequence"):
        if not hasattr(collections, name):
            setattr(collections, name, getattr(collections.abc, name))
    try:
        from kortex_api.autogen.client_stubs.BaseClientRpc import BaseClient
        from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
        from kortex_api.autogen.client_stubs.ControlConfigClientRpc import ControlConfigClient
        from kortex_api.autogen.messages import Base_pb2, Common_pb2, ControlConfig_pb2, Session_pb2
        from kortex_api.RouterClient import RouterClient, RouterClientSendOptions
        from kortex_api.SessionManager import SessionManager
        from kortex_api.TCPTransport import TCPTransport
    except (ImportError, TypeError) as e:  # TypeError: a protobuf too new for the generated code
        raise ImportError(f"{INSTALL_HELP}\n(import failed with: {type(e).__name__}: {e})") from e
    return _KortexModules(
        TCPTransport=TCPTransport,
        RouterClient=RouterClient,
        RouterClientSendOptions=RouterClientSendOptions,
        SessionManager=SessionManager,
        Session_pb2=Session_pb2,
        Base_pb2=Base_pb2,
        Common_pb2=Common_pb2,
        ControlConfig_pb2=ControlConfig_pb2,
        BaseClient=BaseClient,
        BaseCyclicClient=BaseCyclicClient,
        ControlConfigClient=ControlConfigClient,
    )


def check_kortex_available() -> None:
    """Raise ImportError (with :data:`INSTALL_HELP`) unless ``kortex_api`` imports."""
    _import_kortex()


class _Credentials:
    """Username and password, kept out of every repr (tracebacks with locals, debuggers)."""

    __slots__ = ("username", "password")

    def __init__(self, username: str, password: str) -> None:
        self.username = username
        self.password = password

    def __repr__(self) -> str:
        return "_Credentials(<hidden>)"

    def scrub(self, text: str) -> str:
        """``text`` with any occurrence of the credentials masked."""
        for secret in (self.password, self.username):
            if secret:
                text = text.replace(secret, "***")
        return text


def _resolve_credentials(username: str | None, password: str | None) -> _Credentials:
    """The argument, else the environment variable, else Kinova's factory default (with a warning)."""
    user = username if username is not None else os.environ.get(USERNAME_ENV)
    pw = password if password is not None else os.environ.get(PASSWORD_ENV)
    if user is None or pw is None:
        log.warning(
            "Kinova credentials not given; using the robot's factory default account. "
            "Set %s and %s to the robot's account.",
            USERNAME_ENV,
            PASSWORD_ENV,
        )
    return _Credentials(_FACTORY_DEFAULT if user is None else user, _FACTORY_DEFAULT if pw is None else pw)


def _check_limits(low: np.ndarray, high: np.ndarray, max_speed: float) -> tuple[np.ndarray, np.ndarray, float]:
    """``low``, ``high`` as (3,) float arrays and ``max_speed`` as a float; ValueError naming the key when bad."""
    lo, hi = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    if lo.shape != (3,) or hi.shape != (3,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(
            f"apply_limits: the box corners must be 3 finite numbers each (m, base frame), got low={lo.tolist()}, "
            f"high={hi.tolist()}: set backend.workspace_low / backend.workspace_high."
        )
    if not np.all(lo < hi):
        raise ValueError(
            f"apply_limits: the box's low corner {lo.tolist()} must be below its high corner {hi.tolist()} on "
            "every axis: check backend.workspace_low / backend.workspace_high."
        )
    speed = float(max_speed)
    if not (math.isfinite(speed) and speed > 0):
        raise ValueError(
            f"apply_limits: max_speed must be a positive speed in m/s, got {max_speed}: set backend.max_speed."
        )
    return lo, hi, speed


class KortexArm(Arm):
    """A Kinova Gen3 under Cartesian twist control through the Kortex API (TCP, single-level servoing).

    Use as a context manager (``with KortexArm(...) as arm:``) or call :meth:`connect` and
    :meth:`close`. A twist persists until the next one or :meth:`stop`, so the caller keeps
    sending and must stop (:meth:`close` stops first).

    Every Kortex call passes a ``RouterClientSendOptions`` with a ``timeout_ms``: the control calls
    (``SendTwistCommand``, ``Stop``, ``RefreshFeedback``) ``rpc_timeout_ms``, the calls before and
    after motion (``CreateSession``, ``SetServoingMode``, zones, soft limits) ``setup_timeout_ms``;
    a call without a reply in time raises :class:`KortexTimeoutError` (the arm keeps its last
    twist until the caller stops it or the connection timeout below).

    Args:
        address: the robot's IP address (config key ``backend.address``).
        port: the Kortex TCP port (10000; 10001 is UDP for 1 kHz cyclic control, not used here).
        username, password: the robot account; default: ``$VIPTL_KINOVA_USERNAME`` /
            ``$VIPTL_KINOVA_PASSWORD``, else the factory default (with a warning). Never logged.
        session_timeout_ms: the session inactivity timeout (ms).
        connection_timeout_ms: the connection inactivity timeout (ms): the robot stops any motion
            of this session once it has received nothing from this process for this long, the last
            line of defence when the process dies or the network drops. 200 ms by default: at
            0.5 m/s the arm coasts at most 0.1 m (plus its braking) after the last frame, while the
            40 Hz loop (a frame every 25 ms, with its jitter) is far from it and an idle session is
            not cut either: ``kortex_api`` sends a keep-alive only after 150 ms without traffic
            (:data:`KEEP_ALIVE_INTERVAL_MS`), so a timeout at or below that would stop the arm
            whenever this process pauses between commands. That keep-alive thread also means the
            timeout does not catch a control loop hung inside a live process: stopping the arm then
            is the backend watchdog's job.
        rpc_timeout_ms: the reply timeout of the control calls (ms); below the connection timeout,
            so a hung call is seen and the arm stopped before the firmware would.
        setup_timeout_ms: the reply timeout of the calls before and after motion (ms).
        zone_thickness_m: the thickness of the protection zones :meth:`apply_limits` puts around
            the box (m); see :func:`box_slabs`.
        _api: tests only: a stand-in for the Kortex classes (the fields of ``_KortexModules``);
            None imports the real ``kortex_api`` at :meth:`connect`.

    Raises:
        ValueError: a timeout or the thickness is not positive (naming the config key).
    """

    def __init__(
        self,
        address: str = "192.168.1.10",
        port: int = 10000,
        username: str | None = None,
        password: str | None = None,
        session_timeout_ms: int = 60000,
        connection_timeout_ms: int = DEFAULT_CONNECTION_TIMEOUT_MS,
        rpc_timeout_ms: int = DEFAULT_RPC_TIMEOUT_MS,
        setup_timeout_ms: int = DEFAULT_SETUP_TIMEOUT_MS,
        zone_thickness_m: float = DEFAULT_ZONE_THICKNESS_M,
        _api: Any = None,
    ) -> None:
        for key, value in (
            ("session_timeout_ms", session_timeout_ms),
            ("connection_timeout_ms", connection_timeout_ms),
            ("rpc_timeout_ms", rpc_timeout_ms),
            ("setup_timeout_ms", setup_timeout_ms),
            ("zone_thickness_m", zone_thickness_m),
        ):
            if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
                raise ValueError(f"backend.{key} must be a positive number, got {value!r}.")
        if connection_timeout_ms <= KEEP_ALIVE_INTERVAL_MS:
            log.warning(
                "backend.connection_timeout_ms=%s is not above kortex_api's keep-alive interval (%d ms): the "
                "robot will see the connection as inactive, and stop, whenever this process pauses between "
                "commands; use about 200 ms.",
                connection_timeout_ms,
                KEEP_ALIVE_INTERVAL_MS,
            )
        self.address = address
        self.port = int(port)
        self.session_timeout_ms = int(session_timeout_ms)
        self.connection_timeout_ms = int(connection_timeout_ms)
        self.rpc_timeout_ms = int(rpc_timeout_ms)
        self.setup_timeout_ms = int(setup_timeout_ms)
        self.zone_thickness_m = float(zone_thickness_m)
        self._credentials = _resolve_credentials(username, password)
        self._api = _api
        self._k: Any = None  # the Kortex modules in use, set by connect()
        self._transport: Any = None
        self._session: Any = None
        self._base: Any = None
        self._cyclic: Any = None
        self._control: Any = None
        self._zones: list[tuple[str, Any]] = []  # (name, handle) of the protection zones this process created
        self._soft_limits: list[tuple[str, int, float]] = []  # (mode name, mode, previous limit m/s) to restore

    def __repr__(self) -> str:
        return f"KortexArm(address={self.address!r}, port={self.port})"

    # --- calls ----------------------------------------------------------------------------

    def _rpc(
        self,
        name: str,
        call: Callable[..., Any],
        *args: Any,
        timeout_ms: int | None = None,
        timeout_key: str = "backend.rpc_timeout_ms",
    ) -> Any:
        """``call(*args, options=...)`` with a reply timeout (default :attr:`rpc_timeout_ms`).

        Args:
            name: the Kortex call's name, for the error.
            call: the bound Kortex client method.
            args: its positional arguments (the request message, if any).
            timeout_ms: the reply timeout, ms; None: :attr:`rpc_timeout_ms`.
            timeout_key: where that timeout is set, for the error.

        Raises:
            KortexTimeoutError: no reply within the timeout.
        """
        ms = self.rpc_timeout_ms if timeout_ms is None else int(timeout_ms)
        options = self._k.RouterClientSendOptions()
        options.timeout_ms = ms
        try:
            return call(*args, options=options)
        except _TIMEOUT_ERRORS as e:
            raise KortexTimeoutError(
                f"The Kinova arm at {self.address}:{self.port} did not answer {name} within {ms} ms "
                f"({timeout_key}): the arm or the network is hung, and a command sent may or may not have reached "
                "it. Stop the arm (emergency stop if it moves), then check the cable, the arm's state in the Web App "
                "and that nothing else loads the robot's network."
            ) from e

    def _setup_rpc(self, name: str, call: Callable[..., Any], *args: Any) -> Any:
        """:meth:`_rpc` with :attr:`setup_timeout_ms` (the calls before and after motion)."""
        return self._rpc(name, call, *args, timeout_ms=self.setup_timeout_ms, timeout_key="backend.setup_timeout_ms")

    # --- connection ---------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """Whether a session is open."""
        return self._base is not None

    def connect(self) -> KortexArm:
        """Open the TCP connection and a session, create the clients, set servoing; returns ``self``.

        Raises ImportError (:data:`INSTALL_HELP`) without ``kortex_api``, and ConnectionError
        naming ``address:port`` when the robot cannot be reached or refuses the login.
        """
        if self.connected:
            return self
        k = self._api if self._api is not None else _import_kortex()
        self._k = k
        step = "opening the TCP connection"
        try:
            # Order as in Kinova's utilities.py: the router registers its frame callback on
            # the transport before the transport connects.
            self._transport = transport = k.TCPTransport()  # disconnected on any failure below
            router = k.RouterClient(transport, self._on_router_error)
            transport.connect(self.address, self.port)

            step = "logging in (creating the session)"
            info = k.Session_pb2.CreateSessionInfo()
            info.username = self._credentials.username
            info.password = self._credentials.password
            info.session_inactivity_timeout = self.session_timeout_ms  # ms
            info.connection_inactivity_timeout = self.connection_timeout_ms  # ms
            session = k.SessionManager(router)
            self._setup_rpc("CreateSession", session.CreateSession, info)
            self._session = session

            step = "creating the Base, BaseCyclic and ControlConfig clients"
            base = k.BaseClient(router)
            self._cyclic = k.BaseCyclicClient(router)
            self._control = k.ControlConfigClient(router)
            # Twist commands need single-level servoing (as Kinova's examples set before moving).
            step = "setting single-level servoing"
            mode = k.Base_pb2.ServoingModeInformation()
            mode.servoing_mode = k.Base_pb2.SINGLE_LEVEL_SERVOING
            self._setup_rpc("SetServoingMode", base.SetServoingMode, mode)
            self._base = base
        except Exception as e:
            self._release()
            raw = f"{type(e).__name__}: {e}"
            detail = self._credentials.scrub(raw)
            err = ConnectionError(
                f"Could not connect to the Kinova arm at {self.address}:{self.port} while {step} "
                f"({detail}). Check that the robot is powered on and has finished booting, that "
                f"this computer is on the robot's network (ping {self.address}), that the config "
                f"key backend.address is the robot's IP, and that {USERNAME_ENV} / "
                f"{PASSWORD_ENV} hold the robot's account."
            )
            # Chain the cause for debugging, unless its text carries a credential.
            raise err from (e if detail == raw else None)
        log.info("Connected to the Kinova arm at %s:%d", self.address, self.port)
        return self

    def close(self) -> None:
        """Stop the arm (best effort), remove the limits this process set, close the session, disconnect.

        Idempotent; never raises. Every step runs even if an earlier one failed; failures are
        logged, so an exception already propagating (e.g. through ``__exit__``) is not masked.
        """
        if self._base is not None:
            try:
                self._rpc("Stop", self._base.Stop)
            except Exception:
                log.error(
                    "Stopping the Kinova arm at %s:%d failed while closing: it may still be moving "
                    "(use the emergency stop)",
                    self.address,
                    self.port,
                    exc_info=True,
                )
            try:
                self.clear_limits()
            except Exception:
                log.error("Removing the limits set on the Kinova arm failed while closing", exc_info=True)
        self._release()

    def _release(self) -> None:
        """Close the session and disconnect the transport, each step regardless of the other."""
        session, transport = self._session, self._transport
        self._base = self._cyclic = self._control = self._session = self._transport = None
        if session is not None:
            try:
                self._rpc(
                    "CloseSession",
                    session.CloseSession,
                    timeout_ms=_CLOSE_SESSION_TIMEOUT_MS,
                    timeout_key="Kinova's CloseSession timeout",
                )
            except Exception:
                log.warning("Closing the Kortex session failed", exc_info=True)
        if transport is not None:
            try:
                transport.disconnect()
            except Exception:
                log.warning("Disconnecting from %s:%d failed", self.address, self.port, exc_info=True)

    def _on_router_error(self, exception: Any) -> None:
        """Kortex router error callback (errors in received frames): log them."""
        log.warning("Kortex router error from %s:%d: %s", self.address, self.port, exception)

    def __enter__(self) -> KortexArm:
        return self.connect()

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()

    # --- Arm interface ------------------------------------------------------------------

    def _require_connected(self) -> None:
        if not self.connected:
            raise RuntimeError(f"{self!r} is not connected: call connect() or use it in a with-block")

    def send_twist(self, linear: np.ndarray) -> None:
        """Command the tool's linear velocity (3,) m/s in the base frame, angular velocity 0 deg/s.

        Raises ValueError (and sends nothing) unless ``linear`` is 3 finite numbers;
        :class:`KortexTimeoutError` without a reply within :attr:`rpc_timeout_ms`.
        """
        v = np.asarray(linear, dtype=float)
        if v.shape != (3,):
            raise ValueError(f"linear velocity must have shape (3,), got {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"linear velocity must be finite, got {v.tolist()}")
        self._require_connected()
        command = self._k.Base_pb2.TwistCommand()
        command.reference_frame = self._k.Base_pb2.CARTESIAN_REFERENCE_FRAME_BASE
        command.duration = 0  # hold until the next command or Stop()
        twist = command.twist
        twist.linear_x, twist.linear_y, twist.linear_z = (float(x) for x in v)  # m/s
        twist.angular_x = twist.angular_y = twist.angular_z = 0.0  # deg/s
        self._rpc("SendTwistCommand", self._base.SendTwistCommand, command)

    def _feedback(self) -> Any:
        """One ``BaseCyclic.Feedback`` (``RefreshFeedback``, within :attr:`rpc_timeout_ms`)."""
        self._require_connected()
        return self._rpc("RefreshFeedback", self._cyclic.RefreshFeedback)

    def read_pose(self) -> ToolPose:
        """The tool position (3,) m in the base frame.

        ``stamp`` is :func:`time.monotonic` at receipt (s); ``sequence`` is the feedback's own
        ``frame_id``, so a repeated (stale) sample shows as a sequence that did not change. Compare
        it for equality only: it is the arm's counter, which may wrap.
        """
        feedback = self._feedback()
        stamp = time.monotonic()
        b = feedback.base
        position = np.array([b.tool_pose_x, b.tool_pose_y, b.tool_pose_z], dtype=float)  # m
        return ToolPose(position=position, stamp=stamp, sequence=int(feedback.frame_id))

    def stop(self) -> None:
        """Stop the arm now (``BaseClient.Stop()``, within :attr:`rpc_timeout_ms`)."""
        self._require_connected()
        self._rpc("Stop", self._base.Stop)

    # --- state and faults ----------------------------------------------------------------

    def status(self) -> ArmStatus:
        """The arm's state and faults from its cyclic feedback, read before any twist.

        ``state`` is the ``Common.ArmState`` name of ``active_state``; ``faults`` the
        ``Base.SafetyIdentifier`` names of the bits set in ``fault_bank_a`` and ``fault_bank_b``
        (bank B's suffixed `` (bank B)``, an unknown bit as ``UNKNOWN_SAFETY_0x...``), plus
        :data:`NOT_ADVANCING` when the feedback's ``frame_id`` does not change within
        0.1 s (then staleness could not be seen). ``ready``: servoing ready and no fault. Active
        warnings (``warning_bank_a/b``) are logged.
        """
        feedback = self._feedback()
        b = feedback.base
        state_value = int(b.active_state)
        state = _enum_name(self._k.Common_pb2.ArmState, state_value, f"UNKNOWN_ARM_STATE_{state_value}")
        safety = self._k.Base_pb2.SafetyIdentifier
        faults = _safety_names(safety, int(b.fault_bank_a), "") + _safety_names(
            safety, int(b.fault_bank_b), " (bank B)"
        )
        warnings = _safety_names(safety, int(b.warning_bank_a), "") + _safety_names(
            safety, int(b.warning_bank_b), " (bank B)"
        )
        if warnings:
            log.warning("The Kinova arm at %s:%d reports warnings: %s", self.address, self.port, ", ".join(warnings))
        if not self._frame_id_advances(int(feedback.frame_id)):
            faults.append(NOT_ADVANCING)
        ready = state_value == self._k.Common_pb2.ARMSTATE_SERVOING_READY and not faults
        return ArmStatus(ready=ready, state=state, faults=tuple(faults))

    def _frame_id_advances(self, first: int) -> bool:
        """Whether the feedback's ``frame_id`` differs from ``first`` within :data:`_COUNTER_CHECK_S`."""
        deadline = time.monotonic() + _COUNTER_CHECK_S
        while True:
            time.sleep(_COUNTER_POLL_S)
            if int(self._feedback().frame_id) != first:
                return True
            if time.monotonic() >= deadline:
                return False

    # --- limits on the arm itself ----------------------------------------------------------

    def apply_limits(self, low: np.ndarray, high: np.ndarray, max_speed: float) -> None:
        """Set the box and the speed bound on the arm, so a process that dies cannot take the tool out.

        (a) Six protection zones, one :func:`box_slabs` slab (``zone_thickness_m`` thick) outside each
        face of the box: the tool, inside the box, cannot leave it without entering a zone, which the
        firmware refuses; the zones stay on the arm if this process dies. (b) The twist linear soft
        limit of the Cartesian joystick (twist commands) and Cartesian trajectory control modes set to
        ``max_speed``, after reading each mode's current limit to restore. Zones named
        ``viptl box ...`` left by a process that died are deleted first (with a warning).

        What it does not guarantee: the zones bound the tool point (the arm's tool frame, as its
        ``tool_pose`` reports), not the gripper's fingers or the links; the zone origin is taken as the
        prism's centre, as Kinova's example implies (check the zones in the Web App's 3D view once).

        Args:
            low, high: (3,) the box's corners in the base frame, m.
            max_speed: the tool's speed bound, m/s (at most the arm's hard limit).

        Raises:
            ValueError: a bad box or speed, or a speed above the arm's hard twist limit (nothing set).
            KortexLimitsError: a step failed (naming it and what to check); what was set is removed.
        """
        lo, hi, speed = _check_limits(low, high, max_speed)
        self._require_connected()
        self.clear_limits()  # applying again replaces the previous limits
        cc, base = self._k.ControlConfig_pb2, self._k.Base_pb2
        step, hint = "reading the arm's hard twist limit (GetKinematicHardLimits)", "the arm's state in the Web App"
        try:
            hard = float(self._setup_rpc("GetKinematicHardLimits", self._control.GetKinematicHardLimits).twist_linear)
            if speed > hard:
                raise ValueError(
                    f"apply_limits: max_speed {speed} m/s is above the arm's hard twist linear limit {hard} m/s: "
                    "lower backend.max_speed."
                )
            step, hint = (
                "deleting protection zones left by an earlier run",
                "Web App > Configurations > Protection Zones",
            )
            self._delete_stale_zones()
            hint = "that the account may change the arm's settings (Web App > Configurations > Speed Limits)"
            for mode_name in _SOFT_LIMIT_MODES:
                step = f"setting the {mode_name} twist linear soft limit to {speed} m/s"
                mode = getattr(cc, mode_name)
                info = cc.ControlModeInformation()
                info.control_mode = mode
                previous = self._setup_rpc("GetKinematicSoftLimits", self._control.GetKinematicSoftLimits, info)
                self._soft_limits.append((mode_name, mode, float(previous.twist_linear)))
                self._set_soft_limit(mode, speed)
            hint = "the arm's zones in Web App > Configurations > Protection Zones (it may hold too many)"
            for slab in box_slabs(lo, hi, self.zone_thickness_m):
                step = f"creating the protection zone {ZONE_NAME_PREFIX}{slab.name}"
                zone = _zone_message(base, f"{ZONE_NAME_PREFIX}{slab.name}", slab)
                handle = self._setup_rpc("CreateProtectionZone", self._base.CreateProtectionZone, zone)
                self._zones.append((zone.name, handle))
        except Exception as e:
            try:
                self.clear_limits()
            except KortexLimitsError as cleanup:
                log.error("%s", cleanup)
            if isinstance(e, ValueError):
                raise
            raise KortexLimitsError(
                f"Setting the limits on the Kinova arm at {self.address}:{self.port} failed while {step} "
                f"({type(e).__name__}: {e}); what was set has been removed. Check {hint}."
            ) from e
        log.info(
            "Limits set on the Kinova arm: %d protection zones around the box %s - %s m, twist speed %.3f m/s",
            len(self._zones),
            lo.tolist(),
            hi.tolist(),
            speed,
        )

    def _set_soft_limit(self, mode: int, limit: float) -> None:
        """``SetTwistLinearSoftLimit`` of control mode ``mode`` to ``limit`` m/s."""
        message = self._k.ControlConfig_pb2.TwistLinearSoftLimit()
        message.control_mode = mode
        message.twist_linear_soft_limit = float(limit)
        self._setup_rpc("SetTwistLinearSoftLimit", self._control.SetTwistLinearSoftLimit, message)

    def _delete_stale_zones(self) -> None:
        """Delete the zones named :data:`ZONE_NAME_PREFIX` ... that a process that died left on the arm."""
        zones = self._setup_rpc("ReadAllProtectionZones", self._base.ReadAllProtectionZones).protection_zones
        for zone in zones:
            if zone.name.startswith(ZONE_NAME_PREFIX):
                log.warning("Deleting the protection zone %r left on the arm by an earlier run", zone.name)
                self._setup_rpc("DeleteProtectionZone", self._base.DeleteProtectionZone, zone.handle)

    def clear_limits(self) -> None:
        """Delete the zones this process created (by handle) and restore the soft limits it changed.

        Idempotent. Every step runs even if an earlier one failed, except after a call without a
        reply (the arm is then taken as unreachable, so closing does not wait out every timeout).

        Raises:
            KortexLimitsError: some step failed (listing them and where to remove them by hand).
        """
        zones, self._zones = self._zones, []
        limits, self._soft_limits = self._soft_limits, []
        if not (zones or limits):
            return
        failures: list[str] = []
        unreachable = not self.connected  # once the arm does not answer, the other steps are not tried

        def attempt(what: str, step: Callable[[], Any]) -> None:
            nonlocal unreachable
            if unreachable:
                failures.append(f"{what} (not tried: the arm is not connected or did not answer)")
                return
            try:
                step()
            except KortexTimeoutError as e:
                unreachable = True
                failures.append(f"{what} ({e})")
            except Exception as e:
                failures.append(f"{what} ({type(e).__name__}: {e})")

        for name, handle in zones:
            attempt(
                f"deleting the protection zone {name!r}",
                lambda handle=handle: self._setup_rpc("DeleteProtectionZone", self._base.DeleteProtectionZone, handle),
            )
        for mode_name, mode, previous in reversed(limits):
            attempt(
                f"restoring the {mode_name} twist linear soft limit to {previous} m/s",
                lambda mode=mode, previous=previous: self._set_soft_limit(mode, previous),
            )
        if failures:
            raise KortexLimitsError(
                f"Removing the limits set on the Kinova arm at {self.address}:{self.port} failed: "
                + "; ".join(failures)
                + f". Remove them in the Web App: Configurations > Protection Zones (zones named "
                f"'{ZONE_NAME_PREFIX}...') and Configurations > Speed Limits."
            )


def _zone_message(base_pb2: Any, name: str, slab: Slab) -> Any:
    """A ``Base_pb2.ProtectionZone``: an enabled, axis-aligned rectangular prism (no speed envelope)."""
    zone = base_pb2.ProtectionZone()
    zone.name = name
    zone.is_enabled = True
    shape = zone.shape
    shape.shape_type = base_pb2.RECTANGULAR_PRISM
    shape.origin.x, shape.origin.y, shape.origin.z = (float(c) for c in slab.center)  # m
    for d in slab.size:  # x, y, z edge lengths, m
        shape.dimensions.append(float(d))
    shape.orientation.row1.column1 = 1.0  # identity: the prism's edges along the base axes
    shape.orientation.row2.column2 = 1.0
    shape.orientation.row3.column3 = 1.0
    return zone


def _enum_name(enum: Any, value: int, unknown: str) -> str:
    """The protobuf enum's name for ``value``, else ``unknown``."""
    try:
        return str(enum.Name(value))
    except ValueError:
        return unknown


def _safety_names(enum: Any, bank: int, suffix: str) -> list[str]:
    """The ``Base.SafetyIdentifier`` names of the bits set in a fault or warning bank, lowest bit first."""
    names = []
    bit = 1
    while bit <= bank:
        if bank & bit:
            names.append(_enum_name(enum, bit, f"UNKNOWN_SAFETY_{bit:#x}") + suffix)
        bit <<= 1
    return names
