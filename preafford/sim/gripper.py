"""A floating Franka-hand-like two-finger parallel gripper for SAPIEN 3 (PhysX CPU).

Frame (the grasp frame of eq. 2): origin at the grasp point between the finger pads,
+z the approach direction (palm -> fingertips), +-y the closing direction, x completing a
right-handed frame. The fingertips lie ``GripperConfig.tip_z`` ahead of the origin.

Geometry (defaults in :class:`preafford.config.GripperConfig`):

- palm 0.06 x 0.20 x 0.066 m (x, y, z), behind the fingers;
- two fingers 0.054 m long, 0.02 m wide (x), 0.02 m thick (y), opening 0 - 0.08 m between
  the pads; each fingertip is chamfered on its inner side over its last 12 mm (the pad
  starts 12 mm above the tip; the chamfer runs 16 mm across), so the chamfer's normal is
  53 degrees from horizontal, steeper than the pads' friction cone (mu 1.0): material
  lower than 12 mm above the surface the fingertip rests on cannot be pinched.

Mechanics: a free-root articulation whose root link (the palm) has gravity disabled and is
pulled to a target pose by a 6-DoF drive to the world; two prismatic finger joints are
position-driven. PhysX drive force limits are impulses per step, so limits are passed as
N * timestep (notes/sapien.md).
"""

from __future__ import annotations

import math

import numpy as np
import sapien
import sapien.physx as physx

from preafford.config import GripperConfig, PhysicsConfig

#: Collision group bits (g0 = own type, g1 = types collided with).
GROUP_OBJECT = 1
GROUP_GRIPPER = 2
GROUP_ENV = 4
PALM = "gripper/palm"
FINGER_NAMES = ("gripper/finger_pos", "gripper/finger_neg")


def finger_vertices(cfg: GripperConfig, side: int) -> np.ndarray:
    """Convex hull vertices of one finger in the gripper frame with the pad on y = 0.

    ``side`` is +1 for the finger on +y, -1 for the one on -y.
    """
    z_tip = cfg.tip_z
    z_base = z_tip - cfg.finger_length
    t, run, c = cfg.finger_thickness, cfg.chamfer_run, cfg.pad_clearance
    profile = [(0.0, z_base), (t, z_base), (t, z_tip), (run, z_tip), (0.0, z_tip - c)]
    if run >= t:  # chamfer over the whole thickness: a knife edge at the outer face
        profile = [(0.0, z_base), (t, z_base), (t, z_tip), (0.0, z_tip - c)]
    half_w = cfg.finger_width / 2
    pts = [(x, side * y, z) for x in (-half_w, half_w) for (y, z) in profile]
    return np.asarray(pts, dtype=np.float32)


def _quat_about_z(angle: float) -> list[float]:
    return [math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)]


class Gripper:
    """The gripper inside one SAPIEN scene. Poses are ``sapien.Pose`` of the grasp frame."""

    def __init__(self, scene: sapien.Scene, cfg: GripperConfig, physics: PhysicsConfig) -> None:
        self.cfg = cfg
        self.physics = physics
        dt = physics.timestep
        finger_mat = physx.PhysxMaterial(
            physics.finger_friction, physics.finger_friction, physics.restitution
        )
        palm_mat = physx.PhysxMaterial(
            physics.palm_friction, physics.palm_friction, physics.restitution
        )
        groups = [GROUP_GRIPPER, GROUP_OBJECT | GROUP_ENV, 0, 0]

        root = physx.PhysxArticulationLinkComponent()
        px, py, pz = cfg.palm_size
        palm = physx.PhysxCollisionShapeBox(
            np.array([px / 2, py / 2, pz / 2], np.float32), palm_mat
        )
        z_base = cfg.tip_z - cfg.finger_length
        palm.local_pose = sapien.Pose([0.0, 0.0, z_base - pz / 2])
        palm.density = cfg.palm_mass / (px * py * pz)
        palm.set_collision_groups(groups)
        root.attach(palm)
        root.disable_gravity = True
        root.name = PALM
        root_entity = sapien.Entity()
        root_entity.name = PALM
        root_entity.add_component(root)

        self.fingers: list[physx.PhysxArticulationLinkComponent] = []
        entities = [root_entity]
        for side, name in zip((1, -1), FINGER_NAMES, strict=True):
            link = physx.PhysxArticulationLinkComponent(root)
            verts = finger_vertices(cfg, side)
            shape = physx.PhysxCollisionShapeConvexMesh(verts, np.ones(3, np.float32), finger_mat)
            hull_volume = cfg.finger_width * cfg.finger_thickness * cfg.finger_length
            shape.density = cfg.finger_mass / hull_volume
            shape.set_collision_groups(groups)
            link.attach(shape)
            link.disable_gravity = True
            link.name = name
            joint = link.joint
            joint.type = "prismatic"
            # The joint's x axis points along +-y of the gripper: q = pad offset from centre.
            frame = sapien.Pose([0.0, 0.0, 0.0], _quat_about_z(side * math.pi / 2))
            joint.pose_in_parent = frame
            joint.pose_in_child = frame
            joint.set_limits([[0.0, cfg.max_opening / 2]])
            joint.set_drive_properties(
                cfg.finger_stiffness, cfg.finger_damping, cfg.finger_force_limit
            )
            e = sapien.Entity()
            e.name = name
            e.add_component(link)
            entities.append(e)
            self.fingers.append(link)

        for e in entities:
            scene.add_entity(e)
        self.root = root
        self.articulation = root.articulation
        self.joints = [f.joint for f in self.fingers]
        self.drive = physx.PhysxDriveComponent(root)
        root_entity.add_component(self.drive)
        lin = cfg.drive_force_limit * dt
        for setter in (
            self.drive.set_drive_property_x,
            self.drive.set_drive_property_y,
            self.drive.set_drive_property_z,
        ):
            setter(cfg.drive_stiffness, cfg.drive_damping, lin)
        self.drive.set_drive_property_slerp(
            cfg.rot_stiffness, cfg.rot_damping, cfg.rot_force_limit * dt
        )
        self.link_names = {PALM, *FINGER_NAMES}

    # ------------------------------------------------------------------ commands
    def teleport(self, pose: sapien.Pose, opening: float) -> None:
        """Place the gripper at ``pose`` with the pads ``opening`` apart, at rest."""
        q = float(np.clip(opening, 0.0, self.cfg.max_opening)) / 2
        self.articulation.set_root_pose(pose)
        self.articulation.set_qpos(np.array([q, q], np.float32))
        self.articulation.set_qvel(np.zeros(2, np.float32))
        self.articulation.set_root_linear_velocity(np.zeros(3, np.float32))
        self.articulation.set_root_angular_velocity(np.zeros(3, np.float32))
        self.drive.set_drive_target(pose)
        self.set_opening(opening)

    def set_target(self, pose: sapien.Pose) -> None:
        self.drive.set_drive_target(pose)

    def set_velocity(self, linear: np.ndarray) -> None:
        """Velocity feed-forward of the root drive (m/s), no rotation."""
        self.drive.set_drive_velocity_target(
            np.asarray(linear, np.float32), np.zeros(3, np.float32)
        )

    def set_opening(self, opening: float) -> None:
        q = float(np.clip(opening, 0.0, self.cfg.max_opening)) / 2
        for j in self.joints:
            j.set_drive_target(q)

    # ------------------------------------------------------------------ readings
    def pose(self) -> sapien.Pose:
        return self.root.entity_pose

    def opening(self) -> float:
        return float(np.sum(self.articulation.qpos))


def swept_boxes(
    cfg: GripperConfig,
    approach_distance: float,
    margin: float = 0.002,
    opening: float | None = None,
    clearance: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """The gripper's boxes in its own frame, swept ``approach_distance`` back along its
    approach: (B, 3) lower and upper corners, the two fingers ``opening`` apart (default
    ``max_opening``) and the palm; closed fingers (opening 0) touch and are one box. Each
    box is shrunk by ``margin`` (m) and grown by ``clearance`` (m) across the approach
    (see :func:`swept_hits`). The fingertip chamfer is ignored (the finger is taken as
    its bounding box), which errs on the side of a collision."""
    z_base = cfg.tip_z - cfg.finger_length
    half_open = (cfg.max_opening if opening is None else opening) / 2
    px, py, pz = cfg.palm_size
    m = margin
    g = m - clearance  # the across-approach shrink
    fx = cfg.finger_width / 2 - g
    outer = half_open + cfg.finger_thickness - g
    z_lo = z_base - approach_distance + m
    if half_open > 0:
        inner = half_open + g
        fingers = [([-fx, inner, z_lo], [fx, outer, cfg.tip_z - m])]
        fingers.append(([-fx, -outer, z_lo], [fx, -inner, cfg.tip_z - m]))
    else:  # grown on its outer faces only
        fingers = [([-fx, -outer, z_lo], [fx, outer, cfg.tip_z - m])]
    palm = ([-px / 2 + g, -py / 2 + g, z_lo - pz], [px / 2 - g, py / 2 - g, z_base - m])
    boxes = [*fingers, palm]
    return np.array([lo for lo, _ in boxes]), np.array([hi for _, hi in boxes])


def swept_hits(
    cfg: GripperConfig,
    points: np.ndarray,
    rotations: np.ndarray,
    origins: np.ndarray,
    approach_distance: float,
    margin: float = 0.002,
    opening: float | None = None,
    slide: float | np.ndarray = 0.0,
    clearance: float = 0.0,
    slide_axis: int = 0,
) -> np.ndarray:
    """How many ``points`` (N, 3) lie inside the volume the gripper sweeps while it
    approaches each pose: fingers ``opening`` apart (default ``max_opening``: a grasp) and
    the palm (:func:`swept_boxes`), moved from ``approach_distance`` behind the pose to
    it, then ``slide`` (m, scalar or (M,)) along its own +x (a push: fingers down, x along
    the push), or +y with ``slide_axis`` 1 (a narrow push). Poses are ``rotations``
    (M, 3, 3) (columns: gripper x, closing y, approach z in the world) and ``origins``
    (M, 3). Boxes are shrunk by ``margin`` (m) so points on a pad's surface do not count.
    Returns (M,) counts; a motion with hits would start in, or run into, what was seen.
    ``clearance`` (m) grows every box across the approach (along the gripper's x and y) on
    each side: sparse points of a surface the gripper only grazes fall between them."""
    pts = np.asarray(points, np.float64)
    rot = np.asarray(rotations, np.float64)
    org = np.asarray(origins, np.float64)
    local = np.matmul(pts[None] - org[:, None], rot)  # (M, N, 3); einsum is ~8x slower
    x, y, z = local[..., 0], local[..., 1], local[..., 2]
    reach = np.broadcast_to(np.asarray(slide, np.float64), (len(org),))[:, None]
    lo, hi = swept_boxes(cfg, approach_distance, margin, opening, clearance)

    def within(b: int, a: np.ndarray, axis: int, grow: np.ndarray | float = 0.0) -> np.ndarray:
        return (a > lo[b, axis]) & (a < hi[b, axis] + grow)

    if slide_axis not in (0, 1):
        raise ValueError(f"slide_axis must be 0 (x) or 1 (y), got {slide_axis!r}")
    grow_x, grow_y = (reach, 0.0) if slide_axis == 0 else (0.0, reach)
    # The finger boxes share their x and z ranges: test those once (the hot path of the
    # necessity check's collision check).
    fingers = within(0, x, 0, grow_x) & within(0, z, 2)
    across = within(0, y, 1, grow_y)
    for b in range(1, len(lo) - 1):
        across |= within(b, y, 1, grow_y)
    palm = within(-1, x, 0, grow_x) & within(-1, y, 1, grow_y) & within(-1, z, 2)
    return ((fingers & across) | palm).sum(-1)


def swept_columns(
    cfg: GripperConfig,
    tops: np.ndarray,
    rotations: np.ndarray,
    origins: np.ndarray,
    approach_distance: float,
    margin: float = 0.002,
    floors: np.ndarray | float | None = None,
) -> np.ndarray:
    """How many solid columns the open gripper's volume enters while it approaches each
    pose: a column stands under each of ``tops`` (N, 3), a seen surface point taken as
    the top of solid matter reaching down from it (a height field), without end or down
    to ``floors`` (world z, scalar or (N,)). Poses and the swept volume as in
    :func:`swept_hits`; the test is exact for the boxes (no sampling down the column).
    Returns (M,) counts."""
    tops = np.asarray(tops, np.float64)
    rot = np.asarray(rotations, np.float64)
    lo, hi = swept_boxes(cfg, approach_distance, margin)
    q0 = np.matmul(tops[None] - np.asarray(origins, np.float64)[:, None], rot)  # (M, N, 3)
    d = rot[:, 2, :]  # (M, 3): the world's +z in the gripper frame, the column's axis
    flat = np.abs(d) < 1e-9
    safe = np.where(flat, 1.0, d)[:, None, None, :]  # (M, 1, 1, 3)
    # Along the column, q0 + t d with t <= 0 (down from its top): the slab interval of
    # each box axis, for each box.
    t1 = (lo[None, None] - q0[:, :, None]) / safe  # (M, N, 3 boxes, 3 axes)
    t2 = (hi[None, None] - q0[:, :, None]) / safe
    enter, leave = np.minimum(t1, t2), np.maximum(t1, t2)
    # An axis the column runs across (d ~ 0) holds it at all t, or never.
    inside = (q0[:, :, None] > lo[None, None]) & (q0[:, :, None] < hi[None, None])
    fl = np.broadcast_to(flat[:, None, None, :], enter.shape)
    enter = np.where(fl, np.where(inside, -np.inf, np.inf), enter)
    leave = np.where(fl, np.where(inside, np.inf, -np.inf), leave)
    t_in = enter.max(-1)
    if floors is not None:  # the column ends at its floor: t >= floor - top
        depth = np.broadcast_to(np.asarray(floors, np.float64), tops.shape[:1]) - tops[:, 2]
        t_in = np.maximum(t_in, depth[None, :, None])
    t_out = np.minimum(leave.min(-1), 0.0)
    return (t_in < t_out).any(-1).sum(-1)
