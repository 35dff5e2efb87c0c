"""MJCF of the agents that hold the task's objects. Every agent is one mocap body."""

from __future__ import annotations

import numpy as np

EE_BODY = "ee"
"""Name of the end-effector (mocap) body of every agent."""


def robot_gripper(pos: np.ndarray) -> str:
    """A grey parallel-jaw gripper on a wrist, as a kinematic (mocap) body at ``pos`` (metres).

    The geoms are visual only (no contacts): the held object is attached by equality constraints.
    """
    x, y, z = (float(v) for v in pos)
    return f"""
    <body name="{EE_BODY}" mocap="true" pos="{x} {y} {z}">
      <geom name="ee_wrist" type="cylinder" size="0.028 0.05" pos="0 0 0.11" material="metal" contype="0" conaffinity="0"/>
      <geom name="ee_palm" type="box" size="0.045 0.02 0.012" pos="0 0 0.05" material="metal" contype="0" conaffinity="0"/>
      <geom name="ee_finger_l" type="box" size="0.008 0.012 0.022" pos="-0.03 0 0.02" material="dark_metal" contype="0" conaffinity="0"/>
      <geom name="ee_finger_r" type="box" size="0.008 0.012 0.022" pos="0.03 0 0.02" material="dark_metal" contype="0" conaffinity="0"/>
    </body>"""


ROBOT_ASSETS = """
    <material name="metal" rgba="0.62 0.64 0.68 1" specular="0.6" shininess="0.6"/>
    <material name="dark_metal" rgba="0.32 0.33 0.36 1" specular="0.4"/>"""
