"""What every cached artefact is made of: the specs its cache key is the hash of.

Each artefact is keyed by exactly its inputs, so that a change rebuilds what it feeds and
nothing else::

    scene           <- the task's simulated scene: its MJCF fragments, home and workspace
    demo            <- scene, backend settings, the demonstrator's reference motion, demo settings
    play[e]         <- scene, the task's play box, backend settings, play settings, embodiment e
    keypoint model  <- play[e] of the embodiments it trains on, perception settings
    play keypoints  <- keypoint model, play[robot]
    model selection <- the candidate keypoint models (perception.seed, seed + 1, ...), play[robot]
    regressor       <- play keypoints of each robot play set, the network's fit settings

Every setting of a section enters its artefact's key as it is, but for these:

* the backend settings each artefact sets itself (:data:`BACKEND_RUNTIME_KEYS`);
* ``demo.path``: a demo read from a file is never cached;
* ``perception.device`` (:data:`PERCEPTION_RUNTIME_KEYS`): another device trains another draw of
  the same model, through its round-off, and a model trained on a GPU is reused on a CPU;
* ``perception.candidates`` (:data:`PERCEPTION_SELECTION_KEYS`): it chooses among models, each
  keyed as the model of its own seed, so a selection reuses the models already trained.

``perception.threads`` is part of the model's key: another thread count's round-off is another
draw of the model. The scene enters as what the simulator is given (a hash of the generated
scene and the boxes), not as the task's config, so a task setting that only the trials use
(``n_periods``, ``n_waypoints``, the waypoint box) never rebuilds play data or a keypoint model;
the demo's key holds the hand's reference trajectory itself, so a task setting changes the demo
exactly when it changes what the demonstrator does. The imagined warm-start candidates are not
cached: the optimizer stitches them from the cached play keypoints at the start of a run. The
regressor (Direct Imitation's network, viptl's first trial) holds the torch threads it was fitted
with in its key, as the keypoint model does, but not the demo: it is fitted on play alone.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf

from viptl.artifacts.store import cache_key
from viptl.perception.selection import NETWORK_STEPS, VALIDATION_FRACTION
from viptl.tasks.base import Task

DEMO_FORMAT = 2
"""Version of the cached demo's contents (2: the starting phase is stored, for tau_E); older files are not read."""

BACKEND_RUNTIME_KEYS = ("embodiment", "render", "masks")
"""Backend settings each artefact sets itself (who acts, whether frames and masks are drawn): not part of any key."""

PERCEPTION_RUNTIME_KEYS = ("device", "checkpoint_every")
"""Perception settings that change how fast a model trains, its round-off or how it keeps its progress, not what it
learns."""

PERCEPTION_SELECTION_KEYS = ("candidates",)
"""Perception settings that choose among models rather than shape one: the models' keys leave them out."""

SELECTION_RULE = {"validation_fraction": VALIDATION_FRACTION, "steps": NETWORK_STEPS}
"""The held-out fraction of robot-play episodes and the network's steps of
:func:`viptl.perception.selection.select_model` (part of the selection's key)."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def scene_identity(task: Task) -> dict[str, Any]:
    """What the simulator is given for ``task``: the scene's hash, the task class, home and workspace.

    Two tasks with equal identities build the same simulation of the same objects, whatever
    their other settings (periods, waypoints, the hidden motion).
    """
    spec = dataclasses.asdict(task.scene())
    return {
        "task": f"{type(task).__module__}.{type(task).__qualname__}",
        "scene_sha256": _sha256(json.dumps(spec, sort_keys=True).encode()),
        "home": np.asarray(task.home, dtype=float).round(12).tolist(),
        "workspace": _box(task.workspace),
    }


def _box(box) -> list[list[float]]:
    return [np.asarray(box.low, dtype=float).round(12).tolist(), np.asarray(box.high, dtype=float).round(12).tolist()]


def plain_settings(section: Mapping[str, Any], drop: tuple[str, ...] = ()) -> dict[str, Any]:
    """A plain, resolved copy of a config section without the keys ``drop``."""
    if isinstance(section, DictConfig):
        section = OmegaConf.to_container(section, resolve=True)
    settings = json.loads(json.dumps(section))  # a deep copy of plain values
    for name in drop:
        settings.pop(name, None)
    return settings


class ArtifactKeys:
    """The specs (JSON-serialisable inputs) of one task's artefacts under one set of settings.

    A spec is what :func:`viptl.artifacts.store.cache_key` hashes into the artefact's key, and
    what the cache's sidecar records beside it. Computing specs builds nothing.

    Args:
        task: the task.
        backend: the backend section of the config (its ``_target_`` and settings).
        demo: the demo section (a :class:`~viptl.data.demo.DemoSource` config).
        play: the play section (a play generator's config, e.g. :class:`~viptl.data.play.RandomPlay`).
        perception: the perception section (a :class:`~viptl.perception.training.TransporterTraining` config).
    """

    def __init__(
        self,
        task: Task,
        backend: Mapping[str, Any],
        demo: Mapping[str, Any],
        play: Mapping[str, Any],
        perception: Mapping[str, Any],
    ) -> None:
        self.task = task
        self.backend = plain_settings(backend)
        self.demo = plain_settings(demo)
        self.play = plain_settings(play)
        self.perception = plain_settings(perception)
        self._scene: dict[str, Any] | None = None
        self._fingerprints: dict[str, dict[str, Any]] = {}

    # ------------------------------------------------------------------------- settings
    def play_settings(self, seed: int | None = None) -> dict[str, Any]:
        """The play generator's settings, with ``seed`` (None: the config's) as its seed."""
        play = plain_settings(self.play)
        if seed is not None:
            if "seed" not in play:
                raise ValueError(
                    "More play data (data_scale > 1) needs a play generator with a seed; "
                    f"{play.get('_target_')} has none."
                )
            play["seed"] = int(seed)
        return play

    def perception_settings(self, seed: int) -> dict[str, Any]:
        """The perception settings of the keypoint model of ``perception.seed=seed``."""
        settings = plain_settings(self.perception)
        if seed != int(settings.get("seed", 0)):
            settings["seed"] = int(seed)
        return settings

    @property
    def play_seed(self) -> int:
        """The play generator's seed in the config (``play.seed``)."""
        return int(self.play.get("seed", 0))

    @property
    def candidates(self) -> int:
        """How many keypoint models the run chooses from (``perception.candidates``; 1: that of ``perception.seed``)."""
        return int(self.perception.get("candidates", 1))

    @property
    def candidate_seeds(self) -> list[int]:
        """The candidates' ``perception.seed``: the configured seed and the ``candidates - 1`` after it."""
        first = int(self.perception.get("seed", 0))
        return list(range(first, first + self.candidates))

    # ---------------------------------------------------------------------------- specs
    @property
    def scene(self) -> dict[str, Any]:
        """:func:`scene_identity` of the task (computed once)."""
        if self._scene is None:
            self._scene = scene_identity(self.task)
        return self._scene

    def _backend_settings(self) -> dict[str, Any]:
        return plain_settings(self.backend, BACKEND_RUNTIME_KEYS)

    def demo_spec(self) -> dict[str, Any]:
        """What a generated demo depends on: the scene, the backend, the demo settings, the hand's reference motion."""
        source = instantiate(OmegaConf.create(self.demo))
        reference, n_periods, speed, phase = source.human_trajectory(self.task, np.random.default_rng(source.seed))
        return {
            "scene": self.scene,
            "backend": self._backend_settings(),
            "demo": plain_settings(self.demo, ("path",)),
            "reference_sha256": _sha256(np.ascontiguousarray(reference.positions.round(12)).tobytes()),
            "reference": {
                "n_periods": n_periods,
                "speed": round(speed, 12),
                "phase_s": round(phase, 12),
                "dt": reference.dt,
            },
            "format": DEMO_FORMAT,
        }

    def play_spec(self, embodiment: str, seed: int | None = None) -> dict[str, Any]:
        """What the play data of ``embodiment`` depends on (``seed``: the play generator's, instead of the config's)."""
        return {
            "scene": self.scene,
            "play_region": _box(self.task.play_region),
            "backend": self._backend_settings(),
            "play": self.play_settings(seed),
            "embodiment": embodiment,
            **self._play_fingerprint(embodiment),
        }

    def _play_fingerprint(self, embodiment: str) -> dict[str, Any]:
        """What identifies recorded play besides its settings (the file's checksum), if the source says.

        Computed once per embodiment: every key of the chain asks for it, and a recording is large.
        """
        if embodiment not in self._fingerprints:
            target = self.play.get("_target_")
            fingerprint = None if target is None else getattr(get_class(target), "fingerprint", None)
            value = None if fingerprint is None else fingerprint(self.play, embodiment)
            self._fingerprints[embodiment] = {} if value is None else {"recording_sha256": value}
        return self._fingerprints[embodiment]

    def keypoint_model_spec(self, seed: int) -> dict[str, Any]:
        """What the keypoint model of ``perception.seed=seed`` depends on: the play it trains on, its settings."""
        perception = plain_settings(self.perception_settings(seed), PERCEPTION_RUNTIME_KEYS + PERCEPTION_SELECTION_KEYS)
        embodiments = list(perception.get("embodiments", ["human", "robot"]))
        return {"play": {e: cache_key("play", self.play_spec(e)) for e in embodiments}, "perception": perception}

    def model_selection_spec(self) -> dict[str, Any]:
        """What the choice among the candidate models depends on: their keys, the robot play, the rule."""
        return {
            "models": [cache_key("keypoints", self.keypoint_model_spec(s)) for s in self.candidate_seeds],
            "play": cache_key("play", self.play_spec("robot")),
            "rule": SELECTION_RULE,
        }

    def play_keypoints_spec(
        self, model_seed: int, embodiment: str = "robot", seed: int | None = None
    ) -> dict[str, Any]:
        """What the keypoints of ``embodiment``'s play (of play seed ``seed``) depend on: the model of
        ``perception.seed=model_seed`` and that play."""
        return {
            "model": cache_key("keypoints", self.keypoint_model_spec(model_seed)),
            "play": cache_key("play", self.play_spec(embodiment, seed)),
        }

    def regressor_spec(
        self, model_seed: int, play_seeds: Sequence[int | None], settings: Mapping[str, Any]
    ) -> dict[str, Any]:
        """What a keypoint -> position network fitted on robot play depends on: the keypoints of each play set
        (of play seed ``play_seeds[k]``, None: the config's; by the model of ``perception.seed=model_seed``) and
        the fit's own ``settings`` (network, steps, seed, held-out split, torch threads and version)."""
        return {
            "play_keypoints": [
                cache_key("play_keypoints", self.play_keypoints_spec(model_seed, "robot", seed)) for seed in play_seeds
            ],
            "settings": dict(settings),
        }

    def all(self, model_seed: int) -> dict[str, str]:
        """Every artefact's cache key (``demo``, ``play_human``, ``play_robot``, ``keypoints``, ``play_keypoints``),
        with the keypoint model of ``perception.seed=model_seed``."""
        return {
            "demo": cache_key("demo", self.demo_spec()),
            "play_human": cache_key("play", self.play_spec("human")),
            "play_robot": cache_key("play", self.play_spec("robot")),
            "keypoints": cache_key("keypoints", self.keypoint_model_spec(model_seed)),
            "play_keypoints": cache_key("play_keypoints", self.play_keypoints_spec(model_seed)),
        }
