"""A Transporter keypoint network (Kulkarni et al. 2019), small enough to train on a CPU.

Two CNNs of the same shape see a source frame ``a`` and a target frame ``b``: the feature
encoder Phi and the keypoint net Psi, which ends in K heatmaps. Each heatmap becomes a keypoint
by a spatial softmax and an expectation over the pixel grid; each keypoint becomes a Gaussian
map. Features are *transported* keypoint by keypoint,

    f <- (1 - H_a,k) (1 - H_b,k) f + H_b,k Phi(b),      starting from f = Phi(a),

and a decoder reconstructs ``b`` from ``f``. Since only what moved between ``a`` and ``b`` must
be carried over, the keypoints settle on moving things. Masking the agents (hand, robot) out of
the reconstruction loss makes tracking them useless, so the keypoints go to the objects.

Shapes: images (B, 3, H, W) float in [0, 1]; masks (B, H, W) bool, True on the agent; keypoints
(B, K, 2) as (x, y) in [-1, 1] (x to the right, y down), or in [0, 1] from ``normalised``.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F


def _conv_stack(in_channels: int) -> nn.Sequential:
    """Filters 16, 16, 32, 32; kernels 7, 3, 3, 3; strides 1, 1, 2, 1; BatchNorm + ReLU (the paper's)."""
    layers: list[nn.Module] = []
    channels = in_channels
    for out, kernel, stride in ((16, 7, 1), (16, 3, 1), (32, 3, 2), (32, 3, 1)):
        layers += [nn.Conv2d(channels, out, kernel, stride=stride, padding=kernel // 2), nn.BatchNorm2d(out), nn.ReLU()]
        channels = out
    return nn.Sequential(*layers)


def spatial_softmax_keypoints(heatmaps: torch.Tensor) -> torch.Tensor:
    """Keypoints (B, K, 2) in [-1, 1] from heatmaps (B, K, h, w): softmax over pixels, then the mean position."""
    b, k, h, w = heatmaps.shape
    prob = F.softmax(heatmaps.reshape(b, k, h * w), dim=-1).reshape(b, k, h, w)
    xs = torch.linspace(-1.0, 1.0, w, device=heatmaps.device, dtype=heatmaps.dtype)
    ys = torch.linspace(-1.0, 1.0, h, device=heatmaps.device, dtype=heatmaps.dtype)
    x = (prob.sum(dim=2) * xs).sum(dim=-1)
    y = (prob.sum(dim=3) * ys).sum(dim=-1)
    return torch.stack([x, y], dim=-1)


def gaussian_maps(keypoints: torch.Tensor, h: int, w: int, sigma: float) -> torch.Tensor:
    """Maps (B, K, h, w) exp(-d^2 / sigma^2) around keypoints (B, K, 2) in [-1, 1] (sigma in those units)."""
    xs = torch.linspace(-1.0, 1.0, w, device=keypoints.device, dtype=keypoints.dtype)
    ys = torch.linspace(-1.0, 1.0, h, device=keypoints.device, dtype=keypoints.dtype)
    dx = (xs[None, None, None, :] - keypoints[..., 0, None, None]) ** 2
    dy = (ys[None, None, :, None] - keypoints[..., 1, None, None]) ** 2
    return torch.exp(-(dx + dy) / sigma**2)


def masked_reconstruction_loss(
    prediction: torch.Tensor,
    target: torch.Tensor,
    agent_mask: torch.Tensor | None,
) -> torch.Tensor:
    """Mean squared error over the pixels *not* on the agent, normalised by their count.

    Args:
        prediction, target: (B, 3, H, W).
        agent_mask: (B, H, W) bool, True where the agent is; None uses every pixel.
    """
    error = ((prediction - target) ** 2).sum(dim=1) / 3.0  # (B, H, W)
    keep = torch.ones_like(error) if agent_mask is None else (~agent_mask).to(error.dtype)
    total = keep.sum()
    if total == 0:
        raise ValueError("Every pixel of the batch is masked: nothing to reconstruct.")
    return (error * keep).sum() / total


class Transporter(nn.Module):
    """K keypoints from frames, trained by transporting features from frame ``a`` to frame ``b``.

    Args:
        n_keypoints: K.
        sigma: width of the keypoint Gaussians in normalised units ([-1, 1] spans the image).
    """

    def __init__(self, n_keypoints: int = 6, sigma: float = 0.1) -> None:
        super().__init__()
        if n_keypoints < 1:
            raise ValueError(f"n_keypoints must be >= 1, got {n_keypoints}.")
        if sigma <= 0:
            raise ValueError(f"sigma must be positive, got {sigma}.")
        self.n_keypoints = n_keypoints
        self.sigma = float(sigma)
        self.encoder = _conv_stack(3)
        self.keypoint_net = nn.Sequential(_conv_stack(3), nn.Conv2d(32, n_keypoints, 1))
        self.decoder = nn.Sequential(
            nn.Conv2d(32, 32, 3, padding=1),
            nn.BatchNorm2d(32),
            nn.ReLU(),
            nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
            nn.Conv2d(32, 16, 3, padding=1),
            nn.BatchNorm2d(16),
            nn.ReLU(),
            nn.Conv2d(16, 3, 7, padding=3),
        )

    @staticmethod
    def check_images(images: torch.Tensor) -> None:
        """Raise unless ``images`` are (B, 3, H, W) with H and W even."""
        if images.ndim != 4 or images.shape[1] != 3:
            raise ValueError(f"Images must be (B, 3, H, W), got {tuple(images.shape)}.")
        if images.shape[2] % 2 or images.shape[3] % 2:
            raise ValueError(f"Image height and width must be even, got {tuple(images.shape[2:])}.")

    def keypoints(self, images: torch.Tensor) -> torch.Tensor:
        """(B, K, 2) keypoints in [-1, 1] of images (B, 3, H, W) in [0, 1]."""
        self.check_images(images)
        return spatial_softmax_keypoints(self.keypoint_net(images))

    def transport(self, source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Features of ``source`` with the keypoint regions of both frames replaced by ``target``'s."""
        self.check_images(source)
        self.check_images(target)
        features = self.encoder(source), self.encoder(target)
        return self.transported(*features, self.keypoint_net(source), self.keypoint_net(target))

    def transported(
        self, feat_a: torch.Tensor, feat_b: torch.Tensor, heat_a: torch.Tensor, heat_b: torch.Tensor
    ) -> torch.Tensor:
        """The transport from the two branches' outputs: the encoder's features (B, 32, H/2, W/2) and the
        keypoint net's heatmaps (B, K, H/2, W/2) of the source ``a`` and the target ``b``."""
        h, w = feat_a.shape[-2:]
        maps_a = gaussian_maps(spatial_softmax_keypoints(heat_a), h, w, self.sigma)
        maps_b = gaussian_maps(spatial_softmax_keypoints(heat_b), h, w, self.sigma)
        feat = feat_a
        for k in range(self.n_keypoints):
            ha, hb = maps_a[:, k : k + 1], maps_b[:, k : k + 1]
            feat = (1 - ha) * (1 - hb) * feat + hb * feat_b
        return feat

    def forward(self, source: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Reconstruction (B, 3, H, W) of ``target`` from ``source`` and both frames' keypoints."""
        return self.decoder(self.transport(source, target))

    @staticmethod
    def normalised(keypoints: torch.Tensor) -> torch.Tensor:
        """Keypoints from [-1, 1] to [0, 1] (fractions of the image width and height)."""
        return (keypoints + 1.0) / 2.0
