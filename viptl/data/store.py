"""The experiment's data, built from the config and shared through the artefact cache.

Play data and generated demos depend only on the task, the backend, the embodiment and their
own config, never on the seed or the optimizer, so every job of a sweep reuses one copy.
"""

from __future__ import annotations

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from viptl.cache import ArtifactCache
from viptl.data.demo import Demo
from viptl.data.play import PlayData
from viptl.tasks.base import Task


def _spec(cfg: DictConfig, *keys: str) -> dict:
    return {k: OmegaConf.to_container(cfg[k], resolve=True) for k in keys}


DEMO_FORMAT = 2
"""Version of the cached demo's contents (2: the starting phase is stored, for tau_E); older files are not read."""


def load_demo(cfg: DictConfig, task: Task) -> Demo:
    """The human demonstration of ``cfg.demo``: read from ``demo.path``, or generated once and cached."""
    source = instantiate(cfg.demo)
    backend_factory = instantiate(cfg.backend)
    if source.path:
        return source.load(task, backend_factory, image_size=cfg.backend.image_size)
    spec = {**_spec(cfg, "task", "backend", "demo"), "format": DEMO_FORMAT}
    cache = ArtifactCache(cfg.paths.cache_dir)
    path = cache.get_or_create("demo", spec, lambda tmp: source.load(task, backend_factory, cfg.backend.image_size).save(tmp))
    return Demo.load(path)


def load_play(cfg: DictConfig, task: Task, embodiment: str) -> PlayData:
    """Play data of ``embodiment`` ("robot" or "human") for ``cfg.play``, generated once and cached."""
    play = instantiate(cfg.play)
    backend_factory = instantiate(cfg.backend)
    cache = ArtifactCache(cfg.paths.cache_dir)
    path = cache.get_or_create("play", _play_spec(cfg, embodiment), lambda tmp: play.generate(task, backend_factory, embodiment).save(tmp))
    return PlayData.load(path)


def cached_play(cfg: DictConfig, embodiment: str) -> PlayData | None:
    """The play data :func:`load_play` would return if it is in the cache already, else None (never generates)."""
    path = ArtifactCache(cfg.paths.cache_dir).path("play", _play_spec(cfg, embodiment))
    return PlayData.load(path) if path.exists() else None


def _play_spec(cfg: DictConfig, embodiment: str) -> dict:
    return {**_spec(cfg, "task", "backend", "play"), "embodiment": embodiment}
