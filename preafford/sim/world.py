"""Build a fresh SAPIEN (PhysX CPU) world from (SceneSpec, ObjectSpec, ObjectState).

Every simulated trial builds its own world (1-2 ms): only a fresh scene is bit-for-bit
deterministic (a reused scene drifts by millimetres, notes/sapien.md), which makes every
trial reproducible, replay exact and data collection embarrassingly parallel.

Entity names classify contacts: ``object``, ``gripper/...``, ``env/<box name>``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import sapien
import sapien.physx as physx

from preafford.config import DEFAULT_SIM, PhysicsConfig, SimConfig
from preafford.geometry.objects import ObjectSpec
from preafford.geometry.scenes import SceneSpec
from preafford.sim.gripper import GROUP_ENV, GROUP_GRIPPER, GROUP_OBJECT, Gripper
from preafford.sim.state import ObjectState

OBJECT = "object"
ENV_PREFIX = "env/"
FLOOR = "env/floor"

_configured: PhysicsConfig | None = None


def configure_physx(physics: PhysicsConfig) -> None:
    """Set PhysX's process-global defaults (read when bodies and shapes are created)."""
    global _configured
    if _configured == physics:
        return
    physx.set_scene_config(
        enable_pcm=True, enable_tgs=True, enable_ccd=False, enable_enhanced_determinism=False
    )
    physx.set_shape_config(contact_offset=physics.contact_offset, rest_offset=0.0)
    physx.set_body_config(
        solver_position_iterations=physics.solver_position_iterations,
        solver_velocity_iterations=physics.solver_velocity_iterations,
        sleep_threshold=0.0,
    )
    physx.set_default_material(0.5, 0.5, physics.restitution)
    _configured = physics


def pose_of(state: ObjectState) -> sapien.Pose:
    return sapien.Pose(np.asarray(state.position, np.float32), np.asarray(state.quat, np.float32))


def state_of(pose: sapien.Pose) -> ObjectState:
    return ObjectState(tuple(float(v) for v in pose.p), tuple(float(v) for v in pose.q))


def support_floor_z(scene: SceneSpec) -> float:
    """Lowest top surface of any support other than the floor (a slot's floor, else the table)."""
    tops = [
        float(b.corners()[:, 2].max()) for b in scene.boxes if b.role in ("table", "slot_floor")
    ]
    return min(tops)


def off_scene(scene: SceneSpec, position, margin: float) -> bool:
    """Whether ``position``'s xy lies outside the rectangle around every box but the floor
    (grown by ``margin``, m): an object there is in flight or on the floor, never on the
    table, a wall, a ramp or in a slot."""
    corners = np.concatenate([b.corners() for b in scene.boxes if b.role != "floor"])
    lo, hi = corners[:, :2].min(axis=0) - margin, corners[:, :2].max(axis=0) + margin
    xy = np.asarray(position, dtype=float)[:2]
    return bool(np.any(xy < lo) or np.any(xy > hi))


@dataclass
class ContactSummary:
    """Largest contact forces (N) between body classes over the queried step."""

    gripper_env: float = 0.0
    gripper_object: float = 0.0
    object_floor: float = 0.0
    max_penetration_gripper: float = 0.0  # m, positive = overlap
    max_penetration_object_env: float = 0.0


class World:
    """One scene: static boxes, the object and (optionally) the gripper."""

    def __init__(
        self,
        scene: SceneSpec,
        obj: ObjectSpec,
        state: ObjectState,
        cfg: SimConfig = DEFAULT_SIM,
        with_gripper: bool = True,
    ) -> None:
        configure_physx(cfg.physics)
        self.spec = scene
        self.obj_spec = obj
        self.cfg = cfg
        self.dt = cfg.physics.timestep
        self.scene = sapien.Scene([physx.PhysxCpuSystem()])
        self.scene.set_timestep(self.dt)
        restitution = cfg.physics.restitution
        env_groups = [GROUP_ENV, GROUP_OBJECT | GROUP_GRIPPER, 0, 0]
        for box in scene.boxes:
            comp = physx.PhysxRigidStaticComponent()
            mat = physx.PhysxMaterial(box.friction, box.friction, restitution)
            shape = physx.PhysxCollisionShapeBox(np.asarray(box.half_size, np.float32), mat)
            shape.set_collision_groups(env_groups)
            comp.attach(shape)
            e = sapien.Entity()
            e.name = ENV_PREFIX + box.name
            e.add_component(comp)
            e.set_pose(
                sapien.Pose(np.asarray(box.center, np.float32), np.asarray(box.quat, np.float32))
            )
            self.scene.add_entity(e)

        body = physx.PhysxRigidDynamicComponent()
        mat = physx.PhysxMaterial(obj.friction, obj.friction, restitution)
        obj_groups = [GROUP_OBJECT, GROUP_OBJECT | GROUP_GRIPPER | GROUP_ENV, 0, 0]
        for part in obj.parts:
            shape = physx.PhysxCollisionShapeConvexMesh(
                np.asarray(part, np.float32), np.ones(3, np.float32), mat
            )
            shape.set_collision_groups(obj_groups)
            body.attach(shape)
        _set_mass(body, obj)
        body.set_solver_position_iterations(cfg.physics.solver_position_iterations)
        e = sapien.Entity()
        e.name = OBJECT
        e.add_component(body)
        e.set_pose(pose_of(state))
        self.scene.add_entity(e)
        self.body = body
        self.object_entity = e
        self.gripper = Gripper(self.scene, cfg.gripper, cfg.physics) if with_gripper else None
        if self.gripper is not None:
            # Park the gripper far above the scene until a primitive places it.
            self.gripper.teleport(sapien.Pose([0.0, 0.0, 5.0], [0.0, 1.0, 0.0, 0.0]), 0.0)
        self.time = 0.0

    # ------------------------------------------------------------------ stepping
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.scene.step()
        self.time += n * self.dt

    # ------------------------------------------------------------------ readings
    def object_pose(self) -> sapien.Pose:
        return self.object_entity.pose

    def object_state(self) -> ObjectState:
        return state_of(self.object_entity.pose)

    def object_speed(self) -> tuple[float, float]:
        v = np.asarray(self.body.linear_velocity, dtype=float)
        w = np.asarray(self.body.angular_velocity, dtype=float)
        return float(np.linalg.norm(v)), float(np.linalg.norm(w))

    def blew_up(self) -> bool:
        """Non-finite pose or speeds beyond the configured limits."""
        lin, ang = self.object_speed()
        p = np.asarray(self.object_entity.pose.p, dtype=float)
        bad = not (math.isfinite(lin) and math.isfinite(ang) and np.all(np.isfinite(p)))
        bad = (
            bad
            or lin > self.cfg.physics.max_linear_speed
            or ang > self.cfg.physics.max_angular_speed
        )
        if self.gripper is not None:
            g = np.asarray(self.gripper.pose().p, dtype=float)
            bad = bad or not np.all(np.isfinite(g)) or float(np.abs(g).max()) > 50.0
        return bool(bad)

    def object_lowest_z(self) -> float:
        pose = self.object_entity.pose
        rot = pose.to_transformation_matrix()[:3, :3]
        return float((self.obj_spec.vertices @ rot.T)[:, 2].min() + pose.p[2])

    def contacts(self) -> ContactSummary:
        """Classify the current contacts into the forces the outcomes report."""
        out = ContactSummary()
        for c in self.scene.get_contacts():
            a, b = c.bodies[0].entity.name, c.bodies[1].entity.name
            impulse = 0.0
            min_sep = 0.0
            for p in c.points:
                impulse += float(np.linalg.norm(p.impulse))
                min_sep = min(min_sep, float(p.separation))
            force = impulse / self.dt
            kinds = {_kind(a), _kind(b)}
            if kinds == {"gripper", "env"}:
                out.gripper_env = max(out.gripper_env, force)
                out.max_penetration_gripper = max(out.max_penetration_gripper, -min_sep)
            elif kinds == {"gripper", "object"}:
                out.gripper_object = max(out.gripper_object, force)
                out.max_penetration_gripper = max(out.max_penetration_gripper, -min_sep)
            elif kinds == {"object", "env"}:
                if FLOOR in (a, b):
                    out.object_floor = max(out.object_floor, force)
                out.max_penetration_object_env = max(out.max_penetration_object_env, -min_sep)
        return out

    # ------------------------------------------------------------------ settling
    def settle(self, max_time: float | None = None, sample=None) -> bool:
        """Step until the object rests (returns True) or ``max_time`` passes (False).

        ``sample`` is called after each step (for trajectory recording).
        """
        phys = self.cfg.physics
        max_steps = int(round((phys.max_settle_time if max_time is None else max_time) / self.dt))
        window = max(1, int(round(phys.settle_window / self.dt)))
        calm = 0
        for _ in range(max_steps):
            self.step()
            if sample is not None:
                sample()
            lin, ang = self.object_speed()
            if self.blew_up():
                return False
            calm = (
                calm + 1 if (lin < phys.rest_linear_speed and ang < phys.rest_angular_speed) else 0
            )
            if calm >= window:
                return True
        return False


def _kind(name: str) -> str:
    if name == OBJECT:
        return "object"
    if name.startswith("gripper/"):
        return "gripper"
    return "env"


def _set_mass(body: physx.PhysxRigidDynamicComponent, obj: ObjectSpec) -> None:
    """Mass, centre of mass and principal inertia from the spec (not from part densities,
    which would double count overlapping parts)."""
    evals, evecs = np.linalg.eigh(obj.inertia)
    if np.linalg.det(evecs) < 0:
        evecs[:, 0] = -evecs[:, 0]
    rot = evecs
    # Rotation matrix -> quaternion (w, x, y, z).
    m = rot
    w = math.sqrt(max(0.0, 1 + m[0, 0] + m[1, 1] + m[2, 2])) / 2
    if w > 1e-6:
        x = (m[2, 1] - m[1, 2]) / (4 * w)
        y = (m[0, 2] - m[2, 0]) / (4 * w)
        z = (m[1, 0] - m[0, 1]) / (4 * w)
        q = [w, x, y, z]
    else:
        from scipy.spatial.transform import Rotation

        x, y, z, w = Rotation.from_matrix(m).as_quat()
        q = [w, x, y, z]
    floor = obj.mass * 1e-8  # keep PhysX happy with degenerate (flat) inertia
    body.set_mass(float(obj.mass))
    body.set_cmass_local_pose(
        sapien.Pose(np.asarray(obj.com, np.float32), np.asarray(q, np.float32))
    )
    body.set_inertia(np.maximum(evals, floor).astype(np.float32))
