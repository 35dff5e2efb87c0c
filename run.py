"""viptl's entry point: ``python run.py [group=option ...] [key=value ...]``; see README.md."""

import sys

import hydra
from omegaconf import DictConfig

from viptl.run.config import register_configs
from viptl.run.resume import check_command_line

register_configs()

# Hydra's argument parser rejects overrides on both sides of a flag ("run.py task=rope -m
# seed=0,1,2" fails with "unrecognized arguments"); -m/--multirun take no value, so moving them
# to the front keeps the command's meaning and lets it run as typed.
_MULTIRUN = ("-m", "--multirun")
sys.argv = [sys.argv[0], *[a for a in sys.argv[1:] if a in _MULTIRUN], *[a for a in sys.argv[1:] if a not in _MULTIRUN]]


@hydra.main(version_base="1.3", config_path="conf", config_name="config")
def main(cfg: DictConfig) -> float:
    from viptl.run.experiment import run

    return run(cfg)


if __name__ == "__main__":
    if (problem := check_command_line(sys.argv[1:])) is not None:  # before Hydra creates any folder
        sys.exit(f"error: {problem}")
    main()
