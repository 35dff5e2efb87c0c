"""The MBIL controller closes the loop: on a backend whose camera sees the end effector, it follows the demo."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.backends.base import Backend, Observation
from viptl.core.types import Rollout
from viptl.methods.mbil import MBILController
from viptl.methods.warm_start import WarmStartData
from viptl.policy.limits import MotionLimits

LOW, HIGH = np.array([-0.2, -0.2, 0.4]), np.array([0.2, 0.2, 0.5])


def view(ee: np.ndarray) -> np.ndarray:
    """(..., 3) metres -> (..., 2, 2) keypoints: what the camera shows of an object the end effector carries."""
    u = (np.asarray(ee) - LOW) / (HIGH - LOW)
    return np.stack([u[..., :2], np.stack([0.6 * u[..., 0] + 0.2, 0.3 + 0.5 * u[..., 1]], axis=-1)], axis=-2)


class Camera:
    """A 'keypoint model' that reads the end-effector position the fake frames carry."""

    def __call__(self, frames: np.ndarray) -> np.ndarray:
        return view(np.asarray(frames, dtype=float)[:, 0, 0, :])


class KinematicArm(Backend):
    """A speed-bounded point in a box; its 'frames' carry the position (float), one per 1 / fps s."""

    fps, control_dt, max_speed = 10.0, 0.01, 0.5

    def __init__(self):
        self.position, self.log = None, None

    def _observe(self, k: int) -> Observation:
        self.log["ee"].append(self.position.copy())
        frame = None
        if k % 10 == 0:
            frame = np.tile(self.position, (1, 1, 1))
            self.log["frames"].append(frame)
        return Observation(time=k * self.control_dt, ee_position=self.position.copy(), frame=frame)

    def begin_episode(self, start):
        self.position, self.log, self.k = np.clip(start, LOW, HIGH), {"ee": [], "frames": [], "targets": [start]}, 0
        return self._observe(0)

    def step(self, target):
        delta = np.clip(target, LOW, HIGH) - self.position
        limit = self.max_speed * self.control_dt
        self.position = self.position + delta * min(1.0, limit / max(np.linalg.norm(delta), 1e-12))
        self.log["targets"].append(np.asarray(target, float))
        self.k += 1
        return self._observe(self.k)

    def end_episode(self):
        n = len(self.log["frames"])
        return Rollout(
            ee_positions=np.array(self.log["ee"]),
            dt=self.control_dt,
            frames=np.zeros((n, 4, 4, 3), np.uint8),
            agent_masks=np.zeros((n, 4, 4), bool),
            frame_times=np.arange(n) / self.fps,
            reference=np.array(self.log["targets"]),
        )


def random_walk_play(n_frames=4000, seed=0) -> WarmStartData:
    """Play at 10 fps: a random walk at up to 0.3 m/s, reset every 300 frames."""
    rng = np.random.default_rng(seed)
    ee = np.empty((n_frames, 3))
    for t in range(n_frames):
        if t % 300 == 0:
            ee[t] = rng.uniform(LOW, HIGH)
        else:
            ee[t] = np.clip(ee[t - 1] + rng.uniform(-0.03, 0.03, 3), LOW, HIGH)
    kp = view(ee)
    return WarmStartData(ee_positions=ee, episode=np.arange(n_frames) // 300, play_keypoints=kp, clip_keypoints=kp[:20])


def demo_motion(n_frames=41) -> np.ndarray:
    """(n, 3) the demonstrated path at 10 fps: two loops of radius 8 cm in 4 s (0.25 m/s), at constant height."""
    t = np.linspace(0.0, 1.0, n_frames)
    return np.stack([0.08 * np.cos(4 * np.pi * t), 0.08 * np.sin(4 * np.pi * t), np.full_like(t, 0.45)], axis=1)


def controller(seed=0, **kwargs) -> MBILController:
    motion = demo_motion()
    settings = dict(n_candidates=2000, fit_steps=1500, update_steps=100)
    settings.update(kwargs)
    return MBILController(
        seed=seed,
        warm_start=random_walk_play(),
        keypoints=Camera(),
        duration_s=4.0,
        limits=MotionLimits(0.5, LOW, HIGH),
        demo_keypoints=view(motion),
        **settings,
    )


def test_the_closed_loop_follows_the_demonstrated_keypoints():
    mbil = controller()
    episode = mbil.run_episode(KinematicArm(), trial=1)
    motion = demo_motion()
    seen = episode.data["ee"]  # the end effector at each decision frame (41 frames in 4 s)
    assert seen.shape == (41, 3) and episode.data["keypoints"].shape == (41, 2, 2)
    # The start is the play frame that looked most like the demo's first frame: near the demo's start.
    assert np.linalg.norm(seen[0, :2] - motion[0, :2]) < 0.02
    # Every frame's position follows the demo's (x, y) (about 1 mm here); standing still would be 10 cm off on average.
    error = np.linalg.norm(seen[:, :2] - motion[:, :2], axis=1)
    assert error.mean() < 0.005 and error.max() < 0.015, error
    assert np.linalg.norm(seen[0, :2] - motion[:, :2], axis=1).mean() > 0.07
    # The rollout is the backend's: 400 control steps + the start, commanded at most max_speed.
    assert episode.rollout.ee_positions.shape == (401, 3)
    speed = np.linalg.norm(np.diff(episode.rollout.ee_positions, axis=0), axis=1) / 0.01
    assert speed.max() <= 0.5 + 1e-9


def test_updates_learn_from_the_trials_and_replaying_them_rebuilds_the_same_controller():
    a = controller(seed=3, fit_steps=200, update_steps=50)
    first = a.run_episode(KinematicArm(), trial=1)
    a.update(first.data, trial=1)
    second = a.run_episode(KinematicArm(), trial=2)
    record = a.describe()["trial_error"]
    assert record[0]["after"] < record[0]["before"]  # the update fits the trial's own transitions better
    b = controller(seed=3, fit_steps=200, update_steps=50)
    b.update(first.data, trial=1)  # a resume: the recorded data, in order, then the next trial
    again = b.run_episode(KinematicArm(), trial=2)
    np.testing.assert_array_equal(again.rollout.ee_positions, second.rollout.ee_positions)


def test_decisions_are_seeded_by_seed_and_trial():
    arm = KinematicArm()
    one = controller(seed=1, fit_steps=100).run_episode(arm, trial=1).rollout.ee_positions
    same = controller(seed=1, fit_steps=100).run_episode(arm, trial=1).rollout.ee_positions
    other_trial = controller(seed=1, fit_steps=100).run_episode(arm, trial=2).rollout.ee_positions
    np.testing.assert_array_equal(one, same)
    assert not np.array_equal(one, other_trial)


def test_missing_inputs_and_a_backend_without_frames_are_refused():
    with pytest.raises(ValueError, match="needs the robot play"):
        MBILController(seed=0)
    with pytest.raises(ValueError, match="data_scale"):
        MBILController(
            seed=0,
            warm_start=random_walk_play(400),
            keypoints=Camera(),
            duration_s=1.0,
            limits=MotionLimits(0.5, LOW, HIGH),
            data_scale=0,
        )

    class Blind(KinematicArm):
        def _observe(self, k):
            return Observation(time=k * self.control_dt, ee_position=self.position.copy())

    with pytest.raises(RuntimeError, match="render"):
        controller(fit_steps=10).run_episode(Blind(), trial=1)
