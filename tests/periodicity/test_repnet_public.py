"""The public RepNet-pytorch checkpoint layout: a tiny model saved under its keys, read by periodicity=repnet."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from viptl.periodicity.repnet import RepNetPeriodEstimator, load_repnet
from viptl.periodicity.repnet_public import PublicRepNet

pytestmark = pytest.mark.usefixtures("one_torch_thread")

# Keys of the public port's pytorch_weights.pth (its convert_weights.py names every tensor), for
# the blocks a 2 + 2 + 2-block model has; the full checkpoint has 3 + 4 + 3 blocks.
PUBLIC_KEYS = [
    "encoder.stem.conv.weight",
    "encoder.stem.conv.bias",
    "encoder.stages.0.blocks.0.norm1.running_var",
    "encoder.stages.0.blocks.0.conv1.weight",
    "encoder.stages.0.blocks.0.conv3.bias",
    "encoder.stages.0.blocks.0.downsample.conv.weight",
    "encoder.stages.0.blocks.0.downsample.conv.bias",
    "encoder.stages.1.blocks.1.norm3.weight",
    "encoder.stages.2.blocks.1.conv3.bias",
    "temporal_conv.0.weight",
    "temporal_conv.0.bias",
    "temporal_conv.1.running_mean",
    "tsm_conv.0.weight",
    "period_length_head.0.input_projection.weight",
    "period_length_head.0.pos_encoding",
    "period_length_head.0.transformer_layer.self_attn.in_proj_weight",
    "period_length_head.0.transformer_layer.self_attn.out_proj.bias",
    "period_length_head.0.transformer_layer.linear1.weight",
    "period_length_head.0.transformer_layer.norm2.bias",
    "period_length_head.1.weight",
    "period_length_head.3.bias",
    "period_length_head.5.weight",
    "periodicity_head.0.input_projection.bias",
    "periodicity_head.5.bias",
]

TINY = dict(
    num_frames=16,
    stem=8,
    stages=[[(8, 4, 16), (16, 4, 16)], [(16, 8, 32), (32, 8, 32)], [(32, 8, 32), (32, 8, 32)]],
    embedding_dim=16,
    tsm_channels=4,
    d_model=16,
    max_period=8,
)


def _tiny_checkpoint(tmp_path, period: int | None = None, periodicity_logit: float = 10.0, seed: int = 0):
    """A tiny public-layout model saved as the port saves it: torch.save of a flat dict of tensors,
    without BatchNorm's num_batches_tracked (the TensorFlow conversion has none)."""
    torch.manual_seed(seed)
    model = PublicRepNet(**TINY).eval()
    state = {k: v.clone() for k, v in model.state_dict().items() if not k.endswith("num_batches_tracked")}
    if period is not None:  # the same logits for every frame: period ``period``, periodicity ``periodicity_logit``
        state["period_length_head.5.weight"].zero_()
        state["period_length_head.5.bias"].fill_(-10.0)
        state["period_length_head.5.bias"][period - 1] = 10.0
        state["periodicity_head.5.weight"].zero_()
        state["periodicity_head.5.bias"].fill_(periodicity_logit)
    path = tmp_path / "pytorch_weights.pth"
    torch.save(state, path)
    return path, state


def test_the_layout_and_its_sizes_are_read_from_the_tensors(tmp_path):
    path, state = _tiny_checkpoint(tmp_path)
    assert set(PUBLIC_KEYS) <= set(state)
    model = load_repnet(path)
    assert isinstance(model, PublicRepNet) and not model.training
    assert model.num_frames == 16 and model.max_period == 8 and model.image_size == 112
    frames = torch.rand(1, 16, 3, 112, 112)
    with torch.no_grad():
        period_logits, periodicity_logits = model(frames)
        embeddings = model.embed(frames)
    assert period_logits.shape == (1, 16, 8) and periodicity_logits.shape == (1, 16) and embeddings.shape == (1, 16, 16)
    # Same tensors, same outputs as the model that was saved (nothing re-initialised on loading).
    torch.manual_seed(0)
    reference = PublicRepNet(**TINY).eval()
    with torch.no_grad():
        assert torch.allclose(reference(frames)[0], period_logits, atol=1e-6)


def test_the_encoder_halves_the_resolution_as_the_port_does():
    """112 px: stem conv /2 and max-pool /2 (28 px), then the last block of stages 0 and 1 /2 each: 7 x 7."""
    model = PublicRepNet(**TINY).eval()
    with torch.no_grad():
        assert model.encoder(torch.rand(2, 3, 112, 112)).shape == (2, 32, 7, 7)


@pytest.mark.parametrize("period,n_frames,n_periods", [(4, 40, 4), (5, 48, 3)])
def test_counts_through_periodicity_repnet(tmp_path, period, n_frames, n_periods):
    path, _ = _tiny_checkpoint(tmp_path, period=period)
    estimator = RepNetPeriodEstimator(str(path), num_frames=16, threads=1)
    video = np.random.default_rng(0).integers(0, 256, (n_frames, 40, 50, 3), dtype=np.uint8)
    est = estimator.estimate_frames(video)
    assert est.periods_exact == pytest.approx(16 / period)  # RepNet's count: sum of 1 / period over periodic frames
    assert est.period_frames == pytest.approx(period * n_frames / 16)  # sampled frames x stride
    assert est.n_periods == n_periods


def test_incomplete_or_mis_shaped_public_checkpoints_are_refused(tmp_path):
    path, state = _tiny_checkpoint(tmp_path)
    del state["periodicity_head.3.weight"]
    torch.save(state, tmp_path / "missing.pth")
    with pytest.raises(ValueError, match=r"public RepNet-pytorch checkpoint.*missing \['periodicity_head.3.weight'\]"):
        load_repnet(tmp_path / "missing.pth")
    _, state = _tiny_checkpoint(tmp_path)
    state["tsm_conv.0.bias"] = torch.zeros(5)
    torch.save(state, tmp_path / "shape.pth")
    with pytest.raises(ValueError, match="public RepNet-pytorch checkpoint.*wrong shape"):
        load_repnet(tmp_path / "shape.pth")
    with pytest.raises(ValueError, match="clips of 16 frames.*periodicity.num_frames=16"):
        RepNetPeriodEstimator(str(path))  # num_frames defaults to 64, the released weights'
