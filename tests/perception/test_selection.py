"""Choosing a keypoint model by how well its keypoints predict held-out robot play."""

import numpy as np
import pytest

from viptl.perception.selection import Selection, held_out_split, position_error, select_model


def _play(n_episodes=10, frames=60, seed=0):
    """Robot play: smooth random end-effector paths (m) in a 0.3 m box, one path per episode."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, frames)[:, None]
    paths = [
        rng.uniform(-0.15, 0.15, 3) + 0.1 * np.sin(2 * np.pi * (rng.uniform(0.5, 2, 3) * t + rng.uniform(0, 1, 3)))
        for _ in range(n_episodes)
    ]
    return np.concatenate(paths), np.repeat(np.arange(n_episodes), frames)


def _seeing(ee, noise, rng, k=3):
    """Keypoints in [0, 1] that are a fixed linear image of the position, plus ``noise`` (image units)."""
    projection = rng.normal(size=(3, 2 * k))
    kp = ee @ projection
    kp = (kp - kp.min(0)) / (kp.max(0) - kp.min(0))
    return np.clip(kp + rng.normal(0, noise, kp.shape), 0, 1).reshape(len(ee), k, 2)


def test_held_out_split_takes_the_last_episodes():
    episode = np.repeat([3, 5, 7, 9, 11], 4)
    held = held_out_split(episode, 0.4)
    assert held.tolist() == [False] * 12 + [True] * 8
    assert held_out_split(episode, 0.01).sum() == 4  # at least one episode
    with pytest.raises(ValueError, match=r"must lie in \(0, 1\)"):
        held_out_split(episode, 0.0)
    with pytest.raises(ValueError, match="at least 2 of them, the robot play has 1"):
        held_out_split(np.zeros(8, int), 0.5)


def test_the_model_whose_keypoints_see_the_robot_is_chosen():
    ee, episode = _play()
    rng = np.random.default_rng(1)
    blind = rng.uniform(0, 1, (len(ee), 3, 2))  # keypoints unrelated to where the robot is
    faint = _seeing(ee, 0.05, rng)
    sharp = _seeing(ee, 0.002, rng)
    selection = select_model([4, 5, 6], [blind, faint, sharp], ee, episode, validation_fraction=0.2, steps=600)
    assert selection.seed == 6 and selection.index == 2
    blind_err, faint_err, sharp_err = selection.rmse_m
    spread = float(np.sqrt(np.sum(ee[episode >= 8].var(axis=0))))  # predicting the mean at best
    assert blind_err > 0.8 * spread
    assert sharp_err < faint_err < blind_err and sharp_err < 0.25 * spread
    assert selection.to_dict() == {"seeds": [4, 5, 6], "rmse_m": list(selection.rmse_m), "chosen_seed": 6}


def test_the_error_is_deterministic_and_on_held_out_episodes_only():
    ee, episode = _play()
    kp = _seeing(ee, 0.01, np.random.default_rng(2))
    first = position_error(kp, ee, episode, 0.2, steps=300)
    assert position_error(kp, ee, episode, 0.2, steps=300) == first
    spoiled = ee.copy()
    spoiled[episode >= 8] += 0.05  # the held-out positions moved by 5 cm on every axis
    assert position_error(kp, spoiled, episode, 0.2, steps=300) > first + 0.05
    with pytest.raises(ValueError, match="must cover the same play frames"):
        position_error(kp[:-1], ee, episode)


def test_a_tie_keeps_the_first_candidate_and_bad_selections_are_refused():
    assert Selection((2, 0, 1), (0.03, 0.03, 0.04)).seed == 2
    with pytest.raises(ValueError, match="one error per candidate seed"):
        Selection((0, 1), (0.1,))
    ee, episode = _play(4, 10)
    with pytest.raises(ValueError, match="keypoints of every candidate"):
        select_model([0, 1], [np.zeros((40, 2, 2))], ee, episode)
