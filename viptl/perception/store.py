"""The experiment's keypoint model: trained once on the play data and shared through the cache.

The model's cache key is made of everything that determines it: the play data's own key
material (task, backend, play config; both embodiments) and the perception config. Every seed
and optimizer of a sweep therefore shares one model, a changed perception setting trains a new
one, and concurrent jobs wait for the one that is training (see :mod:`viptl.cache`).
"""

from __future__ import annotations

import json
import logging

import numpy as np

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from viptl.cache import ArtifactCache
from viptl.data.store import load_play
from viptl.perception.detector import KeypointDetector
from viptl.tasks.base import Task

log = logging.getLogger(__name__)


def keypoint_model_spec(cfg: DictConfig) -> dict:
    """What the keypoint model of ``cfg`` depends on (JSON-serialisable)."""
    spec = {k: OmegaConf.to_container(cfg[k], resolve=True) for k in ("task", "backend", "play", "perception")}
    spec["perception"].pop("threads", None)  # how fast it trains, not what it learns
    return spec


def load_keypoint_detector(cfg: DictConfig, task: Task) -> KeypointDetector:
    """The keypoint model of ``cfg.perception`` for ``task``: loaded from the cache or trained on play data."""
    training = instantiate(cfg.perception)
    cache = ArtifactCache(cfg.paths.cache_dir)

    def build(tmp):
        play = [load_play(cfg, task, embodiment) for embodiment in training.embodiments]
        log.info(
            "keypoint model: training %d keypoints at %d px for %d steps on %s play (%s frames)",
            training.n_keypoints, training.image_size, training.steps, "+".join(training.embodiments),
            "+".join(str(len(p.video)) for p in play),
        )
        detector, report = training.train(play)
        detector.save(tmp)
        report_path = cache.path("keypoints", keypoint_model_spec(cfg), suffix=".training.json")
        report_path.write_text(json.dumps(
            {"seconds": report.seconds, "steps": report.steps, "first_loss": report.first_loss, "final_loss": report.final_loss},
            indent=2,
        ))
        log.info("keypoint model: trained in %.0f s, loss %.5f -> %.5f", report.seconds, report.first_loss, report.final_loss)

    path = cache.get_or_create("keypoints", keypoint_model_spec(cfg), build, suffix=".pt")
    return KeypointDetector.load(path)


def load_play_keypoints(cfg: DictConfig, task: Task, embodiment: str, detector: KeypointDetector) -> np.ndarray:
    """(F, K, 2) keypoints in [0, 1] of every frame of ``embodiment``'s play, computed once and cached.

    ``detector`` must be the model of ``cfg`` (:func:`load_keypoint_detector`): the cache key is
    that model's key plus the embodiment.
    """
    spec = {**keypoint_model_spec(cfg), "embodiment": embodiment}

    def build(tmp):
        keypoints = detector(load_play(cfg, task, embodiment).video.frames)
        with open(tmp, "wb") as f:
            np.save(f, keypoints.astype(np.float32))

    return np.load(ArtifactCache(cfg.paths.cache_dir).get_or_create("play_keypoints", spec, build, suffix=".npy"))


class KeypointModelSource:
    """Loads (or trains) the keypoint model on first use, so objectives that never need it cost nothing."""

    def __init__(self, cfg: DictConfig, task: Task) -> None:
        self._cfg = cfg
        self._task = task
        self._detector: KeypointDetector | None = None

    def get(self) -> KeypointDetector:
        if self._detector is None:
            self._detector = load_keypoint_detector(self._cfg, self._task)
        return self._detector

    @property
    def path(self) -> str | None:
        """The cached model file, once it has been loaded (None before)."""
        if self._detector is None:
            return None
        return str(ArtifactCache(self._cfg.paths.cache_dir).path("keypoints", keypoint_model_spec(self._cfg), suffix=".pt"))
