"""A small MLP whose initial weights come from a generator of its own (the learned baselines' networks)."""

from __future__ import annotations

import math

import torch
from torch import nn


def seeded_mlp(sizes: list[int], generator: torch.Generator) -> nn.Sequential:
    """``Linear, ReLU, ..., Linear`` through the layer widths ``sizes`` (inputs first, outputs last).

    Every layer is initialised as torch's ``Linear`` default, weight then bias uniform in
    ±1/sqrt(fan_in), drawn from ``generator`` only: the layers are made on the meta device, so
    the global torch generator is neither used nor advanced, and equal seeds give equal networks.
    Their parameters are then replaced by empty CPU tensors (``Module.to_empty`` would do the
    same through torch's reference operators, whose first use imports sympy).
    """
    modules: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        linear = nn.Linear(a, b, device="meta")
        linear.weight = nn.Parameter(torch.empty(b, a))
        linear.bias = nn.Parameter(torch.empty(b))
        bound = 1.0 / math.sqrt(a)
        with torch.no_grad():
            linear.weight.uniform_(-bound, bound, generator=generator)
            linear.bias.uniform_(-bound, bound, generator=generator)
        modules.append(linear)
        if i < len(sizes) - 2:
            modules.append(nn.ReLU())
    return nn.Sequential(*modules)
