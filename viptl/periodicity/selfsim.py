"""Training-free period counting: self-similarity of appearance and of motion, local periods, counted cycles.

A periodic video returns to similar frames every period. The estimator:

1. describes every frame twice: **appearance**, blurred grey thumbnails (``feature_size`` px), and
   **motion**, dense optical flow (OpenCV Farneback on a ``flow_size`` px grey copy) from which the
   median flow of the frame is subtracted (a camera that pans or shakes moves every pixel alike),
   average-pooled on a 4 x 4 and an 8 x 8 grid (two spatial scales). Any (F, D) array, such as
   keypoint tracks, can be given instead (:meth:`SelfSimilarityPeriodEstimator.estimate`);
2. per description, smooths over 3 frames (kills frame-to-frame jitter of period 2), removes slow
   drift (a moving average over ``drift_window`` times the longest period considered) and computes
   the normalised autocorrelation over time lags - the mean of the temporal self-similarity
   matrix's diagonals. A description whose change stays under a noise floor (a still camera's
   sensor noise) is left out, so noise is never normalised up into a "repetition";
3. picks the **global period**, harmonics checked: the highest prominent autocorrelation peak, then
   a divisor ``L / m`` replaces it if the peaks at all ``j L / m`` (j < m) reach ``peak_tolerance``
   of it (half or a third of a period never wins unless the video really repeats that fast). This
   is done on the whole clip and on three overlapping halves (a period that drifts is sharp within
   a half), and across descriptions: when appearance repeats every 2 or 3 motion periods (left and
   right arm, a turn that shows the other side), the shorter period is the cycle. Where nothing
   repeats clearly enough, drift is removed over one period instead of ``drift_window`` (a short
   clip whose look drifts within two periods), for periods that already show as a local peak;
4. estimates the **local period** P(t) around every frame in windows of ``local_span`` global
   periods, searching only between P0 / ``period_drift`` and P0 x ``period_drift`` (so the local
   estimate drifts with the demonstrator but cannot jump to a harmonic);
5. finds the **repeating part**: frames that move (a still lead-in or tail is left out) and, in a
   clip of at least ``min_periods`` + 1 periods, whose neighbourhood matches the one a period later
   or earlier at least ``trim_ratio`` x the clip's median match (a reach into the start position
   is left out); less than half a period at either end is kept as a partial cycle;
6. **counts cycles** as the annotators of real data sets do: the integral of 1 / P(t) over the
   repeating part, rounded down past ``partial_tolerance``. The period reported is the median
   P(t) there, and the single-period clip is the period that matches its neighbours best (the
   most representative period, not necessarily the first), chosen among the counted cycles
   (whole numbers of local periods after the first repeating frame), so it begins at the phase
   the demo begins at: a skill built from the clip starts where the demonstrator started, which
   is what the keypoint objective compares it with;
7. weighs the count against its whole multiples and divisors: the same local analysis around 2, 3,
   1/2 and 1/3 of the period; those whose support comes close are returned as ``alternatives``
   (:meth:`SelfSimilarityPeriodEstimator._alternatives`), the count itself unchanged.

Refusals (``ValueError`` with the reason): too short a video, a still video, no repetition (no
prominent peak, or self-similarity under ``min_confidence``), fewer than ``min_periods`` cycles.

Shapes: features (F, D) float; frames (F, H, W, 3) uint8 RGB.
"""

from __future__ import annotations

import cv2
import numpy as np

from viptl.periodicity.base import PeriodAlternative, PeriodEstimate

# Changes under these floors are sensor noise, not motion: on still clips with sensor noise of 1-6
# grey levels the thumbnails change by < 0.1 grey level and the residual flow is < 0.02 px per frame.
GREY_FLOOR = 0.25 / 255  # RMS change of the grey thumbnails, in [0, 1] grey units
FLOW_FLOOR = 0.02  # RMS of camera-compensated flow, px per frame at the flow_size image
GENERIC_FLOOR = 1e-6  # any other features: only a constant signal is still


def _grey(frames: np.ndarray, side: int) -> np.ndarray:
    """(F, h, w) uint8 grey frames whose longer side is ``side`` px (area downscaling)."""
    h, w = frames.shape[1:3]
    scale = side / max(h, w)
    size = (max(8, int(round(w * scale))), max(8, int(round(h * scale))))
    return np.stack(
        [cv2.resize(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), size, interpolation=cv2.INTER_AREA) for f in frames]
    )


def _check_frames(frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3:
        raise ValueError(f"Frames must be (F, H, W, 3), got {frames.shape}.")
    if frames.dtype != np.uint8:
        frames = np.clip(frames, 0, 255).astype(np.uint8)
    return frames


def pixel_features(frames: np.ndarray, size: int = 16, blur: float = 1.0) -> np.ndarray:
    """(F, size*size) grey-level features in [0, 1] of (F, H, W, 3) uint8 frames, downscaled by area and blurred
    (px)."""
    frames = _check_frames(frames)
    grey = [cv2.resize(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), (size, size), interpolation=cv2.INTER_AREA) for f in frames]
    # A blur of about a thumbnail pixel lets frames half a frame apart in phase still look alike,
    # so a period of a non-integer number of frames keeps its autocorrelation peak.
    blurred = [cv2.GaussianBlur(g.astype(np.float32), (0, 0), blur) for g in grey] if blur > 0 else grey
    return np.stack(blurred).reshape(len(frames), -1).astype(np.float64) / 255.0


def _pool(field: np.ndarray, grid: int) -> np.ndarray:
    """(F, grid*grid*C) means of (F, H, W, C) float32 over a grid x grid partition of the image (area averaging)."""
    cells = [cv2.resize(f, (grid, grid), interpolation=cv2.INTER_AREA) for f in field]
    return np.stack(cells).reshape(len(field), -1)


def flow_features(
    frames: np.ndarray, size: int = 48, grids: tuple[int, ...] = (4, 8), compensate: bool = True
) -> np.ndarray:
    """(F, 2 * sum(g*g)) motion features of (F, H, W, 3) frames: dense optical flow into each frame.

    Farneback flow (px per frame) between consecutive grey frames of ``size`` px (longer side);
    with ``compensate`` the frame's median flow (the camera's translation) is subtracted; the
    (u, v) flow is averaged over each cell of a g x g grid for every g in ``grids``. The first
    frame repeats the second's flow.
    """
    frames = _check_frames(frames)
    grey = _grey(frames, size)
    flow = np.stack(
        [cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 2, 7, 2, 5, 1.1, 0) for a, b in zip(grey[:-1], grey[1:])]
    )
    if compensate:
        flow = flow - np.median(flow.reshape(len(flow), -1, 2), axis=1)[:, None, None, :]
    flow = np.concatenate([flow[:1], flow])
    return np.concatenate([_pool(flow, g) for g in grids], axis=1).astype(np.float64)


def autocorrelation(features: np.ndarray, max_lag: int) -> np.ndarray:
    """(max_lag + 1,) normalised autocorrelation of (F, D) features at lags 0 ... max_lag (1 at lag 0).

    ac(L) = sum_t <x_t, x_{t+L}> / sqrt(sum_t |x_t|^2 * sum_t |x_{t+L}|^2) over the overlap
    t = 0 ... F - L - 1, x centred over time; normalised per overlap so that long lags are not
    penalised for their shorter overlap.
    """
    x = np.asarray(features, dtype=np.float64)
    x = (x - x.mean(axis=0)).reshape(len(x), -1)
    n = len(x)
    max_lag = int(min(max_lag, n - 1))
    size = 1 << int(np.ceil(np.log2(2 * n)))
    spectrum = np.fft.rfft(x, size, axis=0)
    products = np.fft.irfft((spectrum * spectrum.conj()).real.sum(axis=1), size)[: max_lag + 1]
    energy = np.concatenate([[0.0], np.cumsum((x**2).sum(axis=1))])
    lags = np.arange(max_lag + 1)
    denom = np.sqrt(energy[n - lags] * (energy[n] - energy[lags]))
    return np.where(denom > 1e-12 * max(energy[n], 1e-300), products / np.maximum(denom, 1e-300), 0.0)


def _smooth3(x: np.ndarray) -> np.ndarray:
    """[1, 2, 1] / 4 over time: removes an alternation of period 2 frames (duplicated or jittering frames)."""
    p = np.pad(x, ((1, 1), (0, 0)), mode="edge")
    return 0.25 * p[:-2] + 0.5 * p[1:-1] + 0.25 * p[2:]


def _moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """(F, D) moving average over ``window`` frames, centred where the window fits in the clip and
    kept inside it near the ends (a periodic signal over whole periods has a flat average)."""
    n = len(x)
    window = min(window, n)
    c = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)])
    lo = np.clip(np.arange(n) - window // 2, 0, n - window)
    return (c[lo + window] - c[lo]) / window


def _peaks(ac: np.ndarray, lo: int, hi: int, prominence: float) -> list[int]:
    """Lags in [lo, hi] that are local maxima, positive, and at least ``prominence`` above every earlier lag's
    minimum."""
    run_min = np.minimum.accumulate(ac)
    hi = min(hi, len(ac) - 2)
    return [
        lag
        for lag in range(max(lo, 1), hi + 1)
        if ac[lag] >= ac[lag - 1] and ac[lag] >= ac[lag + 1] and ac[lag] > 0 and ac[lag] - run_min[lag] >= prominence
    ]


def _near(ac: np.ndarray, lag: float, rel: float = 0.12) -> tuple[int, float]:
    """The lag of the highest autocorrelation within ``rel`` of ``lag``, and its value."""
    lo = max(1, int(np.floor(lag * (1 - rel))))
    hi = min(len(ac) - 1, int(np.ceil(lag * (1 + rel))))
    if hi < lo:
        return -1, -1.0
    i = lo + int(np.argmax(ac[lo : hi + 1]))
    return i, float(ac[i])


def _parabola_offset(left: float, centre: float, right: float) -> float:
    """Sub-sample offset in [-0.5, 0.5] of the vertex of the parabola through three samples."""
    denom = left - 2 * centre + right
    if not np.isfinite(denom) or denom >= 0:
        return 0.0
    return float(np.clip(0.5 * (left - right) / denom, -0.5, 0.5))


class _WindowedCorrelation:
    """Similarity of frame ranges [a, b) and [a + L, b + L) from the Gram matrix of (F, D) features."""

    def __init__(self, x: np.ndarray) -> None:
        self.n = len(x)
        self.gram = x @ x.T
        self.energy = np.concatenate([[0.0], np.cumsum(np.diagonal(self.gram))])
        self._diagonals: dict[int, np.ndarray] = {}

    def __call__(self, lag: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        if lag not in self._diagonals:
            self._diagonals[lag] = np.concatenate([[0.0], np.cumsum(np.diagonal(self.gram, lag))])
        products = self._diagonals[lag][b] - self._diagonals[lag][a]
        denom = np.sqrt((self.energy[b] - self.energy[a]) * (self.energy[b + lag] - self.energy[a + lag]))
        return np.where(denom > 0, products / np.maximum(denom, 1e-300), 0.0)


class SelfSimilarityPeriodEstimator:
    """Counts the periods of a video without training (see the module's docstring for the method).

    Args:
        min_period_frames: the shortest period considered, frames.
        min_periods: fewer periods than this is refused as "no repetition".
        peak_tolerance: a divisor L / m of the best lag L is the period if the autocorrelation
            peaks at every j L / m (j < m) average at least this fraction of the peak at L.
        min_confidence: an autocorrelation at the period below this means the video does not repeat.
        drift_window: slow drift is removed by subtracting a moving average over this many times
            the longest period considered (2: the whole clip for ``min_periods`` = 2; 0: none).
        partial_tolerance: a last period counts if at least ``1 - partial_tolerance`` of it was
            shown (0.5: counted cycles are rounded to the nearest whole number).
        feature_size: side of the grey thumbnails used as appearance features, pixels.
        feature_blur: Gaussian blur of the thumbnails, in thumbnail pixels.
        flow_size: longer side, pixels, of the frames the optical flow is computed on (0: no
            motion features, appearance only).
        compensate_camera: subtract each frame's median flow (camera translation) from its flow.
        period_drift: the local period may drift by up to this factor from the global period.
        local_span: length, in global periods, of the windows that estimate the local period.
        trim_ratio: frames whose match with the period before or after is under this fraction of
            the clip's median match are outside the repeating part (0: count the whole video).
    """

    def __init__(
        self,
        min_period_frames: int = 4,
        min_periods: int = 2,
        peak_tolerance: float = 0.85,
        min_confidence: float = 0.1,
        drift_window: float = 2.0,
        partial_tolerance: float = 0.5,
        feature_size: int = 16,
        feature_blur: float = 1.5,
        flow_size: int = 48,
        compensate_camera: bool = True,
        period_drift: float = 1.6,
        local_span: float = 2.5,
        trim_ratio: float = 0.5,
    ) -> None:
        if min_period_frames < 2:
            raise ValueError(f"periodicity.min_period_frames must be >= 2, got {min_period_frames}.")
        if min_periods < 2:
            raise ValueError(f"periodicity.min_periods must be >= 2 (a period needs a repetition), got {min_periods}.")
        if not 0.0 < peak_tolerance <= 1.0:
            raise ValueError(f"periodicity.peak_tolerance must be in (0, 1], got {peak_tolerance}.")
        if not 0.0 <= partial_tolerance < 1.0:
            raise ValueError(f"periodicity.partial_tolerance must be in [0, 1), got {partial_tolerance}.")
        if flow_size and flow_size < 16:
            raise ValueError(f"periodicity.flow_size must be 0 (no flow) or >= 16 pixels, got {flow_size}.")
        if period_drift < 1.0:
            raise ValueError(f"periodicity.period_drift must be >= 1, got {period_drift}.")
        if local_span < 2.0:
            raise ValueError(f"periodicity.local_span must be >= 2 periods, got {local_span}.")
        if not 0.0 <= trim_ratio < 1.0:
            raise ValueError(f"periodicity.trim_ratio must be in [0, 1), got {trim_ratio}.")
        self.min_period_frames = int(min_period_frames)
        self.min_periods = int(min_periods)
        self.peak_tolerance = float(peak_tolerance)
        self.min_confidence = float(min_confidence)
        self.drift_window = float(drift_window)
        self.partial_tolerance = float(partial_tolerance)
        self.feature_size = int(feature_size)
        self.feature_blur = float(feature_blur)
        self.flow_size = int(flow_size)
        self.compensate_camera = bool(compensate_camera)
        self.period_drift = float(period_drift)
        self.local_span = float(local_span)
        self.trim_ratio = float(trim_ratio)

    # ------------------------------------------------------------------------------ entry points
    def estimate_frames(self, frames: np.ndarray) -> PeriodEstimate:
        """The periods of a video (F, H, W, 3) uint8: appearance and motion features."""
        frames = _check_frames(frames)
        self._check_length(len(frames))
        sources = {"appearance": (pixel_features(frames, self.feature_size, self.feature_blur), GREY_FLOOR)}
        if self.flow_size and len(frames) > 2:
            sources["motion"] = (flow_features(frames, self.flow_size, compensate=self.compensate_camera), FLOW_FLOOR)
        return self._estimate(sources)

    def estimate(self, features: np.ndarray) -> PeriodEstimate:
        """The periods of a feature sequence (F, D) (or (F,) for a scalar signal), e.g. keypoint tracks."""
        x = np.asarray(features, dtype=np.float64)
        if x.ndim == 1:
            x = x[:, None]
        x = x.reshape(len(x), -1)
        self._check_length(len(x))
        return self._estimate({"features": (x, GENERIC_FLOOR)})

    # ------------------------------------------------------------------------------ the method
    def _check_length(self, n: int) -> None:
        if n // self.min_periods < self.min_period_frames + 1:
            raise ValueError(
                f"The demo has {n} frames: too short to show {self.min_periods} periods of at least "
                f"{self.min_period_frames} frames. Use a longer video."
            )

    def _prepare(self, x: np.ndarray, max_lag: int, drift_window: float | None = None) -> np.ndarray:
        """Smoothed over 3 frames, drift removed (moving average over drift_window x max_lag frames), centred:
        (F, D)."""
        if self.min_period_frames >= 4:  # [1, 2, 1] / 4 keeps half of a 4-frame period, a quarter of a 3-frame one
            x = _smooth3(x)
        window = int(round((self.drift_window if drift_window is None else drift_window) * max_lag))
        x = x - (_moving_average(x, window) if window >= 2 else x.mean(axis=0))
        return x - x.mean(axis=0)

    def _moving(self, x: np.ndarray, floor: float, max_lag: int) -> bool:
        return float(np.sqrt((self._prepare(x, max_lag) ** 2).mean())) >= floor

    def _select(self, ac: np.ndarray, max_lag: int) -> tuple[int, float] | None:
        """The period (lag) and its autocorrelation, harmonics checked: divisors of the best peak win if they repeat
        as well."""
        peaks = _peaks(ac, self.min_period_frames, max_lag, prominence=0.1)
        if not peaks:
            return None
        best = max(peaks, key=lambda lag: ac[lag])
        top, chosen = float(ac[best]), best
        for m in range(2, best // self.min_period_frames + 1):
            i, _ = _near(ac, best / m)
            if i < self.min_period_frames or not (ac[i] >= ac[i - 1] and ac[i] >= ac[i + 1]):
                continue
            values = [_near(ac, j * best / m)[1] for j in range(1, m)]
            if np.mean(values) >= self.peak_tolerance * top and min(values) >= 0.5 * top:
                chosen = i
        return chosen, float(ac[chosen])

    def _window_period(
        self, sources: dict, lo: int, hi: int, max_lag: int, drift_window: float | None = None
    ) -> tuple[int, float] | None:
        """The period in frames [lo, hi), reconciled across sources: a period that another source sees 2 or 3 times
        in one wins.

        With ``drift_window`` other than the configured one, a source's period counts only where its
        autocorrelation with the configured drift removal already has a local maximum.
        """
        found = []
        for x, floor in sources.values():
            part = x[lo:hi]
            if not self._moving(part, floor, max_lag):
                continue
            # One lag beyond max_lag: with exactly min_periods periods the peak may sit a frame past it.
            ac = autocorrelation(self._prepare(part, max_lag, drift_window), max_lag + 2)
            sel = self._select(ac, max_lag + 1)
            if sel is not None and drift_window is not None:
                plain = autocorrelation(self._prepare(part, max_lag), max_lag + 2)
                near = range(max(1, int(sel[0] * 0.88)), min(len(plain) - 1, int(np.ceil(sel[0] * 1.12)) + 1))
                if not any(plain[i] >= plain[i - 1] and plain[i] >= plain[i + 1] for i in near):
                    sel = None
            if sel is not None:
                found.append((*sel, ac))
        if not found:
            return None
        found.sort(key=lambda f: -f[1])
        lag, value, _ = found[0]
        for other, other_value, other_ac in found[1:]:
            ratio = lag / other
            m = round(ratio)
            if (
                m in (2, 3)
                and abs(ratio - m) < 0.12 * m
                and other_value >= 0.6 * value
                and _near(other_ac, lag)[1] >= 0.5 * other_value
            ):
                lag, value = other, other_value
        return lag, value

    def _estimate(self, sources: dict[str, tuple[np.ndarray, float]]) -> PeriodEstimate:
        n = len(next(iter(sources.values()))[0])
        max_lag = n // self.min_periods
        sources = {k: v for k, v in sources.items() if self._moving(v[0], v[1], max_lag)}
        if not sources:
            raise ValueError(
                "The demo does not change from frame to frame (a still video): there is no period to count."
            )

        # Global period: the whole clip, and three overlapping halves (sharper when the period drifts).
        candidates = [self._window_period(sources, 0, n, max_lag)]
        half = n // 2
        if half // 3 >= self.min_period_frames + 2:
            candidates += [self._window_period(sources, lo, lo + half, half // 3) for lo in (0, n // 4, n - half)]
        candidates = [c for c in candidates if c is not None]
        if not any(c[1] >= self.min_confidence for c in candidates):
            # The scene's look may drift within two periods (a short clip): remove drift over one
            # period, for periods that already show as a local peak.
            again = self._window_period(sources, 0, n, max_lag, drift_window=min(self.drift_window, 1.0))
            candidates += [again] if again is not None else []
        if not candidates:
            raise ValueError(
                f"No repetition found in the demo ({n} frames): its self-similarity has no clear peak; it shows "
                f"fewer than {self.min_periods} periods, or its motion does not repeat."
            )
        period0, confidence = max(candidates, key=lambda c: c[1])
        if confidence < self.min_confidence:
            raise ValueError(
                f"No clear repetition in the demo (self-similarity at most {confidence:.2f} < {self.min_confidence}): "
                f"it shows fewer than {self.min_periods} periods, or its motion does not repeat."
            )

        # One feature set for the local analysis: every moving source, weighted by how well it repeats at period0.
        parts = []
        for x, _ in sources.values():
            xp = self._prepare(x, max_lag)
            xp = xp / np.sqrt((xp**2).sum() / n + 1e-300)
            weight = max(_near(autocorrelation(xp, min(n - 1, int(period0 * 1.2) + 1)), period0, 0.1)[1], 0.0)
            parts.append(xp * np.sqrt(weight))
        x = np.concatenate(parts, axis=1)
        if not np.any(x):
            x = np.concatenate([self._prepare(s[0], max_lag) for s in sources.values()], axis=1)
        corr = _WindowedCorrelation(x)
        local, strength = self._local_periods(corr, period0)
        moving = self._moving_frames(sources, n, period0)
        first, stop = self._repeating_part(corr, local, moving)
        exact = float(np.sum(1.0 / local[first:stop]))
        count = int(np.floor(exact + self.partial_tolerance))
        period = float(np.median(local[first:stop]))
        if count < self.min_periods:
            raise ValueError(
                f"The demo shows {exact:.1f} periods of {period:.1f} frames; at least {self.min_periods} are needed."
            )
        start = self._representative_start(corr, period, first, stop, _cycle_starts(local, first, stop))
        support = strength[first:stop]
        return PeriodEstimate(
            period_frames=period,
            n_periods=count,
            periods_exact=exact,
            confidence=float(confidence),
            start_frame=start,
            first_frame=int(first),
            stop_frame=int(stop),
            support=float(np.median(support)),
            alternatives=self._alternatives(corr, period, exact, support, first, stop),
        )

    def _alternatives(
        self, corr: _WindowedCorrelation, period: float, exact: float, support: np.ndarray, first: int, stop: int
    ) -> tuple[PeriodAlternative, ...]:
        """Periods 2, 3 times and 1/2, 1/3 of ``period`` whose local evidence comes close to the period's.

        Each candidate's local periods are searched around it, as the period's were, over the same
        repeating frames [first, stop); the spread of the period's own support over those frames is
        the scale of "close". Any video of period P also repeats every 2 P, so a multiple is an
        alternative only where its median support exceeds the period's upper quartile (alternate
        cycles differ, and every second one matches better than a typical frame matches the next
        cycle); a divisor where its median reaches the period's lower quartile (half cycles match
        about as well as whole ones). Both must count at least 1.5 times as many, or as few, cycles
        (a whole factor, not a drift of the local period) and match positively; candidates whose
        local periods land on the same period (within 12 %) are one alternative, the nearer factor's.
        """
        n = corr.n
        lower, upper = (float(v) for v in np.percentile(support, [25, 75]))
        found: list[PeriodAlternative] = []
        for factor in (1 / 2, 2, 1 / 3, 3):  # nearer factors first: theirs is the alternative a later one duplicates
            candidate = period * factor
            if candidate < self.min_period_frames or candidate * self.min_periods > n:
                continue
            local, strength = self._local_periods(corr, candidate)
            value = float(np.median(strength[first:stop]))
            cycles = float(np.sum(1.0 / local[first:stop]))
            whole = int(np.floor(cycles + self.partial_tolerance))
            close = value > upper if factor > 1 else value >= lower
            if close and value > 0 and max(cycles / exact, exact / cycles) >= 1.5 and whole >= self.min_periods:
                alternative = PeriodAlternative(
                    period_frames=float(np.median(local[first:stop])),
                    n_periods=whole,
                    periods_exact=cycles,
                    support=value,
                )
                if all(abs(a.period_frames / alternative.period_frames - 1) >= 0.12 for a in found):
                    found.append(alternative)
        return tuple(sorted(found, key=lambda a: a.period_frames))

    def _local_periods(self, corr: _WindowedCorrelation, period0: float) -> tuple[np.ndarray, np.ndarray]:
        """(F,) local period per frame, in [period0 / period_drift, period0 * period_drift], and (F,) how well the
        window around each frame matches itself a local period later (the windowed correlation at its peak; -1
        where no lag in the range peaks)."""
        n = corr.n
        lo = max(self.min_period_frames, int(np.floor(period0 / self.period_drift)))
        hi = min(n - 2, max(lo, int(np.ceil(period0 * self.period_drift))))
        lags = np.arange(max(1, lo - 1), min(n - 2, hi + 1) + 1)
        half = max(2, int(round(self.local_span * period0 / 2)))
        step = max(1, int(round(period0 / 4)))
        centres = np.arange(0, n, step)
        start = np.clip(centres - half, 0, max(0, n - 2 * half))
        stop = np.minimum(start + 2 * half, n)
        table = np.full((len(lags), len(centres)), -np.inf)
        for i, lag in enumerate(lags):
            b = stop - lag
            ok = b - start >= max(4, lag // 2)
            if ok.any():
                table[i, ok] = corr(int(lag), start[ok], b[ok])
        inner = table[1:-1]
        is_peak = (inner >= table[:-2]) & (inner >= table[2:]) & np.isfinite(inner)
        is_peak &= (lags[1:-1] >= lo)[:, None] & (lags[1:-1] <= hi)[:, None]
        scored = np.where(is_peak, inner, -np.inf)
        periods = np.full(len(centres), np.nan)
        strength = np.full(len(centres), -1.0)
        for j in range(len(centres)):
            if not np.isfinite(scored[:, j]).any():
                continue
            i = int(np.argmax(scored[:, j]))
            periods[j] = lags[1 + i] + _parabola_offset(table[i, j], table[i + 1, j], table[i + 2, j])
            strength[j] = scored[i, j]
        ok = np.isfinite(periods)
        frames = np.arange(n)
        if not ok.any():
            return np.full(n, float(period0)), np.full(n, -1.0)
        return np.interp(frames, centres[ok], periods[ok]), np.interp(frames, centres, strength)

    def _moving_frames(self, sources: dict, n: int, period0: float) -> np.ndarray:
        """(F,) bool: frames that visibly change, by any source, over period0 / 8 frames either side."""
        k = max(1, int(round(period0 / 8)))
        frames = np.arange(n)
        later, earlier = np.minimum(frames + k, n - 1), np.maximum(frames - k, 0)
        moving = np.zeros(n, dtype=bool)
        for name, (x, floor) in sources.items():
            if name == "motion":  # flow is a change per frame already
                rms = np.sqrt((x**2).mean(axis=1))
                rms = np.convolve(np.pad(rms, (k, k), mode="edge"), np.ones(2 * k + 1) / (2 * k + 1), mode="valid")
            else:
                rms = np.sqrt(((x[later] - x[earlier]) ** 2).mean(axis=1))
            moving |= rms >= floor
        return moving

    def _repeating_part(self, corr: _WindowedCorrelation, local: np.ndarray, moving: np.ndarray) -> tuple[int, int]:
        """[first, stop): frames that match the neighbourhood a local period before or after, and move."""
        n = corr.n
        lags = np.clip(np.round(local).astype(int), 1, n - 1)
        match = np.full(n, -1.0)
        frames = np.arange(n)
        for lag in np.unique(lags):
            idx = frames[lags == lag]
            h = max(2, int(lag) // 2)
            for shift in (0, int(lag)):  # the window around t against the one a period later, then earlier
                a = np.clip(idx - h - shift, 0, None)
                b = np.minimum(idx + h - shift, n - lag)
                ok = (b - a >= 2) & (idx - shift >= 0)
                if ok.any():
                    match[idx[ok]] = np.maximum(match[idx[ok]], corr(int(lag), a[ok], b[ok]))
        width = max(1, int(round(np.median(local))))
        smooth = np.convolve(
            np.pad(match, (width // 2, width - 1 - width // 2), mode="edge"), np.ones(width) / width, mode="valid"
        )
        keep = moving.copy()
        # Telling a lead-in from a partial cycle takes a period more than the minimum.
        if self.trim_ratio > 0 and moving.any() and n >= (self.min_periods + 1) * np.median(local):
            keep &= smooth >= self.trim_ratio * np.median(smooth[moving])
        inside = np.flatnonzero(keep)
        if len(inside) == 0:
            return 0, n
        first, stop = int(inside[0]), int(inside[-1]) + 1
        # Less than half a period left out at an end is a partial cycle, not a lead-in or a tail.
        if first < 0.5 * local[first]:
            first = 0
        if n - stop < 0.5 * local[stop - 1]:
            stop = n
        return first, stop

    @staticmethod
    def _representative_start(
        corr: _WindowedCorrelation, period: float, first: int, stop: int, allowed: np.ndarray
    ) -> int:
        """First frame of the period in [first, stop) most similar to the periods before and after it.

        ``allowed``: the frames it may start at (the counted cycles' first frames, :func:`_cycle_starts`).
        """
        lag = int(round(period))
        starts = np.arange(first, stop - lag + 1)
        starts = starts[np.isin(starts, allowed)]
        if len(starts) == 0 or lag < 1:
            return int(first)
        if len(starts) == 1:
            return int(starts[0])
        n = corr.n
        score = np.zeros(len(starts))
        count = np.zeros(len(starts))
        ahead = starts + 2 * lag <= n  # this period against the next one
        if ahead.any():
            score[ahead] += corr(lag, starts[ahead], starts[ahead] + lag)
            count[ahead] += 1
        behind = starts - lag >= 0  # against the previous one
        if behind.any():
            score[behind] += corr(lag, starts[behind] - lag, starts[behind])
            count[behind] += 1
        score = np.where(count > 0, score / np.maximum(count, 1), -np.inf)
        return int(starts[int(np.argmax(score))])


def _cycle_starts(local: np.ndarray, first: int, stop: int) -> np.ndarray:
    """Frames at which the counted cycles begin: nearest to 0, 1, 2, ... local periods after ``first``.

    ``local``: (F,) local period per frame; the phase after frame ``first + j`` is the sum of 1 / P(t)
    over the j frames before it, as the cycles are counted.
    """
    phase = np.concatenate([[0.0], np.cumsum(1.0 / local[first:stop])])
    whole = np.arange(int(np.floor(phase[-1])) + 1)
    return first + np.abs(phase[None, :] - whole[:, None]).argmin(axis=1)
