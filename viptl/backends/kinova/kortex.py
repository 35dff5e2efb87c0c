"""The Kinova Gen3 adapter: :class:`~viptl.backends.kinova.arm.Arm` over Kinova's Kortex API.

This is the only module that talks to the hardware. ``kortex_api`` is imported only when
:meth:`KortexArm.connect` runs, so importing this module (and testing everything else) works
without it; see :data:`INSTALL_HELP` for how to install it.

Kortex names used here were checked against Kinova's own Python examples
(github.com/Kinovarobotics/Kinova-kortex2_Gen3_G3L, ``api_python/examples``):

- ``utilities.py`` (``DeviceConnection``): ``TCPTransport()``,
  ``RouterClient(transport, error_callback)``, ``transport.connect(ip, port)``,
  ``Session_pb2.CreateSessionInfo`` (``username``, ``password``, ``session_inactivity_timeout``,
  ``connection_inactivity_timeout``, both in ms), ``SessionManager(router).CreateSession(info)``,
  ``CloseSession(RouterClientSendOptions)`` with ``timeout_ms``, ``transport.disconnect()``,
  and the ``collections`` aliases it sets before importing ``kortex_api`` on Python >= 3.10.
- ``102-Movement_high_level/03-twist_command.py``: ``Base_pb2.TwistCommand`` with
  ``reference_frame``, ``duration = 0`` (until the next command) and
  ``twist.linear_x/y/z`` (m/s), ``twist.angular_x/y/z`` (deg/s); ``BaseClient.SendTwistCommand``;
  ``BaseClient.Stop()``.
- ``102-Movement_high_level/01-move_angular_and_cartesian.py``:
  ``BaseCyclicClient(router).RefreshFeedback().base.tool_pose_x/y/z`` (metres).
- ``110-Waypoints/02-send_cartesian_waypoint_trajectory.py``:
  ``Base_pb2.CARTESIAN_REFERENCE_FRAME_BASE``.

Units: positions in metres, linear velocities in m/s, both in the robot's base frame;
timestamps in seconds of :func:`time.monotonic`.
"""

from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from viptl.backends.kinova.arm import Arm, ToolPose

log = logging.getLogger(__name__)

__all__ = ["INSTALL_HELP", "KortexArm", "check_kortex_available"]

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

# CloseSession reply timeout, as in Kinova's utilities.py (ms).
_CLOSE_SESSION_TIMEOUT_MS = 1000


@dataclass(frozen=True)
class _KortexModules:
    """The Kortex classes and message modules the adapter uses (a test fakes just these)."""

    TCPTransport: Any
    RouterClient: Any
    RouterClientSendOptions: Any
    SessionManager: Any
    Session_pb2: Any
    Base_pb2: Any
    BaseClient: Any
    BaseCyclicClient: Any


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
        from kortex_api.autogen.messages import Base_pb2, Session_pb2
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
        BaseClient=BaseClient,
        BaseCyclicClient=BaseCyclicClient,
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


class KortexArm(Arm):
    """A Kinova Gen3 under Cartesian twist control through the Kortex API (TCP, single-level servoing).

    Use as a context manager (``with KortexArm(...) as arm:``) or call :meth:`connect` and
    :meth:`close`. A twist persists until the next one or :meth:`stop`, so the caller keeps
    sending and must stop (:meth:`close` stops first).

    Args:
        address: the robot's IP address (config key ``backend.arm.address``).
        port: the Kortex TCP port (10000; 10001 is UDP for 1 kHz cyclic control, not used here).
        username, password: the robot account; default: ``$VIPTL_KINOVA_USERNAME`` /
            ``$VIPTL_KINOVA_PASSWORD``, else the factory default (with a warning). Never logged.
        session_timeout_ms: the session inactivity timeout (ms).
        connection_timeout_ms: the connection inactivity timeout (ms).
        _api: tests only: a stand-in for the Kortex classes (the fields of ``_KortexModules``);
            None imports the real ``kortex_api`` at :meth:`connect`.
    """

    def __init__(
        self,
        address: str = "192.168.1.10",
        port: int = 10000,
        username: str | None = None,
        password: str | None = None,
        session_timeout_ms: int = 60000,
        connection_timeout_ms: int = 2000,
        _api: Any = None,
    ) -> None:
        self.address = address
        self.port = int(port)
        self.session_timeout_ms = int(session_timeout_ms)
        self.connection_timeout_ms = int(connection_timeout_ms)
        self._credentials = _resolve_credentials(username, password)
        self._api = _api
        self._k: Any = None  # the Kortex modules in use, set by connect()
        self._transport: Any = None
        self._session: Any = None
        self._base: Any = None
        self._cyclic: Any = None

    def __repr__(self) -> str:
        return f"KortexArm(address={self.address!r}, port={self.port})"

    # --- connection ---------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        """Whether a session is open."""
        return self._base is not None

    def connect(self) -> KortexArm:
        """Open the TCP connection and a session, create the Base clients; returns ``self``.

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
            session.CreateSession(info)
            self._session = session

            step = "creating the Base clients"
            base = k.BaseClient(router)
            self._cyclic = k.BaseCyclicClient(router)
            # Twist commands need single-level servoing (as Kinova's examples set before moving).
            step = "setting single-level servoing"
            mode = k.Base_pb2.ServoingModeInformation()
            mode.servoing_mode = k.Base_pb2.SINGLE_LEVEL_SERVOING
            base.SetServoingMode(mode)
            self._base = base
        except Exception as e:
            self._release()
            raw = f"{type(e).__name__}: {e}"
            detail = self._credentials.scrub(raw)
            err = ConnectionError(
                f"Could not connect to the Kinova arm at {self.address}:{self.port} while {step} "
                f"({detail}). Check that the robot is powered on and has finished booting, that "
                f"this computer is on the robot's network (ping {self.address}), that the config "
                f"key backend.arm.address is the robot's IP, and that {USERNAME_ENV} / "
                f"{PASSWORD_ENV} hold the robot's account."
            )
            # Chain the cause for debugging, unless its text carries a credential.
            raise err from (e if detail == raw else None)
        log.info("Connected to the Kinova arm at %s:%d", self.address, self.port)
        return self

    def close(self) -> None:
        """Stop the arm (best effort), close the session, disconnect. Idempotent; never raises.

        Every step runs even if an earlier one failed; failures are logged, so an exception
        already propagating (e.g. through ``__exit__``) is not masked.
        """
        if self._base is not None:
            try:
                self._base.Stop()
            except Exception:
                log.error(
                    "Stopping the Kinova arm at %s:%d failed while closing: it may still be moving "
                    "(use the emergency stop)",
                    self.address,
                    self.port,
                    exc_info=True,
                )
        self._release()

    def _release(self) -> None:
        """Close the session and disconnect the transport, each step regardless of the other."""
        session, transport = self._session, self._transport
        self._base = self._cyclic = self._session = self._transport = None
        if session is not None:
            try:
                options = self._k.RouterClientSendOptions()
                options.timeout_ms = _CLOSE_SESSION_TIMEOUT_MS
                session.CloseSession(options)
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

        Raises ValueError (and sends nothing) unless ``linear`` is 3 finite numbers.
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
        self._base.SendTwistCommand(command)

    def read_pose(self) -> ToolPose:
        """The tool position (3,) m in the base frame, stamped with time.monotonic() at receipt (s)."""
        self._require_connected()
        feedback = self._cyclic.RefreshFeedback()
        stamp = time.monotonic()
        b = feedback.base
        position = np.array([b.tool_pose_x, b.tool_pose_y, b.tool_pose_z], dtype=float)  # m
        return ToolPose(position=position, stamp=stamp)

    def stop(self) -> None:
        """Stop the arm now (``BaseClient.Stop()``)."""
        self._require_connected()
        self._base.Stop()
