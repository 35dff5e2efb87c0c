"""What the camera's reader thread costs the Kinova control loop: its wake-up lateness with and without it.

    python -m benchmarks.camera_reader                       # 640x480 and 424x240, 6 s each, thread and child
    python -m benchmarks.camera_reader --seconds 3 --sizes 640x480

Figures: ``benchmarks/results/camera_reader.md``.

A librealsense ``rs.software_device`` plays a D435 (depth and colour at the same resolution, a
flat table with a box, 15 mm baseline) at 29.6 fps: the camera's ``read()`` sleeps until the next
frame is due (as a real one waits on USB), pushes the frameset through ``rs.syncer`` and converts
it with :func:`~viptl.backends.kinova.camera.frameset_to_camera_frame` (``rs.align`` to colour,
crop, resize to 96 px). A :class:`~viptl.backends.kinova.camera.LatestFrames` reads it with the
robot mask (:func:`~viptl.backends.kinova.camera.mask_process`) as its process, while this
thread runs a 40 Hz loop that sleeps to each period's deadline and calls ``latest()``. Printed per
setting: how late the loop woke after each deadline (what the backend's ``max_lateness_s``, half a
period, compares against), how long ``latest()`` took, the age of the frame it got, and the
reader's align and mask times; the first row is the same loop with no reader. Each size runs
twice: the camera read on the reader's thread, and read in a child process
(:class:`~viptl.backends.kinova.camera_process.SubprocessCamera`, whose frames the reader's thread
receives; ``--no-subprocess`` skips it), then, as a control, with no reader but a process that
shares nothing with this one and keeps the CPU as busy as the child's align does: what is left
of the child's delay beyond that control is this process's, the rest is the machine's cores.
Needs pyrealsense2.
"""

from __future__ import annotations

import argparse
import functools
import multiprocessing
import time

import numpy as np

from viptl.backends.kinova.camera import (
    CameraFrame,
    LatestFrames,
    frameset_to_camera_frame,
    import_pyrealsense2,
    mask_process,
)
from viptl.backends.kinova.camera_process import SubprocessCamera

# The camera runs a little slower than 30 fps so that its frames drift across the control periods:
# at exactly 30 fps against 40 Hz the pattern repeats every 100 ms, and whether a deadline ever
# falls inside an align would depend on the phase the run happened to start at (a real camera's
# clock drifts against the host's by parts per million, so it can sit at the worst phase for minutes).
FPS, CONTROL_HZ, IMAGE_SIZE, TABLE_M = 29.6, 40.0, 96, 0.8


class SoftwareD435:
    """A software-device D435 at ``width`` x ``height``, 30 fps, read like :class:`RealSenseCamera`."""

    def __init__(self, width: int, height: int) -> None:
        rs = self.rs = import_pyrealsense2()
        self.device = rs.software_device()
        self.depth_sensor = self.device.add_sensor("Stereo Module")
        self.color_sensor = self.device.add_sensor("RGB Camera")
        self.depth_sensor.add_read_only_option(rs.option.depth_units, 0.001)
        scale = width / 640
        self.depth_profile = self._add(self.depth_sensor, rs.stream.depth, rs.format.z16, 2, width, height, 385 * scale)
        self.color_profile = self._add(
            self.color_sensor, rs.stream.color, rs.format.bgr8, 3, width, height, 615 * scale
        )
        ext = rs.extrinsics()
        ext.rotation, ext.translation = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0], [0.015, 0.0, 0.0]
        self.depth_profile.register_extrinsics_to(self.color_profile, ext)
        self.device.create_matcher(rs.matchers.dlr_c)
        self.depth = np.full((height, width), round(TABLE_M / 0.001), np.uint16)
        self.depth[height // 3 : height // 2, width // 3 : width // 2] = 600  # a box 0.2 m above the table
        self.color = np.zeros((height, width, 3), np.uint8)
        self.sync = rs.syncer()
        self.align = rs.align(rs.stream.color)
        self.n, self.t0 = 0, time.monotonic()
        self.align_s: list[float] = []
        for sensor, profile in ((self.depth_sensor, self.depth_profile), (self.color_sensor, self.color_profile)):
            sensor.open(profile)
            sensor.start(self.sync)

    def _add(self, sensor, stream, fmt, bpp: int, width: int, height: int, f: float):
        rs = self.rs
        intr = rs.intrinsics()
        intr.width, intr.height, intr.fx, intr.fy, intr.ppx, intr.ppy = width, height, f, f, width / 2, height / 2
        intr.model, intr.coeffs = rs.distortion.brown_conrady, [0.0] * 5
        vs = rs.video_stream()
        vs.type, vs.index, vs.uid, vs.fmt = stream, 0, int(stream == rs.stream.color), fmt
        vs.width, vs.height, vs.fps, vs.bpp, vs.intrinsics = width, height, 30, bpp, intr
        return sensor.add_video_stream(vs).as_video_stream_profile()

    def read(self) -> CameraFrame:
        """Wait for the next frame time, push a frameset, align and convert it."""
        rs = self.rs
        while True:
            self.n += 1
            time.sleep(max(0.0, self.t0 + self.n / FPS - time.monotonic()))
            for sensor, profile, pixels, bpp in (
                (self.depth_sensor, self.depth_profile, self.depth, 2),
                (self.color_sensor, self.color_profile, self.color, 3),
            ):
                f = rs.software_video_frame()
                f.pixels, f.bpp, f.stride = pixels, bpp, pixels.shape[1] * bpp
                f.timestamp, f.domain, f.frame_number = (
                    1000.0 * self.n / FPS,
                    rs.timestamp_domain.hardware_clock,
                    self.n,
                )
                f.profile = profile
                if sensor is self.depth_sensor:
                    f.depth_units = 0.001
                sensor.on_video_frame(f)
            frames = self.sync.wait_for_frames(2000)
            start = time.perf_counter()
            frame = frameset_to_camera_frame(frames, self.align, 0.001, IMAGE_SIZE)
            if frame is not None:
                self.align_s.append(time.perf_counter() - start)
                return frame

    def stop(self) -> None:
        for sensor in (self.depth_sensor, self.color_sensor):
            sensor.stop()
            sensor.close()


def control_loop(reader: LatestFrames | None, seconds: float) -> dict[str, np.ndarray]:
    """A 40 Hz loop on this thread: per period, the wake-up lateness and (with a reader) latest()'s cost, s."""
    dt = 1.0 / CONTROL_HZ
    late, call, age = [], [], []
    t0 = time.monotonic()
    for k in range(1, int(seconds * CONTROL_HZ) + 1):
        deadline = t0 + k * dt
        time.sleep(max(0.0, deadline - time.monotonic()))
        woke = time.monotonic()
        late.append(woke - deadline)
        if reader is not None:
            start = time.perf_counter()
            item = reader.latest()
            call.append(time.perf_counter() - start)
            age.append(woke - item.received)
    return {"late": np.array(late), "call": np.array(call), "age": np.array(age)}


def ms(x: np.ndarray) -> str:
    """p50 / p99 / max of seconds, in ms."""
    if len(x) == 0:
        return "-"
    return " / ".join(f"{1000 * v:.2f}" for v in (np.percentile(x, 50), np.percentile(x, 99), x.max()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=6.0, help="control-loop seconds per setting")
    parser.add_argument("--sizes", nargs="+", default=["640x480", "424x240"], help="stream modes, WIDTHxHEIGHT")
    parser.add_argument(
        "--no-subprocess", dest="subprocess", action="store_false", help="skip the rows with the camera in a child"
    )
    args = parser.parse_args()
    bound = 0.5 / CONTROL_HZ
    print(f"40 Hz loop, {args.seconds:g} s per row; ms as p50 / p99 / max; lateness bound {1000 * bound:.1f} ms")
    print("| reader | loop lateness | periods late > bound | latest() | frame age | reader align+convert | mask |")
    print("|---|---|---|---|---|---|---|")
    base = control_loop(None, args.seconds)
    print(f"| none | {ms(base['late'])} | {(base['late'] > bound).sum()} of {len(base['late'])} | - | - | - | - |")
    for size in args.sizes:
        width, height = (int(v) for v in size.lower().split("x"))
        camera = SoftwareD435(width, height)
        mask_s: list[float] = []
        masker = mask_process(TABLE_M, 0.03, tool_pixel=lambda: (48.0, 48.0), radius_px=30.0)

        def process(frame: CameraFrame, masker=masker, mask_s=mask_s):
            start = time.perf_counter()
            out = masker(frame)
            mask_s.append(time.perf_counter() - start)
            return out

        try:
            with LatestFrames(camera, process, max_age_s=0.5) as reader:
                got = control_loop(reader, args.seconds)
        finally:
            camera.stop()
        row(f"{size}, thread", got, ms(np.array(camera.align_s)), mask_s)
        busy_s = float(np.median(camera.align_s))
        if args.subprocess:
            mask_s.clear()
            with SubprocessCamera(functools.partial(SoftwareD435, width, height)) as child:
                with LatestFrames(child, process, max_age_s=0.5) as reader:
                    got = control_loop(reader, args.seconds)
            row(f"{size}, subprocess", got, "(in the child)", mask_s)
            # the control: no reader, a process as busy as the child's align, sharing nothing with this one
            ctx = multiprocessing.get_context("spawn")
            stop = ctx.Event()
            busy = ctx.Process(target=spin, args=(busy_s, stop), daemon=True)
            busy.start()
            try:
                got = control_loop(None, args.seconds)
            finally:
                stop.set()
                busy.join()
            print(
                f"| none, a process busy {1000 * busy_s:.1f} ms per frame | {ms(got['late'])} "
                f"| {(got['late'] > bound).sum()} of {len(got['late'])} | - | - | - | - |"
            )


def spin(busy_s: float, stop) -> None:
    """A child process's work: busy ``busy_s`` of every frame interval, on the CPU only (the control row)."""
    while not stop.is_set():
        start = time.perf_counter()
        while time.perf_counter() - start < busy_s:
            pass
        time.sleep(max(0.0, 1.0 / FPS - busy_s))


def row(name: str, got: dict[str, np.ndarray], align: str, mask_s: list[float]) -> None:
    """Print one table row."""
    late = got["late"]
    print(
        f"| {name} | {ms(late)} | {(late > 0.5 / CONTROL_HZ).sum()} of {len(late)} | {ms(got['call'])} "
        f"| {ms(got['age'])} | {align} | {ms(np.array(mask_s))} |"
    )


if __name__ == "__main__":
    main()
