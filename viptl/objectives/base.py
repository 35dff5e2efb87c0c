"""The objective interface."""

from __future__ import annotations

import abc

from viptl.types import Rollout


class Objective(abc.ABC):
    """Maps what a backend observed to a scalar that the optimiser maximises (higher is better)."""

    @abc.abstractmethod
    def __call__(self, rollout: Rollout) -> float:
        """The objective value of one execution."""
