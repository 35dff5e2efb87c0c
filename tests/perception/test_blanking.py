"""Blanking the agents out of the keypoint model's input (perception.blank_agents): the background
estimate, the painting, the sampler, training and inference, and a file demo's hand masks."""

import viptl  # noqa: F401  (sets MUJOCO_GL before anything imports mujoco)

import numpy as np
import pytest
import torch

from viptl.data.play import PlayData
from viptl.perception.blanking import background_image, blank, check_mode, fill_image
from viptl.perception.detector import KeypointDetector
from viptl.perception.training import FramePairSampler, TransporterTraining
from viptl.core.types import Video

pytestmark = pytest.mark.usefixtures("one_torch_thread")

SIZE = 16


def _scene(n: int, seed: int, agent_colour=(40, 220, 60)):
    """A fixed two-tone table, a red square gliding on it, and an 'agent' block wandering over it (masked)."""
    rng = np.random.default_rng(seed)
    table = np.empty((SIZE, SIZE, 3), np.uint8)
    table[:, : SIZE // 2] = (90, 90, 110)
    table[:, SIZE // 2 :] = (120, 100, 80)
    frames = np.repeat(table[None], n, axis=0)
    masks = np.zeros((n, SIZE, SIZE), bool)
    for i in range(n):
        x, y = 4 + (i % 8), 6
        frames[i, y : y + 3, x : x + 3] = (230, 40, 40)
        ax, ay = rng.integers(0, SIZE - 4, size=2)
        frames[i, ay : ay + 4, ax : ax + 4] = agent_colour
        masks[i, ay : ay + 4, ax : ax + 4] = True
    return frames, masks, table


def test_background_is_the_table_under_the_agent():
    frames, masks, table = _scene(60, seed=0)
    background = background_image(frames, masks)
    assert background.shape == (SIZE, SIZE, 3) and background.dtype == np.uint8
    # The square covers its row only part of the time, so the median there is the table too.
    np.testing.assert_array_equal(background, table)
    # Without the masks the agent's colour would leak in nowhere either (it is rarely at one
    # pixel), but a pixel the agent covers in every frame has no seen colour: it takes the
    # median of the unmasked pixels.
    masks[:, 0, 0] = True
    background = background_image(frames, masks)
    seen = frames[~masks].astype(np.float32)
    np.testing.assert_array_equal(background[0, 0], np.rint(np.median(seen, axis=0)).astype(np.uint8))
    # A subsample of frames gives the same background away from the square's rows (the table is static).
    np.testing.assert_array_equal(background_image(frames, masks, max_frames=20)[10:], table[10:])


def test_background_errors():
    frames, masks, _ = _scene(4, seed=0)
    with pytest.raises(ValueError, match="Need frames"):
        background_image(frames, masks[:, :8])
    with pytest.raises(ValueError, match="No play frames"):
        background_image(frames[:0], masks[:0])
    with pytest.raises(ValueError, match="no background"):
        background_image(frames, np.ones_like(masks))


def test_blank_replaces_exactly_the_masked_pixels():
    images = torch.rand(5, 3, SIZE, SIZE)
    masks = torch.rand(5, SIZE, SIZE) < 0.3
    fill = torch.rand(3, SIZE, SIZE)
    out = blank(images, masks, fill)
    m = masks[:, None].expand_as(images)
    torch.testing.assert_close(out[m], fill[None].expand_as(images)[m])
    torch.testing.assert_close(out[~m], images[~m])
    with pytest.raises(ValueError, match="do not match"):
        blank(images, masks[:, :4], fill)


def test_fill_images_and_modes():
    assert fill_image("none", None, SIZE) is None
    torch.testing.assert_close(fill_image("gray", None, SIZE), torch.full((3, SIZE, SIZE), 0.5))
    _, _, table = _scene(1, seed=0)
    fill = fill_image("background", table, SIZE)
    assert fill.shape == (3, SIZE, SIZE)
    torch.testing.assert_close(fill[:, 2, 3], torch.tensor(table[2, 3], dtype=torch.float32) / 255)
    with pytest.raises(ValueError, match="background image"):
        fill_image("background", None, SIZE)
    with pytest.raises(ValueError, match="must be one of"):
        check_mode("blur")


def test_sampler_paints_each_image_with_its_own_agent_and_keeps_the_pairs():
    frames, masks, table = _scene(40, seed=1)
    episode = np.r_[np.zeros(20, int), np.ones(20, int)]
    fill = fill_image("background", table, SIZE)
    plain = FramePairSampler(frames, masks, episode, max_offset=3)
    painted = FramePairSampler(frames, masks, episode, max_offset=3, fill=fill)
    s0, t0, m0 = plain.sample(64, np.random.default_rng(5))
    s1, t1, m1 = painted.sample(64, np.random.default_rng(5))
    torch.testing.assert_close(m1, m0)  # the loss mask is the pair's union, as without painting
    table_image = torch.from_numpy(table).permute(2, 0, 1).float() / 255
    for before, after in ((s0, s1), (t0, t1)):
        # The agent (green) is gone from every image, and only its pixels changed.
        green = (after[:, 1] > 0.8) & (after[:, 0] < 0.2)
        assert not green.any()
        changed = (before != after).any(dim=1)
        assert changed.any() and bool((changed <= m0).all())
        torch.testing.assert_close(after[changed[:, None].expand_as(after)],
                                   table_image[None].expand_as(after)[changed[:, None].expand_as(after)])


def test_sampler_and_training_refuse_blanking_without_masks():
    frames, masks, _ = _scene(4, seed=0)
    with pytest.raises(ValueError, match="needs their masks"):
        FramePairSampler(frames, None, np.zeros(4), max_offset=1, fill=torch.zeros(3, SIZE, SIZE))
    with pytest.raises(ValueError, match="needs perception.mask_agents=true"):
        TransporterTraining(mask_agents=False, blank_agents="gray")
    with pytest.raises(ValueError, match="must be one of"):
        TransporterTraining(blank_agents="yes")


@pytest.fixture(scope="module")
def blanked():
    frames, masks, _ = _scene(48, seed=2)
    play = PlayData(video=Video(frames=frames, fps=10.0, agent_masks=masks), embodiment="human",
                    episode=np.r_[np.zeros(24, int), np.ones(24, int)])
    training = TransporterTraining(n_keypoints=2, image_size=SIZE, steps=20, batch_size=8, max_offset_s=0.5,
                                   embodiments=["human"], blank_agents="background", seed=0)
    return training.train([play], progress=False)[0], frames, masks


def test_a_blanking_model_does_not_see_the_agent(blanked):
    detector, frames, masks = blanked
    assert detector.needs_masks
    # The same scene with an agent of another colour (a robot instead of a hand) reads the same.
    other, _, _ = _scene(48, seed=2, agent_colour=(200, 200, 200))
    np.testing.assert_allclose(detector(other, masks), detector(frames, masks), atol=1e-6)
    # A model that does not blank sees the difference.
    plain = KeypointDetector(detector.model, SIZE)
    assert not plain.needs_masks
    assert np.abs(plain(other) - plain(frames)).max() > 1e-4
    # Masks at another resolution are resized with the frames (any agent pixel masks the model's pixel).
    big = np.repeat(np.repeat(frames, 2, axis=1), 2, axis=2)
    big_masks = np.repeat(np.repeat(masks, 2, axis=1), 2, axis=2)
    np.testing.assert_allclose(detector(big, big_masks), detector(frames, masks), atol=1e-6)


def test_a_blanking_model_needs_masks_and_keeps_its_fill(blanked, tmp_path):
    detector, frames, masks = blanked
    with pytest.raises(ValueError, match="needs the frames' agent masks"):
        detector(frames)
    with pytest.raises(ValueError, match="do not match the frames"):
        detector(frames, masks[:3])
    path = tmp_path / "model.pt"
    detector.save(path)
    loaded = KeypointDetector.load(path)
    assert loaded.needs_masks
    torch.testing.assert_close(loaded.fill, detector.fill.cpu())
    np.testing.assert_array_equal(loaded(frames, masks), detector(frames, masks))
    with pytest.raises(ValueError, match="fill must be"):
        KeypointDetector(detector.model, SIZE, fill=torch.zeros(3, 4, 4))
