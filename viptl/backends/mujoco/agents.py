"""MJCF of the embodiments that hold the task's objects: a robot gripper and a human hand.

Every embodiment is one mocap body named ``ee`` whose origin is the grasp point, so a task's
attachment (equality constraints to ``ee``, a tool inside it) is the same for both. All agent
geoms are visual only (no contacts): held objects are attached by constraints, and a task's
tool geoms (named ``tool*``) do the pushing.
"""

from __future__ import annotations

import numpy as np

EE_BODY = "ee"
"""Name of the end-effector (mocap) body of every embodiment."""

EMBODIMENTS = ("robot", "human")

_VISUAL = 'contype="0" conaffinity="0"'

AGENT_ASSETS = """
    <material name="metal" rgba="0.62 0.64 0.68 1" specular="0.6" shininess="0.6"/>
    <material name="dark_metal" rgba="0.30 0.31 0.34 1" specular="0.4"/>
    <material name="skin" rgba="0.88 0.66 0.52 1" specular="0.1"/>
    <material name="sleeve" rgba="0.55 0.25 0.2 1"/>"""


def _robot_geoms() -> str:
    """A parallel-jaw gripper on a wrist, and the last arm link rising toward +x."""
    return (
        f"""
      <geom name="ee_link" type="capsule" size="0.032" fromto="0 0 0.17 0.1 0.02 0.3" material="metal" {_VISUAL}/>
      <geom name="ee_wrist" type="cylinder" size="0.03 0.045" pos="0 0 0.125" material="dark_metal" {_VISUAL}/>
      <geom name="ee_palm" type="box" size="0.05 0.022 0.014" pos="0 0 0.07" material="metal" {_VISUAL}/>
      <geom name="ee_finger_l" type="box" size="0.008 0.014 0.03" pos="-0.032 0 0.03" material="dark_metal" {_VISUAL}/>
      <geom name="ee_finger_r" type="box" size="0.008 0.014 0.03" pos="0.032 0 0.03" material="dark_metal" """
        f"""{_VISUAL}/>"""
    )


def _human_geoms() -> str:
    """A skin-coloured hand pinching at the origin, with the forearm reaching in from -y."""
    fingers = "".join(
        f'\n      <geom name="ee_finger_{i}" type="capsule" size="0.009" fromto="{x} 0.035 0.03 {x * 1.1} 0.075 0.012" '
        f'material="skin" {_VISUAL}/>'
        for i, x in enumerate((-0.027, -0.009, 0.009, 0.027))
    )
    return (
        f"""
      <geom name="ee_palm" type="ellipsoid" size="0.045 0.05 0.02" pos="0 0 0.04" material="skin" {_VISUAL}/>{fingers}
      <geom name="ee_thumb" type="capsule" size="0.011" fromto="-0.04 -0.01 0.035 -0.012 0.01 0.008" material="skin" """
        f"""{_VISUAL}/>
      <geom name="ee_index_tip" type="capsule" size="0.009" fromto="0.0 0.03 0.03 0.005 0.008 0.008" material="skin" """
        f"""{_VISUAL}/>
      <geom name="ee_wrist" type="capsule" size="0.03" fromto="0 -0.04 0.05 0 -0.09 0.08" material="skin" {_VISUAL}/>
      <geom name="ee_forearm" type="capsule" size="0.038" fromto="0 -0.09 0.08 0 -0.36 0.26" material="sleeve" """
        f"""{_VISUAL}/>"""
    )


def agent_body(embodiment: str, pos: np.ndarray, tool: str = "") -> str:
    """The mocap body ``ee`` of ``embodiment`` ("robot" or "human") at ``pos`` (m), holding ``tool``."""
    geoms = {"robot": _robot_geoms, "human": _human_geoms}
    if embodiment not in geoms:
        raise ValueError(f"Unknown embodiment '{embodiment}': choose one of {', '.join(EMBODIMENTS)}.")
    x, y, z = (float(v) for v in pos)
    return f"""
    <body name="{EE_BODY}" mocap="true" pos="{x} {y} {z}">{geoms[embodiment]()}{tool}
    </body>"""
