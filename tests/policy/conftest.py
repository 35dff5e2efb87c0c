"""The policy and skill most policy tests share: WAYPOINTS fitted over N_PERIODS periods, no limits."""

from __future__ import annotations

import pytest

from tests.policy.helpers import DT, N_PERIODS, PERIOD_S, WAYPOINTS
from viptl.policy.rhythmic import RhythmicPolicy
from viptl.policy.skill import RhythmicSkill


@pytest.fixture(scope="module")
def policy() -> RhythmicPolicy:
    return RhythmicPolicy(n_waypoints=5, n_periods=N_PERIODS, period_s=PERIOD_S, dt=DT)


@pytest.fixture(scope="module")
def skill(policy: RhythmicPolicy) -> RhythmicSkill:
    return policy.fit(WAYPOINTS)
