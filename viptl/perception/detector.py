"""A trained keypoint model ready for use: frames in, normalised keypoint coordinates out.

Saved as one ``.pt`` file holding the weights (as CPU tensors, whatever device trained them) and
the architecture's settings, so a model loads without the config that trained it, on any machine.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from viptl.perception.device import resolve_device
from viptl.perception.images import resize_frames
from viptl.perception.transporter import Transporter

FORMAT_VERSION = 1


class KeypointDetector:
    """Keypoints of video frames from a trained :class:`Transporter`.

    Args:
        model: the trained network (put in eval mode and moved to ``device`` here).
        image_size: side in pixels the model was trained at; frames are resized to it.
        device: where inference runs: a torch device, or a name as ``perception.device``
            takes ("auto", "cpu", "cuda", "cuda:N"; see :func:`~viptl.perception.device.resolve_device`).
            The keypoints returned are numpy arrays on the CPU whatever the device.
    """

    def __init__(self, model: Transporter, image_size: int, device: str | torch.device = "cpu") -> None:
        self.device = device if isinstance(device, torch.device) else resolve_device(device)
        self.model = model.to(self.device).eval()
        self.image_size = int(image_size)

    @property
    def n_keypoints(self) -> int:
        return self.model.n_keypoints

    def _prepare(self, frames: np.ndarray) -> torch.Tensor:
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ValueError(f"Frames must be (F, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}.")
        frames = resize_frames(frames, self.image_size)
        # To the device as uint8 (a quarter of the bytes of floats), converted there.
        return torch.from_numpy(np.ascontiguousarray(frames)).to(self.device).permute(0, 3, 1, 2).float() / 255.0

    @torch.inference_mode()
    def __call__(self, frames: np.ndarray, *, batch_size: int = 256) -> np.ndarray:
        """(F, K, 2) keypoints as (x, y) fractions of the image width and height in [0, 1].

        Args:
            frames: (F, H, W, 3) uint8 RGB frames of any square-ish size (resized).
            batch_size: frames per forward pass.
        """
        if len(frames) == 0:
            return np.zeros((0, self.n_keypoints, 2))
        out = []
        for i in range(0, len(frames), batch_size):
            images = self._prepare(frames[i : i + batch_size])
            out.append(Transporter.normalised(self.model.keypoints(images)).cpu().numpy())
        return np.concatenate(out).astype(np.float64)

    def save(self, path: str | Path) -> None:
        """Write weights (as CPU tensors) and settings to ``path`` (a torch file)."""
        state = self.model.state_dict()  # a new dict (its _metadata kept): replacing its values leaves the model alone
        for name, value in list(state.items()):
            state[name] = value.detach().cpu()
        payload = {
            "format": FORMAT_VERSION,
            "n_keypoints": self.model.n_keypoints,
            "sigma": self.model.sigma,
            "image_size": self.image_size,
            "state_dict": state,
        }
        with open(path, "wb") as f:
            torch.save(payload, f)

    @classmethod
    def load(cls, path: str | Path, device: str | torch.device = "cpu") -> "KeypointDetector":
        """Read a detector written by :meth:`save` (on any device), to run on ``device``."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"No keypoint model at {path}.")
        try:
            payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # a truncated or foreign file
            raise ValueError(f"{path} is not a viptl keypoint model ({e}).") from e
        if not isinstance(payload, dict) or payload.get("format") != FORMAT_VERSION:
            raise ValueError(f"{path} is not a viptl keypoint model of format {FORMAT_VERSION}.")
        model = Transporter(int(payload["n_keypoints"]), float(payload["sigma"]))
        model.load_state_dict(payload["state_dict"])
        return cls(model, int(payload["image_size"]), device=device)
