"""The objective interface."""

from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from viptl.core.types import Rollout


@dataclass(frozen=True)
class CompositeForm:
    """How an objective's value is composed of its features: ``offset - weight * sum_i |z_i - target_i|``.

    An objective with this form exposes the features ``z`` (m,) of its last evaluation as
    ``last_features``, so an optimiser can model the m features instead of the one value
    (``optimizer=viptl``'s composite model, :mod:`viptl.search.composite`).

    Attributes:
        target: (m,) what the features are compared with.
        offset: the value of a perfect match.
        weight: > 0, value lost per unit of summed absolute difference.
    """

    target: np.ndarray
    offset: float
    weight: float

    def __post_init__(self) -> None:
        target = np.asarray(self.target, dtype=float).reshape(-1)
        if not np.all(np.isfinite(target)) or target.size == 0:
            raise ValueError("CompositeForm.target must be a non-empty finite vector.")
        if not self.weight > 0:
            raise ValueError(f"CompositeForm.weight must be > 0, got {self.weight}.")
        object.__setattr__(self, "target", target)

    def value(self, features: np.ndarray) -> np.ndarray:
        """The objective of features (..., m): (...)."""
        return self.offset - self.weight * np.abs(np.asarray(features, dtype=float) - self.target).sum(axis=-1)


class Objective(abc.ABC):
    """Maps what a backend observed to a scalar that the optimiser maximises (higher is better).

    Objectives that compare keypoints expose them for recording: ``demo_keypoints`` (F_H, K, 2)
    and ``last_keypoints`` (F_R, K, 2) of the last evaluated execution, (x, y) fractions of the
    image in [0, 1]; ``n_samples`` is N_s, the number of time-aligned frames compared. Others
    leave them None. Objectives that are an L1 distance to a target also give their
    :class:`CompositeForm` as ``form`` and the last evaluation's features (m,) as
    ``last_features``, with ``form.value(last_features)`` equal to the value returned.
    """

    demo_keypoints: np.ndarray | None = None
    last_keypoints: np.ndarray | None = None
    n_samples: int | None = None
    form: CompositeForm | None = None
    last_features: np.ndarray | None = None

    @staticmethod
    def check_config(section) -> None:
        """Raise a clear error if the objective's config section (``cfg.objective``) cannot work,
        cheaply, before the run builds anything (e.g. model weights that are not there). Nothing by default."""

    @abc.abstractmethod
    def __call__(self, rollout: Rollout) -> float:
        """The objective value of one execution."""
