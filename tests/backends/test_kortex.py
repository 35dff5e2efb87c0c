"""The Kortex adapter against a fake of the few Kortex classes it uses (no kortex_api, no robot).

The fake records every call and message, so these tests pin the exact Kortex conversation:
connect/close order, the twist message's fields and units, feedback parsing, and that the
credentials reach the session request and nowhere else.
"""

from __future__ import annotations

import logging
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest

from viptl.backends.kinova.kortex import INSTALL_HELP, KortexArm, check_kortex_available

USER, PASSWORD = "operator-7", "s3cret-Pa55"  # distinctive, so a leak is easy to find
ADDRESS, PORT = "10.0.0.5", 10000


class FakeKortex:
    """Stand-ins for TCPTransport, RouterClient(SendOptions), SessionManager, the Base clients
    and the Session_pb2 / Base_pb2 messages; ``calls`` lists what the adapter did, in order.
    ``fail`` maps a call name ("connect", "CreateSession", "Stop", ...) to the exception it raises."""

    def __init__(self, feedback=(0.1, -0.2, 0.3)):
        self.calls: list[tuple] = []
        self.fail: dict[str, Exception] = {}
        self.feedback = feedback
        fake = self

        def record(name, *args):
            fake.calls.append((name, *args))
            if name in fake.fail:
                raise fake.fail[name]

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
                self.timeout_ms = 10000

        class SessionManager:
            def __init__(self, router):
                assert isinstance(router, RouterClient)
                record("SessionManager")

            def CreateSession(self, info):
                fake.session_info = info
                record("CreateSession")

            def CloseSession(self, options):
                record("CloseSession", options.timeout_ms)

        class BaseClient:
            def __init__(self, router):
                record("BaseClient")

            def SendTwistCommand(self, command):
                fake.twists.append(command)
                record("SendTwistCommand")

            def Stop(self):
                record("Stop")

            def SetServoingMode(self, mode):
                record("SetServoingMode", mode.servoing_mode)

        class BaseCyclicClient:
            def __init__(self, router):
                record("BaseCyclicClient")

            def RefreshFeedback(self):
                record("RefreshFeedback")
                x, y, z = fake.feedback
                return SimpleNamespace(base=SimpleNamespace(tool_pose_x=x, tool_pose_y=y, tool_pose_z=z))

        class CreateSessionInfo:
            username = password = session_inactivity_timeout = connection_inactivity_timeout = None

        class Twist:  # fields start unset (None) so the test sees what the adapter wrote
            linear_x = linear_y = linear_z = angular_x = angular_y = angular_z = None

        class TwistCommand:
            def __init__(self):
                self.reference_frame = None
                self.duration = None
                self.twist = Twist()

        self.twists: list[TwistCommand] = []
        self.session_info = None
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
            ),
            BaseClient=BaseClient,
            BaseCyclicClient=BaseCyclicClient,
        )

    def names(self):
        return [c[0] for c in self.calls]


CONNECT_CALLS = [
    ("TCPTransport",),
    ("RouterClient",),
    ("connect", ADDRESS, PORT),
    ("SessionManager",),
    ("CreateSession",),
    ("BaseClient",),
    ("BaseCyclicClient",),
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
    assert f"{ADDRESS}:{PORT}" in message and "backend.arm.address" in message
    assert "powered" in message
    assert info.value.__cause__ is None  # the cause carried a credential, so it is not chained
    assert fake.names()[-2:] == ["connect", "disconnect"]  # the half-open transport is released
    texts = [message, repr(arm), str(arm), caplog.text, repr(vars(arm))]
    for text in texts:
        assert PASSWORD not in text and USER not in text
    assert repr(arm) == f"KortexArm(address={ADDRESS!r}, port={PORT})"


def test_login_failure_is_a_connection_error_and_disconnects(creds, fake):
    fake.fail["CreateSession"] = TimeoutError("no reply")
    with pytest.raises(ConnectionError, match="logging in") as info:
        KortexArm(ADDRESS, PORT, _api=fake.api).connect()
    assert isinstance(info.value.__cause__, TimeoutError)  # harmless cause is kept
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
