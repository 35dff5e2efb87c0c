"""Wiping's scene: the cloth touches the table through an invisible plane at the table's top face."""

import dataclasses

import numpy as np
import pytest

from viptl.backends.mujoco import MujocoBackend
from viptl.tasks.wiping import TABLE_TOP_Z, WipingTask


class BoxContactWiping(WipingTask):
    """The same scene with the cloth colliding with the table's box itself, the contact plane removed."""

    def scene(self):
        spec = super().scene()
        world = spec.world.replace('contype="0" conaffinity="0"', 'friction="0.4"')
        start = world.index('<geom name="table_top"')
        world = world[:start] + world[world.index("/>", start) + 2 :]
        assert "table_top" not in world and "contype" not in world, world
        return dataclasses.replace(spec, world=world)


def _rollout(task):
    with MujocoBackend(task, image_size=48, fps=10, settle_s=0.1) as backend:
        rollout = backend.execute(task.exemplary_trajectory(backend.control_dt))
        assert rollout.stable, rollout.sim_warnings
        return rollout


@pytest.fixture(scope="module")
def rollouts():
    kwargs = dict(n_periods=1, period_s=2.0)
    return _rollout(WipingTask(**kwargs)), _rollout(BoxContactWiping(**kwargs))


def test_the_cloth_rests_on_the_table_top(rollouts):
    plane, _ = rollouts
    # Laid 6 mm above the table, the cloth's vertices (spheres of the flex's 4 mm radius) come to
    # rest on its top face; only the held patch stays a little higher.
    np.testing.assert_allclose(plane.initial_object_state[:, 2], TABLE_TOP_Z + 0.006)
    z = plane.final_object_state[:, 2]
    assert np.median(z) == pytest.approx(TABLE_TOP_Z + 0.004, abs=0.0005)
    assert z.min() > TABLE_TOP_Z + 0.003


def test_the_plane_moves_the_cloth_as_the_box_top_does(rollouts):
    plane, box = rollouts
    np.testing.assert_array_equal(plane.initial_object_state, box.initial_object_state)
    moved = np.linalg.norm(box.final_object_state[:, :2] - box.initial_object_state[:, :2], axis=1)
    apart = np.linalg.norm(plane.final_object_state - box.final_object_state, axis=1)
    assert moved.mean() > 0.03  # a stroke out and back drags the cloth by centimetres...
    assert apart.max() < 0.001  # ...and the two contacts leave it within a millimetre of each other
    task = WipingTask()
    assert task.effect(plane.initial_object_state, plane.final_object_state) == pytest.approx(
        task.effect(box.initial_object_state, box.final_object_state), rel=0.01
    )


def test_the_camera_does_not_see_the_plane(rollouts):
    plane, box = rollouts
    # The first frame (after the settling) is drawn the same, pixel for pixel: the cloth has not moved apart yet,
    # and the plane is not drawn.
    np.testing.assert_array_equal(plane.frames[0], box.frames[0])


@pytest.mark.parametrize(
    "kwargs",
    [dict(workspace_low=(-0.35, -0.25, 0.415)), dict(workspace_high=(0.3, 0.3, 0.6)), dict(cloth_size=0.3)],
)
def test_a_cloth_that_could_hang_over_the_table_edge_is_refused(kwargs):
    # Held at its centre at a workspace corner, the cloth's corner reaches |x| + size / sqrt(2): the plane
    # would hold up what hangs past the table's 0.45 / 0.42 m half-sides.
    with pytest.raises(ValueError, match="beyond its half-sides"):
        WipingTask(**kwargs)
