"""The RealSense camera path (viptl.backends.kinova.camera), without a camera.

A librealsense ``rs.software_device`` plays a D435: a depth sensor (z16, 640 x 480, fx = 385) and
a colour sensor (640 x 480, fx = 615) 15 mm to its right, with real-looking intrinsics and a
depth-units option. It looks straight down at a flat table 0.8 m away with a box (the "arm") whose
top is 0.6 m away, and its colour image has four coloured quadrants.

pyrealsense2 2.59 cannot put a software device behind an ``rs.pipeline`` (``add_to(ctx)`` leaves
``query_devices()`` empty, so ``pipeline.start`` says "No device connected"), so the pipeline tests
record the software device with ``rs.recorder`` and replay the file through
``RealSenseCamera(bag_path=...)``: the same ``pipeline.start`` / depth scale / intrinsics /
``try_wait_for_frames`` / ``rs.align`` / conversion code as a live camera, only the config's device
differs. (The recording is made at 30 fps of wall-clock time: a replay plays at the pace frames
reached the recorder.) The syncer test feeds the software sensors straight into ``rs.syncer`` and
the conversion function (another resolution and rgb8).

The reader thread (``LatestFrames``) is tested with a fake camera whose ``read()`` sleeps, fails or
hangs, so those tests need no pyrealsense2.
"""

from __future__ import annotations

import functools
import sys
import threading
import time

import numpy as np
import pytest

from viptl.backends.kinova import camera as cam
from viptl.backends.kinova.camera import (
    CameraFrame,
    calibrate_table,
    project_point,
    robot_mask,
    square_depth,
    square_rgb,
    to_square_pixel,
)

W, H = 640, 480
DEPTH_K = dict(fx=385.0, fy=385.0, cx=320.5, cy=239.5)
COLOR_K = dict(fx=615.0, fy=615.0, cx=321.0, cy=240.5)
BASELINE = 0.015  # depth -> colour translation along x, metres
TABLE_Z, BOX_TOP_Z = 0.8, 0.6  # depth (z) of the table and of the box top, metres
BOX_X, BOX_Y = (-0.05, 0.05), (-0.04, 0.04)  # box top extent in the depth camera frame, metres

# The robot's base frame: table surface at z = 0, the camera 0.8 m above looking down
# (depth camera: x_d = x_b, y_d = -y_b, z_d = 0.8 - z_b; colour: x_c = x_d + 0.015).
BASE_TO_COLOR = np.array(
    [[1.0, 0.0, 0.0, BASELINE], [0.0, -1.0, 0.0, 0.0], [0.0, 0.0, -1.0, TABLE_Z], [0.0, 0.0, 0.0, 1.0]]
)
BOX_HEIGHT = TABLE_Z - BOX_TOP_Z
N_RECORDED = 30  # framesets per recording: 1 s, replayed in real time


@pytest.fixture
def rs():
    try:
        import pyrealsense2
    except ImportError as e:  # not installed, or its libusb-1.0.so.0 is missing
        pytest.skip(f"pyrealsense2 not importable ({e}): pip install pyrealsense2; apt-get install libusb-1.0-0")
    return pyrealsense2


# --------------------------------------------------------------------------- the synthetic D435


def scene_depth(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Depth (metres) seen by the depth camera: the table, with the box top where a ray hits it."""
    u = np.arange(width)[None, :]
    v = np.arange(height)[:, None]
    x, y = BOX_TOP_Z * (u - cx) / fx, BOX_TOP_Z * (v - cy) / fy
    on_box = (x >= BOX_X[0]) & (x <= BOX_X[1]) & (y >= BOX_Y[0]) & (y <= BOX_Y[1])
    return np.where(on_box, BOX_TOP_Z, TABLE_Z)


QUADRANTS_BGR = {"tl": (0, 0, 255), "tr": (0, 255, 0), "bl": (255, 0, 0), "br": (255, 255, 255)}
QUADRANTS_RGB = {"tl": (255, 0, 0), "tr": (0, 255, 0), "bl": (0, 0, 255), "br": (255, 255, 255)}


def quadrant_image(width: int, height: int, order: str = "bgr") -> np.ndarray:
    """Top-left pure red, top-right green, bottom-left blue, bottom-right white, in ``order``."""
    colours = QUADRANTS_BGR if order == "bgr" else QUADRANTS_RGB
    img = np.empty((height, width, 3), np.uint8)
    h2, w2 = height // 2, width // 2
    img[:h2, :w2], img[:h2, w2:] = colours["tl"], colours["tr"]
    img[h2:, :w2], img[h2:, w2:] = colours["bl"], colours["br"]
    return img


class SyntheticD435:
    """A software device with a z16 depth sensor and a colour sensor, registered extrinsics."""

    def __init__(self, rs, depth_units: float = 0.001, color_size=(W, H), color_k=COLOR_K, color_fmt="bgr8"):
        self.rs, self.depth_units = rs, depth_units
        self.device = rs.software_device()
        self.depth_sensor = self.device.add_sensor("Stereo Module")
        self.color_sensor = self.device.add_sensor("RGB Camera")
        self.depth_sensor.add_read_only_option(rs.option.depth_units, depth_units)
        cw, ch = color_size
        self.color_size, self.color_fmt = color_size, color_fmt
        self.depth_profile = self._add(self.depth_sensor, rs.stream.depth, rs.format.z16, 2, W, H, DEPTH_K, uid=0)
        fmt = rs.format.bgr8 if color_fmt == "bgr8" else rs.format.rgb8
        self.color_profile = self._add(self.color_sensor, rs.stream.color, fmt, 3, cw, ch, color_k, uid=1)
        ext = rs.extrinsics()
        ext.rotation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        ext.translation = [BASELINE, 0.0, 0.0]
        self.depth_profile.register_extrinsics_to(self.color_profile, ext)
        self.device.create_matcher(rs.matchers.dlr_c)
        self.depth_raw = np.round(scene_depth(W, H, **DEPTH_K) / depth_units).astype(np.uint16)
        self.color = quadrant_image(cw, ch, "bgr" if color_fmt == "bgr8" else "rgb")

    def _add(self, sensor, stream, fmt, bpp, width, height, k, uid):
        rs = self.rs
        intr = rs.intrinsics()
        intr.width, intr.height = width, height
        intr.fx, intr.fy, intr.ppx, intr.ppy = k["fx"], k["fy"], k["cx"], k["cy"]
        intr.model, intr.coeffs = rs.distortion.brown_conrady, [0.0] * 5
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.fmt = stream, 0, uid, fmt
        vs.width, vs.height, vs.fps, vs.bpp, vs.intrinsics = width, height, 30, bpp, intr
        return sensor.add_video_stream(vs).as_video_stream_profile()

    def start(self, sink) -> None:
        self.depth_sensor.open(self.depth_profile)
        self.color_sensor.open(self.color_profile)
        self.depth_sensor.start(sink)
        self.color_sensor.start(sink)

    def stop(self) -> None:
        for s in (self.depth_sensor, self.color_sensor):
            s.stop()
            s.close()

    def push(self, n: int, timestamp_ms: float, domain: str = "hardware_clock") -> None:
        rs = self.rs
        for sensor, profile, pixels, bpp in (
            (self.depth_sensor, self.depth_profile, self.depth_raw, 2),
            (self.color_sensor, self.color_profile, self.color, 3),
        ):
            f = rs.software_video_frame()
            f.pixels, f.bpp, f.stride = pixels, bpp, pixels.shape[1] * bpp
            f.timestamp, f.domain, f.frame_number = timestamp_ms, getattr(rs.timestamp_domain, domain), n
            f.profile = profile
            if sensor is self.depth_sensor:
                f.depth_units = self.depth_units
            sensor.on_video_frame(f)

    def record(self, path: str, n_frames: int = N_RECORDED, t0_ms: float = 1000.0) -> None:
        """Record ``n_frames`` framesets to ``path`` (.db3) with ``rs.recorder``, at 30 fps.

        Paced in wall-clock time: the recorder stamps each frame with its arrival time and a
        replay plays at that pace (not at the frames' timestamps).
        """
        rs = self.rs
        recorder = rs.recorder(path, self.device)
        sync = rs.syncer()
        self.start(sync)
        start = time.monotonic()
        for n in range(n_frames):
            time.sleep(max(0.0, start + n / 30 - time.monotonic()))
            self.push(n, t0_ms + n * 1000.0 / 30)
            sync.wait_for_frames(2000)
        self.stop()
        recorder.pause()
        del recorder


def expected_box_rect(image_size: int) -> tuple[float, float, float, float]:
    """The box top's (u0, u1, v0, v1) in the square colour image, from its corners in the base frame."""
    us, vs = [], []
    for xb in BOX_X:
        for yb in (-BOX_Y[0], -BOX_Y[1]):  # y_b = -y_d
            u, v = project_point(
                np.array([xb, yb, BOX_HEIGHT]), BASE_TO_COLOR, **COLOR_K, width=W, height=H, image_size=image_size
            )
            us.append(u)
            vs.append(v)
    return min(us), max(us), min(vs), max(vs)


def rect_mask(rect, shape, grow: float = 0.0) -> np.ndarray:
    u0, u1, v0, v1 = rect
    rows, cols = np.mgrid[: shape[0], : shape[1]]
    return (cols >= u0 - grow) & (cols <= u1 + grow) & (rows >= v0 - grow) & (rows <= v1 + grow)


@pytest.fixture(scope="module")
def _recordings():
    return {}  # depth units -> recording path, made once per module (each takes 1 s)


@pytest.fixture
def recording(rs, _recordings, tmp_path_factory, request):
    units = getattr(request, "param", 0.001)
    if units not in _recordings:
        path = str(tmp_path_factory.mktemp("realsense") / "synthetic_d435.db3")
        SyntheticD435(rs, depth_units=units).record(path)
        _recordings[units] = path
    return _recordings[units], units


# --------------------------------------------------------------------------- the pipeline path


@pytest.mark.parametrize("recording", [0.001, 0.0005], indirect=True, ids=["units_1mm", "units_0.5mm"])
def test_read_replays_aligned_rgb_and_metric_depth(rs, recording):
    path, units = recording
    made = []

    def factory():
        made.append(rs.pipeline())
        return made[-1]

    S = 96
    with cam.RealSenseCamera(image_size=S, bag_path=path, _pipeline_factory=factory, timeout_s=3.0) as camera:
        assert len(made) == 1  # the hook built the pipeline
        assert camera.depth_scale == pytest.approx(units, rel=1e-5)  # read from the depth sensor
        k = camera.intrinsics
        assert (k.width, k.height) == (W, H)
        assert (k.fx, k.fy, k.cx, k.cy) == pytest.approx((COLOR_K["fx"], COLOR_K["fy"], COLOR_K["cx"], COLOR_K["cy"]))
        frames = [camera.read() for _ in range(3)]
    assert not camera.started

    f = frames[0]
    assert isinstance(f, CameraFrame)
    assert f.rgb.shape == (S, S, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (S, S) and f.depth.dtype == np.float32
    # RGB order: the top-left patch was injected as BGR (0, 0, 255), i.e. pure red.
    for name, (r, c) in {"tl": (20, 20), "tr": (20, 76), "bl": (76, 20), "br": (76, 76)}.items():
        assert tuple(f.rgb[r, c]) == QUADRANTS_RGB[name], name
    # Timestamps: the recorded ones, in seconds, one new colour frame per read.
    # (Replay is real-time, like a live camera, so a slow read may skip frames.)
    stamps = np.array([fr.stamp for fr in frames])
    recorded = 1.0 + np.arange(N_RECORDED) / 30
    assert np.abs(stamps[:, None] - recorded[None, :]).min(axis=1).max() < 1e-6
    assert np.all(np.diff(stamps) > 0.03)
    assert {fr.stamp_domain for fr in frames} == {"hardware_clock"}  # as recorded

    # Depth in metres, aligned to colour: the box sits where the colour camera sees it.
    rect = expected_box_rect(S)
    inside = rect_mask(rect, (S, S), grow=-1.0)
    outside = ~rect_mask(rect, (S, S), grow=1.0)
    assert inside.sum() > 150
    np.testing.assert_allclose(f.depth[inside], BOX_TOP_Z, atol=units)
    table = f.depth[outside]
    assert np.mean(table > 0) > 0.95  # a few holes where the colour camera sees behind the box
    np.testing.assert_allclose(table[table > 0], TABLE_Z, atol=units)

    # The box's extent in the aligned depth is the colour camera's view of it (about 20 x 16 px);
    # unaligned (the depth camera's fx = 385 and no 15 mm baseline) it would be about 13 x 10 px.
    def extent(box):
        rows, cols = np.nonzero(box)
        return cols.min(), cols.max(), rows.min(), rows.max()

    assert extent((f.depth > 0) & (f.depth < 0.7)) == pytest.approx(rect, abs=1.0)
    raw = square_depth(scene_depth(W, H, **DEPTH_K).astype(np.float32), S)
    raw_u0, raw_u1, raw_v0, raw_v1 = extent(raw < 0.7)
    assert (rect[1] - rect[0]) - (raw_u1 - raw_u0) > 5 and (rect[3] - rect[2]) - (raw_v1 - raw_v0) > 4

    # The robot mask: the box, not the table.
    tight = robot_mask(f.depth, TABLE_Z, 0.03, dilate_px=0)
    box = rect_mask(rect, (S, S))
    assert (tight & box).sum() / (tight | box).sum() > 0.9
    assert not tight[outside].any()
    grown = robot_mask(f.depth, TABLE_Z, 0.03)  # dilated by 4 px
    assert grown[box].all()
    assert not grown[~rect_mask(rect, (S, S), grow=5.5)].any()
    # Restricted to a disc around the tool (the box top's centre), projected from the base frame.
    tool = camera.project(np.array([0.0, 0.0, BOX_HEIGHT]), BASE_TO_COLOR)
    assert tight[round(tool[1]), round(tool[0])]
    disc = robot_mask(f.depth, TABLE_Z, 0.03, tool_pixel=tool, radius_px=4.0, dilate_px=0)
    rows, cols = np.mgrid[:S, :S]
    assert disc.sum() > 30
    assert not disc[(cols - tool[0]) ** 2 + (rows - tool[1]) ** 2 > 16.0].any()


def test_the_replayed_camera_read_in_a_child_process(rs, recording):
    """RealSenseCamera behind SubprocessCamera and LatestFrames: the same frames, intrinsics and mask."""
    from viptl.backends.kinova.camera_process import SubprocessCamera

    path, units = recording
    S = 96
    factory = functools.partial(cam.RealSenseCamera, image_size=S, bag_path=path, timeout_s=3.0)
    with SubprocessCamera(factory) as camera:
        assert camera.depth_scale == pytest.approx(units, rel=1e-5) and camera.image_size == S
        k = camera.intrinsics
        assert (k.fx, k.cx, k.width, k.height) == pytest.approx((COLOR_K["fx"], COLOR_K["cx"], W, H))
        tool = camera.project(np.array([0.0, 0.0, BOX_HEIGHT]), BASE_TO_COLOR)
        process = cam.mask_process(TABLE_Z, 0.03, tool_pixel=lambda: tool, radius_px=40.0)
        with cam.LatestFrames(camera, process, max_age_s=1.0) as reader:
            first = reader.latest()
            later = reader.wait_newer(first.index + 1, 2.0)
    recorded = 1.0 + np.arange(N_RECORDED) / 30
    for item in (first, later):
        assert np.abs(item.stamp - recorded).min() < 1e-6 and item.frame.stamp_domain == "hardware_clock"
        assert tuple(item.rgb[20, 20]) == QUADRANTS_RGB["tl"]
        box = rect_mask(expected_box_rect(S), (S, S))
        assert item.mask[box].all() and not item.mask[~rect_mask(expected_box_rect(S), (S, S), grow=5.5)].any()
    assert later.stamp > first.stamp


def test_reading_past_the_end_of_a_recording_raises(rs, recording):
    path, _ = recording
    with cam.RealSenseCamera(bag_path=path, timeout_s=0.5) as camera:
        with pytest.raises(RuntimeError, match="within"):
            for _ in range(50):
                camera.read()


def test_calibrate_table_from_the_replayed_camera(rs, recording):
    path, _ = recording
    with cam.RealSenseCamera(image_size=64, bag_path=path, timeout_s=3.0) as camera:
        table = calibrate_table(camera, n_frames=3)
    assert table.shape == (64, 64) and table.dtype == np.float32
    assert np.median(table) == pytest.approx(TABLE_Z, abs=1e-3)


def test_a_bad_recording_path_says_so(rs, tmp_path):
    with pytest.raises(RuntimeError, match="Cannot replay RealSense recording"):
        cam.RealSenseCamera(bag_path=str(tmp_path / "missing.db3")).start()


def test_no_camera_connected_names_what_to_check(rs):
    if len(rs.context().query_devices()) > 0:
        pytest.skip("a RealSense camera is connected")
    camera = cam.RealSenseCamera(serial="123456789012")
    with pytest.raises(RuntimeError) as err:
        camera.start()
    msg = str(err.value)
    for hint in ("USB3", "rs-enumerate-devices", "123456789012"):
        assert hint in msg
    assert not camera.started
    with pytest.raises(RuntimeError, match="not started"):
        camera.read()


# --------------------------------------------------------------------------- the syncer path


def test_syncer_frames_through_align_and_conversion(rs):
    """Software sensors -> rs.syncer -> frameset_to_camera_frame, colour 1280 x 720 rgb8."""
    k720 = dict(fx=920.0, fy=920.0, cx=640.0, cy=360.0)
    dev = SyntheticD435(rs, depth_units=0.0001, color_size=(1280, 720), color_k=k720, color_fmt="rgb8")
    sync = rs.syncer()
    dev.start(sync)
    try:
        align = rs.align(rs.stream.color)
        frame = None
        for n in range(10):
            dev.push(n, 5000.0 + n * 33.3, domain="global_time")
            frames = sync.wait_for_frames(2000)
            # the aligned depth has the colour stream's resolution, before crop and resize
            aligned = align.process(frames)
            if aligned.get_depth_frame() and aligned.get_color_frame():
                assert np.asanyarray(aligned.get_depth_frame().get_data()).shape == (720, 1280)
            frame = cam.frameset_to_camera_frame(frames, align, 0.0001, 72) or frame
            if frame is not None:
                break
    finally:
        dev.stop()
    assert frame is not None
    assert frame.rgb.shape == (72, 72, 3) and frame.depth.shape == (72, 72)
    assert tuple(frame.rgb[10, 10]) == QUADRANTS_RGB["tl"]  # rgb8 passes through unswapped
    assert tuple(frame.rgb[60, 60]) == QUADRANTS_RGB["br"]
    u, v = project_point(np.array([0.0, 0.0, BOX_HEIGHT]), BASE_TO_COLOR, **k720, width=1280, height=720, image_size=72)
    assert frame.depth[round(v), round(u)] == pytest.approx(BOX_TOP_Z, abs=1e-4)
    assert frame.depth[5, 5] == pytest.approx(TABLE_Z, abs=1e-4)
    assert frame.stamp == pytest.approx(frames.get_color_frame().get_timestamp() / 1000.0)
    assert frame.stamp_domain == "global_time"  # the device timestamp's clock, as the frame says


# --------------------------------------------------------------------------- projection, crop, resize


def test_project_point_hand_computed():
    # base (0.1, 0.05, 0.2) -> camera (0.1, -0.05, 0.8): u = 600 * 0.125 + 320 = 395, v = 240 - 600 * 0.0625 = 202.5;
    # crop 640 x 480 -> 480 x 480 at left 80: (315, 202.5); resize x 0.2 centre-aligned:
    # ((315.5) * 0.2 - 0.5, (203) * 0.2 - 0.5)
    T = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.0], [0, 0, 0, 1.0]])
    u, v = project_point(
        np.array([0.1, 0.05, 0.2]), T, 600.0, 600.0, 320.0, 240.0, width=640, height=480, image_size=96
    )
    assert (u, v) == pytest.approx((62.6, 40.1))
    with pytest.raises(ValueError, match="behind"):
        project_point(np.array([0.0, 0.0, 1.5]), T, 600.0, 600.0, 320.0, 240.0, width=640, height=480, image_size=96)


@pytest.mark.parametrize("size", [(640, 480), (480, 640), (1280, 720)])
def test_projection_matches_the_crop_and_resize_of_read(size):
    """A bright blob at a full-resolution pixel lands, after square_rgb, where to_square_pixel says."""
    width, height = size
    S = 96
    rng = np.random.default_rng(0)
    for _ in range(5):
        left, top, side = cam.square_crop_box(width, height)
        uc = int(rng.integers(left + 30, left + side - 30))
        vc = int(rng.integers(top + 30, top + side - 30))
        img = np.zeros((height, width, 3), np.uint8)
        img[vc - 15 : vc + 16, uc - 15 : uc + 16] = 255  # a blob some output pixels wide
        out = square_rgb(img, S)[..., 0].astype(np.float64)
        rows, cols = np.mgrid[:S, :S]
        centroid = ((out * cols).sum() / out.sum(), (out * rows).sum() / out.sum())
        assert centroid == pytest.approx(to_square_pixel(uc, vc, width, height, S), abs=0.05)
        # depth resampling picks the pixel under each output centre: the blob's middle stays put
        d = np.zeros((height, width), np.float32)
        d[vc - 4 : vc + 5, uc - 4 : uc + 5] = 0.5
        u, v = to_square_pixel(uc, vc, width, height, S)
        assert square_depth(d, S)[round(v), round(u)] == 0.5


# --------------------------------------------------------------------------- the mask and the table


def test_robot_mask_against_a_per_pixel_table_on_a_sloped_table():
    h, w = 60, 80
    table = np.tile(np.linspace(0.7, 0.9, w, dtype=np.float32), (h, 1))  # an oblique view: depth ramps
    depth = table.copy()
    depth[20:40, 60:78] -= 0.05  # the arm, 5 cm above the table where the table is far
    depth[0:3, 0:3] = 0.0  # no reading
    depth[10, 10] -= 0.10  # a one-pixel speckle: removed by the opening
    table_with_hole = table.copy()
    table_with_hole[25, 65] = 0.0  # calibration had no reading here: never marked
    mask = robot_mask(depth, table_with_hole, 0.03, dilate_px=0)
    assert mask.shape == (h, w) and mask.dtype == bool
    expected = np.zeros((h, w), bool)
    expected[20:40, 60:78] = True
    expected[25, 65] = False
    assert (mask == expected).mean() > 0.995 and not mask[10, 10] and not mask[:20].any()
    # a scalar table depth gets this wrong: the arm (0.80-0.85 m) is beyond a 0.8 m plane, and the
    # near part of the table (< 0.77 m) is not
    flat = robot_mask(depth, 0.8, 0.03, dilate_px=0)
    assert not flat[20:40, 60:78].any() and flat[5:, 2:20].all()
    with pytest.raises(ValueError):
        robot_mask(depth, table[:10], 0.03)
    with pytest.raises(ValueError, match="together"):
        robot_mask(depth, table, tool_pixel=(1.0, 2.0))


def test_calibrate_table_averages_valid_readings():
    class FakeCamera:
        def __init__(self):
            self.frames = [
                np.full((4, 4), 0.80, np.float32),
                np.full((4, 4), 0.82, np.float32),
                np.full((4, 4), 0.0, np.float32),
            ]
            self.frames[1][0, 0] = 0.0
            self.i = 0

        def read(self):
            d = self.frames[self.i % 3]
            self.i += 1
            return CameraFrame(rgb=np.zeros((4, 4, 3), np.uint8), depth=d, stamp=float(self.i))

    table = calibrate_table(FakeCamera(), n_frames=3)
    assert table.dtype == np.float32
    assert table[1, 1] == pytest.approx(0.81)  # zeros ignored
    assert table[0, 0] == pytest.approx(0.80)
    blank = FakeCamera()
    blank.frames = [np.zeros((4, 4), np.float32)] * 3
    assert not calibrate_table(blank, n_frames=2).any()  # never a reading -> 0


# --------------------------------------------------------------------------- without pyrealsense2


def test_missing_pyrealsense2_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # `import pyrealsense2` now raises ImportError
    with pytest.raises(ImportError, match="pip install pyrealsense2"):
        cam.RealSenseCamera()
    # the mask and projection need no pyrealsense2
    assert robot_mask(np.full((8, 8), 0.5, np.float32), 0.8, open_px=0, dilate_px=0).all()


def test_module_imports_without_pyrealsense2(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    import importlib.util

    spec = importlib.util.find_spec("viptl.backends.kinova.camera")
    module = importlib.util.module_from_spec(spec)  # a fresh copy of the module, imported now
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    assert callable(module.robot_mask)


# --------------------------------------------------------------------------- the reader thread (no pyrealsense2)


class SlowCamera:
    """A fake camera: read() waits ``read_s`` (like waiting for the next frameset) and returns frame n.

    Frame n has device stamp ``100 + n / 30`` s, rgb filled with ``n % 256`` and depth 0.5 m
    (above a 0.8 m table). ``fail_at``: read n raises ``error``. ``hang_at``: read n blocks until
    ``release`` is set (a hung camera).
    """

    def __init__(self, read_s=0.0, fail_at=None, error=None, hang_at=None, size=8):
        self.read_s, self.fail_at, self.error, self.hang_at, self.size = read_s, fail_at, error, hang_at, size
        self.release = threading.Event()
        self.reads = 0
        self.timeout_s = 0.5  # how long a read may block: LatestFrames.stop's default join is this + 1 s
        self.threads = set()

    def read(self) -> CameraFrame:
        n = self.reads
        self.reads += 1
        self.threads.add(threading.current_thread().name)
        if n == self.hang_at:
            self.release.wait()
        if n == self.fail_at:
            raise self.error
        time.sleep(self.read_s)
        s = self.size
        return CameraFrame(
            rgb=np.full((s, s, 3), n % 256, np.uint8),
            depth=np.full((s, s), 0.5, np.float32),
            stamp=100.0 + n / 30.0,
            stamp_domain="hardware_clock",
        )


def poll(reader, duration_s: float, period_s: float = 0.002):
    """Call latest() every ``period_s`` for ``duration_s`` on this thread: (items, call durations in s)."""
    items, durations = [], []
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        t0 = time.perf_counter()
        items.append(reader.latest())
        durations.append(time.perf_counter() - t0)
        time.sleep(period_s)
    return items, np.array(durations)


def test_latest_does_not_wait_while_a_read_takes_50_ms():
    camera = SlowCamera(read_s=0.05)
    with cam.LatestFrames(camera, max_age_s=1.0) as reader:
        items, durations = poll(reader, 0.4)
    # a call that waited for a read would take up to 50 ms; these take microseconds
    assert durations.max() < 0.01, f"latest() took {1000 * durations.max():.1f} ms"
    assert len(items) > 60  # ~ one call per 2-3 ms, while only ~ 8 frames were read
    indices = [it.index for it in items]
    assert 4 <= indices[-1] - indices[0] <= 10  # the reader kept reading at ~ 20 frames/s meanwhile
    assert len(set(indices)) < len(items) / 4  # so most calls returned the same newest frame again
    # stopped after the read in flight (one more frame may have come after the last call)
    assert not reader.running and indices[-1] + 2 <= camera.reads <= indices[-1] + 3


def test_latest_returns_frames_in_order_with_their_device_stamps():
    camera = SlowCamera(read_s=0.005)
    pose = {"u": 2.0}  # rebound by "the control loop" below, read by process on the reader's thread
    seen_threads = set()

    def process(frame):
        seen_threads.add(threading.current_thread().name)
        return frame.rgb[::-1].copy(), np.full(frame.depth.shape, pose["u"] > 3.0)

    with cam.LatestFrames(camera, process, max_age_s=1.0, name="test-reader") as reader:
        first, _ = poll(reader, 0.1)
        pose["u"] = 5.0
        time.sleep(0.05)  # a couple of frames
        second, _ = poll(reader, 0.1)
    items = first + second
    indices = np.array([it.index for it in items])
    assert np.all(np.diff(indices) >= 0) and indices[-1] - indices[0] >= 10
    for it in items:
        assert it.stamp == pytest.approx(100.0 + it.index / 30.0)  # the camera's own stamp, untouched
        assert it.frame.stamp_domain == "hardware_clock"
        assert it.rgb[0, 0, 0] == it.index % 256  # the frame of that index, processed
        assert it.processed >= it.received
    # one object per index: host receipt times increase with the index
    by_index = {it.index: it.received for it in items}
    assert np.all(np.diff([by_index[i] for i in sorted(by_index)]) > 0)
    assert not first[0].mask.any() and second[-1].mask.all()  # the mask followed the newest "pose"
    assert seen_threads == {"test-reader"} and camera.threads == {"test-reader"}


@pytest.mark.parametrize("where", ["read", "process"])
def test_a_failure_on_the_reader_is_raised_on_the_callers_thread(where):
    boom = OSError("USB device disconnected")
    if where == "read":
        camera, process = SlowCamera(read_s=0.005, fail_at=3, error=boom), None
    else:
        camera = SlowCamera(read_s=0.005)

        def process(frame):
            if frame.stamp > 100.0 + 2.5 / 30.0:
                raise boom
            return frame.rgb, np.zeros(frame.depth.shape, bool)

    reader = cam.LatestFrames(camera, process, max_age_s=5.0).start()
    try:
        assert reader.latest().index <= 2
        deadline = time.monotonic() + 2.0
        while reader.running and time.monotonic() < deadline:
            time.sleep(0.005)
        assert not reader.running  # the first exception ended the thread
        for _ in range(2):  # and every later call raises it
            with pytest.raises(cam.CameraReaderError, match="OSError: USB device disconnected") as err:
                reader.latest()
            assert err.value.__cause__ is boom
        with pytest.raises(cam.CameraReaderError):
            reader.wait_newer(100, 1.0)
        assert reader.error is boom
    finally:
        reader.stop()
    assert camera.reads == 4 if where == "read" else camera.reads >= 3


def test_a_first_read_that_fails_fails_start():
    camera = SlowCamera(fail_at=0, error=RuntimeError("no colour + depth frames within 5 s"))
    reader = cam.LatestFrames(camera)
    with pytest.raises(cam.CameraReaderError, match="RuntimeError: no colour"):
        reader.start()
    assert not reader.running
    with pytest.raises(RuntimeError, match="runs once"):
        reader.start()


def test_a_stale_frame_raises():
    # a hand-set clock: frame 0 received at t = 10 s, then the camera hangs
    now = [10.0]
    camera = SlowCamera(hang_at=1)
    reader = cam.LatestFrames(camera, max_age_s=0.2, clock=lambda: now[0]).start()
    try:
        deadline = time.monotonic() + 2.0
        while camera.reads < 2 and time.monotonic() < deadline:
            time.sleep(0.001)  # the reader is now blocked in read 1
        assert reader.latest().received == 10.0
        now[0] = 10.19
        assert reader.latest().index == 0  # 190 ms old: still fresh
        now[0] = 10.21
        with pytest.raises(cam.StaleFrameError, match="210 ms ago.*max_age_s = 200 ms"):
            reader.latest()
        assert reader.running  # stale is not failed: a new frame makes it fresh again
        camera.hang_at, now[0] = None, 10.3
        camera.release.set()
        item = reader.wait_newer(0, 1.0)
        assert item.index >= 1 and item.received == 10.3 and reader.latest() is not None
    finally:
        reader.stop()


def test_stop_joins_the_thread_and_reads_no_more():
    camera = SlowCamera(read_s=0.02)
    reader = cam.LatestFrames(camera).start()
    thread = reader._thread
    t0 = time.monotonic()
    reader.stop()
    assert time.monotonic() - t0 < 0.2  # the read in flight (20 ms) returned, then the thread ended
    assert not thread.is_alive() and not reader.running
    reads = camera.reads
    time.sleep(0.06)
    assert camera.reads == reads  # no read after stop
    reader.stop()  # twice is fine
    with pytest.raises(RuntimeError, match="stopped"):
        reader.latest()
    with pytest.raises(RuntimeError, match="not running"):
        reader.wait_newer(-1, 0.1)
    with pytest.raises(RuntimeError, match="not running"):
        cam.LatestFrames(camera).latest()


def test_stop_says_when_a_read_stays_blocked():
    camera = SlowCamera(hang_at=0)
    reader = cam.LatestFrames(camera, start_timeout_s=0.05)
    t0 = time.monotonic()
    with pytest.raises(TimeoutError, match="no camera frame"):
        reader.start()  # waits 0.05 s, then for the blocked read up to timeout_s + 1 s
    assert time.monotonic() - t0 == pytest.approx(1.55, abs=0.3)
    assert reader.running  # still blocked in read 0
    with pytest.raises(TimeoutError, match="still blocked"):
        reader.stop(timeout_s=0.05)
    camera.release.set()
    reader.stop()
    assert not reader.running


def test_reader_arguments_are_checked():
    with pytest.raises(TypeError, match="read()"):
        cam.LatestFrames(object())
    with pytest.raises(TypeError, match="process"):
        cam.LatestFrames(SlowCamera(), process=3)
    for key in ("max_age_s", "start_timeout_s"):
        with pytest.raises(ValueError, match=key):
            cam.LatestFrames(SlowCamera(), **{key: 0.0})
    reader = cam.LatestFrames(SlowCamera(), process=lambda frame: frame.rgb)  # not a pair
    with pytest.raises(cam.CameraReaderError, match="TypeError: process.*pair"):
        reader.start()
    with pytest.raises(cam.CameraReaderError, match="TypeError: process.*pair"):
        reader.latest()


def test_mask_process_keeps_the_disc_around_the_newest_tool_pixel():
    frame = SlowCamera(size=16).read()  # depth 0.5 m everywhere: all above a 0.8 m table
    pixel = [None]
    process = cam.mask_process(0.8, 0.03, tool_pixel=lambda: pixel[0], radius_px=2.0)
    rgb, mask = process(frame)
    assert rgb is frame.rgb and mask.shape == (16, 16) and mask.all()  # no pose yet: not restricted
    pixel[0] = (3.0, 5.0)  # (u, v) = (column, row)
    _, mask = process(frame)
    expected = {(r, c) for r in range(16) for c in range(16) if (c - 3) ** 2 + (r - 5) ** 2 <= 4}
    assert len(expected) == 13 and set(zip(*np.nonzero(mask))) == expected
    with pytest.raises(ValueError, match="together"):
        cam.mask_process(0.8, tool_pixel=lambda: None)
