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

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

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
        stamp: seconds: the colour frame's timestamp / 1000, in the camera's clock domain
            (the recording's time in a replay). Use it to order and space frames.
        host_stamp: seconds of :func:`time.monotonic` when :meth:`RealSenseCamera.read` received
            the frame: the clock of :class:`~viptl.backends.kinova.arm.ToolPose` stamps, for
            pairing a frame with an arm pose.
    """

    rgb: np.ndarray
    depth: np.ndarray
    stamp: float
    host_stamp: float = 0.0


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
