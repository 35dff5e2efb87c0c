"""A training step with the Transporter's two branches on two threads gives the one-thread step's gradients
bit for bit, and so the same trained model."""

import numpy as np
import pytest
import torch

import viptl  # noqa: F401  (sets MUJOCO_GL before anything imports mujoco)
from viptl.core.types import Video
from viptl.data.play import PlayData
from viptl.perception import training as training_module
from viptl.perception.step import TrainingStep, side_by_side_fits
from viptl.perception.training import TransporterTraining
from viptl.perception.transporter import Transporter, masked_reconstruction_loss

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _batches(n: int, size: int = 16, batch: int = 4, seed: int = 0):
    """``n`` (source, target, mask) batches of random images and masks."""
    gen = torch.Generator().manual_seed(seed)
    for _ in range(n):
        source = torch.rand(batch, 3, size, size, generator=gen)
        target = torch.rand(batch, 3, size, size, generator=gen)
        yield source, target, torch.rand(batch, size, size, generator=gen) < 0.2


def _train(side_by_side: bool, steps: int = 4) -> tuple[dict, list[float]]:
    """Weights, batch-norm statistics and losses after ``steps`` Adam steps from seed 0's initial weights."""
    torch.manual_seed(0)
    model = Transporter(n_keypoints=3).train()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    losses = []
    with TrainingStep(model, side_by_side, threads=1) as step:
        for source, target, mask in _batches(steps):
            losses.append(step(source, target, mask).item())
            opt.step()
    return model.state_dict(), losses


def test_side_by_side_steps_train_the_one_thread_steps_weights_bit_for_bit():
    serial, serial_losses = _train(side_by_side=False)
    parallel, parallel_losses = _train(side_by_side=True)
    assert parallel_losses == serial_losses
    assert serial.keys() == parallel.keys()
    for name in serial:  # weights and batch-norm running statistics alike
        assert torch.equal(serial[name], parallel[name]), name
    # The steps did train: the weights moved from their initial values.
    torch.manual_seed(0)
    initial = Transporter(n_keypoints=3).state_dict()
    assert not torch.equal(initial["decoder.0.weight"], serial["decoder.0.weight"])


@pytest.mark.parametrize("side_by_side", [False, True])
def test_a_step_leaves_the_gradients_of_loss_backward_and_drops_earlier_ones(side_by_side):
    torch.manual_seed(1)
    model = Transporter(n_keypoints=2).train()
    reference = Transporter(n_keypoints=2).train()
    reference.load_state_dict(model.state_dict())
    source, target, mask = next(_batches(1, seed=3))

    expected = masked_reconstruction_loss(reference(source, target), target, mask)
    expected.backward()
    for parameter in model.parameters():  # stale gradients a step must not add to
        parameter.grad = torch.full_like(parameter, 7.0)
    with TrainingStep(model, side_by_side, threads=1) as step:
        loss = step(source, target, mask)

    assert not loss.requires_grad and loss.item() == expected.item()
    for (name, got), want in zip(model.named_parameters(), reference.parameters()):
        assert torch.equal(got.grad, want.grad), name


def test_an_error_on_the_second_thread_reaches_the_caller():
    model = Transporter(n_keypoints=2).train()

    def broken(images):
        raise RuntimeError("the keypoint net failed")

    model.keypoint_net.forward = broken
    source, target, mask = next(_batches(1))
    step = TrainingStep(model, side_by_side=True, threads=1)
    with pytest.raises(RuntimeError, match="the keypoint net failed"):
        step(source, target, mask)
    step.close()
    step.close()  # idempotent
    with TrainingStep(Transporter(2), side_by_side=True) as step, pytest.raises(ValueError, match=r"\(B, 3, H, W\)"):
        step(source[:, :2], target, mask)


def test_side_by_side_only_on_a_pinned_cpu_training_with_a_core_per_branch():
    cpu, gpu = torch.device("cpu"), torch.device("cuda")
    assert side_by_side_fits(cpu, threads=1, cores=2)
    assert side_by_side_fits(cpu, threads=2, cores=4)
    assert not side_by_side_fits(cpu, threads=1, cores=1)
    assert not side_by_side_fits(cpu, threads=2, cores=3)
    assert not side_by_side_fits(cpu, threads=None, cores=16)  # unpinned: torch already uses every core
    assert not side_by_side_fits(gpu, threads=1, cores=16)


def test_a_training_gives_the_same_model_whether_its_branches_run_side_by_side(monkeypatch):
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, size=(30, 16, 16, 3), dtype=np.uint8)
    masks = rng.uniform(size=(30, 16, 16)) < 0.1
    play = PlayData(Video(frames=frames, fps=10.0, agent_masks=masks), "human", np.arange(30) // 10)
    training = TransporterTraining(n_keypoints=2, image_size=16, steps=3, batch_size=4, embodiments=["human"])

    def trained(side_by_side: bool):
        chosen = []

        def fits(device, threads):
            chosen.append((device.type, threads))
            return side_by_side

        monkeypatch.setattr(training_module, "side_by_side_fits", fits)
        detector, report = training.train([play], progress=False)
        assert chosen == [("cpu", 1)]
        return detector.model.state_dict(), report.losses

    serial, serial_losses = trained(False)
    parallel, parallel_losses = trained(True)
    np.testing.assert_array_equal(serial_losses, parallel_losses)
    assert all(torch.equal(serial[name], parallel[name]) for name in serial)
