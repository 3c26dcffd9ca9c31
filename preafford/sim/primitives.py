"""Push and grasp primitives and object placement: pure functions of (state, action).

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
    by ``lift_height``; hold ``hold_time``. Success: the object rose more than theta_v,
    rotated less than theta_r relative to the hand, and slipped less than ``max_slip``.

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
from preafford.sim.state import Grasp, ObjectState, Push
from preafford.sim.world import World, support_floor_z

#: Largest tilt (rad) of a dropped object (the paper's "small tilt").
PLACE_MAX_TILT = math.radians(5.0)
#: Drop clearance above the support (m).
PLACE_DROP_HEIGHT = 0.005
#: Default distance range (m) of the object's boundary from a feature's entry line.
PLACE_NEAR_DISTANCE = (0.02, 0.15)
#: Objects penetrating the environment deeper than this (m) are rejected as invalid states.
MAX_START_PENETRATION = 0.005
#: Contact queries run every this many steps (they cost about as much as a step).
CONTACT_EVERY = 4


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
    """Safety flags shared by both primitives."""

    fell_off: bool = False  # object ended off the table (below the lowest support, or on the floor)
    gripper_collision: bool = False  # gripper pressed the environment above the force threshold
    start_in_collision: bool = False  # the start pose overlaps something: nothing was executed
    blew_up: bool = False  # non-finite or absurd velocities: the result is meaningless
    max_env_force: float = 0.0  # largest gripper-environment force seen (N)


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
        f = self.flags
        return not (f.fell_off or f.gripper_collision or f.start_in_collision or f.blew_up)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["state_before"] = self.state_before.to_dict()
        d["state_after"] = self.state_after.to_dict()
        d["safe"] = self.safe
        return d


@dataclass
class GraspOutcome:
    success: bool
    state_before: ObjectState
    state_after: ObjectState  # object pose at the end of the hold
    lift: float  # object rise (m)
    rotation: float  # object rotation relative to the hand while lifted and held (rad)
    slip: float  # object motion relative to the hand during lift and hold (m)
    approach_blocked: bool  # the contact guard stopped the approach early
    flags: Flags
    trajectory: Trajectory
    sim_time: float
    reason: str = ""  # why it failed, in words

    def to_dict(self) -> dict:
        d = asdict(self)
        d["state_before"] = self.state_before.to_dict()
        d["state_after"] = self.state_after.to_dict()
        return d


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

    def finish(self) -> None:
        self.traj.record(self.w)


def _start_collides(world: World, runner: _Runner, max_pen: float) -> bool:
    """Step once with the gripper at its start pose and look for overlaps."""
    world.step()
    c = world.contacts()
    runner.traj.record(world)
    return c.max_penetration_gripper > max_pen or c.gripper_env > 0 or c.gripper_object > 0


def _check_state(world: World, state: ObjectState) -> None:
    world.step()
    c = world.contacts()
    if c.max_penetration_object_env > MAX_START_PENETRATION:
        raise ValueError(
            f"object state {state.position} penetrates the scene by "
            f"{c.max_penetration_object_env * 1000:.1f} mm: place the object with place() first"
        )


def _fell_off(world: World, scene: SceneSpec, cfg: SimConfig) -> bool:
    low = world.object_lowest_z()
    return low < support_floor_z(scene) - cfg.fell_off_margin or world.contacts().object_floor > 0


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
    behind = float(np.max((contact[:2] - verts[:, :2]) @ u))
    back = max(0.0, behind) + pc.start_gap + cfg.gripper.finger_width / 2
    start_xy = contact[:2] - u * back
    tip_h = max(contact[2] - pc.below_contact, float(verts[:, 2].min()) + pc.min_tip_height)
    tip_z = cfg.gripper.tip_z
    q = _quat_wxyz(Rotation.from_euler("xyz", [math.pi, 0.0, math.atan2(u[1], u[0])]))
    low = np.array([*start_xy, tip_h + tip_z])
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
        step_len = pc.speed * world.dt
        pos = reached.copy()
        traveled = 0.0
        end_at = horizon
        contact_at = None
        world.gripper.set_velocity(np.array([*(u * pc.speed), 0.0]))
        while traveled < end_at and not runner.flags.blew_up:
            traveled = min(end_at, traveled + step_len)
            pos = reached + np.array([*(u * traveled), 0.0])
            world.gripper.set_target(_pose(pos, q))
            f_env, f_obj = runner.step(pc.collision_force)
            if contact_at is None and f_obj > 0:
                contact_at = traveled
                end_at = min(horizon, contact_at + length)
        world.gripper.set_velocity(np.zeros(3))
        contacted = contact_at is not None
        traveled_after = (traveled - contact_at) if contacted else 0.0
        if not runner.flags.blew_up:
            runner.move(pos, pos + np.array([0.0, 0.0, pc.approach_height]), q, pc.vertical_speed)
            world.gripper.teleport(sapien.Pose([0.0, 0.0, 5.0], [0.0, 1.0, 0.0, 0.0]), 0.0)
            world.settle(sample=lambda: None)
    runner.finish()
    runner.flags.blew_up = runner.flags.blew_up or world.blew_up()
    after = state if runner.flags.blew_up else world.object_state()
    runner.flags.fell_off = (not runner.flags.blew_up) and _fell_off(world, scene, cfg)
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
    reason = ""
    lift = rot = slip = 0.0
    success = False
    if _start_collides(world, runner, gc.start_penetration):
        runner.flags.start_in_collision = True
        reason = "the pre-grasp pose collides with the scene or the object"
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
            reason = "the simulation blew up"
        elif lift <= gc.theta_v:
            reason = f"object rose {lift * 1000:.0f} mm (needs > {gc.theta_v * 1000:.0f} mm)"
        elif rot >= gc.theta_r:
            reason = f"object turned {math.degrees(rot):.0f} deg in the hand"
        elif slip >= gc.max_slip:
            reason = f"object slipped {slip * 1000:.0f} mm in the hand"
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
    "PushOutcome",
    "Trajectory",
    "grasp",
    "grasp_pose",
    "grasp_start_free",
    "place",
    "place_near_random_feature",
    "push",
    "surface_distance",
]
