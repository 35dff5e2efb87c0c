import numpy as np
import pytest

from viptl.core.types import Video
from viptl.data.video import read_video, write_video


def _moving_square(n=12, size=40):
    frames = np.zeros((n, size, size, 3), np.uint8)
    for k in range(n):
        frames[k, 10:20, 2 + 2 * k : 12 + 2 * k] = (255, 200, 30)
    return Video(frames=frames, fps=10.0)


def test_write_then_read_round_trip(tmp_path):
    video = _moving_square()
    path = write_video(tmp_path / "demo.mp4", video)
    back = read_video(path, image_size=32)
    assert back.frames.shape == (12, 32, 32, 3) and back.fps == pytest.approx(10.0)
    # Lossy, but the bright square is where it was (in the rescaled frame).
    assert back.frames[0, 8:16, 2:10].mean() > 100 and back.frames[0, 24:, 24:].mean() < 30


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        read_video(tmp_path / "nope.mp4", image_size=32)


def test_garbage_file(tmp_path):
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"this is not a video" * 100)
    with pytest.raises(ValueError, match="could not be opened|readable frames"):
        read_video(bad, image_size=32)


def test_too_few_frames(tmp_path):
    short = Video(frames=_moving_square().frames[:3], fps=10.0)
    path = write_video(tmp_path / "short.mp4", short)
    with pytest.raises(ValueError, match="needs at least 8"):
        read_video(path, image_size=32)


def test_video_validates_its_arrays():
    with pytest.raises(ValueError, match="uint8"):
        Video(frames=np.zeros((2, 4, 4, 3), np.float32), fps=10)
    with pytest.raises(ValueError, match="do not match"):
        Video(frames=np.zeros((2, 4, 4, 3), np.uint8), fps=10, agent_masks=np.zeros((2, 5, 5), bool))
