"""RepNet (Dwibedi et al. 2020, "Counting Out Time"): a learned period estimator.

The network, at configurable (small) sizes:

1. a per-frame encoder - a small ResNet-style CNN (conv + BatchNorm + ReLU residual blocks) -
   then a temporal 3-D conv (kernel 3 in time, dilated) and a global spatial max-pool: one
   embedding per frame, (B, F, E);
2. the temporal self-similarity matrix (TSM): negative squared Euclidean distances between all
   pairs of frame embeddings divided by a temperature, softmax over each row: (B, 1, F, F);
3. a 3x3 conv + ReLU over the TSM, each row (all channels) flattened and projected to a
   ``d_model`` vector, a learned positional embedding, a TransformerEncoder, and two heads:
   period-length logits (B, F, max_period) and a periodicity logit per frame (B, F).

Period classes follow RepNet's released inference code: class ``k`` means a period of ``k + 1``
sampled frames, and a predicted period shorter than :data:`MIN_PERIOD` (classes 0 and 1: one or
two sampled frames) means "no period" - such frames count as not periodic.

Weights are never downloaded: :class:`RepNetPeriodEstimator` reads a local ``.pt`` written by
:func:`save_repnet`, holding the weights and the architecture's settings, or the public PyTorch
port's checkpoint of the authors' weights (``pytorch_weights.pth``, see
:mod:`viptl.periodicity.repnet_public`).

Shapes: frames for the network (B, F, 3, H, W) float in [0, 1]; frames for the estimator
(F, H, W, 3) uint8 RGB.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn

from viptl.periodicity.base import PeriodEstimate
from viptl.periodicity.repnet_public import is_public_checkpoint, public_repnet

FORMAT = "viptl-repnet"
FORMAT_VERSION = 1

# A predicted period shorter than this many sampled frames is "no period" (RepNet's inference code).
MIN_PERIOD = 3

# The settings a RepNet file must hold: the constructor's arguments.
CONFIG_KEYS = (
    "num_frames",
    "image_size",
    "embedding_dim",
    "channels",
    "d_model",
    "n_heads",
    "n_layers",
    "max_period",
    "temperature",
    "tsm_channels",
    "temporal_dilation",
)


def self_similarity(embeddings: torch.Tensor, temperature: float) -> torch.Tensor:
    """(B, 1, F, F) temporal self-similarity matrix of (B, F, E) per-frame embeddings.

    Entry (i, j) is the softmax over j of ``-||e_i - e_j||^2 / temperature``, so each row sums to 1.
    """
    # Explicit differences rather than torch.cdist: exact zeros on the diagonal and for equal frames.
    distances = (embeddings[:, :, None, :] - embeddings[:, None, :, :]).pow(2).sum(-1)
    return torch.softmax(-distances / temperature, dim=-1).unsqueeze(1)


class _ResidualBlock(nn.Module):
    """Two 3x3 conv + BatchNorm layers with a (projected) shortcut, then ReLU."""

    def __init__(self, in_channels: int, out_channels: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(in_channels, out_channels, 3, stride=stride, padding=1, bias=False)
        self.bn1 = nn.BatchNorm2d(out_channels)
        self.conv2 = nn.Conv2d(out_channels, out_channels, 3, padding=1, bias=False)
        self.bn2 = nn.BatchNorm2d(out_channels)
        self.shortcut: nn.Module = nn.Identity()
        if stride != 1 or in_channels != out_channels:
            self.shortcut = nn.Sequential(
                nn.Conv2d(in_channels, out_channels, 1, stride=stride, bias=False), nn.BatchNorm2d(out_channels)
            )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = torch.relu(self.bn1(self.conv1(x)))
        y = self.bn2(self.conv2(y))
        return torch.relu(y + self.shortcut(x))


class RepNet(nn.Module):
    """RepNet's architecture at configurable sizes (defaults suited to a CPU).

    Args:
        num_frames: frames per clip, F (the positional embedding is learned for exactly F).
        image_size: side in pixels of the square frames the model is meant for (the encoder is
            fully convolutional; the estimator resizes frames to this).
        embedding_dim: per-frame embedding size E (output channels of the temporal conv).
        channels: output channels of the encoder's residual stages; a stride-2 stem conv with
            ``channels[0]`` channels comes first and every stage halves the resolution
            (112 px -> 7 x 7 feature map with three stages).
        d_model: width of the transformer.
        n_heads: attention heads (must divide ``d_model``).
        n_layers: transformer encoder layers.
        max_period: period-length classes; class k is a period of k + 1 sampled frames
            (RepNet: num_frames // 2).
        temperature: softmax temperature of the self-similarity matrix (RepNet: 13.544).
        tsm_channels: channels of the 3x3 conv over the self-similarity matrix (RepNet: 32).
        temporal_dilation: dilation in time of the temporal 3-D conv (RepNet: 3).
    """

    def __init__(
        self,
        num_frames: int = 64,
        image_size: int = 112,
        embedding_dim: int = 128,
        channels: tuple[int, ...] | list[int] = (16, 32, 64),
        d_model: int = 128,
        n_heads: int = 4,
        n_layers: int = 1,
        max_period: int = 32,
        temperature: float = 13.544,
        tsm_channels: int = 32,
        temporal_dilation: int = 3,
    ) -> None:
        super().__init__()
        channels = tuple(int(c) for c in channels)
        if num_frames < 2 * MIN_PERIOD:
            raise ValueError(
                f"RepNet num_frames must be >= {2 * MIN_PERIOD} (two periods of {MIN_PERIOD} frames), got {num_frames}."
            )
        if image_size < 8:
            raise ValueError(f"RepNet image_size must be >= 8 pixels, got {image_size}.")
        if not channels or min(channels) < 1:
            raise ValueError(
                f"RepNet channels must be a non-empty list of positive channel counts, got {list(channels)}."
            )
        if d_model % n_heads != 0:
            raise ValueError(f"RepNet n_heads ({n_heads}) must divide d_model ({d_model}).")
        if not MIN_PERIOD <= max_period <= num_frames:
            raise ValueError(
                f"RepNet max_period must be in [{MIN_PERIOD}, num_frames={num_frames}] (RepNet uses num_frames // 2), "
                f"got {max_period}."
            )
        if temperature <= 0:
            raise ValueError(f"RepNet temperature must be > 0, got {temperature}.")
        for name, value in (
            ("embedding_dim", embedding_dim),
            ("n_layers", n_layers),
            ("tsm_channels", tsm_channels),
            ("temporal_dilation", temporal_dilation),
        ):
            if value < 1:
                raise ValueError(f"RepNet {name} must be >= 1, got {value}.")
        self.num_frames = int(num_frames)
        self.image_size = int(image_size)
        self.embedding_dim = int(embedding_dim)
        self.channels = channels
        self.d_model = int(d_model)
        self.n_heads = int(n_heads)
        self.n_layers = int(n_layers)
        self.max_period = int(max_period)
        self.temperature = float(temperature)
        self.tsm_channels = int(tsm_channels)
        self.temporal_dilation = int(temporal_dilation)

        stem = nn.Sequential(
            nn.Conv2d(3, channels[0], 3, stride=2, padding=1, bias=False), nn.BatchNorm2d(channels[0]), nn.ReLU()
        )
        stages = [_ResidualBlock(c_in, c_out, stride=2) for c_in, c_out in zip((channels[0], *channels[:-1]), channels)]
        self.encoder = nn.Sequential(stem, *stages)
        # Replicate padding (RepNet pads with zeros): equal frames get equal embeddings up to the clip's ends.
        d = self.temporal_dilation
        self.temporal_conv = nn.Sequential(
            nn.Conv3d(
                channels[-1],
                self.embedding_dim,
                kernel_size=3,
                padding=(d, 1, 1),
                dilation=(d, 1, 1),
                padding_mode="replicate",
            ),
            nn.BatchNorm3d(self.embedding_dim),
            nn.ReLU(),
        )
        self.tsm_conv = nn.Sequential(nn.Conv2d(1, self.tsm_channels, 3, padding=1), nn.ReLU())
        self.projection = nn.Linear(self.num_frames * self.tsm_channels, self.d_model)
        self.positional = nn.Parameter(0.02 * torch.randn(1, self.num_frames, self.d_model))
        layer = nn.TransformerEncoderLayer(
            self.d_model, self.n_heads, dim_feedforward=2 * self.d_model, dropout=0.0, batch_first=True, norm_first=True
        )
        self.transformer = nn.TransformerEncoder(layer, self.n_layers, enable_nested_tensor=False)
        self.period_head = nn.Sequential(
            nn.Linear(self.d_model, self.d_model), nn.ReLU(), nn.Linear(self.d_model, self.max_period)
        )
        self.periodicity_head = nn.Sequential(
            nn.Linear(self.d_model, self.d_model), nn.ReLU(), nn.Linear(self.d_model, 1)
        )

    @property
    def config(self) -> dict[str, Any]:
        """The constructor's arguments (what :func:`save_repnet` stores next to the weights)."""
        return {key: (list(self.channels) if key == "channels" else getattr(self, key)) for key in CONFIG_KEYS}

    def _check(self, frames: torch.Tensor) -> None:
        if frames.ndim != 5 or frames.shape[1] != self.num_frames or frames.shape[2] != 3:
            raise ValueError(f"RepNet expects frames (B, {self.num_frames}, 3, H, W), got {tuple(frames.shape)}.")

    def embed(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, F, E) per-frame embeddings of (B, F, 3, H, W) frames in [0, 1]."""
        self._check(frames)
        b, f = frames.shape[:2]
        x = self.encoder(frames.flatten(0, 1) * 2.0 - 1.0)  # RepNet's input range is [-1, 1]
        x = x.unflatten(0, (b, f)).movedim(1, 2)  # (B, C, F, h, w)
        x = self.temporal_conv(x)
        return x.amax(dim=(3, 4)).movedim(1, 2)  # global spatial max-pool -> (B, F, E)

    def similarity(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, 1, F, F) temporal self-similarity matrix of (B, F, 3, H, W) frames in [0, 1]."""
        return self_similarity(self.embed(frames), self.temperature)

    def forward(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Period-length logits (B, F, max_period) and periodicity logits (B, F) of (B, F, 3, H, W) frames in [0, 1].

        Class k of the period logits is a period of k + 1 sampled frames; a periodicity logit > 0
        means the frame is within a repetition.
        """
        tsm = self.similarity(frames)
        b, f = tsm.shape[0], tsm.shape[-1]
        x = self.tsm_conv(tsm)  # (B, C, F, F)
        x = x.permute(0, 2, 1, 3).reshape(b, f, -1)  # row i: all channels of TSM row i
        x = self.transformer(self.projection(x) + self.positional)
        return self.period_head(x), self.periodicity_head(x).squeeze(-1)


def save_repnet(model: RepNet, path: str | Path) -> None:
    """Write ``model``'s weights and architecture settings to ``path`` (one torch file, ``.pt``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "config": model.config,
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    with open(path, "wb") as f:
        torch.save(payload, f)


def load_repnet(path: str | Path) -> nn.Module:
    """The RepNet (in eval mode, on the CPU) in a local file: one written by :func:`save_repnet`
    (a :class:`RepNet`), or the public PyTorch port's checkpoint (``pytorch_weights.pth``, a
    :class:`~viptl.periodicity.repnet_public.PublicRepNet`, sizes read from its tensors).

    Nothing is downloaded: ``path`` must be a local file.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(
            f"No RepNet weights at {path}: the weights must be a local file written by "
            "viptl.periodicity.repnet.save_repnet (nothing is downloaded)."
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a truncated, foreign or pickled-object file
        raise ValueError(
            f"{path} is not a viptl RepNet file: it cannot be read as plain torch weights ({e}). "
            "Write the file with viptl.periodicity.repnet.save_repnet."
        ) from e
    if is_public_checkpoint(payload):
        try:
            return public_repnet(payload)
        except ValueError as e:
            raise ValueError(f"{path} looks like the public RepNet-pytorch checkpoint, but {e}.") from e
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(
            f"{path} is not a viptl RepNet file (format {found!r}, expected {FORMAT!r}). "
            "Write the file with viptl.periodicity.repnet.save_repnet."
        )
    if payload.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"{path} is a viptl RepNet file of version {payload.get('version')!r}; this viptl reads version "
            f"{FORMAT_VERSION}. Save the model again with this viptl's save_repnet."
        )
    config = payload.get("config")
    if not isinstance(config, dict):
        raise ValueError(
            f"{path} holds no RepNet config (the architecture's settings); save the model again with save_repnet."
        )
    missing = [k for k in CONFIG_KEYS if k not in config]
    unknown = sorted(set(config) - set(CONFIG_KEYS))
    if missing or unknown:
        raise ValueError(
            f"The RepNet config in {path} does not match this viptl's RepNet: missing keys {missing}, unknown keys "
            f"{unknown}. Save the model again with this viptl's save_repnet."
        )
    try:
        model = RepNet(**config)
    except (TypeError, ValueError) as e:
        raise ValueError(f"The RepNet config in {path} is invalid: {e}") from e
    state_dict = payload.get("state_dict")
    if not isinstance(state_dict, dict):
        raise ValueError(f"{path} holds no RepNet weights (state_dict); save the model again with save_repnet.")
    try:
        model.load_state_dict(state_dict)
    except RuntimeError as e:  # missing, unexpected or mis-shaped tensors
        raise ValueError(f"The weights in {path} do not match its RepNet config {config}: {e}") from e
    return model.eval()


class RepNetPeriodEstimator:
    """Counts the periods of a video with a trained RepNet, as the paper's inference does.

    ``num_frames`` frames are sampled evenly over the video (stride = F / num_frames original
    frames; frames repeat when F < num_frames), resized to the model's ``image_size`` and passed
    through the network once. Per sampled frame i the period p_i is the argmax class + 1 (sampled
    frames) and the frame is periodic if sigmoid(periodicity logit) > ``periodicity_threshold``
    and p_i >= :data:`MIN_PERIOD`. The count is RepNet's sum over periodic frames of 1 / p_i; the
    period is the median p_i of the periodic frames times the stride (original frames).

    Args:
        weights_path: a local ``.pt`` written by :func:`save_repnet`, or the public RepNet-pytorch
            checkpoint ``pytorch_weights.pth`` (required; nothing is downloaded).
        num_frames: frames sampled from the video; must equal the model's ``num_frames``.
        min_periods: fewer whole periods than this is refused as "no repetition".
        periodicity_threshold: a frame is periodic if its periodicity probability exceeds this.
        threads: torch CPU threads during inference (None: torch's default).
        partial_tolerance: a last period counts if at least ``1 - partial_tolerance`` of it was
            shown (as in :class:`~viptl.periodicity.selfsim.SelfSimilarityPeriodEstimator`).
    """

    def __init__(
        self,
        weights_path: str | None = None,
        num_frames: int = 64,
        min_periods: int = 2,
        periodicity_threshold: float = 0.5,
        threads: int | None = None,
        partial_tolerance: float = 0.2,
    ) -> None:
        if not weights_path:
            raise ValueError(
                "periodicity=repnet needs the network's weights: pass periodicity.weights_path=/path/to/repnet.pt "
                "(a file written by viptl.periodicity.repnet.save_repnet, or the public RepNet-pytorch checkpoint "
                "pytorch_weights.pth), or use the training-free default periodicity=selfsim."
            )
        if min_periods < 2:
            raise ValueError(f"periodicity.min_periods must be >= 2 (a period needs a repetition), got {min_periods}.")
        if not 0.0 <= periodicity_threshold < 1.0:
            raise ValueError(f"periodicity.periodicity_threshold must be in [0, 1), got {periodicity_threshold}.")
        if threads is not None and threads < 1:
            raise ValueError(f"periodicity.threads must be >= 1 or None (torch's default), got {threads}.")
        if not 0.0 <= partial_tolerance < 1.0:
            raise ValueError(f"periodicity.partial_tolerance must be in [0, 1), got {partial_tolerance}.")
        self.weights_path = str(weights_path)
        self.model = load_repnet(weights_path)
        if self.model.num_frames != num_frames:
            raise ValueError(
                f"The RepNet weights at {weights_path} are for clips of {self.model.num_frames} frames, but "
                f"periodicity.num_frames={num_frames}: set periodicity.num_frames={self.model.num_frames}."
            )
        self.num_frames = int(num_frames)
        self.min_periods = int(min_periods)
        self.periodicity_threshold = float(periodicity_threshold)
        self.threads = threads
        self.partial_tolerance = float(partial_tolerance)

    def sample(self, frames: np.ndarray) -> tuple[np.ndarray, float]:
        """(num_frames, S, S, 3) uint8 frames sampled evenly from (F, H, W, 3) and resized to the
        model's image_size S, and the stride in original frames per sampled frame (F / num_frames)."""
        n = len(frames)
        stride = n / self.num_frames
        index = np.minimum(np.floor(np.arange(self.num_frames) * stride).astype(int), n - 1)
        size = self.model.image_size
        out = []
        for i in index:
            frame = frames[i]
            shrink = frame.shape[0] >= size and frame.shape[1] >= size
            out.append(cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR))
        return np.stack(out), stride

    def predict(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """Per sampled frame: the period in sampled frames (num_frames,) int, the periodicity
        probability (num_frames,) in [0, 1], and the stride (original frames per sampled frame)."""
        clip, stride = self.sample(frames)
        x = torch.from_numpy(np.ascontiguousarray(clip)).permute(0, 3, 1, 2).float().div(255.0).unsqueeze(0)
        previous_threads = torch.get_num_threads()
        if self.threads:
            torch.set_num_threads(self.threads)
        try:
            with torch.inference_mode():
                period_logits, periodicity_logits = self.model(x)
        finally:
            torch.set_num_threads(previous_threads)
        periods = period_logits[0].argmax(dim=-1).numpy() + 1
        probability = torch.sigmoid(periodicity_logits[0]).numpy().astype(np.float64)
        return periods, probability, stride

    def estimate_frames(self, frames: np.ndarray) -> PeriodEstimate:
        """The periods of a video (F, H, W, 3) uint8 RGB (period_frames in original frames)."""
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
            raise ValueError(f"Frames must be (F, H, W, 3) uint8 RGB, got {frames.shape} {frames.dtype}.")
        n = len(frames)
        if n < self.min_periods * MIN_PERIOD:
            raise ValueError(
                f"The demo has {n} frames: too short to show {self.min_periods} periods of at least "
                f"{MIN_PERIOD} frames. Use a longer video."
            )
        if not (frames != frames[:1]).any():
            raise ValueError(
                "The demo does not change from frame to frame (a still video): there is no period to count."
            )
        periods, probability, stride = self.predict(frames)
        periodic = (probability > self.periodicity_threshold) & (periods >= MIN_PERIOD)
        if not periodic.any():
            raise ValueError(
                f"No repetition found in the demo ({n} frames): RepNet finds no periodic frame (periodicity at most "
                f"{probability.max():.2f}, threshold {self.periodicity_threshold}); its motion does not repeat, or "
                "the weights do not suit this video."
            )
        count = float(np.sum(1.0 / periods[periodic]))
        period = float(np.median(periods[periodic])) * stride
        whole = int(np.floor(count + self.partial_tolerance))
        if whole < self.min_periods:
            raise ValueError(
                f"The demo shows {count:.1f} periods of {period:.1f} frames; at least {self.min_periods} are needed."
            )
        return PeriodEstimate(
            period_frames=period, n_periods=whole, periods_exact=count, confidence=float(probability.mean())
        )
