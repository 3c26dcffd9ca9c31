"""Random actions as the paper's data collection draws them (section III-F).

Grasps: a contact point on the visible surface and an approach direction drawn from the
hemisphere above the point's tangent plane (the gripper approaches against the surface
normal, tilted by up to 90 degrees), with a uniformly random rotation about the approach.

Pushes: a contact point on the visible surface and a horizontal displacement with a
normally distributed length; optionally the direction is preset towards a feature with a
Gaussian angular spread (the paper does this in 30% of pre-grasp trials).

Pivots (the wall pivot, an extension primitive, not in the paper): a contact point and a
horizontal direction, uniform or around a feature's direction like pushes;
:func:`pivot_contact` gives the scripted contact on the end face away from the wall.

The samplers take surface points with normals (from an Observation, or from the mesh via
:func:`surface_samples` when no camera is involved), so they never read simulator state.
"""

from __future__ import annotations

import math

import numpy as np
import trimesh

from preafford.config import DEFAULT_SIM
from preafford.geometry.objects import ObjectSpec
from preafford.sim.state import (
    MIN_DIRECTION_NORM,
    Grasp,
    ObjectState,
    Pivot,
    Push,
    finite_vector,
    grasp_euler,
)

#: Mean and standard deviation of the push length (m), and its clip range.
PUSH_LENGTH_MEAN = 0.20
PUSH_LENGTH_STD = 0.08
PUSH_LENGTH_RANGE = (0.03, 0.40)
#: Angular spread (rad) of pushes preset towards a feature.
PUSH_FEATURE_ANGLE_STD = math.radians(20.0)
#: Angular spread (rad) of pivot directions preset towards a feature.
PIVOT_FEATURE_ANGLE_STD = math.radians(20.0)
#: The scripted pivot contact is found by a ray along the direction that starts this far
#: (m) behind the object.
PIVOT_RAY_START = 1.0


def surface_samples(
    obj: ObjectSpec,
    state: ObjectState,
    n: int,
    rng: np.random.Generator,
    min_normal_z: float = -0.3,
) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals on the object's surface in the world, not facing down.

    A stand-in for the camera's visible surface where tests need one without rendering.
    """
    from scipy.spatial.transform import Rotation

    mesh = obj.trimesh()
    rot = Rotation.from_quat(np.roll(np.asarray(state.quat), -1))
    seed = int(rng.integers(0, 2**31 - 1))
    pts, faces = trimesh.sample.sample_surface(mesh, max(4 * n, 64), seed=seed)
    pts_w = rot.apply(pts) + np.asarray(state.position)
    nrm_w = rot.apply(mesh.face_normals[faces])
    keep = nrm_w[:, 2] >= min_normal_z
    pts_w, nrm_w = pts_w[keep], nrm_w[keep]
    idx = rng.choice(len(pts_w), size=min(n, len(pts_w)), replace=False)
    return pts_w[idx], nrm_w[idx]


def hemisphere_direction(normal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A unit vector drawn uniformly from the hemisphere around ``normal``."""
    v = rng.normal(size=3)
    v /= np.linalg.norm(v)
    return v if v @ normal >= 0 else -v


def sample_grasp(point: np.ndarray, normal: np.ndarray, rng: np.random.Generator) -> Grasp:
    """A grasp at ``point`` approaching from the hemisphere above its tangent plane."""
    n = np.asarray(normal, dtype=float)
    n = n / max(np.linalg.norm(n), 1e-9)
    approach = -hemisphere_direction(n, rng)
    helper = np.array([1.0, 0.0, 0.0]) if abs(approach[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(approach, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(approach, e1)
    phi = rng.uniform(0.0, math.pi)  # closing axis is symmetric under a half turn
    closing = math.cos(phi) * e1 + math.sin(phi) * e2
    return Grasp(tuple(map(float, point)), grasp_euler(approach, closing))


def sample_push(
    point: np.ndarray, rng: np.random.Generator, toward: np.ndarray | None = None
) -> Push:
    """A push at ``point`` with a normally distributed length; direction uniform, or
    around the horizontal unit vector ``toward`` with a Gaussian spread."""
    if toward is None:
        ang = rng.uniform(-math.pi, math.pi)
    else:
        ang = math.atan2(float(toward[1]), float(toward[0])) + rng.normal(
            0.0, PUSH_FEATURE_ANGLE_STD
        )
    length = float(np.clip(rng.normal(PUSH_LENGTH_MEAN, PUSH_LENGTH_STD), *PUSH_LENGTH_RANGE))
    return Push(tuple(map(float, point)), (length * math.cos(ang), length * math.sin(ang)))


def axis_grasps(
    obj: ObjectSpec,
    state: ObjectState,
    inset: float = 0.02,
    lateral: tuple[float, ...] = (-0.3, 0.0, 0.3),
) -> list[Grasp]:
    """Grasps aligned with the object's own axes: at both ends of its longest axis and of
    its middle axis, approaching along that axis, closing across its thinnest axis.

    These are the grasps a flat object offers once part of it overhangs or is raised;
    ``inset`` (m) is how far inside the end the grasp point lies, ``lateral`` the offsets
    across the end as fractions of its half width.
    """
    from scipy.spatial.transform import Rotation

    rot = Rotation.from_quat(np.roll(np.asarray(state.quat), -1))
    center = np.asarray(state.position)
    ext = obj.extents
    thin, mid, long_ = np.argsort(ext)
    axes = np.eye(3)
    out: list[Grasp] = []
    for along, across in ((long_, mid), (mid, long_)):
        for sign in (1.0, -1.0):
            end = axes[along] * sign
            for frac in lateral:
                local = end * (ext[along] / 2 - inset) + axes[across] * frac * ext[across] / 2
                out.append(
                    Grasp(
                        tuple(map(float, rot.apply(local) + center)),
                        grasp_euler(-rot.apply(end), rot.apply(axes[thin])),
                    )
                )
    return out


def _direction_angle(rng: np.random.Generator, toward: np.ndarray | None, std: float) -> float:
    if toward is None:
        return float(rng.uniform(-math.pi, math.pi))
    return math.atan2(float(toward[1]), float(toward[0])) + float(rng.normal(0.0, std))


def sample_pivot(
    point: np.ndarray, rng: np.random.Generator, toward: np.ndarray | None = None
) -> Pivot:
    """A pivot at ``point`` whose direction is uniform, or around the horizontal vector
    ``toward`` (e.g. a feature's approach) with a Gaussian spread of
    ``PIVOT_FEATURE_ANGLE_STD``."""
    ang = _direction_angle(rng, toward, PIVOT_FEATURE_ANGLE_STD)
    return Pivot(tuple(map(float, point)), (math.cos(ang), math.sin(ang)))


#: How far (m) :func:`observed_pivot_point` lowers a point at most: below
#: ``PivotConfig.max_contact_distance`` (0.02 m), so the contact stays on the object.
PIVOT_MAX_DROP = 0.015


def observed_pivot_point(
    points: np.ndarray,
    is_object: np.ndarray,
    index: int,
    height_fraction: float = DEFAULT_SIM.pivot.contact_height_fraction,
) -> tuple[float, float, float]:
    """The pivot contact a learned module means by observed object point ``index``: the
    point, lowered to ``height_fraction`` of the observed object's height above its
    lowest seen point when it lies higher (a point on the top face names the line the
    fingers come along; they press the end face at that height, see
    ``PivotConfig.contact_height_fraction``), by at most ``PIVOT_MAX_DROP`` (the contact
    stays within the primitive's reach of the surface). Reads only the observation."""
    if not 0.0 < height_fraction < 1.0:
        raise ValueError(f"height_fraction must be in (0, 1), got {height_fraction}")
    z = np.asarray(points)[np.asarray(is_object, bool), 2]
    if not len(z) or not bool(is_object[index]):
        raise ValueError(f"point {index} is not an observed object point")
    x, y, pz = (float(v) for v in points[index])
    lowered = float(z.min()) + height_fraction * float(z.max() - z.min())
    return (x, y, min(pz, max(lowered, pz - PIVOT_MAX_DROP)))


def pivot_contact(
    obj: ObjectSpec,
    state: ObjectState,
    toward: np.ndarray | tuple[float, float],
    height_fraction: float = DEFAULT_SIM.pivot.contact_height_fraction,
) -> tuple[float, float, float]:
    """The scripted pivot contact (an oracle, like :func:`axis_grasps`): the point on the
    object's end face away from ``toward`` (the horizontal direction to the wall), on the
    vertical plane along ``toward`` through ``state.position``, ``height_fraction`` of the
    object's thickness above its lowest point.

    Raises ValueError when ``toward`` is not a non-zero horizontal vector or no face of the
    object lies at that height.
    """
    from scipy.spatial.transform import Rotation

    d = finite_vector(toward, 2, "pivot direction")
    norm = float(np.linalg.norm(d))
    if norm < MIN_DIRECTION_NORM:
        raise ValueError("pivot direction must be a non-zero horizontal vector")
    if not 0.0 < height_fraction < 1.0:
        raise ValueError(f"height_fraction must be in (0, 1), got {height_fraction}")
    u = np.array([d[0] / norm, d[1] / norm, 0.0])
    rot = Rotation.from_quat(np.roll(np.asarray(state.quat), -1))
    verts = rot.apply(obj.vertices) + np.asarray(state.position)
    low, high = float(verts[:, 2].min()), float(verts[:, 2].max())
    center = np.asarray(state.position, dtype=float)
    rear = float(np.min(verts @ u))
    origin = center + u * (rear - float(center @ u) - PIVOT_RAY_START)
    origin[2] = low + height_fraction * (high - low)
    mesh = obj.trimesh()
    mesh.apply_transform(_pose_matrix(rot.as_matrix(), center))
    hits, _, _ = mesh.ray.intersects_location(origin[None], u[None])
    if len(hits) == 0:
        raise ValueError(
            f"no face of {obj.name!r} at height {origin[2]:.4f} m along {u[:2].tolist()}"
        )
    first = hits[int(np.argmin((hits - origin) @ u))]
    return tuple(float(v) for v in first)


def _pose_matrix(rot: np.ndarray, position: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rot
    m[:3, 3] = position
    return m
