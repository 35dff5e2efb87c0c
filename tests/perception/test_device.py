"""perception.device: which device the keypoint model trains and infers on, and what it does not change."""

import re

import numpy as np
import pytest
import torch
from hydra.utils import instantiate

import viptl  # noqa: F401  (sets MUJOCO_GL before anything imports mujoco)
from tests.conftest import TINY_BASE, compose_config
from viptl.artifacts.chain import Artifacts
from viptl.core.types import Video
from viptl.data.play import PlayData
from viptl.perception.detector import KeypointDetector
from viptl.perception.device import resolve_device
from viptl.perception.training import TransporterTraining
from viptl.perception.transporter import Transporter

pytestmark = pytest.mark.usefixtures("one_torch_thread")

CUDA = torch.cuda.is_available()
no_cuda_here = pytest.mark.skipif(CUDA, reason="this machine has CUDA")
needs_cuda = pytest.mark.skipif(not CUDA, reason="needs a CUDA device")


# ------------------------------------------------------------------------------- resolving
@no_cuda_here
def test_auto_and_cpu_are_the_cpu_without_cuda():
    assert resolve_device("auto") == torch.device("cpu")
    assert resolve_device("cpu") == torch.device("cpu")
    training = TransporterTraining()  # the default is auto
    assert training.device == "auto" and training.torch_device == torch.device("cpu")
    assert TransporterTraining(device="cpu").torch_device == torch.device("cpu")


def test_auto_follows_what_torch_reports(monkeypatch):
    # Whatever this machine has: auto is CUDA exactly when torch reports it available.
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("auto") == torch.device("cuda")
    assert resolve_device("cuda") == torch.device("cuda")
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    assert resolve_device("cpu") == torch.device("cpu")  # cpu stays cpu even with a GPU
    with pytest.raises(
        ValueError, match=r"perception.device=cuda:2 asks for CUDA device 2, but torch reports 2 CUDA device"
    ):
        resolve_device("cuda:2")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")


@pytest.mark.parametrize("bad", ["gpu", "CUDA", "Cpu", "cuda:", "cuda:x", "cuda:-1", "mps", "", " cpu", None, 0])
def test_a_bad_device_is_refused_naming_the_allowed_values(bad):
    message = r"perception.device must be 'auto' \(CUDA when available, else CPU\), 'cpu', 'cuda' or 'cuda:N', got "
    with pytest.raises(ValueError, match=message + re.escape(repr(bad)) + r"\.$"):
        TransporterTraining(device=bad)
    with pytest.raises(ValueError, match=message):
        resolve_device(bad)
    with pytest.raises(ValueError, match=message):
        KeypointDetector(Transporter(2), 16, device=bad)


@no_cuda_here
@pytest.mark.parametrize("name", ["cuda", "cuda:0", "cuda:1"])
def test_cuda_without_cuda_is_refused_at_construction(name):
    with pytest.raises(
        ValueError, match=rf"perception.device={name} asks for CUDA, but torch reports no CUDA device"
    ) as error:
        TransporterTraining(device=name)
    assert "set perception.device=cpu or perception.device=auto" in str(error.value)


@no_cuda_here
def test_a_composed_config_fails_on_cuda_when_built_not_silently_on_the_cpu():
    cfg = compose_config(["perception.device=cuda"])
    assert cfg.perception.device == "cuda"  # a str key of the schema
    with pytest.raises(Exception, match="torch reports no CUDA device"):
        instantiate(cfg.perception)
    assert compose_config([]).perception.device == "auto"
    assert instantiate(compose_config(["perception.device=cpu"]).perception).torch_device == torch.device("cpu")


# ------------------------------------------------------------------------------- cache key
BASE = [*TINY_BASE, "perception.steps=3", "perception.image_size=16", "perception.batch_size=2"]


def _keypoint_key(*overrides: str) -> str:
    cfg = compose_config([*BASE, *overrides])
    chain = Artifacts.from_config(cfg, instantiate(cfg.task))
    return chain.keys.all(chain.model_seed)["keypoints"]


def test_the_device_is_not_part_of_the_keypoint_models_key():
    base = _keypoint_key()  # device=auto
    # A model trained on any device is the same artefact (computing keys builds nothing, needs no GPU)...
    for device in ("cpu", "cuda", "cuda:1"):
        assert _keypoint_key(f"perception.device={device}") == base, device
    # ... while a setting that changes what is learnt changes the key.
    assert _keypoint_key("perception.seed=1") != base
    cfg = compose_config([*BASE, "perception.device=cuda"])
    spec = Artifacts.from_config(cfg, instantiate(cfg.task)).keys.keypoint_model_spec(0)
    assert "device" not in spec["perception"] and spec["perception"]["seed"] == 0


def test_the_chain_loads_a_cached_model_onto_the_configured_device(tmp_path, monkeypatch):
    """A model cached by a run with device=auto is the one a device=cpu run loads, on its device, untrained."""

    def chain(device: str) -> Artifacts:
        cfg = compose_config([*BASE, f"perception.device={device}"], cache_dir=tmp_path)
        return Artifacts.from_config(cfg, instantiate(cfg.task))

    monkeypatch.setattr(Artifacts, "plays", lambda self, embodiments: pytest.fail("the cached model was not reused"))
    torch.manual_seed(5)
    cached = KeypointDetector(Transporter(6), 16)
    auto = chain("auto")  # cached as a device=auto run would have: through the cache, with its sidecar
    auto.cache.get_or_create("keypoints", auto.keys.keypoint_model_spec(0), cached.save, suffix=".pt")
    frames = _tiny_play().video.frames
    for device in ("cpu", "auto"):
        detector = chain(device).keypoint_model()
        assert detector.device == resolve_device(device)
        assert all(p.device == detector.device for p in detector.model.parameters())
        np.testing.assert_allclose(detector(frames), cached(frames), atol=0 if detector.device.type == "cpu" else 5e-3)
    if not CUDA:
        with pytest.raises(Exception, match="torch reports no CUDA device"):
            chain("cuda").keypoint_model()


def test_the_chain_passes_the_configured_device_to_the_model_it_loads(tmp_path, monkeypatch):
    """On a CPU-only machine too: with torch claiming a GPU, perception.device=cuda reaches the loaded detector."""
    import inspect

    monkeypatch.setattr(Artifacts, "plays", lambda self, embodiments: pytest.fail("the cached model was not reused"))
    cfg = compose_config([*BASE, "perception.device=cuda"], cache_dir=tmp_path)
    chain = Artifacts.from_config(cfg, instantiate(cfg.task))
    model = KeypointDetector(Transporter(6), 16)
    chain.cache.get_or_create("keypoints", chain.keys.keypoint_model_spec(0), model.save, suffix=".pt")

    asked = []
    load = KeypointDetector.load.__func__
    signature = inspect.signature(load)

    def spy(cls, *args, **kwargs):
        bound = signature.bind(cls, *args, **kwargs)
        bound.apply_defaults()
        asked.append(torch.device(bound.arguments["device"]))
        return load(cls, bound.arguments["path"], device="cpu")  # really load, where this machine can

    monkeypatch.setattr(KeypointDetector, "load", classmethod(spy))
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    chain.keypoint_model()
    assert asked == [torch.device("cuda")]


# -------------------------------------------------------------------------- tiny training
def _tiny_play() -> PlayData:
    """A bright square moving across 16-px frames, a masked 'agent' blob elsewhere, two episodes."""
    rng = np.random.default_rng(3)
    n = 20
    frames = np.full((n, 16, 16, 3), 80, np.uint8)
    masks = np.zeros((n, 16, 16), bool)
    for i in range(n):
        x = 2 + (i % 10)
        frames[i, 6:10, x : x + 4] = (230, 40, 40)
        ay, ax = rng.integers(0, 12, 2)
        frames[i, ay : ay + 3, ax : ax + 3] = (40, 220, 60)
        masks[i, ay : ay + 3, ax : ax + 3] = True
    return PlayData(
        video=Video(frames=frames, fps=10.0, agent_masks=masks), embodiment="human", episode=np.repeat([0, 1], n // 2)
    )


def _train(device: str):
    training = TransporterTraining(
        n_keypoints=2,
        image_size=16,
        steps=4,
        batch_size=4,
        max_offset_s=0.3,
        embodiments=["human"],
        seed=0,
        device=device,
    )
    return training.train([_tiny_play()], progress=False)


@no_cuda_here
def test_training_on_cpu_and_auto_gives_identical_weights_here(tmp_path):
    play = _tiny_play()
    (cpu, cpu_report), (auto, auto_report) = _train("cpu"), _train("auto")
    assert cpu.device == auto.device == torch.device("cpu")
    np.testing.assert_array_equal(cpu_report.losses, auto_report.losses)
    assert np.all(np.isfinite(cpu_report.losses)) and len(set(cpu_report.losses)) > 1  # it did train
    cpu_state, auto_state = cpu.model.state_dict(), auto.model.state_dict()
    assert cpu_state.keys() == auto_state.keys()
    for name in cpu_state:
        torch.testing.assert_close(cpu_state[name], auto_state[name], rtol=0, atol=0, msg=name)
    # The weights moved away from a fresh initialisation (the comparison above is not of two untrained nets).
    torch.manual_seed(0)
    fresh = Transporter(2).state_dict()
    assert any(not torch.equal(fresh[n], cpu_state[n]) for n in fresh if fresh[n].is_floating_point())
    np.testing.assert_array_equal(cpu(play.video.frames), auto(play.video.frames))
    # Saved and loaded on the CPU: the same keypoints, as float64 numpy.
    cpu.save(tmp_path / "model.pt")
    loaded = KeypointDetector.load(tmp_path / "model.pt", device="cpu")
    kp = loaded(play.video.frames)
    assert isinstance(kp, np.ndarray) and kp.dtype == np.float64 and kp.shape == (20, 2, 2)
    np.testing.assert_array_equal(kp, cpu(play.video.frames))


@needs_cuda
def test_training_on_cuda_keeps_a_model_that_loads_and_runs_on_the_cpu(tmp_path):
    play = _tiny_play()
    gpu, gpu_report = _train("cuda")
    cpu, cpu_report = _train("cpu")
    assert gpu.device.type == "cuda" and all(p.device.type == "cuda" for p in gpu.model.parameters())
    # The same model up to float round-off (cuDNN's convolutions may use TF32): the same start
    # (initialised on the CPU) and the same pairs.
    np.testing.assert_allclose(gpu_report.losses[0], cpu_report.losses[0], rtol=1e-2)
    np.testing.assert_allclose(gpu_report.losses, cpu_report.losses, rtol=5e-2)
    kp_gpu = gpu(play.video.frames)
    assert isinstance(kp_gpu, np.ndarray) and kp_gpu.dtype == np.float64 and kp_gpu.shape == (20, 2, 2)
    np.testing.assert_allclose(kp_gpu, cpu(play.video.frames), atol=2e-2)
    gpu.save(tmp_path / "model.pt")
    saved = torch.load(tmp_path / "model.pt", weights_only=True)["state_dict"]  # no map_location: where they were saved
    assert saved and all(t.device.type == "cpu" for t in saved.values())
    on_cpu = KeypointDetector.load(tmp_path / "model.pt")
    assert on_cpu.device == torch.device("cpu")
    np.testing.assert_allclose(on_cpu(play.video.frames), kp_gpu, atol=5e-3)
