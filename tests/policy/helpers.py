"""Waypoints and settings shared by the policy tests."""

from __future__ import annotations

import numpy as np

# One period of a wiping-like loop (m); it ends 20 mm further along x and y than it starts.
WAYPOINTS = np.array(
    [
        [0.50, 0.00, 0.20],
        [0.60, 0.08, 0.20],
        [0.50, 0.12, 0.25],
        [0.40, 0.08, 0.20],
        [0.52, 0.02, 0.20],
    ]
)
SHIFT = WAYPOINTS[-1] - WAYPOINTS[0]
PERIOD_S = 1.0
DT = 0.002
PER = round(PERIOD_S / DT)  # samples per period
N_PERIODS = 4


def drift_removed(waypoints: np.ndarray) -> np.ndarray:
    """w_i = v_i - (i - 1) / (L - 1) * (v_L - v_1), written out independently of the module."""
    n = len(waypoints)
    return np.array([waypoints[i] - i / (n - 1) * (waypoints[-1] - waypoints[0]) for i in range(n)])


def fast_waypoints() -> np.ndarray:
    """A wide period (0.4 m strokes in 1 s): far above 0.5 m/s as it is."""
    return np.array([[-0.2, 0.0, 0.1], [0.0, 0.1, 0.1], [0.2, 0.0, 0.1], [0.0, -0.1, 0.1], [-0.2, 0.05, 0.1]])
