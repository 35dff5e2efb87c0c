"""The artefact chain: what every cached artefact is made of, and the one place that builds them.

Each artefact is keyed by exactly its inputs, so that a change rebuilds what it feeds and
nothing else::

    scene           <- the task's simulated scene: its MJCF fragments, home and workspace
    demo            <- scene, backend settings, the demonstrator's reference motion, demo settings
    play[e]         <- scene, the task's play box, backend settings, play settings, embodiment e
    keypoint model  <- play[e] of the embodiments it trains on, perception settings
    play keypoints  <- keypoint model, play[robot]
    model selection <- the candidate keypoint models (perception.seed, seed + 1, ...), play[robot]

With ``perception.candidates`` = n > 1 the run's keypoint model is the one of the n seeds whose
keypoints best predict held-out robot play (:mod:`viptl.perception.selection`); each candidate
is the cached model of its own seed, so a selection reuses the models already trained.

The scene enters as what the simulator is given (a hash of the generated scene and the boxes),
not as the task's config, so a task setting that only the trials use (``n_periods``,
``n_waypoints``, the waypoint box) never rebuilds play data or a keypoint model; the demo's key
holds the hand's reference trajectory itself, so a task setting changes the demo exactly when
it changes what the demonstrator does. Settings that change how fast an artefact is made, not
what it is, are left out: ``perception.device`` (another device trains another draw of the same
model, through its round-off, and a model trained on a GPU is reused on a CPU). The training's
thread count, ``perception.threads``, is pinned to 1 by default and enters the key when set
otherwise, since the round-off of another count is another draw too. The imagined warm-start
candidates are not cached: the optimizer stitches them from the cached play keypoints at the
start of a run.

Components receive the :class:`Artifacts` of their run (or the artefacts themselves), never
the whole config.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import multiprocessing
import os
import time
from concurrent.futures import ProcessPoolExecutor
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import get_class, instantiate
from omegaconf import DictConfig, OmegaConf

from viptl.artifacts.store import ArtifactCache, cache_key
from viptl.data.demo import Demo
from viptl.data.play import PlayData
from viptl.perception.detector import KeypointDetector
from viptl.perception.masks import human_mask_source
from viptl.perception.selection import NETWORK_STEPS, VALIDATION_FRACTION, Selection, select_model
from viptl.tasks.base import Task

log = logging.getLogger(__name__)

DEMO_FORMAT = 2
"""Version of the cached demo's contents (2: the starting phase is stored, for tau_E); older files are not read."""

BACKEND_RUNTIME_KEYS = ("embodiment", "render")
"""Backend settings each artefact sets itself (who acts, whether frames are drawn): not part of any key."""

PERCEPTION_RUNTIME_KEYS = ("device",)
"""Perception settings that change how fast a model trains and its round-off, not what it learns."""

_PERCEPTION_KEYS_HASHED_WHEN_SET = {"occluders": 0.0, "blank_agents": "none", "threads": 1}
"""Perception settings added to the model's key after models were cached (``threads`` was a runtime key
until its default was pinned to 1), with their unset values (see :func:`_without_unset`)."""

_PERCEPTION_SELECTION_KEYS = ("candidates",)
"""Perception settings that choose among models rather than shape one: the models' keys leave them out."""

SELECTION_RULE = {"validation_fraction": VALIDATION_FRACTION, "steps": NETWORK_STEPS}
"""The held-out fraction of robot-play episodes and the network's steps of :func:`viptl.perception.selection.select_model` (part of its key)."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


_SCENE_FIELDS_HASHED_WHEN_SET = {"flex_bands": ()}
"""``SceneSpec`` fields added after caches were first written, with their unset values (see :func:`_without_unset`)."""


def _without_unset(settings: dict[str, Any], unset: Mapping[str, Any]) -> dict[str, Any]:
    """``settings`` without the keys of ``unset`` that hold their unset value: a setting added after
    caches were written enters a key only when set, so the artefacts made before it stay valid."""
    return {k: v for k, v in settings.items() if not (k in unset and v == unset[k])}


def scene_identity(task: Task) -> dict[str, Any]:
    """What the simulator is given for ``task``: the scene's hash, the task class, home and workspace.

    Two tasks with equal identities build the same simulation of the same objects, whatever
    their other settings (periods, waypoints, the hidden motion).
    """
    spec = _without_unset(dataclasses.asdict(task.scene()), _SCENE_FIELDS_HASHED_WHEN_SET)
    return {
        "task": f"{type(task).__module__}.{type(task).__qualname__}",
        "scene_sha256": _sha256(json.dumps(spec, sort_keys=True).encode()),
        "home": np.asarray(task.home, dtype=float).round(12).tolist(),
        "workspace": _box(task.workspace),
    }


def _box(box) -> list[list[float]]:
    return [np.asarray(box.low, dtype=float).round(12).tolist(), np.asarray(box.high, dtype=float).round(12).tolist()]


def _settings(section: Mapping[str, Any], drop: tuple[str, ...] = ()) -> dict[str, Any]:
    """A plain, resolved copy of a config section without the keys ``drop``."""
    if isinstance(section, DictConfig):
        section = OmegaConf.to_container(section, resolve=True)
    settings = json.loads(json.dumps(section))  # a deep copy of plain values
    for name in drop:
        settings.pop(name, None)
    return settings


class Artifacts:
    """The cached artefacts of one task and one set of data/perception settings.

    Args:
        cache_dir: the artefact cache's folder.
        task: the task.
        backend: the backend section of the config (its ``_target_`` and settings).
        demo: the demo section (a :class:`~viptl.data.demo.DemoSource` config).
        play: the play section (a play generator's config, e.g. :class:`~viptl.data.play.RandomPlay`).
        perception: the perception section (a :class:`~viptl.perception.training.TransporterTraining` config).
        play_workers: processes that generate missing play data at once (one per embodiment);
            None: as many as there are cores, 1: one after the other in this process. Not part
            of any key: the data are the same either way.
    """

    def __init__(
        self,
        cache_dir: str | Path,
        task: Task,
        backend: Mapping[str, Any],
        demo: Mapping[str, Any],
        play: Mapping[str, Any],
        perception: Mapping[str, Any],
        play_workers: int | None = None,
    ) -> None:
        if play_workers is not None and play_workers < 1:
            raise ValueError(f"play_workers must be >= 1 or None (one per core), got {play_workers}.")
        self.play_workers = play_workers
        self.cache = ArtifactCache(cache_dir)
        self.task = task
        self._backend = _settings(backend)
        self._demo = _settings(demo)
        self._play = _settings(play)
        self._perception = _settings(perception)
        self._scene: dict[str, Any] | None = None
        self._fingerprints: dict[str, dict[str, Any]] = {}
        self._selection: Selection | None = None

    @classmethod
    def from_config(cls, cfg: DictConfig, task: Task, play_workers: int | None = None) -> "Artifacts":
        """The artefacts of ``cfg`` (its ``paths``, ``backend``, ``demo``, ``play`` and ``perception``).

        ``play_workers`` defaults to ``cfg.workers`` (None: one per core).
        """
        return cls(
            cfg.paths.cache_dir,
            task,
            play_workers=play_workers if play_workers is not None else cfg.get("workers"),
            **{key: OmegaConf.to_container(cfg[key], resolve=True) for key in ("backend", "demo", "play", "perception")},
        )

    # ------------------------------------------------------------------------------- keys
    @property
    def scene(self) -> dict[str, Any]:
        if self._scene is None:
            self._scene = scene_identity(self.task)
        return self._scene

    def _backend_settings(self) -> dict[str, Any]:
        return _settings(self._backend, BACKEND_RUNTIME_KEYS)

    def demo_spec(self) -> dict[str, Any]:
        """What a generated demo depends on (JSON-serialisable)."""
        source = self.demo_source()
        reference, n_periods, speed, phase = source.human_trajectory(self.task, np.random.default_rng(source.seed))
        demo = _settings(self._demo, ("path",))
        return {
            "scene": self.scene,
            "backend": self._backend_settings(),
            "demo": demo,
            "reference_sha256": _sha256(np.ascontiguousarray(reference.positions.round(12)).tobytes()),
            "reference": {"n_periods": n_periods, "speed": round(speed, 12), "phase_s": round(phase, 12), "dt": reference.dt},
            "format": DEMO_FORMAT,
        }

    def _play_settings(self, seed: int | None) -> dict[str, Any]:
        play = _settings(self._play)
        if seed is not None:
            if "seed" not in play:
                raise ValueError(f"More play data (data_scale > 1) needs a play generator with a seed; {play.get('_target_')} has none.")
            play["seed"] = int(seed)
        return play

    def play_spec(self, embodiment: str, seed: int | None = None) -> dict[str, Any]:
        """What the play data of ``embodiment`` depends on (``seed``: the play generator's seed instead of the config's)."""
        return {
            "scene": self.scene,
            "play_region": _box(self.task.play_region),
            "backend": self._backend_settings(),
            "play": self._play_settings(seed),
            "embodiment": embodiment,
            **self._play_fingerprint(embodiment),
        }

    def _play_fingerprint(self, embodiment: str) -> dict[str, Any]:
        """What identifies recorded play besides its settings (the file's checksum), if the source says.

        Computed once per embodiment: every key of the chain asks for it, and a recording is large.
        """
        if embodiment not in self._fingerprints:
            fingerprint = getattr(get_class(self._play["_target_"]), "fingerprint", None) if "_target_" in self._play else None
            value = None if fingerprint is None else fingerprint(self._play, embodiment)
            self._fingerprints[embodiment] = {} if value is None else {"recording_sha256": value}
        return self._fingerprints[embodiment]

    @property
    def play_seed(self) -> int:
        """The play generator's seed in the config (``play.seed``)."""
        return int(self._play.get("seed", 0))

    @property
    def candidates(self) -> int:
        """How many keypoint models the run chooses from (``perception.candidates``; 1: the one of ``perception.seed``)."""
        return int(self._perception.get("candidates", 1))

    @property
    def candidate_seeds(self) -> list[int]:
        """The candidates' ``perception.seed``: the configured seed and the ``candidates - 1`` after it."""
        first = int(self._perception.get("seed", 0))
        return list(range(first, first + self.candidates))

    @property
    def model_seed(self) -> int:
        """``perception.seed`` of the run's keypoint model: the configured one, or the selection's choice."""
        return self.model_selection().seed if self.candidates > 1 else self.candidate_seeds[0]

    def _model_perception(self, seed: int) -> dict[str, Any]:
        """The perception settings of the model of ``seed``."""
        settings = _settings(self._perception)
        if seed != int(settings.get("seed", 0)):
            settings["seed"] = int(seed)
        return settings

    def keypoint_model_spec(self, seed: int | None = None) -> dict[str, Any]:
        """What the keypoint model of ``perception.seed=seed`` (None: the run's) depends on: the play it trains on, its settings."""
        settings = self._model_perception(self.model_seed if seed is None else seed)
        perception = _without_unset(_settings(settings, PERCEPTION_RUNTIME_KEYS + _PERCEPTION_SELECTION_KEYS),
                                    _PERCEPTION_KEYS_HASHED_WHEN_SET)
        embodiments = list(perception.get("embodiments", ["human", "robot"]))
        return {"play": {e: cache_key("play", self.play_spec(e)) for e in embodiments}, "perception": perception}

    def model_selection_spec(self) -> dict[str, Any]:
        """What the choice among the candidate models depends on: their keys, the robot play, the rule."""
        return {
            "models": [cache_key("keypoints", self.keypoint_model_spec(s)) for s in self.candidate_seeds],
            "play": cache_key("play", self.play_spec("robot")),
            "rule": SELECTION_RULE,
        }

    def play_keypoints_spec(self, embodiment: str = "robot", seed: int | None = None, model_seed: int | None = None) -> dict[str, Any]:
        """What the keypoints of ``embodiment``'s play (of play seed ``seed``) depend on: the model (of ``model_seed``) and that play."""
        return {
            "model": cache_key("keypoints", self.keypoint_model_spec(model_seed)),
            "play": cache_key("play", self.play_spec(embodiment, seed)),
        }

    def keys(self) -> dict[str, str]:
        """Every artefact's cache key (``demo``, ``play_human``, ``play_robot``, ``keypoints``, ``play_keypoints``)."""
        return {
            "demo": cache_key("demo", self.demo_spec()),
            "play_human": cache_key("play", self.play_spec("human")),
            "play_robot": cache_key("play", self.play_spec("robot")),
            "keypoints": cache_key("keypoints", self.keypoint_model_spec()),
            "play_keypoints": cache_key("play_keypoints", self.play_keypoints_spec("robot")),
        }

    # ---------------------------------------------------------------------------- builders
    def demo_source(self):
        """The :class:`~viptl.data.demo.DemoSource` of the demo settings."""
        return instantiate(OmegaConf.create(self._demo))

    def backend_factory(self):
        """The backend's factory (``factory(task=..., embodiment=...)``)."""
        return instantiate(OmegaConf.create(self._backend))

    @property
    def image_size(self) -> int:
        return int(self._backend["image_size"])

    def demo(self) -> Demo:
        """The human demonstration: read from ``demo.path`` (never cached), or generated once and cached."""
        source = self.demo_source()
        if source.path:
            return self._with_hand_masks(source.load(self.task, self.backend_factory(), image_size=self.image_size))
        build = lambda tmp: source.load(self.task, self.backend_factory(), self.image_size).save(tmp)  # noqa: E731
        return self._with_hand_masks(Demo.load(self.cache.get_or_create("demo", self.demo_spec(), build)))

    def _with_hand_masks(self, demo: Demo) -> Demo:
        """``demo`` with the hand masks a keypoint model that blanks the agents needs (``perception.blank_agents``).

        The masks come from where the human play's came from in training (``perception.human_masks``):
        the video's own (``recorded``), or found by the skin or MediaPipe detector. Without
        blanking the demo is returned as it is.
        """
        if self._perception.get("blank_agents", "none") == "none":
            return demo
        kind = self._perception.get("human_masks", "recorded")
        finder = human_mask_source(kind, self._perception.get("hand_model_path"))
        if finder is None:
            if demo.video.agent_masks is None:
                raise ValueError(
                    f"The demo ({demo.source}) has no hand masks, but perception.blank_agents="
                    f"{self._perception['blank_agents']} paints the agents out of every frame the keypoint model sees: "
                    "set perception.human_masks=skin or mediapipe to find the hand (and train the model on the same masks)."
                )
            return demo
        return dataclasses.replace(demo, video=dataclasses.replace(demo.video, agent_masks=finder(demo.video.frames)))

    def play(self, embodiment: str, seed: int | None = None) -> PlayData:
        """Play data of ``embodiment`` ("robot" or "human"), generated once and cached.

        ``seed`` replaces the config's ``play.seed``: another stretch of play of the same kind
        (baselines that train on more play data than the keypoint model, e.g. ``optimizer.data_scale=2``).
        """
        generator = instantiate(OmegaConf.create(self._play_settings(seed)))
        build = lambda tmp: generator.generate(self.task, self.backend_factory(), embodiment).save(tmp)  # noqa: E731
        return PlayData.load(self.cache.get_or_create("play", self.play_spec(embodiment, seed), build))

    def plays(self, embodiments: Sequence[str]) -> list[PlayData]:
        """The play data of each of ``embodiments``; the missing ones are generated in parallel processes.

        Each embodiment's play is an independent simulation, so on a machine with several cores
        they are generated at once (``play_workers``), each in its own process writing through
        the cache's lock; the result is the same file as a generation in this process.
        """
        missing = [e for e in dict.fromkeys(embodiments) if not self.cache.path("play", self.play_spec(e)).exists()]
        workers = min(len(missing), self.play_workers or os.cpu_count() or 1)
        if workers > 1:
            started = time.perf_counter()
            log.info("play: generating %s in %d parallel processes", "+".join(missing), workers)
            with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
                for future in [pool.submit(_generate_play, self, e) for e in missing]:
                    future.result()
            log.info("play: %s generated in %.0f s", "+".join(missing), time.perf_counter() - started)
        return [self.play(e) for e in embodiments]

    def cached_play(self, embodiment: str) -> PlayData | None:
        """The play data :meth:`play` would return if it is cached already, else None (never generates)."""
        path = self.cache.path("play", self.play_spec(embodiment))
        return PlayData.load(path) if path.exists() else None

    @property
    def keypoint_model_path(self) -> Path:
        """Where the run's keypoint model is (or will be) cached."""
        return self.cache.path("keypoints", self.keypoint_model_spec(), suffix=".pt")

    @property
    def training_report_path(self) -> Path:
        """The run's keypoint model's training report (JSON: seconds, steps, first and final loss)."""
        return self.cache.path("keypoints", self.keypoint_model_spec(), suffix=".training.json")

    def keypoint_model(self, seed: int | None = None) -> KeypointDetector:
        """The keypoint model of ``perception.seed=seed`` (None: the run's): loaded from the cache, or trained first."""
        seed = self.model_seed if seed is None else int(seed)
        training = instantiate(OmegaConf.create(self._model_perception(seed)))
        spec = self.keypoint_model_spec(seed)
        report_path = self.cache.path("keypoints", spec, suffix=".training.json")

        def build(tmp):
            play = self.plays(training.embodiments)
            log.info(
                "keypoint model: training %d keypoints at %d px for %d steps on %s play (%s frames), seed %d",
                training.n_keypoints, training.image_size, training.steps, "+".join(training.embodiments),
                "+".join(str(len(p.video)) for p in play), seed,
            )
            detector, report = training.train(play)
            detector.save(tmp)
            report_path.write_text(json.dumps(
                {"seconds": report.seconds, "steps": report.steps, "first_loss": report.first_loss, "final_loss": report.final_loss,
                 "threads": report.threads, "device": str(training.torch_device), "torch": torch.__version__},
                indent=2,
            ))
            log.info("keypoint model: trained in %.0f s, loss %.5f -> %.5f", report.seconds, report.first_loss, report.final_loss)

        path = self.cache.get_or_create("keypoints", spec, build, suffix=".pt")
        detector, problem = _load_model(path, training)
        if problem is not None:  # a file that passed its checksum but is not this config's model
            self.cache.discard(path, problem)
            path = self.cache.get_or_create("keypoints", spec, build, suffix=".pt")
            detector, problem = _load_model(path, training)
            if problem is not None:
                raise RuntimeError(f"The keypoint model just trained at {path} {problem}: a bug in training or saving.")
        return detector

    def model_selection(self) -> Selection:
        """The choice among the ``perception.candidates`` models, made once and cached (see :mod:`viptl.perception.selection`).

        Trains the candidates that are not cached yet (one after another) and detects each one's
        keypoints of the robot play (cached like the run's play keypoints).
        """
        if self._selection is not None:
            return self._selection
        seeds = self.candidate_seeds

        def build(tmp):
            play = self.play("robot")
            if play.ee_positions is None:
                raise ValueError("perception.candidates > 1 chooses by the robot play's end-effector positions, but the robot play has none.")
            keypoints = [self.play_keypoints(self.keypoint_model(s), "robot", model_seed=s) for s in seeds]
            selection = select_model(seeds, keypoints, play.ee_positions, play.episode, **SELECTION_RULE)
            log.info(
                "keypoint model selection: held-out robot-play RMSE %s; keeping perception.seed=%d",
                ", ".join(f"seed {s} {e * 1000:.1f} mm" for s, e in zip(selection.seeds, selection.rmse_m)), selection.seed,
            )
            with open(tmp, "wb") as f:
                np.savez(f, seeds=np.asarray(selection.seeds), rmse_m=np.asarray(selection.rmse_m))

        with np.load(self.cache.get_or_create("keypoint_selection", self.model_selection_spec(), build)) as data:
            self._selection = Selection(tuple(int(s) for s in data["seeds"]), tuple(float(e) for e in data["rmse_m"]))
        return self._selection

    def play_keypoints(self, detector: KeypointDetector, embodiment: str = "robot", seed: int | None = None,
                       model_seed: int | None = None) -> np.ndarray:
        """(F, K, 2) keypoints in [0, 1] of every frame of ``embodiment``'s play, computed once and cached.

        ``detector`` must be :meth:`keypoint_model` of ``model_seed`` (None: the run's model; the
        key is that model's); ``seed`` as for :meth:`play` (the model stays the one trained on the
        config's play).
        """

        def build(tmp):
            video = self.play(embodiment, seed).video
            keypoints = detector(video.frames, video.agent_masks)
            with open(tmp, "wb") as f:
                np.save(f, keypoints.astype(np.float32))

        spec = self.play_keypoints_spec(embodiment, seed, model_seed)
        path = self.cache.get_or_create("play_keypoints", spec, build, suffix=".npy")
        return np.load(path)


def _load_model(path: Path, training) -> tuple[KeypointDetector | None, str | None]:
    """The detector at ``path`` if it is the model ``training`` describes, else (None, what is wrong with it)."""
    try:
        detector = KeypointDetector.load(path, device=training.torch_device)
    except (ValueError, RuntimeError) as err:  # not a model, or weights of another architecture
        return None, f"cannot be loaded ({err})"
    if (detector.n_keypoints, detector.image_size) != (training.n_keypoints, training.image_size):
        return None, (
            f"holds {detector.n_keypoints} keypoints at {detector.image_size} px, but perception asks for "
            f"{training.n_keypoints} at {training.image_size} px"
        )
    return detector, None


def _generate_play(artifacts: Artifacts, embodiment: str) -> None:
    """Build one embodiment's play data into the cache (run in a worker process)."""
    artifacts.play(embodiment)


class KeypointModelSource:
    """Loads (or trains) the keypoint model on first use, so objectives that never need it cost nothing.

    Args:
        artifacts: the run's artefact chain.
    """

    def __init__(self, artifacts: Artifacts) -> None:
        self.artifacts = artifacts
        self._detector: KeypointDetector | None = None

    def get(self) -> KeypointDetector:
        if self._detector is None:
            self._detector = self.artifacts.keypoint_model()
        return self._detector

    @property
    def path(self) -> str | None:
        """The cached model file, once it has been loaded (None before)."""
        return None if self._detector is None else str(self.artifacts.keypoint_model_path)

    @property
    def selection(self) -> dict | None:
        """The choice among ``perception.candidates`` models (seeds, held-out RMSE in m, chosen seed) once loaded; None without one."""
        if self._detector is None or self.artifacts.candidates == 1:
            return None
        return self.artifacts.model_selection().to_dict()

    @property
    def device(self) -> str | None:
        """Where the loaded model runs (``perception.device`` resolved: "cpu", "cuda:0", ...), None before it is loaded."""
        return None if self._detector is None else str(self._detector.device)
