"""Benchmarks of viptl, run as modules from the repository root: ``python -m benchmarks.<name> --help``.

Each module's docstring says what it measures and how; the figures go to ``benchmarks/results/<name>.md``.
Importing the package imports :mod:`viptl` first, which sets ``MUJOCO_GL`` before any benchmark imports mujoco.
"""

import viptl  # noqa: F401
