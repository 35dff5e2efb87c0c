"""MuJoCo backend: a kinematic end effector acting on the task's deformable objects."""

from viptl.backends.mujoco.backend import MujocoBackend
from viptl.backends.mujoco.physics import Physics

__all__ = ["MujocoBackend", "Physics"]
