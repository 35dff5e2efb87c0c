"""viptl: teach a robot a periodic manipulation skill from one human video."""

import os

# Offscreen rendering without a display; set MUJOCO_GL yourself (e.g. glfw) to override.
os.environ.setdefault("MUJOCO_GL", "egl")

__version__ = "0.1.0"
