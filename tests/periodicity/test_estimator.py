"""The training-free period estimator on signals and videos with known periods."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.periodicity.estimator import SelfSimilarityPeriodEstimator, autocorrelation, single_period_clip


def _signal(period: float, n_frames: int, noise: float = 0.0, drift: float = 0.0, seed: int = 0) -> np.ndarray:
    """(F, 3) features: a fundamental and a second harmonic with phase-shifted channels."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)
    phase = 2 * np.pi * t / period
    x = np.stack([np.sin(phase), np.cos(phase) + 0.4 * np.sin(2 * phase), 0.5 * np.sin(phase + 1.0)], axis=1)
    x += drift * t[:, None] / n_frames
    return x + noise * rng.standard_normal(x.shape)


@pytest.mark.parametrize("period,n_periods", [(20.0, 4), (13.3, 5), (17.6, 3.4), (10.0, 6), (25.0, 2.05)])
def test_period_and_count_of_clean_signals(period, n_periods):
    est = SelfSimilarityPeriodEstimator().estimate(_signal(period, int(round(period * n_periods))))
    assert est.period_frames == pytest.approx(period, rel=0.03)
    assert est.n_periods == int(np.floor(n_periods + 0.2))  # a partial last period of < 80 % is not counted
    assert est.confidence > 0.8


def test_noise_and_drift_do_not_change_the_count():
    x = _signal(15.5, 78, noise=0.3, drift=2.0, seed=3)  # 5.03 periods, noisy, drifting by 2 units
    est = SelfSimilarityPeriodEstimator().estimate(x)
    assert est.n_periods == 5
    assert est.period_frames == pytest.approx(15.5, rel=0.05)


def test_a_multiple_of_the_period_does_not_win():
    # The second harmonic is strong; the period is still the fundamental's, not half of it or twice it.
    est = SelfSimilarityPeriodEstimator().estimate(_signal(24.0, 120))
    assert est.period_frames == pytest.approx(24.0, rel=0.03) and est.n_periods == 5


def test_still_and_non_repeating_videos_are_refused():
    estimator = SelfSimilarityPeriodEstimator()
    with pytest.raises(ValueError, match="still video"):
        estimator.estimate(np.ones((60, 4)))
    with pytest.raises(ValueError, match="periods"):
        estimator.estimate(_signal(40.0, 60))  # 1.5 periods
    ramp = np.linspace(0, 1, 60)[:, None] ** 2
    with pytest.raises(ValueError, match="repetition"):
        estimator.estimate(ramp)
    with pytest.raises(ValueError, match="too short"):
        estimator.estimate(_signal(3.0, 8))


def test_frames_of_a_moving_blob():
    """A bright square circling with a period of 12.5 frames, 4 periods."""
    n, period = 50, 12.5
    frames = np.zeros((n, 32, 32, 3), dtype=np.uint8)
    for i in range(n):
        cx = 16 + 8 * np.cos(2 * np.pi * i / period)
        cy = 16 + 8 * np.sin(2 * np.pi * i / period)
        frames[i, int(cy) - 3 : int(cy) + 3, int(cx) - 3 : int(cx) + 3] = 255
    est = SelfSimilarityPeriodEstimator().estimate_frames(frames)
    assert est.n_periods == 4 and est.period_frames == pytest.approx(period, rel=0.05)
    clip = single_period_clip(n, est, start=5)
    assert clip.stop - clip.start == round(est.period_frames)
    with pytest.raises(ValueError, match="does not fit"):
        single_period_clip(n, est, start=45)


def test_autocorrelation_is_one_at_lag_zero_and_at_exact_periods():
    ac = autocorrelation(_signal(10.0, 100), max_lag=30)
    assert ac[0] == pytest.approx(1.0)
    assert ac[10] == pytest.approx(1.0, abs=1e-9) and ac[20] == pytest.approx(1.0, abs=1e-9)
    assert ac[5] < 0
