"""benchmarks.objective_line on a finished tiny run: alpha 0 is the kept skill, alpha 1 the ceiling's."""

from __future__ import annotations

import json

import numpy as np
import pytest

import benchmarks.objective_line as objective_line
from tests.conftest import compose_config, tiny
from viptl.run.experiment import run
from viptl.run.folder import read_trials


def test_the_segment_starts_at_the_kept_trial_and_ends_at_the_ceiling(tmp_path, one_torch_thread, capsys):
    run(compose_config([*tiny("bo"), "trials=2"]), output_dir=tmp_path)
    rows = read_trials(tmp_path / "trials.csv")
    kept = rows[int(json.loads((tmp_path / "summary.json").read_text())["best_trial"]) - 1]
    points = objective_line.line(tmp_path, [], steps=2)
    assert [p[0] for p in points] == [0.0, 0.5, 1.0]
    # The simulator is deterministic: re-executing the kept skill gives the run's own figures.
    assert points[0][1] == pytest.approx(kept["objective"], abs=1e-4)
    assert points[0][2] == pytest.approx(kept["score"], abs=1e-4)
    assert all(np.isfinite(p[1]) and 0.0 <= p[2] <= 1.0 for p in points)
    objective_line.main([str(tmp_path), "--steps", "2"])
    out = capsys.readouterr().out
    assert "objective ~ score" in out and str(tmp_path) in out


def test_a_folder_without_a_finished_run_is_refused(tmp_path):
    with pytest.raises(SystemExit, match="config.yaml does not exist"):
        objective_line.line(tmp_path, [], steps=2)
