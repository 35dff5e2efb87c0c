"""The camera read in a process of its own, so its alignment never holds this process's GIL.

``rs.align.process`` (pyrealsense2 2.59) keeps Python's global interpreter lock for its whole
run, so a :class:`~viptl.backends.kinova.camera.LatestFrames` thread that aligns frames delays
every other thread of the process that wants to run meanwhile, the control loop included
(``benchmarks/results/camera_reader.md``). :class:`SubprocessCamera`
moves the camera, its wait for frames and its alignment into a child process (``spawn``: no
fork of a process with threads); its :meth:`~SubprocessCamera.read` here only receives the
finished :class:`~viptl.backends.kinova.camera.CameraFrame` (square and small) over a pipe, and
waits for it with the GIL released. It has the camera's interface (``read``, ``intrinsics``,
``depth_scale``, ``project``, ``image_size``, ``timeout_s``, start/stop), so it goes wherever a
:class:`~viptl.backends.kinova.camera.RealSenseCamera` goes::

    camera = SubprocessCamera(functools.partial(RealSenseCamera, image_size=96, serial=serial)).start()
    with LatestFrames(camera, mask_process(table, tool_pixel=..., radius_px=...)) as frames:
        ...  # frames.latest() on the control thread
    camera.stop()

Frames' ``host_stamp`` is the child's :func:`time.monotonic`, the same system-wide clock as here.
The child ends itself (stopping its camera) once this process is gone, killed included: its next
send finds the pipe closed.
As for any ``spawn`` child, the program's main module must start its work under
``if __name__ == "__main__":`` (the child imports it again); ``run.py`` and ``python -m`` modules do.
"""

from __future__ import annotations

import multiprocessing
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np

from viptl.backends.kinova.camera import CameraFrame, CameraIntrinsics, project_point


class CameraProcessError(RuntimeError):
    """The camera's process failed (its error and traceback are in the message) or ended."""


def _serve(factory: Callable[[], Any], conn: Any, stop: Any) -> None:
    """The child: build and start the camera, send ("ready", info), then ("frame", frame) until ``stop``."""
    camera = None
    try:
        camera = factory()
        if hasattr(camera, "start"):
            camera.start()
        info = {key: getattr(camera, key, None) for key in ("intrinsics", "depth_scale", "image_size", "timeout_s")}
        conn.send(("ready", info))
        while not stop.is_set():
            conn.send(("frame", camera.read()))
    except BaseException as e:
        try:
            conn.send(("error", (type(e).__name__, str(e), traceback.format_exc())))
        except (OSError, EOFError):  # the parent is gone
            pass
    finally:
        if camera is not None and hasattr(camera, "stop"):
            try:
                camera.stop()
            except Exception:
                pass
        conn.close()


class SubprocessCamera:
    """A camera (e.g. :class:`~viptl.backends.kinova.camera.RealSenseCamera`) that runs in a child process.

    Args:
        factory: builds the camera in the child: a picklable callable with no arguments (a
            module-level class or function, or a :func:`functools.partial` of one, not a lambda).
            The child calls its ``start()`` if it has one, and ``stop()`` when it ends.
        start_timeout_s: how long :meth:`start` waits for the child to import, build and start
            the camera, seconds.
        timeout_s: how long :meth:`read` waits for a frame, seconds; None: the camera's own
            ``timeout_s`` (how long its read may wait) plus one second, or 6 s without one.

    Not for use from two threads at once (one reader: :class:`~viptl.backends.kinova.camera.LatestFrames`).
    """

    def __init__(
        self, factory: Callable[[], Any], *, start_timeout_s: float = 30.0, timeout_s: float | None = None
    ) -> None:
        if not callable(factory):
            raise TypeError(f"factory must be a picklable callable () -> camera, got {type(factory).__name__}")
        for key, value in (("start_timeout_s", start_timeout_s), ("timeout_s", timeout_s)):
            if value is not None and not float(value) > 0:
                raise ValueError(f"{key} must be a positive number of seconds, got {value!r}")
        self.factory = factory
        self.start_timeout_s = float(start_timeout_s)
        self._timeout_s = None if timeout_s is None else float(timeout_s)
        self._context = multiprocessing.get_context("spawn")
        self._process: Any = None
        self._conn: Any = None
        self._stop: Any = None
        self._info: dict[str, Any] = {}

    # ------------------------------------------------------------------ lifecycle

    @property
    def started(self) -> bool:
        return self._process is not None

    def start(self) -> SubprocessCamera:
        """Start the child and wait until its camera is started.

        Raises:
            CameraProcessError: the camera failed to start in the child (its error is in the
                message), or the child did not report within ``start_timeout_s``.
        """
        if self._process is not None:
            return self
        ctx = self._context
        here, there = ctx.Pipe(duplex=False)
        self._stop = ctx.Event()
        self._process = ctx.Process(
            target=_serve, args=(self.factory, there, self._stop), name="camera-process", daemon=True
        )
        self._conn = here
        try:
            self._process.start()
            there.close()  # the child's end: EOF here once the child is gone
            kind, payload = self._receive(self.start_timeout_s, "to start")
            if kind != "ready":
                raise CameraProcessError(f"the camera process sent {kind!r} before 'ready'")
        except BaseException:
            self.stop()
            raise
        self._info = payload
        return self

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the child (its camera's ``stop()`` runs there) and join it; kill it after ``timeout_s``. Idempotent."""
        process, conn, self._process, self._conn = self._process, self._conn, None, None
        if process is None:
            return
        if process.pid is None:  # it never started
            conn.close()
            return
        self._stop.set()
        deadline = time.monotonic() + timeout_s
        try:
            while process.is_alive() and time.monotonic() < deadline:
                if conn.poll(0.01):  # drain: the child may be blocked sending a frame
                    conn.recv()
        except (EOFError, OSError):
            pass
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
            process.join(1.0)
        conn.close()

    def __enter__(self) -> SubprocessCamera:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ the camera's interface

    def _started_info(self, key: str) -> Any:
        if self._process is None:
            raise RuntimeError("the camera process is not started; call start() first")
        value = self._info.get(key)
        if value is None:
            raise AttributeError(f"the camera in the child process has no {key}")
        return value

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The child camera's colour intrinsics (after :meth:`start`)."""
        return self._started_info("intrinsics")

    @property
    def depth_scale(self) -> float:
        """The child camera's metres per depth unit (after :meth:`start`)."""
        return self._started_info("depth_scale")

    @property
    def image_size(self) -> int:
        """The side of the square frames (after :meth:`start`)."""
        return self._started_info("image_size")

    @property
    def timeout_s(self) -> float:
        """How long :meth:`read` waits for a frame, seconds."""
        if self._timeout_s is not None:
            return self._timeout_s
        own = self._info.get("timeout_s")
        return 6.0 if own is None else float(own) + 1.0

    def project(self, point_base: np.ndarray, extrinsics: np.ndarray) -> tuple[float, float]:
        """:func:`~viptl.backends.kinova.camera.project_point` with the child camera's intrinsics and image size."""
        k = self.intrinsics
        return project_point(
            point_base, extrinsics, k.fx, k.fy, k.cx, k.cy, width=k.width, height=k.height, image_size=self.image_size
        )

    def read(self) -> CameraFrame:
        """The next frame the child read; waits (GIL released) up to ``timeout_s``.

        Raises:
            CameraProcessError: the child's camera failed (its error and traceback in the
                message), the child ended, or no frame came within ``timeout_s``.
        """
        if self._process is None:
            raise RuntimeError("the camera process is not started; call start() or use it as a context manager")
        kind, payload = self._receive(self.timeout_s, "for a frame")
        if kind != "frame":
            raise CameraProcessError(f"the camera process sent {kind!r} instead of a frame")
        return payload

    def _receive(self, timeout_s: float, what: str) -> tuple[str, Any]:
        try:
            if not self._conn.poll(timeout_s):
                raise CameraProcessError(f"the camera process sent nothing within {timeout_s:g} s (waiting {what})")
            kind, payload = self._conn.recv()
        except (EOFError, OSError) as e:
            code = None
            if self._process is not None:
                self._process.join(1.0)
                code = self._process.exitcode
            raise CameraProcessError(f"the camera process ended (exit code {code}) while waiting {what}") from e
        if kind == "error":
            name, message, trace = payload
            raise CameraProcessError(f"the camera process failed: {name}: {message}\n{trace}")
        return kind, payload
