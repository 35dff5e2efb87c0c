"""Choosing one keypoint model among several trained with different seeds, from robot play alone.

Unsupervised keypoint training is a lottery: models that differ only in ``perception.seed``
place their keypoints differently, and the searches built on them reach different scores. A
model whose keypoints tell where the robot is serves the search better, and that can be judged
from robot play alone: by how well the warm start's keypoint->position network
(:class:`~viptl.perception.regressor.KeypointRegressor`) predicts held-out robot play from the
model's keypoints.

The rule (:func:`select_model`): for every candidate, that network is trained on the robot play's
keypoints and end-effector positions of all episodes but the last ``validation_fraction`` of
them, and its RMSE on the held-out episodes is the candidate's error; the candidate with the
lowest error is kept (the first on a tie). It reads the robot play only: neither the demo nor
its exemplary trajectory nor any score.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from viptl.perception.regressor import KeypointRegressor

VALIDATION_FRACTION = 0.1
"""The fraction of the robot play's episodes held out (the last ones), as the warm start's network holds out."""

NETWORK_STEPS = 3000
"""Adam steps of each candidate's keypoint->position network (the warm start's default)."""


@dataclass(frozen=True)
class Selection:
    """The candidates' seeds, their held-out errors ``rmse_m`` (metres, same order) and the chosen one."""

    seeds: tuple[int, ...]
    rmse_m: tuple[float, ...]

    def __post_init__(self) -> None:
        if not self.seeds or len(self.seeds) != len(self.rmse_m):
            raise ValueError(
                f"A selection needs one error per candidate seed, "
                f"got {len(self.seeds)} seeds and {len(self.rmse_m)} errors."
            )

    @property
    def index(self) -> int:
        """Position of the chosen candidate (the lowest error; the first on a tie)."""
        return int(np.argmin(self.rmse_m))

    @property
    def seed(self) -> int:
        """``perception.seed`` of the chosen model."""
        return int(self.seeds[self.index])

    def to_dict(self) -> dict:
        """JSON-ready: ``seeds``, ``rmse_m`` (metres) and ``chosen_seed`` (as ``summary.json`` records it)."""
        return {"seeds": list(self.seeds), "rmse_m": list(self.rmse_m), "chosen_seed": self.seed}


def held_out_split(episode: np.ndarray, validation_fraction: float) -> np.ndarray:
    """(F,) bool, True for the frames of the last ``validation_fraction`` of the episodes (at least one).

    Args:
        episode: (F,) episode id of every play frame.
        validation_fraction: in (0, 1).
    """
    if not 0.0 < validation_fraction < 1.0:
        raise ValueError(f"The held-out fraction of the play's episodes must lie in (0, 1), got {validation_fraction}.")
    episodes = np.unique(episode)
    if len(episodes) < 2:
        raise ValueError(f"Holding out play episodes needs at least 2 of them, the robot play has {len(episodes)}.")
    n_val = min(len(episodes) - 1, max(1, int(np.floor(validation_fraction * len(episodes)))))
    return np.isin(episode, episodes[len(episodes) - n_val :])


def position_error(
    keypoints: np.ndarray,
    ee_positions: np.ndarray,
    episode: np.ndarray,
    validation_fraction: float = VALIDATION_FRACTION,
    steps: int = NETWORK_STEPS,
    seed: int = 0,
) -> float:
    """Held-out RMSE (m) of a keypoint->end-effector network trained on the other episodes.

    Args:
        keypoints: (F, K, 2) one model's keypoints in [0, 1] of every robot play frame.
        ee_positions: (F, 3) the end effector's position at each frame, metres.
        episode: (F,) episode ids; the last ``validation_fraction`` of the episodes are held out.
        validation_fraction: see :func:`held_out_split`.
        steps: Adam steps of the network.
        seed: the network's seed (the same for every candidate, so only the keypoints differ).
    """
    keypoints = np.asarray(keypoints)
    held_out = held_out_split(np.asarray(episode), validation_fraction)
    if len(keypoints) != len(held_out) or len(ee_positions) != len(held_out):
        raise ValueError(
            f"Keypoints ({len(keypoints)}), positions ({len(ee_positions)}) and episode ids ({len(held_out)}) "
            "must cover the same play frames."
        )
    regressor = KeypointRegressor(keypoints.shape[1], seed=seed)
    regressor.fit(keypoints[~held_out], ee_positions[~held_out], steps)
    return regressor.rmse(keypoints[held_out], ee_positions[held_out])


def select_model(
    seeds: Sequence[int],
    keypoints: Sequence[np.ndarray],
    ee_positions: np.ndarray,
    episode: np.ndarray,
    validation_fraction: float = VALIDATION_FRACTION,
    steps: int = NETWORK_STEPS,
) -> Selection:
    """The candidate whose keypoints best predict held-out robot play (see the module docstring).

    Args:
        seeds: the candidates' ``perception.seed``.
        keypoints: each candidate's (F, K, 2) keypoints of the same robot play frames.
        ee_positions, episode, validation_fraction, steps: as for :func:`position_error`.
    """
    if len(seeds) != len(keypoints) or not seeds:
        raise ValueError(
            f"Need the robot play's keypoints of every candidate: {len(seeds)} seeds, {len(keypoints)} keypoint sets."
        )
    errors = tuple(position_error(k, ee_positions, episode, validation_fraction, steps) for k in keypoints)
    return Selection(tuple(int(s) for s in seeds), errors)
