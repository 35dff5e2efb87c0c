"""The period-counting benchmark's cross-validation: folds, the grid of settings, and the nested choice."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.periodicity import cross_validate, fold_of, grid_combinations, summary


def test_clips_are_dealt_into_folds_by_their_sorted_index():
    np.testing.assert_array_equal(fold_of(7, 3), [0, 1, 2, 0, 1, 2, 0])
    with pytest.raises(SystemExit, match="--folds"):
        fold_of(5, 1)
    with pytest.raises(SystemExit, match="--folds"):
        fold_of(5, 6)


def test_the_grid_is_every_combination_of_its_settings_as_overrides():
    assert grid_combinations([]) == [[]]
    assert grid_combinations(["a.b:1,2", "c:x"]) == [["a.b=1", "c=x"], ["a.b=2", "c=x"]]
    with pytest.raises(SystemExit, match="KEY:V1,V2"):
        grid_combinations(["a.b=1,2"])


def test_each_fold_is_scored_by_the_choice_made_on_the_other_folds():
    """Combination 0 is right on fold 0's clips, 1 on fold 1's: each fold gets the other's choice, and is
    scored by it, so the held-out figure is worse than either combination's best-case figure."""
    truth = [4, 4, 10, 10]
    folds = np.array([0, 1, 0, 1])
    counts = [
        [4, 8, 10, 10],  # right on clips 0, 2 (fold 0) and 3; clip 1 doubled
        [8, 4, 5, 10],  # right on clips 1, 3 (fold 1); clip 0 doubled and clip 2 halved
    ]
    fold0, fold1, pooled = cross_validate(truth, counts, folds)
    # Fold 0 chooses on fold 1's clips (1, 3): combination 1 is exact there, combination 0 doubles clip 1.
    assert fold0["choice"] == 1 and fold0["tuned"]["mae"] == 0.0
    assert fold0["held_out"] == summary([4, 10], [8, 5])
    # Fold 1 chooses on clips 0, 2: combination 0 is exact there.
    assert fold1["choice"] == 0 and fold1["held_out"] == summary([4, 10], [8, 10])
    assert pooled["fold"] is None
    assert pooled["held_out"] == summary(truth, [8, 8, 5, 10])
    assert pooled["held_out"]["mae"] == pytest.approx((1 + 1 + 0.5 + 0) / 4)


def test_a_refusal_counts_as_zero_and_ties_go_to_the_earlier_combination():
    truth = [3, 3]
    folds = np.array([0, 1])
    fold0, fold1, pooled = cross_validate(truth, [[3, None], [3, None]], folds)
    assert fold0["choice"] == fold1["choice"] == 0
    assert pooled["held_out"]["refused"] == 1 and pooled["held_out"]["mae"] == pytest.approx(0.5)
