"""benchmarks.keypoints' policy set: its perturbations are centred on a policy that imitates tau_E.

No keypoint model is trained here: the centre and the set depend only on the task, the demo's
speed and phase, and the policy.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
from hydra.utils import instantiate

from tests.conftest import ROOT, compose_config
from viptl.core.types import Video
from viptl.data.demo import Demo
from viptl.policy.limits import MotionLimits
from viptl.score import Evaluator

_spec = importlib.util.spec_from_file_location("keypoints_benchmark", ROOT / "benchmarks" / "keypoints.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _setting(task_name: str):
    """The task, a generated-demo stand-in (speed and phase of demo seed 0, the true periods) and the policy."""
    cfg = compose_config([f"task={task_name}"])
    task = instantiate(cfg.task)
    periods = 4
    demo = Demo(
        video=Video(frames=np.zeros((2, 8, 8, 3), np.uint8), fps=10.0),
        source="test",
        true_periods=periods,
        speed=1.04,
        phase_s=0.135,
    )
    limits = MotionLimits(0.5, task.workspace.low, task.workspace.high)
    policy = instantiate(cfg.policy)(
        n_waypoints=task.n_waypoints, n_periods=periods, period_s=task.period_s, limits=limits
    )
    return task, demo, policy, Evaluator.for_demo(task, demo, dt=0.01)


def test_the_perturbations_centre_imitates_an_exemplary_motion_that_eases_in():
    # Stirring's circle grows from the tray centre over the first period: tau_E sampled there
    # alone scored below standing still. The centre is projected onto the policy's plans.
    task, demo, policy, evaluate = _setting("stirring")
    period = task.period_s / demo.speed
    t = period * np.arange(task.n_waypoints) / (task.n_waypoints - 1)
    first_period = task.waypoint_bounds.clip(task.exemplary_motion(demo.speed * t + demo.phase_s)).ravel()
    assert bench._plan_score(policy, first_period, evaluate) < 0.2

    second_period = task.waypoint_bounds.clip(
        task.exemplary_motion(demo.speed * t + demo.phase_s + task.period_s)
    ).ravel()
    centre = bench.exemplar_waypoints(task, demo, policy, evaluate, max_evaluations=60)
    lo, hi = task.parameter_bounds
    assert centre.shape == lo.shape and np.all(centre >= lo) and np.all(centre <= hi)
    assert bench._plan_score(policy, centre, evaluate) > max(0.8, bench._plan_score(policy, second_period, evaluate))


def test_policy_set_is_uniform_then_perturbations_growing_from_2_to_20_percent_of_the_box():
    task, _, _, _ = _setting("wiping")
    lo, hi = task.parameter_bounds
    centre = (lo + hi) / 2
    x = bench.policy_set(task, centre, 200, np.random.default_rng(0))
    assert x.shape == (400, len(lo)) and np.all(x >= lo) and np.all(x <= hi)
    uniform, perturbed = x[:200], x[200:]
    assert np.abs(uniform.mean(axis=0) - centre).max() < 0.1 * (hi - lo).max()
    spread = np.abs(perturbed - centre) / (hi - lo)
    std = np.linspace(0.02, 0.20, 200)  # the perturbations' std, as fractions of the box
    for rows in (slice(0, 20), slice(90, 110)):  # E|N(0, s)| = s sqrt(2 / pi), far from the bounds
        assert spread[rows].mean() == pytest.approx(std[rows].mean() * np.sqrt(2 / np.pi), rel=0.15)
    assert spread[-20:].mean() > 4 * spread[:20].mean()
