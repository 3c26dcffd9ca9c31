"""Push screening on an observation (preafford.sim.screen): what it calls unsafe is what
the simulator then flags, and a plain push is left alone."""

import json
import math

import numpy as np
import pytest
import trimesh
from test_push_model import _side_push
from test_sim import resting, slab, tilt_deg

from preafford.geometry import make_scene
from preafford.geometry.objects import object_from_parts
from preafford.sim import ObjectState, Push, observe, push
from preafford.sim.screen import (
    HAZARDS,
    SUPPORT_MARGIN,
    probe_pushes,
    push_hazard,
    stranded,
)


def _rear_push(scene, obj, state, direction, length):
    """A push at the object's rear face, through its centre, along ``direction``."""
    u = np.asarray(direction, float) / np.linalg.norm(direction)
    half = obj.extents[0] / 2 if abs(u[0]) > abs(u[1]) else obj.extents[1] / 2
    c = np.asarray(state.position)
    contact = (c[0] - u[0] * half, c[1] - u[1] * half, c[2] + obj.extents[2] / 2)
    return Push(contact, (u[0] * length, u[1] * length))


def _screen_and_run(scene, obj, state, action, seed=0):
    obs = observe(scene, obj, state, seed)
    hazard = push_hazard(obs.points, obs.is_object, action.contact, action.displacement)
    _, out = push(scene, obj, state, action)
    return hazard, out


@pytest.fixture(scope="module")
def edge():
    return make_scene("edge", seed=0, yaw=0.0)


def test_push_past_the_edge_is_called_a_fall_and_falls(edge):
    obj = slab(0)
    x_edge = edge.feature("edge").entry[0]
    state = resting(obj, x=x_edge - obj.extents[0] / 2 - 0.05)
    hazard, out = _screen_and_run(edge, obj, state, _rear_push(edge, obj, state, (1, 0), 0.30))
    assert hazard == "falls"
    assert out.flags.fell_off


def test_short_push_on_open_table_is_clear_and_safe(edge):
    obj = slab(1)
    state = resting(obj, x=-0.15)
    for seed, direction in enumerate([(1, 0), (0, 1), (-1, 0.3)]):
        action = _rear_push(edge, obj, state, direction, 0.08)
        hazard, out = _screen_and_run(edge, obj, state, action, seed)
        assert hazard == "", direction
        assert out.safe


def test_overhanging_push_to_the_brink_is_not_called_a_fall(edge):
    """The pushes that make a slab graspable leave its centre on the table."""
    obj = slab(2)
    x_edge = edge.feature("edge").entry[0]
    state = resting(obj, x=x_edge - obj.extents[0] / 2 - 0.03)
    # Carry 30 % of the slab past the edge: its centre stays 0.2 of its length inside.
    action = _rear_push(edge, obj, state, (1, 0), 0.03 + 0.3 * obj.extents[0])
    hazard, out = _screen_and_run(edge, obj, state, action)
    assert hazard == ""
    assert out.safe


def test_the_fall_margin_moves_the_verdict_on_the_same_push(edge):
    """The brink push above leaves the centre ~0.2 of the slab inside the edge: clear at
    the default margin, a fall for a margin wider than that, and clear again at a
    negative one; PolicyConfig refuses a margin that is not a plausible distance."""
    from preafford.policy import PolicyConfig

    obj = slab(2)
    x_edge = edge.feature("edge").entry[0]
    state = resting(obj, x=x_edge - obj.extents[0] / 2 - 0.03)
    action = _rear_push(edge, obj, state, (1, 0), 0.03 + 0.3 * obj.extents[0])
    obs = observe(edge, obj, state, 0)
    args = (obs.points, obs.is_object, action.contact, action.displacement)
    inside = 0.2 * obj.extents[0]
    assert push_hazard(*args) == ""
    assert push_hazard(*args, support_margin=inside + 0.03) == "falls"
    assert push_hazard(*args, support_margin=-0.05) == ""
    with pytest.raises(ValueError, match="fall_margin must be a distance in metres"):
        PolicyConfig(fall_margin=float("nan"))
    with pytest.raises(ValueError, match="fall_margin must be a distance in metres"):
        PolicyConfig(fall_margin=5.0)


def test_a_growing_fall_margin_stops_long_pushes_to_the_brink_not_short_ones(edge):
    """The margin grows with the push's length (PolicyConfig.fall_margin_growth, through
    the policy's own screen): the brink push above becomes a fall at a growth that gives
    it a margin 0.01 m wider than where it leaves the centre, while a third of that push
    from the same state stays clear."""
    from preafford.policy import PolicyConfig, PreAffordPolicy

    obj = slab(2)
    x_edge = edge.feature("edge").entry[0]
    state = resting(obj, x=x_edge - obj.extents[0] / 2 - 0.03)
    obs = observe(edge, obj, state, 0)
    inside = 0.2 * obj.extents[0]  # where the brink push leaves the centre
    length = 0.03 + 0.3 * obj.extents[0]
    growth = (inside + 0.01 - SUPPORT_MARGIN) / length
    policy = PreAffordPolicy.load(config=PolicyConfig(fall_margin_growth=growth))
    for push_length, verdict in ((length, "falls"), (length / 3, "")):
        action = _rear_push(edge, obj, state, (1, 0), push_length)
        args = (obs.points, obs.is_object, action.contact, action.displacement)
        assert push_hazard(*args) == ""
        assert push_hazard(*args, support_margin_growth=growth) == verdict
        assert policy.push_hazard(obs, action.contact, action.displacement) == verdict
    with pytest.raises(ValueError, match="fall_margin_growth must be in"):
        PolicyConfig(fall_margin_growth=-0.1)


@pytest.mark.parametrize("seed", [0, 2])
def test_the_turn_check_calls_a_push_along_the_edge_that_turns_the_slab_off_a_fall(edge, seed):
    """A slab at the brink pushed along the edge near its inner end turns, and its
    centroid drifts over the edge: the straight carry passes the push, the turn check
    (PolicyConfig.turn_fall_margin, through the policy's own screen) calls it a fall, and
    in the simulator the slab falls. The same push through its centre stays clear and
    the slab stays on the table."""
    from preafford.policy import PolicyConfig, PreAffordPolicy

    obj = slab(seed)
    x_edge = edge.feature("edge").entry[0]
    state = resting(obj, x=x_edge - 0.03)
    obs = observe(edge, obj, state, 0)
    policy = PreAffordPolicy.load(config=PolicyConfig(turn_fall_margin=SUPPORT_MARGIN))
    for along, length, verdict in ((-0.85, 0.20, "falls"), (0.0, 0.15, "")):
        action = _side_push(obj, state, along * obj.extents[0] / 2, length)
        args = (obs.points, obs.is_object, action.contact, action.displacement)
        assert push_hazard(*args) == ""
        assert push_hazard(*args, turn_margin=SUPPORT_MARGIN) == verdict
        assert policy.push_hazard(obs, action.contact, action.displacement) == verdict
        _, out = push(edge, obj, state, action)
        assert out.flags.fell_off == bool(verdict)
    with pytest.raises(ValueError, match="turn_fall_margin must be None"):
        PolicyConfig(turn_fall_margin=float("inf"))


@pytest.fixture(scope="module")
def wall():
    return make_scene("wall", seed=0, yaw=0.0)


def test_push_that_runs_the_gripper_into_the_ramp_is_caught():
    scene = make_scene("slope", seed=0, yaw=0.0)
    obj = slab(1)
    foot = scene.feature("slope").entry
    state = resting(obj, x=foot[0] - 0.05 - obj.extents[0] / 2)
    # Through the ramp's foot: the fingertips skimming the table meet the rising plank.
    action = _rear_push(scene, obj, state, (1, 0), 0.05 + obj.extents[0] + 0.05)
    hazard, out = _screen_and_run(scene, obj, state, action)
    assert hazard == "path_collides"
    assert out.flags.gripper_collision


def test_push_starting_behind_the_wall_face_is_caught(wall):
    f = wall.feature("wall")
    a = np.asarray(f.approach)
    obj = slab(4)
    # The slab touches the wall; pushing it away from the wall starts the gripper inside.
    centre = np.asarray(f.entry[:2]) - a * (obj.extents[0] / 2 + 0.002)
    state = resting(obj, x=centre[0], y=centre[1])
    action = _rear_push(wall, obj, state, (-a[0], -a[1]), 0.10)
    hazard, out = _screen_and_run(wall, obj, state, action)
    assert hazard == "start_collides"
    assert not out.safe


def test_push_that_presses_the_object_against_the_wall_is_caught(wall):
    """Carried into the wall, the slab stops against its face and stays flat there (the
    state from which every push starts in or runs into the wall, test above)."""
    f = wall.feature("wall")
    a = np.asarray(f.approach)
    obj = slab(3)
    centre = np.asarray(f.entry[:2]) - a * (obj.extents[0] / 2 + 0.06)
    state = resting(obj, x=centre[0], y=centre[1])
    action = _rear_push(wall, obj, state, a, 0.10)
    obs = observe(wall, obj, state, 0)
    args = (obs.points, obs.is_object, action.contact, action.displacement)
    assert push_hazard(*args) == "jams"
    assert push_hazard(*args, jam_check=False) == ""
    _, out = push(wall, obj, state, action)
    front = (np.asarray(out.state_after.position[:2]) - f.entry[:2]) @ a + obj.extents[0] / 2
    assert front == pytest.approx(0.0, abs=0.01)  # against the wall's face
    assert tilt_deg(out.state_after) < 5.0  # flat: it did not tip up


def test_the_jam_margin_keeps_a_push_short_of_the_wall(wall):
    """A push that carries the slab to 0.02 m from the wall's face passes at the default
    margin and ends there; with a 0.04 m margin it is called a jam, and 0.04 m shorter it
    passes again."""
    from preafford.policy import PolicyConfig

    f = wall.feature("wall")
    a = np.asarray(f.approach)
    obj = slab(3)
    centre = np.asarray(f.entry[:2]) - a * (obj.extents[0] / 2 + 0.10)
    state = resting(obj, x=centre[0], y=centre[1])
    obs = observe(wall, obj, state, 0)
    action = _rear_push(wall, obj, state, a, 0.08)
    args = (obs.points, obs.is_object, action.contact, action.displacement)
    assert push_hazard(*args) == ""
    assert push_hazard(*args, jam_margin=0.04) == "jams"
    shorter = _rear_push(wall, obj, state, a, 0.04)
    assert (
        push_hazard(
            obs.points, obs.is_object, shorter.contact, shorter.displacement, jam_margin=0.04
        )
        == ""
    )
    _, out = push(wall, obj, state, action)
    assert out.safe
    front = (np.asarray(out.state_after.position[:2]) - f.entry[:2]) @ a + obj.extents[0] / 2
    assert -0.04 < front < 0.0  # short of the face, closer than the margin
    assert PolicyConfig().jam_margin == 0.0
    with pytest.raises(ValueError, match="jam_margin must be a distance in metres"):
        PolicyConfig(jam_margin=-0.01)


def test_the_jam_margin_catches_a_glancing_push_into_the_wall(wall):
    """A push 60 degrees off the wall's normal meets the wall at a glancing angle, which
    the plain jam check lets pass; the slab slides along the wall and ends against it
    (the dead end of the wall scene, see the test above). With a margin the screen calls
    it a jam; the same push turned away from the wall is no jam."""
    f = wall.feature("wall")
    a = np.asarray(f.approach)
    obj = slab(2)
    centre = np.asarray(f.entry[:2]) - a[:2] * (obj.extents[0] / 2 + 0.03)
    state = resting(obj, x=centre[0], y=centre[1])
    obs = observe(wall, obj, state, 0)
    turn = math.radians(60.0)
    c, s = math.cos(turn), math.sin(turn)
    toward = (a[0] * c - a[1] * s, a[0] * s + a[1] * c)
    action = _rear_push(wall, obj, state, toward, 0.10)
    args = (obs.points, obs.is_object, action.contact, action.displacement)
    assert push_hazard(*args) == ""
    assert push_hazard(*args, jam_margin=0.04) == "jams"
    _, out = push(wall, obj, state, action)
    assert out.safe
    front = (np.asarray(out.state_after.position[:2]) - f.entry[:2]) @ a[:2] + obj.extents[0] / 2
    assert front == pytest.approx(0.0, abs=0.005)  # against the wall's face
    away = _rear_push(wall, obj, state, (-toward[0], -toward[1]), 0.10)
    hazard = push_hazard(
        obs.points, obs.is_object, away.contact, away.displacement, jam_margin=0.04
    )
    assert hazard != "jams"


def _strip_along_the_wall(wall):
    """A phone-sized strip (0.16 x 0.07 x 0.008 m) lying 2 mm from the wall, its long side
    along it; the unit vectors (xy) towards the wall and along it."""
    f = wall.feature("wall")
    a = np.asarray(f.approach)[:2]
    along = np.array([-a[1], a[0]])
    strip = trimesh.creation.box((0.16, 0.07, 0.008))
    obj = object_from_parts([strip], category="phone", name="strip", density=1300.0, hard=True)
    centre = np.asarray(f.entry[:2]) - a * (0.035 + 0.002) - along * 0.05
    half_yaw = math.atan2(along[1], along[0]) / 2
    quat = (math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw))
    return obj, ObjectState((*centre, 0.75 + 0.004), quat), a, along


def test_a_narrow_push_runs_along_the_wall_where_the_wide_palm_cannot(wall):
    """A strip lying against the wall: a push along the wall at its rear end, 2 cm off its
    centre line, runs the wide palm (0.20 m across) into the wall, in the screen and in
    the simulator; the narrow push (the gripper turned a quarter turn) is clear and slides
    the strip 0.10 m along the wall. The wall beside the strip is no jam. The policy's
    screen executes such a push narrow with PolicyConfig.narrow_pushes, and not without."""
    from preafford.policy import PreAffordPolicy, ScoredPush

    obj, state, a, along = _strip_along_the_wall(wall)
    centre = np.asarray(state.position[:2])
    contact = (*(centre - along * 0.08 - a * 0.02), 0.758)
    wide = Push(contact, tuple(along * 0.10))
    narrow = Push(contact, tuple(along * 0.10), narrow=True)
    obs = observe(wall, obj, state, 0)
    args = (obs.points, obs.is_object, contact, wide.displacement)
    assert push_hazard(*args) == "start_collides"
    assert push_hazard(*args, narrow=True) == ""
    _, out = push(wall, obj, state, wide)
    assert out.flags.start_in_collision and not out.safe
    _, out = push(wall, obj, state, narrow)
    assert out.safe and out.contacted
    assert np.asarray(out.object_displacement) @ along == pytest.approx(0.10, abs=0.01)
    assert abs(np.asarray(out.object_displacement) @ a) < 0.01
    assert abs(out.yaw_change) < math.radians(5.0)

    policy = PreAffordPolicy.load()
    for on in (True, False):
        p = ScoredPush(0, contact, wide.displacement, 1.0)
        policy.with_config(narrow_pushes=on).screen_pushes(obs, [p])
        assert p.narrow is on and p.action == (narrow if on else wide)
        assert p.hazard == ("" if on else "start_collides")


def test_a_narrow_push_is_plain_data():
    from preafford.sim import action_from_dict

    action = Push((0.1, 0.2, 0.8), (0.05, 0.0), narrow=True)
    assert action_from_dict(json.loads(json.dumps(action.to_dict()))) == action
    old = {"type": "push", "contact": [0.1, 0.2, 0.8], "displacement": [0.05, 0.0]}
    assert action_from_dict(old) == Push((0.1, 0.2, 0.8), (0.05, 0.0))  # a wide push
    with pytest.raises(ValueError, match="narrow must be True or False"):
        Push((0.1, 0.2, 0.8), (0.05, 0.0), narrow="yes")


def test_a_push_up_the_ramp_is_not_called_a_jam():
    """The ramp's foot rises from the table: the slab rides up it, so the jam check lets
    the push pass (the gripper stops short of the plank)."""
    scene = make_scene("slope", seed=0, yaw=0.0)
    obj = slab(1)
    foot = scene.feature("slope").entry
    state = resting(obj, x=foot[0] - 0.02 - obj.extents[0] / 2)
    action = _rear_push(scene, obj, state, (1, 0), 0.02 + 0.35 * obj.extents[0])
    hazard, out = _screen_and_run(scene, obj, state, action)
    assert hazard == ""
    assert out.safe
    assert out.state_after.position[2] > state.position[2] + 0.01  # up the ramp


def test_a_wall_seen_only_above_the_gripper_is_taken_as_solid_below(wall):
    """The object hides a wall's foot from the camera; what is seen of it higher up still
    stands in the gripper's way (the screen's height-field reading of the scene)."""
    from dataclasses import replace

    f = wall.feature("wall")
    a = np.asarray(f.approach)
    # A wall twice as tall, so that a band of it lies above everything the gripper sweeps.
    boxes = tuple(
        replace(
            b,
            center=(*b.center[:2], b.center[2] + b.half_size[2]),
            half_size=(*b.half_size[:2], 2 * b.half_size[2]),
        )
        if b.role == "wall"
        else b
        for b in wall.boxes
    )
    tall = replace(wall, boxes=boxes)
    obj = slab(4)
    centre = np.asarray(f.entry[:2]) - a * (obj.extents[0] / 2 + 0.002)
    state = resting(obj, x=centre[0], y=centre[1])
    action = _rear_push(tall, obj, state, (-a[0], -a[1]), 0.10)
    obs = observe(tall, obj, state, 0)
    top = tall.table_top + 0.19  # above the palm at the start (0.17 m), approach included
    keep = obs.is_object | (obs.points[:, 2] > top)
    assert (~obs.is_object & keep).sum() > 10  # the wall's upper band is seen
    hazard = push_hazard(obs.points[keep], obs.is_object[keep], action.contact, action.displacement)
    assert hazard == "start_collides"
    _, out = push(tall, obj, state, action)
    assert not out.safe


@pytest.fixture(scope="module")
def slot():
    return make_scene("slot", seed=0, yaw=0.0)


def _box(length: float, width: float, name: str):
    import trimesh

    from preafford.geometry.objects import object_from_parts

    parts = [trimesh.creation.box((length, width, 0.008))]
    return object_from_parts(parts, category="phone", name=name, density=2300.0, hard=True)


def _across_the_lip(slot, obj, past: float):
    """A state 0.03 m before the slot's near lip and a push across it that carries the
    object's centre ``past`` metres beyond the lip."""
    lip = slot.feature("slot").entry[0]
    state = resting(obj, x=lip - 0.03 - obj.extents[0] / 2)
    length = 0.03 + obj.extents[0] / 2 + past
    return state, _rear_push(slot, obj, state, (1, 0), length)


def test_push_that_drops_a_short_object_into_the_slot_is_caught(slot):
    """The slot (0.17 m wide here) swallows a phone-sized box carried over it; the fall
    check's convex hull spans the slot from lip to lip, so only the level check sees it."""
    obj = _box(0.13, 0.07, "short")
    state, action = _across_the_lip(slot, obj, past=0.07)
    obs = observe(slot, obj, state, 0)
    args = (obs.points, obs.is_object, action.contact, action.displacement)
    assert push_hazard(*args) == "drops"
    assert push_hazard(*args, drop_check=False) == ""
    _, out = push(slot, obj, state, action)
    assert out.state_after.position[2] < state.position[2] - 0.05  # in the slot


def test_an_object_sunk_in_the_slot_is_stranded_and_one_before_it_is_not(slot):
    """Dropped into the slot (the push above), no probe push is clear from any view:
    the state the relay's strand check (RelayConfig.strand_check) rewards as unsafe."""
    obj = _box(0.13, 0.07, "short")
    state, action = _across_the_lip(slot, obj, past=0.07)
    before = observe(slot, obj, state, 0)
    assert not stranded(before.points, before.is_object)
    _, out = push(slot, obj, state, action)
    for seed in range(3):
        sunk = observe(slot, obj, out.state_after, seed)
        assert stranded(sunk.points, sunk.is_object)
    probes = probe_pushes(sunk.object_points.astype(np.float64))
    assert len(probes) == 96  # 16 directions x 2 lengths x 3 contacts
    turns = {round(math.atan2(d[1], d[0]) / (math.pi / 8)) % 16 for _, d in probes}
    assert turns == set(range(16))
    with pytest.raises(ValueError, match="object points"):
        stranded(sunk.points, np.zeros(len(sunk.points), bool))


def test_object_that_bridges_the_slot_is_not_called_a_drop(slot):
    """A box long enough to reach the far lip before its centre passes the near one (half
    its length longer than the slot is wide), carried to the slot's middle, rests on both
    lips."""
    width = slot.feature("slot").region.half_size[0] * 2
    obj = _box(2 * width + 0.06, 0.12, "long")
    state, action = _across_the_lip(slot, obj, past=width / 2)
    hazard, out = _screen_and_run(slot, obj, state, action)
    assert hazard == ""
    assert out.safe
    assert out.state_after.position[2] == pytest.approx(state.position[2], abs=0.01)


def test_box_that_tips_in_on_the_way_across_is_a_drop(slot):
    """Longer than the slot is wide but not twice: its front end still hangs over the slot
    when its centre passes the near lip, so it tips in on the way to a bridging pose."""
    width = slot.feature("slot").region.half_size[0] * 2
    obj = _box(width + 0.12, 0.12, "medium")
    state, action = _across_the_lip(slot, obj, past=width / 2)
    hazard, out = _screen_and_run(slot, obj, state, action)
    assert hazard == "drops"
    assert out.state_after.position[2] < state.position[2] - 0.015  # tipped into the slot


def test_camera_sees_through_the_slot_but_not_the_table_or_under_the_object(slot):
    """seen_through: rays through points over the slot's middle meet its floor far behind
    them; rays through table points meet the table there; under the object nothing is
    seen (the object hides it), which is no evidence either way."""
    from preafford.sim.screen import seen_through

    f = slot.feature("slot")
    lip, width = f.entry[0], f.region.half_size[0] * 2
    obj = _box(0.13, 0.07, "short")
    state = resting(obj, x=lip - 0.15)
    ys = np.linspace(-0.3, 0.3, 31)
    for view in range(3):
        obs = observe(slot, obj, state, view)
        scene = obs.points[~obs.is_object]
        table_z = float(np.median(scene[np.abs(scene[:, 0] - (lip - 0.05)) < 0.02, 2]))

        def across(x: float, ys=ys, z=table_z) -> np.ndarray:
            return np.column_stack([np.full_like(ys, x), ys, np.full_like(ys, z)])

        cam = obs.camera_position
        assert seen_through(scene, cam, across(lip + width / 2)).mean() > 0.9
        assert not seen_through(scene, cam, across(lip - 0.05)).any()
        under = np.array([[state.position[0], state.position[1], table_z]])
        assert not seen_through(scene, cam, under).any()


def test_the_lip_hides_the_floor_beside_it_and_the_camera_sees_the_drop(slot):
    """The slot's lip hides the part of its floor next to it, so the nearest seen scene
    point there is the lip's top: read by it, a box 1.8 times as long as the slot is wide,
    pushed until its centre is over the lip, is held by support that is not there and
    passes. Read with the camera, the rays through that part of its path meet the floor
    far behind, and it is a drop, as the simulator shows: the box tips into the slot."""
    width = slot.feature("slot").region.half_size[0] * 2
    obj = _box(1.8 * width, 0.12, "medium")
    state, action = _across_the_lip(slot, obj, past=0.0)
    obs = observe(slot, obj, state, 1)
    args = (obs.points, obs.is_object, action.contact, action.displacement)
    assert push_hazard(*args) == ""
    assert push_hazard(*args, camera=obs.camera_position) == "drops"
    # The policy's screen reads with its observation's camera where the option is on.
    from preafford.policy import PreAffordPolicy

    policy = PreAffordPolicy.load()
    assert not policy.config.drop_see_through  # measured and not adopted (README)
    assert policy.push_hazard(obs, action.contact, action.displacement) == ""
    seeing = policy.with_config(drop_see_through=True)
    assert seeing.push_hazard(obs, action.contact, action.displacement) == "drops"
    _, out = push(slot, obj, state, action)
    assert out.state_after.position[2] < state.position[2] - 0.015  # tipped into the slot


def test_short_push_before_the_lip_is_not_called_a_drop(slot):
    """A short object pushed to just short of the lip stays on the table; the pit seen
    beside it does not make every push near the slot a drop."""
    obj = _box(0.13, 0.07, "short")
    state, action = _across_the_lip(slot, obj, past=-0.045 - obj.extents[0] / 2)
    hazard, out = _screen_and_run(slot, obj, state, action)
    assert hazard == ""
    assert out.safe
    assert out.state_after.position[2] == pytest.approx(state.position[2], abs=0.01)


def test_object_resting_over_the_lip_can_be_pushed_back_but_not_further(slot):
    """A box already hanging 0.045 m over the slot's lip rests there: the drop check takes
    that pose as supported, so pushing it back is clear (before, every push of an object
    resting within the margin of the lip read as a drop, away from the slot too, and the
    closed loop gave up), while pushing it on still drops it in."""
    obj = _box(0.13, 0.07, "short")
    lip = slot.feature("slot").entry[0]
    state = resting(obj, x=lip - 0.02)
    back = _rear_push(slot, obj, state, (-1, 0), 0.10)
    hazard, out = _screen_and_run(slot, obj, state, back)
    assert hazard == ""
    assert out.safe
    assert out.state_after.position[2] == pytest.approx(state.position[2], abs=0.01)
    on = _rear_push(slot, obj, state, (1, 0), 0.06)
    hazard, out = _screen_and_run(slot, obj, state, on)
    assert hazard == "drops"
    assert out.state_after.position[2] < state.position[2] - 0.05


def test_object_covering_a_table_corner_can_be_pushed_back_but_not_off(edge):
    """A plate over a table corner hides the table under it, so its resting centroid reads
    outside the support seen around it; the fall check takes the resting pose as
    supported: a push back onto the table is clear, one over the corner is a fall."""
    from preafford.sim.screen import beyond_support

    table = next(b for b in edge.boxes if b.role == "table")
    corner = np.asarray(table.center[:2]) + np.asarray(table.half_size[:2])
    obj = _box(0.25, 0.25, "plate")
    state = resting(obj, x=corner[0] - 0.08, y=corner[1] - 0.08)
    obs = observe(edge, obj, state, 0)
    held = obs.points[obs.is_object]
    centre = held[:, :2].mean(axis=0)
    scene = obs.points[~obs.is_object]
    assert beyond_support(scene, held[:, 2].min(), centre, centre) > 0.0
    hazard, out = _screen_and_run(edge, obj, state, _rear_push(edge, obj, state, (-1, 0), 0.06))
    assert hazard == ""
    assert out.safe
    hazard, out = _screen_and_run(edge, obj, state, _rear_push(edge, obj, state, (1, 1), 0.15))
    assert hazard == "falls"
    assert out.flags.fell_off


def test_the_drop_margin_moves_the_verdict_on_the_same_push(slot):
    """A short box carried to 0.03 m short of the lip is a drop at the default margin
    (0.04 m: the policy's pushes 0.02-0.03 m short tipped in) and clear at 0.02 m;
    PolicyConfig refuses a margin that is not a plausible distance."""
    from preafford.policy import PolicyConfig
    from preafford.sim.screen import DROP_MARGIN

    obj = _box(0.13, 0.07, "short")
    state, action = _across_the_lip(slot, obj, past=-0.03)
    obs = observe(slot, obj, state, 0)
    args = (obs.points, obs.is_object, action.contact, action.displacement)
    assert DROP_MARGIN == pytest.approx(0.04)
    assert push_hazard(*args) == "drops"
    assert push_hazard(*args, drop_margin=0.02) == ""
    assert PolicyConfig().drop_margin == DROP_MARGIN
    with pytest.raises(ValueError, match="drop_margin must be a distance in metres"):
        PolicyConfig(drop_margin=float("inf"))


def test_solid_below_copies_each_point_down_to_the_floor():
    from preafford.sim.screen import solid_below

    pts = np.array([[0.0, 0.0, 0.10], [0.5, 0.0, 0.035], [1.0, 0.0, -0.2]])
    out = solid_below(pts, floor=0.0, step=0.02)
    assert np.array_equal(out[:3], pts)  # the seen points first, unchanged
    col = out[3:][out[3:, 0] == 0.0][:, 2]
    assert np.allclose(np.sort(col), [0.0, 0.02, 0.04, 0.06, 0.08])
    assert np.allclose(np.sort(out[3:][out[3:, 0] == 0.5][:, 2]), [0.0, 0.015])
    assert not np.any(out[3:, 0] == 1.0)  # below the floor: nothing to fill


def test_screen_rejects_degenerate_input():
    pts = np.zeros((4, 3))
    with pytest.raises(ValueError, match="object points"):
        push_hazard(pts, np.zeros(4, bool), (0, 0, 0), (0.1, 0.0))
    with pytest.raises(ValueError, match="non-zero displacement"):
        push_hazard(pts, np.ones(4, bool), (0, 0, 0), (0.0, 0.0))
    with pytest.raises(ValueError, match="non-zero displacement"):
        push_hazard(pts, np.ones(4, bool), (0, 0, 0), (math.nan, 0.0))
    assert {"falls", "drops", "jams"} <= set(HAZARDS)


def test_swept_columns_counts_the_columns_dense_points_down_them_would_hit():
    """swept_columns is exact: each column taken as points every 1 mm down from its top
    gives the same verdict under swept_hits, on random poses and columns."""
    from scipy.spatial.transform import Rotation

    from preafford.config import DEFAULT_SIM
    from preafford.sim.gripper import swept_columns, swept_hits
    from preafford.sim.screen import solid_below

    rng = np.random.default_rng(0)
    tops = np.c_[rng.uniform(-0.2, 0.2, (300, 2)), rng.uniform(-0.1, 0.02, 300)]
    rot = Rotation.random(120, random_state=1).as_matrix()
    origins = np.tile([0.0, 0.0, 0.03], (120, 1))
    exact = swept_columns(DEFAULT_SIM.gripper, tops, rot, origins, 0.11)
    dense = swept_hits(DEFAULT_SIM.gripper, solid_below(tops, -0.5, step=0.001), rot, origins, 0.11)
    assert np.array_equal(exact > 0, dense > 0)
    assert 0 < (exact > 0).sum() < len(exact)  # both verdicts occur


def test_swept_columns_end_at_their_floors():
    """A column with a floor is the same as dense points down to that floor only."""
    from scipy.spatial.transform import Rotation

    from preafford.config import DEFAULT_SIM
    from preafford.sim.gripper import swept_columns, swept_hits

    rng = np.random.default_rng(4)
    tops = np.c_[rng.uniform(-0.2, 0.2, (300, 2)), rng.uniform(-0.1, 0.1, 300)]
    floors = tops[:, 2] - rng.uniform(0.0, 0.15, 300)
    rot = Rotation.random(120, random_state=5).as_matrix()
    origins = np.tile([0.0, 0.0, 0.03], (120, 1))
    exact = swept_columns(DEFAULT_SIM.gripper, tops, rot, origins, 0.11, floors=floors)
    steps = [np.arange(t[2], f - 1e-9, -0.001) for t, f in zip(tops, floors, strict=True)]
    dense = np.vstack(
        [np.c_[np.tile(t[:2], (len(z), 1)), z] for t, z in zip(tops, steps, strict=True)]
    )
    assert np.array_equal(exact > 0, swept_hits(DEFAULT_SIM.gripper, dense, rot, origins, 0.11) > 0)
    endless = swept_columns(DEFAULT_SIM.gripper, tops, rot, origins, 0.11)
    assert exact.sum() < endless.sum()  # the floors take columns out of the way


def _grid(x, y, z) -> np.ndarray:
    """Points on a grid over the given coordinate ranges (arrays or scalars)."""
    return np.stack(np.meshgrid(x, y, z, indexing="ij"), -1).reshape(-1, 3)


def test_the_grasp_check_reads_the_seen_object_as_solid_down_to_its_local_floor():
    """A 0.10 m block seen from above and from one side, its face towards the gripper
    hidden: a side grasp at its top edge, closing vertically, runs the lower finger into
    that face (the caps' failed grasps). The seen points alone pass it; the object's
    columns flag it. The raised end of a tilted slab stands on no column down to its low
    end: a grasp under it stays clear."""
    from preafford.sim.screen import grasp_hits
    from preafford.sim.state import grasp_euler

    side = grasp_euler((1.0, 0.0, 0.0), (0.0, 0.0, 1.0))  # along +x, closing vertically
    steps = np.arange(0.0, 0.1201, 0.005)
    top = _grid(steps, np.arange(-0.06, 0.0601, 0.005), 0.10)
    seen_side = _grid(steps, -0.06, np.arange(0.0, 0.1001, 0.005))  # the -y face
    table = _grid(np.arange(-0.25, 0.3, 0.01), np.arange(-0.25, 0.25, 0.01), 0.0)
    table = table[~((table[:, 0] > -0.01) & (np.abs(table[:, 1]) < 0.07))]
    contact = np.array([[0.005, 0.0, 0.10]])
    pts = np.vstack([contact, top, seen_side, table])
    is_object = np.r_[np.ones(1 + len(top) + len(seen_side), bool), np.zeros(len(table), bool)]
    euler = np.array([[side]])
    assert not grasp_hits(pts, [0], euler, is_object=is_object)[0, 0]
    assert grasp_hits(pts, [0], euler, is_object=is_object, object_floor_radius=0.08)[0, 0]

    # A slab 0.3 m long tilted 20 degrees, its low end on the table, grasped at the
    # raised end from beyond it (approach -x): under that end is air.
    x = np.arange(0.0, 0.3001, 0.005)
    slab = _grid(x, np.arange(-0.05, 0.0501, 0.005), 0.0)
    slab[:, 2] = slab[:, 0] * math.tan(math.radians(20.0))
    end = np.array([[0.295, 0.0, 0.295 * math.tan(math.radians(20.0))]])
    pts = np.vstack([end, slab])
    euler = np.array([[grasp_euler((-1.0, 0.0, 0.0), (0.0, 0.0, 1.0))]])
    slab_only = np.ones(len(pts), bool)
    assert not grasp_hits(pts, [0], euler, is_object=slab_only, object_floor_radius=0.08)[0, 0]


def test_a_side_grasp_into_the_caps_hidden_face_is_flagged_with_the_object_read_solid():
    """A cap seen from its camera's side, grasped at the crown's far rim from beyond it,
    closing vertically: the lower finger runs into the crown's face the camera does not
    see, and in the simulator the approach shoves the cap away before the fingers close
    (it is not lifted at all). The solid check passes the grasp; the object's columns
    (PolicyConfig.object_floor_radius) flag it, and the policy scores it 0."""
    from preafford.geometry.objects import make_object
    from preafford.policy import PolicyConfig, PreAffordPolicy
    from preafford.sim.primitives import grasp, place
    from preafford.sim.screen import grasp_hits
    from preafford.sim.state import Grasp, grasp_euler

    scene = make_scene("edge", seed=0, yaw=0.0)
    cap = make_object("hat", 4)
    state = place(scene, cap, seed=4)
    obs = observe(scene, cap, state, 0)
    pts, is_object = obs.points, obs.is_object
    body = pts[is_object]
    towards_camera = obs.camera_position[:2] - body[:, :2].mean(0)
    u = towards_camera / np.linalg.norm(towards_camera)
    crown_top = np.flatnonzero(is_object & (pts[:, 2] > body[:, 2].max() - 0.015))
    i = int(crown_top[np.argmin(pts[crown_top, :2] @ u)])  # the rim far from the camera
    euler = grasp_euler((u[0], u[1], 0.0), (0.0, 0.0, 1.0))

    outcome = grasp(scene, cap, state, Grasp(tuple(pts[i]), euler))
    shoved = np.subtract(outcome.state_after.position[:2], state.position[:2])
    assert outcome.cause == "no_lift" and outcome.lift < 0.01
    assert np.linalg.norm(shoved) > 0.03 and not outcome.approach_blocked

    e = np.array([[euler]])
    assert not grasp_hits(pts, [i], e, is_object=is_object)[0, 0]
    assert grasp_hits(pts, [i], e, is_object=is_object, object_floor_radius=0.08)[0, 0]
    policy = PreAffordPolicy.load(config=PolicyConfig(solid_check=True, object_floor_radius=0.08))
    assert policy.score_grasps(obs, [i], e)[0, 0] == 0.0
    with pytest.raises(ValueError, match="object_floor_radius must be None"):
        PolicyConfig(solid_check=True, object_floor_radius=0.0)
    with pytest.raises(ValueError, match="set collision_check=True and solid_check=True"):
        PolicyConfig(object_floor_radius=0.08)


def _top_grasp_points(scene_points):
    """A small object's top at the origin (the contact, index 0) and ``scene_points``."""
    obj = np.array([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [-0.01, -0.01, 0.0]])
    pts = np.vstack([obj, np.asarray(scene_points, float)])
    return pts, np.r_[np.ones(len(obj), bool), np.zeros(len(scene_points), bool)]


@pytest.mark.parametrize(
    "scene_points, flagged",
    [
        # Lips 0.02 m above the contact, 0.07 m out along the closing axis: the palm passes
        # above them at the contact pose and meets them during the 0.03 m dive.
        ([[0.0, 0.07, 0.02], [0.0, -0.07, 0.02]], True),
        # ... 0.01 m below it: the dived palm stays above them, the fingers beside them.
        ([[0.0, 0.07, -0.01], [0.0, -0.07, -0.01]], False),
        # A surface seen high above the whole sweep: solid below it, through the gripper.
        ([[0.0, 0.05, 0.23]], True),
        # ... beside the gripper: its column misses it.
        ([[0.0, 0.15, 0.23]], False),
    ],
)
def test_the_grasp_check_with_the_scene_sweeps_the_dive_and_reads_columns(scene_points, flagged):
    from preafford.sim.screen import grasp_hits
    from preafford.sim.state import grasp_euler

    pts, is_object = _top_grasp_points(scene_points)
    euler = np.array([[grasp_euler((0.0, 0.0, -1.0), (0.0, 1.0, 0.0))]])
    assert grasp_hits(pts, [0], euler)[0, 0] == 0  # the plain check sees nothing
    assert (grasp_hits(pts, [0], euler, is_object=is_object)[0, 0] > 0) == flagged


def test_the_grasp_check_gives_the_verdict_of_every_point():
    """grasp_hits meets a sparse share of the points first: its verdicts equal those of
    swept_hits and swept_columns over all points near each contact, both ways."""
    from scipy.spatial.transform import Rotation

    from preafford.config import DEFAULT_SIM as cfg
    from preafford.sim.gripper import swept_columns, swept_hits
    from preafford.sim.screen import GRASP_CHECK_RADIUS, grasp_hits
    from preafford.sim.state import grasp_euler

    rng = np.random.default_rng(3)
    table = np.c_[rng.uniform(-0.3, 0.3, (1500, 2)), np.zeros(1500)]
    block = np.c_[rng.uniform(-0.04, 0.04, (400, 2)), rng.uniform(0.0, 0.08, 400)]
    pts, is_object = np.vstack([block, table]), np.r_[np.ones(400, bool), np.zeros(1500, bool)]
    contacts = np.argsort(-block[:, 2])[:6]  # on its top
    # Approaches from above, tilted up to ~70 degrees: some clear the table, some not.
    tilt, (yaw, roll) = rng.uniform(0, 1.2, 240), rng.uniform(-np.pi, np.pi, (2, 240))
    approach = np.c_[np.sin(tilt) * np.cos(yaw), np.sin(tilt) * np.sin(yaw), -np.cos(tilt)]
    across = np.cross(approach, np.c_[np.cos(roll), np.sin(roll), np.zeros(240)])
    across /= np.linalg.norm(across, axis=1, keepdims=True)
    euler = np.array([grasp_euler(a, c) for a, c in zip(approach, across, strict=True)]).reshape(
        6, 40, 3
    )
    back, dive = cfg.grasp.pregrasp_distance, cfg.grasp.dive
    for solid in (None, is_object):
        got = grasp_hits(pts, contacts, euler, is_object=solid)
        for j, i in enumerate(contacts):
            rot = Rotation.from_euler("xyz", euler[j]).as_matrix()
            origins = np.tile(pts[i], (40, 1))
            near = np.linalg.norm(pts - pts[i], axis=1) < GRASP_CHECK_RADIUS
            want = swept_hits(cfg.gripper, pts[near], rot, origins, back) > 0
            if solid is not None:
                dived = origins + rot[:, :, 2] * dive
                cols = pts[near & ~is_object]
                want |= swept_columns(cfg.gripper, cols, rot, dived, back + dive) > 0
            assert np.array_equal(got[j], want)
        assert 0.05 < got.mean() < 0.95  # both verdicts occur
