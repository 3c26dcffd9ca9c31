"""Physics outcomes of the primitives on a tablet-like slab (independent of the categories)."""

import json
import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from preafford.config import DEFAULT_SIM, PhysicsConfig, SimConfig
from preafford.geometry import make_scene
from preafford.geometry.objects import object_from_parts
from preafford.sim import Grasp, ObjectState, Push, grasp, place, push
from preafford.sim.sampling import axis_grasps


def slab(seed: int = 0):
    """A tablet-like slab with seeded proportions (0.20-0.28 x 0.14-0.19 x 6-10 mm)."""
    rng = np.random.default_rng(seed)
    dims = (rng.uniform(0.20, 0.28), rng.uniform(0.14, 0.19), rng.uniform(0.006, 0.010))
    return object_from_parts(
        [trimesh.creation.box(dims)],
        category="tablet",
        name=f"slab{seed}",
        density=1300.0,
        hard=True,
    )


def tilt_deg(state: ObjectState) -> float:
    up = Rotation.from_quat(np.roll(state.quat, -1)).apply([0.0, 0.0, 1.0])
    return math.degrees(math.acos(np.clip(abs(up[2]), -1.0, 1.0)))


def best_axis_grasp(scene, obj, state) -> bool:
    return any(grasp(scene, obj, state, g).success for g in axis_grasps(obj, state))


@pytest.fixture(scope="module")
def edge_scene():
    return make_scene("edge", seed=0, yaw=0.0)


@pytest.fixture(scope="module")
def tablet():
    return slab(0)


def resting(obj, x=0.0, y=0.0):
    return ObjectState((x, y, 0.75 + obj.extents[2] / 2))


def test_central_push_moves_the_object_by_the_displacement(edge_scene, tablet):
    state = resting(tablet)
    rear = (-tablet.extents[0] / 2, 0.0, 0.75 + tablet.extents[2])
    after, out = push(edge_scene, tablet, state, Push(rear, (0.10, 0.0)))
    moved = np.linalg.norm(np.asarray(out.object_displacement))
    assert moved == pytest.approx(0.10, abs=0.01)
    assert out.contacted and out.safe
    assert math.degrees(out.rotation) < 2.0
    assert out.gripper_object_displacement < 0.01
    # The trajectory is sampled at ~30 Hz for animation.
    t = np.asarray(out.trajectory.t)
    assert len(t) > 30 and np.median(np.diff(t)) == pytest.approx(1 / 30, abs=0.005)


def test_flat_slab_in_the_open_cannot_be_grasped(edge_scene, tablet):
    state = resting(tablet)
    top = (0.0, 0.0, 0.75 + tablet.extents[2])
    out = grasp(edge_scene, tablet, state, Grasp(top, (math.pi, 0.0, 0.0)))
    assert not out.success
    # The chamfered fingertips slide over the slab: it is not lifted.
    assert out.cause == "no_lift" and out.lift < 0.01, out.reason
    assert not best_axis_grasp(edge_scene, tablet, state)


def test_success_is_the_papers_lift_and_turn_and_the_origin_shift_an_option():
    """A keyboard gripped at its overhang on a slope rises 12 cm and turns 6 degrees in the
    hand, carrying its origin 2.6 cm round the pads: a success by the paper's two criteria
    (the default), "slipped" only with GraspConfig.max_slip 0.02 (a default pipeline's
    grasp trial, replayed)."""
    from preafford.config import labelling_sim
    from preafford.geometry import make_object

    scene, obj = make_scene("slope", 13), make_object("keyboard", 3)
    state = ObjectState((0.57876, 0.06607, 0.78392), (0.99017, -0.12735, 0.01413, 0.05608))
    action = Grasp((0.75940, 0.05304, 0.78889), (1.57172, -0.22076, -1.35173))
    out = grasp(scene, obj, state, action)
    assert out.success, out.reason
    assert out.lift > DEFAULT_SIM.grasp.theta_v and out.rotation < DEFAULT_SIM.grasp.theta_r
    assert out.slip > 0.02
    held = grasp(scene, obj, state, action, labelling_sim(0.02))
    assert not held.success and held.cause == "slipped", held.reason
    with pytest.raises(ValueError, match="max_slip"):
        replace(DEFAULT_SIM.grasp, max_slip=-0.01)


def test_push_off_the_edge_is_flagged(edge_scene, tablet):
    state = resting(tablet)
    rear = (-tablet.extents[0] / 2, 0.0, 0.75 + tablet.extents[2])
    _, out = push(edge_scene, tablet, state, Push(rear, (0.48, 0.0)))
    assert out.flags.fell_off
    assert not out.safe


def test_an_object_flung_beside_the_scene_is_flagged_as_fallen(edge_scene, tablet):
    """An object still in flight when settling ends, above every support but beside the
    scene (measured once after a learned pivot: 7 m away at 1.7 m height, which then
    failed the next observation), counts as fallen off; one resting on the table not."""
    from preafford.sim.primitives import _fell_off
    from preafford.sim.world import World, off_scene

    state = resting(tablet)
    margin = DEFAULT_SIM.fell_off_margin
    assert not off_scene(edge_scene, state.position, margin)
    assert off_scene(edge_scene, (7.4, 1.4, 1.7), margin)
    assert not _fell_off(World(edge_scene, tablet, state), edge_scene, DEFAULT_SIM)
    flung = replace(state, position=(7.4, 1.4, 1.7))
    assert _fell_off(World(edge_scene, tablet, flung), edge_scene, DEFAULT_SIM)


def test_gripper_hitting_the_ramp_is_flagged():
    scene = make_scene("slope", seed=0, yaw=0.0)
    obj = slab(1)
    foot = scene.feature("slope").entry
    state = resting(obj, x=foot[0] - 0.05 - obj.extents[0] / 2)
    rear = (state.position[0] - obj.extents[0] / 2, 0.0, state.position[2])
    _, out = push(scene, obj, state, Push(rear, (0.05 + obj.extents[0] + 0.05, 0.0)))
    assert out.flags.gripper_collision
    assert out.flags.max_env_force > 30.0


def test_start_pose_in_collision_is_flagged_and_nothing_moves(edge_scene, tablet):
    state = resting(tablet)
    # An end grasp closing across the thickness puts the lower finger inside the table.
    out = grasp(edge_scene, tablet, state, axis_grasps(tablet, state)[1])
    assert out.flags.start_in_collision
    assert not out.success and out.cause == "pose_collides"
    assert np.allclose(out.state_after.position, state.position, atol=1e-4)


def test_blow_up_is_reported_and_never_a_success(edge_scene, tablet):
    # A speed limit below any real motion makes every moving step count as a blow-up.
    cfg = SimConfig(physics=replace(PhysicsConfig(), max_linear_speed=1e-3))
    state = resting(tablet)
    grasps = axis_grasps(tablet, state)
    out = grasp(edge_scene, tablet, state, grasps[0], cfg=cfg)
    assert out.flags.blew_up or out.flags.start_in_collision
    assert not out.success and out.cause in ("blew_up", "pose_collides")


@pytest.mark.parametrize(
    "action, message",
    [
        (lambda c: Push((math.nan, 0.0, 0.75), (0.1, 0.0)), "finite"),
        (lambda c: Push(c, (5.0, 0.0)), "exceeds the limit"),
        (lambda c: Push(c, (0.0, 0.0)), "zero"),
        (lambda c: Push((0.4, 0.4, 0.9), (0.1, 0.0)), "from the object's surface"),
        (lambda c: Grasp((0.0, 0.0, 1.5), (math.pi, 0.0, 0.0)), "from the object's surface"),
        (lambda c: Grasp(c, (math.inf, 0.0, 0.0)), "finite"),
    ],
)
def test_invalid_actions_raise_with_a_reason(edge_scene, tablet, action, message):
    state = resting(tablet)
    top = (0.0, 0.0, 0.75 + tablet.extents[2])
    with pytest.raises(ValueError, match=message):
        a = action(top)
        (push if isinstance(a, Push) else grasp)(edge_scene, tablet, state, a)


def test_state_penetrating_the_table_is_rejected(edge_scene, tablet):
    with pytest.raises(
        ValueError, match=r"penetrates the scene by [\d.]+ mm \([\d.]+ mm before a [\d.]+ mm lift\)"
    ):
        push(edge_scene, tablet, ObjectState((0.0, 0.0, 0.74)), Push((0.0, 0.0, 0.745), (0.1, 0.0)))


def test_a_state_at_rest_that_physx_first_reads_as_penetrating_is_kept():
    # A state an evaluation push left at rest (seed 33, multi scene 6325): a switch's base
    # plate lying at the wall's end. On a fresh world's first step PhysX reads it 714 mm
    # into the wall and throws it 0.7 m; 0.1 mm higher it reads clear.
    from preafford.geometry import EVAL_SHAPE_OFFSET, make_object
    from preafford.sim.primitives import MAX_START_PENETRATION, _check_state
    from preafford.sim.world import World

    scene, obj = make_scene("multi", 6325), make_object("switch", EVAL_SHAPE_OFFSET + 33000)
    state = ObjectState(
        (-0.48310938477516174, 0.24610060453414917, 0.7545550465583801),
        (0.3146488661756321, -1.0632690267638715e-08, -1.854277795158831e-08, 0.9492081389318091),
    )
    raw = World(scene, obj, state)
    raw.step()
    assert raw.contacts().max_penetration_object_env > MAX_START_PENETRATION, (
        "this state no longer meets the spurious first contact: pick another"
    )
    world = World(scene, obj, state)
    _check_state(world, state)
    assert np.linalg.norm(world.object_entity.pose.p - np.array(state.position)) < 1e-3
    # A push from it runs (it raised before) and does not throw the object.
    contact = world.object_entity.pose.p + np.array([0.0, 0.0, 0.002])
    after, outcome = push(scene, obj, state, Push(tuple(contact), (0.0, -0.05)))
    assert not outcome.flags.blew_up
    assert np.linalg.norm(np.array(after.position) - np.array(state.position)) < 0.2


_SUBPROCESS = """
import json, sys
sys.path.insert(0, {root!r})
from tests.test_sim import slab, resting
from preafford.geometry import make_scene
from preafford.sim import Push, push
obj = slab(0)
state = resting(obj)
_, out = push(make_scene("edge", 0, yaw=0.0), obj, state,
              Push((-obj.extents[0] / 2, 0.01, 0.755), (0.12, 0.03)))
print(json.dumps(out.trajectory.object))
"""


def test_same_inputs_bit_identical_in_two_processes():
    import pathlib

    root = str(pathlib.Path(__file__).resolve().parents[1])
    runs = [
        subprocess.run(
            [sys.executable, "-c", _SUBPROCESS.format(root=root)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        for _ in range(2)
    ]
    assert runs[0] == runs[1]
    assert len(json.loads(runs[0])) > 10


def _feature_trial(name: str, seed: int) -> tuple[bool, bool]:
    """Scripted push of a slab into ``name``'s feature; (graspable before, after)."""
    scene = make_scene(name, seed)
    f = scene.feature(name)
    obj = slab(seed)
    a = np.asarray(f.approach)
    heading = math.atan2(a[1], a[0]) + np.random.default_rng(seed).normal(0.0, 0.15)
    state = place(scene, obj, seed=seed, near=name, distance=(0.02, 0.08), yaw=heading, max_tilt=0)
    verts = Rotation.from_quat(np.roll(state.quat, -1)).apply(obj.vertices) + state.position
    along = (verts[:, :2] - np.asarray(f.entry[:2])) @ a
    length = obj.extents.max()
    push_len = {
        "edge": -along.max() + 0.4 * length,  # ~40 % overhang
        "slot": -along.max() + 0.6 * length,  # the leading part drops into the slot
        "slope": -along.min() - 0.006,  # trailing end stops just before the ramp's foot
        "wall": -along.max() + 0.10,  # pressed against the wall
    }[name]
    c = state.position
    after, out = push(
        scene, obj, state, Push((c[0], c[1], c[2] + obj.extents[2] / 2), tuple(a * push_len))
    )
    return (
        best_axis_grasp(scene, obj, state),
        (out.safe and best_axis_grasp(scene, obj, after)),
        after,
    )


@pytest.mark.slow
@pytest.mark.parametrize("name", ["edge", "slot", "slope"])
def test_scripted_push_into_a_feature_makes_a_slab_graspable(name):
    trials = [_feature_trial(name, seed) for seed in range(10)]
    assert not any(before for before, _, _ in trials)
    assert sum(after for _, after, _ in trials) >= 8


@pytest.mark.slow
def test_wall_push_leaves_the_slab_flat_and_ungraspable():
    """What the wall really does (notes/sapien.md): a horizontal push never tilts a flat
    object against it, so it stays ungraspable."""
    trials = [_feature_trial("wall", seed) for seed in range(5)]
    assert all(tilt_deg(after) < 2.0 for _, _, after in trials)
    assert not any(after for _, after, _ in trials)


def test_swept_gripper_volume_sees_a_table_under_the_fingertips():
    from preafford.config import DEFAULT_SIM
    from preafford.sim.gripper import swept_hits

    cfg = DEFAULT_SIM.gripper
    g = np.mgrid[-0.2:0.2:0.005, -0.2:0.2:0.005].reshape(2, -1).T
    table = np.column_stack([g, np.zeros(len(g))])  # a plane of points at z = 0
    down = Rotation.from_euler("xyz", [math.pi, 0.0, 0.3]).as_matrix()[None]  # top-down
    # The fingertips reach tip_z ahead of the grasp origin (here: below it).
    low = swept_hits(cfg, table, down, np.array([[0.0, 0.0, cfg.tip_z - 0.005]]), 0.08)
    high = swept_hits(cfg, table, down, np.array([[0.0, 0.0, cfg.tip_z + 0.005]]), 0.08)
    assert low[0] > 0 and high[0] == 0
    # Between the open fingers there is room: points there are no collision.
    gap = np.array([[0.0, 0.0, 0.0], [0.0, cfg.max_opening / 2 - 0.005, 0.0]])
    side = Rotation.from_euler("xyz", [math.pi, 0.0, 0.0]).as_matrix()[None]
    assert swept_hits(cfg, gap, side, np.zeros((1, 3)), 0.08)[0] == 0
    # Approaching from above sweeps the palm through what lies above the grasp.
    above = np.array([[0.0, 0.0, cfg.finger_length - cfg.tip_z + cfg.palm_size[2] + 0.05]])
    assert swept_hits(cfg, above, side, np.zeros((1, 3)), 0.08)[0] == 1
    assert swept_hits(cfg, above, side, np.zeros((1, 3)), 0.0)[0] == 0
    # A clearance grows the boxes across the approach only: a point 1 cm beyond the palm's
    # end is hit with 2 cm of clearance, a point 1 cm under the fingertips never is.
    beside = np.array([[0.0, cfg.palm_size[1] / 2 + 0.01, 0.0]])
    level = cfg.tip_z - cfg.finger_length - cfg.palm_size[2] / 2  # mid-palm, on its axis
    beside[0, 2] = -level  # the pose points down (z flipped)
    assert swept_hits(cfg, beside, side, np.zeros((1, 3)), 0.0)[0] == 0
    assert swept_hits(cfg, beside, side, np.zeros((1, 3)), 0.0, clearance=0.02)[0] == 1
    under = np.array([[0.0, 0.0, -(cfg.tip_z + 0.01)]])
    assert swept_hits(cfg, under, side, np.zeros((1, 3)), 0.0, clearance=0.02)[0] == 0
    # A slide runs along the gripper's +x (a push), or +y (a narrow push): a point 5 cm
    # beyond the closed fingers along one of them is hit by that slide only (the pose
    # points down, so the gripper's y and z are the world's -y and -z).
    ahead_x = np.array([[cfg.finger_width / 2 + 0.05, 0.0, -(cfg.tip_z - 0.01)]])
    ahead_y = np.array([[0.0, -(cfg.finger_thickness + 0.05), -(cfg.tip_z - 0.01)]])
    for pts, axis in ((ahead_x, 0), (ahead_y, 1)):
        for slide_axis in (0, 1):
            hits = swept_hits(
                cfg, pts, side, np.zeros((1, 3)), 0.0, 0.002, 0.0, 0.08, 0.0, slide_axis
            )
            assert hits[0] == (slide_axis == axis), (axis, slide_axis)
    with pytest.raises(ValueError, match="slide_axis must be 0"):
        swept_hits(cfg, ahead_x, side, np.zeros((1, 3)), 0.0, slide_axis=2)
