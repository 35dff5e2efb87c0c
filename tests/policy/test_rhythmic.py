"""Tests for viptl.policy.rhythmic (the policy: waypoints -> rDMP skill)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.conftest import compose_config
from tests.policy.helpers import PERIOD_S, SHIFT, WAYPOINTS
from viptl.policy.limits import MotionLimits
from viptl.policy.rhythmic import RhythmicPolicy
from viptl.policy.skill import RhythmicSkill


def test_policy_trajectory_equals_fit_then_trajectory(policy: RhythmicPolicy) -> None:
    direct = policy.trajectory(WAYPOINTS).positions
    np.testing.assert_array_equal(direct, policy.fit(WAYPOINTS).trajectory().positions)


def test_params_round_trip(policy: RhythmicPolicy) -> None:
    assert policy.n_params == 15
    x = np.arange(15.0)
    waypoints = policy.waypoints_from_params(x)
    assert waypoints.shape == (5, 3)
    np.testing.assert_array_equal(waypoints[1], [3.0, 4.0, 5.0])  # row-major: v_2 = x[3:6]
    np.testing.assert_array_equal(policy.params_from_waypoints(waypoints), x)
    with pytest.raises(ValueError, match="15 parameters"):
        policy.waypoints_from_params(np.zeros(14))
    skill = policy.skill_from_params(WAYPOINTS.ravel())
    np.testing.assert_array_equal(skill.waypoints, WAYPOINTS)
    np.testing.assert_array_equal(skill.trajectory().positions, policy.fit(WAYPOINTS).trajectory().positions)


def test_policy_rejects_wrong_waypoint_count(policy: RhythmicPolicy) -> None:
    with pytest.raises(ValueError, match=r"expected waypoints of shape \(5, 3\).*got shape \(6, 3\)"):
        policy.fit(np.vstack([WAYPOINTS, WAYPOINTS[:1]]))
    with pytest.raises(ValueError, match=r"got shape \(5, 2\)"):
        policy.fit(WAYPOINTS[:, :2])


def test_policy_rejects_nan_waypoints(policy: RhythmicPolicy) -> None:
    bad = WAYPOINTS.copy()
    bad[3, 2] = np.nan
    with pytest.raises(ValueError, match=r"NaN or infinite values \(rows \[3\]\)"):
        policy.fit(bad)
    with pytest.raises(ValueError, match="NaN"):
        policy.trajectory(np.where(np.isnan(bad), np.inf, bad))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_waypoints": 2}, "n_waypoints must be >= 3"),
        ({"n_periods": 0}, "n_periods must be >= 1"),
        ({"period_s": -1.0}, "period_s must be > 0"),
        ({"dt": 0.0}, "dt must be > 0"),
        ({"dt": 5.0}, "must be shorter than the trajectory"),
        ({"n_basis": 1}, "n_basis must be >= 2"),
        ({"samples_per_period": 30}, "samples_per_period must be >= 100"),
        ({"width": -3.0}, "width must be > 0"),
        ({"onset": -0.1}, "policy.onset must be a number of periods >= 0"),
    ],
)
def test_policy_constructor_validation(kwargs: dict, message: str) -> None:
    args = {"n_waypoints": 5, "n_periods": 2, "period_s": 1.0, "dt": 0.01, **kwargs}
    with pytest.raises(ValueError, match=message):
        RhythmicPolicy(**args)


def test_policy_passes_dmp_settings_through() -> None:
    policy = RhythmicPolicy(5, 2, 1.0, 0.01, n_basis=30, alpha_z=20.0, alpha_g=3.0, width=50.0)
    dmp = policy.fit(WAYPOINTS).dmp
    assert (dmp.n_basis, dmp.alpha_z, dmp.beta_z, dmp.alpha_g, dmp.width) == (30, 20.0, 5.0, 3.0, 50.0)
    assert dmp.tau == pytest.approx(1.0 / (2.0 * math.pi))


def test_policy_acceleration_is_continuous_at_period_boundaries() -> None:
    """Across a goal change the acceleration step shrinks with dt (continuous), unlike a jump."""

    def boundary_step(dt: float) -> float:
        skill = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=PERIOD_S, dt=dt).fit(WAYPOINTS)
        ddy = skill.rollout().ddy
        j = round(PERIOD_S / dt)  # the goal target changes at t = 1 s (sample j)
        return float(np.abs(np.diff(ddy[j - 1 : j + 2], axis=0)).max())

    coarse, fine = boundary_step(0.002), boundary_step(0.001)
    assert 0.35 < fine / coarse < 0.65, (coarse, fine)  # O(dt): only the jerk changes
    # An unfiltered goal step of the same size would change the acceleration at once by
    # alpha_z * beta_z * |shift| / tau^2 (about 120 m/s^2 here), whatever dt.
    tau = PERIOD_S / (2 * math.pi)
    jump = 25.0 * 25.0 / 4 * np.abs(SHIFT).max() / tau**2
    assert coarse < 0.01 * jump


def test_an_approach_needs_the_start_and_zero_is_the_paper_execution() -> None:
    limits = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0))
    with pytest.raises(ValueError, match="robot's start position"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, limits=limits, approach=0.25).fit(WAYPOINTS)
    with pytest.raises(ValueError, match="robot's start position"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, approach=0.25).fit(WAYPOINTS)
    with pytest.raises(ValueError, match="policy.approach must be a number of periods >= 0"):
        RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, approach=-0.1)
    skill = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, limits=limits).fit(WAYPOINTS)
    with pytest.raises(ValueError, match="needs the start position"):
        RhythmicSkill(dmp=skill.dmp, waypoints=WAYPOINTS, shift=SHIFT, period_s=1.0, n_periods=3, dt=0.01, approach=0.2)
    with_start = MotionLimits(0.5, np.full(3, -1.0), np.full(3, 1.0), start=np.zeros(3))
    off = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0, limits=with_start).fit(WAYPOINTS)
    # Approach 0: the start is not used.
    np.testing.assert_array_equal(off.trajectory().positions, skill.trajectory().positions)


def test_the_defaults_are_the_methods_and_rdmp_paper_is_the_papers_policy() -> None:
    policy = RhythmicPolicy(n_waypoints=5, n_periods=3, period_s=1.0)
    assert (policy.alpha_g, policy.onset_from_demo, policy.approach, policy.feasible) == (0.3183, True, 0.0, True)
    method = compose_config(["policy=rdmp"]).policy
    assert (method.alpha_g, method.onset_from_demo, method.approach, method.feasible) == (0.3183, True, None, True)
    paper = compose_config(["policy=rdmp_paper"]).policy
    assert (paper.alpha_g, paper.onset_from_demo, paper.approach, paper.feasible) == (0.3183, False, 0.0, False)
