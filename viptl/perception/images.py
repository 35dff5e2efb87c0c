"""Resizing frames and agent masks to the keypoint model's square input size."""

from __future__ import annotations

import cv2
import numpy as np


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """(F, H, W, 3) uint8 frames -> (F, size, size, 3) uint8 (area interpolation; no-op at the same size)."""
    if frames.shape[1:3] == (size, size):
        return frames
    return np.stack([cv2.resize(f, (size, size), interpolation=cv2.INTER_AREA) for f in frames])


def resize_masks(masks: np.ndarray, size: int) -> np.ndarray:
    """(F, H, W) bool masks -> (F, size, size) bool; a pixel is masked if any agent pixel falls in it."""
    if masks.shape[1:3] == (size, size):
        return masks
    resized = [cv2.resize(m.astype(np.float32), (size, size), interpolation=cv2.INTER_AREA) for m in masks]
    return np.stack(resized) > 0.0
