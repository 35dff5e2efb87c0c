"""Where the agent is in a frame, for videos that do not come with the simulator's masks.

The simulator's play videos carry exact agent masks (its segmentation). Real human videos do
not, so the hand's pixels are found by one of these sources, chosen by
``perception.human_masks``:

* ``recorded`` - the masks stored with the video (simulation); an error if there are none;
* ``skin``     - skin-colour segmentation in YCrCb space (OpenCV), no model needed (it also
  takes warm browns such as wood for skin: prefer ``mediapipe`` on such backgrounds);
* ``mediapipe``- a MediaPipe hand-landmark model, given as a local ``.task`` file path
  (``perception.hand_model_path``): the convex hull of each detected hand's landmarks.

Every source returns (F, H, W) bool masks, True on the agent, grown by ``dilate_px`` pixels so
that the hand's edge is masked too. (The robot's masks in real videos come from depth, which is
the real-robot backend's business; robot play here is simulated and carries its masks.)
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"Frames must be (F, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}.")
    return frames


def _dilate(mask: np.ndarray, pixels: int) -> np.ndarray:
    if pixels <= 0:
        return mask
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * pixels + 1, 2 * pixels + 1))
    return cv2.dilate(mask.astype(np.uint8), kernel) > 0


class SkinColourMasks:
    """Skin pixels by thresholds on the Cr and Cb channels of YCrCb (a classic, lighting-tolerant rule).

    Args:
        cr_range: inclusive (low, high) of Cr (0-255); default 133-173.
        cb_range: inclusive (low, high) of Cb (0-255); default 77-127.
        dilate_px: pixels the mask is grown by.
        min_area_fraction: connected blobs smaller than this fraction of the frame are dropped (noise).
    """

    def __init__(
        self,
        cr_range: tuple[int, int] = (133, 173),
        cb_range: tuple[int, int] = (77, 127),
        dilate_px: int = 2,
        min_area_fraction: float = 0.002,
    ) -> None:
        self.cr_range = tuple(int(v) for v in cr_range)
        self.cb_range = tuple(int(v) for v in cb_range)
        self.dilate_px = int(dilate_px)
        self.min_area_fraction = float(min_area_fraction)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        frames = _check_frames(frames)
        out = np.zeros(frames.shape[:3], dtype=bool)
        min_area = self.min_area_fraction * frames.shape[1] * frames.shape[2]
        for i, frame in enumerate(frames):
            ycrcb = cv2.cvtColor(frame, cv2.COLOR_RGB2YCrCb)
            lo = np.array([0, self.cr_range[0], self.cb_range[0]], dtype=np.uint8)
            hi = np.array([255, self.cr_range[1], self.cb_range[1]], dtype=np.uint8)
            skin = cv2.inRange(ycrcb, lo, hi)
            n, labels, stats, _ = cv2.connectedComponentsWithStats(skin, connectivity=8)
            keep = np.zeros(n, dtype=bool)
            keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area
            out[i] = _dilate(keep[labels], self.dilate_px)
        return out


class MediaPipeHandMasks:
    """Hand masks from MediaPipe's hand-landmark model (a ``.task`` file on local disk).

    Args:
        model_path: path of the hand landmarker ``.task`` model.
        dilate_px: pixels the convex hull of each hand's 21 landmarks is grown by (the landmarks
            sit on the joints, inside the hand's outline).
        max_hands: hands to look for per frame.
    """

    def __init__(self, model_path: str | Path | None, dilate_px: int = 6, max_hands: int = 2) -> None:
        if not model_path:
            raise ValueError(
                "perception.human_masks=mediapipe needs perception.hand_model_path: the path of a MediaPipe "
                "hand landmarker .task file (this machine cannot download it). Or use perception.human_masks=skin."
            )
        path = Path(model_path).expanduser()
        if not path.is_file():
            raise FileNotFoundError(f"perception.hand_model_path={model_path}: no such file.")
        try:
            import mediapipe as mp
        except ImportError as e:
            raise ImportError(
                "perception.human_masks=mediapipe needs the mediapipe package: pip install mediapipe"
            ) from e
        self._mp = mp
        options = mp.tasks.vision.HandLandmarkerOptions(
            base_options=mp.tasks.BaseOptions(model_asset_path=str(path)), num_hands=int(max_hands)
        )
        self._landmarker = mp.tasks.vision.HandLandmarker.create_from_options(options)
        self.dilate_px = int(dilate_px)

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        frames = _check_frames(frames)
        h, w = frames.shape[1:3]
        out = np.zeros(frames.shape[:3], dtype=bool)
        for i, frame in enumerate(frames):
            image = self._mp.Image(image_format=self._mp.ImageFormat.SRGB, data=np.ascontiguousarray(frame))
            result = self._landmarker.detect(image)
            canvas = np.zeros((h, w), dtype=np.uint8)
            for hand in result.hand_landmarks:
                points = np.array([[lm.x * w, lm.y * h] for lm in hand], dtype=np.float32)
                hull = cv2.convexHull(points).astype(np.int32)
                cv2.fillConvexPoly(canvas, hull, 1)
            out[i] = _dilate(canvas > 0, self.dilate_px)
        return out


def human_mask_source(kind: str, hand_model_path: str | None = None):
    """The mask source ``perception.human_masks`` names, or None for ``recorded`` (use the video's own)."""
    if kind == "recorded":
        return None
    if kind == "skin":
        return SkinColourMasks()
    if kind == "mediapipe":
        return MediaPipeHandMasks(hand_model_path)
    raise ValueError(f"perception.human_masks must be 'recorded', 'skin' or 'mediapipe', got {kind!r}.")
