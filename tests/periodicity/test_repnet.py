"""RepNet: the network's shapes and self-similarity, its weights file, and the counting of its predictions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from viptl.periodicity.repnet import (
    RepNet,
    RepNetPeriodEstimator,
    load_repnet,
    save_repnet,
    self_similarity,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = dict(
    num_frames=16,
    image_size=32,
    embedding_dim=16,
    channels=(8, 16),
    d_model=32,
    n_heads=2,
    n_layers=1,
    max_period=10,
    tsm_channels=4,
)


def _tiny(seed: int = 0) -> RepNet:
    torch.manual_seed(seed)
    return RepNet(**TINY).eval()


def _video(n_frames: int, size: int = 24, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n_frames, size, size, 3), dtype=np.uint8)


def _fixed_heads(period: int, periodicity_logit: float, seed: int = 0) -> RepNet:
    """A tiny RepNet whose heads output the same logits for every frame: period ``period`` sampled frames."""
    model = _tiny(seed)
    with torch.no_grad():
        last_period, last_periodicity = model.period_head[-1], model.periodicity_head[-1]
        last_period.weight.zero_()
        last_period.bias.fill_(-10.0)
        last_period.bias[period - 1] = 10.0  # class k is a period of k + 1 sampled frames
        last_periodicity.weight.zero_()
        last_periodicity.bias.fill_(periodicity_logit)
    return model


def _estimator(model: RepNet, tmp_path, **kwargs) -> RepNetPeriodEstimator:
    path = tmp_path / "repnet.pt"
    save_repnet(model, path)
    return RepNetPeriodEstimator(str(path), num_frames=model.num_frames, **kwargs)


def test_forward_shapes_and_self_similarity():
    model = _tiny()
    frames = torch.rand(2, 16, 3, 32, 32)
    with torch.no_grad():
        period_logits, periodicity_logits = model(frames)
        tsm = model.similarity(frames)
        assert model.embed(frames).shape == (2, 16, 16)
    assert period_logits.shape == (2, 16, 10) and periodicity_logits.shape == (2, 16)
    assert tsm.shape == (2, 1, 16, 16)
    assert torch.allclose(tsm.sum(-1), torch.ones(2, 1, 16), atol=1e-5)
    # The diagonal (a frame with itself, distance 0) is the most similar entry of each row.
    assert torch.equal(tsm[0, 0].argmax(-1), torch.arange(16))
    with pytest.raises(ValueError, match=r"\(B, 16, 3, H, W\)"):
        model(torch.rand(1, 12, 3, 32, 32))


def test_self_similarity_of_identical_frames_is_uniform():
    assert torch.allclose(self_similarity(torch.ones(1, 5, 7), 13.544), torch.full((1, 1, 5, 5), 0.2))
    still = torch.rand(1, 1, 3, 32, 32).expand(1, 16, 3, 32, 32)
    with torch.no_grad():
        tsm = _tiny().similarity(still)
    assert torch.allclose(tsm, torch.full((1, 1, 16, 16), 1 / 16), atol=1e-6)


def test_save_and_load_round_trip(tmp_path):
    model = _tiny()
    model.train()
    with torch.no_grad():
        model(torch.rand(2, 16, 3, 32, 32))  # moves the BatchNorm statistics away from their defaults
    model.eval()
    path = tmp_path / "sub" / "repnet.pt"
    save_repnet(model, path)
    loaded = load_repnet(path)
    assert not loaded.training and loaded.config == model.config
    frames = torch.rand(1, 16, 3, 32, 32)
    with torch.no_grad():
        for a, b in zip(model(frames), loaded(frames)):
            assert torch.equal(a, b)


def test_missing_and_foreign_weights_are_refused(tmp_path):
    with pytest.raises(ValueError, match="periodicity.weights_path=.*save_repnet.*periodicity=selfsim"):
        RepNetPeriodEstimator()
    with pytest.raises(ValueError, match="periodicity.weights_path"):
        RepNetPeriodEstimator("")
    with pytest.raises(
        ValueError, match=r"No RepNet weights at .*nope\.pt.*local file.*save_repnet.*nothing is downloaded"
    ):
        RepNetPeriodEstimator(str(tmp_path / "nope.pt"), num_frames=16)

    foreign = tmp_path / "foreign.pt"
    torch.save({"state_dict": {"w": torch.zeros(1)}}, foreign)
    with pytest.raises(ValueError, match="not a viptl RepNet file.*save_repnet"):
        load_repnet(foreign)
    garbage = tmp_path / "garbage.pt"
    garbage.write_text("not a torch file")
    with pytest.raises(ValueError, match="not a viptl RepNet file"):
        load_repnet(garbage)

    model = _tiny()
    good = {"format": "viptl-repnet", "version": 1, "config": model.config, "state_dict": model.state_dict()}
    for name, payload, message in [
        ("version", {**good, "version": 2}, "version 2.*reads version 1"),
        (
            "missing",
            {**good, "config": {k: v for k, v in model.config.items() if k != "temperature"}},
            r"missing keys \['temperature'\]",
        ),
        ("unknown", {**good, "config": {**model.config, "dropout": 0.1}}, r"unknown keys \['dropout'\]"),
        ("invalid", {**good, "config": {**model.config, "n_heads": 3}}, "invalid.*n_heads"),
        ("mismatch", {**good, "config": {**model.config, "d_model": 64}}, "do not match"),
    ]:
        path = tmp_path / f"{name}.pt"
        torch.save(payload, path)
        with pytest.raises(ValueError, match=message):
            load_repnet(path)

    path = tmp_path / "repnet.pt"
    save_repnet(model, path)
    with pytest.raises(ValueError, match="clips of 16 frames.*set periodicity.num_frames=16"):
        RepNetPeriodEstimator(str(path))  # num_frames defaults to 64


@pytest.mark.parametrize(
    "period,n_frames,count,period_frames,n_periods",
    [
        (4, 40, 16 / 4, 4 * 2.5, 4),  # stride 40 / 16 = 2.5 original frames per sampled frame
        (5, 40, 16 / 5, 5 * 2.5, 3),  # 3.2 periods: the partial last one is not counted
        (6, 8, 16 / 6, 6 * 0.5, 2),  # a short video: frames repeat, stride 0.5
        (3, 48, 16 / 3, 3 * 3.0, 5),  # 5.33 periods
        (4, 19, 16 / 4, 4 * 19 / 16, 4),  # a stride that is not a whole number
    ],
)
def test_count_period_and_stride(tmp_path, period, n_frames, count, period_frames, n_periods):
    estimator = _estimator(_fixed_heads(period, 10.0), tmp_path)
    est = estimator.estimate_frames(_video(n_frames))
    assert est.periods_exact == pytest.approx(count)
    assert est.period_frames == pytest.approx(period_frames)
    assert est.n_periods == n_periods
    assert est.confidence == pytest.approx(1.0, abs=1e-4)


def test_only_periodic_frames_count(tmp_path, monkeypatch):
    """Half of the sampled frames periodic with period 4, the others not periodic: 2 periods."""
    estimator = _estimator(_tiny(), tmp_path)

    def forward(frames):
        period_logits = torch.full((1, 16, 10), -10.0)
        period_logits[0, :8, 3] = 10.0  # period 4 in the first half
        period_logits[0, 8:, 1] = 10.0  # period 2 ("no period") in the second half
        periodicity_logits = torch.full((1, 16), 10.0)
        periodicity_logits[0, 8:] = -10.0
        return period_logits, periodicity_logits

    monkeypatch.setattr(estimator.model, "forward", forward)
    est = estimator.estimate_frames(_video(32))
    assert est.periods_exact == pytest.approx(2.0) and est.n_periods == 2
    assert est.period_frames == pytest.approx(4 * 2.0)
    assert est.confidence == pytest.approx(0.5, abs=1e-4)


def test_non_periodic_and_too_few_periods_are_refused(tmp_path):
    video = _video(40)
    with pytest.raises(ValueError, match="No repetition found.*no periodic frame"):
        _estimator(_fixed_heads(4, -10.0), tmp_path).estimate_frames(video)  # periodicity 0
    with pytest.raises(ValueError, match="No repetition found"):
        _estimator(_fixed_heads(2, 10.0), tmp_path).estimate_frames(video)  # periods under 3 frames mean "no period"
    half = float(np.log(0.7 / 0.3))  # periodicity 0.7
    with pytest.raises(ValueError, match="No repetition found"):
        _estimator(_fixed_heads(4, half), tmp_path, periodicity_threshold=0.75).estimate_frames(video)
    est = _estimator(_fixed_heads(4, half), tmp_path).estimate_frames(video)
    assert est.n_periods == 4 and est.confidence == pytest.approx(0.7)
    with pytest.raises(ValueError, match="1.8 periods.*at least 2"):
        _estimator(_fixed_heads(9, 10.0), tmp_path).estimate_frames(video)  # 16 / 9 = 1.78 periods
    with pytest.raises(ValueError, match="3.2 periods.*at least 4"):
        _estimator(_fixed_heads(5, 10.0), tmp_path, min_periods=4).estimate_frames(video)


def test_still_short_and_malformed_videos_are_refused(tmp_path):
    estimator = _estimator(_fixed_heads(4, 10.0), tmp_path)
    with pytest.raises(ValueError, match="still video"):
        estimator.estimate_frames(np.full((40, 24, 24, 3), 128, dtype=np.uint8))
    with pytest.raises(ValueError, match="too short"):
        estimator.estimate_frames(_video(5))
    with pytest.raises(ValueError, match=r"\(F, H, W, 3\) uint8"):
        estimator.estimate_frames(_video(40).astype(np.float32))


def test_real_inference_runs_on_frames_of_any_size(tmp_path):
    """An untrained network: the pipeline runs end to end on non-square frames of another size."""
    estimator = _estimator(_fixed_heads(4, 10.0), tmp_path, threads=1)
    periods, probability, stride = estimator.predict(_video(50, size=40)[:, :, :30])
    assert periods.shape == (16,) and probability.shape == (16,) and stride == pytest.approx(50 / 16)
    assert np.all(periods == 4)
