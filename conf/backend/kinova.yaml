# The real robot: a Kinova Gen3 under Cartesian velocity control (twists at 40 Hz on their own thread,
# feedback on the tool pose), a safety box that holds under the arm's reaction time, speed and
# acceleration limits, a watchdog, and a RealSense D435. Needs Kinova's kortex_api wheel and the
# setup's calibration: backend.workspace_low/high (the box, base frame) and backend.task_to_base
# (docs/real_robot.md).
#   backend.arm=sim  the dry run: the task's MuJoCo scene stands in for the arm and the camera.
# The password is read from $VIPTL_KINOVA_PASSWORD only (never a key: configs are saved with runs).
defaults:
  - /schema/backend/kinova@_here_
  - _self_

# Keys and defaults: the arguments of viptl.backends.kinova.backend.KinovaBackend (documented in its docstring);
# `python run.py backend=kinova --cfg job` prints them. Set here only what this option changes.
