"""Uniform random search, the baseline every other optimizer must beat."""

from __future__ import annotations

import numpy as np

from viptl.search.base import Optimizer

__all__ = ["RandomSearch"]


class RandomSearch(Optimizer):
    """Proposes independent uniform samples from the box.

    Proposals do not depend on the observations, so the sequence of asks is a
    function of ``seed`` alone.

    Args:
        bounds: Array-like of shape ``(2, d)`` (row 0 lower, row 1 upper), in
            the problem's units.
        seed: Non-negative integer seed of the ``numpy.random.Generator``.

    Raises:
        ValueError: If ``bounds`` or ``seed`` is invalid.
    """

    def __init__(self, bounds: np.ndarray, seed: int) -> None:
        super().__init__(bounds=bounds, seed=seed)
        self._rng = np.random.default_rng(self.seed)

    def ask(self) -> np.ndarray:
        """Draws one uniform point.

        Returns:
            Array of shape ``(d,)`` inside the bounds, in problem units.
        """
        return self.from_unit(self._rng.random(self.dim))
