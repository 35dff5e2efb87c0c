"""The video-classifier objective (the paper's "20BN" baseline): how alike a video model finds the two videos.

Value = cos(f(V_H), f(V_R)), the cosine similarity between the features of the human demo video
V_H and of the robot's execution video V_R, in [-1, 1] (1: the classifier sees the same thing).
f is a video classifier fine-tuned on Something-Something-V2 (the 20BN data set), VideoMAE or
TimeSformer through Hugging Face ``transformers``, read from a local folder (nothing is
downloaded at run time). f(V) = the model's last hidden layer (``last_hidden_state``), mean over
its tokens, then mean over the video's clips.

Clips: the video is subsampled uniformly into ``n_clips * num_frames`` frames (indices
``rint(linspace(0, F - 1, n_clips * num_frames))``), split in order into ``n_clips``
consecutive clips of the model's ``num_frames`` frames each: the clips cover the whole video,
first frame to last, without overlapping, and each clip's frames are evenly spaced over its
window. A video with fewer frames than that repeats frames (the rounding of the indices).
Each frame is resized to the model's ``image_size`` (non-square frames are squashed, not
cropped), scaled to [0, 1] and normalised with the ImageNet mean and standard deviation, or the
``image_mean`` / ``image_std`` of the folder's ``preprocessor_config.json`` when it has one.

The checkpoint is one of (fetched once, on a machine with network)::

    hf download MCG-NJU/videomae-base-finetuned-ssv2 --local-dir <dir>
    hf download facebook/timesformer-base-finetuned-ssv2 --local-dir <dir>

(``huggingface-cli download ...`` with an older huggingface_hub; the CLI is ``hf`` from 1.0), then
``objective.model_dir=<dir>``. Needs the ``twentybn`` extra (``pip install -e ".[twentybn]"``).
"""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import cv2
import numpy as np

from viptl.core.types import Rollout
from viptl.data.demo import Demo
from viptl.objectives.base import Objective
from viptl.tasks.base import Task

#: ``model_type`` of the saved config -> the ``transformers`` class that loads it.
SUPPORTED_MODELS = {"videomae": "VideoMAEModel", "timesformer": "TimesformerModel"}
#: Checkpoints fine-tuned on Something-Something-V2, by the class that loads them.
CHECKPOINTS = {
    "videomae": "MCG-NJU/videomae-base-finetuned-ssv2",
    "timesformer": "facebook/timesformer-base-finetuned-ssv2",
}
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)

_HOW_TO_FETCH = (
    f"Fetch a Something-Something-V2 video classifier once, on a machine with network: "
    f"`hf download {CHECKPOINTS['videomae']} --local-dir <dir>` (VideoMAE) or "
    f"`hf download {CHECKPOINTS['timesformer']} --local-dir <dir>` (TimeSformer) "
    f"(`huggingface-cli download ...` with an older huggingface_hub; "
    f"or `<Class>.from_pretrained(name).save_pretrained(<dir>)`), "
    f"then set objective.model_dir=<dir>."
)


def check_model_dir(model_dir: str | Path | None) -> None:
    """Raise a clear error unless ``model_dir`` holds a model that the objective can load.

    Cheap (reads ``config.json``; imports neither torch nor transformers), so an experiment can
    call it at start-up, before anything is simulated.

    Raises:
        ValueError: ``model_dir`` is not set (the message says which checkpoint to fetch, how,
            and that ``objective.model_dir`` is the key), or its config is not a VideoMAE or
            TimeSformer model.
        FileNotFoundError: the folder or its ``config.json`` does not exist.
        ImportError: ``transformers`` is not installed.
    """
    if model_dir is None or not str(model_dir).strip():
        raise ValueError(
            f"objective=twentybn needs a local video classifier: objective.model_dir is not set. {_HOW_TO_FETCH}"
        )
    folder = Path(model_dir).expanduser()
    if not folder.is_dir():
        raise FileNotFoundError(f"objective.model_dir={model_dir}: no such folder. {_HOW_TO_FETCH}")
    config_file = folder / "config.json"
    if not config_file.is_file():
        raise FileNotFoundError(
            f"objective.model_dir={model_dir} has no config.json: not a saved Hugging Face model. {_HOW_TO_FETCH}"
        )
    try:
        model_type = json.loads(config_file.read_text()).get("model_type")
    except (OSError, ValueError, AttributeError) as e:
        raise ValueError(f"objective.model_dir={model_dir}: config.json cannot be read ({e}).") from e
    _check_model_type(model_type, model_dir)
    if importlib.util.find_spec("transformers") is None:
        raise ImportError('objective=twentybn needs transformers: pip install -e ".[twentybn]"')


def _check_model_type(model_type, model_dir) -> None:
    if model_type not in SUPPORTED_MODELS:
        raise ValueError(
            f"objective.model_dir={model_dir} holds a model of type {model_type!r}; the twentybn objective supports "
            f"{' and '.join(repr(t) for t in SUPPORTED_MODELS)} (VideoMAE, TimeSformer)."
        )


def clip_indices(n_frames: int, num_frames: int, n_clips: int) -> np.ndarray:
    """(n_clips, num_frames) frame indices: the video subsampled uniformly, split into consecutive clips.

    See the module docstring; a video shorter than ``n_clips * num_frames`` frames repeats frames.
    """
    if n_frames < 1:
        raise ValueError("A video with no frames has no features.")
    if num_frames < 1 or n_clips < 1:
        raise ValueError(f"Need at least one clip of one frame, got n_clips={n_clips}, num_frames={num_frames}.")
    return np.rint(np.linspace(0.0, n_frames - 1, n_clips * num_frames)).astype(int).reshape(n_clips, num_frames)


def _load_model(model_dir: str, device: str):
    """The model of ``model_dir`` (VideoMAEModel or TimesformerModel, by its config's model_type), in eval mode."""
    import transformers

    config = transformers.AutoConfig.from_pretrained(model_dir, local_files_only=True)
    _check_model_type(getattr(config, "model_type", None), model_dir)
    model_class = getattr(transformers, SUPPORTED_MODELS[config.model_type])
    # A classification checkpoint (e.g. *ForVideoClassification) loads into the bare model; its head's
    # weights go unused (transformers lists them as UNEXPECTED in its load report).
    bars = transformers.utils.logging.is_progress_bar_enabled()
    transformers.utils.logging.disable_progress_bar()
    try:
        model = model_class.from_pretrained(model_dir, config=config, local_files_only=True)
    finally:
        if bars:
            transformers.utils.logging.enable_progress_bar()
    return model.float().to(device).eval()


def _normalisation(model_dir: str) -> tuple[np.ndarray, np.ndarray]:
    """(mean, std) (3,) of the pixels: the folder's preprocessor_config.json if it gives them, else ImageNet's."""
    mean, std = IMAGENET_MEAN, IMAGENET_STD
    file = Path(model_dir) / "preprocessor_config.json"
    if file.is_file():
        saved = json.loads(file.read_text())
        if saved.get("image_mean") is not None and saved.get("image_std") is not None:
            mean, std = saved["image_mean"], saved["image_std"]
    mean, std = np.asarray(mean, dtype=np.float32).reshape(-1), np.asarray(std, dtype=np.float32).reshape(-1)
    if mean.shape != (3,) or std.shape != (3,) or np.any(std <= 0):
        raise ValueError(f"{file}: image_mean and image_std must be 3 values (std > 0), got {mean} and {std}.")
    return mean, std


class VideoClassifierObjective(Objective):
    """Value = cosine similarity of a video classifier's features of the demo and of the execution (20BN baseline).

    See the module docstring for the features and how the clips are sampled. The demo's features
    are computed once, here.

    Args:
        task: the task (unused; the interface's).
        demo: the human demonstration video.
        keypoints: unused (the interface's run-time argument).
        n_rep: unused (the interface's run-time argument).
        model_dir: local folder of a Hugging Face VideoMAE or TimeSformer model (``config.json``
            with model_type "videomae" or "timesformer", and its weights), e.g.
            MCG-NJU/videomae-base-finetuned-ssv2 or facebook/timesformer-base-finetuned-ssv2
            saved there; required.
        n_clips: clips of the model's ``num_frames`` frames each that a video's features average.
        device: torch device that runs the model ("cpu", "cuda", ...).
    """

    @staticmethod
    def check_config(section) -> None:
        """Refuse a config without a loadable model before the run simulates anything (see :func:`check_model_dir`)."""
        check_model_dir(section.get("model_dir"))

    def __init__(
        self,
        task: Task,
        demo: Demo,
        keypoints=None,
        n_rep: int | None = None,
        model_dir: str | None = None,
        n_clips: int = 4,
        device: str = "cpu",
    ) -> None:
        check_model_dir(model_dir)
        if n_clips < 1:
            raise ValueError(f"objective.n_clips must be >= 1, got {n_clips}.")
        if demo is None:
            raise ValueError("The twentybn objective needs the demo video.")
        self.task = task
        self.model_dir = str(Path(model_dir).expanduser())
        self.n_clips = int(n_clips)
        self.device = device
        self.model = _load_model(self.model_dir, device)
        size = self.model.config.image_size
        self.image_size = (int(size), int(size)) if np.isscalar(size) else (int(size[0]), int(size[1]))  # (H, W)
        self.num_frames = int(self.model.config.num_frames)
        self.mean, self.std = _normalisation(self.model_dir)
        self.demo_features = self.features(demo.video.frames)

    def _pixels(self, frames: np.ndarray) -> np.ndarray:
        """(n_clips, num_frames, 3, H, W) float32 model input of frames (F, h, w, 3) uint8 RGB."""
        frames = np.asarray(frames)
        if frames.ndim != 4 or frames.shape[-1] != 3:
            raise ValueError(f"Video frames must be (F, H, W, 3) RGB, got {frames.shape}.")
        idx = clip_indices(len(frames), self.num_frames, self.n_clips)
        h, w = self.image_size
        resized = {}
        for i in np.unique(idx):
            frame = frames[i]
            shrink = frame.shape[0] >= h and frame.shape[1] >= w
            resized[i] = cv2.resize(frame, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        x = np.stack([resized[i] for i in idx.reshape(-1)]).astype(np.float32) / 255.0  # (n_clips * T, H, W, 3)
        x = (x - self.mean) / self.std
        return x.reshape(self.n_clips, self.num_frames, h, w, 3).transpose(0, 1, 4, 2, 3)

    def features(self, frames: np.ndarray) -> np.ndarray:
        """f(V) (hidden_size,) float64: last hidden layer, mean over tokens, then over clips."""
        import torch

        pixels = torch.from_numpy(np.ascontiguousarray(self._pixels(frames))).to(self.device)
        with torch.inference_mode():
            hidden = self.model(pixel_values=pixels).last_hidden_state  # (n_clips, tokens, hidden)
            return hidden.mean(dim=1).mean(dim=0).double().cpu().numpy()

    def __call__(self, rollout: Rollout) -> float:
        if rollout.frames is None or len(rollout.frames) == 0:
            raise ValueError("The twentybn objective needs the execution's frames: set backend.render=true.")
        robot = self.features(rollout.frames)
        norms = np.linalg.norm(self.demo_features) * np.linalg.norm(robot)
        if not norms > 0:
            return 0.0
        return float(np.clip(self.demo_features @ robot / norms, -1.0, 1.0))
