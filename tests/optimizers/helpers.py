"""Checks shared by the optimizer tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from viptl.optimizers.base import Optimizer


def run_optimizer(opt: Optimizer, f: Callable[[np.ndarray], float], n: int) -> list[np.ndarray]:
    """Ask and tell ``n`` times on ``f``; returns the asked points."""
    asks = []
    for _ in range(n):
        x = opt.ask()
        asks.append(x)
        opt.tell(x, f(x))
    return asks


def assert_deterministic_by_seed(make: Callable[[int], Optimizer], f: Callable[[np.ndarray], float], n: int) -> Optimizer:
    """``make(seed)`` builds an optimizer: check that equal seeds give identical asks whatever the
    global torch RNG, that another seed gives others, and that the global RNG is left untouched.

    Returns the second optimizer built with seed 5, after its ``n`` trials.
    """
    torch.manual_seed(123)
    state = torch.get_rng_state()
    a = run_optimizer(make(5), f, n)
    assert torch.equal(torch.get_rng_state(), state)
    torch.manual_seed(999)  # a different global state must not matter
    opt_b = make(5)
    b = run_optimizer(opt_b, f, n)
    c = run_optimizer(make(6), f, n)
    for xa, xb in zip(a, b):
        assert np.array_equal(xa, xb)
    assert not np.allclose(a[0], c[0]) and not np.allclose(a[-1], c[-1])
    return opt_b
