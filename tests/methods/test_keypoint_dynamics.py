"""MBIL's learning core: transitions, the keypoint dynamics MLP (fit, per-trial update, predict, save/load), sampling
and single-step MPC."""

import copy

import numpy as np
import pytest
import torch

from viptl.methods.keypoint_dynamics import KeypointDynamics, Transitions, mpc_choose, sample_actions

pytestmark = pytest.mark.usefixtures("one_torch_thread")

K = 4
LOW = np.array([-0.2, -0.2, 0.4])
HIGH = np.array([0.2, 0.2, 0.6])
MAX_STEP = 0.02  # metres per step

_maps = np.random.default_rng(123)
A1 = _maps.uniform(-1.0, 1.0, (2 * K, 3))  # image fractions per metre of end-effector motion
A2 = _maps.uniform(-1.0, 1.0, (2 * K, 3))  # the other regime's map
C = _maps.uniform(-0.002, 0.002, 2 * K)  # constant drift per step


def true_next(kp: np.ndarray, actions: np.ndarray, a_map: np.ndarray = A1) -> np.ndarray:
    """The synthetic dynamics: next_kp = kp + A @ action + c (kp (N, K, 2) or (K, 2) broadcast)."""
    return kp + (actions @ a_map.T + C).reshape(len(actions), K, 2)


def synthetic(n: int, seed: int, a_map: np.ndarray = A1, sign_x: int = 0) -> Transitions:
    """``n`` transitions of the synthetic dynamics; sign_x = +1 / -1 keeps the x displacement >= 0 / <= 0."""
    rng = np.random.default_rng(seed)
    kp = rng.uniform(0.2, 0.8, (n, K, 2))
    ee = rng.uniform(LOW, HIGH, (n, 3))
    actions = rng.uniform(-MAX_STEP, MAX_STEP, (n, 3))
    if sign_x:
        actions[:, 0] = sign_x * np.abs(actions[:, 0])
    return Transitions(kp, ee, actions, true_next(kp, actions, a_map))


@pytest.fixture(scope="module")
def trained():
    """A default-size model after 300 steps on 2000 transitions of dynamics 1, and its errors after 10 and 300 steps."""
    model = KeypointDynamics(K, seed=0)
    train, held_out = synthetic(2000, seed=1), synthetic(500, seed=2)
    model.fit(train, 10)
    err10 = model.error(held_out)
    model.fit(train, 290)
    return model, err10, model.error(held_out)


# ---------------------------------------------------------------- Transitions


def test_from_sequence_builds_actions_and_never_crosses_episodes():
    kp = np.arange(6 * 2 * 2, dtype=float).reshape(6, 2, 2) / 100
    ee = np.array([[0, 0, 0], [1, 0, 0], [1, 2, 0], [5, 5, 5], [5, 5, 6], [0, 0, 0]], float)
    episode = np.array([7, 7, 7, 2, 2, 9])  # ids neither sorted nor contiguous; the last episode is one frame
    t = Transitions.from_sequence(kp, ee, episode)
    assert len(t) == 3  # 0->1, 1->2, 3->4 (not 2->3, not 4->5)
    np.testing.assert_array_equal(t.actions, [[1, 0, 0], [0, 2, 0], [0, 0, 1]])
    np.testing.assert_array_equal(t.ee, ee[[0, 1, 3]])
    np.testing.assert_array_equal(t.keypoints, kp[[0, 1, 3]])
    np.testing.assert_array_equal(t.next_keypoints, kp[[1, 2, 4]])

    whole = Transitions.from_sequence(kp, ee)  # one episode: all 5 consecutive pairs
    assert len(whole) == 5
    np.testing.assert_array_equal(whole.actions[2], [4, 3, 5])
    assert len(Transitions.from_sequence(kp[:1], ee[:1])) == 0


def test_concatenate_and_stored_copies():
    a, b = synthetic(3, seed=0), synthetic(2, seed=1)
    both = Transitions.concatenate([a, b])
    assert len(both) == 5 and both.n_keypoints == K
    np.testing.assert_array_equal(both.actions[3:], b.actions)
    np.testing.assert_array_equal(both.next_keypoints[:3], a.next_keypoints)
    with pytest.raises(ValueError, match="at least one"):
        Transitions.concatenate([])
    other_k = Transitions(np.zeros((1, 2, 2)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 2, 2)))
    with pytest.raises(ValueError, match="different keypoint counts"):
        Transitions.concatenate([a, other_k])
    source = np.zeros((1, 3))
    t = Transitions(np.zeros((1, 2, 2)), source, np.zeros((1, 3)), np.zeros((1, 2, 2)))
    source[0, 0] = 1.0
    assert t.ee[0, 0] == 0.0 and not t.ee.flags.writeable


@pytest.mark.parametrize(
    "change, message",
    [
        ({"keypoints": np.zeros((5, 4))}, "keypoints must have 3 dimensions"),
        ({"keypoints": np.zeros((5, 4, 3)), "next_keypoints": np.zeros((5, 4, 3))}, r"\(N, K, 2\)"),
        ({"next_keypoints": np.zeros((5, 3, 2))}, "next_keypoints must have the shape"),
        ({"ee": np.zeros((4, 3))}, r"ee must have shape \(5, 3\)"),
        ({"actions": np.zeros((5, 2))}, r"actions must have shape \(5, 3\)"),
        ({"actions": np.full((5, 3), np.nan)}, "actions contains non-finite"),
        ({"ee": np.full((5, 3), np.inf)}, "ee contains non-finite"),
        ({"keypoints": np.full((5, 4, 2), "a")}, "keypoints must be a numeric array"),
    ],
)
def test_transitions_validation(change, message):
    fields = {
        "keypoints": np.zeros((5, 4, 2)),
        "ee": np.zeros((5, 3)),
        "actions": np.zeros((5, 3)),
        "next_keypoints": np.zeros((5, 4, 2)),
        **change,
    }
    with pytest.raises(ValueError, match=message):
        Transitions(**fields)


def test_from_sequence_validation():
    with pytest.raises(ValueError, match="ee must have shape"):
        Transitions.from_sequence(np.zeros((4, 2, 2)), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="episode must have shape"):
        Transitions.from_sequence(np.zeros((4, 2, 2)), np.zeros((4, 3)), episode=np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        Transitions.from_sequence(np.full((4, 2, 2), np.nan), np.zeros((4, 3)))


# ---------------------------------------------------------------- the dynamics model


def test_training_lowers_the_held_out_error(trained):
    model, err10, err300 = trained
    do_nothing = np.abs(synthetic(500, seed=2).next_keypoints - synthetic(500, seed=2).keypoints).mean()
    assert do_nothing > 0.008  # the motion to be learnt is ~1 % of the image per step
    assert err300 < err10 / 5
    assert err300 < 0.0015  # < 15 % of the motion per step


def test_training_is_robust_to_keypoint_jumps():
    """Detected keypoints jitter and sometimes jump elsewhere: the L1 loss learns the dynamics through 3 % of jumps."""
    clean = synthetic(2000, seed=18)
    rng = np.random.default_rng(19)
    observed = clean.next_keypoints + rng.normal(0.0, 0.002, clean.next_keypoints.shape)
    jumps = rng.random(len(clean)) < 0.03
    observed[jumps] = rng.uniform(0.0, 1.0, (jumps.sum(), K, 2))
    model = KeypointDynamics(K, seed=0)
    model.fit(Transitions(clean.keypoints, clean.ee, clean.actions, observed), 300)
    assert model.error(synthetic(500, seed=2)) < 0.003  # (MSE: 0.012, the no-motion prediction: 0.010)


def test_fit_returns_the_l1_of_the_standardised_change():
    model = KeypointDynamics(K, hidden=16, seed=3)
    data = synthetic(100, seed=4)
    loss = model.fit(data, 0)  # sets the standardisation only
    # Independently: standardise with numpy's population statistics, run the network in float64.
    x = np.concatenate([data.keypoints.reshape(100, -1), data.ee, data.actions], 1)
    y = (data.next_keypoints - data.keypoints).reshape(100, -1)
    xs = (x - x.mean(0)) / x.std(0)
    ys = (y - y.mean(0)) / y.std(0)
    with torch.no_grad():
        out = copy.deepcopy(model.net).double()(torch.from_numpy(xs)).numpy()
    assert loss == pytest.approx(np.abs(out - ys).mean(), rel=1e-4)
    assert model.fit(data, 100) < loss


def test_hand_set_network_predicts_its_linear_map():
    """One hidden layer of 6 ReLUs set by hand to relu(a) - relu(-a) = a, so the model is next = kp + M @ action."""
    m_true = np.arange(2 * K * 3, dtype=float).reshape(2 * K, 3) / 10
    model = KeypointDynamics(K, hidden=6, layers=1)
    data = synthetic(50, seed=5)
    model.fit(data, 0)
    x = np.concatenate([data.keypoints.reshape(50, -1), data.ee, data.actions], 1)
    y = (data.next_keypoints - data.keypoints).reshape(50, -1)
    mu_a, sd_a = x.mean(0)[-3:], x.std(0)[-3:]
    mu_y, sd_y = y.mean(0), y.std(0)
    # Standardised action in: xs_a = (a - mu_a) / sd_a; hidden = [relu(xs_a), relu(-xs_a)];
    # out = W (h+ - h-) + b must equal (M a - mu_y) / sd_y, a = sd_a * xs_a + mu_a.
    w = (m_true * sd_a) / sd_y[:, None]
    b = (m_true @ mu_a - mu_y) / sd_y
    kp = np.full((K, 2), 0.5)
    actions = np.array([[0.0, 0, 0], [0.01, 0, 0], [0, -0.02, 0.005]])
    before = model.predict(
        kp, np.zeros(3), actions
    )  # (builds the folded-weights cache, which the edit must invalidate)
    first, last = model.net[0], model.net[2]
    with torch.no_grad():
        first.weight.zero_()
        first.weight[:3, -3:] = torch.eye(3)
        first.weight[3:, -3:] = -torch.eye(3)
        first.bias.zero_()
        last.weight.copy_(torch.from_numpy(np.concatenate([w, -w], 1)))
        last.bias.copy_(torch.from_numpy(b))
    expected = kp + (actions @ m_true.T).reshape(3, K, 2)
    np.testing.assert_allclose(model.predict(kp, np.zeros(3), actions), expected, atol=1e-6)
    np.testing.assert_allclose(model.predictor(kp, np.zeros(3))(actions), expected, atol=1e-6)
    assert np.abs(before - expected).max() > 1e-3


def test_predict_broadcasts_and_predictor_matches(trained):
    model, _, _ = trained
    rng = np.random.default_rng(6)
    kp, ee = rng.uniform(0.2, 0.8, (K, 2)), rng.uniform(LOW, HIGH)
    actions = rng.uniform(-MAX_STEP, MAX_STEP, (7, 3))
    one = model.predict(kp, ee, actions)
    assert one.shape == (7, K, 2) and one.dtype == np.float64
    full = model.predict(np.repeat(kp[None], 7, 0), np.repeat(ee[None], 7, 0), actions)
    np.testing.assert_allclose(one, full, atol=1e-7)
    np.testing.assert_allclose(model.predictor(kp, ee)(actions), one, atol=1e-5)
    with pytest.raises(ValueError, match="keypoints must have shape"):
        model.predict(np.zeros((3, 2)), ee, actions)
    with pytest.raises(ValueError, match="ee must have shape"):
        model.predict(kp, np.zeros((2, 3)), actions)
    with pytest.raises(ValueError, match="actions must have shape"):
        model.predict(kp, ee, np.zeros(3))
    with pytest.raises(ValueError, match="non-finite"):
        model.predict(kp, ee, np.full((2, 3), np.nan))
    with pytest.raises(RuntimeError, match="not been fitted"):
        KeypointDynamics(K).predict(kp, ee, actions)
    with pytest.raises(ValueError, match="3 keypoints"):
        model.error(Transitions(np.zeros((1, 3, 2)), np.zeros((1, 3)), np.zeros((1, 3)), np.zeros((1, 3, 2))))


def test_error_is_the_mean_l1_per_coordinate():
    class Shifted(KeypointDynamics):
        def predict(self, keypoints, ee, actions):  # the truth plus 0.01 in x and -0.03 in y
            return true_next(np.asarray(keypoints), np.asarray(actions)) + np.array([0.01, -0.03])

    data = synthetic(20, seed=7)
    assert Shifted(K).error(data) == pytest.approx(0.02)


def test_same_seed_same_model_and_no_global_rng_use():
    data, probe = synthetic(300, seed=8), synthetic(50, seed=9)
    torch_state, numpy_state = torch.get_rng_state(), np.random.get_state()
    preds = []
    for seed in (11, 11, 12):
        model = KeypointDynamics(K, hidden=32, batch_size=64, seed=seed)
        model.fit(data, 40)
        model.update(data, probe, 5)
        preds.append(model.predict(probe.keypoints, probe.ee, probe.actions))
    np.testing.assert_array_equal(preds[0], preds[1])
    assert np.abs(preds[0] - preds[2]).max() > 1e-6
    assert torch.equal(torch.get_rng_state(), torch_state)
    assert all(np.array_equal(a, b) for a, b in zip(np.random.get_state(), numpy_state))


def test_save_load_round_trip_predicts_and_trains_on_identically(tmp_path):
    data, new = synthetic(300, seed=10), synthetic(40, seed=11, a_map=A2)
    model = KeypointDynamics(K, hidden=32, layers=3, batch_size=32, weight_decay=1e-4, seed=5)
    model.fit(data, 30)
    model.save(tmp_path / "dynamics.pt")
    assert torch.load(tmp_path / "dynamics.pt", weights_only=True)["settings"]["layers"] == 3
    loaded = KeypointDynamics.load(tmp_path / "dynamics.pt")
    np.testing.assert_array_equal(
        loaded.predict(new.keypoints, new.ee, new.actions), model.predict(new.keypoints, new.ee, new.actions)
    )
    assert loaded.update(data, new, 20) == model.update(data, new, 20)  # same Adam state and minibatch draws
    np.testing.assert_array_equal(
        loaded.predict(new.keypoints, new.ee, new.actions), model.predict(new.keypoints, new.ee, new.actions)
    )
    with pytest.raises(FileNotFoundError):
        KeypointDynamics.load(tmp_path / "missing.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a model")
    with pytest.raises(ValueError, match="not a viptl keypoint dynamics model"):
        KeypointDynamics.load(tmp_path / "junk.pt")


def test_training_arguments_are_checked():
    data = synthetic(10, seed=12)
    model = KeypointDynamics(K, hidden=8)
    with pytest.raises(ValueError, match="steps"):
        model.fit(data, -1)
    with pytest.raises(ValueError, match="at least one transition"):
        model.fit(Transitions.from_sequence(np.zeros((1, K, 2)), np.zeros((1, 3))), 1)
    with pytest.raises(ValueError, match="new_fraction"):
        model.update(data, data, 1, new_fraction=1.5)
    with pytest.raises(ValueError, match="`new`, which has no transitions"):
        model.update(data, Transitions.from_sequence(np.zeros((1, K, 2)), np.zeros((1, 3))), 1)
    with pytest.raises(TypeError, match="Transitions"):
        model.fit((data.keypoints, data.ee), 1)
    with pytest.raises(ValueError, match=">= 1"):
        KeypointDynamics(K, layers=0)


def test_per_trial_update_learns_a_new_regime(tmp_path):
    """Play moves left (x displacement <= 0) under map A1; the trial moves right under another map, A2."""
    play, old_held_out = synthetic(2000, seed=13, sign_x=-1), synthetic(500, seed=14, sign_x=-1)
    trial, new_held_out = synthetic(64, seed=15, a_map=A2, sign_x=+1), synthetic(500, seed=16, a_map=A2, sign_x=+1)
    model = KeypointDynamics(K, seed=0)
    model.fit(play, 300)
    model.save(tmp_path / "play.pt")
    old_before, new_before = model.error(old_held_out), model.error(new_held_out)
    assert new_before > 10 * old_before  # the play model knows nothing of the new regime

    model.update(play, trial, 200, new_fraction=0.5)
    old_after, new_after = model.error(old_held_out), model.error(new_held_out)
    assert new_after < new_before / 3
    assert old_after < max(3 * old_before, 0.002)  # the play regime is not forgotten

    # The same steps on the plain union (the trial's share of each batch being its share of the data) learn less.
    plain = KeypointDynamics.load(tmp_path / "play.pt")
    plain.update(play, trial, 200, new_fraction=len(trial) / (len(play) + len(trial)))
    assert plain.error(new_held_out) > 1.5 * new_after


# ---------------------------------------------------------------- sampling and MPC


@pytest.mark.parametrize("ee", [np.array([0.0, 0.0, 0.5]), np.array([0.195, -0.2, 0.59]), LOW.copy()])
def test_sample_actions(ee):
    actions = sample_actions(np.random.default_rng(0), 5000, MAX_STEP, ee, LOW, HIGH)
    assert actions.shape == (5000, 3)
    np.testing.assert_array_equal(actions[0], 0.0)
    assert np.linalg.norm(actions, axis=1).max() <= MAX_STEP + 1e-12
    targets = ee + actions
    assert np.all(targets >= LOW - 1e-12) and np.all(targets <= HIGH + 1e-12)
    if ee[0] == 0.0:  # away from the walls: uniform in the ball, so P(|a| <= r/2) = 1/8 and mean(a) = 0
        norms = np.linalg.norm(actions[1:], axis=1)
        assert np.mean(norms <= MAX_STEP / 2) == pytest.approx(1 / 8, abs=0.02)
        assert np.abs(actions.mean(0)).max() < 0.05 * MAX_STEP


def test_sample_actions_outside_the_box_never_moves_further_out():
    ee = np.array([0.25, 0.0, 0.5])  # 5 cm beyond high[0]
    actions = sample_actions(np.random.default_rng(1), 500, MAX_STEP, ee, LOW, HIGH)
    assert np.all(actions[:, 0] <= 0.0) and np.any(actions[:, 0] < 0.0)
    assert np.linalg.norm(actions, axis=1).max() <= MAX_STEP + 1e-12
    with pytest.raises(ValueError, match="low"):
        sample_actions(np.random.default_rng(0), 5, MAX_STEP, ee, HIGH, LOW)
    with pytest.raises(ValueError, match="n must be"):
        sample_actions(np.random.default_rng(0), 0, MAX_STEP, ee, LOW, HIGH)
    assert sample_actions(np.random.default_rng(0), 1, MAX_STEP, ee, LOW, HIGH).shape == (1, 3)


def test_mpc_picks_the_best_action_of_a_known_model():
    """A model whose prediction is kp + M @ action with M = [[1, 0, 0], [0, 2, 0]] per keypoint (z moves nothing)."""

    class Linear(KeypointDynamics):
        def predict(self, keypoints, ee, actions):
            actions = np.asarray(actions)
            step = np.stack([actions[:, 0], 2 * actions[:, 1]], -1)  # (M, 2), the same for every keypoint
            return np.asarray(keypoints)[None] + step[:, None, :]

    model = Linear(2)
    kp = np.array([[0.2, 0.2], [0.6, 0.4]])
    target = kp + np.array([0.01, 0.01])  # reached exactly by a = (0.01, 0.005, anything)
    candidates = np.array([[0, 0, 0], [0.01, 0.01, 0], [0.01, 0.005, 0.3], [0.01, 0.005, 0.0], [-0.01, 0.005, 0]])
    i, predicted, distance = mpc_choose(model, kp, np.zeros(3), target, candidates)
    assert i == 2 and distance == pytest.approx(0.0, abs=1e-15)  # first of the tied exact ones
    np.testing.assert_allclose(predicted, target)
    # Unreachable among these: distances (|dx| + |dy|) / 2 per coordinate are 0.01, 0.0055, 0.0075.
    candidates = np.array([[0, 0, 0], [0.009, 0.004, 0], [0.02, 0.0, 0]])
    i, predicted, distance = mpc_choose(model, kp, np.zeros(3), target, candidates)
    assert i == 1 and distance == pytest.approx((0.001 + 0.002) / 2)
    np.testing.assert_allclose(predicted, kp + np.array([0.009, 0.008]))
    with pytest.raises(ValueError, match="target_keypoints"):
        mpc_choose(model, kp, np.zeros(3), target[:1], candidates)
    with pytest.raises(ValueError, match="actions"):
        mpc_choose(model, kp, np.zeros(3), target, np.zeros((0, 3)))


def test_mpc_with_the_trained_model_finds_a_near_best_action(trained):
    model, _, _ = trained
    rng = np.random.default_rng(17)
    for _ in range(5):
        kp, ee = rng.uniform(0.3, 0.7, (K, 2)), rng.uniform(LOW + MAX_STEP, HIGH - MAX_STEP)
        wanted = rng.uniform(-0.7, 0.7, 3) * MAX_STEP / np.sqrt(3)
        target = true_next(kp, wanted[None])[0]
        candidates = sample_actions(rng, 2000, MAX_STEP, ee, LOW, HIGH)
        i, predicted, distance = mpc_choose(model, kp, ee, target, candidates)
        true_distance = np.abs(true_next(kp, candidates) - target).mean(axis=(1, 2))
        best = int(np.argmin(true_distance))
        assert np.linalg.norm(candidates[i] - candidates[best]) < 0.2 * MAX_STEP  # (the model's error: ~5 % of a step)
        assert true_distance[i] < true_distance[best] + 0.0005
        assert np.linalg.norm(candidates[i] - wanted) < 0.25 * MAX_STEP  # 2000 candidates lie ~0.1 step apart
        assert distance == pytest.approx(np.abs(predicted - target).mean())
