"""The Kortex adapter against a fake of the few Kortex classes it uses (no kortex_api, no robot).

The fake records every call, its arguments and its send options, so these tests pin the exact Kortex
conversation: connect/close order, the twist message's fields and units, feedback parsing (position,
frame id, state, fault banks), a reply timeout on every call, the protection zones and soft limits
set on the arm and removed again, and that the credentials reach the session request and nowhere else.
The fake's enum values are copied by hand from Kinova's reference pages (cited where they are used).
"""

from __future__ import annotations

import concurrent.futures
import itertools
import logging
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from viptl.backends.kinova.kortex import (
    INSTALL_HELP,
    NOT_ADVANCING,
    KortexArm,
    KortexLimitsError,
    KortexTimeoutError,
    check_kortex_available,
)
from viptl.backends.kinova.zones import box_slabs

USER, PASSWORD = "operator-7", "s3cret-Pa55"  # distinctive, so a leak is easy to find
ADDRESS, PORT = "10.0.0.5", 10000

# enums/Common/ArmState.md
ARM_STATES = {
    "ARMSTATE_UNSPECIFIED": 0,
    "ARMSTATE_BASE_INITIALIZATION": 1,
    "ARMSTATE_IDLE": 2,
    "ARMSTATE_INITIALIZATION": 3,
    "ARMSTATE_IN_FAULT": 4,
    "ARMSTATE_MAINTENANCE": 5,
    "ARMSTATE_SERVOING_LOW_LEVEL": 6,
    "ARMSTATE_SERVOING_READY": 7,
    "ARMSTATE_SERVOING_PLAYING_SEQUENCE": 8,
    "ARMSTATE_SERVOING_MANUALLY_CONTROLLED": 9,
    "ARMSTATE_RESERVED": 255,
}
# enums/Base/SafetyIdentifier.md (a subset: one bit each)
SAFETY = {
    "UNSPECIFIED_BASE_SAFETY_IDENTIFIER": 0x0,
    "FIRMWARE_UPDATE_FAILURE": 0x1,
    "MAXIMUM_AMBIENT_TEMPERATURE": 0x4,
    "MAXIMUM_CORE_TEMPERATURE": 0x8,
    "JOINT_FAULT": 0x10,
    "UNABLE_TO_REACH_POSE": 0x400,
    "MAXIMUM_VOLTAGE": 0x4000,
    "EMERGENCY_STOP_ACTIVATED": 0x800000,
    "EMERGENCY_LINE_ACTIVATED": 0x1000000,
    "POWERON_SELF_TEST_FAILURE": 0x10000000,
}
# enums/ControlConfig/ControlMode.md
CARTESIAN_JOYSTICK, CARTESIAN_TRAJECTORY = 2, 5
CONTROL_CALLS = {"SendTwistCommand", "Stop", "RefreshFeedback"}  # the ones under rpc_timeout_ms


class FakeEnum:
    """A protobuf enum wrapper: ``Name(value)``, ValueError for a value it does not define."""

    def __init__(self, values: dict[str, int]) -> None:
        self._names = {v: k for k, v in values.items()}

    def Name(self, value):
        if value not in self._names:
            raise ValueError(f"Enum has no name defined for value {value!r}")
        return self._names[value]


class FakeKortex:
    """Stand-ins for TCPTransport, RouterClient(SendOptions), SessionManager, the Base, BaseCyclic and
    ControlConfig clients and their messages.

    ``calls`` lists what the adapter did, in order; ``rpcs`` lists every RPC with its ``timeout_ms``.
    Every RPC takes ``options`` by keyword only, as the real stubs must be called (their second
    positional argument is ``deviceId``). ``fail`` maps a call name to the exception it raises, or to a
    list of outcomes consumed one per call (None: succeed). ``delay`` maps an RPC name to how long its
    reply takes (s): longer than the call's ``timeout_ms`` and it raises
    ``concurrent.futures.TimeoutError`` after the timeout, as ``future.result(timeout)`` does."""

    def __init__(self, position=(0.1, -0.2, 0.3)):
        self.calls: list[tuple] = []
        self.rpcs: list[tuple[str, int]] = []
        self.fail: dict[str, object] = {}
        self.delay: dict[str, float] = {}
        self.position = position
        self.frame_id = 100
        self.frame_id_advances = True
        self.active_state = ARM_STATES["ARMSTATE_SERVOING_READY"]
        self.fault_bank_a = self.fault_bank_b = self.warning_bank_a = self.warning_bank_b = 0
        self.hard_twist_linear = 0.5
        self.soft_limits = {CARTESIAN_JOYSTICK: 0.5, CARTESIAN_TRAJECTORY: 0.3}  # m/s per control mode
        self.zones: dict[int, object] = {}  # identifier -> zone, what the arm holds
        self.session_info = None
        self.twists: list = []
        ids = itertools.count(1)
        fake = self

        def record(name, *args):
            fake.calls.append((name, *args))
            outcome = fake.fail.get(name)
            if isinstance(outcome, list):
                outcome = outcome.pop(0) if outcome else None
            if outcome is not None:
                raise outcome

        def rpc(name, options, *args):
            fake.rpcs.append((name, options.timeout_ms))
            delay = fake.delay.get(name, 0.0)
            if delay * 1000 > options.timeout_ms:
                time.sleep(options.timeout_ms / 1000)
                raise concurrent.futures.TimeoutError()
            time.sleep(delay)
            record(name, *args)

        class TCPTransport:
            def __init__(self):
                record("TCPTransport")

            def connect(self, address, port):
                record("connect", address, port)

            def disconnect(self):
                record("disconnect")

        class RouterClient:
            def __init__(self, transport, error_callback):
                assert isinstance(transport, TCPTransport) and callable(error_callback)
                record("RouterClient")

        class RouterClientSendOptions:
            def __init__(self):
                self.timeout_ms = 10000  # kortex_api's default

        class SessionManager:
            def __init__(self, router):
                assert isinstance(router, RouterClient)
                record("SessionManager")

            def CreateSession(self, info, *, options):
                fake.session_info = info
                rpc("CreateSession", options)

            def CloseSession(self, *, options):
                rpc("CloseSession", options, options.timeout_ms)

        class BaseClient:
            def __init__(self, router):
                record("BaseClient")

            def SendTwistCommand(self, command, *, options):
                rpc("SendTwistCommand", options)
                fake.twists.append(command)

            def Stop(self, *, options):
                rpc("Stop", options)

            def SetServoingMode(self, mode, *, options):
                rpc("SetServoingMode", options, mode.servoing_mode)

            def CreateProtectionZone(self, zone, *, options):
                assert zone.is_enabled and zone.shape.shape_type == 3  # RECTANGULAR_PRISM (enums/Base/ShapeType.md)
                assert len(zone.shape.dimensions) == 3
                rpc("CreateProtectionZone", options, zone.name)
                zone.handle = SimpleNamespace(identifier=next(ids), permission=7)
                fake.zones[zone.handle.identifier] = zone
                return SimpleNamespace(identifier=zone.handle.identifier, permission=7)

            def DeleteProtectionZone(self, handle, *, options):
                rpc("DeleteProtectionZone", options, handle.identifier)
                del fake.zones[handle.identifier]  # KeyError: a handle the arm does not hold

            def ReadAllProtectionZones(self, *, options):
                rpc("ReadAllProtectionZones", options)
                return SimpleNamespace(protection_zones=list(fake.zones.values()))

        class BaseCyclicClient:
            def __init__(self, router):
                record("BaseCyclicClient")

            def RefreshFeedback(self, *, options):
                rpc("RefreshFeedback", options)
                x, y, z = fake.position
                feedback = SimpleNamespace(
                    frame_id=fake.frame_id,
                    base=SimpleNamespace(
                        tool_pose_x=x,
                        tool_pose_y=y,
                        tool_pose_z=z,
                        active_state=fake.active_state,
                        fault_bank_a=fake.fault_bank_a,
                        fault_bank_b=fake.fault_bank_b,
                        warning_bank_a=fake.warning_bank_a,
                        warning_bank_b=fake.warning_bank_b,
                    ),
                )
                fake.frame_id += int(fake.frame_id_advances)
                return feedback

        class ControlConfigClient:
            def __init__(self, router):
                record("ControlConfigClient")

            def GetKinematicHardLimits(self, *, options):
                rpc("GetKinematicHardLimits", options)
                return SimpleNamespace(twist_linear=fake.hard_twist_linear)

            def GetKinematicSoftLimits(self, info, *, options):
                rpc("GetKinematicSoftLimits", options, info.control_mode)
                return SimpleNamespace(twist_linear=fake.soft_limits[info.control_mode])

            def SetTwistLinearSoftLimit(self, limit, *, options):
                rpc("SetTwistLinearSoftLimit", options, limit.control_mode, limit.twist_linear_soft_limit)
                assert limit.control_mode in fake.soft_limits
                fake.soft_limits[limit.control_mode] = limit.twist_linear_soft_limit

        class CreateSessionInfo:
            username = password = session_inactivity_timeout = connection_inactivity_timeout = None

        class Twist:  # fields start unset (None) so the test sees what the adapter wrote
            linear_x = linear_y = linear_z = angular_x = angular_y = angular_z = None

        class TwistCommand:
            def __init__(self):
                self.reference_frame = None
                self.duration = None
                self.twist = Twist()

        class Row:
            def __init__(self):
                self.column1 = self.column2 = self.column3 = 0.0

        class ZoneShape:
            def __init__(self):
                self.shape_type = 0
                self.origin = SimpleNamespace(x=None, y=None, z=None)
                self.orientation = SimpleNamespace(row1=Row(), row2=Row(), row3=Row())
                self.dimensions: list[float] = []
                self.envelope_thickness = 0.0

        class ProtectionZone:
            def __init__(self):
                self.handle = None
                self.name = ""
                self.is_enabled = False
                self.shape = ZoneShape()

        self.ProtectionZone = ProtectionZone
        self.api = SimpleNamespace(
            TCPTransport=TCPTransport,
            RouterClient=RouterClient,
            RouterClientSendOptions=RouterClientSendOptions,
            SessionManager=SessionManager,
            Session_pb2=SimpleNamespace(CreateSessionInfo=CreateSessionInfo),
            # Kortex's enum values: MIXED 1, TOOL 2, BASE 3.
            Base_pb2=SimpleNamespace(
                TwistCommand=TwistCommand,
                CARTESIAN_REFERENCE_FRAME_MIXED=1,
                CARTESIAN_REFERENCE_FRAME_TOOL=2,
                CARTESIAN_REFERENCE_FRAME_BASE=3,
                ServoingModeInformation=lambda: SimpleNamespace(servoing_mode=None),
                SINGLE_LEVEL_SERVOING=2,  # Kortex's ServoingMode: SINGLE_LEVEL_SERVOING = 2, LOW_LEVEL_SERVOING = 3
                ProtectionZone=ProtectionZone,
                RECTANGULAR_PRISM=3,
                SafetyIdentifier=FakeEnum(SAFETY),
            ),
            Common_pb2=SimpleNamespace(ArmState=FakeEnum(ARM_STATES), **ARM_STATES),
            ControlConfig_pb2=SimpleNamespace(
                ControlModeInformation=lambda: SimpleNamespace(control_mode=None),
                TwistLinearSoftLimit=lambda: SimpleNamespace(control_mode=None, twist_linear_soft_limit=None),
                CARTESIAN_JOYSTICK=CARTESIAN_JOYSTICK,
                CARTESIAN_TRAJECTORY=CARTESIAN_TRAJECTORY,
            ),
            BaseClient=BaseClient,
            BaseCyclicClient=BaseCyclicClient,
            ControlConfigClient=ControlConfigClient,
        )

    def names(self):
        return [c[0] for c in self.calls]

    def zones_by_name(self):
        return {z.name: z for z in self.zones.values()}


CONNECT_CALLS = [
    ("TCPTransport",),
    ("RouterClient",),
    ("connect", ADDRESS, PORT),
    ("SessionManager",),
    ("CreateSession",),
    ("BaseClient",),
    ("BaseCyclicClient",),
    ("ControlConfigClient",),
    ("SetServoingMode", 2),
]
CLOSE_CALLS = [("Stop",), ("CloseSession", 1000), ("disconnect",)]


@pytest.fixture
def creds(monkeypatch):
    monkeypatch.setenv("VIPTL_KINOVA_USERNAME", USER)
    monkeypatch.setenv("VIPTL_KINOVA_PASSWORD", PASSWORD)


@pytest.fixture
def fake():
    return FakeKortex()


@pytest.fixture
def arm(creds, fake):
    with KortexArm(ADDRESS, PORT, _api=fake.api) as a:
        yield a


# --- connection, twist, feedback -------------------------------------------------------------


def test_connect_and_close_call_sequence(creds, fake):
    arm = KortexArm(ADDRESS, PORT, session_timeout_ms=30000, connection_timeout_ms=1500, _api=fake.api)
    assert fake.calls == []  # nothing happens before connect
    with arm as entered:
        assert entered is arm and arm.connected
        assert fake.calls == CONNECT_CALLS
    assert fake.calls == CONNECT_CALLS + CLOSE_CALLS
    assert not arm.connected
    info = fake.session_info
    assert (info.username, info.password) == (USER, PASSWORD)  # from the environment
    assert (info.session_inactivity_timeout, info.connection_inactivity_timeout) == (30000, 1500)


def test_the_session_stops_the_arm_200_ms_after_the_last_frame_by_default(creds, fake):
    KortexArm(ADDRESS, PORT, _api=fake.api).connect()
    assert fake.session_info.connection_inactivity_timeout == 200  # ms


def test_explicit_credentials_override_env(creds, fake):
    KortexArm(ADDRESS, PORT, username="other", password="pw2", _api=fake.api).connect()
    assert (fake.session_info.username, fake.session_info.password) == ("other", "pw2")


def test_send_twist_message_fields(arm, fake):
    arm.send_twist(np.array([0.05, -0.02, 0.01]))
    (cmd,) = fake.twists
    assert cmd.reference_frame == 3  # CARTESIAN_REFERENCE_FRAME_BASE
    assert cmd.duration == 0
    t = cmd.twist
    assert (t.linear_x, t.linear_y, t.linear_z) == (0.05, -0.02, 0.01)  # m/s, unscaled
    assert (t.angular_x, t.angular_y, t.angular_z) == (0.0, 0.0, 0.0)  # deg/s
    assert all(type(v) is float for v in (t.linear_x, t.linear_y, t.linear_z))


def test_read_pose_returns_feedback_metres(arm, fake):
    before = time.monotonic()
    pose = arm.read_pose()
    after = time.monotonic()
    np.testing.assert_array_equal(pose.position, [0.1, -0.2, 0.3])
    assert pose.position.shape == (3,)
    assert before <= pose.stamp <= after
    assert fake.names()[-1] == "RefreshFeedback"


def test_the_pose_sequence_is_the_feedbacks_frame_id_so_a_repeated_sample_shows(arm, fake):
    fake.frame_id = 7
    assert [arm.read_pose().sequence for _ in range(3)] == [7, 8, 9]
    fake.frame_id_advances = False  # the arm keeps answering with the same sample
    first, second = arm.read_pose(), arm.read_pose()
    assert first.sequence == second.sequence == 10
    assert second.stamp > first.stamp  # the receipt time alone would not show it


def test_stop_calls_base_stop(arm, fake):
    arm.stop()
    assert fake.calls[-1] == ("Stop",)


@pytest.mark.parametrize(
    "bad",
    [[np.nan, 0, 0], [0, np.inf, 0], [0, 0, -np.inf], [0.1, 0.2], [[0.1, 0.2, 0.3]], [0, 0, 0, 0], 0.1],
)
def test_invalid_twist_sends_nothing(arm, fake, bad):
    n = len(fake.calls)
    with pytest.raises(ValueError):
        arm.send_twist(np.array(bad, dtype=float))
    assert fake.twists == [] and len(fake.calls) == n


def test_close_when_stop_raises_still_releases_and_twice_is_harmless(arm, fake, caplog):
    fake.fail["Stop"] = RuntimeError("arm faulted")
    with caplog.at_level(logging.WARNING):
        arm.close()  # logs, does not raise
    assert fake.calls[-3:] == CLOSE_CALLS
    assert any("may still be moving" in r.getMessage() for r in caplog.records)
    n = len(fake.calls)
    arm.close()
    assert len(fake.calls) == n


def test_close_failures_do_not_mask_the_original_exception(creds, fake):
    fake.fail.update(Stop=RuntimeError("stop"), CloseSession=RuntimeError("close"))
    with pytest.raises(KeyError, match="the original"):
        with KortexArm(ADDRESS, PORT, _api=fake.api):
            raise KeyError("the original")
    assert fake.calls[-3:] == CLOSE_CALLS


def test_not_connected_raises(fake):
    arm = KortexArm(username="u", password="p", _api=fake.api)
    with pytest.raises(RuntimeError, match="connect"):
        arm.send_twist(np.zeros(3))
    with pytest.raises(RuntimeError):
        arm.read_pose()
    with pytest.raises(RuntimeError, match="connect"):
        arm.status()
    with pytest.raises(RuntimeError, match="connect"):
        arm.apply_limits(np.zeros(3), np.ones(3), 0.1)
    arm.clear_limits()  # nothing set: nothing to do
    arm.close()  # never connected: nothing to do
    assert fake.calls == []


def test_credentials_never_leak(creds, fake, caplog):
    caplog.set_level(logging.DEBUG)
    # The transport's error even echoes the password: it must be scrubbed.
    fake.fail["connect"] = OSError(f"connection refused (login {USER}:{PASSWORD})")
    arm = KortexArm(ADDRESS, PORT, _api=fake.api)
    with pytest.raises(ConnectionError) as info:
        arm.connect()
    message = str(info.value)
    assert f"{ADDRESS}:{PORT}" in message and "backend.address" in message
    assert "powered" in message
    assert info.value.__cause__ is None  # the cause carried a credential, so it is not chained
    assert fake.names()[-2:] == ["connect", "disconnect"]  # the half-open transport is released
    texts = [message, repr(arm), str(arm), caplog.text, repr(vars(arm))]
    for text in texts:
        assert PASSWORD not in text and USER not in text
    assert repr(arm) == f"KortexArm(address={ADDRESS!r}, port={PORT})"


def test_login_failure_is_a_connection_error_and_disconnects(creds, fake):
    fake.fail["CreateSession"] = RuntimeError("login refused")
    with pytest.raises(ConnectionError, match="logging in") as info:
        KortexArm(ADDRESS, PORT, _api=fake.api).connect()
    assert isinstance(info.value.__cause__, RuntimeError)  # harmless cause is kept
    assert PASSWORD not in str(info.value)
    assert fake.names()[-1] == "disconnect" and "CloseSession" not in fake.names()


def test_default_credentials_warn(monkeypatch, fake, caplog):
    monkeypatch.delenv("VIPTL_KINOVA_USERNAME", raising=False)
    monkeypatch.delenv("VIPTL_KINOVA_PASSWORD", raising=False)
    with caplog.at_level(logging.WARNING):
        KortexArm(_api=fake.api).connect()
    assert "VIPTL_KINOVA_USERNAME" in caplog.text and "VIPTL_KINOVA_PASSWORD" in caplog.text
    assert "admin" not in caplog.text
    assert (fake.session_info.username, fake.session_info.password) == ("admin", "admin")
    assert fake.calls[2] == ("connect", "192.168.1.10", 10000)


def test_without_kortex_api_raises_import_error_with_install_steps(monkeypatch):
    monkeypatch.setitem(sys.modules, "kortex_api", None)  # as if not installed
    arm = KortexArm(username="u", password="p")  # constructing needs no kortex_api
    with pytest.raises(ImportError) as info:
        arm.connect()
    assert "kortex_api" in str(info.value) and "--no-deps" in str(info.value)
    with pytest.raises(ImportError, match="--no-deps"):
        check_kortex_available()
    wheel = "kortex_api-2.6.0.post3-py3-none-any.whl"
    for step in (wheel, "artifactory.kinovaapps.com", "protobuf==3.20.3", f"--no-deps {wheel}"):
        assert step in INSTALL_HELP


def test_module_imports_without_kortex_api():
    code = "import sys; sys.modules['kortex_api'] = None; import viptl.backends.kinova.kortex"
    subprocess.run([sys.executable, "-c", code], check=True)


# --- timeouts ------------------------------------------------------------------------------------


def test_every_call_carries_its_timeout(creds, fake):
    """A whole session: each RPC's options carry rpc_timeout_ms (the control calls), setup_timeout_ms (the
    calls before and after motion) or Kinova's 1000 ms (CloseSession), never kortex_api's 10 s default."""
    arm = KortexArm(ADDRESS, PORT, rpc_timeout_ms=80, setup_timeout_ms=1500, _api=fake.api)
    with arm:
        arm.status()
        arm.apply_limits(np.array([0.3, -0.2, 0.05]), np.array([0.7, 0.2, 0.45]), 0.25)
        arm.send_twist(np.array([0.01, 0.0, 0.0]))
        arm.read_pose()
        arm.stop()
    expected = {name: 80 for name in CONTROL_CALLS} | {"CloseSession": 1000}
    assert {name for name, _ in fake.rpcs} == CONTROL_CALLS | {
        "CreateSession",
        "SetServoingMode",
        "GetKinematicHardLimits",
        "ReadAllProtectionZones",
        "GetKinematicSoftLimits",
        "SetTwistLinearSoftLimit",
        "CreateProtectionZone",
        "DeleteProtectionZone",
        "CloseSession",
    }
    for name, timeout_ms in fake.rpcs:
        assert timeout_ms == expected.get(name, 1500), name


@pytest.mark.parametrize(
    "call, rpc",
    [
        (lambda a: a.read_pose(), "RefreshFeedback"),
        (lambda a: a.send_twist(np.array([0.01, 0.0, 0.0])), "SendTwistCommand"),
        (lambda a: a.stop(), "Stop"),
        (lambda a: a.status(), "RefreshFeedback"),
    ],
)
def test_a_call_without_a_reply_in_time_raises_after_its_timeout(creds, fake, call, rpc):
    arm = KortexArm(ADDRESS, PORT, rpc_timeout_ms=30, _api=fake.api).connect()
    fake.delay[rpc] = 0.010  # a reply within the timeout is taken
    call(arm)
    fake.delay[rpc] = 0.5  # kortex_api would wait its default 10 s
    start = time.monotonic()
    with pytest.raises(KortexTimeoutError) as info:
        call(arm)
    elapsed = time.monotonic() - start
    assert 0.030 <= elapsed < 0.4, elapsed
    message = str(info.value)
    assert rpc in message and "30 ms" in message and "backend.rpc_timeout_ms" in message
    assert f"{ADDRESS}:{PORT}" in message
    assert isinstance(info.value, TimeoutError)


def test_a_login_without_a_reply_is_a_connection_error_after_the_setup_timeout(creds, fake):
    fake.delay["CreateSession"] = 1.0
    start = time.monotonic()
    with pytest.raises(ConnectionError, match="logging in") as info:
        KortexArm(ADDRESS, PORT, setup_timeout_ms=40, _api=fake.api).connect()
    assert time.monotonic() - start < 0.5
    assert isinstance(info.value.__cause__, KortexTimeoutError) and "40 ms" in str(info.value)
    assert fake.names()[-1] == "disconnect"


@pytest.mark.parametrize(
    "key", ["session_timeout_ms", "connection_timeout_ms", "rpc_timeout_ms", "setup_timeout_ms", "zone_thickness_m"]
)
@pytest.mark.parametrize("value", [0, -5, float("nan"), "200"])
def test_timeouts_and_thickness_must_be_positive(fake, key, value):
    with pytest.raises(ValueError, match=f"backend.{key}"):
        KortexArm(username="u", password="p", _api=fake.api, **{key: value})


def test_a_connection_timeout_within_the_keep_alive_interval_warns(fake, caplog):
    with caplog.at_level(logging.WARNING):
        KortexArm(username="u", password="p", connection_timeout_ms=200, _api=fake.api)
    assert "keep-alive" not in caplog.text
    with caplog.at_level(logging.WARNING):
        KortexArm(username="u", password="p", connection_timeout_ms=150, _api=fake.api)
    assert "keep-alive" in caplog.text and "150" in caplog.text


# --- state and faults ----------------------------------------------------------------------------


def test_status_of_a_ready_arm(arm, fake):
    status = arm.status()
    assert (status.ready, status.state, status.faults) == (True, "ARMSTATE_SERVOING_READY", ())


def test_status_decodes_the_fault_banks(arm, fake):
    fake.active_state = ARM_STATES["ARMSTATE_IN_FAULT"]
    fake.fault_bank_a = 0x10 | 0x800000  # JOINT_FAULT, EMERGENCY_STOP_ACTIVATED
    fake.fault_bank_b = 0x4 | 0x40000000  # MAXIMUM_AMBIENT_TEMPERATURE and a bit the enum does not define
    status = arm.status()
    assert not status.ready and status.state == "ARMSTATE_IN_FAULT"
    assert status.faults == (
        "JOINT_FAULT",
        "EMERGENCY_STOP_ACTIVATED",
        "MAXIMUM_AMBIENT_TEMPERATURE (bank B)",
        "UNKNOWN_SAFETY_0x40000000 (bank B)",
    )


@pytest.mark.parametrize("state", ["ARMSTATE_IDLE", "ARMSTATE_SERVOING_LOW_LEVEL", "ARMSTATE_MAINTENANCE"])
def test_a_state_other_than_servoing_ready_is_not_ready_even_without_faults(arm, fake, state):
    fake.active_state = ARM_STATES[state]
    assert arm.status() == type(arm.status())(ready=False, state=state, faults=())


def test_a_fault_alone_makes_the_arm_not_ready(arm, fake):
    fake.fault_bank_a = 0x1000000  # EMERGENCY_LINE_ACTIVATED, state still servoing ready
    status = arm.status()
    assert not status.ready and status.faults == ("EMERGENCY_LINE_ACTIVATED",)


def test_an_unknown_state_is_named_by_its_value(arm, fake):
    fake.active_state = 42
    status = arm.status()
    assert status.state == "UNKNOWN_ARM_STATE_42" and not status.ready


def test_warnings_are_logged_not_faults(arm, fake, caplog):
    fake.warning_bank_a = 0x8  # MAXIMUM_CORE_TEMPERATURE
    with caplog.at_level(logging.WARNING):
        status = arm.status()
    assert status.ready and status.faults == ()
    assert "MAXIMUM_CORE_TEMPERATURE" in caplog.text


def test_feedback_whose_frame_id_never_changes_makes_the_arm_not_ready(arm, fake):
    fake.frame_id_advances = False
    start = time.monotonic()
    status = arm.status()
    assert time.monotonic() - start >= 0.1  # it waited for the counter to move
    assert not status.ready and status.faults == (NOT_ADVANCING,)


# --- limits on the arm itself --------------------------------------------------------------------

LOW, HIGH = np.array([0.3, -0.2, 0.05]), np.array([0.7, 0.2, 0.45])


def test_box_slabs_hand_computed():
    slabs = {s.name: s for s in box_slabs(LOW, HIGH, 0.1)}
    assert list(slabs) == ["x-low", "x-high", "y-low", "y-high", "z-low", "z-high"]
    expected = {  # (centre, size): the box is 0.4 x 0.4 x 0.4 around (0.5, 0.0, 0.25)
        "x-low": ((0.25, 0.0, 0.25), (0.1, 0.6, 0.6)),
        "x-high": ((0.75, 0.0, 0.25), (0.1, 0.6, 0.6)),
        "y-low": ((0.5, -0.25, 0.25), (0.6, 0.1, 0.6)),
        "y-high": ((0.5, 0.25, 0.25), (0.6, 0.1, 0.6)),
        "z-low": ((0.5, 0.0, 0.0), (0.6, 0.6, 0.1)),
        "z-high": ((0.5, 0.0, 0.5), (0.6, 0.6, 0.1)),
    }
    for name, (center, size) in expected.items():
        np.testing.assert_allclose(slabs[name].center, center, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(slabs[name].size, size, atol=1e-12, err_msg=name)


def test_box_slabs_cover_the_shell_around_the_box_and_nothing_inside_it():
    rng = np.random.default_rng(0)
    t = 0.05
    slabs = box_slabs(LOW, HIGH, t)
    points = rng.uniform(LOW - 2 * t, HIGH + 2 * t, size=(20000, 3))

    def in_slab(p, s):
        return np.all(np.abs(p - s.center) <= s.size / 2, axis=-1)

    covered = np.any([in_slab(points, s) for s in slabs], axis=0)
    outside_by = np.max(np.maximum(LOW - points, points - HIGH), axis=1)  # > 0 outside, Chebyshev distance
    inside = outside_by < 0
    shell = (outside_by > 0) & (outside_by <= t)
    assert inside.sum() > 1000 and shell.sum() > 1000  # both cases well sampled
    assert not covered[inside].any()  # the tool is free inside the box
    assert covered[shell].all()  # and cannot get out of it without entering a zone


def test_apply_limits_sets_zones_and_soft_limits_and_close_removes_them(creds, fake):
    arm = KortexArm(ADDRESS, PORT, zone_thickness_m=0.1, _api=fake.api).connect()
    arm.apply_limits(LOW, HIGH, 0.25)
    assert fake.soft_limits == {CARTESIAN_JOYSTICK: 0.25, CARTESIAN_TRAJECTORY: 0.25}
    zones = fake.zones_by_name()
    assert sorted(zones) == sorted(f"viptl box {n}" for n in ("x-low", "x-high", "y-low", "y-high", "z-low", "z-high"))
    floor = zones["viptl box z-low"].shape
    assert (floor.origin.x, floor.origin.y, floor.origin.z) == pytest.approx((0.5, 0.0, 0.0))
    assert floor.dimensions == pytest.approx([0.6, 0.6, 0.1])
    rows = floor.orientation
    rotation = [[getattr(getattr(rows, f"row{i}"), f"column{j}") for j in (1, 2, 3)] for i in (1, 2, 3)]
    assert rotation == [[1, 0, 0], [0, 1, 0], [0, 0, 1]]
    created = set(fake.zones)
    arm.close()
    assert fake.zones == {}  # every zone removed ...
    deleted = {c[1] for c in fake.calls if c[0] == "DeleteProtectionZone"}
    assert deleted == created  # ... by the handles it got
    assert fake.soft_limits == {CARTESIAN_JOYSTICK: 0.5, CARTESIAN_TRAJECTORY: 0.3}  # the previous limits
    names = fake.names()
    assert names.index("Stop") < names.index("DeleteProtectionZone") < names.index("CloseSession")


def test_applying_limits_again_replaces_them_and_close_restores_the_first_previous_limit(arm, fake):
    arm.apply_limits(LOW, HIGH, 0.25)
    arm.apply_limits(LOW - 0.05, HIGH, 0.2)
    assert len(fake.zones) == 6 and fake.soft_limits[CARTESIAN_JOYSTICK] == 0.2
    assert fake.zones_by_name()["viptl box x-low"].shape.origin.x == pytest.approx(0.2)
    arm.clear_limits()
    assert fake.zones == {} and fake.soft_limits == {CARTESIAN_JOYSTICK: 0.5, CARTESIAN_TRAJECTORY: 0.3}
    n = len(fake.calls)
    arm.clear_limits()  # idempotent
    assert len(fake.calls) == n


def test_a_failed_zone_removes_what_was_set_and_names_what_to_check(arm, fake):
    fake.fail["CreateProtectionZone"] = [None, None, RuntimeError("zone table full")]
    with pytest.raises(KortexLimitsError) as info:
        arm.apply_limits(LOW, HIGH, 0.25)
    message = str(info.value)
    assert "viptl box y-low" in message and "zone table full" in message and "Protection Zones" in message
    assert fake.zones == {} and fake.soft_limits == {CARTESIAN_JOYSTICK: 0.5, CARTESIAN_TRAJECTORY: 0.3}
    assert arm.connected
    arm.apply_limits(LOW, HIGH, 0.25)  # the next try starts clean
    assert len(fake.zones) == 6


def test_a_failed_soft_limit_restores_the_other_and_names_what_to_check(arm, fake):
    fake.fail["SetTwistLinearSoftLimit"] = [None, RuntimeError("permission denied")]
    with pytest.raises(KortexLimitsError) as info:
        arm.apply_limits(LOW, HIGH, 0.25)
    message = str(info.value)
    assert "CARTESIAN_TRAJECTORY" in message and "Speed Limits" in message
    assert fake.soft_limits == {CARTESIAN_JOYSTICK: 0.5, CARTESIAN_TRAJECTORY: 0.3}
    assert fake.zones == {} and "CreateProtectionZone" not in fake.names()


def test_a_limit_call_without_a_reply_fails_cleanly(creds, fake):
    arm = KortexArm(ADDRESS, PORT, setup_timeout_ms=30, _api=fake.api).connect()
    fake.delay["CreateProtectionZone"] = 0.5
    with pytest.raises(KortexLimitsError) as info:
        arm.apply_limits(LOW, HIGH, 0.25)
    assert isinstance(info.value.__cause__, KortexTimeoutError) and "backend.setup_timeout_ms" in str(info.value)
    assert fake.soft_limits == {CARTESIAN_JOYSTICK: 0.5, CARTESIAN_TRAJECTORY: 0.3}


@pytest.mark.parametrize(
    "low, high, speed, key",
    [
        (HIGH, LOW, 0.25, "workspace_low"),
        (np.array([0.3, 0.2, 0.05]), HIGH, 0.25, "workspace_low"),  # empty along y
        (np.zeros(2), HIGH, 0.25, "workspace_low"),
        (np.array([0.3, np.nan, 0.05]), HIGH, 0.25, "workspace_low"),
        (LOW, HIGH, 0.0, "backend.max_speed"),
        (LOW, HIGH, float("inf"), "backend.max_speed"),
        (LOW, HIGH, 0.6, "backend.max_speed"),  # above the arm's hard limit, 0.5 m/s
    ],
)
def test_bad_limits_are_refused_and_nothing_is_left_set(arm, fake, low, high, speed, key):
    with pytest.raises(ValueError, match=key):
        arm.apply_limits(low, high, speed)
    assert fake.zones == {} and fake.soft_limits == {CARTESIAN_JOYSTICK: 0.5, CARTESIAN_TRAJECTORY: 0.3}
    assert "SetTwistLinearSoftLimit" not in fake.names() and "CreateProtectionZone" not in fake.names()


def test_zones_left_by_a_run_that_died_are_deleted_and_others_kept(arm, fake, caplog):
    for name in ("viptl box z-low", "Operator: monitor"):
        zone = fake.ProtectionZone()
        zone.name, zone.handle = name, SimpleNamespace(identifier=100 + len(fake.zones))
        fake.zones[zone.handle.identifier] = zone
    with caplog.at_level(logging.WARNING):
        arm.apply_limits(LOW, HIGH, 0.25)
    assert "viptl box z-low" in caplog.text
    names = [z.name for z in fake.zones.values()]
    assert names.count("viptl box z-low") == 1 and "Operator: monitor" in names and len(names) == 7
    arm.clear_limits()
    assert [z.name for z in fake.zones.values()] == ["Operator: monitor"]


def test_a_failed_removal_is_reported_with_where_to_remove_by_hand_and_close_still_releases(arm, fake, caplog):
    arm.apply_limits(LOW, HIGH, 0.25)
    fake.fail["DeleteProtectionZone"] = RuntimeError("arm busy")
    with pytest.raises(KortexLimitsError) as info:
        arm.clear_limits()
    message = str(info.value)
    assert "viptl box x-low" in message and "viptl box z-high" in message and "Web App" in message
    assert fake.soft_limits == {CARTESIAN_JOYSTICK: 0.5, CARTESIAN_TRAJECTORY: 0.3}  # restored regardless
    del fake.fail["DeleteProtectionZone"]
    arm.apply_limits(LOW, HIGH, 0.25)  # the zones left on the arm are deleted as an earlier run's
    assert len(fake.zones) == 6
    fake.fail["DeleteProtectionZone"] = RuntimeError("arm busy")  # inside close: logged, the session still closes
    with caplog.at_level(logging.ERROR):
        arm.close()
    assert "Removing the limits" in caplog.text and fake.calls[-2:] == CLOSE_CALLS[1:]


def test_closing_with_an_arm_that_stopped_answering_waits_out_one_timeout_not_every_step(creds, fake, caplog):
    arm = KortexArm(ADDRESS, PORT, setup_timeout_ms=30, _api=fake.api).connect()
    arm.apply_limits(LOW, HIGH, 0.25)
    for name in ("DeleteProtectionZone", "SetTwistLinearSoftLimit"):
        fake.delay[name] = 0.5
    n = len(fake.rpcs)
    start = time.monotonic()
    with caplog.at_level(logging.ERROR):
        arm.close()
    assert time.monotonic() - start < 0.25
    assert [name for name, _ in fake.rpcs[n:]] == ["Stop", "DeleteProtectionZone", "CloseSession"]
    assert "not tried" in caplog.text and "viptl box z-high" in caplog.text
    assert fake.calls[-1] == ("disconnect",)
