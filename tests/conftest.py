"""Shared fixtures: compose the real configs in ``conf/`` with tiny budgets."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from viptl.run.config import register_configs

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

# Overrides that shrink an episode to a second of simulated time (two half-second periods), the
# keypoint model's training, on 2 s of play, to a few steps, and the imagined warm start to what
# 2 s of play can give. TINY runs the default optimizer (viptl); tiny("bo") another one.
TINY_BASE = [
    "task.n_periods=2",
    "task.period_s=0.5",
    "backend.image_size=32",
    "backend.fps=10",
    "backend.settle_s=0.05",
    "demo.n_periods=2",
    "play.duration_s=2",
    "perception.steps=3",
    "perception.image_size=16",
    "perception.batch_size=2",
    "perception.threads=1",
    "workers=1",  # tiny play data: spawning a process per embodiment costs more than it saves
    "periodicity.min_period_frames=3",
]
# The imagined warm start's: two warm trials from what 2 s of play can give.
TINY_WARM_START = [
    "optimizer.n_warm=2",
    "optimizer.imagined.n_segments=2",
    "optimizer.imagined.segment_steps=3",
    "optimizer.imagined.n_imagined=20",
    "optimizer.imagined.n_top=5",
    "optimizer.imagined.d_seg_fraction=10",
]
TINY_VIPTL = [*TINY_WARM_START, "optimizer.n_pool_candidates=64"]
# viptl's own (and the searches started from its warm start): a short regression for its first warm trial.
TINY_VIPTL_ONLY = ["optimizer.regressor_steps=50"]
TINY = [*TINY_BASE, *TINY_VIPTL, *TINY_VIPTL_ONLY]
#: Each optimizer's tiny settings beyond TINY_BASE.
_TINY_OPTIMIZER = {
    "viptl": [*TINY_VIPTL, *TINY_VIPTL_ONLY],
    "viptl_paper": TINY_VIPTL,
    "cmaes": [*TINY_WARM_START, *TINY_VIPTL_ONLY],
    "lognei": [*TINY_WARM_START, *TINY_VIPTL_ONLY],
}


def tiny(optimizer: str = "viptl") -> list[str]:
    """TINY with ``optimizer`` chosen (the imagined warm start's tiny settings for the options that use it)."""
    return [*TINY_BASE, f"optimizer={optimizer}", *_TINY_OPTIMIZER.get(optimizer, [])]


def compose_config(overrides: list[str] | tuple[str, ...] = (), cache_dir: str | Path | None = None):
    """Compose ``conf/config.yaml`` exactly as ``run.py`` does, with ``overrides``.

    Artefacts go to ``cache_dir`` (default: a per-session temporary folder), never to outputs/.
    """
    register_configs()
    cache = cache_dir or _SESSION_CACHE
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=[f"paths.cache_dir={cache}", *overrides])


_SESSION_CACHE = Path(tempfile.mkdtemp(prefix="viptl-test-cache-"))

if os.environ.get("PYTEST_XDIST_WORKER"):
    # One pytest-xdist worker per core (the README's `pytest -n auto`): torch's own thread pool in
    # each would only oversubscribe the cores. Measured on 2 cores: the suite took 15.7 min in one
    # process, 13.0 min on two workers with torch's default threads, 6.0 min with one thread each.
    torch.set_num_threads(1)


@pytest.fixture
def tiny_cfg():
    return compose_config(TINY)


@pytest.fixture(scope="module")
def one_torch_thread():
    """Tiny models on one torch thread: more threads only add overhead, and stall on a busy machine."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
