"""The experiment's keypoint model: trained once per play data + perception config, shared through the cache."""

import viptl  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)

import functools
import json

import numpy as np
import pytest
from hydra.utils import instantiate

from tests.conftest import TINY_BASE, compose_config
from viptl.cache import cache_key
from viptl.data.store import load_play
from viptl.perception import store
from viptl.perception.detector import KeypointDetector
from viptl.perception.store import KeypointModelSource, keypoint_model_spec, load_keypoint_detector
from viptl.perception.training import TransporterTraining

BASE = [*TINY_BASE, "play.duration_s=2", "perception.steps=3", "perception.image_size=16", "perception.batch_size=2",
        "perception.threads=1"]  # tiny model: one thread (several only stall on a busy machine)


def _key(*overrides: str) -> str:
    return cache_key("keypoints", keypoint_model_spec(compose_config([*BASE, *overrides])))


class Env:
    """One cache folder for the module, and a count of the trainings run."""

    def __init__(self, root):
        self.root = root
        self.trainings = []

    def cfg(self, *overrides: str):
        return compose_config([*BASE, *overrides], cache_dir=self.root)

    def models(self) -> set:
        return {p.name for p in (self.root / "keypoints").glob("*.pt")}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = Env(tmp_path_factory.mktemp("keypoint-cache"))
    original = e.original_train = TransporterTraining.train

    @functools.wraps(original)
    def counted(self, play, progress=True):
        e.trainings.append({"n_keypoints": self.n_keypoints, "seed": self.seed, "embodiments": [p.embodiment for p in play]})
        return original(self, play, progress=False)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(TransporterTraining, "train", counted)
        yield e


@pytest.fixture(scope="module")
def first(env):
    """The base config's model, trained once for the module."""
    cfg = env.cfg()
    task = instantiate(cfg.task)
    detector = load_keypoint_detector(cfg, task)
    return cfg, task, detector


def test_key_depends_on_play_and_perception_only():
    base = _key()
    # Everything that determines the model makes a new one...
    for override in ("perception.n_keypoints=3", "perception.seed=1", "perception.sigma=0.2", "perception.mask_agents=false",
                     "play.seed=1", "task.period_s=2.0", "backend.image_size=48"):
        assert _key(override) != base, override
    # ... while the seed, the optimizer, the objective, the budget and the demo share it.
    for override in ("seed=7", "optimizer=random", "objective=trajectory", "trials=3", "demo.seed=4"):
        assert _key(override) == base, override
    spec = keypoint_model_spec(compose_config(BASE))
    assert set(spec) == {"task", "backend", "play", "perception"}
    assert spec["perception"]["steps"] == 3 and spec["play"]["duration_s"] == 2.0
    json.dumps(spec)  # JSON-serialisable


def test_trained_once_then_reused(env, first):
    cfg, task, detector = first
    assert len(env.trainings) == 1
    assert env.trainings[0]["embodiments"] == ["human", "robot"]  # both embodiments' play
    key = cache_key("keypoints", keypoint_model_spec(cfg))
    path = env.root / "keypoints" / f"{key}.pt"
    assert path.is_file() and env.models() == {path.name}
    assert json.loads((env.root / "keypoints" / f"{key}.json").read_text()) == json.loads(json.dumps(keypoint_model_spec(cfg)))
    report = json.loads((env.root / "keypoints" / f"{key}.training.json").read_text())
    assert report["steps"] == 3 and np.isfinite(report["first_loss"]) and np.isfinite(report["final_loss"])
    assert len(list((env.root / "play").glob("*.npz"))) == 2  # the human's and the robot's play, cached too
    assert isinstance(detector, KeypointDetector)
    assert detector.image_size == 16 and detector.n_keypoints == cfg.perception.n_keypoints == 6

    mtime = path.stat().st_mtime_ns
    again = load_keypoint_detector(cfg, task)
    assert len(env.trainings) == 1 and path.stat().st_mtime_ns == mtime
    frames = load_play(cfg, task, "robot").video.frames
    kp = detector(frames)
    assert kp.shape == (len(frames), 6, 2) and np.all((kp >= 0) & (kp <= 1))
    np.testing.assert_array_equal(again(frames), kp)

    # Another seed / optimizer of the sweep: the same model, not retrained.
    for override in ("seed=7", "optimizer=random"):
        load_keypoint_detector(env.cfg(override), task)
    assert len(env.trainings) == 1 and env.models() == {path.name}


def test_cached_model_is_the_one_its_config_trains(env, first):
    """The cache holds exactly what cfg.perception trains on the human's and the robot's play."""
    cfg, task, detector = first
    training = instantiate(cfg.perception)
    play = [load_play(cfg, task, e) for e in ("human", "robot")]
    direct, _ = env.original_train(training, play, progress=False)  # not counted
    frames = play[0].video.frames
    np.testing.assert_allclose(direct(frames), detector(frames), atol=1e-6)


def test_a_new_perception_setting_trains_a_new_model(env, first):
    before, models = len(env.trainings), env.models()
    plays = sorted((env.root / "play").glob("*.npz"))
    fewer = load_keypoint_detector(env.cfg("perception.n_keypoints=2"), first[1])
    assert len(env.trainings) == before + 1 and env.trainings[-1]["n_keypoints"] == 2
    assert fewer.n_keypoints == 2
    assert len(env.models() - models) == 1
    reseeded = load_keypoint_detector(env.cfg("perception.seed=1"), first[1])
    assert len(env.trainings) == before + 2 and env.trainings[-1]["seed"] == 1
    assert len(env.models() - models) == 2
    frames = load_play(first[0], first[1], "human").video.frames
    assert not np.allclose(reseeded(frames), first[2](frames), atol=1e-4)  # other initial weights, other model
    assert sorted((env.root / "play").glob("*.npz")) == plays  # the play data was reused, not regenerated


def test_model_source_is_lazy(env, first, monkeypatch):
    cfg = env.cfg("perception.n_keypoints=3")
    loads = []
    real = store.load_keypoint_detector
    monkeypatch.setattr(store, "load_keypoint_detector", lambda c, t: loads.append(1) or real(c, t))
    before, models = len(env.trainings), env.models()
    source = KeypointModelSource(cfg, first[1])
    assert len(env.trainings) == before and env.models() == models and not loads  # nothing yet
    detector = source.get()
    assert len(env.trainings) == before + 1 and len(env.models() - models) == 1 and len(loads) == 1
    assert detector.n_keypoints == 3
    assert source.get() is detector and len(loads) == 1  # loaded once
    # A source of an already trained model loads it without training.
    cached = KeypointModelSource(first[0], first[1]).get()
    assert len(env.trainings) == before + 1
    frames = load_play(first[0], first[1], "human").video.frames
    np.testing.assert_array_equal(cached(frames), first[2](frames))
