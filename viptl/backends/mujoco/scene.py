"""Assemble a task's MJCF fragments and an agent into one MuJoCo scene."""

from __future__ import annotations

from viptl.backends.mujoco.agents import AGENT_ASSETS, EE_BODY, agent_body
from viptl.tasks.base import SceneSpec, Task


def build_scene_xml(
    task: Task, timestep: float, image_size: int, embodiment: str = "robot", spec: SceneSpec | None = None
) -> str:
    """MJCF of ``task``'s objects held by ``embodiment`` at the task's home position.

    Args:
        task: the task, which supplies the objects, the camera and the physics options.
        timestep: physics time step in seconds.
        image_size: side of the square offscreen frames in pixels (sets the offscreen buffer).
        embodiment: "robot" (a gripper) or "human" (a hand and forearm).
        spec: the task's scene fragments, if already built (default: ``task.scene()``).
    """
    spec = task.scene() if spec is None else spec
    buffer = max(int(image_size), 64)
    return f"""
<mujoco model="viptl_{task.name}">
  <compiler autolimits="true"/>
  <option timestep="{timestep}" {spec.option}/>
  <visual>
    <quality shadowsize="0" offsamples="0"/>
    <global offwidth="{buffer}" offheight="{buffer}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>{AGENT_ASSETS}{spec.assets}
  </asset>
  <worldbody>{spec.world}{agent_body(embodiment, task.home, spec.tool)}
  </worldbody>
  <equality>{spec.equality.replace("{ee}", EE_BODY)}
  </equality>
</mujoco>
"""
