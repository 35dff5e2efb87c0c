"""Blanking the agent out of the keypoint model's input, so that both embodiments look alike to it.

Masking the agents out of the reconstruction loss (the method) keeps keypoints from being paid for
tracking the hand or the gripper, but the network still *sees* them: a hand and a gripper at the
same place look different, and keypoints near the agent (on the rope's end it holds, on the spoon)
move with what they see. Blanking paints the agent's pixels over before the network sees a frame,
in training and at inference alike (``perception.blank_agents``):

* ``"background"`` - with the scene without agents: the per-pixel median of the play frames over
  the frames where that pixel is not the agent's (the model stores this image); the agent
  vanishes, and what it hid is table;
* ``"gray"`` - with mid-gray (0.5): the agent becomes a plain silhouette.

Shapes: images (B, 3, S, S) float in [0, 1]; masks (B, S, S) bool, True on the agent; the fill
(3, S, S) float in [0, 1].
"""

from __future__ import annotations

import warnings

import numpy as np
import torch

BLANK_MODES = ("none", "background", "gray")


def check_mode(mode: str) -> str:
    """``mode`` if it is one of :data:`BLANK_MODES`, else a ValueError that says what is accepted."""
    if mode not in BLANK_MODES:
        raise ValueError(f"perception.blank_agents must be one of {list(BLANK_MODES)}, got {mode!r}.")
    return mode


def background_image(frames: np.ndarray, masks: np.ndarray, max_frames: int = 2000, seed: int = 0) -> np.ndarray:
    """(S, S, 3) uint8: the scene without its agents, from play frames (F, S, S, 3) uint8 and masks (F, S, S).

    Each pixel is the median of its colour over the frames (at most ``max_frames``, drawn evenly
    with ``seed``) in which it is not the agent's; a pixel that is the agent's in every one of them
    takes the median colour of all unmasked pixels.
    """
    frames, masks = np.asarray(frames), np.asarray(masks, dtype=bool)
    if frames.ndim != 4 or frames.shape[-1] != 3 or masks.shape != frames.shape[:3]:
        raise ValueError(f"Need frames (F, S, S, 3) and masks (F, S, S), got {frames.shape} and {masks.shape}.")
    if len(frames) == 0:
        raise ValueError("No play frames to estimate the background from.")
    if len(frames) > max_frames:
        pick = np.sort(np.random.default_rng(seed).choice(len(frames), size=max_frames, replace=False))
        frames, masks = frames[pick], masks[pick]
    if np.all(masks):
        raise ValueError("Every pixel of every play frame is the agent's: there is no background to blank with.")
    values = np.where(masks[..., None], np.nan, frames.astype(np.float32))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN pixels, filled below
        median = np.nanmedian(values, axis=0)
    never_seen = np.isnan(median[..., 0])
    if never_seen.any():
        median[never_seen] = np.median(frames[~masks].astype(np.float32), axis=0)
    return np.clip(np.rint(median), 0, 255).astype(np.uint8)


def fill_image(mode: str, background: np.ndarray | None, size: int) -> torch.Tensor | None:
    """The (3, size, size) float fill of ``mode`` (None for "none"); "background" needs the (S, S, 3) uint8 image."""
    check_mode(mode)
    if mode == "none":
        return None
    if mode == "gray":
        return torch.full((3, size, size), 0.5)
    if background is None or background.shape != (size, size, 3):
        raise ValueError(f"blank_agents='background' needs a ({size}, {size}, 3) background image, got "
                         f"{None if background is None else background.shape}.")
    return torch.from_numpy(np.ascontiguousarray(background)).permute(2, 0, 1).float() / 255.0


def blank(images: torch.Tensor, masks: torch.Tensor, fill: torch.Tensor) -> torch.Tensor:
    """``images`` (B, 3, S, S) with the pixels where ``masks`` (B, S, S) is True replaced by ``fill`` (3, S, S)."""
    if masks.shape != (images.shape[0], *images.shape[2:]):
        raise ValueError(f"Masks {tuple(masks.shape)} do not match images {tuple(images.shape)}.")
    return torch.where(masks[:, None], fill.to(images.device, images.dtype)[None], images)
