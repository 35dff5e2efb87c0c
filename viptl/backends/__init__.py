"""Backends execute end-effector trajectories: in MuJoCo (``mujoco``) or on a real arm (later)."""
