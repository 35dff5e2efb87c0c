"""Training the keypoint model: frame-pair sampling, mask resizing, validation, a short training, save/load."""

import numpy as np
import pytest
import torch

import viptl  # noqa: F401  (sets MUJOCO_GL before anything imports mujoco)
from viptl.core.types import Video
from viptl.data.play import PlayData
from viptl.perception.detector import KeypointDetector
from viptl.perception.images import resize_frames, resize_masks
from viptl.perception.training import FramePairSampler, TransporterTraining
from viptl.perception.transporter import Transporter

S = 4  # side of the index-encoding frames


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _index_frames(n: int, side: int = S) -> np.ndarray:
    """(n, side, side, 3) uint8: channel 0 is the frame index, channel 1 the pixel's raster index, channel 2
    constant."""
    assert n <= 256 and side * side <= 256
    frames = np.empty((n, side, side, 3), np.uint8)
    frames[..., 0] = np.arange(n, dtype=np.uint8)[:, None, None]
    frames[..., 1] = np.arange(side * side, dtype=np.uint8).reshape(side, side)[None]
    frames[..., 2] = 200
    return frames


def _decode(images: torch.Tensor) -> np.ndarray:
    """Frame index of each (B, 3, S, S) float image built by _index_frames."""
    return np.rint(images[:, 0, 0, 0].numpy() * 255).astype(int)


# Episode lengths 5, 1 (unusable), 12, 2, 7, with ids that are unique but neither sorted nor contiguous numbers.
LENGTHS = [5, 1, 12, 2, 7]
IDS = [3, 9, 4, 0, 17]
EPISODE = np.concatenate([np.full(n, i) for n, i in zip(LENGTHS, IDS)])
STARTS = np.cumsum([0, *LENGTHS[:-1]])
LONE = STARTS[1]  # the only frame of the length-1 episode


def test_pairs_come_from_one_episode_distinct_and_within_the_offset():
    rng = np.random.default_rng(0)
    frames = _index_frames(len(EPISODE))
    masks = rng.uniform(size=(len(EPISODE), S, S)) < 0.3
    max_offset = 3
    sampler = FramePairSampler(frames, masks, EPISODE, max_offset=max_offset)
    source, target, mask = sampler.sample(4000, np.random.default_rng(1))

    assert source.shape == target.shape == (4000, 3, S, S)
    assert source.dtype == target.dtype == torch.float32
    assert mask.shape == (4000, S, S) and mask.dtype == torch.bool
    assert 0.0 <= float(source.min()) and float(source.max()) <= 1.0
    # Channels first: channel 1 is the raster index of the pixel, channel 2 the constant 200.
    raster = np.arange(S * S).reshape(S, S) / 255.0
    np.testing.assert_allclose(target[:, 1].numpy(), np.broadcast_to(raster, (4000, S, S)), atol=1e-6)
    np.testing.assert_allclose(source[:, 2].numpy(), 200 / 255.0, atol=1e-6)

    a, b = _decode(source), _decode(target)
    assert np.all(EPISODE[a] == EPISODE[b])  # never across a reset
    assert np.all(a != b)
    assert np.all(np.abs(a - b) <= max_offset)
    assert LONE not in a and LONE not in b  # the one-frame episode is never used
    # Every other frame is a source, and every offset of either sign occurs.
    assert set(a) == set(range(len(EPISODE))) - {LONE}
    assert set(b - a) == {-3, -2, -1, 1, 2, 3}
    # The length-2 episode can only pair its two frames with each other.
    two = STARTS[3]
    assert np.all(b[a == two] == two + 1) and np.all(b[a == two + 1] == two)
    # The mask is the union of both frames' masks.
    np.testing.assert_array_equal(mask.numpy(), masks[a] | masks[b])
    assert (mask.numpy() != masks[a]).any()  # ... and not just the source's


def test_pairs_without_masks_and_with_offset_one():
    sampler = FramePairSampler(_index_frames(len(EPISODE)), None, EPISODE, max_offset=1)
    source, target, mask = sampler.sample(500, np.random.default_rng(2))
    assert mask is None
    a, b = _decode(source), _decode(target)
    assert set(np.abs(a - b)) == {1}
    assert np.all(EPISODE[a] == EPISODE[b])


def test_sampling_is_reproducible_from_the_rng():
    sampler = FramePairSampler(_index_frames(len(EPISODE)), None, EPISODE, max_offset=2)
    first = sampler.sample(64, np.random.default_rng(5))
    again = sampler.sample(64, np.random.default_rng(5))
    torch.testing.assert_close(first[0], again[0])
    torch.testing.assert_close(first[1], again[1])


def test_sampler_errors():
    frames = _index_frames(4)
    with pytest.raises(ValueError, match="max_offset must be >= 1"):
        FramePairSampler(frames, None, np.zeros(4), max_offset=0)
    with pytest.raises(ValueError, match="no episode with two frames"):
        FramePairSampler(frames, None, np.array([0, 1, 2, 3]), max_offset=2)


def _play(n_frames_per_episode, embodiment="human", fps=10.0, masks=True, start=0):
    episode = np.concatenate([np.full(n, k) for k, n in enumerate(n_frames_per_episode)])
    frames = _index_frames(len(episode))
    frames[..., 0] += np.uint8(start)
    agent = np.zeros(frames.shape[:3], bool) if masks else None
    return PlayData(video=Video(frames=frames, fps=fps, agent_masks=agent), embodiment=embodiment, episode=episode)


def test_training_sampler_keeps_embodiments_and_episodes_apart():
    # Both videos number their episodes from 0: the sampler must not merge them.
    human = _play([6], "human")
    robot = _play([6, 4], "robot", start=6)
    training = TransporterTraining(image_size=8, max_offset_s=0.2, steps=1)  # 0.2 s at 10 fps: 2 frames
    sampler = training.sampler([human, robot])
    assert sampler.max_offset == 2
    assert sampler.frames.shape == (16, 3, 8, 8)  # resized to image_size
    source, target, mask = sampler.sample(3000, np.random.default_rng(0))
    a, b = _decode(source), _decode(target)
    group = np.array([0] * 6 + [1] * 6 + [2] * 4)
    assert np.all(group[a] == group[b])
    assert set(np.abs(a - b)) == {1, 2}
    assert mask is not None and not mask.any()
    with pytest.raises(ValueError, match="different frame rates"):
        training.sampler([human, _play([6], "robot", fps=5.0)])


def test_training_sampler_without_masking_needs_no_masks():
    training = TransporterTraining(image_size=8, mask_agents=False)
    source, target, mask = training.sampler([_play([5], masks=False)]).sample(8, np.random.default_rng(0))
    assert mask is None and source.shape == (8, 3, 8, 8)


def test_masking_needs_agent_masks():
    training = TransporterTraining(image_size=8, steps=1, mask_agents=True)
    with pytest.raises(ValueError, match="no agent masks.*mask_agents"):
        training.train([_play([5], masks=False)], progress=False)


def test_resize_masks_is_conservative():
    # Every single masked pixel at 96 px survives at 64 px, exactly on the 64-px pixels it overlaps.
    for p in range(96):
        masks = np.zeros((96, 96, 96), bool)
        masks[np.arange(96), p, np.arange(96)] = True  # frame q: pixel (row p, column q)
        out = resize_masks(masks, 64)
        assert out.shape == (96, 64, 64) and out.dtype == bool
        rows = [j for j in range(64) if j * 1.5 < p + 1 and (j + 1) * 1.5 > p]
        for q in range(96):
            cols = [j for j in range(64) if j * 1.5 < q + 1 and (j + 1) * 1.5 > q]
            ys, xs = np.nonzero(out[q])
            assert set(ys) == set(rows) and set(xs) == set(cols), (p, q)
    assert not resize_masks(np.zeros((2, 96, 96), bool), 64).any()
    assert resize_masks(np.ones((2, 96, 96), bool), 64).all()
    same = np.zeros((1, 16, 16), bool)
    assert resize_masks(same, 16) is same


def test_resize_frames_shapes():
    frames = np.full((3, 48, 48, 3), 77, np.uint8)
    out = resize_frames(frames, 32)
    assert out.shape == (3, 32, 32, 3) and out.dtype == np.uint8
    assert np.all(out == 77)  # area averaging of a flat image
    assert resize_frames(out, 32) is out


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"image_size": 30}, "multiple of 4"),
        ({"image_size": 4}, "multiple of 4 and >= 8"),
        ({"steps": 0}, "steps and perception.batch_size must be >= 1"),
        ({"batch_size": 0}, "steps and perception.batch_size must be >= 1"),
        ({"max_offset_s": 0.0}, "max_offset_s must be positive"),
        ({"embodiments": ["human", "cat"]}, r"non-empty subset of \['human', 'robot'\]"),
        ({"embodiments": []}, "non-empty subset"),
        ({"embodiments": "human"}, "non-empty subset"),  # a string is not a list of embodiments
        ({"threads": 0}, "perception.threads must be an integer >= 1"),
        ({"threads": 1.5}, "perception.threads must be an integer >= 1"),
    ],
)
def test_training_config_errors(kwargs, message):
    with pytest.raises(ValueError, match=message):
        TransporterTraining(**kwargs)


def test_train_needs_play_of_a_chosen_embodiment():
    training = TransporterTraining(image_size=8, steps=1, embodiments=["robot"])
    with pytest.raises(ValueError, match=r"No play data of the embodiments \['robot'\]"):
        training.train([_play([5], "human")], progress=False)


# ----------------------------------------------------------------------------- short training
SIZE = 32


def _scene(n: int, rng: np.random.Generator, phase: float):
    """A red square gliding on a grey table, and a green 'agent' blob wandering about (masked)."""
    frames = np.empty((n, SIZE, SIZE, 3), np.uint8)
    frames[:] = (90, 90, 110)
    masks = np.zeros((n, SIZE, SIZE), bool)
    t = np.arange(n) / n
    square = np.stack([16 + 9 * np.cos(2 * np.pi * t + phase), 16 + 9 * np.sin(2 * np.pi * t + phase)], -1).astype(int)
    agent = rng.integers(3, SIZE - 8, size=(n, 2))
    for i in range(n):
        x, y = square[i]
        frames[i, y - 3 : y + 3, x - 3 : x + 3] = (230, 40, 40)
        ax, ay = agent[i]
        frames[i, ay : ay + 5, ax : ax + 5] = (40, 220, 60)
        masks[i, ay : ay + 5, ax : ax + 5] = True
    return frames, masks


@pytest.fixture(scope="module")
def synthetic_play():
    rng = np.random.default_rng(0)
    f1, m1 = _scene(24, rng, 0.0)
    f2, m2 = _scene(20, rng, 1.5)
    video = Video(frames=np.concatenate([f1, f2]), fps=10.0, agent_masks=np.concatenate([m1, m2]))
    episode = np.r_[np.zeros(24, int), np.ones(20, int)]
    return PlayData(video=video, embodiment="human", episode=episode)


@pytest.fixture(scope="module")
def trained(synthetic_play):
    training = TransporterTraining(
        n_keypoints=3,
        image_size=SIZE,
        steps=100,
        batch_size=8,
        lr=2e-3,
        max_offset_s=0.5,
        embodiments=["human"],
        seed=0,
        threads=1,
    )
    torch.set_num_threads(2)
    try:
        detector, report = training.train([synthetic_play], progress=False)
        assert torch.get_num_threads() == 2  # training's own thread count is undone afterwards
    finally:
        torch.set_num_threads(1)
    return detector, report


def test_short_training_reduces_the_loss(trained):
    detector, report = trained
    assert report.steps == 100 and report.losses.shape == (100,)
    assert np.all(np.isfinite(report.losses)) and np.all(report.losses >= 0)
    # first/final loss: the means of the first and last 5 % of the steps.
    assert report.first_loss == pytest.approx(report.losses[:5].mean())
    assert report.final_loss == pytest.approx(report.losses[-5:].mean())
    assert report.final_loss < 0.2 * report.first_loss, (report.first_loss, report.final_loss)
    assert report.seconds > 0


def test_trained_detector_outputs_normalised_keypoints(trained, synthetic_play):
    detector, _ = trained
    assert isinstance(detector, KeypointDetector)
    assert detector.n_keypoints == 3 and detector.image_size == SIZE
    assert not detector.model.training
    frames = synthetic_play.video.frames
    kp = detector(frames)
    assert kp.shape == (len(frames), 3, 2) and kp.dtype == np.float64
    assert np.all((kp >= 0) & (kp <= 1))
    # Batching does not change the result; frames of another size are resized to the model's.
    np.testing.assert_allclose(detector(frames, batch_size=7), kp, atol=1e-6)
    big = np.repeat(np.repeat(frames, 2, axis=1), 2, axis=2)  # 64 px, area-resizes back exactly
    np.testing.assert_allclose(detector(big), kp, atol=1e-6)
    assert detector(frames[:0]).shape == (0, 3, 2)
    with pytest.raises(ValueError, match="uint8"):
        detector(frames.astype(np.float32))


def test_training_is_seeded(synthetic_play):
    def losses(seed):
        training = TransporterTraining(
            n_keypoints=2, image_size=16, steps=3, batch_size=4, seed=seed, embodiments=["human"]
        )
        return training.train([synthetic_play], progress=False)[1].losses

    np.testing.assert_array_equal(losses(0), losses(0))
    assert not np.allclose(losses(0), losses(1))


def test_training_pins_its_thread_count_whatever_torch_was_set_to(synthetic_play):
    """The default (one thread) trains the same weights whatever the process's torch threads."""

    def weights(ambient: int):
        previous = torch.get_num_threads()
        torch.set_num_threads(ambient)
        try:
            training = TransporterTraining(n_keypoints=2, image_size=16, steps=3, batch_size=4, embodiments=["human"])
            detector, report = training.train([synthetic_play], progress=False)
        finally:
            torch.set_num_threads(previous)
        assert report.threads == 1
        return torch.cat([p.detach().flatten() for p in detector.model.parameters()])

    assert TransporterTraining().threads == 1
    assert torch.equal(weights(1), weights(2))


# ---------------------------------------------------------------------------------- save / load
def test_detector_round_trips(trained, synthetic_play, tmp_path):
    detector, _ = trained
    path = tmp_path / "model.pt"
    detector.save(path)
    loaded = KeypointDetector.load(path)
    assert loaded.n_keypoints == 3 and loaded.image_size == SIZE and loaded.model.sigma == detector.model.sigma
    frames = synthetic_play.video.frames
    np.testing.assert_array_equal(loaded(frames), detector(frames))
    # A freshly initialised model gives other keypoints: the weights really were restored.
    torch.manual_seed(123)
    fresh = KeypointDetector(Transporter(3), SIZE)
    assert not np.allclose(fresh(frames), detector(frames), atol=1e-3)


def test_loading_a_missing_or_foreign_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="No keypoint model"):
        KeypointDetector.load(tmp_path / "missing.pt")
    with pytest.raises(FileNotFoundError):
        KeypointDetector.load(tmp_path)  # a folder is no model either
    text = tmp_path / "notes.pt"
    text.write_text("not a model\n")
    with pytest.raises(ValueError, match="not a viptl keypoint model"):
        KeypointDetector.load(text)
    other = tmp_path / "other.pt"
    torch.save({"format": 99, "weights": torch.zeros(2)}, other)
    with pytest.raises(ValueError, match="format 1"):
        KeypointDetector.load(other)


# ---------------------------------------------------------------------------------- checkpoints
def _checkpointed(**kwargs) -> TransporterTraining:
    return TransporterTraining(
        n_keypoints=2, image_size=16, steps=7, batch_size=4, embodiments=["human"], checkpoint_every=2, **kwargs
    )


def _weights(detector) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in detector.model.state_dict().items()}


class _Interrupt(Exception):
    pass


def _interrupt_at(monkeypatch, call: int) -> None:
    """Make the ``call``-th loss of the next training raise (a Ctrl-C in the middle of a step)."""
    import viptl.perception.step as step

    real, calls = step.masked_reconstruction_loss, []

    def loss(*args):
        calls.append(1)
        if len(calls) == call:
            raise _Interrupt
        return real(*args)

    monkeypatch.setattr(step, "masked_reconstruction_loss", loss)


def test_an_interrupted_training_continues_from_its_checkpoint_to_the_same_model(synthetic_play, tmp_path, monkeypatch):
    """Interrupted in step 6 of 7, the training has written its state after steps 2 and 4; called again with the
    same checkpoint it does steps 5-7 only, and ends with the weights and losses of an uninterrupted training."""
    whole, whole_report = _checkpointed().train([synthetic_play], progress=False)
    checkpoint = tmp_path / "model.checkpoint.pt"
    with monkeypatch.context() as patch:
        _interrupt_at(patch, 6)
        with pytest.raises(_Interrupt):
            _checkpointed().train([synthetic_play], progress=False, checkpoint=checkpoint)
    assert torch.load(checkpoint, weights_only=False)["step"] == 4
    assert not list(tmp_path.glob(".*.tmp"))  # written by renaming a finished temporary file
    calls = []
    import viptl.perception.step as step

    real = step.masked_reconstruction_loss
    monkeypatch.setattr(step, "masked_reconstruction_loss", lambda *a: calls.append(1) or real(*a))
    resumed, report = _checkpointed().train([synthetic_play], progress=False, checkpoint=checkpoint)
    assert len(calls) == 3 and report.resumed_from == 4 and whole_report.resumed_from == 0
    for key, value in _weights(whole).items():
        assert torch.equal(value, _weights(resumed)[key]), key
    np.testing.assert_array_equal(report.losses, whole_report.losses)


def test_a_checkpoint_of_another_training_or_a_damaged_one_is_set_aside(synthetic_play, tmp_path, caplog):
    """Training then starts from step 0, with the weights a training without the file gets."""
    whole, _ = _checkpointed().train([synthetic_play], progress=False)
    damaged = tmp_path / "damaged.pt"
    damaged.write_bytes(b"not a checkpoint")
    other = tmp_path / "other.pt"
    TransporterTraining(
        n_keypoints=2, image_size=16, steps=9, batch_size=4, embodiments=["human"], checkpoint_every=2
    ).train([synthetic_play], progress=False, checkpoint=other)  # a 9-step training's, written after step 8
    assert torch.load(other, weights_only=False)["steps"] == 9
    for path in (damaged, other):
        caplog.clear()
        detector, report = _checkpointed().train([synthetic_play], progress=False, checkpoint=path)
        assert report.resumed_from == 0 and "cannot be used" in caplog.text
        for key, value in _weights(whole).items():
            assert torch.equal(value, _weights(detector)[key]), key
    with pytest.raises(ValueError, match="checkpoint_every"):
        TransporterTraining(checkpoint_every=0)
