"""Frames drawn on a thread beside the physics are the frames drawn step by step."""

import threading
from concurrent.futures import Future

import numpy as np
import pytest

from viptl.backends.base import EpisodeLog
from viptl.backends.mujoco import MujocoBackend
from viptl.backends.mujoco.frames import FrameDrawer, FrameThread
from viptl.tasks.rope import RopeTask


@pytest.fixture(scope="module")
def rope_backend():
    # The rope is drawn thicker than simulated and with its tip band: every part of a frame's look.
    with MujocoBackend(RopeTask(n_periods=1), image_size=32, fps=10, settle_s=0.05) as b:
        yield b


def _states(backend, n):
    """n successive states of a short motion, each a copy of the backend's data (physics stepped between)."""
    import mujoco

    backend.reset()
    states = []
    for k in range(n):
        backend._command(backend.task.home + np.array([0.01 * k, 0.005 * k, 0.0]))
        state = mujoco.MjData(backend.physics.model)
        mujoco.mj_copyData(state, backend.physics.model, backend.physics.data)
        states.append(state)
    return states


def test_the_thread_draws_each_state_as_the_drawer_does_in_order(rope_backend):
    """With one state buffer (every draw waits for the one before), frames and masks equal the drawer's."""
    states = _states(rope_backend, 6)
    model, look = rope_backend.physics.model, rope_backend._look
    drawer = FrameDrawer(model, look)
    try:
        expected = [drawer.draw(look.copied(model), s, masks=True) for s in states]
    finally:
        drawer.close()
    frames = FrameThread(rope_backend.physics.model, rope_backend._look, slots=1)
    try:
        futures = [frames.draw(s, masks=True) for s in states]
        drawn = [f.result(timeout=30) for f in futures]
    finally:
        frames.close()
    assert len({e[0].tobytes() for e in expected}) > 1  # the states differ, so order matters
    for (rgb, mask), (want_rgb, want_mask) in zip(drawn, expected):
        np.testing.assert_array_equal(rgb, want_rgb)
        np.testing.assert_array_equal(mask, want_mask)
        assert mask.any()  # the gripper is in view


def test_the_thread_copies_the_state_when_asked(rope_backend):
    """A frame shows the state at draw(), not what the caller's data became afterwards."""
    import mujoco

    first, later = _states(rope_backend, 2)[0], _states(rope_backend, 12)[-1]
    live = mujoco.MjData(rope_backend.physics.model)
    mujoco.mj_copyData(live, rope_backend.physics.model, first)
    model, look = rope_backend.physics.model, rope_backend._look
    frames = FrameThread(model, look, slots=2)
    drawer = FrameDrawer(model, look)
    try:
        future = frames.draw(live, masks=False)
        mujoco.mj_copyData(live, model, later)  # the caller's physics moves on
        rgb, mask = future.result(timeout=30)
        np.testing.assert_array_equal(rgb, drawer.draw(look.copied(model), first, masks=False)[0])
        assert mask is None
        assert not np.array_equal(rgb, drawer.draw(look.copied(model), later, masks=False)[0])
    finally:
        frames.close()
        drawer.close()


def test_a_failed_frame_reaches_the_caller_and_frees_its_buffer(rope_backend, monkeypatch):
    state = _states(rope_backend, 1)[0]
    frames = FrameThread(rope_backend.physics.model, rope_backend._look, slots=1)
    real_draw = FrameDrawer.draw
    calls = []

    def fail_once(self, model, data, masks):
        calls.append(threading.current_thread().name)
        if len(calls) == 1:
            raise RuntimeError("the GL context was lost")
        return real_draw(self, model, data, masks)

    monkeypatch.setattr(FrameDrawer, "draw", fail_once)
    try:
        with pytest.raises(RuntimeError, match="GL context was lost"):
            frames.draw(state, masks=False).result(timeout=30)
        rgb, _ = frames.draw(state, masks=False).result(timeout=30)  # one buffer: it came back
        assert rgb.shape == (32, 32, 3)
        assert all(name.startswith("viptl-frames") for name in calls)
    finally:
        frames.close()
    frames.close()  # idempotent
    with pytest.raises(RuntimeError, match="after close"):
        frames.draw(state, masks=False)
    with pytest.raises(ValueError, match="at least one state buffer"):
        FrameThread(rope_backend.physics.model, rope_backend._look, slots=0)


def test_execute_draws_beside_the_physics_and_a_closed_loop_on_its_own_thread(rope_backend):
    trajectory = rope_backend.task.exemplary_trajectory(0.01)
    rollout = rope_backend.execute(trajectory)
    assert rope_backend._frame_thread is not None
    assert rollout.frames.shape == (int(round(trajectory.duration * 10)) + 1, 32, 32, 3)  # every frame, 10 fps
    first = rope_backend.begin_episode(trajectory.positions[0])
    assert first.frame is not None  # a closed loop reads its frames as they come
    rope_backend.end_episode()


def test_each_episode_draws_the_model_as_it_is_then(rope_backend):
    """The thread draws with a copy of the model taken when an episode begins: an edit in between is seen,
    and the physics' own radii are never the drawn ones."""
    model = rope_backend.physics.model
    trajectory = rope_backend.task.exemplary_trajectory(0.01)
    simulated = model.flex_radius.copy()
    shown = rope_backend.execute(trajectory)
    agent = rope_backend.physics.agent_geom_ids()
    saved = model.geom_rgba[agent].copy()
    try:
        model.geom_rgba[agent, 3] = 0.0  # the agent made invisible between two episodes
        hidden = rope_backend.execute(trajectory)
    finally:
        model.geom_rgba[agent] = saved
    again = rope_backend.execute(trajectory)
    changed = np.abs(shown.frames.astype(int) - hidden.frames.astype(int)).sum(axis=-1) > 30
    assert changed[shown.agent_masks].mean() > 0.6 and changed[~shown.agent_masks].mean() < 0.01
    np.testing.assert_array_equal(again.frames, shown.frames)
    np.testing.assert_array_equal(model.flex_radius, simulated)
    assert rope_backend._look.flex_radius[0] > simulated[0]  # the rope is drawn thicker than simulated


def test_an_episode_log_waits_for_frames_still_being_drawn():
    log = EpisodeLog(control_dt=0.1, fps=10.0, targets=[np.zeros(3)])
    pending = Future()
    observation = log.record(np.zeros(3), pending, 0.0)
    assert observation.frame is None and observation.agent_mask is None
    log.step += 1
    log.record(np.ones(3), (np.full((4, 4, 3), 7, np.uint8), np.ones((4, 4), bool)), 0.1)
    pending.set_result((np.full((4, 4, 3), 3, np.uint8), np.zeros((4, 4), bool)))
    rollout = log.rollout(4, {}, None)
    np.testing.assert_array_equal(rollout.frames[:, 0, 0, 0], [3, 7])
    np.testing.assert_array_equal(rollout.agent_masks.any(axis=(1, 2)), [False, True])
    np.testing.assert_allclose(rollout.frame_times, [0.0, 0.1])
