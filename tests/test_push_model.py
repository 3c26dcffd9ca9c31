"""The quasi-static push model (preafford.sim.push_model) against the simulator: where a
push carries an object, from the observed points alone."""

import math

import numpy as np
import pytest
from test_sim import resting, slab

from preafford.geometry import make_object, make_scene
from preafford.geometry.scenes import quat_to_matrix
from preafford.sim import Push, observe, place, push
from preafford.sim.push_model import PushMotion, footprint, mass_centre, push_motion


@pytest.fixture(scope="module")
def table():
    return make_scene("edge", seed=0, yaw=0.0)


def _side_push(obj, state, along: float, length: float) -> Push:
    """A push along +y at the slab's -y side, ``along`` (m) from its centre in x."""
    c = np.asarray(state.position)
    contact = (c[0] + along, c[1] - obj.extents[1] / 2, c[2] + obj.extents[2] / 2)
    return Push(contact, (0.0, length))


def _model_and_sim(table, obj, state, action, seed=0):
    obs = observe(table, obj, state, seed)
    motion = push_motion(obs.points[obs.is_object], action.contact, action.displacement)
    _, out = push(table, obj, state, action)
    return motion, out


def test_a_push_through_the_centre_carries_the_object_straight(table):
    obj = slab(1)
    state = resting(obj, x=-0.2)
    motion, out = _model_and_sim(table, obj, state, _side_push(obj, state, 0.0, 0.10))
    assert abs(motion.turn) < 0.05
    assert motion.shift == pytest.approx([0.0, 0.10], abs=0.01)
    assert np.asarray(out.object_displacement) == pytest.approx([0.0, 0.10], abs=0.015)


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_an_off_centre_push_turns_the_object_the_way_the_simulator_does(table, side):
    """Pushed near one end, a slab turns away from that end and its centroid drifts
    towards it, in the model as in the simulator; the straight carry sees neither."""
    obj = slab(2)
    state = resting(obj, x=-0.2)
    along = side * 0.7 * obj.extents[0] / 2
    motion, out = _model_and_sim(table, obj, state, _side_push(obj, state, along, 0.15))
    # A push at +x along +y turns the slab anticlockwise, and its centre drifts to -x.
    assert math.copysign(1.0, motion.turn) == side == math.copysign(1.0, out.yaw_change)
    assert abs(motion.turn) > 0.2 and abs(out.yaw_change) > 0.2
    assert -side * motion.shift[0] > 0.01 and -side * out.object_displacement[0] > 0.01
    # The turn shortens the centroid's travel along the push.
    assert motion.shift[1] < 0.15 - 0.02 and out.object_displacement[1] < 0.15 - 0.02


def test_a_push_that_misses_the_object_leaves_it_where_it_is(table):
    obj = slab(0)
    state = resting(obj, x=-0.2)
    obs = observe(table, obj, state, 0)
    beside = _side_push(obj, state, obj.extents[0], 0.10)  # a slab's length off to the side
    motion = push_motion(obs.points[obs.is_object], beside.contact, beside.displacement)
    assert motion.turn == 0.0
    assert motion.shift == pytest.approx([0.0, 0.0])
    xy = obs.points[obs.is_object][:, :2]
    assert motion.apply(xy) == pytest.approx(xy)


def test_the_motion_turns_points_about_the_centre_then_shifts_them():
    motion = PushMotion(math.pi / 2, np.array([0.1, 0.0]), np.array([1.0, 1.0]))
    assert motion.apply(np.array([[2.0, 1.0], [1.0, 1.0]])) == pytest.approx(
        np.array([[1.1, 2.0], [1.1, 1.0]])
    )


def test_the_footprint_keeps_one_point_per_cell_and_its_highest_top():
    pts = np.array([[0.001, 0.001, 0.0], [0.002, 0.002, 0.03], [0.1, 0.1, 0.01]])
    xy, top = footprint(pts)
    assert len(xy) == 2
    assert sorted(top) == pytest.approx([0.01, 0.03])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_mass_centre_of_a_cap_lies_near_its_true_centre_of_mass(table, seed):
    """The camera sees a cap's crown from one side, and its thin visor densely: the points'
    mean lies several centimetres off the centre of mass, the column-weighted estimate
    within 2.5 cm and at most half as far."""
    obj = make_object("hat", 100 + seed)
    state = place(table, obj, seed=seed)
    obs = observe(table, obj, state, seed)
    pts = obs.points[obs.is_object]
    com = (quat_to_matrix(state.quat) @ obj.com + np.asarray(state.position))[:2]
    estimate = np.linalg.norm(mass_centre(pts) - com)
    mean = np.linalg.norm(pts[:, :2].mean(axis=0) - com)
    assert estimate < 0.025
    assert estimate < mean / 2


def test_the_mass_centre_of_a_flat_object_is_its_footprint_centre():
    grid = np.stack(np.meshgrid(np.arange(20) * 0.01, np.arange(10) * 0.01), -1).reshape(-1, 2)
    dense = grid[grid[:, 0] < 0.05]  # the camera saw one end four more times over
    pts = np.vstack([grid, *[dense] * 4])
    pts = np.column_stack([pts, np.zeros(len(pts))])
    assert mass_centre(pts) == pytest.approx([0.095, 0.045], abs=1e-9)
    assert pts[:, 0].mean() < 0.07


def test_bad_pushes_are_refused_with_a_clear_error():
    pts = np.zeros((4, 3))
    for bad in [(0.0, 0.0), (float("nan"), 0.1)]:
        with pytest.raises(ValueError, match="finite, non-zero displacement"):
            push_motion(pts, (0.0, 0.0, 0.0), bad)
    with pytest.raises(ValueError, match="needs object points"):
        push_motion(np.zeros((0, 3)), (0.0, 0.0, 0.0), (0.1, 0.0))
