"""Mask sources for videos without the simulator's masks: skin colour and MediaPipe."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.perception.masks import MediaPipeHandMasks, SkinColourMasks, human_mask_source
from viptl.perception.training import TransporterTraining

SKIN = (224, 172, 140)  # a light skin tone (RGB)


def _frames() -> np.ndarray:
    frames = np.zeros((3, 48, 48, 3), dtype=np.uint8)
    frames[:] = (40, 90, 200)  # a blue cloth-like background
    frames[:, 10:20, 30:44] = (60, 160, 60)  # a green object: not skin
    frames[:, 36:46, 30:44] = (128, 128, 128)  # a grey one
    for i in range(3):
        frames[i, 20:32, 4 + 6 * i : 16 + 6 * i] = SKIN  # a hand that moves right
    return frames


def test_skin_masks_find_the_hand_and_nothing_else():
    frames = _frames()
    masks = SkinColourMasks(dilate_px=0)(frames)
    assert masks.shape == frames.shape[:3] and masks.dtype == bool
    for i in range(3):
        expected = np.zeros((48, 48), dtype=bool)
        expected[20:32, 4 + 6 * i : 16 + 6 * i] = True
        np.testing.assert_array_equal(masks[i], expected)


def test_skin_masks_dilate_and_drop_specks():
    frames = _frames()
    frames[:, 2, 2] = SKIN  # one skin-coloured pixel: noise
    plain = SkinColourMasks(dilate_px=0)(frames)
    grown = SkinColourMasks(dilate_px=2)(frames)
    assert not plain[:, 2, 2].any()
    assert grown.sum() > plain.sum() and np.all(grown[plain])
    assert grown[0, 18, 10] and not plain[0, 18, 10]  # two pixels above the hand


def test_mediapipe_needs_a_model_file(tmp_path):
    with pytest.raises(ValueError, match="hand_model_path"):
        MediaPipeHandMasks(None)
    with pytest.raises(FileNotFoundError, match="no such file"):
        MediaPipeHandMasks(tmp_path / "hand_landmarker.task")


def test_mask_source_names():
    assert human_mask_source("recorded") is None
    assert isinstance(human_mask_source("skin"), SkinColourMasks)
    with pytest.raises(ValueError, match="recorded"):
        human_mask_source("depth")


def test_training_uses_skin_masks_for_human_play_without_masks():
    from viptl.core.types import Video
    from viptl.data.play import PlayData

    frames = _frames()
    play = PlayData(video=Video(frames=frames, fps=10.0), embodiment="human", episode=np.zeros(3, dtype=int))
    with pytest.raises(ValueError, match="human_masks=skin"):
        TransporterTraining(image_size=48, embodiments=["human"]).sampler([play])
    sampler = TransporterTraining(image_size=48, embodiments=["human"], human_masks="skin").sampler([play])
    assert sampler.masks is not None and sampler.masks[:, 20:32].any() and not sampler.masks[:, :5].any()
    with pytest.raises(ValueError, match="hand_model_path"):
        TransporterTraining(human_masks="mediapipe")
