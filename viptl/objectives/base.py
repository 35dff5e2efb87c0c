"""The objective interface."""

from __future__ import annotations

import abc

import numpy as np

from viptl.types import Rollout


class Objective(abc.ABC):
    """Maps what a backend observed to a scalar that the optimiser maximises (higher is better).

    Objectives that compare keypoints expose them for recording: ``demo_keypoints`` (F_H, K, 2)
    and ``last_keypoints`` (F_R, K, 2) of the last evaluated execution, (x, y) fractions of the
    image in [0, 1]; ``n_samples`` is N_s, the number of time-aligned frames compared. Others
    leave them None.
    """

    demo_keypoints: np.ndarray | None = None
    last_keypoints: np.ndarray | None = None
    n_samples: int | None = None

    @abc.abstractmethod
    def __call__(self, rollout: Rollout) -> float:
        """The objective value of one execution."""
