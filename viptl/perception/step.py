"""One training step of the Transporter: the forward pass, the masked loss and the parameters' gradients,
with the model's two branches on two threads where the CPU has a core for each.

The Transporter runs two CNNs of the same size on both frames of a pair, the encoder Phi and the
keypoint net Psi (:mod:`viptl.perception.transporter`); they meet only in the transport. On a CPU
whose training is pinned to one torch thread, one core does all four passes and their gradients
while the other waits. Side by side, a second thread runs the keypoint net's forward passes while
this one runs the encoder's, and after the transport's and the decoder's gradients (on this thread)
each branch's backward pass runs on its own thread.

The gradients, and so the trained model, are the same bit for bit either way: every operation
still runs on one thread with the same inputs (its sums split as before), the transport's and the
decoder's backward run in one graph in the same order as in ``loss.backward()``, and each branch
parameter receives exactly two gradient contributions, frame ``a``'s and frame ``b``'s, whose
floating-point sum does not depend on which comes first. ``tests/perception/test_step.py`` checks it.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import torch

from viptl.perception.transporter import Transporter, masked_reconstruction_loss


def usable_cores() -> int:
    """Cores this process may run on (its CPU affinity where the OS reports one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def side_by_side_fits(device: torch.device, threads: int | None, cores: int | None = None) -> bool:
    """Whether the branches gain from two threads: on the CPU, with a training pinned to ``threads`` torch
    threads, and ``2 * threads`` cores free for them (``cores``: default, :func:`usable_cores`).

    Unpinned (``threads=None``, torch's one thread per core) or on a GPU, which queues the kernels of
    both branches anyway, they run one after the other.
    """
    cores = usable_cores() if cores is None else cores
    return device.type == "cpu" and threads is not None and 2 * threads <= cores


class TrainingStep:
    """Computes a batch's masked reconstruction loss and leaves its gradients in the model's ``.grad``.

    Args:
        model: the Transporter, in training mode.
        side_by_side: run the keypoint net's passes on a second thread (:func:`side_by_side_fits`
            says where that is faster); the gradients are the same either way.
        threads: torch threads of each operation on the second thread (the training's; None: torch's
            current count).

    Use as a context manager, or call :meth:`close`, so that the second thread ends; a step after
    :meth:`close` runs on this thread alone.
    """

    def __init__(self, model: Transporter, side_by_side: bool, threads: int | None = None) -> None:
        self.model = model
        self._pool = None  # the second thread, while the branches run side by side
        if side_by_side:
            count = torch.get_num_threads() if threads is None else int(threads)
            self._pool = ThreadPoolExecutor(
                1, thread_name_prefix="keypoint-net", initializer=torch.set_num_threads, initargs=(count,)
            )

    def __call__(self, source: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """The loss of reconstructing ``target`` (B, 3, H, W) from ``source`` outside ``mask`` (B, H, W) (a
        scalar tensor, detached); every parameter's ``.grad`` is set to its gradient (earlier ones dropped)."""
        if self._pool is None:
            loss = masked_reconstruction_loss(self.model(source, target), target, mask)
            self.model.zero_grad(set_to_none=True)
            loss.backward()
            return loss.detach()
        return self._side_by_side(source, target, mask)

    def _side_by_side(self, source: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        model = self.model
        model.check_images(source)
        model.check_images(target)
        grad_enabled = torch.is_grad_enabled()  # thread-local in torch: the second thread takes this one's

        def heatmaps() -> tuple[torch.Tensor, torch.Tensor]:
            with torch.set_grad_enabled(grad_enabled):
                return model.keypoint_net(source), model.keypoint_net(target)

        pending = self._pool.submit(heatmaps)
        feat_a, feat_b = model.encoder(source), model.encoder(target)
        heat_a, heat_b = pending.result()
        prediction = model.decoder(model.transported(feat_a, feat_b, heat_a, heat_b))
        loss = masked_reconstruction_loss(prediction, target, mask)

        model.zero_grad(set_to_none=True)
        decoder = list(model.decoder.parameters())
        grads = torch.autograd.grad(loss, [feat_a, feat_b, heat_a, heat_b, *decoder])
        for parameter, grad in zip(decoder, grads[4:]):
            parameter.grad = grad
        pending = self._pool.submit(torch.autograd.backward, [heat_a, heat_b], [grads[2], grads[3]])
        try:
            torch.autograd.backward([feat_a, feat_b], [grads[0], grads[1]])
        finally:
            pending.result()  # the second thread's error, if any, is raised here
        return loss.detach()

    def close(self) -> None:
        """End the second thread (idempotent)."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None

    def __enter__(self) -> TrainingStep:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
