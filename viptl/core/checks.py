"""Argument checks shared by the components that are also used as libraries (optimizers, rDMP).

Through ``run.py`` the typed config already guarantees a value's type; these checks are for the
domain (ranges, finiteness) and for callers that construct a component directly from Python,
where an ``n_basis=2.5`` or a ``True`` must not slip through as a number. Each raises
``ValueError`` naming the argument, the rule and the value.
"""

from __future__ import annotations

import math
import numbers
from typing import Any


def integer(name: str, value: Any, minimum: int | None = None) -> int:
    """``value`` as an int, refusing bools, floats (even 2.0) and values below ``minimum``."""
    if hasattr(value, "ndim") and value.ndim == 0:  # a 0-d array
        value = value.item()
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name} must be an integer, got {value!r}")
    if minimum is not None and value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value!r}")
    return int(value)


def optional_integer(name: str, value: Any, minimum: int | None = None) -> int | None:
    """:func:`integer`, or None for None."""
    return None if value is None else integer(name, value, minimum)


def real(name: str, value: Any, minimum: float | None = None, *, strict: bool = False) -> float:
    """``value`` as a finite float, above ``minimum`` (``strict``) or at least it.

    Refuses bools, non-numbers, NaN and infinities.
    """
    if isinstance(value, bool):
        raise ValueError(f"{name} must be a number, got {value!r}")
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {out}")
    if minimum is not None and (out < minimum or (strict and out == minimum)):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {minimum:g}, got {out!r}")
    return out


def positive(name: str, value: Any) -> float:
    """:func:`real` strictly above 0."""
    return real(name, value, 0.0, strict=True)
