"""Physics outcomes of the wall pivot, an extension pre-grasp primitive (not in the paper).

A horizontal push leaves a flat slab lying against the wall ungraspable (test_sim); the
pivot lifts its end far from the wall until it stands against the wall, where an
axis-aligned grasp takes it from above across its thickness.
"""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from preafford.config import PhysicsConfig, PivotConfig, SimConfig
from preafford.geometry import make_scene
from preafford.sim import ObjectState, Pivot, PivotOutcome, action_from_dict, pivot
from preafford.sim.sampling import PIVOT_FEATURE_ANGLE_STD, pivot_contact, sample_pivot
from tests.test_sim import _feature_trial, best_axis_grasp, resting, slab, tilt_deg

#: Seeds of the wall trials, and how many of them must end graspable.
WALL_SEEDS = range(5)
MIN_GRASPABLE = 4
#: A slab stands once tilted further than this (deg); one left flat is tilted less than
#: FLAT_TILT (deg).
STAND_TILT = 80.0
FLAT_TILT = 10.0


@pytest.fixture(scope="module")
def wall_trials():
    """Per seed: (scene, slab, state pressed against the wall, graspable before the push,
    graspable after the push)."""
    out = []
    for seed in WALL_SEEDS:
        before, after_push, state = _feature_trial("wall", seed)
        out.append((make_scene("wall", seed), slab(seed), state, before, after_push))
    return out


def scripted_pivot(scene, obj, state) -> Pivot:
    toward = scene.feature("wall").approach
    return Pivot(pivot_contact(obj, state, toward), toward)


def test_pivot_stands_slabs_against_the_wall_and_makes_them_graspable(wall_trials):
    graspable = 0
    for scene, obj, state, before, after_push in wall_trials:
        # Neither the flat slab nor the slab pushed against the wall can be grasped.
        assert not before and not after_push
        after, out = pivot(scene, obj, state, scripted_pivot(scene, obj, state))
        assert out.safe and out.contacted, out.reason
        assert tilt_deg(after) > STAND_TILT, out.reason
        assert math.degrees(out.tilt) == pytest.approx(tilt_deg(after), abs=1.0)
        graspable += best_axis_grasp(scene, obj, after)
    assert graspable >= MIN_GRASPABLE


def test_pivot_in_the_open_leaves_the_slab_flat():
    scene = make_scene("edge", seed=0, yaw=0.0)
    obj = slab(0)
    state = resting(obj)
    toward = (1.0, 0.0)
    after, out = pivot(scene, obj, state, Pivot(pivot_contact(obj, state, toward), toward))
    assert out.contacted and out.safe
    assert tilt_deg(after) < FLAT_TILT
    assert "slid" in out.reason  # nothing takes the horizontal load, so the lift stops
    assert not best_axis_grasp(scene, obj, after)


def test_pivot_is_deterministic(wall_trials):
    scene, obj, state, _, _ = wall_trials[0]
    action = scripted_pivot(scene, obj, state)
    a1, o1 = pivot(scene, obj, state, action)
    a2, o2 = pivot(scene, obj, state, action)
    assert a1 == a2
    assert o1.trajectory.object == o2.trajectory.object
    assert o1.reason == o2.reason


def test_pivot_outcome_is_plain_data_with_a_30hz_trajectory(wall_trials):
    scene, obj, state, _, _ = wall_trials[0]
    _, out = pivot(scene, obj, state, scripted_pivot(scene, obj, state))
    assert isinstance(out, PivotOutcome)
    t = np.asarray(out.trajectory.t)
    assert len(t) > 30 and np.median(np.diff(t)) == pytest.approx(1 / 30, abs=0.005)
    assert len(out.trajectory.gripper) == len(t) == len(out.trajectory.object)
    d = json.loads(json.dumps(out.to_dict()))
    assert d["safe"] is True and d["state_after"] == out.state_after.to_dict()
    assert math.degrees(out.max_tilt) > STAND_TILT
    assert 0 < out.lift_time < out.sim_time


def test_pivot_action_is_normalised_and_round_trips():
    a = Pivot((0.1, 0.2, 0.76), (3.0, 4.0))
    assert a.direction == pytest.approx((0.6, 0.8))
    assert action_from_dict(json.loads(json.dumps(a.to_dict()))) == a
    assert Pivot.from_dict(a.to_dict()) == a


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda c: Pivot((math.nan, 0.0, 0.755), (1.0, 0.0)), "pivot contact must be finite"),
        (lambda c: Pivot(c, (0.0, 0.0)), "pivot direction must be a non-zero"),
        (lambda c: Pivot(c, (math.inf, 0.0)), "pivot direction must be finite"),
        (lambda c: Pivot(c, (1.0, 0.0, 0.0)), "pivot direction must be 2 numbers"),
        (lambda c: Pivot((0.4, 0.4, 0.9), (1.0, 0.0)), "from the object's surface"),
    ],
)
def test_invalid_pivots_raise_with_a_reason(make, message):
    scene = make_scene("edge", seed=0, yaw=0.0)
    obj = slab(0)
    state = resting(obj)
    contact = pivot_contact(obj, state, (1.0, 0.0))
    with pytest.raises(ValueError, match=message):
        pivot(scene, obj, state, make(contact))


def test_penetrating_state_and_bad_helper_input_are_rejected():
    scene = make_scene("edge", seed=0, yaw=0.0)
    obj = slab(0)
    sunk = ObjectState((0.0, 0.0, 0.74))
    with pytest.raises(ValueError, match="penetrates the scene"):
        pivot(scene, obj, sunk, Pivot(pivot_contact(obj, sunk, (1.0, 0.0)), (1.0, 0.0)))
    with pytest.raises(ValueError, match="non-zero"):
        pivot_contact(obj, resting(obj), (0.0, 0.0))
    with pytest.raises(ValueError, match="height_fraction"):
        pivot_contact(obj, resting(obj), (1.0, 0.0), height_fraction=1.5)


@pytest.mark.parametrize(
    "field, value, message",
    [
        ("press_depth", -0.002, "positive"),
        ("rotation_rate", math.nan, "positive"),
        ("max_lead_ratio", 1.5, "max_lead_ratio"),
        ("contact_height_fraction", 1.0, "contact_height_fraction"),
        ("upright_press_depth", 0.01, "upright_press_depth"),
        ("stand_tilt", math.radians(100.0), "stand_tilt"),
    ],
)
def test_pivot_config_is_validated(field, value, message):
    with pytest.raises(ValueError, match=message):
        PivotConfig(**{field: value})


def test_blow_up_is_flagged_and_the_state_is_kept():
    # A speed limit below any real motion makes every moving step count as a blow-up.
    cfg = SimConfig(physics=replace(PhysicsConfig(), max_linear_speed=1e-3))
    scene = make_scene("edge", seed=0, yaw=0.0)
    obj = slab(0)
    state = resting(obj)
    toward = (1.0, 0.0)
    after, out = pivot(scene, obj, state, Pivot(pivot_contact(obj, state, toward), toward), cfg)
    assert out.flags.blew_up and not out.safe
    assert after == state and "blew up" in out.reason


def test_sample_pivot_directions():
    rng = np.random.default_rng(0)
    point = np.array([0.1, 0.0, 0.76])
    toward = np.array([0.0, 1.0])
    angles = []
    for _ in range(400):
        a = sample_pivot(point, rng, toward=toward)
        assert a.contact == pytest.approx(tuple(point))
        assert math.hypot(*a.direction) == pytest.approx(1.0)
        angles.append(math.atan2(a.direction[1], a.direction[0]) - math.pi / 2)
    assert np.mean(angles) == pytest.approx(0.0, abs=0.05)
    assert np.std(angles) == pytest.approx(PIVOT_FEATURE_ANGLE_STD, rel=0.15)
    uniform = [sample_pivot(point, rng).direction for _ in range(400)]
    quadrants = {(d[0] > 0, d[1] > 0) for d in uniform}
    assert len(quadrants) == 4


def test_an_observed_pivot_point_is_lowered_onto_the_end_face_line():
    from preafford.sim.sampling import PIVOT_MAX_DROP, observed_pivot_point

    pts = np.array([[0.0, 0.0, 0.80], [0.1, 0.0, 0.81], [0.2, 0.05, 0.82], [0.0, 0.0, 0.75]])
    is_obj = np.array([True, True, True, False])
    # A top point keeps its x, y and is pressed at half the seen height (0.80..0.82).
    assert observed_pivot_point(pts, is_obj, 2) == pytest.approx((0.2, 0.05, 0.81))
    assert observed_pivot_point(pts, is_obj, 0) == pytest.approx((0.0, 0.0, 0.80))  # kept
    # Never lowered by more than PIVOT_MAX_DROP (the contact stays on a thick object).
    tall = pts.copy()
    tall[2, 2] = 0.90
    assert observed_pivot_point(tall, is_obj, 2)[2] == pytest.approx(0.90 - PIVOT_MAX_DROP)
    with pytest.raises(ValueError, match="not an observed object point"):
        observed_pivot_point(pts, is_obj, 3)
    with pytest.raises(ValueError, match="height_fraction must be in"):
        observed_pivot_point(pts, is_obj, 0, height_fraction=1.0)


def test_pivot_screen_passes_the_scripted_pivot_and_catches_one_starting_in_the_wall(
    wall_trials,
):
    """The scripted pivot (behind the slab, towards the wall) shows no approach hazard in
    the observation; the reverse pivot would lower the gripper between slab and wall,
    which the screen calls a start collision and the simulator then flags."""
    from preafford.sim import observe
    from preafford.sim.screen import pivot_hazard

    caught = 0
    for seed, (scene, obj, state, _, _) in enumerate(wall_trials[:3]):
        obs = observe(scene, obj, state, seed)
        toward = np.asarray(scene.feature("wall").approach, float)
        good = scripted_pivot(scene, obj, state)
        assert pivot_hazard(obs.points, obs.is_object, good.contact, good.direction) == ""
        away = tuple(-toward)
        bad = Pivot(pivot_contact(obj, state, away), away)
        hazard = pivot_hazard(obs.points, obs.is_object, bad.contact, bad.direction)
        assert hazard in ("start_collides", "path_collides")
        _, out = pivot(scene, obj, state, bad)
        caught += out.flags.start_in_collision or out.flags.gripper_collision
    assert caught == 3
    with pytest.raises(ValueError, match="finite, non-zero direction"):
        pivot_hazard(obs.points, obs.is_object, good.contact, (0.0, 0.0))
