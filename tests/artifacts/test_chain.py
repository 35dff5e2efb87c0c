"""The artefact chain: every cached artefact keyed by exactly its inputs; the keypoint model trained once and shared."""

import functools
import json

import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

import viptl  # noqa: F401  (sets MUJOCO_GL before mujoco is imported)
from tests.conftest import TINY_BASE, compose_config
from viptl.artifacts.chain import Artifacts, KeypointModelSource
from viptl.artifacts.keys import scene_identity
from viptl.artifacts.store import cache_key
from viptl.perception.detector import KeypointDetector
from viptl.perception.training import TransporterTraining

BASE = [
    *TINY_BASE,
    "play.duration_s=2",
    "perception.steps=3",
    "perception.image_size=16",
    "perception.batch_size=2",
    "perception.threads=1",
]  # tiny model: one thread (several only stall on a busy machine)


def _chain(cfg) -> Artifacts:
    return Artifacts.from_config(cfg, instantiate(cfg.task))


def _keys(*overrides: str) -> dict[str, str]:
    chain = _chain(compose_config([*BASE, *overrides]))
    return chain.keys.all(chain.model_seed)


def _key(*overrides: str) -> str:
    return _keys(*overrides)["keypoints"]


def load_keypoint_detector(cfg, task):
    return Artifacts.from_config(cfg, task).keypoint_model()


def load_play(cfg, task, embodiment):
    return Artifacts.from_config(cfg, task).play(embodiment)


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
    def counted(self, play, progress=True, checkpoint=None):
        e.trainings.append(
            {"n_keypoints": self.n_keypoints, "seed": self.seed, "embodiments": [p.embodiment for p in play]}
        )
        return original(self, play, progress=False, checkpoint=checkpoint)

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
    for override in (
        "perception.n_keypoints=3",
        "perception.seed=1",
        "perception.sigma=0.2",
        "perception.mask_agents=false",
        "play.seed=1",
        "task.cloth_size=0.18",
        "backend.image_size=48",
    ):
        assert _key(override) != base, override
    # ... while the seed, the optimizer, the objective, the budget, the demo and the trials' task
    # settings share it.
    for override in (
        "seed=7",
        "optimizer=random",
        "objective=trajectory",
        "trials=3",
        "demo.seed=4",
        "task.period_s=2.5",
    ):
        assert _key(override) == base, override
    spec = _chain(compose_config(BASE)).keys.keypoint_model_spec(0)
    assert set(spec) == {"play", "perception"} and set(spec["play"]) == {"human", "robot"}
    assert spec["perception"]["steps"] == 3 and spec["perception"]["threads"] == 1
    json.dumps(spec)  # JSON-serialisable


def test_trained_once_then_reused(env, first):
    cfg, task, detector = first
    assert len(env.trainings) == 1
    assert env.trainings[0]["embodiments"] == ["human", "robot"]  # both embodiments' play
    spec = _chain(cfg).keys.keypoint_model_spec(0)
    key = cache_key("keypoints", spec)
    path = env.root / "keypoints" / f"{key}.pt"
    assert path.is_file() and env.models() == {path.name}
    assert json.loads((env.root / "keypoints" / f"{key}.json").read_text())["spec"] == json.loads(json.dumps(spec))
    report = json.loads((env.root / "keypoints" / f"{key}.training.json").read_text())
    assert report["steps"] == 3 and np.isfinite(report["first_loss"]) and np.isfinite(report["final_loss"])
    assert report["threads"] == 1 and report["device"] == "cpu" and report["torch"] == torch.__version__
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
    real = Artifacts.keypoint_model
    monkeypatch.setattr(Artifacts, "keypoint_model", lambda self: loads.append(1) or real(self))
    before, models = len(env.trainings), env.models()
    source = KeypointModelSource(Artifacts.from_config(cfg, first[1]))
    assert len(env.trainings) == before and env.models() == models and not loads  # nothing yet
    detector = source.get()
    assert len(env.trainings) == before + 1 and len(env.models() - models) == 1 and len(loads) == 1
    assert detector.n_keypoints == 3
    assert source.get() is detector and len(loads) == 1  # loaded once
    # A source of an already trained model loads it without training.
    cached = KeypointModelSource(Artifacts.from_config(first[0], first[1])).get()
    assert len(env.trainings) == before + 1
    frames = load_play(first[0], first[1], "human").video.frames
    np.testing.assert_array_equal(cached(frames), first[2](frames))


# ------------------------------------------------------------------ what each artefact depends on
ALL = {"demo", "play_human", "play_robot", "keypoints", "play_keypoints"}
PLAY_AND_DOWN = {"play_human", "play_robot", "keypoints", "play_keypoints"}
MODEL_AND_DOWN = {"keypoints", "play_keypoints"}

# Each override, and exactly the artefacts whose key it must change (every other key must stay).
DEPENDENCIES = [
    # Settings the trials use and nothing cached does.
    ("task.n_waypoints=5", set()),
    ("task.waypoint_low=[-0.19,-0.19,0.42]", set()),
    ("optimizer=random", set()),
    ("optimizer=viptl", set()),
    ("optimizer.n_warm=3", set()),
    ("seed=9", set()),
    ("trials=7", set()),
    ("objective=trajectory", set()),
    ("objective.samples_per_period=4", set()),
    ("policy.n_basis=20", set()),
    ("periodicity.min_periods=3", set()),
    ("backend.render=false", set()),
    ("task.n_periods=3", set()),  # the demo's own periods are set (demo.n_periods=2 in BASE)
    # The demonstrator's motion: only the demo.
    ("task.period_s=1.5", {"demo"}),
    ("task.stroke_shift=0.05", {"demo"}),
    ("demo.seed=3", {"demo"}),
    ("demo.jitter_m=0.001", {"demo"}),
    ("demo.n_periods=3", {"demo"}),
    # Play settings and the play box: both plays and what is made of them, never the demo.
    ("play.seed=2", PLAY_AND_DOWN),
    ("play.sweep_prob=0.3", PLAY_AND_DOWN),
    ("task.play_low=[-0.19,-0.19,0.42]", PLAY_AND_DOWN),
    # Perception settings: the model and the play keypoints.
    ("perception.n_keypoints=3", MODEL_AND_DOWN),
    ("perception.seed=2", MODEL_AND_DOWN),
    ("perception.embodiments=[robot]", MODEL_AND_DOWN),
    ("perception.threads=2", MODEL_AND_DOWN),  # another thread count's round-off: another draw of the model
    # The scene and the simulator: everything.
    ("task.cloth_size=0.18", ALL),
    ("task.stroke_amplitude=0.1", ALL),  # the cloth lies under the stroke's start
    ("task.workspace_high=[0.3,0.25,0.55]", ALL),
    ("backend.image_size=24", ALL),
    ("backend.max_speed=0.4", ALL),
]


@pytest.mark.parametrize("override, changed", DEPENDENCIES, ids=[o for o, _ in DEPENDENCIES])
def test_each_input_changes_exactly_the_artefacts_downstream_of_it(override, changed):
    base, other = _keys(), _keys(override)
    assert {name for name in base if base[name] != other[name]} == changed


def test_settings_only_the_trials_use_rebuild_nothing(env, first):
    """A run with other trial settings reuses the cached demo, play data and keypoint model as they are."""
    cfg, task, _ = first
    chain = _chain(cfg)
    chain.demo()
    chain.play_keypoints(chain.keypoint_model())
    files = {p: p.stat().st_mtime_ns for p in env.root.rglob("*") if p.is_file() and p.suffix != ".lock"}
    before = len(env.trainings)
    for override in ("task.n_periods=3", "optimizer.n_warm=2", "seed=3", "trials=4", "objective.samples_per_period=3"):
        other_cfg = env.cfg(override)
        other_task = instantiate(other_cfg.task)
        other = Artifacts.from_config(other_cfg, other_task)
        other.play_keypoints(other.keypoint_model())
        other.play("human")
        other.demo()
    after = {p: p.stat().st_mtime_ns for p in env.root.rglob("*") if p.is_file() and p.suffix != ".lock"}
    assert len(env.trainings) == before
    assert after == files  # nothing rebuilt, nothing added


def test_keys_are_json_and_name_their_inputs():
    specs = _chain(compose_config(BASE)).keys
    keys = specs.all(0)
    assert set(keys) == ALL and all(len(k) == 16 for k in keys.values())
    assert specs.play_keypoints_spec(0) == {"model": keys["keypoints"], "play": keys["play_robot"]}
    assert specs.keypoint_model_spec(0)["play"] == {"human": keys["play_human"], "robot": keys["play_robot"]}
    demo = specs.demo_spec()
    assert "path" not in demo["demo"] and demo["reference"]["n_periods"] == 2
    json.dumps([specs.demo_spec(), specs.play_spec("robot"), specs.keypoint_model_spec(0)])


def test_plays_generated_in_parallel_processes_equal_those_made_in_one(tmp_path):
    """Robot and human play whose episodes two worker processes shared are the files a serial build writes."""
    overrides = [*BASE, "play.duration_s=1", "play.episode_s=0.5"]
    serial_cfg = compose_config(overrides, cache_dir=tmp_path / "serial")
    parallel_cfg = compose_config([*overrides, "workers=2"], cache_dir=tmp_path / "parallel")
    task = instantiate(serial_cfg.task)
    serial = Artifacts.from_config(serial_cfg, task).plays(["human", "robot"])
    chain = Artifacts.from_config(parallel_cfg, task)
    assert chain.play_workers == 2
    parallel = chain.plays(["human", "robot"])
    for a, b in zip(serial, parallel):
        assert a.embodiment == b.embodiment
        np.testing.assert_array_equal(a.video.frames, b.video.frames)
        np.testing.assert_array_equal(a.episode, b.episode)
    np.testing.assert_array_equal(serial[1].ee_positions, parallel[1].ee_positions)
    assert chain.cached_play_tracks("human") is not None and chain.cached_play_tracks("robot") is not None
    # One missing play (another stretch of robot play) is shared among the workers too: the same file.
    serial_more = Artifacts.from_config(serial_cfg, task).play("robot", seed=7)
    parallel_more = chain.play("robot", seed=7)
    np.testing.assert_array_equal(serial_more.video.frames, parallel_more.video.frames)
    np.testing.assert_array_equal(serial_more.ee_positions, parallel_more.ee_positions)
    assert not np.array_equal(serial_more.ee_positions, serial[1].ee_positions)


def test_play_workers_must_be_positive(tmp_path):
    with pytest.raises(ValueError, match="play_workers"):
        Artifacts.from_config(
            compose_config(BASE, cache_dir=tmp_path), instantiate(compose_config(BASE).task), play_workers=0
        )


def test_the_scene_hash_is_that_of_the_whole_scene_spec():
    """Every field of the task's SceneSpec enters the scene's hash; the rope's tip marker (flex bands) changes it."""
    import dataclasses
    import hashlib

    from viptl.tasks.rope import RopeTask
    from viptl.tasks.wiping import WipingTask

    task = WipingTask()
    spec = dataclasses.asdict(task.scene())
    assert "flex_bands" in spec
    expected = hashlib.sha256(json.dumps(spec, sort_keys=True).encode()).hexdigest()
    assert scene_identity(task)["scene_sha256"] == expected
    marked, plain = scene_identity(RopeTask(rope_tip_length=0.2)), scene_identity(RopeTask(rope_tip_length=None))
    assert marked["scene_sha256"] != plain["scene_sha256"]
    assert scene_identity(RopeTask(rope_tip_length=0.3))["scene_sha256"] != marked["scene_sha256"]


def test_every_perception_setting_but_the_device_checkpoints_and_candidates_keys_the_model():
    """The model's key holds the perception settings as they are, defaults included, less ``device``
    (how fast it trains), ``checkpoint_every`` (how it keeps its progress) and ``candidates`` (which model
    to choose)."""
    cfg = compose_config(BASE)
    settings = OmegaConf.to_container(cfg.perception, resolve=True)
    spec = _chain(cfg).keys.keypoint_model_spec(0)
    ignored = ("device", "checkpoint_every", "candidates")
    assert spec["perception"] == {k: v for k, v in settings.items() if k not in ignored}
    assert {"threads", "mask_agents", "human_masks", "hand_model_path"} <= set(spec["perception"])


def test_candidates_choose_the_model_that_predicts_held_out_robot_play(env, monkeypatch):
    """perception.candidates=n trains the models of seeds s..s+n-1 (each cached as its own seed's) and keeps
    the one of lowest held-out position error; the choice is made once and cached."""
    from viptl.perception import selection as selection_module

    play = ("play.episode_s=0.5",)  # four episodes of robot play, so that some can be held out
    errors = {}
    real = selection_module.position_error

    def recorded(keypoints, ee_positions, episode, validation_fraction, steps):
        error = real(keypoints, ee_positions, episode, validation_fraction, steps=20)  # a short fit: any error will do
        errors[len(errors)] = error
        return error

    monkeypatch.setattr(selection_module, "position_error", recorded)
    before = len(env.trainings)
    chain = _chain(env.cfg(*play, "perception.candidates=3", "perception.seed=2"))
    assert chain.keys.candidate_seeds == [2, 3, 4]
    selection = chain.model_selection()
    assert [t["seed"] for t in env.trainings[before:]] == [2, 3, 4]
    assert selection.seeds == (2, 3, 4) and selection.rmse_m == tuple(errors[i] for i in range(3))
    chosen = 2 + int(np.argmin([errors[i] for i in range(3)]))
    assert chain.model_seed == selection.seed == chosen
    # The run's model is exactly the chosen seed's model, under that seed's key (no "candidates" in it).
    single = _chain(env.cfg(*play, f"perception.seed={chosen}"))
    assert chain.keys.keypoint_model_spec(chain.model_seed) == single.keys.keypoint_model_spec(single.model_seed)
    assert "candidates" not in chain.keys.keypoint_model_spec(chain.model_seed)["perception"]
    assert chain.keypoint_model_path == single.keypoint_model_path
    assert chain.keys.all(chain.model_seed)["play_keypoints"] == single.keys.all(single.model_seed)["play_keypoints"]
    np.testing.assert_array_equal(
        chain.play_keypoints(chain.keypoint_model()), single.play_keypoints(single.keypoint_model())
    )
    source = KeypointModelSource(chain)
    assert source.selection is None  # nothing loaded yet
    source.get()
    assert source.selection == {"seeds": [2, 3, 4], "rmse_m": list(selection.rmse_m), "chosen_seed": chosen}
    # Made once: a new chain (another run of the sweep) reads the choice, trains and measures nothing.
    monkeypatch.setattr(selection_module, "position_error", lambda *a, **k: pytest.fail("measured again"))
    again = _chain(env.cfg(*play, "perception.candidates=3", "perception.seed=2"))
    assert again.model_selection() == selection and len(env.trainings) == before + 3
    # One candidate is the configured seed's model, with the key it always had.
    one, plain = _chain(env.cfg(*play, "perception.candidates=1")), _chain(env.cfg(*play))
    assert one.keys.all(one.model_seed) == plain.keys.all(plain.model_seed)


def test_candidates_must_be_a_positive_integer():
    with pytest.raises(ValueError, match="perception.candidates must be an integer >= 1"):
        TransporterTraining(candidates=0)


def test_an_interrupted_training_continues_from_the_checkpoint_under_the_models_key(tmp_path, monkeypatch):
    """A Ctrl-C in step 5 of 6 leaves the state after step 4 beside the model's key; the next request trains
    steps 5-6 only, records where it continued, removes the checkpoint, and gives the uninterrupted model."""
    import viptl.perception.step as step

    overrides = ["perception.steps=6", "perception.checkpoint_every=2"]
    whole = _chain(compose_config([*BASE, *overrides], cache_dir=tmp_path / "whole")).keypoint_model()
    cfg = compose_config([*BASE, *overrides], cache_dir=tmp_path / "cut")
    chain = _chain(cfg)
    spec = chain.keys.keypoint_model_spec(0)
    checkpoint = chain.cache.path("keypoints", spec, suffix=".checkpoint.pt")
    real, calls = step.masked_reconstruction_loss, []

    def loss(*args):
        calls.append(1)
        if len(calls) == 5:
            raise KeyboardInterrupt
        return real(*args)

    with monkeypatch.context() as patch:
        patch.setattr(step, "masked_reconstruction_loss", loss)
        with pytest.raises(KeyboardInterrupt):
            chain.keypoint_model()
    assert torch.load(checkpoint, weights_only=False)["step"] == 4
    assert not chain.cache.path("keypoints", spec, suffix=".pt").exists()
    resumed = _chain(cfg).keypoint_model()
    assert not checkpoint.exists()
    assert json.loads(chain.training_report_path.read_text())["resumed_from_step"] == 4
    for (name, a), b in zip(whole.model.state_dict().items(), resumed.model.state_dict().values()):
        assert torch.equal(a, b), name


def test_the_play_episodes_are_read_without_the_frames(env, first):
    """play_episodes: the episode index of every play frame, the same array the whole play holds."""
    chain = _chain(env.cfg())
    np.testing.assert_array_equal(chain.play_episodes("robot"), chain.play("robot").episode)


def test_the_regressor_is_fitted_once_per_play_model_settings_and_torch_threads(env, first):
    """Direct Imitation's network (viptl's first trial) is cached like the other artefacts; the torch threads
    enter its key, since its fitted weights depend on them."""
    calls = []

    def fit():
        calls.append(torch.get_num_threads())
        return {"net": {"w": torch.arange(3.0) + len(calls)}, "train_rmse_m": 0.01, "validation_rmse_m": None}

    a = _chain(env.cfg()).regressor({"seed": 0, "steps": 5}, [None], fit)
    b = _chain(env.cfg()).regressor({"seed": 0, "steps": 5}, [None], fit)
    assert calls == [1] and torch.equal(a["net"]["w"], b["net"]["w"]) and b["validation_rmse_m"] is None
    _chain(env.cfg()).regressor({"seed": 1, "steps": 5}, [None], fit)
    assert len(calls) == 2  # other settings: fitted again
    torch.set_num_threads(2)
    try:
        _chain(env.cfg()).regressor({"seed": 0, "steps": 5}, [None], fit)
    finally:
        torch.set_num_threads(1)
    assert calls == [1, 1, 2]
    keys = _chain(env.cfg()).keys
    spec = keys.regressor_spec(0, [None], {"seed": 0})
    assert spec != keys.regressor_spec(0, [None, 1], {"seed": 0})  # another stretch of play
    assert spec != keys.regressor_spec(1, [None], {"seed": 0})  # another keypoint model
    assert spec != _chain(env.cfg("play.seed=3")).keys.regressor_spec(0, [None], {"seed": 0})  # another play
    assert spec == _chain(env.cfg("demo.seed=4", "seed=7")).keys.regressor_spec(0, [None], {"seed": 0})
