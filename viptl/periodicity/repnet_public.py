"""RepNet in the layout of the public PyTorch port's checkpoint (``pytorch_weights.pth``).

The one public PyTorch checkpoint of RepNet is the conversion of the authors' TensorFlow weights
by the RepNet-pytorch port (github.com/materight/RepNet-pytorch, ``convert_weights.py``): a flat
``state_dict`` (``torch.save`` of a dict of tensors) whose keys are

- ``encoder.*``: a pre-activation ResNet-50 v2 (timm's ``resnetv2_50`` naming) cut after the third
  block of its third stage: ``encoder.stem.conv`` (7x7, stride 2, with bias), then
  ``encoder.stages.{s}.blocks.{b}.{norm1,conv1,norm2,conv2,norm3,conv3}`` and, in each stage's
  first block, ``.downsample.conv`` (1x1, with bias); every ``conv3`` has a bias; the norms are
  BatchNorm (eps 1.001e-5) followed by ReLU;
- ``temporal_conv.0`` (Conv3d 1024 -> 512, kernel 3, dilation 3 in time, with bias) and
  ``temporal_conv.1`` (BatchNorm3d, eps 1e-3);
- ``tsm_conv.0`` (Conv2d 1 -> 32, 3x3);
- ``period_length_head`` and ``periodicity_head``: ``.0.input_projection`` (Linear 32 F -> 512),
  ``.0.pos_encoding`` (1, F, 1), ``.0.transformer_layer.*`` (one pre-norm TransformerEncoderLayer,
  4 heads, feed-forward 512, LayerNorm eps 1e-6), then Linear layers ``.1``, ``.3``, ``.5``
  (512 -> 512 -> 512 -> F / 2 period classes, or 1 periodicity logit).

The port follows TensorFlow's ResNet50V2 placement of strides: the first block of a stage keeps
the resolution and the last block of the first two stages halves it (stride-2 3x3 conv, a 1x1
stride-2 max-pool of the block's raw input as shortcut); the stem's max-pool pads with zeros.
Frames are 112 x 112 RGB scaled to [-1, 1]. Sizes are read from the tensors' shapes, so a smaller
model saved under the same keys loads too (the number of attention heads, 4, is not in the
shapes). Nothing here is downloaded; the weights file is the user's.

Shapes: frames (B, F, 3, H, W) float in [0, 1]; outputs (B, F, F // 2) period logits and (B, F)
periodicity logits, as :class:`viptl.periodicity.repnet.RepNet`.
"""

from __future__ import annotations

import re

import torch
from torch import nn

IMAGE_SIZE = 112
N_HEADS = 4
BN_EPS = 1.001e-5
SIGNATURE_KEYS = (
    "encoder.stem.conv.weight",
    "temporal_conv.0.weight",
    "tsm_conv.0.weight",
    "period_length_head.0.input_projection.weight",
    "periodicity_head.0.input_projection.weight",
)


def is_public_checkpoint(payload: object) -> bool:
    """Whether ``payload`` (what ``torch.load`` returned) is a state dict in the public port's layout."""
    return isinstance(payload, dict) and all(isinstance(payload.get(k), torch.Tensor) for k in SIGNATURE_KEYS)


class _BatchNormReLU(nn.BatchNorm2d):
    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(super().forward(x))


class _DownsampleConv(nn.Module):
    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.conv(x)


class _PreActBottleneck(nn.Module):
    """norm1 -> conv1 (1x1) -> norm2 -> conv2 (3x3) -> norm3 -> conv3 (1x1), plus a shortcut.

    ``kind``: "project" (a 1x1 conv of the pre-activation, the stage's first block), "pool" (a
    stride-2 block: 1x1 max-pool with stride 2 of the raw input) or "identity".
    """

    def __init__(self, in_channels: int, mid: int, out_channels: int, kind: str) -> None:
        super().__init__()
        self.kind = kind
        self.norm1 = _BatchNormReLU(in_channels, eps=BN_EPS)
        self.conv1 = nn.Conv2d(in_channels, mid, 1, bias=False)
        self.norm2 = _BatchNormReLU(mid, eps=BN_EPS)
        self.conv2 = nn.Conv2d(mid, mid, 3, stride=2 if kind == "pool" else 1, padding=1, bias=False)
        self.norm3 = _BatchNormReLU(mid, eps=BN_EPS)
        self.conv3 = nn.Conv2d(mid, out_channels, 1)
        self.downsample: nn.Module | None = _DownsampleConv(in_channels, out_channels) if kind == "project" else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pre = self.norm1(x)
        if self.kind == "project":
            shortcut = self.downsample(pre)
        elif self.kind == "pool":
            shortcut = x[:, :, ::2, ::2]  # MaxPool2d(1, stride=2)
        else:
            shortcut = x
        y = self.conv3(self.norm3(self.conv2(self.norm2(self.conv1(pre)))))
        return y + shortcut


class _Stage(nn.Module):
    def __init__(self, blocks: list[_PreActBottleneck]) -> None:
        super().__init__()
        self.blocks = nn.Sequential(*blocks)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.blocks(x)


class _Stem(nn.Module):
    def __init__(self, channels: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(3, channels, 7, stride=2, padding=3)
        self.pool = nn.Sequential(nn.ZeroPad2d(1), nn.MaxPool2d(3, stride=2))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(self.conv(x))


class _Encoder(nn.Module):
    def __init__(self, stem: int, stages: list[list[tuple[int, int, int]]]) -> None:
        super().__init__()
        self.stem = _Stem(stem)
        built = []
        for s, blocks in enumerate(stages):
            kinds = ["project"] + ["identity"] * (len(blocks) - 1)
            if s < len(stages) - 1 and len(blocks) > 1:
                kinds[-1] = "pool"
            built.append(_Stage([_PreActBottleneck(i, m, o, k) for (i, m, o), k in zip(blocks, kinds)]))
        self.stages = nn.Sequential(*built)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.stages(self.stem(x))


class _TransformerLayer(nn.Module):
    def __init__(self, in_features: int, d_model: int, num_frames: int) -> None:
        super().__init__()
        self.input_projection = nn.Linear(in_features, d_model)
        self.pos_encoding = nn.Parameter(torch.zeros(1, num_frames, 1))
        self.transformer_layer = nn.TransformerEncoderLayer(
            d_model,
            N_HEADS,
            dim_feedforward=d_model,
            dropout=0.0,
            activation="relu",
            layer_norm_eps=1e-6,
            batch_first=True,
            norm_first=True,
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.transformer_layer(self.input_projection(x) + self.pos_encoding)


def _head(in_features: int, d_model: int, num_frames: int, out_features: int) -> nn.Sequential:
    return nn.Sequential(
        _TransformerLayer(in_features, d_model, num_frames),
        nn.Linear(d_model, d_model),
        nn.ReLU(),
        nn.Linear(d_model, d_model),
        nn.ReLU(),
        nn.Linear(d_model, out_features),
    )


class PublicRepNet(nn.Module):
    """The public port's RepNet at the sizes of a state dict in its layout (see the module docstring).

    Args:
        num_frames: F, frames per clip.
        stem: channels of the stem conv.
        stages: per stage, per block, (in, mid, out) channels of its bottleneck.
        embedding_dim: output channels of the temporal conv.
        tsm_channels: channels of the conv over the self-similarity matrix.
        d_model: width of the transformer heads.
        max_period: period classes (class k: a period of k + 1 sampled frames).
        temperature: softmax temperature of the self-similarity matrix (RepNet: 13.544).
    """

    image_size = IMAGE_SIZE

    def __init__(
        self,
        num_frames: int,
        stem: int,
        stages: list[list[tuple[int, int, int]]],
        embedding_dim: int,
        tsm_channels: int,
        d_model: int,
        max_period: int,
        temperature: float = 13.544,
    ) -> None:
        super().__init__()
        self.num_frames = int(num_frames)
        self.max_period = int(max_period)
        self.temperature = float(temperature)
        self.encoder = _Encoder(stem, stages)
        features = stages[-1][-1][2]
        self.temporal_conv = nn.Sequential(
            nn.Conv3d(features, embedding_dim, 3, dilation=(3, 1, 1), padding=(3, 1, 1)),
            nn.BatchNorm3d(embedding_dim, eps=1e-3),
            nn.ReLU(),
        )
        self.tsm_conv = nn.Sequential(nn.Conv2d(1, tsm_channels, 3, padding=1), nn.ReLU())
        self.period_length_head = _head(tsm_channels * num_frames, d_model, num_frames, max_period)
        self.periodicity_head = _head(tsm_channels * num_frames, d_model, num_frames, 1)

    def embed(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, F, E) per-frame embeddings of (B, F, 3, H, W) frames in [0, 1]."""
        if frames.ndim != 5 or frames.shape[1] != self.num_frames or frames.shape[2] != 3:
            raise ValueError(f"RepNet expects frames (B, {self.num_frames}, 3, H, W), got {tuple(frames.shape)}.")
        b, f = frames.shape[:2]
        x = self.encoder(frames.flatten(0, 1) * 2.0 - 1.0)  # the port's input range is [-1, 1]
        x = self.temporal_conv(x.unflatten(0, (b, f)).movedim(1, 2))  # (B, E, F, h, w)
        return x.amax(dim=(3, 4)).movedim(1, 2)

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Period logits (B, F, max_period) and periodicity logits (B, F) of (B, F, 3, H, W) frames in [0, 1]."""
        e = self.embed(frames)
        b, f = e.shape[:2]
        distances = (e[:, :, None, :] - e[:, None, :, :]).pow(2).sum(-1)
        tsm = torch.softmax(-distances / self.temperature, dim=-1)
        x = self.tsm_conv(tsm.unsqueeze(1)).reshape(b, f, -1)  # the port flattens (C, F) per row this way
        return self.period_length_head(x), self.periodicity_head(x).squeeze(-1)


def _stage_layout(state_dict: dict[str, torch.Tensor]) -> list[list[tuple[int, int, int]]]:
    blocks: dict[int, set[int]] = {}
    for key in state_dict:
        m = re.match(r"encoder\.stages\.(\d+)\.blocks\.(\d+)\.", key)
        if m:
            blocks.setdefault(int(m.group(1)), set()).add(int(m.group(2)))
    if not blocks or sorted(blocks) != list(range(len(blocks))):
        raise ValueError("no encoder.stages.{s}.blocks.{b} tensors (or stages missing)")
    stages = []
    for s in range(len(blocks)):
        if sorted(blocks[s]) != list(range(len(blocks[s]))):
            raise ValueError(f"blocks of encoder stage {s} are missing")
        layout = []
        for b in range(len(blocks[s])):
            prefix = f"encoder.stages.{s}.blocks.{b}."
            conv1, conv3 = state_dict[prefix + "conv1.weight"], state_dict[prefix + "conv3.weight"]
            layout.append((int(conv1.shape[1]), int(conv1.shape[0]), int(conv3.shape[0])))
        stages.append(layout)
    return stages


def public_repnet(state_dict: dict[str, torch.Tensor]) -> PublicRepNet:
    """A :class:`PublicRepNet` (eval mode) holding ``state_dict``, a checkpoint in the public port's layout.

    Raises:
        ValueError: tensors are missing, unexpected or of the wrong shape.
    """
    try:
        num_frames = int(state_dict["period_length_head.0.pos_encoding"].shape[1])
        model = PublicRepNet(
            num_frames=num_frames,
            stem=int(state_dict["encoder.stem.conv.weight"].shape[0]),
            stages=_stage_layout(state_dict),
            embedding_dim=int(state_dict["temporal_conv.0.weight"].shape[0]),
            tsm_channels=int(state_dict["tsm_conv.0.weight"].shape[0]),
            d_model=int(state_dict["period_length_head.0.input_projection.weight"].shape[0]),
            max_period=int(state_dict["period_length_head.5.weight"].shape[0]),
        )
    except (KeyError, IndexError, ValueError, RuntimeError, AssertionError) as e:
        raise ValueError(f"not a complete RepNet checkpoint in the public port's layout ({e})") from e
    # BatchNorm's num_batches_tracked is not in the converted checkpoint and not used in eval mode.
    optional = {k for k in model.state_dict() if k.endswith("num_batches_tracked")}
    try:
        result = model.load_state_dict(state_dict, strict=False)
    except RuntimeError as e:  # mis-shaped tensors
        raise ValueError(f"tensors of the wrong shape for the public port's RepNet: {e}") from e
    missing = [k for k in result.missing_keys if k not in optional]
    if missing or result.unexpected_keys:
        raise ValueError(
            f"the checkpoint does not match the public port's RepNet: missing {missing[:5]}"
            f"{' ...' if len(missing) > 5 else ''}, unexpected {result.unexpected_keys[:5]}"
        )
    return model.eval()
