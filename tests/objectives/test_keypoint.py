"""The keypoint objective: progress and period alignment, the L1 keypoint distance, and the objective's value."""

import numpy as np
import pytest

import viptl  # noqa: F401  (sets MUJOCO_GL before anything imports mujoco)
from viptl.core.types import Rollout, Video
from viptl.data.demo import Demo
from viptl.objectives.keypoint import KeypointObjective, keypoint_distance, progress_indices
from viptl.tasks.wiping import WipingTask

# ------------------------------------------------------------------------------ progress_indices


@pytest.mark.parametrize(("n_frames", "n_samples"), [(1, 2), (2, 2), (10, 4), (17, 40), (100, 7), (33, 33)])
def test_progress_indices_span_the_video_in_order(n_frames, n_samples):
    idx = progress_indices(n_frames, n_samples)
    assert idx.shape == (n_samples,) and np.issubdtype(idx.dtype, np.integer)
    assert idx[0] == 0 and idx[-1] == n_frames - 1
    assert np.all(np.diff(idx) >= 0)
    # Sample i is the frame nearest to the fraction i / (n - 1) of the video.
    fractions = np.arange(n_samples) / (n_samples - 1)
    assert np.all(np.abs(idx - fractions * (n_frames - 1)) <= 0.5 + 1e-9)


def test_progress_indices_values():
    np.testing.assert_array_equal(progress_indices(11, 3), [0, 5, 10])
    np.testing.assert_array_equal(progress_indices(10, 4), [0, 3, 6, 9])
    np.testing.assert_array_equal(progress_indices(5, 5), np.arange(5))
    np.testing.assert_array_equal(progress_indices(1, 3), [0, 0, 0])


def test_progress_indices_errors():
    with pytest.raises(ValueError, match="at least 2 samples"):
        progress_indices(10, 1)
    with pytest.raises(ValueError, match="no frames"):
        progress_indices(0, 5)


# ----------------------------------------------------------------------------- keypoint_distance


def _track(n_frames: int, k: int = 2, speed: float = 1.0) -> np.ndarray:
    """A smooth (n_frames, k, 2) keypoint track in [0, 1] over progress 0 ... 1."""
    t = np.linspace(0.0, 1.0, n_frames)[:, None]
    phase = np.arange(k)[None]
    x = 0.5 + 0.3 * np.sin(2 * np.pi * speed * t + phase)
    y = 0.5 + 0.2 * np.cos(2 * np.pi * speed * t + 0.5 * phase)
    return np.stack([x, y], axis=-1)


def test_distance_of_identical_tracks_is_zero():
    a = _track(25)
    assert keypoint_distance(a, a.copy(), 12) == 0.0


def test_distance_is_symmetric():
    rng = np.random.default_rng(0)
    a, b = rng.uniform(size=(31, 3, 2)), rng.uniform(size=(17, 3, 2))
    d = keypoint_distance(a, b, 9)
    assert d > 0
    assert keypoint_distance(b, a, 9) == pytest.approx(d, rel=1e-12)


def test_constant_offset_gives_the_l1_shift():
    a = np.random.default_rng(1).uniform(0.2, 0.8, size=(20, 4, 2))
    b = a + np.array([0.1, 0.05])
    assert keypoint_distance(a, b, 10) == pytest.approx(0.15, abs=1e-12)
    # Mean over keypoints: only one of four keypoints moved by (0.2, 0) -> 0.2 / 4.
    c = a.copy()
    c[:, 2, 0] += 0.2
    assert keypoint_distance(a, c, 10) == pytest.approx(0.05, abs=1e-12)
    # Largest possible distance: opposite corners everywhere.
    assert keypoint_distance(np.zeros((5, 2, 2)), np.ones((8, 2, 2)), 4) == pytest.approx(2.0)


def test_mean_is_over_the_sampled_frames():
    a = np.full((21, 1, 2), 0.5)
    b = a.copy()
    b[-1, 0, 0] = 1.0  # only the last frame differs, by 0.5 in x
    assert keypoint_distance(a, b, 5) == pytest.approx(0.5 / 5)
    assert keypoint_distance(a, b, 10) == pytest.approx(0.5 / 10)
    # A frame no sample lands on does not count: with 3 samples of 21 frames, frames 0, 10, 20.
    c = a.copy()
    c[7, 0, 1] = 0.0
    assert keypoint_distance(a, c, 3) == 0.0
    c[10, 0, 1] = 0.2
    assert keypoint_distance(a, c, 3) == pytest.approx(0.3 / 3)


def test_tracks_are_aligned_by_progress_not_by_frame():
    slow = _track(21, speed=0.25)  # a quarter cycle: slowly varying
    fast = _track(41, speed=0.25)  # the same motion filmed at twice the frame rate
    assert keypoint_distance(slow, fast, 11) == pytest.approx(0.0, abs=1e-12)  # same instants exactly
    # Nearest frames: only a rounding error (at most 0.029 from the track's slope).
    assert keypoint_distance(slow, fast, 30) < 0.01
    # Frame by frame the two would be far apart: the first 21 frames of the fast one are half the motion.
    assert np.abs(slow - fast[:21]).sum(-1).mean() > 0.1
    # And another motion, or the same one reversed, is far, so the bound above is meaningful.
    assert keypoint_distance(slow, _track(41, speed=0.5), 30) > 0.2
    assert keypoint_distance(slow, fast[::-1], 30) > 0.2


@pytest.mark.parametrize(
    ("shape_a", "shape_b"),
    [((10, 2), (10, 2)), ((10, 3, 2), (10, 2, 2)), ((10, 3, 3), (10, 3, 3)), ((10, 3, 2), (10, 3, 2, 1))],
)
def test_distance_shape_errors(shape_a, shape_b):
    with pytest.raises(ValueError, match=r"must be \(F, K, 2\)"):
        keypoint_distance(np.zeros(shape_a), np.zeros(shape_b), 5)


def test_distance_needs_frames_and_samples():
    with pytest.raises(ValueError, match="no frames"):
        keypoint_distance(np.zeros((0, 2, 2)), np.zeros((5, 2, 2)), 5)
    with pytest.raises(ValueError, match="at least 2 samples"):
        keypoint_distance(np.zeros((5, 2, 2)), np.zeros((5, 2, 2)), 1)


# ----------------------------------------------------------------------------- KeypointObjective
W = 20  # side of the fake videos' frames


class CentroidDetector:
    """One keypoint: the brightness-weighted mean pixel centre, as fractions of the width and height."""

    def __init__(self) -> None:
        self.calls = []

    def __call__(self, frames, masks=None):
        frames = np.asarray(frames)
        self.calls.append(len(frames))
        weight = frames.astype(float).sum(-1)  # (F, H, W)
        total = weight.sum(axis=(1, 2))
        centres = np.arange(W) + 0.5
        x = (weight.sum(axis=1) * centres).sum(-1) / total / W
        y = (weight.sum(axis=2) * centres).sum(-1) / total / W
        return np.stack([x, y], -1)[:, None, :]  # (F, 1, 2)


class Source:
    """A lazily loaded model: ``get()`` returns the detector."""

    def __init__(self, detector) -> None:
        self.detector = detector
        self.gets = 0

    def get(self):
        self.gets += 1
        return self.detector


def _dot_frames(xs, ys) -> np.ndarray:
    frames = np.zeros((len(xs), W, W, 3), np.uint8)
    frames[np.arange(len(xs)), ys, xs] = 255
    return frames


DEMO_X = 2 + np.arange(16)  # 2 ... 17
DEMO_Y = 5 + np.arange(16) // 2  # 5 ... 12


def _demo() -> Demo:
    return Demo(video=Video(frames=_dot_frames(DEMO_X, DEMO_Y), fps=5.0), source="generated", true_periods=2, speed=1.0)


def _rollout(frames: np.ndarray) -> Rollout:
    n = len(frames)
    return Rollout(
        ee_positions=np.zeros((max(n, 1), 3)),
        dt=0.2,
        frames=frames,
        agent_masks=np.zeros(frames.shape[:3], bool),
        frame_times=np.arange(n) * 0.2,
    )


@pytest.fixture
def task():
    return WipingTask(n_periods=3, period_s=1.0)


def test_fake_detector_reads_the_dot():
    kp = CentroidDetector()(_dot_frames([3, 0], [7, 19]))
    np.testing.assert_allclose(kp[:, 0], [[3.5 / W, 7.5 / W], [0.5 / W, 19.5 / W]])


def test_value_is_zero_for_the_demo_and_negative_otherwise(task):
    detector = CentroidDetector()
    objective = KeypointObjective(task, _demo(), detector, samples_per_period=4)
    assert objective.n_samples == 12
    assert objective.detector is detector
    assert detector.calls == [16]  # the demo's keypoints, once
    assert objective(_rollout(_dot_frames(DEMO_X, DEMO_Y))) == pytest.approx(0.0, abs=1e-12)
    # The same motion shifted by 2 px right and 1 px down on a 20 px image: -(2 + 1) / 20.
    assert objective(_rollout(_dot_frames(DEMO_X + 2, DEMO_Y + 1))) == pytest.approx(-0.15, abs=1e-12)
    # The same motion in 31 frames (twice the frame rate, nearly): close to 0, far closer than a shift.
    fine_x = np.rint(2 + np.arange(31) / 2).astype(int)
    fine_y = np.rint(5 + np.arange(31) / 4).astype(int)
    fine = _rollout(_dot_frames(fine_x, fine_y))
    fine.frame_times[:] = np.arange(31) * 0.1
    assert -0.05 < objective(fine) < 0.0
    assert detector.calls == [16, 16, 16, 31]


def test_value_of_a_dot_that_stays_put(task):
    objective = KeypointObjective(task, _demo(), CentroidDetector(), samples_per_period=2, alignment="progress")
    value = objective(_rollout(_dot_frames([10] * 9, [8] * 9)))
    # 6 samples, at the demo frames nearest to 0, 1/5, ..., 1 of its 16 frames (0 ... 15): 0, 3, 6, 9, 12, 15.
    frames = np.array([0, 3, 6, 9, 12, 15])
    expected = (np.abs(DEMO_X[frames] - 10) + np.abs(DEMO_Y[frames] - 8)).mean() / W
    assert value == pytest.approx(-expected, abs=1e-12)
    assert value < 0


def test_number_of_samples(task):
    demo, det = _demo(), CentroidDetector()
    assert KeypointObjective(task, demo, det).alignment == "period"  # the method's; "progress" is the paper's
    assert KeypointObjective(task, demo, det).n_samples == 10 * 3
    assert KeypointObjective(task, demo, det, samples_per_period=7).n_samples == 21
    assert KeypointObjective(task, demo, det, samples_per_period=7, n_rep=2).n_samples == 14
    one = WipingTask(n_periods=1, period_s=1.0)
    assert KeypointObjective(one, demo, det, samples_per_period=1).n_samples == 2  # never fewer than 2
    with pytest.raises(ValueError, match="samples_per_period must be >= 1"):
        KeypointObjective(task, demo, det, samples_per_period=0)
    with pytest.raises(ValueError, match="needs the demo video and a keypoint model"):
        KeypointObjective(task, None, det)
    with pytest.raises(ValueError, match="needs the demo video and a keypoint model"):
        KeypointObjective(task, demo, None)


def test_rollout_without_frames(task):
    objective = KeypointObjective(task, _demo(), CentroidDetector())
    with pytest.raises(ValueError, match="render=true"):
        objective(_rollout(np.zeros((0, W, W, 3), np.uint8)))


def test_accepts_a_model_source(task):
    detector = CentroidDetector()
    source = Source(detector)
    objective = KeypointObjective(task, _demo(), source, samples_per_period=4)
    assert source.gets == 1 and objective.detector is detector
    assert objective(_rollout(_dot_frames(DEMO_X + 2, DEMO_Y + 1))) == pytest.approx(-0.15, abs=1e-12)
    assert source.gets == 1  # loaded once, not per execution


class PhaseDetector:
    """Keypoints read off a frame's id (pixel [0, 0]: red + 256 green): one keypoint circling at the frame's phase."""

    def __init__(self, phases: dict[int, float]):
        self.phases = phases

    def __call__(self, frames: np.ndarray, masks: np.ndarray | None = None) -> np.ndarray:
        phase = np.array([self.phases[int(f[0, 0, 0]) + 256 * int(f[0, 0, 1])] for f in frames])
        angle = 2 * np.pi * phase
        return np.stack([0.5 + 0.3 * np.cos(angle), 0.5 + 0.3 * np.sin(angle)], axis=-1)[:, None, :]


def _circling(n_frames: int, phase_per_frame: float, first_id: int):
    frames = np.zeros((n_frames, 2, 2, 3), np.uint8)
    ids = first_id + np.arange(n_frames)
    frames[:, 0, 0, 0], frames[:, 0, 0, 1] = ids % 256, ids // 256
    return frames, {first_id + j: j * phase_per_frame for j in range(n_frames)}


def test_period_alignment_matches_a_demo_whose_last_frame_falls_short_of_its_last_period():
    """3 periods of 0.96 s at 50 fps: the demo's frames stop at 2.86 s of 2.88; the robot's (1 s periods) hold the
    end."""
    task = WipingTask(n_periods=3, period_s=1.0)
    demo_frames, demo_phases = _circling(144, 1 / 48, 0)  # frames 0 ... 143 = 2.86 s, 48 frames a period
    robot_frames, robot_phases = _circling(151, 1 / 50, 1000)  # 0 ... 3.0 s at 50 fps
    detector = PhaseDetector({**demo_phases, **robot_phases})
    demo = Demo(video=Video(frames=demo_frames, fps=50.0), source="generated", true_periods=3, speed=1.0)
    rollout = _rollout(robot_frames)
    rollout.frame_times[:] = np.arange(151) / 50
    by_period = KeypointObjective(task, demo, detector, period_frames=48.0, alignment="period")
    by_progress = KeypointObjective(task, demo, detector, alignment="progress")
    # The same motion: by phase only linear interpolation between frames separates them.
    assert by_period(rollout) == pytest.approx(0.0, abs=1e-3)
    # By frame fraction the demo's last frame (2.979 periods) meets the robot's 3.0: a lag growing to 0.021 of
    # a period, on top of each video's nearest-frame rounding. The circle's points at the compared phases:
    fraction = np.arange(30) / 29
    demo_phase, robot_phase = np.rint(fraction * 143) / 48, np.rint(fraction * 150) / 50

    def point(phase):
        return 0.3 * np.stack([np.cos(2 * np.pi * phase), np.sin(2 * np.pi * phase)], axis=-1)

    expected = np.abs(point(robot_phase) - point(demo_phase)).sum(axis=-1).mean()
    assert -by_progress(rollout) == pytest.approx(expected, rel=1e-6)
    assert expected > 10 * -by_period(rollout)
    assert by_period.phases[-1] == pytest.approx(143 / 48) and by_period.robot_sample_times[-1] == pytest.approx(
        143 / 48
    )


def test_an_execution_shorter_than_the_demo_is_compared_as_it_ended_and_bad_times_are_refused():
    task = WipingTask(n_periods=2, period_s=1.0)
    demo_frames, demo_phases = _circling(21, 0.1, 0)  # 2 periods of 10 frames
    robot_frames, robot_phases = _circling(11, 0.1, 1000)  # only the first period
    objective = KeypointObjective(
        task,
        Demo(video=Video(frames=demo_frames, fps=10.0), source="generated"),
        PhaseDetector({**demo_phases, **robot_phases}),
        period_frames=10.0,
        alignment="period",
    )
    rollout = _rollout(robot_frames)
    rollout.frame_times[:] = np.arange(11) / 10
    samples = objective.robot_samples(objective.detector(robot_frames), rollout.frame_times)
    np.testing.assert_allclose(samples[-1], objective.detector(robot_frames[-1:])[0])  # clamped to the last frame
    assert objective(rollout) < 0
    rollout.frame_times[:] = 0.0
    with pytest.raises(ValueError, match="frame_times must be"):
        objective(rollout)
    with pytest.raises(ValueError, match="alignment must be 'period' or 'progress'"):
        KeypointObjective(
            task,
            Demo(video=Video(frames=demo_frames, fps=10.0), source="generated"),
            objective.detector,
            alignment="phase",
        )
