"""Tests for viptl.policy.rdmp (rhythmic DMP)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from viptl.policy.rdmp import (
    DEFAULT_PARTITION_RIPPLE,
    RDMPRollout,
    RhythmicDMP,
    default_width,
    period_for_tau,
    tau_for_period,
)

PERIOD = 1.0  # s
TAU = PERIOD / (2.0 * math.pi)
CENTRE = np.array([0.5, 0.0, 0.3])  # m


def figure_eight(phase: np.ndarray) -> np.ndarray:
    """3-D figure-eight with a third harmonic in z, (M,) phases -> (M, 3) metres."""
    phase = np.asarray(phase, dtype=float)
    return np.stack(
        [
            CENTRE[0] + 0.10 * np.sin(phase),
            CENTRE[1] + 0.05 * np.sin(2.0 * phase),
            CENTRE[2] + 0.02 * np.cos(phase) + 0.01 * np.sin(3.0 * phase),
        ],
        axis=1,
    )


def demo(n_samples: int = 200) -> np.ndarray:
    return figure_eight(2.0 * math.pi * np.arange(n_samples) / n_samples)


@pytest.fixture(scope="module")
def dmp() -> RhythmicDMP:
    return RhythmicDMP().fit(demo(), TAU)


PTP = np.ptp(demo(2000), axis=0)  # (3,) peak-to-peak extent of the demo, m


# ---------------------------------------------------------------------- reproduction


def test_rollout_reproduces_demo_over_all_periods(dmp: RhythmicDMP) -> None:
    # Compare against the analytic curve (not the fitted samples) at every output time.
    result = dmp.rollout(n_periods=3, dt=0.002)
    expected = figure_eight(result.t / TAU)
    abs_err = np.abs(result.y - expected).max(axis=0)
    # Defaults (N = 25, h ~= 40.4): per dimension [0.012, 0.048, 0.044] of that
    # dimension's extent, 0.024 of the figure's largest extent. The floor is the smoothing bias
    # of zeroth-order LWR with 25 bases on the 2nd/3rd harmonics (see default_width).
    assert np.all(abs_err / PTP < 0.05), abs_err / PTP
    assert abs_err.max() / PTP.max() < 0.03


def test_more_bases_reproduce_demo_within_two_percent() -> None:
    result = RhythmicDMP(n_basis=50).fit(demo(), TAU).rollout(n_periods=3, dt=0.002)
    rel_err = np.abs(result.y - figure_eight(result.t / TAU)).max(axis=0) / PTP
    assert np.all(rel_err < 0.015), rel_err  # [0.003, 0.012, 0.012] here


def test_single_harmonic_is_reproduced_tighter() -> None:
    phase = 2.0 * math.pi * np.arange(200) / 200
    y = np.stack([0.2 * np.cos(phase), 0.1 * np.sin(phase)], axis=1)
    result = RhythmicDMP().fit(y, TAU).rollout(2, 0.002)
    expected = np.stack([0.2 * np.cos(result.t / TAU), 0.1 * np.sin(result.t / TAU)], axis=1)
    rel_err = np.abs(result.y - expected).max(axis=0) / np.array([0.4, 0.2])
    assert np.all(rel_err < 0.015), rel_err  # 0.0124 here


def test_goal_is_demo_centre(dmp: RhythmicDMP) -> None:
    np.testing.assert_allclose(dmp.goal, CENTRE, atol=1e-12)
    assert dmp.weights.shape == (25, 3)
    assert dmp.n_dims == 3
    assert dmp.period == pytest.approx(PERIOD)


def test_rollout_starts_on_limit_cycle(dmp: RhythmicDMP) -> None:
    result = dmp.rollout(n_periods=3, dt=0.002)
    per = 500
    # No start-up transient: the first period equals the third one.
    np.testing.assert_allclose(result.y[:per], result.y[2 * per : 3 * per], atol=1e-6 * PTP.max())
    # And the start is close to the demo's first sample.
    assert np.all(np.abs(result.y[0] - demo()[0]) < 0.02 * PTP)


def test_rollout_matches_independent_ode_solution(dmp: RhythmicDMP) -> None:
    # Integrate the same equations, with the goal filter as an ODE state and the goal target
    # switched between separate solver calls, using scipy's DOP853 at tight tolerances.
    n_periods, dt = 2, 0.005
    shift = np.array([0.02, -0.01, 0.005])
    result = dmp.rollout(n_periods, dt, goal_shift=shift)
    period = 2.0 * math.pi * TAU
    x = np.concatenate([dmp.goal + dmp.y0, dmp.z0, dmp.goal])
    reference = np.empty((result.t.size, 9))
    for k in range(n_periods):
        target = dmp.goal + k * shift

        def rhs(t: float, state: np.ndarray, target: np.ndarray = target) -> np.ndarray:
            y, z, g = state[:3], state[3:6], state[6:]
            f = dmp.forcing(t / TAU)[0]
            dz = dmp.alpha_z * (dmp.beta_z * (g - y) - z) + f
            return np.concatenate([z, dz, dmp.alpha_g * (target - g)]) / TAU

        sol = solve_ivp(
            rhs, (k * period, (k + 1) * period), x, method="DOP853", rtol=1e-11, atol=1e-13, dense_output=True
        )
        mask = (result.t >= k * period) & (result.t <= (k + 1) * period)
        reference[mask] = sol.sol(result.t[mask]).T
        x = sol.y[:, -1]
    np.testing.assert_allclose(result.y, reference[:, :3], atol=1e-6 * PTP.max())
    np.testing.assert_allclose(result.goal, reference[:, 6:], atol=1e-12)
    np.testing.assert_allclose(result.dy, reference[:, 3:6] / TAU, atol=1e-5 * np.abs(result.dy).max())


def test_rollout_shapes_and_times(dmp: RhythmicDMP) -> None:
    dt = 0.003
    result = dmp.rollout(n_periods=2, dt=dt)
    n = round(2 * PERIOD / dt) + 1
    assert isinstance(result, RDMPRollout)
    assert result.t.shape == (n,)
    for arr in (result.y, result.dy, result.ddy, result.goal):
        assert arr.shape == (n, 3)
    np.testing.assert_allclose(result.t, dt * np.arange(n))
    assert abs(result.t[-1] - 2 * PERIOD) <= dt / 2


def test_velocity_and_acceleration_are_consistent_with_positions(dmp: RhythmicDMP) -> None:
    dt = 0.001
    result = dmp.rollout(n_periods=1, dt=dt)
    central_v = (result.y[2:] - result.y[:-2]) / (2 * dt)
    central_a = (result.y[2:] - 2 * result.y[1:-1] + result.y[:-2]) / dt**2
    np.testing.assert_allclose(result.dy[1:-1], central_v, atol=1e-3 * np.abs(result.dy).max())
    np.testing.assert_allclose(result.ddy[1:-1], central_a, atol=1e-3 * np.abs(result.ddy).max())


# ---------------------------------------------------------------------- goal shift


def test_periods_coincide_up_to_goal_shift_in_steady_state(dmp: RhythmicDMP) -> None:
    shift = np.array([0.01, -0.005, 0.002])
    n_periods, per = 4, 500
    result = dmp.rollout(n_periods, dt=PERIOD / per, goal_shift=shift)
    for k in range(1, n_periods - 1):
        diff = result.y[(k + 1) * per : (k + 2) * per] - result.y[k * per : (k + 1) * per]
        # One period after a step the goal filter has e^(-2 alpha_g pi) = 3.5e-6 of it left.
        np.testing.assert_allclose(diff, np.broadcast_to(shift, diff.shape), atol=2e-5 * np.abs(shift).max())
    # The filtered goal ends (n_periods - 1) shifts away, and started at the fitted goal.
    np.testing.assert_allclose(result.goal[0], dmp.goal, atol=1e-15)
    final_goal = dmp.goal + (n_periods - 1) * shift
    np.testing.assert_allclose(result.goal[-1], final_goal, atol=1e-5 * np.abs(shift).max())
    # No step inside the first period.
    np.testing.assert_allclose(result.goal[:per], np.broadcast_to(dmp.goal, (per, 3)), atol=1e-15)


def test_goal_override_translates_the_motion(dmp: RhythmicDMP) -> None:
    offset = np.array([0.1, -0.2, 0.05])
    moved = dmp.rollout(2, 0.002, goal=dmp.goal + offset)
    base = dmp.rollout(2, 0.002)
    np.testing.assert_allclose(moved.y - base.y, np.broadcast_to(offset, base.y.shape), atol=1e-12)


def _acceleration_steps(dmp: RhythmicDMP, shift: np.ndarray, dt: float) -> tuple[np.ndarray, int]:
    """|ddy[j+1] - ddy[j]| for all j (m/s^2), and the index j whose step straddles t = 1 s."""
    result = dmp.rollout(3, dt, goal_shift=shift)
    steps = np.abs(np.diff(result.ddy, axis=0))
    j = int(math.floor(PERIOD / dt))
    assert result.t[j] < PERIOD < result.t[j + 1]  # first goal change strictly inside step j
    return steps, j


def test_acceleration_has_no_jump_at_goal_change(dmp: RhythmicDMP) -> None:
    dt = 0.0015  # the switch at t = 1 s falls strictly between two samples
    shift = np.full(3, 0.03)  # m, a large step (30 % of the x excursion)
    unfiltered_jump = dmp.alpha_z * dmp.beta_z * np.abs(shift) / TAU**2  # 185 m/s^2
    steps, j = _acceleration_steps(dmp, shift, dt)
    # Here steps[j] / unfiltered ~= 0.0055 in every dimension.
    assert np.all(steps[j] < 0.01 * unfiltered_jump), steps[j] / unfiltered_jump
    # Continuous, not a spike: the filtered goal only kinks the acceleration, so the step across
    # the switch is no larger than the steps that follow it (a ratio of about 0.37 here).
    assert np.all(steps[j] <= steps[j + 1 : j + 11].max(axis=0)), steps[j - 2 : j + 5]
    # The same measure does see a jump when the goal filter is (nearly) removed (0.96).
    stepped = RhythmicDMP(alpha_g=1e5).fit(demo(), TAU)
    jump_steps, _ = _acceleration_steps(stepped, shift, dt)
    assert np.all(jump_steps[j] > 0.5 * unfiltered_jump), jump_steps[j] / unfiltered_jump


def test_small_goal_change_step_is_like_an_ordinary_step(dmp: RhythmicDMP) -> None:
    steps, j = _acceleration_steps(dmp, np.full(3, 0.005), dt=0.0015)
    normal = steps[: j - 1].max(axis=0)  # largest step during period 0, which has no switch
    assert np.all(steps[j] < 1.5 * normal), steps[j] / normal  # [0.98, 0.01, 0.70] here


# ---------------------------------------------------------------------- scaling


def test_doubling_amplitude_doubles_excursion_about_goal(dmp: RhythmicDMP) -> None:
    one = dmp.rollout(2, 0.002, amplitude=1.0)
    two = dmp.rollout(2, 0.002, amplitude=2.0)
    np.testing.assert_allclose(two.y - two.goal, 2.0 * (one.y - one.goal), atol=1e-12)
    np.testing.assert_allclose(np.ptp(two.y, axis=0), 2.0 * np.ptp(one.y, axis=0), rtol=1e-10)
    np.testing.assert_allclose(two.goal, one.goal)
    zero = dmp.rollout(1, 0.002, amplitude=0.0)
    np.testing.assert_allclose(zero.y, np.broadcast_to(dmp.goal, zero.y.shape), atol=1e-15)


def test_halving_tau_halves_the_period(dmp: RhythmicDMP) -> None:
    dt = 0.001
    full = dmp.rollout(2, dt)  # 2 s
    half = dmp.rollout(2, dt, tau=TAU / 2)  # 1 s
    assert half.t.size == 1001 and full.t.size == 2001
    # half(t) == full(2 t): positions equal, velocities doubled, accelerations quadrupled.
    np.testing.assert_allclose(half.y, full.y[::2], atol=1e-9 * PTP.max())
    np.testing.assert_allclose(half.dy, 2.0 * full.dy[::2], atol=1e-8 * np.abs(full.dy).max())
    np.testing.assert_allclose(half.ddy, 4.0 * full.ddy[::2], atol=1e-8 * np.abs(full.ddy).max())


def test_coarse_dt_is_sub_stepped(dmp: RhythmicDMP) -> None:
    coarse = dmp.rollout(2, 0.05)
    fine = dmp.rollout(2, 0.001)
    np.testing.assert_allclose(coarse.y, fine.y[::50], atol=1e-6 * PTP.max())


def test_period_helpers() -> None:
    assert tau_for_period(2.0 * math.pi) == pytest.approx(1.0)
    assert period_for_tau(tau_for_period(1.7)) == pytest.approx(1.7)
    with pytest.raises(ValueError, match="period_s must be > 0"):
        tau_for_period(0.0)


# ---------------------------------------------------------------------- basis


def test_default_width_bounds_the_basis_ripple() -> None:
    # The partition sum_i psi_i of the default bases is flat to DEFAULT_PARTITION_RIPPLE.
    phase = np.linspace(0.0, 2.0 * math.pi, 20001)
    for n in (2, 10, 25, 50, 100):
        dmp = RhythmicDMP(n_basis=n)
        assert dmp.width == pytest.approx(default_width(n))
        total = dmp.basis(phase).sum(axis=1)
        ripple = 0.5 * (total.max() - total.min()) / total.mean()
        assert ripple == pytest.approx(DEFAULT_PARTITION_RIPPLE, rel=0.02), (n, ripple)
    assert RhythmicDMP(n_basis=25).width == pytest.approx(40.37, abs=0.01)


def test_forcing_is_normalised_mixture() -> None:
    dmp = RhythmicDMP.from_dict(
        {
            "n_basis": 8,
            "width": 5000.0,
            "alpha_z": 25.0,
            "beta_z": 6.25,
            "alpha_g": 2.0,
            "tau": 1.0,
            "goal": np.zeros(2),
            "y0": np.zeros(2),
            "z0": np.zeros(2),
            "weights": np.stack([np.full(8, 3.0), np.arange(8.0)], axis=1),
        }
    )
    phase = np.linspace(-10.0, 10.0, 101)
    f = dmp.forcing(phase)
    np.testing.assert_allclose(f[:, 0], 3.0)  # constant weights -> constant force
    # Narrow bases (no underflow despite h = 5000): at a centre the force is its weight.
    np.testing.assert_allclose(dmp.forcing(2.0 * math.pi * np.arange(8) / 8)[:, 1], np.arange(8.0), atol=1e-9)
    np.testing.assert_allclose(dmp.forcing(phase, amplitude=2.0), 2.0 * f)


# ---------------------------------------------------------------------- persistence


def test_dict_round_trip_gives_identical_rollouts(dmp: RhythmicDMP) -> None:
    params = dmp.to_dict()
    assert isinstance(params["weights"], np.ndarray) and isinstance(params["tau"], float)
    clone = RhythmicDMP.from_dict(params)
    shift = np.array([0.01, 0.0, -0.01])
    a = dmp.rollout(2, 0.002, amplitude=1.3, goal_shift=shift)
    b = clone.rollout(2, 0.002, amplitude=1.3, goal_shift=shift)
    for name in ("t", "y", "dy", "ddy", "goal"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    unfitted = RhythmicDMP.from_dict(RhythmicDMP(n_basis=10, alpha_g=3.0).to_dict())
    assert not unfitted.is_fitted and unfitted.n_basis == 10 and unfitted.alpha_g == 3.0


def test_from_dict_rejects_inconsistent_parameters(dmp: RhythmicDMP) -> None:
    params = dmp.to_dict()
    with pytest.raises(ValueError, match="weights must have shape"):
        RhythmicDMP.from_dict({**params, "weights": np.zeros((24, 3))})
    with pytest.raises(ValueError, match="goal must have shape"):
        RhythmicDMP.from_dict({**params, "goal": np.zeros(2)})
    partial = {k: v for k, v in params.items() if k != "z0"}
    with pytest.raises(ValueError, match="need all of"):
        RhythmicDMP.from_dict(partial)
    with pytest.raises(ValueError, match="lack"):
        RhythmicDMP.from_dict({"n_basis": 25})


# ---------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_basis": 1}, "n_basis must be >= 2"),
        ({"n_basis": 2.5}, "n_basis must be an integer"),
        ({"n_basis": True}, "n_basis must be an integer"),
        ({"width": -1.0}, "width must be > 0"),
        ({"alpha_z": 0.0}, "alpha_z must be > 0"),
        ({"beta_z": float("nan")}, "beta_z must be finite"),
        ({"alpha_g": -2.0}, "alpha_g must be > 0"),
    ],
)
def test_constructor_validation(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        RhythmicDMP(**kwargs)


def test_fit_validation() -> None:
    dmp = RhythmicDMP()
    with pytest.raises(ValueError, match=r"\(P, D\)"):
        dmp.fit(np.zeros(200), TAU)
    with pytest.raises(ValueError, match=r"at least 50"):
        dmp.fit(demo(40), TAU)
    bad = demo()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        dmp.fit(bad, TAU)
    with pytest.raises(ValueError, match="tau must be > 0"):
        dmp.fit(demo(), -1.0)
    assert not dmp.is_fitted


def test_rollout_validation(dmp: RhythmicDMP) -> None:
    with pytest.raises(ValueError, match="not fitted"):
        RhythmicDMP().rollout(1, 0.01)
    with pytest.raises(ValueError, match="n_periods must be >= 1"):
        dmp.rollout(0, 0.01)
    with pytest.raises(ValueError, match="dt must be > 0"):
        dmp.rollout(1, 0.0)
    with pytest.raises(ValueError, match="longer than the rollout"):
        dmp.rollout(1, 10.0)
    with pytest.raises(ValueError, match="amplitude must be >= 0"):
        dmp.rollout(1, 0.01, amplitude=-1.0)
    with pytest.raises(ValueError, match=r"goal_shift must have shape \(3,\)"):
        dmp.rollout(1, 0.01, goal_shift=np.zeros(2))
    with pytest.raises(ValueError, match="goal contains NaN"):
        dmp.rollout(1, 0.01, goal=np.array([0.0, np.nan, 0.0]))


def test_first_shift_period_zero_also_steps_the_goal_at_the_start(dmp: RhythmicDMP) -> None:
    shift = np.array([0.01, -0.005, 0.002])
    n_periods, per = 3, 500
    result = dmp.rollout(n_periods, dt=PERIOD / per, goal_shift=shift, first_shift_period=0)
    # The filtered goal starts at the fitted goal (continuous) and then heads for goal + shift.
    np.testing.assert_allclose(result.goal[0], dmp.goal, atol=1e-15)
    s = 2 * math.pi * 0.25  # a quarter period in
    expected = dmp.goal + (1 - math.exp(-dmp.alpha_g * s)) * shift
    np.testing.assert_allclose(result.goal[per // 4], expected, atol=1e-12)
    # n_periods steps in total instead of n_periods - 1.
    np.testing.assert_allclose(result.goal[-1], dmp.goal + n_periods * shift, atol=1e-5 * np.abs(shift).max())
    with pytest.raises(ValueError, match="first_shift_period"):
        dmp.rollout(2, 0.01, goal_shift=shift, first_shift_period=2)
