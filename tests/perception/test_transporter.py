import pytest
import torch

from viptl.perception.transporter import (
    Transporter,
    gaussian_maps,
    masked_reconstruction_loss,
    spatial_softmax_keypoints,
)


def test_spatial_softmax_finds_a_peak():
    heat = torch.full((1, 2, 9, 9), -50.0)
    heat[0, 0, 0, 8] = 50.0  # top right
    heat[0, 1, 4, 4] = 50.0  # centre
    kp = spatial_softmax_keypoints(heat)
    torch.testing.assert_close(kp[0, 0], torch.tensor([1.0, -1.0]), atol=1e-4, rtol=0)
    torch.testing.assert_close(kp[0, 1], torch.tensor([0.0, 0.0]), atol=1e-4, rtol=0)


def test_gaussian_maps_peak_at_the_keypoint():
    maps = gaussian_maps(torch.tensor([[[0.0, -1.0]]]), 5, 5, sigma=0.1)
    assert maps.shape == (1, 1, 5, 5)
    assert maps[0, 0, 0, 2] == pytest.approx(1.0)
    # exp(-d^2/sigma^2) one pixel (0.5 normalised units) away: exp(-25)
    assert maps[0, 0, 0, 3].item() == pytest.approx(torch.exp(torch.tensor(-25.0)).item(), rel=1e-4)


def test_model_shapes_and_coordinate_ranges():
    torch.manual_seed(0)
    model = Transporter(n_keypoints=5)
    a, b = torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)
    assert model(a, b).shape == (2, 3, 32, 32)
    kp = model.keypoints(a)
    assert kp.shape == (2, 5, 2)
    assert torch.all(kp.abs() <= 1.0)
    norm = Transporter.normalised(kp)
    assert torch.all((norm >= 0) & (norm <= 1))
    with pytest.raises(ValueError, match="even"):
        model.keypoints(torch.rand(1, 3, 31, 32))


def test_masked_loss_ignores_masked_pixels():
    torch.manual_seed(0)
    pred, target = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16)
    mask = torch.zeros(2, 16, 16, dtype=torch.bool)
    mask[:, 4:10, 3:12] = True
    base = masked_reconstruction_loss(pred, target, mask)
    changed = target.clone()
    changed[:, :, 4:10, 3:12] = 1.0 - changed[:, :, 4:10, 3:12]  # only inside the mask
    assert masked_reconstruction_loss(pred, changed, mask) == pytest.approx(base.item())
    outside = target.clone()
    outside[:, :, 0, 0] += 0.5
    assert masked_reconstruction_loss(pred, outside, mask) != pytest.approx(base.item())
    # Normalised by the unmasked count: equals the plain MSE over those pixels.
    keep = ~mask
    expected = ((pred - target) ** 2).permute(0, 2, 3, 1)[keep].mean()
    assert base.item() == pytest.approx(expected.item(), rel=1e-6)
    with pytest.raises(ValueError, match="Every pixel"):
        masked_reconstruction_loss(pred, target, torch.ones(2, 16, 16, dtype=torch.bool))


def test_gradients_reach_every_network():
    torch.manual_seed(0)
    model = Transporter(n_keypoints=3)
    a, b = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16)
    masked_reconstruction_loss(model(a, b), b, None).backward()
    for name in ("encoder", "keypoint_net", "decoder"):
        grads = [p.grad for p in getattr(model, name).parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), name
        assert any(g.abs().sum() > 0 for g in grads), name


def _blobs(n, rng, size=32, side=6):
    """Dark-blue images with one bright square at a random place; returns images and its centres (px)."""

    pos = rng.integers(2, size - side - 2, size=(n, 2))
    img = torch.zeros(n, 3, size, size)
    img[:, 2] = 0.2
    for i, (x, y) in enumerate(pos):
        img[i, 0, y : y + side, x : x + side] = 1.0
        img[i, 1, y : y + side, x : x + side] = 0.8
    return img, torch.tensor(pos + side / 2, dtype=torch.float32)


def test_transport_learns_a_translated_blob():
    """After a short training the keypoint sits on the blob and b is rebuilt far better than by copying a."""
    import numpy as np

    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    model = Transporter(n_keypoints=1, sigma=0.15)
    opt = torch.optim.Adam(model.parameters(), lr=2e-3)
    for _ in range(150):
        a, _ = _blobs(16, rng)
        b, _ = _blobs(16, rng)
        loss = masked_reconstruction_loss(model(a, b), b, None)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        x, centre = _blobs(64, np.random.default_rng(1))
        kp = Transporter.normalised(model.keypoints(x))[:, 0] * 32  # pixels
        for d in range(2):
            assert np.corrcoef(kp[:, d].numpy(), centre[:, d].numpy())[0, 1] > 0.9
        a, _ = _blobs(64, np.random.default_rng(2))
        b, _ = _blobs(64, np.random.default_rng(3))
        rebuilt = masked_reconstruction_loss(model(a, b), b, None)
        copied = masked_reconstruction_loss(a, b, None)
    assert rebuilt < 0.3 * copied, (rebuilt.item(), copied.item())  # a trained model reconstructs far better
