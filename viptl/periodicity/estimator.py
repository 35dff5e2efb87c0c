"""Training-free period estimation in RepNet's spirit: self-similarity of per-frame features.

A periodic video returns to similar frames every period. The estimator turns every frame into a
feature vector (downscaled grey pixels, or any (F, D) array such as keypoints), removes slow drift
(a moving average over ``drift_window`` periods' worth of frames at most), and computes the
normalised autocorrelation of the features over time lags - the mean of the temporal
self-similarity matrix's diagonals. The period is the smallest lag whose autocorrelation peak is
within ``peak_tolerance`` of the highest peak (so a multiple of the period never wins over the
period itself), refined to a fraction of a frame by a parabola through the peak and its
neighbours. The count is the number of frames divided by the period, rounded down past
``partial_tolerance`` so a partial last period is not counted.

Shapes: features (F, D) float; frames (F, H, W, 3) uint8.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class PeriodEstimate:
    """What the estimator found.

    Attributes:
        period_frames: the period in frames (sub-frame precision).
        n_periods: whole periods in the video (a partial last period is not counted).
        periods_exact: frames / period_frames (a float, e.g. 3.4).
        confidence: the autocorrelation at the period, in [-1, 1] (1 = exact repetition).
    """

    period_frames: float
    n_periods: int
    periods_exact: float
    confidence: float

    def period_s(self, fps: float) -> float:
        """The period in seconds for a video at ``fps`` frames per second."""
        return self.period_frames / fps


def pixel_features(frames: np.ndarray, size: int = 16, blur: float = 1.0) -> np.ndarray:
    """(F, size*size) grey-level features of (F, H, W, 3) uint8 frames, downscaled by area and blurred (px)."""
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"Frames must be (F, H, W, 3), got {frames.shape}.")
    grey = [cv2.resize(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), (size, size), interpolation=cv2.INTER_AREA) for f in frames]
    # A blur of about a thumbnail pixel lets frames half a frame apart in phase still look alike,
    # so a period of a non-integer number of frames keeps its autocorrelation peak.
    blurred = [cv2.GaussianBlur(g.astype(np.float32), (0, 0), blur) for g in grey] if blur > 0 else grey
    return np.stack(blurred).reshape(len(frames), -1).astype(np.float64) / 255.0


def autocorrelation(features: np.ndarray, max_lag: int) -> np.ndarray:
    """(max_lag + 1,) normalised autocorrelation of (F, D) features at lags 0 ... max_lag (1 at lag 0)."""
    x = features - features.mean(axis=0)
    energy = float((x**2).sum())
    if energy <= 0:
        return np.zeros(max_lag + 1)
    n = len(x)
    out = np.empty(max_lag + 1)
    for lag in range(max_lag + 1):
        a, b = x[: n - lag], x[lag:]
        # Normalised per overlap so that long lags are not penalised for their shorter overlap.
        denom = np.sqrt((a**2).sum() * (b**2).sum())
        out[lag] = (a * b).sum() / denom if denom > 0 else 0.0
    return out


class SelfSimilarityPeriodEstimator:
    """Counts the periods of a video without training.

    Args:
        min_period_frames: the shortest period considered, frames.
        min_periods: fewer periods than this is refused as "no repetition".
        peak_tolerance: the chosen period is the shortest lag whose peak is >= this fraction of
            the highest peak.
        min_confidence: an autocorrelation peak below this means the video does not repeat.
        drift_window: slow drift is removed by subtracting a moving average over this many
            times the longest candidate period (0: no drift removal).
        partial_tolerance: a last period counts if at least ``1 - partial_tolerance`` of it was shown.
        feature_size: side of the grey thumbnails used as features for frames.
        feature_blur: Gaussian blur of the thumbnails, in thumbnail pixels.
    """

    def __init__(
        self,
        min_period_frames: int = 4,
        min_periods: int = 2,
        peak_tolerance: float = 0.85,
        min_confidence: float = 0.3,
        drift_window: float = 1.0,
        partial_tolerance: float = 0.2,
        feature_size: int = 16,
        feature_blur: float = 1.5,
    ) -> None:
        if min_period_frames < 2:
            raise ValueError(f"periodicity.min_period_frames must be >= 2, got {min_period_frames}.")
        if min_periods < 2:
            raise ValueError(f"periodicity.min_periods must be >= 2 (a period needs a repetition), got {min_periods}.")
        self.min_period_frames = int(min_period_frames)
        self.min_periods = int(min_periods)
        self.peak_tolerance = float(peak_tolerance)
        self.min_confidence = float(min_confidence)
        self.drift_window = float(drift_window)
        self.partial_tolerance = float(partial_tolerance)
        self.feature_size = int(feature_size)
        self.feature_blur = float(feature_blur)

    def estimate_frames(self, frames: np.ndarray) -> PeriodEstimate:
        """The periods of a video (F, H, W, 3) uint8."""
        return self.estimate(pixel_features(frames, self.feature_size, self.feature_blur))

    def estimate(self, features: np.ndarray) -> PeriodEstimate:
        """The periods of a feature sequence (F, D) (or (F,) for a scalar signal)."""
        x = np.asarray(features, dtype=np.float64)
        if x.ndim == 1:
            x = x[:, None]
        n = len(x)
        max_lag = n // self.min_periods
        if max_lag < self.min_period_frames + 1:
            raise ValueError(
                f"The demo has {n} frames: too short to show {self.min_periods} periods of at least "
                f"{self.min_period_frames} frames. Use a longer video."
            )
        if float(x.std(axis=0).max()) < 1e-6:
            raise ValueError("The demo does not change from frame to frame (a still video): there is no period to count.")
        x = self._remove_drift(x, max_lag)
        ac = autocorrelation(x, min(max_lag + 1, n - 1))  # one lag beyond, to see a peak at max_lag
        peaks = [
            lag for lag in range(self.min_period_frames, min(max_lag + 1, len(ac) - 1))
            if ac[lag] >= ac[lag - 1] and ac[lag] >= ac[lag + 1] and ac[lag] > 0
        ]
        if not peaks:
            raise ValueError(
                f"No repetition found in the demo ({n} frames): it shows fewer than {self.min_periods} periods, "
                "or its motion does not repeat."
            )
        best = max(ac[p] for p in peaks)
        if best < self.min_confidence:
            raise ValueError(
                f"No clear repetition in the demo (self-similarity at most {best:.2f} < {self.min_confidence}): "
                f"it shows fewer than {self.min_periods} periods, or its motion does not repeat."
            )
        lag = next(p for p in peaks if ac[p] >= self.peak_tolerance * best)
        period = lag + self._parabola_offset(ac[lag - 1], ac[lag], ac[lag + 1])
        exact = n / period
        count = int(np.floor(exact + self.partial_tolerance))
        if count < self.min_periods:
            raise ValueError(
                f"The demo shows {exact:.1f} periods of {period:.1f} frames; at least {self.min_periods} are needed."
            )
        return PeriodEstimate(period_frames=float(period), n_periods=count, periods_exact=float(exact), confidence=float(ac[lag]))

    def _remove_drift(self, x: np.ndarray, max_lag: int) -> np.ndarray:
        if self.drift_window <= 0:
            return x
        window = int(round(self.drift_window * max_lag))
        if window < 2:
            return x
        # Centred moving average with edge padding; its subtraction keeps what repeats faster than it.
        pad = window // 2
        padded = np.pad(x, ((pad, window - 1 - pad), (0, 0)), mode="edge")
        kernel = np.ones(window) / window
        trend = np.stack([np.convolve(padded[:, d], kernel, mode="valid") for d in range(x.shape[1])], axis=1)
        return x - trend

    @staticmethod
    def _parabola_offset(left: float, centre: float, right: float) -> float:
        """Sub-sample offset in [-0.5, 0.5] of the vertex of the parabola through three samples."""
        denom = left - 2 * centre + right
        if denom >= 0:
            return 0.0
        return float(np.clip(0.5 * (left - right) / denom, -0.5, 0.5))


def single_period_clip(n_frames: int, estimate: PeriodEstimate, start: int = 0) -> slice:
    """The frames of one period starting at ``start``: a slice into the video."""
    length = int(round(estimate.period_frames))
    if start < 0 or start + length > n_frames:
        raise ValueError(f"A period of {length} frames from frame {start} does not fit in {n_frames} frames.")
    return slice(start, start + length)
