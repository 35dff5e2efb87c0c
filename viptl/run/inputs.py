"""The run-time inputs a method may ask for: declared once, here.

A method (``optimizer=``) names in its constructor the inputs it needs; the run passes exactly
those (:meth:`MethodInputs.for_factory`), and the config schemas leave them out
(:mod:`viptl.run.config`), since they come from the run, not from the config.
"""

from __future__ import annotations

import dataclasses
import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class MethodInputs:
    """What the run can give a method when it builds it.

    Attributes:
        bounds: (2, 3 L) low and high of the flattened waypoints ``[x1, y1, z1, x2, ...]``, metres.
        seed: the run's seed (``seed=``), >= 0.
        warm_start: a callable returning the run's robot play and demo keypoints
            (:class:`viptl.run.warm_start.WarmStartSource`; nothing is loaded until it is called).
        objective_form: the objective's :class:`~viptl.objectives.base.CompositeForm` (None when the
            objective is not a distance between features).
        keypoints: the run's keypoint model source (:class:`viptl.artifacts.chain.KeypointModelSource`).
        duration_s: how long an execution lasts, seconds (n_rep periods of the task's period).
        limits: the backend's :class:`~viptl.policy.limits.MotionLimits` (speed bound, box, start).
    """

    bounds: np.ndarray
    seed: int
    warm_start: Callable[..., Any]
    objective_form: Any
    keypoints: Any
    duration_s: float
    limits: Any

    def for_factory(self, factory: Callable[..., Any]) -> dict[str, Any]:
        """The inputs that ``factory`` (a method's constructor, or a partial of it) names."""
        accepts = inspect.signature(factory).parameters
        return {name: getattr(self, name) for name in NAMES if name in accepts}


NAMES: tuple[str, ...] = tuple(field.name for field in dataclasses.fields(MethodInputs))
"""The names of the run-time inputs, in declaration order."""
