"""Ask/tell optimizer interface shared by every black-box optimizer in viptl.

An optimizer proposes a point with :meth:`Optimizer.ask`, the experiment loop
runs one (expensive) trial with it and reports the scalar return with
:meth:`Optimizer.tell`. All optimizers *maximise*.

Optimizers are built by the experiment loop from Hydra ``_partial_`` factories,
so every concrete class must accept ``bounds`` and ``seed`` as keyword
arguments; all further arguments are hyper-parameters of the method.
"""

from __future__ import annotations

import abc
import functools
import numbers
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["Optimizer", "validate_bounds", "validate_points"]


def validate_bounds(bounds: Any) -> np.ndarray:
    """Checks and converts a box description.

    Args:
        bounds: Array-like of shape ``(2, d)``: row 0 holds the lower and row 1
            the upper bound of every coordinate, in the problem's units.

    Returns:
        A float64 copy of ``bounds`` with shape ``(2, d)``.

    Raises:
        ValueError: If ``bounds`` is not numeric, does not have shape
            ``(2, d)`` with ``d >= 1``, contains non-finite values, or has a
            coordinate whose lower bound is not strictly below its upper bound.
    """
    try:
        arr = np.array(bounds, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"bounds must be a numeric array of shape (2, d); got {bounds!r}") from err
    if arr.ndim != 2 or arr.shape[0] != 2 or arr.shape[1] < 1:
        raise ValueError(f"bounds must have shape (2, d) with d >= 1 (row 0 lower, row 1 upper); got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"bounds must be finite; got {arr.tolist()}")
    bad = np.flatnonzero(arr[0] >= arr[1])
    if bad.size:
        detail = ", ".join(f"dim {i}: lower={arr[0, i]!r} >= upper={arr[1, i]!r}" for i in bad[:5])
        more = f" (and {bad.size - 5} more)" if bad.size > 5 else ""
        raise ValueError(f"bounds must satisfy lower < upper in every dimension; {detail}{more}")
    return arr


def validate_points(points: Any, bounds: np.ndarray, name: str, *, atol: float = 1e-9) -> np.ndarray:
    """Checks a set of points against a box.

    Args:
        points: Array-like of shape ``(m, d)`` (a single ``(d,)`` point is
            accepted and promoted to ``(1, d)``), in the problem's units.
        bounds: Validated bounds of shape ``(2, d)``.
        name: Argument name used in error messages.
        atol: Absolute slack, as a fraction of each coordinate's range
            ``upper - lower``, allowed outside the box for round-off.

    Returns:
        A float64 copy of ``points`` of shape ``(m, d)``, clipped to the box
        (which only removes round-off within ``atol``).

    Raises:
        ValueError: If ``points`` has the wrong shape, is non-finite, or lies
            outside ``bounds``.
    """
    d = bounds.shape[1]
    try:
        arr = np.array(points, dtype=np.float64)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name} must be a numeric array of shape (m, {d}); got {points!r}") from err
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != d or arr.shape[0] < 1:
        raise ValueError(f"{name} must have shape (m, {d}) with m >= 1; got shape {np.shape(points)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    slack = atol * (bounds[1] - bounds[0])
    outside = (arr < bounds[0] - slack) | (arr > bounds[1] + slack)
    if np.any(outside):
        rows, cols = np.nonzero(outside)
        raise ValueError(
            f"{name} must lie inside bounds; row {rows[0]} dim {cols[0]} has value "
            f"{arr[rows[0], cols[0]]!r} outside [{bounds[0, cols[0]]!r}, {bounds[1, cols[0]]!r}] "
            f"({rows.size} violations in total)"
        )
    return np.clip(arr, bounds[0], bounds[1])


def _timed_ask(ask: Callable[[Optimizer], np.ndarray]) -> Callable[[Optimizer], np.ndarray]:
    """Wraps a subclass's ``ask`` so it records wall time and checks its output."""

    @functools.wraps(ask)
    def wrapper(self: Optimizer) -> np.ndarray:
        start = time.perf_counter()
        x = ask(self)
        x = np.array(x, dtype=np.float64).reshape(-1)
        if x.shape != (self.dim,):
            raise RuntimeError(f"{type(self).__name__}.ask returned shape {x.shape}, expected ({self.dim},)")
        # Guard against round-off from unit-cube mappings.
        x = np.clip(x, self.bounds[0], self.bounds[1])
        # Nested calls (a subclass calling super().ask()) are fine: the outermost
        # wrapper finishes last and its measurement is the one that remains.
        self.last_ask_seconds = time.perf_counter() - start
        self.n_asked += 1
        return x

    wrapper._viptl_timed = True  # type: ignore[attr-defined]
    return wrapper


class Optimizer(abc.ABC):
    """Ask/tell maximiser over a box.

    Subclasses implement :meth:`ask`; the base class stores observations,
    validates inputs and wraps every subclass's ``ask`` so that each call

    * records its wall time in :attr:`last_ask_seconds` (seconds),
    * returns a fresh float64 array of shape ``(d,)`` clipped to the bounds,
    * increments :attr:`n_asked`.

    Attributes:
        bounds: Array of shape ``(2, d)``, row 0 lower and row 1 upper bound, in
            the problem's units.
        dim: Number of coordinates ``d``.
        seed: Seed of the optimizer's random streams.
        last_ask_seconds: Wall time of the most recent :meth:`ask` in seconds,
            or ``None`` before the first ask.
        n_asked: Number of completed :meth:`ask` calls.

    Args:
        bounds: Array-like of shape ``(2, d)`` (row 0 lower, row 1 upper) in the
            problem's units; must be finite with lower < upper.
        seed: Non-negative integer seed; equal seeds (and equal observations)
            give identical proposal sequences.

    Raises:
        ValueError: If ``bounds`` or ``seed`` is invalid.
    """

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        ask = cls.__dict__.get("ask")
        if ask is not None and callable(ask) and not getattr(ask, "_viptl_timed", False):
            cls.ask = _timed_ask(ask)  # type: ignore[method-assign]

    def __init__(self, bounds: np.ndarray, seed: int) -> None:
        self.bounds: np.ndarray = validate_bounds(bounds)
        self.bounds.setflags(write=False)
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer; got {seed!r}")
        self.seed: int = int(seed)
        self.dim: int = int(self.bounds.shape[1])
        self.last_ask_seconds: float | None = None
        self.n_asked: int = 0
        self._X: list[np.ndarray] = []
        self._Y: list[float] = []
        self._F: list[np.ndarray | None] = []

    @abc.abstractmethod
    def ask(self) -> np.ndarray:
        """Proposes the next point to evaluate.

        Returns:
            Array of shape ``(d,)`` inside :attr:`bounds`, in the problem's units.
        """

    def tell(self, x: np.ndarray, y: float, features: np.ndarray | None = None) -> None:
        """Records one observation.

        Args:
            x: Evaluated point, shape ``(d,)`` (``(1, d)`` is accepted), in the
                problem's units; must be finite and inside :attr:`bounds`.
            y: Observed objective value (higher is better); must be finite.
            features: The objective's features of this evaluation, shape ``(m,)``
                (``Objective.last_features``; ``y`` is composed of them), or None.
                Stored for optimizers that model them (:attr:`F`); others ignore them.

        Raises:
            ValueError: If ``x`` has the wrong shape, is non-finite or outside
                the bounds, or if ``y`` is not a finite real number.
        """
        x_arr = np.asarray(x, dtype=np.float64)
        if x_arr.shape not in ((self.dim,), (1, self.dim)):
            raise ValueError(f"tell: x must have shape ({self.dim},); got shape {x_arr.shape}")
        x_arr = validate_points(x_arr.reshape(1, self.dim), self.bounds, "tell: x")[0]
        try:
            y_val = float(y)
        except (TypeError, ValueError) as err:
            raise ValueError(f"tell: y must be a finite real number; got {y!r}") from err
        if not np.isfinite(y_val):
            raise ValueError(
                f"tell: y must be finite; got {y_val!r}. Map failed trials to a finite penalty "
                "before telling the optimizer."
            )
        f_arr = None
        if features is not None:
            f_arr = np.array(features, dtype=np.float64).reshape(-1)
            if not np.all(np.isfinite(f_arr)):
                raise ValueError("tell: features must be finite")
            previous = next((f for f in self._F if f is not None), None)
            if previous is not None and previous.shape != f_arr.shape:
                raise ValueError(f"tell: features must keep one length; got {f_arr.size} after {previous.size}")
        self._X.append(x_arr)
        self._Y.append(y_val)
        self._F.append(f_arr)
        self._on_tell(x_arr, y_val)

    def _on_tell(self, x: np.ndarray, y: float) -> None:
        """Hook for subclasses, called after an observation has been stored.

        Args:
            x: The validated point, shape ``(d,)``, problem units.
            y: The validated finite value.
        """

    def describe(self) -> dict:
        """JSON-ready figures about the optimizer's internal state for the run's summary (none by default)."""
        return {}

    def save_artifacts(self, folder: Path) -> list[Path]:
        """Writes what the optimizer built before the trials (e.g. warm-start candidates) into the
        run folder ``folder``; returns the files written (none by default)."""
        return []

    @property
    def X(self) -> np.ndarray:
        """Observed points, shape ``(n, d)`` in problem units (``(0, d)`` if none)."""
        if not self._X:
            return np.empty((0, self.dim), dtype=np.float64)
        return np.stack(self._X, axis=0)

    @property
    def Y(self) -> np.ndarray:
        """Observed values, shape ``(n,)``."""
        return np.asarray(self._Y, dtype=np.float64)

    @property
    def F(self) -> np.ndarray | None:
        """Observed features, shape ``(n, m)``, or None unless every observation was told with features."""
        if not self._F or any(f is None for f in self._F):
            return None
        return np.stack(self._F, axis=0)

    def observation(self, i: int) -> tuple[np.ndarray, float, np.ndarray | None]:
        """The ``i``-th observation told: x (d,) in problem units, y, and its features (m,) or None."""
        f = self._F[i]
        return self._X[i].copy(), float(self._Y[i]), None if f is None else f.copy()

    @property
    def n_observed(self) -> int:
        """Number of observations told so far."""
        return len(self._Y)

    @property
    def best(self) -> tuple[np.ndarray, float]:
        """Best observation so far (first one on ties).

        Returns:
            Tuple ``(x, y)`` with ``x`` of shape ``(d,)`` in problem units and
            ``y`` its observed value.

        Raises:
            RuntimeError: If nothing has been observed yet.
        """
        if not self._Y:
            raise RuntimeError(f"{type(self).__name__}.best: no observation has been told yet")
        i = int(np.argmax(self._Y))
        return self._X[i].copy(), float(self._Y[i])

    def to_unit(self, x: np.ndarray) -> np.ndarray:
        """Maps points from the problem's box to the unit cube.

        Args:
            x: Array of shape ``(..., d)`` in problem units.

        Returns:
            Array of shape ``(..., d)`` in ``[0, 1]^d`` for points inside the box.
        """
        lo, hi = self.bounds
        return (np.asarray(x, dtype=np.float64) - lo) / (hi - lo)

    def from_unit(self, u: np.ndarray) -> np.ndarray:
        """Maps points from the unit cube to the problem's box.

        Args:
            u: Array of shape ``(..., d)`` in ``[0, 1]^d``.

        Returns:
            Array of shape ``(..., d)`` in problem units, clipped to the box.
        """
        lo, hi = self.bounds
        x = lo + np.asarray(u, dtype=np.float64) * (hi - lo)
        return np.clip(x, lo, hi)
