"""Push, grasp and pivot primitives and object placement: pure functions of (state, action).

``push(scene, obj, state, Push) -> (ObjectState, PushOutcome)`` (paper eq. 1)
    Fingers closed and pointing down, closing axis perpendicular to the push. The gripper
    is teleported above a start point behind the object on the push line through the
    contact point, lowered to the push height, moved along the push direction until it
    touches the object and then a further ``|displacement|``, lifted, and the object is
    left to settle. Push height: ``below_contact`` under the contact point, but never
    lower than ``min_tip_height`` above the object's lowest point (its support).

``grasp(scene, obj, state, Grasp) -> GraspOutcome`` (paper eq. 2)
    Teleport to the pre-grasp pose (``pregrasp_distance`` back along the approach axis),
    checked collision-free; open fully; approach with a contact-force guard to the contact
    point and ``dive`` beyond it (so the pads close around material, not its skin); close; lift
    by ``lift_height``; hold ``hold_time``. Success (the paper's): the object rose more than
    theta_v and rotated less than theta_r relative to the hand; with
    ``GraspConfig.max_slip`` set, its origin also moved less than that in the hand.

``pivot(scene, obj, state, Pivot) -> (ObjectState, PivotOutcome)`` (extension, not in the
paper)
    The wall pivot: a horizontal push never tilts a flat object lying against a wall
    (notes/sapien.md), so this second pre-grasp primitive lifts the end face far from the
    wall by friction, closed loop on the object's pose, until the object stands against
    the wall; then the gripper retreats upwards. A standing object offers a top-down grasp
    across its thickness. Report its results separately from the paper's push.

``place(scene, obj, seed, near=None) -> ObjectState``
    Drop with random yaw and a small tilt at a random spot of the scene's free area, or
    near a named feature at a sampled distance, and let it settle.

Every call builds a fresh world, so the same inputs give bit-identical outcomes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
import sapien
from scipy.spatial.transform import Rotation

from preafford.config import DEFAULT_SIM, SimConfig
from preafford.geometry.objects import ObjectSpec
from preafford.geometry.scenes import SceneSpec
from preafford.sim.state import Grasp, ObjectState, Pivot, Push
from preafford.sim.world import World, off_scene, pose_of, support_floor_z

#: Largest tilt (rad) of a dropped object (the paper's "small tilt").
PLACE_MAX_TILT = math.radians(5.0)
#: Drop clearance above the support (m).
PLACE_DROP_HEIGHT = 0.005
#: Default distance range (m) of the object's boundary from a feature's entry line.
PLACE_NEAR_DISTANCE = (0.02, 0.15)
#: Objects penetrating the environment deeper than this (m) are rejected as invalid states.
MAX_START_PENETRATION = 0.005
#: How far (m) a state is lifted when its first contact reads as a deep penetration
#: (_check_state): far below MAX_START_PENETRATION, so a real one still reads as one.
REST_LIFT = 1e-4
#: Contact queries run every this many steps (they cost about as much as a step).
CONTACT_EVERY = 4
#: Where the gripper waits out of the way (far above the scene, pointing down).
_PARK = sapien.Pose([0.0, 0.0, 5.0], [0.0, 1.0, 0.0, 0.0])


# ---------------------------------------------------------------------------- outcomes


@dataclass
class Trajectory:
    """Object and gripper poses sampled at ~30 Hz: rows are (x, y, z, qw, qx, qy, qz)."""

    t: list[float] = field(default_factory=list)
    object: list[list[float]] = field(default_factory=list)
    gripper: list[list[float]] = field(default_factory=list)
    opening: list[float] = field(default_factory=list)

    def record(self, world: World) -> None:
        self.t.append(round(world.time, 6))
        p = world.object_pose()
        self.object.append([*map(float, p.p), *map(float, p.q)])
        if world.gripper is not None:
            g = world.gripper.pose()
            self.gripper.append([*map(float, g.p), *map(float, g.q)])
            self.opening.append(world.gripper.opening())

    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v, dtype=np.float64) for k, v in asdict(self).items()}


@dataclass
class Flags:
    """Safety flags shared by all primitives."""

    fell_off: bool = False  # object ended off the table (below the lowest support, or on the floor)
    gripper_collision: bool = False  # gripper pressed the environment above the force threshold
    start_in_collision: bool = False  # the start pose overlaps something: nothing was executed
    blew_up: bool = False  # non-finite or absurd velocities: the result is meaningless
    max_env_force: float = 0.0  # largest gripper-environment force seen (N)

    @property
    def safe(self) -> bool:
        """Nothing fell, collided, started in collision or blew up."""
        return not (
            self.fell_off or self.gripper_collision or self.start_in_collision or self.blew_up
        )


def _outcome_dict(outcome, **extra) -> dict:
    """A primitive outcome as plain data, its states as dicts."""
    d = asdict(outcome)
    d["state_before"] = outcome.state_before.to_dict()
    d["state_after"] = outcome.state_after.to_dict()
    return {**d, **extra}


@dataclass
class PushOutcome:
    state_before: ObjectState
    state_after: ObjectState
    contacted: bool  # the gripper touched the object
    object_displacement: tuple[float, float]  # xy motion of the object frame (m)
    rotation: float  # object rotation angle between before and after (rad)
    yaw_change: float  # turn of the object about the vertical (rad, signed, wrapped)
    gripper_object_displacement: float  # |gripper travel after contact - object travel| (m)
    travel_after_contact: float  # how far the gripper moved after first contact (m)
    flags: Flags
    trajectory: Trajectory
    sim_time: float

    @property
    def safe(self) -> bool:
        return self.flags.safe

    def to_dict(self) -> dict:
        return _outcome_dict(self, safe=self.safe)


@dataclass
class GraspOutcome:
    success: bool
    state_before: ObjectState
    state_after: ObjectState  # object pose at the end of the hold
    lift: float  # object rise (m)
    rotation: float  # object rotation relative to the hand while lifted and held (rad)
    slip: float  # motion of the object's origin in the hand during lift and hold (m)
    approach_blocked: bool  # the contact guard stopped the approach early
    flags: Flags
    trajectory: Trajectory
    sim_time: float
    reason: str = ""  # why it failed, in words
    #: why it failed, as one of GRASP_CAUSES ("" on success): for counting failures
    cause: str = ""

    def to_dict(self) -> dict:
        return _outcome_dict(self)


#: GraspOutcome.cause values, in the order the checks run ("slipped" only with
#: GraspConfig.max_slip set).
GRASP_CAUSES = ("pose_collides", "blew_up", "no_lift", "turned", "slipped")


@dataclass
class PivotOutcome:
    """Outcome of the wall pivot (an extension primitive, not in the paper)."""

    state_before: ObjectState
    state_after: ObjectState
    contacted: bool  # the fingertips touched the object
    tilt: float  # final angle (rad) of the object's initial up axis from the vertical
    max_tilt: float  # largest tilt (rad) about the pivot axis during the lift (signed: > 0 over)
    object_displacement: tuple[float, float]  # xy motion of the object frame (m)
    rotation: float  # object rotation angle between before and after (rad)
    yaw_change: float  # turn about the vertical of the object's tilt axis (rad, wrapped)
    lift_time: float  # duration of the closed-loop lift, hold included (s)
    reason: str  # how the lift ended, in words
    flags: Flags
    trajectory: Trajectory
    sim_time: float

    @property
    def safe(self) -> bool:
        return self.flags.safe

    def to_dict(self) -> dict:
        return _outcome_dict(self, safe=self.safe)


# ---------------------------------------------------------------------------- helpers


def _object_vertices_world(obj: ObjectSpec, state: ObjectState) -> np.ndarray:
    rot = Rotation.from_quat(np.roll(np.asarray(state.quat), -1))
    return rot.apply(obj.vertices) + np.asarray(state.position)


def surface_distance(obj: ObjectSpec, state: ObjectState, point: np.ndarray) -> float:
    """Distance (m) from a world point to the object's surface in ``state``."""
    rot = Rotation.from_quat(np.roll(np.asarray(state.quat), -1))
    local = rot.inv().apply(np.asarray(point, dtype=float) - np.asarray(state.position))
    mesh = obj.trimesh()
    _, dist, _ = mesh.nearest.on_surface(local[None])
    return float(dist[0])


def _check_contact(
    obj: ObjectSpec, state: ObjectState, contact: tuple[float, ...], max_dist: float, what: str
) -> None:
    d = surface_distance(obj, state, np.asarray(contact))
    if d > max_dist:
        raise ValueError(
            f"{what} contact point {tuple(round(c, 4) for c in contact)} is {d:.3f} m from the "
            f"object's surface (allowed {max_dist} m): pick a point on the object"
        )


def _rotation_angle(q0: np.ndarray, q1: np.ndarray) -> float:
    """Angle (rad) of the rotation between two (w, x, y, z) quaternions."""
    dot = abs(float(np.dot(q0 / np.linalg.norm(q0), q1 / np.linalg.norm(q1))))
    return 2.0 * math.acos(min(1.0, dot))


def _yaw_change(before: ObjectState, after: ObjectState) -> float:
    """Signed turn (rad) about the vertical of the object's relative rotation."""
    r0 = Rotation.from_quat(np.roll(np.asarray(before.quat), -1))
    r1 = Rotation.from_quat(np.roll(np.asarray(after.quat), -1))
    rel = r1 * r0.inv()
    x = rel.apply([1.0, 0.0, 0.0])
    if math.hypot(x[0], x[1]) < 1e-6:  # turned onto its side about x: use y instead
        y = rel.apply([0.0, 1.0, 0.0])
        return math.atan2(-y[0], y[1])
    return math.atan2(x[1], x[0])


def _quat_wxyz(rot: Rotation) -> np.ndarray:
    x, y, z, w = rot.as_quat()
    return np.array([w, x, y, z])


def _pose(p: np.ndarray, q: np.ndarray) -> sapien.Pose:
    return sapien.Pose(np.asarray(p, np.float32), np.asarray(q, np.float32))


def fingers_down(u: np.ndarray) -> Rotation:
    """The gripper pointing down with its x axis along the horizontal unit vector ``u``
    (the closing axis across it): the pose of a push."""
    return Rotation.from_euler("xyz", [math.pi, 0.0, math.atan2(u[1], u[0])])


def _fingers_down(u: np.ndarray) -> np.ndarray:
    """:func:`fingers_down` as a (w, x, y, z) quaternion."""
    return _quat_wxyz(fingers_down(u))


def push_pose(u: np.ndarray, narrow: bool = False) -> Rotation:
    """The gripper's orientation for a push along the horizontal unit vector ``u``:
    :func:`fingers_down` along it, or (a narrow push, see :class:`Push`) a quarter turn
    from that, its closing axis (+y) along ``u``."""
    return fingers_down(np.array([-u[1], u[0]])) if narrow else fingers_down(u)


def push_lead(cfg: SimConfig, narrow: bool = False) -> float:
    """How far (m) the closed fingers reach ahead of the gripper origin along a push: half
    a finger's width, or (narrow) one finger's thickness, the closed pair's half."""
    return cfg.gripper.finger_thickness if narrow else cfg.gripper.finger_width / 2


def push_start(
    points: np.ndarray,
    contact: np.ndarray,
    u: np.ndarray,
    cfg: SimConfig = DEFAULT_SIM,
    narrow: bool = False,
) -> tuple[np.ndarray, float]:
    """Where a push along the horizontal unit vector ``u`` lowers the gripper to (its
    origin, world) and how far back along ``u`` from ``contact`` that is: behind every one
    of the object's ``points`` (N, 3) on the push line, the fingertips ``below_contact``
    under the contact but never under the lowest point plus ``min_tip_height``
    (``narrow``: the gripper of a narrow push, :func:`push_pose`)."""
    pc = cfg.push
    behind = float(np.max((contact[:2] - points[:, :2]) @ u[:2]))
    back = max(0.0, behind) + pc.start_gap + push_lead(cfg, narrow)
    start_xy = contact[:2] - u[:2] * back
    tip_h = max(contact[2] - pc.below_contact, float(points[:, 2].min()) + pc.min_tip_height)
    return np.array([*start_xy, tip_h + cfg.gripper.tip_z]), back


def pivot_tip_offset(u2: np.ndarray, cfg: SimConfig = DEFAULT_SIM) -> np.ndarray:
    """The pivoting gripper's origin relative to its fingers' leading lower edge (the
    pressing edge), for the horizontal unit vector ``u2``."""
    return np.array([*(-u2 * cfg.gripper.finger_width / 2), cfg.gripper.tip_z])


def pivot_start(
    points: np.ndarray, contact: np.ndarray, u2: np.ndarray, cfg: SimConfig = DEFAULT_SIM
) -> tuple[np.ndarray, float]:
    """Where a pivot along the horizontal unit vector ``u2`` lowers the gripper to (its
    origin, world), and how far the object's ``points`` (N, 3) reach back of ``contact``
    along ``u2``: the fingers' leading lower edge ``start_gap`` behind them, at the
    contact's height clamped into the points' height (``min_tip_height`` above the lowest,
    ``min_face_overlap`` below the highest; the lowest allowed when they are thinner)."""
    vc = cfg.pivot
    low_z, high_z = float(points[:, 2].min()), float(points[:, 2].max())
    tip_lo = low_z + vc.min_tip_height
    tip_h = float(np.clip(contact[2], tip_lo, max(high_z - vc.min_face_overlap, tip_lo)))
    behind = max(0.0, float(np.max((contact[:2] - points[:, :2]) @ u2)))
    edge = np.array([*(contact[:2] - u2 * (behind + vc.start_gap)), tip_h])
    return edge + pivot_tip_offset(u2, cfg), behind


def _park_and_settle(world: World) -> None:
    """Move the gripper out of the scene and let the object come to rest."""
    world.gripper.teleport(_PARK, 0.0)
    world.settle(sample=lambda: None)


class _Runner:
    """Steps a world towards drive targets while sampling the trajectory and flags."""

    def __init__(self, world: World, cfg: SimConfig) -> None:
        self.w = world
        self.cfg = cfg
        self.traj = Trajectory()
        self.flags = Flags()
        self.sample_every = max(1, int(round(1.0 / (cfg.trajectory_rate * world.dt))))
        self.n = 0
        self.traj.record(world)

    def step(self, threshold: float | None = None) -> tuple[float, float]:
        """One step; every CONTACT_EVERY steps returns (gripper-env, gripper-object) forces."""
        self.w.step()
        self.n += 1
        if self.n % self.sample_every == 0:
            self.traj.record(self.w)
        if self.n % CONTACT_EVERY:
            return (0.0, 0.0)
        c = self.w.contacts()
        self.flags.max_env_force = max(self.flags.max_env_force, c.gripper_env)
        if threshold is not None and c.gripper_env > threshold:
            self.flags.gripper_collision = True
        if self.w.blew_up():
            self.flags.blew_up = True
        return (c.gripper_env, c.gripper_object)

    def move(
        self,
        start: np.ndarray,
        end: np.ndarray,
        q: np.ndarray,
        speed: float,
        threshold: float | None = None,
        stop_force: float | None = None,
    ) -> np.ndarray:
        """Drive the gripper from ``start`` to ``end`` at ``speed``; stop early if the
        gripper-environment force exceeds ``stop_force``. Returns the last target."""
        dist = float(np.linalg.norm(end - start))
        steps = max(1, int(math.ceil(dist / (speed * self.w.dt))))
        # Feed the motion's velocity forward: a drive damping against a zero velocity
        # target would make the gripper trail the target by damping * v / stiffness.
        self.w.gripper.set_velocity((end - start) / (steps * self.w.dt))
        target = start
        for i in range(1, steps + 1):
            target = start + (end - start) * (i / steps)
            self.w.gripper.set_target(_pose(target, q))
            f_env, _ = self.step(threshold)
            if self.flags.blew_up or (stop_force is not None and f_env > stop_force):
                break
        self.w.gripper.set_velocity(np.zeros(3))
        return target

    def wait(self, duration: float, threshold: float | None = None) -> None:
        for _ in range(int(round(duration / self.w.dt))):
            self.step(threshold)
            if self.flags.blew_up:
                return

    def slide(
        self,
        start: np.ndarray,
        u: np.ndarray,
        q: np.ndarray,
        speed: float,
        horizon: float,
        further: float,
        threshold: float | None = None,
    ) -> tuple[np.ndarray, float, float | None]:
        """Drive the gripper horizontally along the unit xy vector ``u`` from ``start`` at
        ``speed`` until it first touches the object and then ``further`` (m), or until it
        has travelled ``horizon`` (m). Returns (last target, travel, travel at first
        contact or None)."""
        step_len = speed * self.w.dt
        pos = start.copy()
        traveled = 0.0
        end_at = horizon
        contact_at = None
        self.w.gripper.set_velocity(np.array([*(u * speed), 0.0]))
        while traveled < end_at and not self.flags.blew_up:
            traveled = min(end_at, traveled + step_len)
            pos = start + np.array([*(u * traveled), 0.0])
            self.w.gripper.set_target(_pose(pos, q))
            _, f_obj = self.step(threshold)
            if contact_at is None and f_obj > 0:
                contact_at = traveled
                end_at = min(horizon, contact_at + further)
        self.w.gripper.set_velocity(np.zeros(3))
        return pos, traveled, contact_at

    def finish(self) -> None:
        self.traj.record(self.w)


def _start_collides(world: World, runner: _Runner, max_pen: float) -> bool:
    """Step once with the gripper at its start pose and look for overlaps."""
    world.step()
    c = world.contacts()
    runner.traj.record(world)
    return c.max_penetration_gripper > max_pen or c.gripper_env > 0 or c.gripper_object > 0


def _check_state(world: World, state: ObjectState) -> None:
    """Step once and reject a state that penetrates the scene. PhysX's first contacts on a
    fresh world can read a state at rest as deeply penetrating (measured: a switch's base
    plate that a push left lying at a wall's end, its underside level with the wall's,
    read 714 mm into the wall, and the step threw it 0.7 m; 0.1 mm higher it read 0.0):
    such a reading is retried once with the object REST_LIFT higher, and the state is
    rejected only if it persists."""
    world.step()
    depth = world.contacts().max_penetration_object_env
    if depth > MAX_START_PENETRATION:
        lifted = pose_of(state)
        lifted.p = lifted.p + np.array([0.0, 0.0, REST_LIFT], np.float32)
        world.object_entity.set_pose(lifted)
        world.body.set_linear_velocity(np.zeros(3))
        world.body.set_angular_velocity(np.zeros(3))
        world.step()
        retried = world.contacts().max_penetration_object_env
        if retried > MAX_START_PENETRATION:
            raise ValueError(
                f"object state {state.position} penetrates the scene by "
                f"{retried * 1000:.1f} mm ({depth * 1000:.1f} mm before a "
                f"{REST_LIFT * 1000:.1f} mm lift): place the object with place() first"
            )


def _fell_off(world: World, scene: SceneSpec, cfg: SimConfig) -> bool:
    """Below the lowest support, touching the floor, or (flung, still in flight when the
    settling ended) beside the scene altogether."""
    low = world.object_lowest_z()
    return (
        low < support_floor_z(scene) - cfg.fell_off_margin
        or world.contacts().object_floor > 0
        or off_scene(scene, world.object_entity.pose.p, cfg.fell_off_margin)
    )


def _conclude(
    world: World, runner: _Runner, scene: SceneSpec, state: ObjectState, cfg: SimConfig
) -> ObjectState:
    """Close the trajectory, set the blew-up and fell-off flags; the final object state
    (the start state if the simulation blew up)."""
    runner.finish()
    runner.flags.blew_up = runner.flags.blew_up or world.blew_up()
    after = state if runner.flags.blew_up else world.object_state()
    runner.flags.fell_off = (not runner.flags.blew_up) and _fell_off(world, scene, cfg)
    return after


# ---------------------------------------------------------------------------- push


def push(
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    action: Push,
    cfg: SimConfig = DEFAULT_SIM,
) -> tuple[ObjectState, PushOutcome]:
    """Execute a horizontal push; returns the settled state and the outcome."""
    pc = cfg.push
    d = np.asarray(action.displacement, dtype=float)
    length = float(np.linalg.norm(d))
    if length > pc.max_displacement:
        raise ValueError(
            f"push displacement {length:.3f} m exceeds the limit {pc.max_displacement} m"
        )
    if length < 1e-4:
        raise ValueError("push displacement is zero: give a direction and a length > 0.1 mm")
    _check_contact(obj, state, action.contact, pc.max_contact_distance, "push")
    u = d / length
    contact = np.asarray(action.contact, dtype=float)
    verts = _object_vertices_world(obj, state)
    # Start behind everything of the object along the push line.
    low, back = push_start(verts, contact, u, cfg, action.narrow)
    q = _quat_wxyz(push_pose(u, action.narrow))
    high = low + np.array([0.0, 0.0, pc.approach_height])

    world = World(scene, obj, state, cfg)
    _check_state(world, state)
    world.gripper.teleport(_pose(high, q), 0.0)
    runner = _Runner(world, cfg)
    traveled_after = 0.0
    contacted = False
    if _start_collides(world, runner, cfg.grasp.start_penetration):
        runner.flags.start_in_collision = True
    else:
        reached = runner.move(
            high, low, q, pc.vertical_speed, pc.collision_force, stop_force=pc.collision_force
        )
        # Horizontal: until first contact, then |d| further (or give up past the object).
        horizon = back + length + 0.05
        pos, traveled, contact_at = runner.slide(
            reached, u, q, pc.speed, horizon, length, pc.collision_force
        )
        contacted = contact_at is not None
        traveled_after = (traveled - contact_at) if contacted else 0.0
        if not runner.flags.blew_up:
            runner.move(pos, pos + np.array([0.0, 0.0, pc.approach_height]), q, pc.vertical_speed)
            _park_and_settle(world)
    after = _conclude(world, runner, scene, state, cfg)
    moved = np.asarray(after.position[:2]) - np.asarray(state.position[:2])
    go = (
        float(np.linalg.norm(u * traveled_after - moved))
        if contacted
        else float(np.linalg.norm(moved))
    )
    out = PushOutcome(
        state_before=state,
        state_after=after,
        contacted=contacted,
        object_displacement=(float(moved[0]), float(moved[1])),
        rotation=_rotation_angle(np.asarray(state.quat), np.asarray(after.quat)),
        yaw_change=_yaw_change(state, after),
        gripper_object_displacement=go,
        travel_after_contact=float(traveled_after),
        flags=runner.flags,
        trajectory=runner.traj,
        sim_time=world.time,
    )
    return after, out


# ---------------------------------------------------------------------------- pivot


def _axis_turn(before: ObjectState, after: ObjectState, axis: np.ndarray) -> float:
    """Signed turn (rad) about the vertical of the object-fixed vector that is the
    horizontal ``axis`` in ``before``: the yaw of an object that may also have tilted
    about that axis (where :func:`_yaw_change` is ill-defined)."""
    r0 = Rotation.from_quat(np.roll(np.asarray(before.quat), -1))
    r1 = Rotation.from_quat(np.roll(np.asarray(after.quat), -1))
    a1 = (r1 * r0.inv()).apply(axis)
    if math.hypot(a1[0], a1[1]) < 1e-6:
        return 0.0
    turn = math.atan2(a1[1], a1[0]) - math.atan2(axis[1], axis[0])
    return (turn + math.pi) % (2.0 * math.pi) - math.pi


def _tilt_from_vertical(quat: tuple[float, ...], up_local: np.ndarray) -> float:
    """Angle (rad) between the object-frame vector ``up_local`` in pose ``quat`` and +z."""
    up = Rotation.from_quat(np.roll(np.asarray(quat), -1)).apply(up_local)
    return math.acos(float(np.clip(up[2], -1.0, 1.0)))


def pivot(
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    action: Pivot,
    cfg: SimConfig = DEFAULT_SIM,
) -> tuple[ObjectState, PivotOutcome]:
    """Execute a wall pivot (extension primitive); returns the settled state and outcome.

    Fingers closed and pointing down (closing axis across ``action.direction``), the
    gripper is teleported above a start point behind the object on the line through the
    contact point along the direction, lowered until its fingertips are at the contact
    point's height (clamped into the object's vertical extent) and moved along the
    direction until they touch the object. They press on for ``seat_time`` (the object
    settles against the wall), then lift the end closed loop on the object's pose (see
    ``_pivot_lift``): the tilt follows a reference ramping at ``rotation_rate`` to
    ``target_tilt``. The lift ends once the object stands (``stand_tilt``) and rests for
    ``hold_time``, when its support slides more than ``max_slide`` (nothing takes the
    horizontal load), when the fingertip loses the end face, or after ``max_duration``;
    the gripper then backs off along the object's long axis, retreats upwards and the
    object settles. Raises ValueError for a contact point off the object, an object too
    thin to press, or a state that penetrates the scene.
    """
    vc = cfg.pivot
    _check_contact(obj, state, action.contact, vc.max_contact_distance, "pivot")
    u2 = np.asarray(action.direction, dtype=float)
    u = np.array([u2[0], u2[1], 0.0])
    up = np.array([0.0, 0.0, 1.0])
    contact = np.asarray(action.contact, dtype=float)
    verts = _object_vertices_world(obj, state)
    low_z, high_z = float(verts[:, 2].min()), float(verts[:, 2].max())
    tip_lo, tip_hi = low_z + vc.min_tip_height, high_z - vc.min_face_overlap
    if tip_lo > tip_hi:
        raise ValueError(
            f"object is {(high_z - low_z) * 1000:.1f} mm tall: too thin for a pivot (needs > "
            f"{(vc.min_tip_height + vc.min_face_overlap) * 1000:.1f} mm)"
        )
    # Arc radius: how far the object reaches ahead of the contact point (to its pivot).
    arm = max(float(np.max((verts - contact) @ u)), cfg.gripper.finger_width)
    # Gripper origin relative to the fingers' leading lower edge (the pressing edge).
    offset = pivot_tip_offset(u2, cfg)
    q = _fingers_down(u2)
    low, behind = pivot_start(verts, contact, u2, cfg)
    high = low + up * vc.approach_height
    up_local = Rotation.from_quat(np.roll(np.asarray(state.quat), -1)).inv().apply(up)

    world = World(scene, obj, state, cfg)
    _check_state(world, state)
    world.gripper.teleport(_pose(high, q), 0.0)
    runner = _Runner(world, cfg)
    contacted = False
    max_tilt = 0.0
    lift_time = 0.0
    if _start_collides(world, runner, cfg.grasp.start_penetration):
        runner.flags.start_in_collision = True
        reason = "the start pose collides with the scene or the object"
    else:
        reached = runner.move(
            high, low, q, vc.vertical_speed, vc.collision_force, stop_force=vc.collision_force
        )
        horizon = behind + vc.start_gap + vc.approach_overshoot
        pos, _, contact_at = runner.slide(
            reached, u2, q, vc.approach_speed, horizon, 0.0, vc.collision_force
        )
        contacted = contact_at is not None
        reason = "the fingers never touched the object"
        n = u
        if contacted and not runner.flags.blew_up:
            pos, n, max_tilt, lift_time, reason = _pivot_lift(runner, obj, cfg, u, q, offset, arm)
        if not runner.flags.blew_up:
            back = pos - n * (vc.press_depth + vc.release_distance)
            runner.move(pos, back, q, vc.vertical_speed)
            runner.move(back, back + up * vc.approach_height, q, vc.vertical_speed)
            _park_and_settle(world)
    after = _conclude(world, runner, scene, state, cfg)
    if runner.flags.blew_up:
        reason = "the simulation blew up"
    moved = np.asarray(after.position[:2]) - np.asarray(state.position[:2])
    out = PivotOutcome(
        state_before=state,
        state_after=after,
        contacted=contacted,
        tilt=_tilt_from_vertical(after.quat, up_local),
        max_tilt=max_tilt,
        object_displacement=(float(moved[0]), float(moved[1])),
        rotation=_rotation_angle(np.asarray(state.quat), np.asarray(after.quat)),
        yaw_change=_axis_turn(state, after, np.cross(up, u)),
        lift_time=lift_time,
        reason=reason,
        flags=runner.flags,
        trajectory=runner.traj,
        sim_time=world.time,
    )
    return after, out


def _object_frame(world: World) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrix and position of the object's frame now (float64)."""
    m = world.object_pose().to_transformation_matrix().astype(np.float64)
    return m[:3, :3], m[:3, 3]


#: Vertices within this height (m) of an object's lowest point form its support.
SUPPORT_BAND = 0.002


def _support_front(verts: np.ndarray, rot: np.ndarray, p: np.ndarray, u: np.ndarray) -> float:
    """How far along ``u`` the object's support (its lowest vertices) reaches (m): it
    stays put against a wall while the object tilts, and slides along when nothing holds it."""
    world = verts @ rot.T + p
    low = world[:, 2] <= float(world[:, 2].min()) + SUPPORT_BAND
    return float(np.max(world[low] @ u))


def _slid(slide: float) -> str:
    return f"the object slid {slide * 1000:.0f} mm instead of tilting: nothing takes the load"


def _pivot_lift(
    runner: _Runner,
    obj: ObjectSpec,
    cfg: SimConfig,
    u: np.ndarray,
    q: np.ndarray,
    offset: np.ndarray,
    arm: float,
) -> tuple[np.ndarray, np.ndarray, float, float, str]:
    """The closed-loop part of :func:`pivot`, from the first touch on.

    Force control through the root drive's spring: every step the target lies the press
    depth beyond the fingertip along the object's press axis (its long axis, rotating with
    it: a normal force) and ``lead`` along its lift axis (the end's arc: a friction force),
    with ``lead`` from a PD law on the tilt error against a ramped reference, bounded by
    ``max_lead_ratio`` times the press depth so the fingertip does not slip. The drive's
    velocity target is the velocity of the object's point under the fingertip, so its
    damping holds the fingertip on that point rather than dragging against the motion.
    Returns (last gripper target, last press axis, largest tilt, duration, how it ended).
    """
    vc = cfg.pivot
    w = runner.w
    dt = w.dt
    up = np.array([0.0, 0.0, 1.0])
    verts = np.asarray(obj.vertices, dtype=float)
    rot, p = _object_frame(w)
    front0 = _support_front(verts, rot, p, u)
    # Seat: press the end face straight along u so the object settles against its support
    # (turns flush with a wall it touched with a corner) before the lift begins.
    # The press is a force (the target moves with the fingertip) and the drive's velocity
    # target is the object's, so the fingertip follows the end sideways while it turns.
    seat_steps = max(1, int(round(vc.seat_time / dt)))
    for i in range(seat_steps):
        root = np.asarray(w.gripper.pose().p, dtype=float)
        here = rot.T @ (root - offset - p)
        rot_prev, p_prev = rot, p
        w.gripper.set_target(_pose(root + u * vc.press_depth, q))
        runner.step(vc.collision_force)
        rot, p = _object_frame(w)
        w.gripper.set_velocity((rot @ here + p - (rot_prev @ here + p_prev)) / dt)
        if runner.flags.blew_up:
            return root, u, 0.0, (i + 1) * dt, "the simulation blew up"
        if (i + 1) % CONTACT_EVERY == 0:
            slide = _support_front(verts, rot, p, u) - front0
            if slide > vc.max_slide:
                w.gripper.set_velocity(np.zeros(3))
                return root, u, 0.0, (i + 1) * dt, _slid(slide)
    # The press axis (u) and the lift axis (up) in the object's frame at the start.
    n_local = rot.T @ u
    t_local = rot.T @ up
    tip = np.asarray(w.gripper.pose().p, dtype=float) - offset
    start_local = rot.T @ (tip - p)
    face_top = float(np.max(verts @ t_local))  # the end face's edge along the lift axis
    box_lo, box_hi = verts.min(axis=0), verts.max(axis=0)  # the object's own bounding box
    # Effective mass (kg) at the fingertip: the object turning about its far edge
    # (m L^2 / 3 at radius L), the gripper moving with the fingertip, and the drive's
    # damping, whose velocity target (the object's motion over the last step) lags by one
    # step and so acts as an added mass of damping x timestep.
    gc = cfg.gripper
    mass = obj.mass / 3.0 + gc.palm_mass + 2 * gc.finger_mass + gc.drive_damping * dt
    gain = mass * arm / gc.drive_stiffness  # lead (m) per angular acceleration (rad/s^2)
    bw = vc.lift_bandwidth
    theta_prev = theta_ref = 0.0
    max_tilt = 0.0
    hold = max(1, int(round(vc.hold_time / dt)))
    held = 0
    rot_prev, p_prev = rot, p
    target = tip + offset
    n = u
    reason = ""
    n_steps = max(1, int(round(vc.max_duration / dt)))
    done = 0
    for i in range(n_steps):
        rot, p = _object_frame(w)
        tip = np.asarray(w.gripper.pose().p, dtype=float) - offset
        here = rot.T @ (tip - p)  # the fingertip in the object's frame
        n = rot @ n_local
        lift = rot @ t_local
        # Tilt: how far the object's initial up axis has turned from the vertical, signed
        # positive when it leans forward (along u), as PivotOutcome.tilt measures it.
        horizontal = math.hypot(float(lift[0]), float(lift[1]))
        theta = math.atan2(math.copysign(horizontal, float(lift @ u)), float(lift[2]))
        omega = (theta - theta_prev) / dt if i else 0.0
        theta_prev = theta
        max_tilt = max(max_tilt, theta)
        new_ref = min(vc.target_tilt, theta_ref + vc.rotation_rate * dt, theta + vc.max_tilt_lag)
        omega_ref = (new_ref - theta_ref) / dt
        theta_ref = new_ref
        accel = bw * bw * (theta_ref - theta) + 2.0 * bw * (omega_ref - omega)
        # Press less as the object rises: on an upright object a press on its top end
        # acts like extra weight on an inverted pendulum and tips it away from the wall.
        rise = min(1.0, max(0.0, theta / (0.5 * math.pi)))
        depth = vc.press_depth + (vc.upright_press_depth - vc.press_depth) * rise
        bound = vc.max_lead_ratio * depth
        lead = float(np.clip(gain * accel, -bound, bound))
        holding = theta_ref >= vc.target_tilt
        target = tip + n * depth + lift * lead + offset
        # Velocity of the object's point under the fingertip.
        vel = (rot @ here + p - (rot_prev @ here + p_prev)) / dt
        w.gripper.set_velocity(vel)
        rot_prev, p_prev = rot, p
        w.gripper.set_target(_pose(target, q))
        runner.step(vc.collision_force)
        done = i + 1
        if runner.flags.blew_up:
            reason = "the simulation blew up"
            break
        if holding:
            # Hold until the object stands and has come to rest for hold_time.
            still = abs(omega) < cfg.physics.rest_angular_speed
            held = held + 1 if still and theta >= vc.stand_tilt else 0
            if held >= hold:
                reason = f"the object stands ({math.degrees(theta):.0f} deg)"
                break
        if done % CONTACT_EVERY == 0:
            backed_off = float((start_local - here) @ n_local) > vc.lost_distance
            outside = bool(np.any(here < box_lo - vc.lost_distance))
            outside = outside or bool(np.any(here > box_hi + vc.lost_distance))
            if backed_off or outside or here @ t_local > face_top:
                reason = f"the fingertip lost the object at {math.degrees(theta):.0f} deg"
                break
            slide = _support_front(verts, rot, p, u) - front0
            if slide > vc.max_slide:
                reason = _slid(slide)
                break
    w.gripper.set_velocity(np.zeros(3))
    if not reason:
        reason = f"timed out after {vc.max_duration:g} s at {math.degrees(theta):.0f} deg"
    duration = (seat_steps + done) * dt
    return target, n / max(float(np.linalg.norm(n)), 1e-12), max_tilt, duration, reason


# ---------------------------------------------------------------------------- grasp


def grasp_pose(action: Grasp) -> tuple[np.ndarray, np.ndarray]:
    """Position and (w, x, y, z) quaternion of the grasp frame for an action."""
    return np.asarray(action.contact, float), _quat_wxyz(Rotation.from_euler("xyz", action.euler))


def grasp_start_free(
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    action: Grasp,
    cfg: SimConfig = DEFAULT_SIM,
) -> bool:
    """Whether the grasp's pre-grasp pose is collision-free (one physics step, ~2 ms)."""
    pos, q = grasp_pose(action)
    approach = Rotation.from_quat(np.roll(q, -1)).apply([0.0, 0.0, 1.0])
    world = World(scene, obj, state, cfg)
    world.gripper.teleport(
        _pose(pos - approach * cfg.grasp.pregrasp_distance, q), cfg.gripper.max_opening
    )
    return not _start_collides(world, _Runner(world, cfg), cfg.grasp.start_penetration)


def grasp(
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    action: Grasp,
    cfg: SimConfig = DEFAULT_SIM,
) -> GraspOutcome:
    """Execute a grasp; the object is lifted and held, then judged."""
    gc = cfg.grasp
    _check_contact(obj, state, action.contact, gc.max_contact_distance, "grasp")
    pos, q = grasp_pose(action)
    approach = Rotation.from_quat(np.roll(q, -1)).apply([0.0, 0.0, 1.0])
    pre = pos - approach * gc.pregrasp_distance

    world = World(scene, obj, state, cfg)
    _check_state(world, state)
    world.gripper.teleport(_pose(pre, q), cfg.gripper.max_opening)
    runner = _Runner(world, cfg)
    z0 = float(world.object_pose().p[2])
    blocked = False
    reason = cause = ""
    lift = rot = slip = 0.0
    success = False
    if _start_collides(world, runner, gc.start_penetration):
        runner.flags.start_in_collision = True
        reason, cause = "the pre-grasp pose collides with the scene or the object", "pose_collides"
    else:
        deepest = pos + approach * gc.dive
        reached = runner.move(
            pre, deepest, q, gc.approach_speed, stop_force=gc.approach_force_guard
        )
        blocked = float(np.linalg.norm(reached - deepest)) > 1e-6
        world.gripper.set_opening(0.0)
        runner.wait(gc.close_time)
        # Relative pose of the object in the hand after closing.
        g0 = world.gripper.pose()
        rel0 = g0.inv() * world.object_pose()
        top = reached + np.array([0.0, 0.0, gc.lift_height])
        runner.move(reached, top, q, gc.lift_speed, threshold=None)
        runner.wait(gc.hold_time)
        g1 = world.gripper.pose()
        rel1 = g1.inv() * world.object_pose()
        lift = float(world.object_pose().p[2]) - z0
        rot = _rotation_angle(np.asarray(rel0.q, float), np.asarray(rel1.q, float))
        slip = float(np.linalg.norm(np.asarray(rel1.p, float) - np.asarray(rel0.p, float)))
        if runner.flags.blew_up or world.blew_up():
            runner.flags.blew_up = True
            reason, cause = "the simulation blew up", "blew_up"
        elif lift <= gc.theta_v:
            reason = f"object rose {lift * 1000:.0f} mm (needs > {gc.theta_v * 1000:.0f} mm)"
            cause = "no_lift"
        elif rot >= gc.theta_r:
            reason, cause = f"object turned {math.degrees(rot):.0f} deg in the hand", "turned"
        elif gc.max_slip is not None and slip >= gc.max_slip:
            reason, cause = f"object slipped {slip * 1000:.0f} mm in the hand", "slipped"
        else:
            success = True
    runner.finish()
    after = state if runner.flags.blew_up else world.object_state()
    return GraspOutcome(
        success=success,
        state_before=state,
        state_after=after,
        lift=lift,
        rotation=rot,
        slip=slip,
        approach_blocked=blocked,
        flags=runner.flags,
        trajectory=runner.traj,
        sim_time=world.time,
        reason=reason,
        cause=cause,
    )


# ---------------------------------------------------------------------------- place


def _yaw_tilt_quat(rng: np.random.Generator, max_tilt: float, yaw: float | None) -> np.ndarray:
    drawn = rng.uniform(-math.pi, math.pi)
    yaw = drawn if yaw is None else yaw
    tilt_axis = rng.uniform(-math.pi, math.pi)
    tilt = rng.uniform(0.0, max_tilt)
    r = Rotation.from_rotvec([math.cos(tilt_axis) * tilt, math.sin(tilt_axis) * tilt, 0.0])
    return _quat_wxyz(r * Rotation.from_euler("z", yaw))


def place(
    scene: SceneSpec,
    obj: ObjectSpec,
    seed: int = 0,
    near: str | None = None,
    distance: tuple[float, float] = PLACE_NEAR_DISTANCE,
    cfg: SimConfig = DEFAULT_SIM,
    max_tries: int = 20,
    yaw: float | None = None,
    max_tilt: float = PLACE_MAX_TILT,
) -> ObjectState:
    """Drop ``obj`` at a seeded random spot and let it settle; returns the rest state.

    ``near``: a feature kind or name; the object's boundary then starts ``distance`` (m,
    sampled uniformly) before the feature's entry line. Otherwise the spot is uniform over
    the scene's free area. ``yaw`` (rad, world) fixes the heading instead of drawing it;
    ``max_tilt`` bounds the random tilt. Draws that fall off or fail to settle are redrawn.
    """
    rng = np.random.default_rng([int(seed), 0x91ACE])
    feature = scene.feature(near) if near is not None else None
    lo, hi = distance
    if not (0 <= lo <= hi):
        raise ValueError(f"distance range must satisfy 0 <= lo <= hi, got {distance}")
    for _ in range(max_tries):
        q = _yaw_tilt_quat(rng, max_tilt, yaw)
        rot = Rotation.from_quat(np.roll(q, -1))
        local = rot.apply(obj.vertices)
        if feature is not None:
            a = np.asarray(feature.approach)
            t = np.asarray(feature.tangent)
            reach = float(np.max(local[:, :2] @ a))  # object extent towards the feature
            lateral = rng.uniform(-1.0, 1.0) * max(0.0, feature.tangent_half_length * 0.7)
            xy = np.asarray(feature.entry[:2]) + t * lateral - a * (rng.uniform(lo, hi) + reach)
        else:
            (cx, cy), (hx, hy), fyaw = scene.free_area
            lx, ly = rng.uniform(-hx, hx), rng.uniform(-hy, hy)
            c, s = math.cos(fyaw), math.sin(fyaw)
            xy = np.array([cx + c * lx - s * ly, cy + s * lx + c * ly])
        z = scene.table_top + PLACE_DROP_HEIGHT - float(local[:, 2].min())
        drop = ObjectState((float(xy[0]), float(xy[1]), z), tuple(float(v) for v in q))
        world = World(scene, obj, drop, cfg, with_gripper=False)
        world.step()
        if world.contacts().max_penetration_object_env > MAX_START_PENETRATION:
            continue
        rested = world.settle()
        if not rested or world.blew_up() or _fell_off(world, scene, cfg):
            continue
        return world.object_state()
    raise RuntimeError(
        f"could not place {obj.name!r} in scene {scene.name!r} (near={near!r}) in {max_tries} tries"
    )


def place_near_random_feature(
    scene: SceneSpec,
    obj: ObjectSpec,
    rng: np.random.Generator,
    distance: tuple[float, float],
    cfg: SimConfig = DEFAULT_SIM,
):
    """Draw one of the scene's features, then place ``obj`` near it; (feature, state)."""
    feature = scene.features[int(rng.integers(0, len(scene.features)))]
    seed = int(rng.integers(0, 2**31 - 1))
    return feature, place(scene, obj, seed=seed, near=feature.name, distance=distance, cfg=cfg)


__all__ = [
    "Flags",
    "GraspOutcome",
    "PivotOutcome",
    "PushOutcome",
    "Trajectory",
    "grasp",
    "grasp_pose",
    "grasp_start_free",
    "place",
    "pivot",
    "place_near_random_feature",
    "push",
    "surface_distance",
]
