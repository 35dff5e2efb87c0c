"""The real-robot backend: a Kinova Gen3 under Cartesian velocity control with a RealSense D435 (``backend=kinova``)."""

from viptl.backends.kinova.backend import KinovaBackend, UnsafeTrajectory, WatchdogError

__all__ = ["KinovaBackend", "UnsafeTrajectory", "WatchdogError"]
