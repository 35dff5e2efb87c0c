"""The protection zones that fence the safety box on the arm itself.

Kortex protection zones are regions the tool may not enter; a box the tool must stay in is fenced
by its complement, six axis-aligned slabs outside its faces (:func:`box_slabs`), which
:meth:`viptl.backends.kinova.kortex.KortexArm.apply_limits` creates on the arm. Pure geometry: no
Kortex here. Units: metres, base frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Slab:
    """One protection zone around the box: an axis-aligned rectangular prism outside one face.

    Attributes:
        name: the face it covers, e.g. ``"x-low"`` (the prism below ``low[0]``).
        center: (3,) its centre in the base frame, m.
        size: (3,) its edge lengths along x, y, z, m.
    """

    name: str
    center: np.ndarray
    size: np.ndarray


def box_slabs(low: np.ndarray, high: np.ndarray, thickness: float) -> list[Slab]:
    """The six slabs, ``thickness`` thick, that together cover the shell around the box.

    Kortex protection zones are regions the tool may not enter, so a box the tool must stay in is
    fenced by its complement: one slab outside each face, each as wide as the box plus
    ``thickness`` on every side, so edges and corners are covered too. Their union is every point
    outside the box whose distance to it along each axis is at most ``thickness`` (Chebyshev
    distance), and no point inside the box: a tool starting inside cannot get out without
    entering a slab.

    Args:
        low, high: (3,) the box's corners in the base frame, m (``low < high`` on every axis).
        thickness: the slabs' thickness, m (> 0).

    Returns:
        The slabs in the order x-low, x-high, y-low, y-high, z-low, z-high.
    """
    low, high = np.asarray(low, float), np.asarray(high, float)
    center, size = (low + high) / 2.0, high - low
    slabs = []
    for axis, label in enumerate("xyz"):
        for side, face, sign in (("low", low[axis], -1.0), ("high", high[axis], 1.0)):
            c, s = center.copy(), size + 2.0 * thickness
            c[axis], s[axis] = face + sign * thickness / 2.0, thickness
            slabs.append(Slab(name=f"{label}-{side}", center=c, size=s))
    return slabs
