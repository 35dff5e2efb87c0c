"""Shared fixtures: compose the real configs in ``conf/`` with tiny budgets."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from viptl.config import register_configs

ROOT = Path(__file__).resolve().parents[1]
CONF = ROOT / "conf"

# Overrides that shrink an episode to about a second of simulated time.
TINY = [
    "task.n_periods=1",
    "task.period_s=1.0",
    "backend.image_size=32",
    "backend.fps=5",
    "backend.settle_s=0.05",
]


def compose_config(overrides: list[str] | tuple[str, ...] = ()):
    """Compose ``conf/config.yaml`` exactly as ``run.py`` does, with ``overrides``."""
    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


@pytest.fixture
def tiny_cfg():
    return compose_config(TINY)
