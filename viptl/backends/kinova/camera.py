"""The RealSense D435 camera of the real-robot backend, and the robot mask computed from its depth.

:class:`RealSenseCamera` streams colour (``bgr8``) and depth (``z16``) from a D435 through a
``pyrealsense2`` pipeline (or replays a recording), aligns depth to colour with
``rs.align(rs.stream.color)``, and returns each frame as a :class:`CameraFrame`: RGB and depth in
metres, both centre-cropped to a square and resized to ``image_size`` exactly like the demo
videos (:func:`viptl.data.video.read_video`), so a real frame and a demo frame see the same field
of view at the same resolution.

:func:`robot_mask` marks what stands above the table (the arm) from the depth image, and
:func:`project_point` projects a point of the robot's base frame into that same square image, so
the mask can be restricted to a disc around the tool. :func:`calibrate_table` captures the depth
of the empty table that :func:`robot_mask` compares against.

:class:`LatestFrames` takes the camera off the control thread: a thread of its own reads frames
(and computes the mask, :func:`mask_process`) back to back and keeps the newest, which the
control loop takes with :meth:`LatestFrames.latest` without waiting; a failed read is raised there.

Conventions, for everything in this module:
  * depth in metres along the colour camera's optical axis (z, not range); 0 means no reading;
  * image coordinates ``(u, v)`` = (column, row), in pixel units, with the centre of pixel
    ``[row, col]`` at ``(u, v) = (col, row)`` (librealsense's convention for ``ppx, ppy``); round
    them to index an image;
  * the square image: the centre square of side ``min(width, height)`` (offset
    ``((width - side) // 2, (height - side) // 2)``), resized to ``image_size`` with OpenCV's
    centre-aligned resampling.

``pyrealsense2`` is imported only when a camera is created (``pip install pyrealsense2``, or the
``kinova`` extra); the mask and projection functions need only numpy and OpenCV.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

log = logging.getLogger(__name__)

_INSTALL_HINT = (
    "The RealSense camera needs pyrealsense2: `pip install pyrealsense2` (or `pip install -e '.[kinova]'`). "
    "If it is installed but fails to load with 'libusb-1.0.so.0: cannot open shared object file', install the "
    "system library too (Debian/Ubuntu: `apt-get install libusb-1.0-0`)."
)


def import_pyrealsense2() -> Any:
    """Import ``pyrealsense2``, raising an ImportError that says how to install it."""
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise ImportError(f"{_INSTALL_HINT} (import failed: {e})") from e
    return rs


@dataclass(frozen=True)
class CameraFrame:
    """One aligned colour + depth frame, centre-cropped to a square and resized.

    Attributes:
        rgb: (image_size, image_size, 3) uint8, RGB order.
        depth: (image_size, image_size) float32 metres, aligned to ``rgb`` pixel for pixel
            (0 = no depth reading there).
        stamp: the device timestamp, seconds: the colour frame's ``get_timestamp()`` (ms) / 1000,
            in the clock named by ``stamp_domain`` (the recording's time in a replay). Use it to
            order and space frames; it is the time of capture, not of receipt.
        host_stamp: seconds of :func:`time.monotonic` when :meth:`RealSenseCamera.read` received
            the frame: the clock of :class:`~viptl.backends.kinova.arm.ToolPose` stamps, for
            pairing a frame with an arm pose.
        stamp_domain: the clock of ``stamp`` (librealsense's ``rs.timestamp_domain`` name):
            ``"hardware_clock"`` (the camera's own clock, unrelated to the host's),
            ``"global_time"`` (the camera's clock mapped to the host's :func:`time.time`, a D435's
            default, so ``time.time() - stamp`` at receipt is the capture-to-receipt latency) or
            ``"system_time"`` (the host's :func:`time.time` when the driver got the frame: no
            frame metadata). ``"unknown"`` when not from a RealSense frame.
    """

    rgb: np.ndarray
    depth: np.ndarray
    stamp: float
    host_stamp: float = 0.0
    stamp_domain: str = "unknown"


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of the (full-resolution, uncropped) colour stream, in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


# --------------------------------------------------------------------------- crop + resize


def square_crop_box(width: int, height: int) -> tuple[int, int, int]:
    """The centre square of a ``width`` x ``height`` image: ``(left, top, side)`` in pixels."""
    side = min(width, height)
    return (width - side) // 2, (height - side) // 2, side


def square_resize(image: np.ndarray, image_size: int, interpolation: int) -> np.ndarray:
    """Centre-crop an (H, W[, C]) image to a square and resize it to ``image_size``."""
    h, w = image.shape[:2]
    left, top, side = square_crop_box(w, h)
    crop = image[top : top + side, left : left + side]
    if side == image_size:
        return np.ascontiguousarray(crop)
    return cv2.resize(crop, (image_size, image_size), interpolation=interpolation)


def square_rgb(rgb: np.ndarray, image_size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (image_size, image_size, 3) uint8 (area averaging when shrinking)."""
    return square_resize(rgb, image_size, cv2.INTER_AREA)


def square_depth(depth: np.ndarray, image_size: int) -> np.ndarray:
    """(H, W) depth -> (image_size, image_size): nearest neighbour, so no mixed or invented depths.

    ``INTER_NEAREST_EXACT`` picks the source pixel whose centre is nearest the output pixel's
    centre (plain ``INTER_NEAREST`` floors and so shifts depth up-left of the area-averaged RGB by
    up to half an output pixel).
    """
    return square_resize(depth, image_size, cv2.INTER_NEAREST_EXACT)


def to_square_pixel(u: float, v: float, width: int, height: int, image_size: int) -> tuple[float, float]:
    """Map a full-resolution pixel coordinate to the square ``image_size`` image (same crop + resize)."""
    left, top, side = square_crop_box(width, height)
    s = image_size / side
    # OpenCV resizes centre-aligned: src = (dst + 0.5) / s - 0.5, so dst = (src + 0.5) * s - 0.5.
    return (u - left + 0.5) * s - 0.5, (v - top + 0.5) * s - 0.5


def project_point(
    point_base: np.ndarray,
    extrinsics: np.ndarray,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    *,
    width: int,
    height: int,
    image_size: int,
) -> tuple[float, float]:
    """Project a point of the robot's base frame into the square image of :meth:`RealSenseCamera.read`.

    Args:
        point_base: (3,) metres, in the robot's base frame.
        extrinsics: (4, 4) homogeneous base -> colour-camera transform (``p_cam = T @ p_base``),
            camera frame x right, y down, z forward (librealsense / OpenCV).
        fx, fy, cx, cy: the colour stream's pinhole intrinsics at full resolution, pixels
            (:attr:`RealSenseCamera.intrinsics`; lens distortion is ignored, as the D435's colour
            stream reports none).
        width, height: the full-resolution colour image size the intrinsics belong to.
        image_size: side of the square output image.

    Returns:
        ``(u, v)`` = (column, row) in the square image, pixel centres at integers (may lie outside
        ``[0, image_size)`` when the point is outside the crop).

    Raises:
        ValueError: the point is not in front of the camera (z <= 0).
    """
    T = np.asarray(extrinsics, dtype=np.float64)
    p = np.asarray(point_base, dtype=np.float64).reshape(3)
    if T.shape != (4, 4):
        raise ValueError(f"extrinsics must be a (4, 4) base->camera transform, got shape {T.shape}")
    x, y, z = T[:3, :3] @ p + T[:3, 3]
    if z <= 0:
        raise ValueError(f"point {p.tolist()} is behind the camera (z = {z:.3f} m in the camera frame)")
    return to_square_pixel(fx * x / z + cx, fy * y / z + cy, width, height, image_size)


# --------------------------------------------------------------------------- frames


def frameset_to_camera_frame(frames: Any, align: Any, depth_scale: float, image_size: int) -> CameraFrame | None:
    """Align a RealSense colour + depth frameset and convert it to a :class:`CameraFrame`.

    Args:
        frames: an ``rs.composite_frame`` with a colour (``bgr8`` or ``rgb8``) and a ``z16`` depth frame.
        align: an ``rs.align(rs.stream.color)`` processing block.
        depth_scale: metres per depth unit (the depth sensor's ``get_depth_scale()``).
        image_size: side of the square output images.

    Returns:
        The frame, or None when the frameset lacks colour or depth (a partial set from the syncer).
    """
    rs = import_pyrealsense2()
    aligned = align.process(frames)
    color = aligned.get_color_frame()
    depth = aligned.get_depth_frame()
    if not color or not depth:
        return None
    image = np.asanyarray(color.get_data())
    fmt = color.get_profile().format()
    if fmt == rs.format.bgr8:
        rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    elif fmt == rs.format.rgb8:
        rgb = np.array(image)
    else:
        raise RuntimeError(f"colour stream format {fmt} is not supported; stream bgr8 (or rgb8)")
    raw = np.asanyarray(depth.get_data())
    metres = raw.astype(np.float32) * np.float32(depth_scale)
    return CameraFrame(
        rgb=square_rgb(rgb, image_size),
        depth=square_depth(metres, image_size),
        stamp=float(color.get_timestamp()) / 1000.0,
        host_stamp=time.monotonic(),
        stamp_domain=color.get_frame_timestamp_domain().name,
    )


class RealSenseCamera:
    """A RealSense D435 (or a recording of one): aligned RGB + depth frames, square and resized.

    Args:
        width, height, fps: the colour and depth stream mode (both streams use it; the D435
            supports 640 x 480 at 6/15/30 fps for both). Ignored when replaying a recording,
            whose streams are what was recorded.
        image_size: side of the square frames :meth:`read` returns.
        serial: the camera's serial number (as printed by ``rs-enumerate-devices``), to pick one
            of several; None takes the first camera found.
        bag_path: replay this recording (``.bag``, or ``.db3`` written by pyrealsense2 >= 2.57's
            ``rs.recorder``) instead of streaming a live camera. It replays once, in real time (at the
            pace it was recorded), as the live camera would stream: :meth:`read` gets the latest frameset
            (frames are skipped when reads are slower than the recording's frame rate), and reading past the end
            raises RuntimeError.
        timeout_s: how long :meth:`read` waits for a frameset.
        _pipeline_factory: returns the ``rs.pipeline`` to use (default ``rs.pipeline``); e.g.
            ``lambda: rs.pipeline(ctx)`` to stream from a context of your own. With it, :meth:`start`
            skips its quick "is a camera connected?" check and leaves that to ``pipeline.start``.

    Use as a context manager, or call :meth:`start` and :meth:`stop`.
    """

    def __init__(
        self,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
        image_size: int = 96,
        serial: str | None = None,
        _pipeline_factory: Callable[[], Any] | None = None,
        *,
        bag_path: str | None = None,
        timeout_s: float = 5.0,
    ) -> None:
        if width <= 0 or height <= 0 or fps <= 0 or image_size <= 0:
            raise ValueError(
                f"width, height, fps and image_size must be positive, got {width}, {height}, {fps}, {image_size}"
            )
        self._rs = import_pyrealsense2()
        self.width, self.height, self.fps = int(width), int(height), int(fps)
        self.image_size = int(image_size)
        self.serial = serial
        self.bag_path = None if bag_path is None else str(bag_path)
        self.timeout_s = float(timeout_s)
        self._custom_pipeline = _pipeline_factory is not None
        self._pipeline_factory = _pipeline_factory or self._rs.pipeline
        self._pipeline: Any = None
        self._align: Any = None
        self._depth_scale: float | None = None
        self._intrinsics: CameraIntrinsics | None = None
        self._last_color: tuple[int, float] | None = None

    # ------------------------------------------------------------------ lifecycle

    @property
    def started(self) -> bool:
        return self._pipeline is not None

    def start(self) -> RealSenseCamera:
        """Start streaming (or replaying). Raises RuntimeError naming what to check when no camera is found."""
        if self._pipeline is not None:
            return self
        rs = self._rs
        config = rs.config()
        if self.bag_path is not None:
            config.enable_device_from_file(self.bag_path, repeat_playback=False)
            config.enable_stream(rs.stream.color)
            config.enable_stream(rs.stream.depth)
        else:
            if not self._custom_pipeline:
                self._check_connected()  # rs.pipeline.start waits 15 s before it says "No device connected"
            if self.serial is not None:
                config.enable_device(str(self.serial))
            config.enable_stream(rs.stream.color, self.width, self.height, rs.format.bgr8, self.fps)
            config.enable_stream(rs.stream.depth, self.width, self.height, rs.format.z16, self.fps)
        pipeline = self._pipeline_factory()
        try:
            profile = pipeline.start(config)
        except RuntimeError as e:
            raise RuntimeError(self._start_failure(e)) from e
        try:
            device = profile.get_device()
            self._depth_scale = float(device.first_depth_sensor().get_depth_scale())
            intr = profile.get_stream(rs.stream.color).as_video_stream_profile().get_intrinsics()
            self._intrinsics = CameraIntrinsics(
                fx=float(intr.fx),
                fy=float(intr.fy),
                cx=float(intr.ppx),
                cy=float(intr.ppy),
                width=int(intr.width),
                height=int(intr.height),
            )
        except Exception:
            pipeline.stop()
            raise
        self._align = rs.align(rs.stream.color)
        self._last_color = None
        self._pipeline = pipeline
        return self

    def _check_connected(self) -> None:
        rs = self._rs
        serials = []
        for device in rs.context().query_devices():
            try:
                serials.append(device.get_info(rs.camera_info.serial_number))
            except RuntimeError:
                serials.append("?")
        if not serials:
            raise RuntimeError(self._start_failure("no RealSense device found"))
        if self.serial is not None and str(self.serial) not in serials:
            raise RuntimeError(self._start_failure(f"no device with that serial; found serials {serials}"))

    def _start_failure(self, error: object) -> str:
        if self.bag_path is not None:
            return f"Cannot replay RealSense recording '{self.bag_path}': {error}"
        which = f"with serial '{self.serial}'" if self.serial is not None else "(any serial)"
        return (
            f"Cannot start the RealSense camera {which} at {self.width}x{self.height} @ {self.fps} fps: {error}. "
            "Check that the D435 is plugged into a USB3 port with a USB3 cable (over a USB2 link it offers "
            "only a few low-rate modes), that `rs-enumerate-devices` lists it"
            + (" with that serial" if self.serial is not None else "")
            + ", that the stream mode is one it supports, and that no other process (realsense-viewer, "
            "another run) holds the camera."
        )

    def stop(self) -> None:
        """Stop streaming; safe to call twice."""
        pipeline, self._pipeline = self._pipeline, None
        if pipeline is not None:
            pipeline.stop()

    def __enter__(self) -> RealSenseCamera:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ frames

    @property
    def depth_scale(self) -> float:
        """Metres per depth unit, from the depth sensor (after :meth:`start`)."""
        if self._depth_scale is None:
            raise RuntimeError("the camera is not started; call start() first")
        return self._depth_scale

    @property
    def intrinsics(self) -> CameraIntrinsics:
        """The colour stream's intrinsics at full resolution (after :meth:`start`); for :func:`project_point`."""
        if self._intrinsics is None:
            raise RuntimeError("the camera is not started; call start() first")
        return self._intrinsics

    def project(self, point_base: np.ndarray, extrinsics: np.ndarray) -> tuple[float, float]:
        """:func:`project_point` with this camera's intrinsics and image size."""
        k = self.intrinsics
        return project_point(
            point_base, extrinsics, k.fx, k.fy, k.cx, k.cy, width=k.width, height=k.height, image_size=self.image_size
        )

    def read(self) -> CameraFrame:
        """Wait for the next colour + depth frameset and return it aligned, square and resized.

        Each call returns a new colour frame: a frameset that repeats the previous colour frame
        (the syncer re-pairs it with a newer depth frame) is skipped.

        Raises:
            RuntimeError: not started, or no complete frameset within ``timeout_s`` (camera
                unplugged, or the end of a recording).
        """
        if self._pipeline is None:
            raise RuntimeError("the camera is not started; call start() or use it as a context manager")
        deadline = time.monotonic() + self.timeout_s
        while True:
            remaining_ms = int(max(1.0, (deadline - time.monotonic()) * 1000.0))
            ok, frames = self._pipeline.try_wait_for_frames(remaining_ms)
            if ok:
                color = frames.get_color_frame()
                key = (int(color.get_frame_number()), float(color.get_timestamp())) if color else None
                if key is not None and key != self._last_color:
                    frame = frameset_to_camera_frame(frames, self._align, self.depth_scale, self.image_size)
                    if frame is not None:
                        self._last_color = key
                        return frame
            if not ok or time.monotonic() >= deadline:
                source = (
                    f"recording '{self.bag_path}' (at its end?)"
                    if self.bag_path
                    else "the RealSense camera (unplugged? USB3?)"
                )
                raise RuntimeError(f"no colour + depth frames from {source} within {self.timeout_s:g} s")


# --------------------------------------------------------------------------- robot mask


def _disc(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def robot_mask(
    depth: np.ndarray,
    table_depth: np.ndarray | float,
    height_threshold_m: float = 0.03,
    *,
    tool_pixel: tuple[float, float] | None = None,
    radius_px: float | None = None,
    open_px: int = 1,
    dilate_px: int = 4,
) -> np.ndarray:
    """Where the robot is: pixels at least ``height_threshold_m`` closer to the camera than the table.

    Args:
        depth: (H, W) metres, aligned to the colour image (:attr:`CameraFrame.depth`); 0 = no reading.
        table_depth: the empty table's depth in metres: a scalar (a camera looking straight down
            at a flat table) or an (H, W) image of the empty table (:func:`calibrate_table`,
            0 where it had no reading: never marked).
        height_threshold_m: metres; a pixel is marked when ``0 < depth < table_depth - threshold``.
            The difference is along the optical axis, which is the height above the table for a
            top-down camera (and smaller than the height for an oblique one).
        tool_pixel: ``(u, v)`` (column, row) of the tool in this image (:func:`project_point`);
            with ``radius_px``, only pixels within ``radius_px`` of it are kept, after cleanup.
        radius_px: the disc's radius in pixels of this image.
        open_px: radius (pixels) of the morphological opening that removes depth speckle (0: none).
        dilate_px: radius (pixels) of the dilation after it, a margin around the arm (0: none).

    Returns:
        (H, W) bool, True on the robot.
    """
    d = np.asarray(depth, dtype=np.float32)
    if d.ndim != 2:
        raise ValueError(f"depth must be an (H, W) image, got shape {d.shape}")
    table = np.asarray(table_depth, dtype=np.float32)
    if table.ndim not in (0, 2) or (table.ndim == 2 and table.shape != d.shape):
        raise ValueError(f"table_depth must be a scalar or an {d.shape} image, got shape {table.shape}")
    if (tool_pixel is None) != (radius_px is None):
        raise ValueError("pass tool_pixel and radius_px together (or neither)")
    raw = (d > 0) & (table > 0) & (d < table - np.float32(height_threshold_m))
    mask = raw.astype(np.uint8)
    if open_px > 0:
        mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _disc(int(open_px)))
    if dilate_px > 0:
        mask = cv2.dilate(mask, _disc(int(dilate_px)))
    out = mask.astype(bool)
    if tool_pixel is not None:
        h, w = d.shape
        rows, cols = np.ogrid[:h, :w]
        u, v = tool_pixel
        out &= (cols - u) ** 2 + (rows - v) ** 2 <= float(radius_px) ** 2
    return out


def calibrate_table(camera: Any, n_frames: int = 30) -> np.ndarray:
    """The empty table's depth: per-pixel mean over ``n_frames`` frames of the valid (non-zero) readings.

    Args:
        camera: a started camera with ``read() -> CameraFrame`` (:class:`RealSenseCamera`).
        n_frames: how many frames to average.

    Returns:
        (image_size, image_size) float32 metres, 0 where no frame had a reading; pass it to
        :func:`robot_mask` as ``table_depth``. Capture it with the arm out of view.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    total: np.ndarray | None = None
    count: np.ndarray | None = None
    for _ in range(n_frames):
        depth = np.asarray(camera.read().depth, dtype=np.float64)
        if total is None:
            total, count = np.zeros_like(depth), np.zeros(depth.shape, dtype=np.int64)
        valid = depth > 0
        total[valid] += depth[valid]
        count[valid] += 1
    assert total is not None and count is not None
    return np.where(count > 0, total / np.maximum(count, 1), 0.0).astype(np.float32)


# --------------------------------------------------------------------------- the reader thread


class CameraReaderError(RuntimeError):
    """The camera's reader thread failed; its exception is this error's ``__cause__``."""


class StaleFrameError(RuntimeError):
    """The newest camera frame is older than the reader's ``max_age_s`` (the camera stopped delivering)."""


@dataclass(frozen=True)
class LatestFrame:
    """The newest frame of a :class:`LatestFrames` reader, processed on its thread.

    Attributes:
        frame: the :class:`CameraFrame` that ``camera.read()`` returned (``stamp``: the device
            timestamp, seconds, in ``stamp_domain``).
        rgb: (S, S, 3) uint8, the first output of ``process`` (``frame.rgb`` without one).
        mask: (S, S) bool, the second output of ``process`` (None without one).
        index: 0, 1, 2, ... for the frames the reader read in turn; a gap between two frames a
            caller got is the number of frames it skipped.
        received: seconds of the reader's clock (default :func:`time.monotonic`) when ``read()``
            returned the frame; the age :meth:`LatestFrames.latest` checks is measured from it.
        processed: seconds of the same clock when ``process`` returned (``received`` without one).
    """

    frame: CameraFrame
    rgb: np.ndarray
    mask: np.ndarray | None
    index: int
    received: float
    processed: float

    @property
    def stamp(self) -> float:
        """The device timestamp of the frame, seconds (:attr:`CameraFrame.stamp`)."""
        return self.frame.stamp


class LatestFrames:
    """Reads a camera on a thread of its own and keeps the newest frame, so a control loop never waits for it.

    The thread calls ``camera.read()`` back to back (a :class:`RealSenseCamera` blocks until the
    next frameset, about 33 ms at 30 fps, and aligns it), runs ``process(frame)`` on it (e.g. the
    robot mask: :func:`mask_process`) and publishes the result; :meth:`latest` returns the newest
    published one without touching the camera. The first exception of ``read`` or ``process`` ends
    the thread and is kept: every later :meth:`latest` raises :class:`CameraReaderError` from it,
    on the caller's thread, so the caller can stop the arm.

    ``process`` runs on the reader's thread: anything it reads that the control loop writes (the
    latest tool pose, to restrict the mask to a disc around the tool) must be safe to read from
    another thread, e.g. an attribute the control loop rebinds to a new array each period (never
    one it mutates in place). The pose it reads is the newest, not the one at the frame's capture.

    Args:
        camera: a started camera with ``read() -> CameraFrame`` (:class:`RealSenseCamera`); the
            caller starts and stops it, stopping it after this reader (:meth:`stop` joins the thread
            first, so the camera is never stopped under a read).
        process: ``process(frame) -> (rgb, mask)``, run on the reader's thread for each frame;
            None: ``(frame.rgb, None)``.
        max_age_s: :meth:`latest` raises :class:`StaleFrameError` when the newest frame was
            received longer ago than this, seconds (the usual age is at most the camera's frame
            interval plus the processing).
        start_timeout_s: how long :meth:`start` waits for the first processed frame, seconds.
        clock: the host clock of ``received``, ``processed`` and the age check, seconds.
        name: the thread's name.

    Use as a context manager, or call :meth:`start` and :meth:`stop`; a reader runs once.
    """

    def __init__(
        self,
        camera: Any,
        process: Callable[[CameraFrame], tuple[np.ndarray, np.ndarray]] | None = None,
        *,
        max_age_s: float = 0.2,
        start_timeout_s: float = 5.0,
        clock: Callable[[], float] = time.monotonic,
        name: str = "camera-reader",
    ) -> None:
        if not callable(getattr(camera, "read", None)):
            raise TypeError(f"camera must have a read() -> CameraFrame method, got {type(camera).__name__}")
        if process is not None and not callable(process):
            raise TypeError(f"process must be a callable frame -> (rgb, mask) or None, got {type(process).__name__}")
        for key, value in (("max_age_s", max_age_s), ("start_timeout_s", start_timeout_s)):
            if not float(value) > 0:
                raise ValueError(f"{key} must be a positive number of seconds, got {value!r}")
        self.camera, self.process = camera, process
        self.max_age_s, self.start_timeout_s = float(max_age_s), float(start_timeout_s)
        self._clock = clock
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._latest: LatestFrame | None = None
        self._error: BaseException | None = None
        self._state = "new"  # -> "running" -> "stopped"

    # ------------------------------------------------------------------ lifecycle

    @property
    def running(self) -> bool:
        """Whether the reader's thread is alive (False once it stopped or failed)."""
        return self._thread.is_alive()

    @property
    def error(self) -> BaseException | None:
        """The exception that ended the reader's thread, or None."""
        return self._error

    def start(self) -> LatestFrames:
        """Start the thread and wait for the first processed frame (up to ``start_timeout_s``).

        Raises:
            CameraReaderError: the first read or process failed (the cause is its exception).
            TimeoutError: no frame within ``start_timeout_s`` (the thread is stopped).
            RuntimeError: the reader was started before.
        """
        if self._state != "new":
            raise RuntimeError("this LatestFrames was started before; a reader runs once, make a new one")
        self._state = "running"
        self._thread.start()
        try:
            self.wait_newer(-1, self.start_timeout_s)
        except BaseException:
            try:
                self.stop()
            except TimeoutError as e:  # a read still blocked: say so, but raise why start failed
                log.warning("%s", e)
            raise
        return self

    def stop(self, timeout_s: float | None = None) -> None:
        """Ask the thread to stop and join it; safe to call twice.

        Args:
            timeout_s: how long to wait for the read in progress to return, seconds; None: the
                camera's ``timeout_s`` (how long a read may block) plus one second.

        Raises:
            TimeoutError: the thread is still blocked in ``camera.read()`` after ``timeout_s``
                (it is a daemon thread: it does not keep the process alive).
        """
        self._stop.set()
        with self._cond:
            if self._state != "stopped":
                self._state = "stopped"
                self._cond.notify_all()
        if not self._thread.is_alive():
            return
        if timeout_s is None:
            timeout_s = float(getattr(self.camera, "timeout_s", 5.0)) + 1.0
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            raise TimeoutError(
                f"the camera reader thread did not end within {timeout_s:g} s: camera.read() is still blocked; "
                "do not stop the camera under it (check the camera's connection)"
            )

    def __enter__(self) -> LatestFrames:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ frames

    def latest(self) -> LatestFrame:
        """The newest processed frame; never waits for the camera (only for a lock held to swap a reference).

        Raises:
            CameraReaderError: the reader's thread failed (``read`` or ``process`` raised); the
                message names the exception, which is the ``__cause__``.
            StaleFrameError: the newest frame was received more than ``max_age_s`` ago.
            RuntimeError: the reader is not started, or stopped.
        """
        with self._cond:
            item, state = self._latest, self._state
        self._raise_if_failed()
        if state != "running":
            raise RuntimeError(
                "the camera reader is not running: call start() (or use it as a context manager)"
                if state == "new"
                else "the camera reader was stopped"
            )
        if item is None:
            raise StaleFrameError("the camera reader has no frame yet (start() waits for the first one)")
        age = self._clock() - item.received
        if age > self.max_age_s:
            raise StaleFrameError(
                f"the newest camera frame (#{item.index}) was received {1000 * age:.0f} ms ago, more than "
                f"max_age_s = {1000 * self.max_age_s:.0f} ms: the camera stopped delivering frames "
                "(unplugged? USB3?) or the reader's process is too slow for max_age_s"
            )
        return item

    def wait_newer(self, index: int, timeout_s: float) -> LatestFrame:
        """Block until a frame with an index above ``index`` is published, and return the newest.

        For outside the control loop (e.g. a first frame taken after the arm settled:
        ``wait_newer(reader.latest().index, 1.0)``); ``index=-1`` takes any frame.

        Raises:
            CameraReaderError: the reader's thread failed (before or while waiting).
            TimeoutError: no such frame within ``timeout_s`` seconds.
            RuntimeError: the reader is not running.
        """
        deadline = time.monotonic() + float(timeout_s)
        with self._cond:
            while True:
                item = self._latest
                if self._error is not None:
                    break
                if self._state != "running":
                    raise RuntimeError("the camera reader is not running (not started, or stopped)")
                if item is not None and item.index > index:
                    break
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(f"no camera frame after #{index} within {timeout_s:g} s")
                self._cond.wait(remaining)
        self._raise_if_failed()
        assert item is not None
        return item

    def _raise_if_failed(self) -> None:
        error = self._error
        if error is not None:
            raise CameraReaderError(
                f"the camera reader thread failed: {type(error).__name__}: {error}; stop the arm"
            ) from error

    def _run(self) -> None:
        index = 0
        try:
            while not self._stop.is_set():
                frame = self.camera.read()
                received = self._clock()
                if self.process is None:
                    rgb, mask, processed = frame.rgb, None, received
                else:
                    out = self.process(frame)
                    if not isinstance(out, tuple) or len(out) != 2:
                        raise TypeError(f"process(frame) must return a pair (rgb, mask), got {type(out).__name__}")
                    (rgb, mask), processed = out, self._clock()
                item = LatestFrame(frame, rgb, mask, index, received, processed)
                with self._cond:
                    self._latest = item
                    self._cond.notify_all()
                index += 1
        except BaseException as e:  # kept for the caller's thread: latest() raises it
            log.error("camera reader: %s: %s (latest() raises it from now on)", type(e).__name__, e)
            with self._cond:
                self._error = e
                self._cond.notify_all()


def mask_process(
    table_depth: np.ndarray | float,
    height_threshold_m: float = 0.03,
    *,
    tool_pixel: Callable[[], tuple[float, float] | None] | None = None,
    radius_px: float | None = None,
) -> Callable[[CameraFrame], tuple[np.ndarray, np.ndarray]]:
    """A :class:`LatestFrames` ``process``: the frame's RGB and its :func:`robot_mask`.

    Args:
        table_depth, height_threshold_m: as for :func:`robot_mask`.
        tool_pixel: called once per frame on the reader's thread: the tool's ``(u, v)`` in the
            square image now (e.g. ``camera.project`` of the newest tool position the control loop
            published), or None (no pose yet: the mask is not restricted); must be thread-safe.
        radius_px: with ``tool_pixel``, the disc around the tool the mask is kept in, pixels.

    Returns:
        ``process(frame) -> (rgb, mask)``: (S, S, 3) uint8 and (S, S) bool.
    """
    if (tool_pixel is None) != (radius_px is None):
        raise ValueError("pass tool_pixel and radius_px together (or neither)")

    def process(frame: CameraFrame) -> tuple[np.ndarray, np.ndarray]:
        pixel = None if tool_pixel is None else tool_pixel()
        near = {} if pixel is None else dict(tool_pixel=pixel, radius_px=radius_px)
        return frame.rgb, robot_mask(frame.depth, table_depth, height_threshold_m, **near)

    return process
