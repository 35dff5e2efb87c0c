"""The camera in a child process (viptl.backends.kinova.camera_process), with fake cameras: no pyrealsense2.

The fakes are module-level classes, so a ``spawn`` child can unpickle them.
"""

from __future__ import annotations

import functools
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from viptl.backends.kinova import camera as cam
from viptl.backends.kinova.camera_process import CameraProcessError, SubprocessCamera

INTRINSICS = cam.CameraIntrinsics(fx=600.0, fy=600.0, cx=320.0, cy=240.0, width=640, height=480)


class FakeCamera:
    """Frame n has device stamp ``100 + n / 30`` s and rgb ``n % 256``; read n == ``fail_at`` raises.

    ``hold_gil_s``: each read first runs ``sum(range(...))``, one C call that keeps the GIL for
    about that long. ``marker``: ``stop()`` writes "stopped" there (so the test sees it ran in the child).
    """

    image_size, timeout_s, depth_scale, intrinsics = 8, 0.5, 0.001, INTRINSICS

    def __init__(self, read_s=0.005, fail_at=None, hold_gil_s=0.0, marker=None, fail_start=False):
        self.read_s, self.fail_at, self.marker, self.fail_start = read_s, fail_at, marker, fail_start
        self.n = 0
        self.terms = 0
        if hold_gil_s > 0:  # calibrate: how many terms of sum(range(...)) take hold_gil_s
            t0 = time.perf_counter()
            sum(range(10**6))
            self.terms = int(hold_gil_s / (time.perf_counter() - t0) * 10**6)

    def start(self):
        if self.fail_start:
            raise RuntimeError("Cannot start the RealSense camera (any serial): no RealSense device found")
        return self

    def read(self) -> cam.CameraFrame:
        n = self.n
        self.n += 1
        if n == self.fail_at:
            raise OSError("USB device disconnected")
        if self.terms:
            sum(range(self.terms))  # holds the GIL throughout
        time.sleep(self.read_s)
        s = self.image_size
        return cam.CameraFrame(
            rgb=np.full((s, s, 3), n % 256, np.uint8),
            depth=np.full((s, s), 0.5, np.float32),
            stamp=100.0 + n / 30.0,
            host_stamp=time.monotonic(),
            stamp_domain="global_time",
        )

    def stop(self):
        if self.marker is not None:
            Path(self.marker).write_text("stopped")


def test_frames_come_from_the_child_in_order_with_the_cameras_interface(tmp_path):
    marker = tmp_path / "stopped"
    camera = SubprocessCamera(functools.partial(FakeCamera, marker=str(marker)))
    with camera:
        pid = camera._process.pid
        assert pid != os.getpid()
        frames = [camera.read() for _ in range(5)]
        received = time.monotonic()
        assert camera.image_size == 8 and camera.depth_scale == 0.001 and camera.intrinsics == INTRINSICS
        assert camera.timeout_s == pytest.approx(1.5)  # the child camera's 0.5 s + 1 s
        # project() uses the child's intrinsics and image size: test_camera.py's hand-computed point,
        # (315, 202.5) in the 480 px crop, resized to 8 px centre-aligned: (u + 0.5) * 8 / 480 - 0.5
        T = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0], [0, 0, 0, 1.0]])
        expected = (315.5 / 60 - 0.5, 203.0 / 60 - 0.5)
        assert camera.project(np.array([0.1, 0.05, 0.2]), T) == pytest.approx(expected)
    assert [f.stamp for f in frames] == pytest.approx([100.0 + n / 30.0 for n in range(5)])
    assert [int(f.rgb[0, 0, 0]) for f in frames] == [0, 1, 2, 3, 4]
    assert frames[0].stamp_domain == "global_time"
    # the child's time.monotonic is this process's clock: stamps before now, in order
    hosts = np.array([f.host_stamp for f in frames])
    assert np.all(np.diff(hosts) > 0) and 0 < received - hosts[-1] < 1.0
    assert not camera.started and marker.read_text() == "stopped"  # the camera's stop() ran in the child
    with pytest.raises(RuntimeError, match="not started"):
        camera.read()


def test_an_error_in_the_child_is_raised_by_read_and_by_latest():
    with SubprocessCamera(functools.partial(FakeCamera, fail_at=3)) as camera:
        reader = cam.LatestFrames(camera, max_age_s=5.0).start()
        try:
            deadline = time.monotonic() + 5.0
            while reader.running and time.monotonic() < deadline:
                time.sleep(0.01)
            with pytest.raises(cam.CameraReaderError, match="CameraProcessError.*OSError: USB device disconnected"):
                reader.latest()
            trace = str(reader.error)
            assert "Traceback" in trace and "in read" in trace  # the child's traceback comes along
        finally:
            reader.stop()
        with pytest.raises(CameraProcessError, match="ended"):  # the child is gone after its error
            camera.read()


def test_a_camera_that_fails_to_start_fails_start():
    camera = SubprocessCamera(functools.partial(FakeCamera, fail_start=True), start_timeout_s=20.0)
    with pytest.raises(CameraProcessError, match="RuntimeError: Cannot start the RealSense camera.*no RealSense"):
        camera.start()
    assert not camera.started


def test_a_factory_that_cannot_be_pickled_fails_start_cleanly():
    camera = SubprocessCamera(lambda: FakeCamera())  # a lambda cannot travel to a spawned child
    with pytest.raises((AttributeError, TypeError, pickle.PicklingError), match="pickle"):
        camera.start()
    assert not camera.started
    camera.stop()  # nothing to stop


def test_a_killed_child_is_named_by_read():
    with SubprocessCamera(FakeCamera) as camera:
        camera.read()
        os.kill(camera._process.pid, signal.SIGKILL)
        with pytest.raises(CameraProcessError, match="ended \\(exit code -9\\)"):
            for _ in range(100):  # frames already in the pipe come first
                camera.read()


def test_the_child_stops_its_camera_when_this_process_is_killed(tmp_path):
    marker, pid_file = tmp_path / "stopped", tmp_path / "child.pid"
    script = (
        "import functools, os, signal, sys, time; sys.path.insert(0, sys.argv[1]);"
        "from tests.backends.test_camera_process import FakeCamera;"
        "from viptl.backends.kinova.camera_process import SubprocessCamera;"
        "camera = SubprocessCamera(functools.partial(FakeCamera, marker=sys.argv[2])).start();"
        "camera.read(); open(sys.argv[3], 'w').write(str(camera._process.pid));"
        "os.kill(os.getpid(), signal.SIGKILL)"
    )
    root = str(Path(__file__).resolve().parents[2])
    done = subprocess.run([sys.executable, "-c", script, root, str(marker), str(pid_file)], timeout=60)
    assert done.returncode == -signal.SIGKILL and pid_file.exists()
    deadline = time.monotonic() + 10.0
    while not marker.exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert marker.exists() and marker.read_text() == "stopped"  # the orphaned child stopped its camera
    child = int(pid_file.read_text())

    def ended() -> bool:  # gone, or a zombie its new parent has not reaped (a container's PID 1 may not)
        try:
            return Path(f"/proc/{child}/stat").read_text().rsplit(")", 1)[1].split()[0] == "Z"
        except (FileNotFoundError, ProcessLookupError):
            return True

    while not ended() and time.monotonic() < deadline:
        time.sleep(0.02)
    assert ended(), f"the camera process {child} outlived its parent"


def test_arguments_are_checked():
    with pytest.raises(TypeError, match="factory"):
        SubprocessCamera(3)
    for key in ("start_timeout_s", "timeout_s"):
        with pytest.raises(ValueError, match=key):
            SubprocessCamera(FakeCamera, **{key: 0.0})


def gaps_while(reader_camera, seconds=0.6):
    """Sleep 1 ms at a time on this thread while a LatestFrames reads ``reader_camera``: the gaps, s."""
    gaps = []
    with cam.LatestFrames(reader_camera, max_age_s=5.0):
        t = time.perf_counter()
        end = t + seconds
        while t < end:
            time.sleep(0.001)
            now = time.perf_counter()
            gaps.append(now - t)
            t = now
    return np.array(gaps)


def test_a_camera_that_holds_the_gil_delays_this_thread_only_when_it_runs_here():
    # Each read keeps the GIL for ~15 ms in one C call, as rs.align.process keeps it for its whole run.
    in_thread = gaps_while(FakeCamera(read_s=0.005, hold_gil_s=0.015))
    with SubprocessCamera(functools.partial(FakeCamera, read_s=0.005, hold_gil_s=0.015)) as camera:
        in_child = gaps_while(camera)

    def blocked(gaps):  # the share of the time this thread spent in sleeps of 1 ms that took over 8 ms
        return gaps[gaps > 0.008].sum() / gaps.sum()

    assert blocked(in_thread) > 0.5 and in_thread.max() > 0.012  # here: ~15 of every ~20 ms blocked
    assert blocked(in_child) < 0.05 and np.median(in_child) < 0.002  # in the child: unaffected
