"""SelfSimilarityPeriodEstimator (viptl.periodicity.selfsim) on signals and videos whose periods are known by
construction."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from viptl.periodicity.base import PeriodEstimate, single_period_clip
from viptl.periodicity.selfsim import SelfSimilarityPeriodEstimator, autocorrelation, flow_features

QUVA = Path(__file__).resolve().parents[2] / ".." / "shared" / "data" / "quva-dev"


def _signal(period: float, n_frames: int, noise: float = 0.0, drift: float = 0.0, seed: int = 0) -> np.ndarray:
    """(F, 3) features: a fundamental and a second harmonic with phase-shifted channels."""
    rng = np.random.default_rng(seed)
    t = np.arange(n_frames)
    phase = 2 * np.pi * t / period
    x = np.stack([np.sin(phase), np.cos(phase) + 0.4 * np.sin(2 * phase), 0.5 * np.sin(phase + 1.0)], axis=1)
    x += drift * t[:, None] / n_frames
    return x + noise * rng.standard_normal(x.shape)


def _blob_video(
    xs, ys, size: int = 64, sigma: float = 4.0, background=None, noise: float = 2.0, seed: int = 0
) -> np.ndarray:
    """(F, size, size, 3) uint8 frames of a bright Gaussian blob at (xs[i], ys[i]) px, sensor noise in grey levels."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size]
    base = np.full((size, size), 30.0) if background is None else background
    frames = [base + 200 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * sigma**2)) for x, y in zip(xs, ys)]
    frames = np.stack(frames)[..., None].repeat(3, axis=-1) + noise * rng.standard_normal((len(frames), size, size, 3))
    return np.clip(frames, 0, 255).astype(np.uint8)


def _circling(phase: np.ndarray, size: int = 64, radius: float = 16.0, **kwargs) -> np.ndarray:
    return _blob_video(size / 2 + radius * np.cos(phase), size / 2 + radius * np.sin(phase), size=size, **kwargs)


def _texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """(h, w) float grey texture in [0, 255]: blurred random blocks (something for a camera to pan over)."""
    rng = np.random.default_rng(seed)
    blocks = np.kron(rng.uniform(0, 160, (h // 6 + 1, w // 6 + 1)), np.ones((6, 6)))[:h, :w]
    return cv2.GaussianBlur(blocks.astype(np.float32), (0, 0), 2.0).astype(np.float64)


# -------------------------------------------------------------------------------- feature signals
@pytest.mark.parametrize("period,n_periods", [(20.0, 4), (13.3, 5), (17.6, 3.4), (10.0, 6), (25.0, 2.05)])
def test_period_and_count_of_clean_signals(period, n_periods):
    est = SelfSimilarityPeriodEstimator().estimate(_signal(period, int(round(period * n_periods))))
    assert est.period_frames == pytest.approx(period, rel=0.03)
    assert est.n_periods == int(np.floor(n_periods + 0.5))  # counted cycles are rounded (partial_tolerance 0.5)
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


@pytest.mark.parametrize("a", [0.4, 0.6])
def test_double_count_trap_two_similar_half_cycles(a):
    """x = sin(2 phi) + a sin(phi): the two halves of a cycle look alike (autocorrelation at half the
    period (1 - a^2) / (1 + a^2) = 0.72 and 0.47 against 1 at the period): counting half-cycles would double the
    count."""
    period, n = 20.0, 160
    phi = 2 * np.pi * np.arange(n) / period
    est = SelfSimilarityPeriodEstimator().estimate(np.sin(2 * phi) + a * np.sin(phi))
    assert est.n_periods == 8 and est.period_frames == pytest.approx(period, rel=0.03)


def test_half_count_trap_cycles_that_differ_slightly_from_the_next():
    """x = sin(phi) + 0.25 sin(phi / 2): the clip repeats exactly only every two cycles, but each cycle
    matches the next at (1 - 0.25^2) / (1 + 0.25^2) = 0.88 of a perfect match: every cycle counts."""
    period, n = 16.0, 160
    phi = 2 * np.pi * np.arange(n) / period
    est = SelfSimilarityPeriodEstimator().estimate(np.sin(phi) + 0.25 * np.sin(phi / 2))
    assert est.n_periods == 10 and est.period_frames == pytest.approx(period, rel=0.03)


def test_a_count_whose_double_period_matches_better_reports_the_halved_count_as_an_alternative():
    """The half-count trap: every cycle matches the next at 0.88, every second one at 1. The ten cycles are
    counted, and the five double cycles are named, with their better support, as the count in doubt."""
    period, n = 16.0, 160
    phi = 2 * np.pi * np.arange(n) / period
    est = SelfSimilarityPeriodEstimator().estimate(np.sin(phi) + 0.25 * np.sin(phi / 2))
    assert est.n_periods == 10 and est.support == pytest.approx(0.88, abs=0.03)
    (alternative,) = est.alternatives
    assert alternative.n_periods == 5 and alternative.period_frames == pytest.approx(2 * period, rel=0.03)
    assert alternative.support > 0.99


@pytest.mark.parametrize("halves", [0.0, 0.6])
def test_a_clear_count_has_no_alternatives(halves):
    """A clean cycle, or one whose two halves differ (sin phi + halves sin 2 phi): every multiple matches no better
    than the period, and half a period matches worse."""
    phi = 2 * np.pi * np.arange(160) / 20.0
    est = SelfSimilarityPeriodEstimator().estimate(np.sin(phi) + halves * np.sin(2 * phi))
    assert est.n_periods == 8 and est.support > 0.95 and est.alternatives == ()


def test_a_drifting_period_is_counted_cycle_by_cycle():
    """The period slows from 12 to 24 frames over the clip: a single global period cannot count it."""
    n = 240
    inst = np.linspace(12.0, 24.0, n)  # instantaneous period, frames
    phase = 2 * np.pi * np.cumsum(1.0 / inst)
    x = np.stack([np.sin(phase), np.cos(phase)], axis=1)
    true_count = phase[-1] / (2 * np.pi)  # 13.9 cycles
    est = SelfSimilarityPeriodEstimator().estimate(x)
    # Within a cycle (the local periods at the clip's ends lean towards the inner ones).
    assert est.periods_exact == pytest.approx(true_count, abs=1.0)
    assert abs(est.n_periods - round(true_count)) <= 1
    assert 12.0 < est.period_frames < 24.0


# -------------------------------------------------------------------------------- videos
def test_frames_of_a_moving_blob():
    """A bright blob circling with a period of 12.5 frames, 4 periods."""
    n, period = 50, 12.5
    frames = _circling(2 * np.pi * np.arange(n) / period, size=32, radius=8.0, sigma=3.0)
    est = SelfSimilarityPeriodEstimator().estimate_frames(frames)
    assert est.n_periods == 4 and est.period_frames == pytest.approx(period, rel=0.05)
    clip = single_period_clip(n, est, start=5)
    assert clip.stop - clip.start == round(est.period_frames)
    with pytest.raises(ValueError, match="does not fit"):
        single_period_clip(n, est, start=45)


@pytest.mark.parametrize("slowest_first", [False, True])
def test_a_demonstrator_who_slows_down_or_speeds_up_is_counted_cycle_by_cycle(slowest_first):
    """The period drifts from 14 to 22 frames over the clip, or from 22 to 14: 10 cycles either way."""
    n = 180
    inst = np.linspace(14.0, 22.0, n)
    phase = 2 * np.pi * np.cumsum(1.0 / (inst[::-1] if slowest_first else inst))
    est = SelfSimilarityPeriodEstimator().estimate_frames(_circling(phase))
    assert est.n_periods == round(phase[-1] / (2 * np.pi)) == 10


def _scene_with_blob(n: int, period: float, size: int = 64, seed: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(F, H, W) float frames of a blob circling (``period`` frames) in a textured scene larger than the view,
    and the scene's size; a camera cuts the view out of it (:func:`_view`)."""
    scene = _texture(size + 40, size + 40, seed=seed)
    yy, xx = np.mgrid[0 : scene.shape[0], 0 : scene.shape[1]]
    worlds = []
    for i in range(n):
        cx, cy = 52 + 14 * np.cos(2 * np.pi * i / period), 52 + 14 * np.sin(2 * np.pi * i / period)
        worlds.append(scene + 150 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 32.0))
    return np.stack(worlds).astype(np.float32), np.array(scene.shape)


def _view(worlds: np.ndarray, dx: np.ndarray, dy: np.ndarray, size: int = 64) -> np.ndarray:
    """(F, size, size, 3) uint8: each world frame seen from a camera offset (dx, dy) px from (20, 20)."""
    frames = [
        cv2.warpAffine(w, np.float32([[1, 0, -(20 + x)], [0, 1, -(20 + y)]]), (size, size), flags=cv2.INTER_LINEAR)
        for w, x, y in zip(worlds, dx, dy)
    ]
    return np.clip(np.stack(frames), 0, 255).astype(np.uint8)[..., None].repeat(3, axis=-1)


def test_a_shaking_camera_does_not_change_the_count():
    """A hand-held camera shakes by up to 2 px every frame (uniform, independent): 9 cycles of 16 frames."""
    n, period = 144, 16.0
    worlds, _ = _scene_with_blob(n, period)
    rng = np.random.default_rng(3)
    est = SelfSimilarityPeriodEstimator().estimate_frames(_view(worlds, *rng.uniform(-2, 2, (2, n))))
    assert est.n_periods == 9 and est.period_frames == pytest.approx(period, rel=0.05)


@pytest.mark.parametrize("occluder", ["a third of the circle, always", "all of it, for one cycle"])
def test_partial_occlusion_by_the_body_does_not_change_the_count(occluder):
    """A dark arm-like bar in front of the scene: over the left third of the blob's circle for the whole clip, or
    across all of it for one cycle in the middle (a body passing in front of the camera)."""
    n, period = 144, 16.0
    worlds, _ = _scene_with_blob(n, period)
    frames = _view(worlds, np.zeros(n), np.zeros(n)).copy()
    if occluder.startswith("a third"):
        frames[:, :, :22] = 40
    else:
        frames[64 : 64 + int(period), 8:56, 8:56] = 40
    est = SelfSimilarityPeriodEstimator().estimate_frames(frames)
    assert est.n_periods == 9


def test_idle_frames_before_and_after_the_motion_are_not_counted():
    """The demonstrator holds still for 40 frames (2.5 periods) before the 9 cycles and 40 after."""
    n, period, idle = 144, 16.0, 40
    worlds, _ = _scene_with_blob(n, period)
    moving = _view(worlds, np.zeros(n), np.zeros(n))
    frames = np.concatenate([np.repeat(moving[:1], idle, axis=0), moving, np.repeat(moving[-1:], idle, axis=0)])
    est = SelfSimilarityPeriodEstimator().estimate_frames(frames)
    assert est.n_periods == 9
    assert abs(est.first_frame - idle) <= period / 2 and abs(est.stop_frame - (idle + n)) <= period / 2


def test_camera_pan_over_a_periodic_scene():
    """A blob circles (period 17.3 frames) in a textured scene; a hand-held camera pans at 0.2 px per
    frame and sways by 8 px (periods 61 and 37 frames, unrelated to the blob's). Without subtracting
    the median flow the sway wins (2 "periods" of ~69 frames)."""
    n, period, size = 150, 17.3, 64
    scene = _texture(size + 40, size + 80, seed=1)
    yy, xx = np.mgrid[0 : scene.shape[0], 0 : scene.shape[1]]
    frames = []
    for i in range(n):
        cx, cy = 60 + 14 * np.cos(2 * np.pi * i / period), 52 + 14 * np.sin(2 * np.pi * i / period)
        world = (scene + 150 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 32.0)).astype(np.float32)
        dx, dy = 20 + 8 * np.sin(2 * np.pi * i / 61) + 0.2 * i, 20 + 4 * np.sin(2 * np.pi * i / 37)
        frames.append(
            cv2.warpAffine(world, np.float32([[1, 0, -dx], [0, 1, -dy]]), (size, size), flags=cv2.INTER_LINEAR)
        )
    frames = np.clip(np.stack(frames), 0, 255).astype(np.uint8)[..., None].repeat(3, axis=-1)
    est = SelfSimilarityPeriodEstimator().estimate_frames(frames)
    assert est.n_periods == round(n / period)  # 8.7 -> 9
    assert est.period_frames == pytest.approx(period, rel=0.05)
    assert SelfSimilarityPeriodEstimator(compensate_camera=False).estimate_frames(frames).n_periods != est.n_periods


def test_camera_motion_is_compensated_in_the_flow():
    """A scene that only translates with the camera has no motion left once the median flow is subtracted."""
    scene = _texture(48, 120, seed=2)
    frames = np.stack([scene[:, i : i + 48] for i in range(0, 60, 1)]).astype(np.uint8)[..., None].repeat(3, axis=-1)
    raw = flow_features(frames, compensate=False)
    compensated = flow_features(frames, compensate=True)
    assert np.abs(raw[2:, 0::2]).mean() > 0.5  # about 1 px per frame of horizontal flow at 48 px
    assert np.abs(compensated[2:]).mean() < 0.1 * np.abs(raw[2:]).mean()


def test_lead_in_and_tail_are_not_counted_and_the_representative_period_is_inside():
    """A 40-frame reach from a corner, 5 circles of 16 frames (the first one noisy), then 30 frames of rest."""
    lead, cycles, period, tail = 40, 5, 16, 30
    s = np.linspace(0, 1, lead, endpoint=False)
    circle = 2 * np.pi * np.arange(cycles * period) / period
    xs = np.concatenate([8 + 40 * s, 32 + 16 * np.cos(circle), np.full(tail, 48.0)])
    ys = np.concatenate([8 + 24 * s, 32 + 16 * np.sin(circle), np.full(tail, 32.0)])
    frames = _blob_video(xs, ys, seed=4).astype(np.int16)
    rng = np.random.default_rng(5)
    frames[lead : lead + period] += rng.integers(-60, 60, frames[lead : lead + period].shape).astype(np.int16)
    frames = np.clip(frames, 0, 255).astype(np.uint8)
    est = SelfSimilarityPeriodEstimator().estimate_frames(frames)
    assert est.n_periods == cycles  # the whole clip is 8.3 periods long
    assert abs(est.first_frame - lead) <= period / 2 and abs(est.stop_frame - (lead + cycles * period)) <= period / 2
    # The noisy first circle is not the representative period.
    assert lead + period / 2 <= est.start_frame <= lead + (cycles - 1) * period
    assert single_period_clip(len(frames), est).start == est.start_frame
    assert SelfSimilarityPeriodEstimator(trim_ratio=0).estimate_frames(frames).n_periods > cycles


@pytest.mark.parametrize("period,start_phase", [(19.2, 0.35), (16.7, 0.1)])
def test_the_single_period_clip_starts_at_the_demos_phase(period, start_phase):
    """A circle whose radius grows over the first cycle (stirring's onset), begun ``start_phase`` of a
    period into the cycle: the clip is a later, steady cycle, and its first frame is at the demo's
    first frame's phase (a skill built from it starts where the demonstrator started)."""
    n = int(4.2 * period)
    t = np.arange(n)
    cycles = start_phase + t / period  # the true phase, in cycles
    radius = 16.0 * np.minimum(1.0, 0.3 + 0.7 * t / period)
    xs, ys = 32 + radius * np.cos(2 * np.pi * cycles), 32 + radius * np.sin(2 * np.pi * cycles)
    frames = _blob_video(xs, ys, seed=6)
    est = SelfSimilarityPeriodEstimator().estimate_frames(frames)
    assert est.n_periods == 4 and est.first_frame == 0
    offset = est.start_frame / period  # whole cycles after frame 0, to within a frame
    assert round(offset) >= 1 and abs(offset - round(offset)) * period <= 1.0
    assert single_period_clip(n, est).start == est.start_frame


def test_the_clip_keeps_the_demos_phase_when_the_period_drifts():
    """The period slows from 16 to 22 frames: whole cycles are counted by local periods, not by one global period."""
    n = 150
    inst = np.linspace(16.0, 22.0, n)
    phase = 0.2 + np.concatenate([[0.0], np.cumsum(1.0 / inst)[:-1]])  # cycles at each frame
    est = SelfSimilarityPeriodEstimator().estimate_frames(_circling(2 * np.pi * phase))
    error = (phase[est.start_frame] - phase[0]) % 1.0
    assert min(error, 1.0 - error) <= 0.08  # within 1.5 frames of a whole cycle


def test_still_videos_are_refused():
    estimator = SelfSimilarityPeriodEstimator()
    with pytest.raises(ValueError, match="still video"):
        estimator.estimate(np.ones((60, 4)))
    # A camera that sees nothing move: sensor noise of 3 grey levels on a textured scene.
    rng = np.random.default_rng(0)
    frames = _texture(64, 64)[None] + 3.0 * rng.standard_normal((90, 64, 64))
    frames = np.clip(frames, 0, 255).astype(np.uint8)[..., None].repeat(3, axis=-1)
    with pytest.raises(ValueError, match="does not change from frame to frame \\(a still video\\)"):
        estimator.estimate_frames(frames)


def test_one_off_motions_are_refused():
    estimator = SelfSimilarityPeriodEstimator()
    t = np.arange(120)
    across = _blob_video(8 + 48 * t / 119, 32 + 0 * t)  # crosses the image once
    with pytest.raises(ValueError, match="No repetition found.*does not repeat"):
        estimator.estimate_frames(across)
    there_and_back = _blob_video(12 + 40 * np.sin(np.pi * t / 119), 32 + 0 * t)  # one reach out and back
    with pytest.raises(ValueError, match="No repetition found.*does not repeat"):
        estimator.estimate_frames(there_and_back)
    # One circle of 24 frames and a bit (1.15), then the hand rests: not a repetition.
    phase = np.minimum(2 * np.pi * t / 24.0, 2 * np.pi * 1.15)
    with pytest.raises(ValueError, match=r"shows 1\.\d periods of 2\d\.\d frames; at least 2 are needed"):
        estimator.estimate_frames(_circling(phase))


def test_too_short_and_too_few_periods_are_refused():
    estimator = SelfSimilarityPeriodEstimator()
    with pytest.raises(ValueError, match="periods"):
        estimator.estimate(_signal(40.0, 60))  # 1.5 periods
    ramp = np.linspace(0, 1, 60)[:, None] ** 2
    with pytest.raises(ValueError, match="repetition"):
        estimator.estimate(ramp)
    with pytest.raises(ValueError, match="too short"):
        estimator.estimate(_signal(3.0, 8))


def test_autocorrelation_is_one_at_lag_zero_and_at_exact_periods():
    ac = autocorrelation(_signal(10.0, 100), max_lag=30)
    assert ac[0] == pytest.approx(1.0)
    assert ac[10] == pytest.approx(1.0, abs=1e-9) and ac[20] == pytest.approx(1.0, abs=1e-9)
    assert ac[5] < 0
    # Against a direct sum over the overlap.
    x = _signal(7.0, 50, noise=0.2, seed=1)
    x = x - x.mean(axis=0)
    a, b = x[:-9], x[9:]
    assert autocorrelation(x, 12)[9] == pytest.approx((a * b).sum() / np.sqrt((a**2).sum() * (b**2).sum()), rel=1e-9)


def test_single_period_clip_defaults_to_the_representative_period():
    est = PeriodEstimate(period_frames=10.4, n_periods=3, periods_exact=3.1, confidence=0.9, start_frame=7)
    assert single_period_clip(40, est) == slice(7, 17)
    assert single_period_clip(40, est, start=0) == slice(0, 10)


def test_invalid_settings_are_refused():
    with pytest.raises(ValueError, match="min_periods"):
        SelfSimilarityPeriodEstimator(min_periods=1)
    with pytest.raises(ValueError, match="flow_size"):
        SelfSimilarityPeriodEstimator(flow_size=8)
    with pytest.raises(ValueError, match="period_drift"):
        SelfSimilarityPeriodEstimator(period_drift=0.9)


# -------------------------------------------------------------------------------- a real clip
@pytest.mark.skipif(not (QUVA / "videos" / "053_stirring.mp4").is_file(), reason="../shared/data/quva-dev is absent")
def test_a_real_stirring_clip_through_the_shared_folder():
    """QUVA Repetition's 053_stirring (76 frames, 6 annotated cycles of 11-14 frames), read as run.py reads a demo."""
    from viptl.data.video import read_video

    video = read_video(QUVA / "videos" / "053_stirring.mp4", 96)
    ends = np.load(QUVA / "annotations" / "053_stirring.npy")
    est = SelfSimilarityPeriodEstimator().estimate_frames(video.frames)
    assert abs(est.n_periods - len(ends)) <= 1  # the data set's off-by-one criterion
    assert est.period_frames == pytest.approx(float(np.median(np.diff(ends))), rel=0.1)
