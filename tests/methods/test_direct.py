"""Direct Imitation: the keypoint -> position network and the waypoints it predicts from the demo's clip."""

from __future__ import annotations

import io
import json

import numpy as np
import pytest
import torch

from tests.search.helpers import HIGH, LOW
from viptl.methods.direct import DirectImitation, waypoints_from_prediction
from viptl.methods.warm_start import DemoCycles, WarmStartData
from viptl.perception.regressor import KeypointRegressor


def camera(ee: np.ndarray) -> np.ndarray:
    """(N, 3) metres -> (N, 3, 2) keypoints: a smooth, invertible, non-linear 'view' of the end effector
    (z included)."""
    u = (ee - LOW) / (HIGH - LOW)  # [0, 1]^3
    return np.stack(
        [
            np.stack([u[:, 0], u[:, 1]], axis=1),
            np.stack([0.5 * u[:, 0] + 0.4 * u[:, 2] ** 2, u[:, 1]], axis=1),
            np.stack([np.sin(1.2 * u[:, 0]) * 0.8, 0.3 + 0.6 * u[:, 2]], axis=1),
        ],
        axis=1,
    )


def play(n_frames: int = 3000, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Uniform positions in the box (as random play covers it), their keypoints and episode ids."""
    rng = np.random.default_rng(seed)
    ee = rng.uniform(LOW, HIGH, (n_frames, 3))
    return ee, camera(ee), np.arange(n_frames) // 300


def test_the_network_fits_a_synthetic_keypoint_to_position_map():
    ee, kp, _ = play()
    test_ee, test_kp, _ = play(500, seed=1)
    untrained = KeypointRegressor(3, seed=0)
    untrained.fit(kp, ee, steps=1)
    before = untrained.rmse(test_kp, test_ee)
    regressor = KeypointRegressor(3, seed=0)
    regressor.fit(kp, ee, steps=3000)
    after = regressor.rmse(test_kp, test_ee)
    spread = float(np.sqrt(np.sum(np.var(test_ee, axis=0))))  # predicting the mean scores this
    assert after < 0.004, after  # 4 mm on positions it never saw, in a 40 x 40 x 10 cm box
    assert after < 0.05 * spread and after < 0.1 * before


def test_fits_are_reproducible_by_seed_and_leave_the_global_rng_alone():
    ee, kp, _ = play(600)
    state = torch.get_rng_state()
    a = KeypointRegressor(3, seed=4)
    a.fit(kp, ee, steps=50)
    torch.manual_seed(77)
    b = KeypointRegressor(3, seed=4)
    b.fit(kp, ee, steps=50)
    c = KeypointRegressor(3, seed=5)
    c.fit(kp, ee, steps=50)
    np.testing.assert_array_equal(a.predict(kp[:20]), b.predict(kp[:20]))
    assert not np.allclose(a.predict(kp[:20]), c.predict(kp[:20]))
    torch.set_rng_state(state)


def test_bad_training_data_are_refused():
    regressor = KeypointRegressor(3)
    with pytest.raises(RuntimeError, match="before fit"):
        regressor.predict(np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match=r"\(N, 3, 2\)"):
        regressor.fit(np.zeros((5, 2, 2)), np.zeros((5, 3)), 1)
    with pytest.raises(ValueError, match="Positions"):
        regressor.fit(np.zeros((5, 3, 2)), np.full((5, 3), np.nan), 1)
    with pytest.raises(ValueError, match="finite"):
        regressor.fit(np.full((5, 3, 2), np.inf), np.zeros((5, 3)), 1)


def _loop(phase: np.ndarray) -> np.ndarray:
    """(n, 3) a demonstrated loop, inside the box, at ``phase`` (n,) periods."""
    angle = 2 * np.pi * np.asarray(phase, dtype=float)
    centre = (LOW + HIGH) / 2
    return centre + np.stack([0.12 * np.cos(angle), 0.08 * np.sin(angle), 0.03 * np.sin(2 * angle)], axis=1)


def _clip_motion(n: int = 40) -> np.ndarray:
    """(n, 3) one period of the loop, both ends included."""
    return _loop(np.linspace(0, 1, n))


def _data(n_frames=3000) -> tuple[WarmStartData, np.ndarray]:
    ee, kp, episode = play(n_frames)
    motion = _clip_motion()
    return WarmStartData(ee_positions=ee, episode=episode, play_keypoints=kp, clip_keypoints=camera(motion)), motion


def _bounds(n_waypoints=7):
    return np.stack([np.tile(LOW, n_waypoints), np.tile(HIGH, n_waypoints)])


def test_the_predicted_waypoints_are_the_demonstrated_positions_at_the_waypoint_phases():
    data, motion = _data()
    direct = DirectImitation(_bounds(7), seed=0, warm_start=data)
    x = direct.ask()
    assert x.shape == (21,)
    expected = _loop(np.linspace(0, 1, 7))  # v_1 .. v_L at progress (i - 1) / (L - 1) of the clip
    error = np.linalg.norm(x.reshape(7, 3) - expected, axis=1)
    assert error.max() < 0.01, error
    report = direct.describe()
    assert report["validation_frames"] == 300 and report["train_frames"] == 2700  # the last of 10 episodes held out
    assert report["validation_rmse_m"] < 0.006


def _eased_demo(
    period: float, n_periods: int, drift: np.ndarray, noise: float, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """(F, 3) hand positions of a demo at ``period`` frames a period: the loop drifting by ``drift`` per
    period, grown from its centre over the first period by the quintic ease (a demonstrator starting
    from rest), plus N(0, noise^2) per coordinate and frame; and (F,) every frame's phase."""
    phase = np.arange(int(np.floor(n_periods * period))) / period
    u = np.clip(phase, 0.0, 1.0)
    ease = 10 * u**3 - 15 * u**4 + 6 * u**5
    centre = (LOW + HIGH) / 2 - 1.5 * drift
    hand = centre + phase[:, None] * drift + ease[:, None] * (_loop(phase) - (LOW + HIGH) / 2)
    return hand + np.random.default_rng(seed).normal(0.0, noise, hand.shape), phase


def test_fitted_over_every_cycle_the_skill_is_the_demonstrated_motion_at_the_first_cycle():
    """waypoints_from=cycles: a demo of 4 periods of 19.4 frames (not a whole number), drifting 3 cm per
    period, eased in from rest over its first, with 3 mm of noise per frame. Fitted with the demo's onset,
    the waypoints are the motion's (loop + drift) at the first cycle's phases. Fitted as if there were
    no ease, the first cycle pulls the loop in; the clip's waypoints lie two drifts ahead, on V_H*."""
    ee, kp, episode = play()
    period, drift = 19.4, np.array([0.03, 0.0, 0.0])
    hand, phase = _eased_demo(period, 4, drift, noise=0.003)
    start = int(round(2 * period))  # V_H*: the third cycle, from a whole frame
    clip = slice(start, start + int(round(period)))

    def data(onset):
        return WarmStartData(
            ee_positions=ee,
            episode=episode,
            play_keypoints=kp,
            clip_keypoints=camera(hand[clip]),
            closing_keypoints=camera(hand[clip.stop : clip.stop + 1])[0],
            demo_cycles=DemoCycles(camera(hand), period_frames=period, onset=onset),
        )

    fitted = DirectImitation(_bounds(), seed=0, warm_start=data(1.0), waypoints_from="cycles")
    unaware = DirectImitation(_bounds(), seed=0, warm_start=data(0.0), waypoints_from="cycles")
    clipped = DirectImitation(_bounds(), seed=0, warm_start=data(1.0))
    fractions = np.linspace(0.0, 1.0, 7)
    expected = (LOW + HIGH) / 2 - 1.5 * drift + fractions[:, None] * drift + _loop(fractions) - (LOW + HIGH) / 2
    error = np.linalg.norm(fitted.ask().reshape(7, 3) - expected, axis=1)
    assert error.max() < 0.006, error
    for other in (unaware, clipped):
        other_error = np.linalg.norm(other.ask().reshape(7, 3) - expected, axis=1)
        assert other_error.mean() > 2 * error.mean(), (other_error, error)
    report = fitted.describe()
    assert (
        report["waypoints_from"] == "cycles"
        and report["fit_frames"] == len(hand)
        and report["fit_onset_periods"] == 1.0
    )
    assert 0.003 < report["fit_rmse_m"] < 0.012  # the noise (sqrt(3) x 3 mm) and the network's error
    with pytest.raises(ValueError, match="waypoints_from must be one of"):
        DirectImitation(_bounds(), seed=0, warm_start=data(1.0), waypoints_from="cycle")
    bare = WarmStartData(ee_positions=ee, episode=episode, play_keypoints=kp, clip_keypoints=camera(hand[clip]))
    with pytest.raises(ValueError, match="waypoints_from=clip"):
        DirectImitation(_bounds(), seed=0, warm_start=bare, waypoints_from="cycles", steps=10).ask()


def test_demo_cycles_place_every_frame_by_the_period_estimate():
    kp = np.zeros((83, 3, 2))
    cycles = DemoCycles(kp, period_frames=20.0, first_frame=3)
    np.testing.assert_allclose(cycles.phases()[[0, 3, 23, 82]], [-0.15, 0.0, 1.0, 3.95])
    np.testing.assert_array_equal(cycles.repeating_frames(), np.arange(3, 83))
    np.testing.assert_array_equal(DemoCycles(kp, 20.0, 3, stop_frame=60).repeating_frames(), np.arange(3, 60))
    for bad, match in (
        ({"period_frames": 1.0}, "period_frames"),
        ({"period_frames": 20.0, "first_frame": 90}, "first_frame"),
        ({"period_frames": 20.0, "onset": -0.5}, "onset"),
    ):
        with pytest.raises(ValueError, match=match):
            DemoCycles(kp, **bad)
    with pytest.raises(ValueError, match="demo_cycles.keypoints"):
        WarmStartData(
            ee_positions=np.zeros((4, 3)),
            episode=np.zeros(4, int),
            play_keypoints=np.zeros((4, 3, 2)),
            clip_keypoints=np.zeros((2, 3, 2)),
            demo_cycles=DemoCycles(np.zeros((40, 2, 2)), 10.0),
        )


def test_the_closing_frame_puts_the_waypoints_at_their_phases_of_the_whole_period():
    """A clip of P frames holds phases 0, 1/P, ..., (P - 1)/P; the next cycle's first frame closes it at 1.

    With it the waypoints sit at phases (i - 1) / (L - 1) of the period; without it the clip is read as a
    whole period and v_L lands a frame early (1.9 cm on this 12 cm loop sampled 20 times a period).
    Between frames the prediction is interpolated.
    """
    ee, kp, episode = play()
    period, loop = 20, _loop
    clip = loop(np.arange(period) / period)
    closed = WarmStartData(
        ee_positions=ee,
        episode=episode,
        play_keypoints=kp,
        clip_keypoints=camera(clip),
        closing_keypoints=camera(loop(np.array([1.0])))[0],
    )
    open_ = WarmStartData(ee_positions=ee, episode=episode, play_keypoints=kp, clip_keypoints=camera(clip))
    expected = loop(np.linspace(0.0, 1.0, 7))
    with_closing = DirectImitation(_bounds(), seed=0, warm_start=closed).ask().reshape(7, 3)
    without = DirectImitation(_bounds(), seed=0, warm_start=open_).ask().reshape(7, 3)
    assert np.linalg.norm(with_closing - expected, axis=1).max() < 0.008
    assert np.linalg.norm(without[-1] - expected[-1]) > 0.015
    assert closed.cycle_keypoints.shape == (period + 1, 3, 2) and open_.cycle_keypoints.shape == (period, 3, 2)
    with pytest.raises(ValueError, match="closing_keypoints must be"):
        WarmStartData(
            ee_positions=ee,
            episode=episode,
            play_keypoints=kp,
            clip_keypoints=camera(clip),
            closing_keypoints=camera(clip[:2]),
        )


def test_it_does_not_search_the_same_point_is_asked_every_trial():
    data, _ = _data(600)
    direct = DirectImitation(_bounds(), seed=3, warm_start=data, steps=100)
    first = direct.ask()
    for value in (-1.0, 5.0, -3.0):
        direct.tell(first, value)
        np.testing.assert_array_equal(direct.ask(), first)
    again = DirectImitation(_bounds(), seed=3, warm_start=data, steps=100).ask()
    other = DirectImitation(_bounds(), seed=4, warm_start=data, steps=100).ask()
    np.testing.assert_array_equal(again, first)
    assert not np.array_equal(other, first)


def test_predictions_outside_the_box_are_clipped_to_the_waypoint_bounds():
    data, _ = _data(600)
    tight = _bounds()
    tight[1, 0::3] = LOW[0] + 0.01  # x may hardly move
    x = DirectImitation(tight, seed=0, warm_start=data, steps=200).ask()
    assert np.all(x >= tight[0]) and np.all(x <= tight[1])
    with pytest.raises(ValueError, match=r"3 L \(L >= 3\) waypoint coordinates"):
        DirectImitation(np.stack([np.zeros(22), np.ones(22)]), seed=0, warm_start=data)


def test_data_scale_asks_the_source_for_that_many_stretches_of_play():
    data, _ = _data(600)
    asked = []

    def source(play_sets=1):
        asked.append(play_sets)
        return data

    DirectImitation(_bounds(), seed=0, warm_start=source, data_scale=2, steps=10).ask()
    assert asked == [2]
    with pytest.raises(ValueError, match="data_scale"):
        DirectImitation(_bounds(), seed=0, warm_start=source, data_scale=0)
    with pytest.raises(ValueError, match="play source"):
        DirectImitation(_bounds(), seed=0, warm_start=data, data_scale=2).ask()
    with pytest.raises(ValueError, match="robot play"):
        DirectImitation(_bounds(), seed=0)


def test_waypoints_from_prediction_takes_the_progress_fractions():
    track = np.arange(30, dtype=float)[:, None].repeat(3, axis=1)
    np.testing.assert_allclose(waypoints_from_prediction(track, 4)[:, 0], [0, 29 / 3, 58 / 3, 29])  # between frames
    with pytest.raises(ValueError, match=r"\(P >= 1, 3\)"):
        waypoints_from_prediction(np.zeros((3, 2)), 4)


def test_a_network_read_from_the_cache_predicts_the_skill_of_the_one_trained(monkeypatch):
    data, _ = _data(600)
    store, asked = {}, []

    def cache(settings, play_sets, fit):
        asked.append((dict(settings), play_sets))
        key = json.dumps(settings, sort_keys=True)
        if key not in store:
            buffer = io.BytesIO()
            torch.save(fit(), buffer)  # stored and read back as the artefact cache does
            store[key] = buffer.getvalue()
        return torch.load(io.BytesIO(store[key]), weights_only=True)

    trained = DirectImitation(_bounds(), seed=3, warm_start=data, steps=100, regressor_cache=cache)
    first = trained.ask()
    assert trained.describe()["trained_now"] and asked[0] == (
        {"hidden": 128, "layers": 2, "learning_rate": 1e-3, "batch_size": 256, "weight_decay": 0.0,
         "n_keypoints": 3, "steps": 100, "seed": 3, "validation_fraction": 0.1},
        1,
    )  # fmt: skip
    uncached = DirectImitation(_bounds(), seed=3, warm_start=data, steps=100)
    np.testing.assert_array_equal(uncached.ask(), first)

    def no_training(*args, **kwargs):
        raise AssertionError("the cached network was trained again")

    monkeypatch.setattr(KeypointRegressor, "fit", no_training)
    cached = DirectImitation(_bounds(), seed=3, warm_start=data, steps=100, regressor_cache=cache)
    np.testing.assert_array_equal(cached.ask(), first)
    report, again = trained.describe(), cached.describe()
    assert not again["trained_now"]
    for name in ("train_rmse_m", "validation_rmse_m", "train_frames", "validation_frames"):
        assert again[name] == report[name], name
    with pytest.raises(AssertionError, match="trained again"):
        DirectImitation(_bounds(), seed=4, warm_start=data, steps=100, regressor_cache=cache).ask()


def test_the_network_state_restores_its_predictions_bit_for_bit():
    ee, kp, _ = play(600)
    regressor = KeypointRegressor(3, hidden=32, layers=3, seed=2)
    regressor.fit(kp, ee, steps=30)
    buffer = io.BytesIO()
    torch.save(regressor.state(), buffer)
    restored = KeypointRegressor.from_state(torch.load(io.BytesIO(buffer.getvalue()), weights_only=True))
    np.testing.assert_array_equal(restored.predict(kp), regressor.predict(kp))
    with pytest.raises(RuntimeError, match="before fit"):
        KeypointRegressor(3).state()
