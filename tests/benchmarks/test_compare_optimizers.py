"""benchmarks.compare_optimizers' table, on run folders written here (no runs are launched)."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

import benchmarks.compare_optimizers as compare


def _write_run(folder, objective, score, success=1.0):
    """A finished run folder whose trials have these objectives and scores (best_* follow the objective)."""
    folder.mkdir(parents=True)
    rows, best = [], 0
    for k, (o, s) in enumerate(zip(objective, score)):
        best = k if o > objective[best] else best
        rows.append(
            {
                "trial": k + 1,
                "objective": o,
                "score": s,
                "best_trial": best + 1,
                "best_score": score[best],
                "seconds": 1.0,
                "success": success,
                "tracking_m": 0.002,
            }
        )
    with open(folder / "trials.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    (folder / "summary.json").write_text(json.dumps({"trials": len(rows)}))


def test_rank_correlation_of_objective_and_score():
    assert compare.rank_correlation([1, 2, 3, 4], [0.1, 0.5, 0.6, 0.9]) == pytest.approx(1.0)
    assert compare.rank_correlation([1, 2, 3, 4], [0.9, 0.6, 0.5, 0.1]) == pytest.approx(-1.0)
    assert np.isnan(compare.rank_correlation([1, 2, 3], [0.5, 0.5, 0.5]))  # every trial scored alike
    assert compare.rank_correlation([1, 2, np.nan, 3], [0.1, 0.2, 0.9, 0.3]) == pytest.approx(1.0)  # a failed trial


def test_the_table_gives_kept_scores_success_and_the_objectives_ranking(tmp_path):
    jobs = [("wiping", "viptl", 0, 0), ("wiping", "viptl", 1, 0), ("wiping", "viptl", 2, 0)]
    # Run 0: the objective ranks as the score does; run 1: it ranks the reverse; run 2 has not finished.
    _write_run(compare.run_dir(tmp_path, "wiping", "viptl", 0), [-3.0, -2.0, -1.0], [0.2, 0.4, 0.8])
    _write_run(compare.run_dir(tmp_path, "wiping", "viptl", 1), [-3.0, -2.0, -1.0], [0.8, 0.4, 0.2], success=0.0)
    lines = compare.table(tmp_path, jobs, trials=3).splitlines()
    assert lines[0].endswith("| success | max tracking mm | s/trial | objective ~ score |")
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells[:3] == ["wiping", "viptl", "2 of 3"]
    # The kept execution after 3 trials is the last (best objective) in both runs: scores 0.8 and 0.2.
    assert cells[3] == f"{np.mean([0.8, 0.2]):.3f} ± {np.std([0.8, 0.2]):.3f}"
    assert cells[4:] == ["1/2", "2.0", "1.0", "0.00"]  # median of +1 and -1
