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


def test_the_views_are_the_squares_of_a_wide_or_tall_frame_and_the_half_rate_centre():
    from benchmarks.periodicity import factor_errors, view_frames

    wide = np.zeros((4, 10, 30, 3), np.uint8)
    wide[..., :10, 0] = 1  # the left square
    wide[..., 10:20, 1] = 1  # the centre square
    wide[..., 20:, 2] = 1  # the right square
    for view, channel in (("first", 0), ("centre", 1), ("last", 2)):
        square = view_frames(wide, view, 10)
        assert square.shape == (4, 10, 10, 3) and (square[..., channel] == 1).all()
        assert (square.sum(axis=-1) == 1).all()
    assert (view_frames(wide, "half_rate", 10) == view_frames(wide, "centre", 10)[::2]).all()
    tall = np.zeros((3, 20, 10, 3), np.uint8)
    tall[:, 10:] = 7  # the bottom square
    assert (view_frames(tall, "last", 10) == 7).all() and (view_frames(tall, "first", 10) == 0).all()
    with pytest.raises(SystemExit, match="Unknown view"):
        view_frames(wide, "top", 10)
    # 8 of 4 and 2 of 4 are whole factors; 5 of 4, a refusal and 6 of 4 (exactly 1.5) count as they say.
    assert factor_errors([4, 4, 4, 4, 4], [8, 2, 5, None, 6]) == 3
