"""The video-classifier (twentybn) objective: clip sampling, the model folder's checks, the value, the config."""

import json
import subprocess
import sys

import numpy as np
import pytest

import viptl  # noqa: F401  (sets MUJOCO_GL before anything imports mujoco)
from tests.conftest import ROOT, compose_config
from viptl.core.types import Rollout, Video
from viptl.data.demo import Demo
from viptl.objectives.twentybn import CHECKPOINTS, VideoClassifierObjective, check_model_dir, clip_indices
from viptl.tasks.wiping import WipingTask

pytest.importorskip("transformers")

# ---------------------------------------------------------------------------------- clip_indices


def test_clip_indices_cover_the_video_in_consecutive_clips():
    idx = clip_indices(40, 4, 3)
    assert idx.shape == (3, 4) and np.issubdtype(idx.dtype, np.integer)
    assert idx[0, 0] == 0 and idx[-1, -1] == 39
    assert np.all(np.diff(idx.reshape(-1)) > 0)  # in order, no frame twice when the video is long enough
    np.testing.assert_array_equal(clip_indices(8, 4, 2), [[0, 1, 2, 3], [4, 5, 6, 7]])


def test_clip_indices_repeat_frames_of_a_short_video():
    idx = clip_indices(3, 4, 2)
    assert idx.shape == (2, 4) and set(idx.reshape(-1)) == {0, 1, 2}
    assert np.all(np.diff(idx.reshape(-1)) >= 0)
    np.testing.assert_array_equal(clip_indices(1, 4, 1), [[0, 0, 0, 0]])
    with pytest.raises(ValueError, match="no frames"):
        clip_indices(0, 4, 1)


# ------------------------------------------------------------------------------ tiny saved models


def _tiny_videomae():
    from transformers import VideoMAEConfig, VideoMAEModel

    config = VideoMAEConfig(
        image_size=32,
        patch_size=8,
        num_channels=3,
        num_frames=4,
        tubelet_size=2,
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=64,
        use_mean_pooling=True,
    )
    return VideoMAEModel(config)


def _tiny_timesformer():
    from transformers import TimesformerConfig, TimesformerModel

    config = TimesformerConfig(
        image_size=32,
        patch_size=8,
        num_channels=3,
        num_frames=4,
        hidden_size=32,
        num_hidden_layers=1,
        num_attention_heads=2,
        intermediate_size=64,
    )
    return TimesformerModel(config)


def save_tiny_model(folder, kind: str = "videomae"):
    """Save a tiny randomly initialised VideoMAE or TimeSformer (seed 0) to ``folder``; returns it
    (for objective.model_dir)."""
    import torch

    torch.manual_seed(0)
    {"videomae": _tiny_videomae, "timesformer": _tiny_timesformer}[kind]().save_pretrained(folder)
    return folder


@pytest.fixture(scope="module", params=["videomae", "timesformer"])
def model_dir(request, tmp_path_factory):
    return save_tiny_model(tmp_path_factory.mktemp(request.param), request.param)


def _video(seed: int, n_frames: int = 12, size: int = 96) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (n_frames, size, size, 3), dtype=np.uint8)


def _demo(frames: np.ndarray) -> Demo:
    return Demo(video=Video(frames=frames, fps=10.0), source="test")


def _rollout(frames: np.ndarray) -> Rollout:
    f = len(frames)
    return Rollout(
        ee_positions=np.zeros((5, 3)),
        dt=0.1,
        frames=frames,
        agent_masks=np.zeros(frames.shape[:3], dtype=bool),
        frame_times=np.arange(f) / 10.0,
    )


def _objective(model_dir, frames, **kwargs) -> VideoClassifierObjective:
    return VideoClassifierObjective(
        task=WipingTask(), demo=_demo(frames), keypoints=None, n_rep=None, model_dir=str(model_dir), **kwargs
    )


# ------------------------------------------------------------------------------------ the value


def test_identical_videos_score_one_and_a_different_video_less(model_dir, one_torch_thread):
    demo = _video(0)
    objective = _objective(model_dir, demo)
    assert objective.demo_features.shape == (32,)
    assert objective(_rollout(demo.copy())) == pytest.approx(1.0, abs=1e-5)
    other = objective(_rollout(_video(1, n_frames=20)))
    assert -1.0 <= other < 1.0 - 1e-6
    assert objective(_rollout(np.zeros_like(demo))) < other  # a black video is further from the demo than other noise
    # A short video (fewer frames than a clip) repeats frames; the value stays a cosine.
    short = objective(_rollout(_video(2, n_frames=2)))
    assert -1.0 <= short <= 1.0


def test_a_classification_checkpoint_loads_into_the_bare_model(tmp_path, one_torch_thread):
    """The SSv2 checkpoints are *ForVideoClassification models: their backbone's weights must load, the head is
    dropped."""
    import torch
    from transformers import TimesformerForVideoClassification, VideoMAEForVideoClassification

    for build, head_class, prefix in (
        (_tiny_videomae, VideoMAEForVideoClassification, "videomae"),
        (_tiny_timesformer, TimesformerForVideoClassification, "timesformer"),
    ):
        torch.manual_seed(0)
        config = build().config
        config.num_labels = 5
        classifier = head_class(config)
        classifier.save_pretrained(tmp_path / prefix)
        objective = _objective(tmp_path / prefix, _video(0), n_clips=1)
        assert (
            type(objective.model).__name__ == {"videomae": "VideoMAEModel", "timesformer": "TimesformerModel"}[prefix]
        )
        saved, loaded = getattr(classifier, prefix).state_dict(), objective.model.state_dict()
        assert set(saved) == set(loaded) and all(torch.equal(saved[k], loaded[k]) for k in saved)


def test_the_folder_preprocessor_normalisation_is_used(model_dir, tmp_path, one_torch_thread):
    import shutil

    folder = tmp_path / "with_preprocessor"
    shutil.copytree(model_dir, folder)
    (folder / "preprocessor_config.json").write_text(
        json.dumps({"image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5]})
    )
    objective = _objective(folder, _video(0), n_clips=2)
    np.testing.assert_allclose(objective.mean, 0.5)
    np.testing.assert_allclose(objective.std, 0.5)
    assert objective._pixels(_video(0)).shape == (2, 4, 3, 32, 32)
    np.testing.assert_allclose(_objective(model_dir, _video(0), n_clips=1).mean, [0.485, 0.456, 0.406])


def test_rollout_without_frames_is_refused(model_dir, one_torch_thread):
    objective = _objective(model_dir, _video(0), n_clips=1)
    with pytest.raises(ValueError, match="backend.render=true"):
        objective(_rollout(np.zeros((0, 96, 96, 3), dtype=np.uint8)))


# ---------------------------------------------------------------------------- the folder's checks


@pytest.mark.parametrize("model_dir", [None, "", "  "])
def test_an_unset_model_dir_says_what_to_fetch_and_which_key_to_set(model_dir):
    with pytest.raises(ValueError, match="objective.model_dir") as error:
        check_model_dir(model_dir)
    message = str(error.value)
    assert CHECKPOINTS["videomae"] in message and CHECKPOINTS["timesformer"] in message
    assert "hf download" in message and "--local-dir" in message and "save_pretrained" in message
    with pytest.raises(ValueError, match="objective.model_dir"):
        VideoClassifierObjective(task=None, demo=_demo(_video(0)), keypoints=None, n_rep=None, model_dir=model_dir)


def test_a_missing_folder_or_config_is_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such folder"):
        check_model_dir(tmp_path / "absent")
    with pytest.raises(FileNotFoundError, match="no config.json"):
        check_model_dir(tmp_path)


def test_without_transformers_the_check_says_what_to_install(tmp_path, monkeypatch):
    import importlib.util

    (tmp_path / "config.json").write_text(json.dumps({"model_type": "videomae"}))
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "transformers" else find_spec(name, *a)
    )
    with pytest.raises(ImportError, match=r'pip install -e "\.\[twentybn\]"'):
        check_model_dir(tmp_path)


def test_an_unsupported_model_type_is_refused(tmp_path):
    from transformers import BertConfig, BertModel

    BertModel(
        BertConfig(hidden_size=8, num_hidden_layers=1, num_attention_heads=2, intermediate_size=16, vocab_size=16)
    ).save_pretrained(tmp_path)
    for build in (lambda: check_model_dir(tmp_path), lambda: _objective(tmp_path, _video(0))):
        with pytest.raises(ValueError, match="'bert'.*'videomae' and 'timesformer'"):
            build()


def test_the_check_does_not_import_transformers(tmp_path):
    (tmp_path / "config.json").write_text(json.dumps({"model_type": "videomae"}))
    code = (
        "import sys; from viptl.objectives.twentybn import check_model_dir; "
        f"check_model_dir({str(tmp_path)!r}); "
        "print('transformers' in sys.modules)"
    )
    result = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "False"


# ------------------------------------------------------------------------------------- the config


def test_the_option_composes_with_a_model_dir_and_refuses_misspelt_keys():
    from hydra.errors import ConfigCompositionException

    cfg = compose_config(["objective=twentybn", "objective.model_dir=/x"])
    assert cfg.objective._target_ == "viptl.objectives.twentybn.VideoClassifierObjective"
    assert cfg.objective.model_dir == "/x" and cfg.objective.n_clips == 4 and cfg.objective.device == "cpu"
    assert compose_config(["objective=twentybn"]).objective.model_dir is None
    for bad in ("objective.model_dri=/x", "objective.n_clips=many"):
        with pytest.raises(ConfigCompositionException):
            compose_config(["objective=twentybn", bad])


def test_run_py_without_a_model_dir_refuses_and_says_what_to_fetch(tmp_path):
    """Refused at start-up with the check's message: before the demo is made or anything is written."""
    overrides = [
        "task.n_periods=2",
        "task.period_s=0.5",
        "backend.image_size=32",
        "backend.fps=10",
        "demo.n_periods=2",
        "periodicity.min_period_frames=3",
    ]
    result = subprocess.run(
        [
            sys.executable,
            "run.py",
            "objective=twentybn",
            *overrides,
            f"paths.cache_dir={tmp_path / 'cache'}",
            f"hydra.run.dir={tmp_path / 'run'}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode != 0
    output = result.stderr + result.stdout
    assert "objective.model_dir" in output and CHECKPOINTS["videomae"] in output
    assert not (tmp_path / "run" / "trials.csv").exists() and not (tmp_path / "cache").exists()
