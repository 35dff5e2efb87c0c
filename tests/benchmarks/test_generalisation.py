"""benchmarks.generalisation's plan and table, on run folders written here (no runs are launched)."""

from __future__ import annotations

import json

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


def test_the_table_gives_scores_effect_counted_periods_the_oracle_and_the_per_task_summary(tmp_path):
    jobs = generalisation.plan(["rope"], ["in_range", "phase_0.5", "periods_6"], 5, [11], oracle=True)
    first = generalisation.run_dir(tmp_path, "rope", "in_range", "keypoint", 5, 11)
    _write_run(first, [-3.0, -2.0, -1.0], [0.5, 0.6, 0.9])
    (first / "periodicity.json").write_text(json.dumps({"true_periods": 3, "n_periods": 3}))
    oracle = generalisation.run_dir(tmp_path, "rope", "in_range", "oracle", 5, 11)
    _write_run(oracle, [0.5, 0.9, 0.95], [0.5, 0.9, 0.95])
    second = generalisation.run_dir(tmp_path, "rope", "phase_0.5", "keypoint", 5, 11)
    _write_run(second, [-1.0, -2.0, -3.0], [0.7, 0.9, 0.95], success=0.0)  # the first trial stays the kept one
    lines = generalisation.table(tmp_path, jobs, trials=3).splitlines()
    rows = {line.split("|")[2].strip(): [c.strip() for c in line.strip("|").split("|")] for line in lines[2:5]}
    assert rows["in_range"][3:] == ["0.900", "yes", "3 / 3", "0.950"]
    assert rows["phase_0.5"][3:] == ["0.700", "**no**", "-", "-"]
    assert rows["periods_6"][3:] == ["-", "-", "-", "-"]  # not run yet
    summary = [c.strip() for c in lines[-1].strip("|").split("|")]
    assert summary == ["rope", "2", "0.800", "0.800", "0.700", "1/2"]  # trials < 10: the last trial counts as "@10"
