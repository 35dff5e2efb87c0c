"""Checks shared by the optimizer tests."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from viptl.methods.warm_start import DemoCycles, WarmStartData
from viptl.search.base import Optimizer

#: The waypoint box of the hand-made play data (metres).
LOW, HIGH = np.array([-0.2, -0.2, 0.4]), np.array([0.2, 0.2, 0.5])


def random_walk_play(n_frames=600, episode_len=100, seed=0, period_frames=None) -> WarmStartData:
    """A random walk in the box; keypoints are a fixed function of the end effector (so they 'see' it).

    The clip is 20 consecutive play frames' keypoints; the "demo" (``demo_cycles``) the 30 play frames
    from the clip's first, read as three periods of 10 frames.
    """
    rng = np.random.default_rng(seed)
    steps = rng.normal(0, 0.01, (n_frames, 3))
    ee = np.clip(np.cumsum(steps, axis=0) * [1, 1, 0.2] + (LOW + HIGH) / 2, LOW, HIGH)
    kp = np.stack(
        [(ee[:, :2] - LOW[:2]) / (HIGH[:2] - LOW[:2]), 1 - (ee[:, :2] - LOW[:2]) / (HIGH[:2] - LOW[:2])], axis=1
    )
    start = rng.integers(0, n_frames - 30)
    clip = kp[start + np.arange(20)]
    return WarmStartData(
        ee_positions=ee,
        episode=np.arange(n_frames) // episode_len,
        play_keypoints=kp,
        clip_keypoints=clip,
        period_frames=period_frames,
        demo_cycles=DemoCycles(kp[start : start + 30], period_frames=10.0),
    )


def run_optimizer(opt: Optimizer, f: Callable[[np.ndarray], float], n: int) -> list[np.ndarray]:
    """Ask and tell ``n`` times on ``f``; returns the asked points."""
    asks = []
    for _ in range(n):
        x = opt.ask()
        asks.append(x)
        opt.tell(x, f(x))
    return asks


def assert_deterministic_by_seed(
    make: Callable[[int], Optimizer], f: Callable[[np.ndarray], float], n: int
) -> Optimizer:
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


def seeded_problem(
    seed: int, n_waypoints: int = 7, n_candidates: int = 100, spread: float = 0.08, roughness: float = 0.03
):
    """A 3 L-dimensional maximisation problem whose optimum lies near, not at, a ranked candidate set.

    ``f(x) = -|A (u - c)|^2 + roughness * r(u)`` with ``u`` the point in the unit cube of the waypoint
    box (:data:`LOW`, :data:`HIGH` per waypoint), ``A`` a random rotation with per-axis scales in
    [0.5, 3] (condition number up to 36), ``c`` the optimum in [0.25, 0.75]^d, and ``r`` a
    deterministic ripple of unit amplitude and wavelength ~0.16 (32 random plane waves), like the
    small-scale effects of contact in the simulator. The candidates are ``c`` plus N(0, spread^2)
    per coordinate, ranked best first by their value plus noise of half their spread (imagined
    rankings are imperfect).

    Returns:
        ``(f, candidates, bounds)``: ``f`` maps (3 L,) metres to a float; ``candidates`` are
        ready :class:`~viptl.methods.imagined.ImaginedCandidates`; ``bounds`` (2, 3 L).
    """
    from viptl.methods.imagined import ImaginedCandidates

    d = 3 * n_waypoints
    low, high = np.tile(LOW, n_waypoints), np.tile(HIGH, n_waypoints)
    rng = np.random.default_rng([seed, 2024])
    centre = rng.uniform(0.25, 0.75, d)
    q, _ = np.linalg.qr(rng.normal(size=(d, d)))
    a = q * np.exp(rng.uniform(np.log(0.5), np.log(3.0), d))
    waves = rng.normal(size=(32, d))
    waves *= 40.0 / np.linalg.norm(waves, axis=1, keepdims=True)
    phases = rng.uniform(0.0, 2 * np.pi, 32)

    def f_unit(u: np.ndarray) -> float:
        ripple = np.sqrt(2.0) * float(np.mean(np.sin(waves @ u + phases)))
        return -float(np.sum((a @ (u - centre)) ** 2)) + roughness * ripple

    units = np.clip(centre + rng.normal(0.0, spread, (n_candidates, d)), 0.0, 1.0)
    values = np.array([f_unit(u) for u in units])
    order = np.argsort(-(values + 0.5 * values.std() * rng.normal(size=n_candidates)))
    waypoints = (low + units[order] * (high - low)).reshape(n_candidates, n_waypoints, 3)
    candidates = ImaginedCandidates(
        waypoints=waypoints,
        distances=np.linspace(0.1, 0.2, n_candidates),
        segments=np.zeros((n_candidates, 10), int),
        displacement=0.0,
        d_seg=0.0,
        n_imagined=n_candidates,
        n_dead_ends=0,
        segment_steps=3,
    )
    return (lambda x: f_unit((np.asarray(x) - low) / (high - low))), candidates, np.stack([low, high])
