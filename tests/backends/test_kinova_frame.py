"""The task frame -> base frame transform of the real setup."""

from __future__ import annotations

import numpy as np
import pytest

from viptl.backends.kinova.frame import TaskFrame


def _yaw(degrees: float, translation=(0.0, 0.0, 0.0)) -> list[float]:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return [c, -s, 0.0, translation[0], s, c, 0.0, translation[1], 0.0, 0.0, 1.0, translation[2], 0, 0, 0, 1]


def test_a_quarter_turn_and_a_shift_map_points_both_ways():
    frame = TaskFrame.from_config(_yaw(90, (0.5, -0.1, 0.02)))
    # the task's x axis is the base's y axis: (1, 0, 0) -> (0, 1, 0) + t
    np.testing.assert_allclose(frame.to_base([1.0, 0.0, 0.0]), [0.5, 0.9, 0.02], atol=1e-12)
    np.testing.assert_allclose(frame.to_base([[0.0, 2.0, 1.0]]), [[-1.5, -0.1, 1.02]], atol=1e-12)
    points = np.random.default_rng(0).uniform(-1, 1, (50, 3))
    np.testing.assert_allclose(frame.to_task(frame.to_base(points)), points, atol=1e-12)
    assert not frame.is_identity and TaskFrame.identity().is_identity


def test_a_box_maps_to_its_eight_corners():
    frame = TaskFrame.from_config(_yaw(90))
    corners = frame.box_to_base([0.0, 0.0, 0.0], [1.0, 2.0, 3.0])
    assert corners.shape == (8, 3)
    np.testing.assert_allclose(corners.min(0), [-2.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(corners.max(0), [0.0, 1.0, 3.0], atol=1e-12)


def test_a_matrix_file_is_read(tmp_path):
    np.save(tmp_path / "t.npy", np.array(_yaw(30, (1, 2, 3))).reshape(4, 4))
    frame = TaskFrame.from_config(str(tmp_path / "t.npy"))
    np.testing.assert_allclose(frame.translation, [1, 2, 3])


@pytest.mark.parametrize(
    ("value", "match"),
    [
        ([1.0] * 12, "16 numbers"),
        ([2, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "rigid transform"),  # a scaling
        ([-1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "rigid transform"),  # a mirror
        ([1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 1, 1], "last row"),
        ("/no/such/file.npy", "no such file"),
    ],
)
def test_a_bad_transform_is_refused_with_what_is_wrong(value, match):
    with pytest.raises(ValueError, match=match):
        TaskFrame.from_config(value)
