"""The configs of ``conf/``, composed as ``run.py`` composes them, and the options of a config group."""

from __future__ import annotations

from pathlib import Path

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from omegaconf import DictConfig

from viptl.run.config import register_configs

ROOT = Path(__file__).resolve().parents[1]
"""The repository root: ``conf/`` and ``run.py`` are under it."""
CONF = ROOT / "conf"


def compose(overrides: list[str] | tuple[str, ...] = ()) -> DictConfig:
    """``conf/config.yaml`` with Hydra ``overrides`` (``key=value`` strings), as ``run.py`` composes it."""
    register_configs()
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return hydra_compose(config_name="config", overrides=list(overrides))


def options(group: str) -> list[str]:
    """Sorted names of the options of the config group ``conf/<group>/`` (its ``*.yaml`` files)."""
    return sorted(p.stem for p in (CONF / group).glob("*.yaml"))
