"""benchmarks.generalisation's plan and table, on run folders written here (no runs are launched)."""

from __future__ import annotations

import json

import numpy as np

import benchmarks.generalisation as generalisation
from benchmarks.compose import compose
from tests.benchmarks.test_compare_optimizers import _write_run


def test_every_variant_composes_and_moves_the_demo_outside_the_default_ranges():
    default = compose([]).demo
    for name, overrides in generalisation.VARIANTS.items():
        demo = compose(overrides).demo
        if name == "in_range":
            assert demo == default
            continue
        changed = {k for k in default if demo[k] != default[k]}
        assert len(changed) == 1, (name, changed)  # one property of the demonstrator at a time
        key = changed.pop()
        if key == "speed_range":
            assert max(demo.speed_range) < min(default.speed_range) or min(demo.speed_range) > max(default.speed_range)
        elif key == "phase_range":
            assert min(demo.phase_range) > max(default.phase_range)
        elif key == "jitter_m":
            assert demo.jitter_m > default.jitter_m
        else:
            assert key == "n_periods"


def test_the_plan_runs_every_keypoint_run_before_any_oracle_and_alternates_tasks():
    jobs = generalisation.plan(["rope", "wiping"], ["in_range", "phase_0.5"], 5, [11], oracle=True)
    assert [j[2] for j in jobs] == ["keypoint"] * 4 + ["oracle"] * 4
    assert [j[0] for j in jobs[:4]] == ["rope", "wiping", "rope", "wiping"]
    assert {j[3:] for j in jobs} == {(5, 11)}
    assert all(j[2] == "keypoint" for j in generalisation.plan(["rope"], ["in_range"], 5, [11], oracle=False))
    known = generalisation.plan(["rope"], ["in_range", "jitter_8mm"], 5, [11], oracle=True, known=True)
    assert [j[2] for j in known] == ["keypoint"] * 2 + ["knownperiod"] * 2 + ["oracle"] * 2


def test_the_known_period_is_the_tasks_period_at_the_demonstrators_drawn_speed_in_video_frames():
    # DemoSource draws the speed first from its seeded generator: speed_range (0.85, 1.15) by default.
    task = compose(["task=stirring"]).task
    speed = np.random.default_rng(11).uniform(0.85, 1.15)
    assert generalisation.known_period("stirring", "in_range", 11) == (task.n_periods, task.period_s / speed * 10.0)
    # A variant's own settings apply: 6 periods, and a fixed speed of 0.7.
    assert generalisation.known_period("stirring", "periods_6", 11)[0] == 6
    assert generalisation.known_period("stirring", "speed_0.7", 11)[1] == task.period_s / 0.7 * 10.0


def test_the_table_gives_scores_effect_periods_the_period_error_the_oracle_the_known_period_and_the_summary(tmp_path):
    jobs = generalisation.plan(["rope"], ["in_range", "phase_0.5", "periods_6"], 5, [11], oracle=True)
    first = generalisation.run_dir(tmp_path, "rope", "in_range", "keypoint", 5, 11)
    _write_run(first, [-3.0, -2.0, -1.0], [0.5, 0.6, 0.9])
    _, true = generalisation.known_period("rope", "in_range", 11)
    periods = {"true_periods": 3, "n_periods": 3, "period_frames": 0.99 * true}  # counted 1 % short
    (first / "periodicity.json").write_text(json.dumps(periods))
    oracle = generalisation.run_dir(tmp_path, "rope", "in_range", "oracle", 5, 11)
    _write_run(oracle, [0.5, 0.9, 0.95], [0.5, 0.9, 0.95])
    known = generalisation.run_dir(tmp_path, "rope", "in_range", "knownperiod", 5, 11)
    _write_run(known, [-2.0, -1.0, -0.5], [0.8, 0.85, 0.97])
    second = generalisation.run_dir(tmp_path, "rope", "phase_0.5", "keypoint", 5, 11)
    _write_run(second, [-1.0, -2.0, -3.0], [0.7, 0.9, 0.95], success=0.0)  # the first trial stays the kept one
    lines = generalisation.table(tmp_path, jobs, trials=3).splitlines()
    rows = {line.split("|")[2].strip(): [c.strip() for c in line.strip("|").split("|")] for line in lines[2:5]}
    assert rows["in_range"][3:] == ["0.900", "yes", "3 / 3", "-1.00 %", "0.950", "0.970"]
    assert rows["phase_0.5"][3:] == ["0.700", "**no**", "-", "-", "-", "-"]
    assert rows["periods_6"][3:] == ["-", "-", "-", "-", "-", "-"]  # not run yet
    summary = [c.strip() for c in lines[-1].strip("|").split("|")]
    assert summary == ["rope", "2", "0.800", "0.800", "0.700", "1/2"]  # trials < 10: the last trial counts as "@10"


def test_a_variant_that_repeats_the_in_range_demo_is_marked_and_counted_once_in_the_summary(tmp_path):
    # The rope performs 3 periods, so its periods_3 demo is its in-range demo; stirring performs 4.
    assert generalisation.repeats_in_range("rope", "periods_3", 11)
    assert not generalisation.repeats_in_range("stirring", "periods_3", 11)
    assert not generalisation.repeats_in_range("rope", "in_range", 11)
    assert not generalisation.repeats_in_range("rope", "periods_3", 11, ("task.n_periods=4",))
    jobs = generalisation.plan(["rope"], ["in_range", "periods_3"], 5, [11], oracle=False)
    for variant, scores in (("in_range", [0.6, 0.8, 0.9]), ("periods_3", [0.6, 0.8, 0.7])):
        _write_run(generalisation.run_dir(tmp_path, "rope", variant, "keypoint", 5, 11), [-3.0, -2.0, -1.0], scores)
    lines = generalisation.table(tmp_path, jobs, trials=3).splitlines()
    assert lines[3].split("|")[2].strip() == "periods_3 (= in_range)"
    summary = [c.strip() for c in lines[-1].strip("|").split("|")]
    assert summary == ["rope", "1", "0.900", "0.900", "0.900", "1/1"]
