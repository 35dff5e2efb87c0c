"""A thin wrapper around a MuJoCo model and its data, with named accessors for tasks."""

from __future__ import annotations

import mujoco
import numpy as np

from viptl.backends.mujoco.agents import EE_BODY

_INSTABILITY_WARNINGS = {
    "bad_qacc": mujoco.mjtWarning.mjWARN_BADQACC,
    "bad_qvel": mujoco.mjtWarning.mjWARN_BADQVEL,
    "bad_qpos": mujoco.mjtWarning.mjWARN_BADQPOS,
    "contact_full": mujoco.mjtWarning.mjWARN_CONTACTFULL,
    "constraint_full": mujoco.mjtWarning.mjWARN_CNSTRFULL,
}


HUGE_POSITION_M = 10.0
"""A body farther than this from the origin (metres) means the simulation blew up."""
HUGE_VELOCITY = 100.0
"""A joint speed above this (m/s or rad/s) means the simulation blew up."""


class Physics:
    """A compiled scene: ``model``, ``data`` and the accessors tasks read objects through."""

    def __init__(self, xml: str) -> None:
        try:
            self.model = mujoco.MjModel.from_xml_string(xml)
        except ValueError as err:  # MuJoCo reports compile errors as ValueError
            raise ValueError(f"The generated MuJoCo scene failed to compile: {err}") from err
        self.data = mujoco.MjData(self.model)
        self._mocap_id = int(self.model.body_mocapid[self.body_id(EE_BODY)])
        if self._mocap_id < 0:
            raise ValueError(f"Body '{EE_BODY}' must be a mocap body.")

    def body_id(self, name: str) -> int:
        idx = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, name)
        if idx < 0:
            raise KeyError(f"No body named '{name}' in the scene.")
        return idx

    @property
    def ee_position(self) -> np.ndarray:
        """(3,) commanded end-effector position in metres (a copy)."""
        return self.data.mocap_pos[self._mocap_id].copy()

    @ee_position.setter
    def ee_position(self, pos: np.ndarray) -> None:
        self.data.mocap_pos[self._mocap_id] = pos

    def flex_vertices(self, name: str) -> np.ndarray:
        """(V, 3) world positions of the vertices of the flex ``name`` in metres (a copy)."""
        idx = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_FLEX, name)
        if idx < 0:
            raise KeyError(f"No flex named '{name}' in the scene.")
        start = self.model.flex_vertadr[idx]
        return self.data.flexvert_xpos[start : start + self.model.flex_vertnum[idx]].copy()

    def agent_geom_ids(self) -> np.ndarray:
        """Ids of the agent's geoms: those of the end-effector body's subtree, except tools (``tool*``)."""
        ee = self.body_id(EE_BODY)
        in_subtree = np.zeros(self.model.nbody, dtype=bool)
        for body in range(self.model.nbody):
            b = body
            while b > 0 and b != ee:
                b = self.model.body_parentid[b]
            in_subtree[body] = b == ee
        ids = np.flatnonzero(in_subtree[self.model.geom_bodyid])
        return np.array([g for g in ids if not (self.model.geom(g).name or "").startswith("tool")], dtype=int)

    def reset(self) -> None:
        mujoco.mj_resetData(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    def instability_warnings(self) -> dict[str, int]:
        """Counts of MuJoCo's instability warnings since the last reset (only the non-zero ones)."""
        counts = {name: int(self.data.warning[w].number) for name, w in _INSTABILITY_WARNINGS.items()}
        if not np.all(np.isfinite(self.data.qpos)):
            counts["non_finite_qpos"] = 1
        # Blow-ups that MuJoCo does not flag: bodies thrown metres away or moving absurdly fast.
        if np.abs(self.data.xpos).max(initial=0.0) > HUGE_POSITION_M:
            counts["huge_position"] = 1
        if np.abs(self.data.qvel).max(initial=0.0) > HUGE_VELOCITY:
            counts["huge_velocity"] = 1
        return {k: v for k, v in counts.items() if v}
