"""benchmarks.equivalence: runs compared cell by cell, wall times aside."""

from __future__ import annotations

from pathlib import Path

from benchmarks.equivalence import compare, main

HEADER = "trial,w1_x,objective,seconds,propose_seconds,status\n"


def _run(root: Path, name: str, rows: list[str]) -> None:
    (root / name).mkdir(parents=True)
    (root / name / "trials.csv").write_text(HEADER + "".join(r + "\n" for r in rows))


def test_runs_that_differ_only_in_wall_times_are_identical_and_any_other_cell_is_not(tmp_path):
    before, after = tmp_path / "before", tmp_path / "after"
    _run(before, "wiping_bo", ["1,0.25,-0.5,1.0,0.1,ok", "2,0.5,-0.25,1.0,0.1,ok"])
    _run(after, "wiping_bo", ["1,0.25,-0.5,3.0,0.7,ok", "2,0.5,-0.25,2.5,0.2,ok"])
    _run(before, "rope_bo", ["1,0.25,-0.5,1.0,0.1,ok"])
    _run(after, "rope_bo", ["1,0.25,-0.50000001,1.0,0.1,ok"])
    _run(before, "stirring_bo", ["1,0.25,-0.5,1.0,0.1,ok"])
    lines = compare(before, after)
    assert lines == [
        "rope_bo: DIFFERENT (1 cells, 1 vs 1 rows; first (1, 'objective', '-0.5', '-0.50000001'))",
        f"stirring_bo: MISSING in {after}",
        "wiping_bo: identical (2 rows)",
    ]
    assert main(["compare", str(before), str(after)]) == 1
    (after / "rope_bo" / "trials.csv").write_text(HEADER + "1,0.25,-0.5,9.0,0.1,ok\n")
    _run(after, "stirring_bo", ["1,0.25,-0.5,1.0,0.1,ok"])
    assert main(["compare", str(before), str(after)]) == 0
