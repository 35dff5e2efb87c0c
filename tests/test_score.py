import numpy as np
import pytest

from viptl.score import l1_distance, resample, score_trajectory


def _line(n, length=1.0):
    t = np.linspace(0, 1, n)
    return np.stack([length * t, np.zeros(n), np.zeros(n)], axis=1)


def test_resample_keeps_ends_and_interpolates_linearly():
    out = resample(_line(3), 5)
    np.testing.assert_allclose(out[:, 0], [0, 0.25, 0.5, 0.75, 1.0])


def test_l1_distance_by_hand():
    a = np.zeros((4, 3))
    b = np.tile([0.1, -0.2, 0.3], (4, 1))
    assert l1_distance(a, b) == pytest.approx(0.6)


def test_exemplary_scores_one_and_standing_still_scores_zero():
    ex = _line(101)
    home = ex[0]
    assert score_trajectory(ex, ex, home).score == pytest.approx(1.0)
    still = score_trajectory(np.tile(home, (50, 1)), ex, home)
    assert still.score == pytest.approx(0.0)
    assert still.distance == pytest.approx(still.reference)
    # The reference of a line from 0 to 1 m, standing at 0: mean |x| = 0.5 m.
    assert still.reference == pytest.approx(0.5)


def test_score_is_linear_in_distance_and_clipped():
    ex = _line(101)
    home = ex[0]
    shifted = ex + np.array([0.0, 0.1, 0.0])  # d = 0.1, d0 = 0.5 -> 0.8
    s = score_trajectory(shifted, ex, home)
    assert s.distance == pytest.approx(0.1)
    assert s.score == pytest.approx(0.8)
    far = ex + np.array([0.0, 2.0, 0.0])
    s_far = score_trajectory(far, ex, home)
    assert s_far.score == 0.0 and s_far.unclipped == pytest.approx(1 - 2.0 / 0.5)


def test_executed_length_does_not_matter_after_resampling():
    ex = _line(101)
    assert score_trajectory(_line(37), ex, ex[0]).score == pytest.approx(1.0)


def test_degenerate_exemplary_is_refused():
    ex = np.zeros((10, 3))
    with pytest.raises(ValueError, match="never leaves"):
        score_trajectory(ex, ex, np.zeros(3))
