"""The artefact chain: the one place that builds (or loads from the cache) every artefact of a run.

The demo, the play data of each embodiment, the keypoint model, the keypoints of the robot's play,
the choice among candidate keypoint models and the keypoint -> position network fitted on robot play
are each built once and cached under the key of what they are made of (:mod:`viptl.artifacts.keys`,
which has the table).

With ``perception.candidates`` = n > 1 the run's keypoint model is the one of the n seeds whose
keypoints best predict held-out robot play (:mod:`viptl.perception.selection`); each candidate
is the cached model of its own seed, so a selection reuses the models already trained.

Components receive the :class:`Artifacts` of their run (or the artefacts themselves), never
the whole config.
"""

from __future__ import annotations

import json
import logging
import multiprocessing
import os
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from viptl.artifacts.keys import SELECTION_RULE, ArtifactKeys
from viptl.artifacts.store import ArtifactCache
from viptl.data.demo import Demo
from viptl.data.play import PlayData, PlayTracks
from viptl.perception.detector import KeypointDetector
from viptl.perception.selection import Selection, select_model
from viptl.tasks.base import Task

log = logging.getLogger(__name__)


class Artifacts:
    """The cached artefacts of one task and one set of data/perception settings.

    Args:
        cache_dir: the artefact cache's folder.
        task: the task.
        backend: the backend section of the config (its ``_target_`` and settings).
        demo: the demo section (a :class:`~viptl.data.demo.DemoSource` config).
        play: the play section (a play generator's config, e.g. :class:`~viptl.data.play.RandomPlay`).
        perception: the perception section (a :class:`~viptl.perception.training.TransporterTraining` config).
        play_workers: processes that share the episodes of missing play data; None: as many as
            there are cores, 1: one episode after the other in this process. Not part of any key:
            the data are the same either way.

    Attributes:
        keys: what each artefact is made of (:class:`~viptl.artifacts.keys.ArtifactKeys`).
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
        self.keys = ArtifactKeys(task, backend, demo, play, perception)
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
            **{
                key: OmegaConf.to_container(cfg[key], resolve=True) for key in ("backend", "demo", "play", "perception")
            },
        )

    @property
    def model_seed(self) -> int:
        """``perception.seed`` of the run's keypoint model: the configured one, or the selection's choice."""
        return self.model_selection().seed if self.keys.candidates > 1 else self.keys.candidate_seeds[0]

    def demo_source(self):
        """The :class:`~viptl.data.demo.DemoSource` of the demo settings."""
        return instantiate(OmegaConf.create(self.keys.demo))

    def backend_factory(self):
        """The backend's factory (``factory(task=..., embodiment=...)``)."""
        return instantiate(OmegaConf.create(self.keys.backend))

    @property
    def image_size(self) -> int:
        return int(self.keys.backend["image_size"])

    def demo(self) -> Demo:
        """The human demonstration: read from ``demo.path`` (never cached), or generated once and cached."""
        source = self.demo_source()
        if source.path:
            return source.load(self.task, self.backend_factory(), image_size=self.image_size)
        build = lambda tmp: source.load(self.task, self.backend_factory(), self.image_size).save(tmp)  # noqa: E731
        return Demo.load(self.cache.get_or_create("demo", self.keys.demo_spec(), build))

    def play(self, embodiment: str, seed: int | None = None) -> PlayData:
        """Play data of ``embodiment`` ("robot" or "human"), generated once and cached.

        ``seed`` replaces the config's ``play.seed``: another stretch of play of the same kind
        (baselines that train on more play data than the keypoint model, e.g. ``optimizer.data_scale=2``).
        """
        return PlayData.load(self._play_path(embodiment, seed))

    def play_episodes(self, embodiment: str) -> np.ndarray:
        """(F,) the episode index of every frame of ``embodiment``'s play (generated first if missing), without
        reading its frames."""
        return PlayData.load_episodes(self._play_path(embodiment, None))

    def play_tracks(self, embodiment: str, seed: int | None = None) -> PlayTracks:
        """``embodiment``'s play without its frames (:class:`PlayTracks`; generated first if missing), ``seed`` as
        for :meth:`play`."""
        return PlayTracks.load(self._play_path(embodiment, seed))

    def _play_path(self, embodiment: str, seed: int | None) -> Path:
        generator = instantiate(OmegaConf.create(self.keys.play_settings(seed)))
        build = lambda tmp: self._generate_plays(generator, [embodiment], [tmp])  # noqa: E731
        return self.cache.get_or_create("play", self.keys.play_spec(embodiment, seed), build)

    def plays(self, embodiments: Sequence[str]) -> list[PlayData]:
        """The play data of each of ``embodiments``; the missing ones are generated by parallel processes.

        The episodes of simulated play are independent simulations (each starts from the reset scene,
        its motion drawn before any is simulated), so on a machine with several cores the missing
        plays' episodes are shared among ``play_workers`` processes, which stay busy until the last
        episode of either embodiment is done; the parts are joined into the file a generation in this
        process writes. While they run, this process holds the cache's lock of each play it builds.
        """
        unique = list(dict.fromkeys(embodiments))
        specs = [self.keys.play_spec(e) for e in unique]
        if not all(self.cache.path("play", spec).exists() for spec in specs):
            generator = instantiate(OmegaConf.create(self.keys.play_settings(None)))

            def build(missing: list[int], tmps: list[Path]) -> None:
                self._generate_plays(generator, [unique[i] for i in missing], tmps)

            self.cache.get_or_create_many("play", specs, build)
        return [self.play(e) for e in embodiments]

    def _generate_plays(self, generator, embodiments: list[str], tmps: list[Path]) -> None:
        """Write the play of each of ``embodiments`` to its file in ``tmps``, its episodes shared among the workers."""
        n_episodes = getattr(generator, "n_episodes", None)  # None: a source that reads play, e.g. a recording
        workers = self.play_workers or os.cpu_count() or 1
        if workers == 1 or n_episodes is None:
            for embodiment, tmp in zip(embodiments, tmps):
                generator.generate(self.task, self.backend_factory(), embodiment).save(tmp)
            return
        chunks = [c.tolist() for c in np.array_split(np.arange(n_episodes), min(workers, n_episodes))]
        processes = min(workers, len(chunks) * len(embodiments))
        started = time.perf_counter()
        log.info(
            "play: generating %s, %d episodes each, in %d parallel processes",
            "+".join(embodiments),
            n_episodes,
            processes,
        )
        context = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=processes, mp_context=context) as pool:
            parts = {
                e: [pool.submit(_generate_play_part, generator, self.task, self.keys.backend, e, c) for c in chunks]
                for e in embodiments
            }
            for embodiment, tmp in zip(embodiments, tmps):  # each play is joined and written as soon as it is done
                PlayData.concatenate([part.result() for part in parts.pop(embodiment)]).save(tmp)
        log.info("play: %s generated in %.0f s", "+".join(embodiments), time.perf_counter() - started)

    def cached_play_tracks(self, embodiment: str) -> PlayTracks | None:
        """:meth:`play_tracks` of the config's play if it is cached already, else None (never generates)."""
        path = self.cache.path("play", self.keys.play_spec(embodiment))
        return PlayTracks.load(path) if path.exists() else None

    @property
    def keypoint_model_path(self) -> Path:
        """Where the run's keypoint model is (or will be) cached."""
        return self.cache.path("keypoints", self.keys.keypoint_model_spec(self.model_seed), suffix=".pt")

    @property
    def training_report_path(self) -> Path:
        """The run's keypoint model's training report (JSON: seconds, steps, first and final loss)."""
        return self.cache.path("keypoints", self.keys.keypoint_model_spec(self.model_seed), suffix=".training.json")

    def keypoint_model(self, seed: int | None = None) -> KeypointDetector:
        """The keypoint model of ``perception.seed=seed`` (None: the run's): loaded from the cache, or trained first."""
        seed = self.model_seed if seed is None else int(seed)
        training = instantiate(OmegaConf.create(self.keys.perception_settings(seed)))
        spec = self.keys.keypoint_model_spec(seed)
        report_path = self.cache.path("keypoints", spec, suffix=".training.json")
        checkpoint = self.cache.path("keypoints", spec, suffix=".checkpoint.pt")  # an interrupted training's state

        def build(tmp):
            play = self.plays(training.embodiments)
            log.info(
                "keypoint model: training %d keypoints at %d px for %d steps on %s play (%s frames), seed %d",
                training.n_keypoints,
                training.image_size,
                training.steps,
                "+".join(training.embodiments),
                "+".join(str(len(p.video)) for p in play),
                seed,
            )
            detector, report = training.train(play, checkpoint=checkpoint)
            detector.save(tmp)
            report_path.write_text(
                json.dumps(
                    {
                        "seconds": report.seconds,
                        "steps": report.steps,
                        "first_loss": report.first_loss,
                        "final_loss": report.final_loss,
                        "threads": report.threads,
                        "device": str(training.torch_device),
                        "torch": torch.__version__,
                        "resumed_from_step": report.resumed_from,
                    },
                    indent=2,
                )
            )
            log.info(
                "keypoint model: trained in %.0f s, loss %.5f -> %.5f",
                report.seconds,
                report.first_loss,
                report.final_loss,
            )

        path = self.cache.get_or_create("keypoints", spec, build, suffix=".pt")
        checkpoint.unlink(missing_ok=True)  # the model is in place: its training state is not needed again
        detector, problem = _load_model(path, training)
        if problem is not None:  # a file that passed its checksum but is not this config's model
            self.cache.discard(path, problem)
            path = self.cache.get_or_create("keypoints", spec, build, suffix=".pt")
            detector, problem = _load_model(path, training)
            if problem is not None:
                raise RuntimeError(f"The keypoint model just trained at {path} {problem}: a bug in training or saving.")
        return detector

    def model_selection(self) -> Selection:
        """The choice among the ``perception.candidates`` models, made once and cached
        (see :mod:`viptl.perception.selection`).

        Trains the candidates that are not cached yet (one after another) and detects each one's
        keypoints of the robot play (cached like the run's play keypoints).
        """
        if self._selection is not None:
            return self._selection
        seeds = self.keys.candidate_seeds

        def build(tmp):
            play = self.play("robot")
            if play.ee_positions is None:
                raise ValueError(
                    "perception.candidates > 1 chooses by the robot play's end-effector positions, "
                    "but the robot play has none."
                )
            keypoints = [self.play_keypoints(self.keypoint_model(s), "robot", model_seed=s) for s in seeds]
            selection = select_model(seeds, keypoints, play.ee_positions, play.episode, **SELECTION_RULE)
            log.info(
                "keypoint model selection: held-out robot-play RMSE %s; keeping perception.seed=%d",
                ", ".join(f"seed {s} {e * 1000:.1f} mm" for s, e in zip(selection.seeds, selection.rmse_m)),
                selection.seed,
            )
            with open(tmp, "wb") as f:
                np.savez(f, seeds=np.asarray(selection.seeds), rmse_m=np.asarray(selection.rmse_m))

        with np.load(self.cache.get_or_create("keypoint_selection", self.keys.model_selection_spec(), build)) as data:
            self._selection = Selection(tuple(int(s) for s in data["seeds"]), tuple(float(e) for e in data["rmse_m"]))
        return self._selection

    def play_keypoints(
        self,
        detector: KeypointDetector,
        embodiment: str = "robot",
        seed: int | None = None,
        model_seed: int | None = None,
    ) -> np.ndarray:
        """(F, K, 2) keypoints in [0, 1] of every frame of ``embodiment``'s play, computed once and cached.

        ``detector`` must be :meth:`keypoint_model` of ``model_seed`` (None: the run's model; the
        key is that model's); ``seed`` as for :meth:`play` (the model stays the one trained on the
        config's play).
        """

        def build(tmp):
            video = self.play(embodiment, seed).video
            keypoints = detector(video.frames)
            with open(tmp, "wb") as f:
                np.save(f, keypoints.astype(np.float32))

        spec = self.keys.play_keypoints_spec(self.model_seed if model_seed is None else model_seed, embodiment, seed)
        path = self.cache.get_or_create("play_keypoints", spec, build, suffix=".npy")
        return np.load(path)

    def regressor(self, settings: Mapping[str, Any], play_seeds: Sequence[int | None], fit: Callable[[], dict]) -> dict:
        """A keypoint -> position network fitted on robot play: ``fit()``'s state (a dict of tensors and numbers,
        :meth:`~viptl.perception.regressor.KeypointRegressor.state`), computed once and cached.

        ``settings`` are the fit's own (network, steps, seed, held-out split); the torch threads and version
        are added to the key, since the fitted weights depend on them. ``play_seeds`` are the play sets it is
        fitted on (None: the config's play).
        """

        def build(tmp):
            torch.save(fit(), tmp)

        spec = self.keys.regressor_spec(
            self.model_seed,
            play_seeds,
            {**settings, "torch_threads": torch.get_num_threads(), "torch": torch.__version__},
        )
        return torch.load(self.cache.get_or_create("regressor", spec, build, suffix=".pt"), weights_only=True)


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


def _generate_play_part(generator, task: Task, backend: Mapping[str, Any], embodiment: str, episodes: list[int]):
    """The episodes ``episodes`` of ``embodiment``'s play (run in a worker process)."""
    return generator.generate(task, instantiate(OmegaConf.create(backend)), embodiment, episodes=episodes)


class KeypointModelSource:
    """Loads (or trains) the keypoint model on first use, so objectives that never need it cost nothing.

    Args:
        artifacts: the run's artefact chain.
    """

    def __init__(self, artifacts: Artifacts) -> None:
        self.artifacts = artifacts
        self._detector: KeypointDetector | None = None

    def get(self, reason: str | None = None) -> KeypointDetector:
        """The model, loaded (or trained) on the first call.

        Args:
            reason: what needs it, for the log when the model is not cached yet and is trained now
                (e.g. "the policy's onset read from the demo (policy.onset_from_demo=false skips
                it)"), so that a run that trains a model for a setting's sake says so.
        """
        if self._detector is None:
            if reason is not None and not self.artifacts.keypoint_model_path.exists():
                log.info("keypoint model: not in the cache; it is trained now for %s", reason)
            self._detector = self.artifacts.keypoint_model()
        return self._detector

    @property
    def path(self) -> str | None:
        """The cached model file, once it has been loaded (None before)."""
        return None if self._detector is None else str(self.artifacts.keypoint_model_path)

    @property
    def selection(self) -> dict | None:
        """The choice among ``perception.candidates`` models (seeds, held-out RMSE in m, chosen seed) once loaded;
        None without one."""
        if self._detector is None or self.artifacts.keys.candidates == 1:
            return None
        return self.artifacts.model_selection().to_dict()

    @property
    def device(self) -> str | None:
        """Where the loaded model runs (``perception.device`` resolved: "cpu", "cuda:0", ...), None before it is
        loaded."""
        return None if self._detector is None else str(self._detector.device)
