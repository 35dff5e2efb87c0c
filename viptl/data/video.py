"""Reading and writing videos with OpenCV."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import cv2
import numpy as np

from viptl.core.types import Video

log = logging.getLogger(__name__)

MIN_FRAMES = 8
"""Fewest frames a demonstration video may have."""


def _square(frame: np.ndarray, size: int) -> np.ndarray:
    """Centre-crop a frame (H, W, 3) to a square and resize it to (size, size, 3)."""
    h, w = frame.shape[:2]
    side = min(h, w)
    top, left = (h - side) // 2, (w - side) // 2
    crop = frame[top : top + side, left : left + side]
    return cv2.resize(crop, (size, size), interpolation=cv2.INTER_AREA)


def read_video(path: str | os.PathLike, image_size: int, min_frames: int = MIN_FRAMES) -> Video:
    """Read a video file as square RGB frames of ``image_size`` pixels (centre crop + resize).

    Raises:
        FileNotFoundError: the file does not exist.
        ValueError: OpenCV cannot decode it, or it has fewer than ``min_frames`` frames.
    """
    path = Path(path).expanduser()
    if path.is_dir():
        raise IsADirectoryError(f"Demo video '{path}' is a folder; pass demo.path=<a .mp4/.avi file>.")
    if not path.is_file():
        raise FileNotFoundError(f"Demo video '{path}' does not exist; pass demo.path=<an existing .mp4/.avi file>.")
    if path.stat().st_size == 0:
        raise ValueError(f"Demo video '{path}' is empty (0 bytes): the copy or the recording did not finish.")
    capture = cv2.VideoCapture(str(path))
    try:
        if not capture.isOpened():
            raise ValueError(
                f"'{path}' could not be opened as a video by OpenCV: the file is corrupt, cut short (a copy that did "
                "not finish), or in a format OpenCV cannot decode. Re-export it as H.264/MPEG-4 .mp4."
            )
        fps = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
        width, height = capture.get(cv2.CAP_PROP_FRAME_WIDTH), capture.get(cv2.CAP_PROP_FRAME_HEIGHT)
        if width and height and max(width, height) / min(width, height) > 4 / 3 + 1e-6:
            log.warning(
                "'%s' is %dx%d: frames are centre-cropped to a square, so %.0f%% of each frame (at the %s) "
                "is not seen; "
                "frame the motion in the centre",
                path,
                width,
                height,
                100 * (1 - min(width, height) / max(width, height)),
                "sides" if width > height else "top and bottom",
            )
        frames = []
        while True:
            ok, bgr = capture.read()
            if not ok:
                break
            frames.append(_square(bgr[..., ::-1], image_size))
    finally:
        capture.release()
    if len(frames) < min_frames:
        raise ValueError(
            f"'{path}' has {len(frames)} readable frames; a demonstration needs at least {min_frames} "
            "(several periods of the motion)."
        )
    if not np.isfinite(fps) or fps <= 0:
        log.warning("'%s' reports no frame rate; assuming 30 fps.", path)
        fps = 30.0
    return Video(frames=np.ascontiguousarray(np.stack(frames)), fps=fps)


def write_video(path: str | os.PathLike, video: Video) -> Path:
    """Write ``video`` as an MPEG-4 file (lossy; for looking at, not for training)."""
    path = Path(path)
    h, w = video.frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(video.fps), (w, h))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV could not open '{path}' for writing an mp4v video.")
    try:
        for frame in video.frames:
            writer.write(np.ascontiguousarray(frame[..., ::-1]))
    finally:
        writer.release()
    return path
