"""The learned baselines' networks: initial weights from their own generator only."""

from __future__ import annotations

import math

import torch
from torch import nn

from viptl.core.mlp import seeded_mlp


def test_layers_are_drawn_from_the_generator_in_order_weight_then_bias():
    sizes = [5, 7, 3]
    net = seeded_mlp(sizes, torch.Generator().manual_seed(4))
    expected = torch.Generator().manual_seed(4)
    linears = [m for m in net if isinstance(m, nn.Linear)]
    assert [type(m) for m in net] == [nn.Linear, nn.ReLU, nn.Linear]
    for layer, (a, b) in zip(linears, zip(sizes[:-1], sizes[1:])):
        bound = 1.0 / math.sqrt(a)
        weight = torch.empty(b, a).uniform_(-bound, bound, generator=expected)
        bias = torch.empty(b).uniform_(-bound, bound, generator=expected)
        assert layer.weight.device.type == "cpu" and layer.weight.requires_grad
        torch.testing.assert_close(layer.weight.detach(), weight, rtol=0, atol=0)
        torch.testing.assert_close(layer.bias.detach(), bias, rtol=0, atol=0)
    assert [n for n, _ in net.named_parameters()] == ["0.weight", "0.bias", "2.weight", "2.bias"]


def test_the_global_generator_is_left_alone():
    state = torch.random.get_rng_state()
    seeded_mlp([4, 8, 8, 2], torch.Generator().manual_seed(0))
    assert torch.equal(torch.random.get_rng_state(), state)
    out = seeded_mlp([4, 8, 2], torch.Generator().manual_seed(1))(torch.ones(3, 4))
    assert out.shape == (3, 2)
