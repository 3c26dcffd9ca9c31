"""A virtual RGB-D camera: a seeded viewpoint, an exact ray cast, a labelled point cloud.

:func:`observe` looks at an object resting in a scene from a randomly drawn viewpoint
and returns an :class:`Observation`: exactly ``n_points`` points with normals, colours
and an exact object / environment label per point.

Frames
------
* **World frame** (what :class:`Observation` holds): ``points``, ``normals``,
  ``camera_position`` and ``camera_target`` are in the world frame of the scene, metres,
  z up, the same frame as :class:`~preafford.geometry.scenes.SceneSpec` and
  :class:`~preafford.sim.state.ObjectState`.
* **Camera frame** (OpenCV): x right, y down, z forward (along the optical axis);
  ``camera_rotation`` is the world-from-camera rotation, its columns those three axes in
  world coordinates. Pixel ``(u, v)`` covers ``[u, u + 1) x [v, v + 1)``; its centre is
  at ``u + 0.5``; ``cx = width / 2``, ``cy = height / 2`` and ``fx = fy`` (square
  pixels) from the vertical field of view.
* **Network frame**: the learned modules see points in an object-centred,
  gravity-aligned frame. Its origin is :func:`network_frame` (the xy centroid of the
  object points, at the table-top height ``scene.table_top``); its axes are the world
  axes. That one function defines it; :func:`to_network_frame` /
  :func:`from_network_frame` move points into and out of it.

Viewpoint (all draws uniform, from ``seed``)
--------------------------------------------
look-at target = object centre (``state.position``) + a jitter in
``[-look_at_jitter, look_at_jitter]`` per axis; the camera sits ``distance`` from it at
``elevation`` above the horizontal and ``azimuth`` about world z, looking at the target
with world z as "up". If the object shows fewer than ``min_object_pixels`` pixels (it
is occluded, or out of view), the viewpoint is drawn again, deterministically, up to
``max_view_attempts`` times, and then :func:`observe` raises ``ValueError``.

Ray casting (Open3D's CPU ``RaycastingScene``, Embree)
-------------------------------------------------------
Every call builds one geometry per scene box (12 triangles) and one for the object
(its mesh moved by the state's pose), so each hit's geometry id tells exactly which box
or the object it hit. The camera is 3-5 m away and only the *crop region* around the
object is kept, so rendering the whole image would waste almost every ray. Instead:

1. The crop region (see below) is projected into the configured image; its 8
   bounding corners give a pixel window that contains every pixel whose ray can hit
   the region. Rays are cast only through that window, on the pixel grid of the full
   image supersampled by an integer factor ``s_env >= 1`` (chosen so the window holds
   about ``crop_rays`` rays). Because the window contains the whole projection of the
   region, the hits kept are **exactly those of rendering the full
   ``(s_env * width) x (s_env * height)`` image and cropping**.
2. The object appears small at 3-5 m (a phone covers a few hundred pixels of a
   448 x 448 image). If the window grid holds fewer than ``object_oversample`` times
   the wanted number of object points, a second grid, supersampled by
   ``s_obj > s_env``, is cast through the object's own projected bounding window and
   the object points are taken from it (the environment points always come from the
   first grid). Again this equals rendering the full image at ``s_obj`` and keeping the
   object pixels. Both factors are capped so a grid never exceeds ``max_rays`` rays,
   and are recorded in ``Observation.supersample``.

Each ray hits the first surface along it in the full scene, so occlusion is exact.

Crop region
-----------
A vertical cylinder about the object centre: horizontal radius ``crop_radius`` (grown,
if needed, to cover the whole object), z from ``table_top - crop_z_below`` to
``table_top + crop_z_above`` (grown to cover the whole object). The band below the top
keeps slot floors and drops the room floor seen past the table edge. An object whose
centre is not within ``crop_radius`` of the table (any box other than the floor), or
outside that z band, is rejected with ``ValueError``: the camera observes the table
around the object.

Sampling
--------
``n_obj = ceil(min_object_share * n_points)`` object points are drawn without
replacement from the object hits (all of them when fewer are visible), the rest from
the environment hits without replacement; when there are too few environment hits the
remainder is filled with further object hits, and only when the hits in total are fewer
than ``n_points`` are points drawn with replacement. The object points come first in
the arrays. Depth noise (Gaussian, ``depth_noise_std`` metres, along the z-depth) is
added to the chosen points. Same ``(scene, obj, state, seed, config)`` -> bit-identical
arrays.

Colour: the box role's colour (``Box.color``) or ``obj.color``, Lambertian-shaded by a
fixed world light, ``albedo * (ambient + (1 - ambient) * max(0, n . l))``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from preafford.geometry.objects import ObjectSpec
from preafford.geometry.scenes import Box, SceneSpec, quat_to_matrix
from preafford.sim.state import ObjectState

__all__ = [
    "CameraConfig",
    "Intrinsics",
    "Observation",
    "from_network_frame",
    "network_frame",
    "observe",
    "to_network_frame",
]

_STREAM = 0xCA3E7A  # seed-stream tag of the camera, so its draws differ from other modules'
_INVALID = o3d.t.geometry.RaycastingScene.INVALID_ID
_OBJECT_MARGIN = 0.01  # m the crop region reaches beyond the object's own bounds

# Triangles of a box over Box.corners() (corner index 4*ix + 2*iy + iz), outward winding.
_BOX_FACES = np.array(
    [
        [0, 1, 3], [0, 3, 2],  # -x
        [4, 6, 7], [4, 7, 5],  # +x
        [0, 4, 5], [0, 5, 1],  # -y
        [2, 3, 7], [2, 7, 6],  # +y
        [0, 2, 6], [0, 6, 4],  # -z
        [1, 5, 7], [1, 7, 3],  # +z
    ],
    dtype=np.uint32,
)  # fmt: skip


def _pair(value: Any, name: str) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"CameraConfig.{name} must be a (low, high) pair, got {value!r}") from exc
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo > hi:
        raise ValueError(
            f"CameraConfig.{name} must be finite with low <= high, got ({lo}, {hi}); "
            "swap the two values or give a valid range"
        )
    return lo, hi


@dataclass(frozen=True)
class CameraConfig:
    """How the virtual camera is placed and what it returns. Lengths in metres."""

    # Distance from the camera to its look-at target, drawn uniformly (paper: 3-5 m).
    distance_range: tuple[float, float] = (3.0, 5.0)
    # Camera elevation above the horizontal plane, degrees, drawn uniformly. Must lie in
    # (0, 90): the camera looks down at the table and world z stays its "up".
    elevation_range_deg: tuple[float, float] = (35.0, 65.0)
    # Camera azimuth about world z, degrees, drawn uniformly (the full circle by default).
    azimuth_range_deg: tuple[float, float] = (0.0, 360.0)
    # The look-at target is the object centre plus a uniform offset in [-j, j] per axis.
    look_at_jitter: float = 0.05
    # Vertical field of view, degrees (the official code's 35).
    vfov_deg: float = 35.0
    # Size of the configured image, pixels (the official code's 448 x 448). Rays are cast
    # only through the crop window of this image, at this pixel pitch or finer.
    width: int = 448
    height: int = 448
    # Horizontal radius of the kept region around the object centre; grown, if needed,
    # to cover the whole object.
    crop_radius: float = 0.4
    # The kept z band: from table_top - crop_z_below to table_top + crop_z_above (grown to
    # cover the whole object). Below the top it keeps slot floors (<= 0.14 m deep).
    crop_z_below: float = 0.15
    crop_z_above: float = 0.25
    # Number of points in every observation.
    n_points: int = 4096
    # At least this share of the points are object points whenever that many object
    # pixels are visible (object points are drawn first, without replacement).
    min_object_share: float = 0.5
    # Standard deviation of the Gaussian depth noise, metres (0 turns it off).
    depth_noise_std: float = 0.001
    # Rays cast through the crop window (sets the supersampling factor s_env >= 1).
    crop_rays: int = 20_000
    # The object is supersampled until it yields this many times the wanted number of
    # object points (or max_rays is reached).
    object_oversample: float = 2.0
    # The most rays one grid may hold (caps the supersampling factors).
    max_rays: int = 65_536
    # A viewpoint showing fewer object pixels (at the configured resolution) is redrawn.
    min_object_pixels: float = 10.0
    # How many viewpoints are tried before observe() raises ValueError.
    max_view_attempts: int = 8
    # Lambertian shading: ambient share of the light, and the light's world direction
    # (pointing from the surface towards the light).
    ambient: float = 0.3
    light_direction: tuple[float, float, float] = (0.25, 0.15, 1.0)

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        d = _pair(self.distance_range, "distance_range")
        if d[0] <= 0:
            raise ValueError(
                f"CameraConfig.distance_range must be positive, got {d}; "
                "the paper uses (3.0, 5.0) metres"
            )
        set_(self, "distance_range", d)
        e = _pair(self.elevation_range_deg, "elevation_range_deg")
        if not (0.0 < e[0] and e[1] < 90.0):
            raise ValueError(
                f"CameraConfig.elevation_range_deg must lie strictly between 0 and 90 degrees, "
                f"got {e}; use e.g. (35.0, 65.0)"
            )
        set_(self, "elevation_range_deg", e)
        set_(self, "azimuth_range_deg", _pair(self.azimuth_range_deg, "azimuth_range_deg"))
        if not (0.0 < self.vfov_deg < 170.0):
            raise ValueError(
                f"CameraConfig.vfov_deg must be in (0, 170) degrees, got {self.vfov_deg}; "
                "the official code uses 35"
            )
        for name in ("width", "height", "n_points", "crop_rays", "max_rays", "max_view_attempts"):
            v = getattr(self, name)
            if isinstance(v, bool) or int(v) != v or v < 1:
                raise ValueError(f"CameraConfig.{name} must be a positive integer, got {v!r}")
            set_(self, name, int(v))
        if self.max_rays < self.crop_rays:
            raise ValueError(
                f"CameraConfig.max_rays must be >= crop_rays ({self.crop_rays}), got "
                f"{self.max_rays}; raise max_rays or lower crop_rays"
            )
        if not self.crop_radius > 0:
            raise ValueError(
                f"CameraConfig.crop_radius must be > 0 metres, got {self.crop_radius}; use e.g. 0.4"
            )
        for name in ("crop_z_below", "crop_z_above", "look_at_jitter", "depth_noise_std"):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"CameraConfig.{name} must be a finite value >= 0, got {v}")
        if self.look_at_jitter >= self.crop_radius:
            raise ValueError(
                f"CameraConfig.look_at_jitter must be smaller than crop_radius "
                f"({self.crop_radius} m), got {self.look_at_jitter} m; a larger jitter may "
                "aim the camera away from the object"
            )
        if not (0.0 <= self.min_object_share <= 1.0):
            raise ValueError(
                f"CameraConfig.min_object_share must be in [0, 1], got {self.min_object_share}; "
                "e.g. 0.5 makes at least half the points object points"
            )
        if not self.object_oversample >= 1.0:
            raise ValueError(
                f"CameraConfig.object_oversample must be >= 1, got {self.object_oversample}"
            )
        if not self.min_object_pixels > 0:
            raise ValueError(
                f"CameraConfig.min_object_pixels must be > 0, got {self.min_object_pixels}"
            )
        if not (0.0 <= self.ambient <= 1.0):
            raise ValueError(f"CameraConfig.ambient must be in [0, 1], got {self.ambient}")
        light = np.asarray(self.light_direction, dtype=float)
        if light.shape != (3,) or not np.all(np.isfinite(light)) or np.linalg.norm(light) < 1e-9:
            raise ValueError(
                f"CameraConfig.light_direction must be a non-zero 3-vector, "
                f"got {self.light_direction!r}"
            )
        set_(self, "light_direction", tuple(float(v) for v in light))

    @property
    def intrinsics(self) -> Intrinsics:
        fy = (self.height / 2.0) / math.tan(math.radians(self.vfov_deg) / 2.0)
        return Intrinsics(fy, fy, self.width / 2.0, self.height / 2.0, self.width, self.height)


class Intrinsics(NamedTuple):
    """Pinhole intrinsics of the configured image, pixels (OpenCV convention)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


_ARRAY_FIELDS = ("points", "normals", "colors", "is_object", "box_index")


@dataclass(frozen=True, eq=False)
class Observation:
    """A labelled point cloud in the WORLD frame (z up, metres); see the module docstring.

    Object points come first. ``box_index`` is the index into ``scene.boxes`` of the box
    each environment point lies on, -1 for object points.
    """

    points: np.ndarray  # (N, 3) float32, world frame
    normals: np.ndarray  # (N, 3) float32, unit, facing the camera
    colors: np.ndarray  # (N, 3) float32 in [0, 1]
    is_object: np.ndarray  # (N,) bool
    box_index: np.ndarray  # (N,) int16, -1 for object points
    camera_position: np.ndarray  # (3,) float64, world
    camera_target: np.ndarray  # (3,) float64, world
    camera_rotation: np.ndarray  # (3, 3) world-from-camera (columns: x right, y down, z fwd)
    intrinsics: Intrinsics
    seed: int
    table_top: float  # z of the support surface, for the network frame
    crop_center: np.ndarray  # (3,) float64: the object centre the crop cylinder is about
    crop_radius: float  # effective horizontal radius, m
    crop_z: tuple[float, float]  # effective z band, m
    view_attempt: int = 0  # how many viewpoints were redrawn before this one
    supersample: tuple[int, int] = (1, 1)  # (s_env, s_obj) of the ray grids

    @property
    def n_points(self) -> int:
        return int(len(self.points))

    @property
    def object_indices(self) -> np.ndarray:
        return np.flatnonzero(self.is_object)

    @property
    def object_points(self) -> np.ndarray:
        return self.points[self.is_object]

    @property
    def environment_points(self) -> np.ndarray:
        return self.points[~self.is_object]

    @property
    def object_share(self) -> float:
        return float(np.mean(self.is_object))

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (u, v) and z-depth of world points, shape (M, 3)."""
        q = (np.asarray(points, dtype=np.float64) - self.camera_position) @ self.camera_rotation
        k = self.intrinsics
        return np.stack(
            [k.fx * q[:, 0] / q[:, 2] + k.cx, k.fy * q[:, 1] / q[:, 2] + k.cy, q[:, 2]], axis=1
        )

    def to_dict(self) -> dict[str, np.ndarray]:
        """Plain numpy arrays (for ``np.savez`` and datasets); :meth:`from_dict` inverts it."""
        out: dict[str, np.ndarray] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = np.array(v) if f.name != "intrinsics" else np.asarray(v, np.float64)
        return out

    @classmethod
    def from_dict(cls, d: Any) -> Observation:
        k = np.asarray(d["intrinsics"], dtype=np.float64)
        return cls(
            points=np.asarray(d["points"], dtype=np.float32),
            normals=np.asarray(d["normals"], dtype=np.float32),
            colors=np.asarray(d["colors"], dtype=np.float32),
            is_object=np.asarray(d["is_object"], dtype=bool),
            box_index=np.asarray(d["box_index"], dtype=np.int16),
            camera_position=np.asarray(d["camera_position"], dtype=np.float64),
            camera_target=np.asarray(d["camera_target"], dtype=np.float64),
            camera_rotation=np.asarray(d["camera_rotation"], dtype=np.float64),
            intrinsics=Intrinsics(float(k[0]), float(k[1]), float(k[2]), float(k[3]),
                                  int(k[4]), int(k[5])),
            seed=int(d["seed"]),
            table_top=float(d["table_top"]),
            crop_center=np.asarray(d["crop_center"], dtype=np.float64),
            crop_radius=float(d["crop_radius"]),
            crop_z=tuple(float(v) for v in np.asarray(d["crop_z"])),
            view_attempt=int(d["view_attempt"]),
            supersample=tuple(int(v) for v in np.asarray(d["supersample"])),
        )  # fmt: skip

    def save(self, path: str | Path) -> None:
        """Write a compressed ``.npz``."""
        np.savez_compressed(path, **self.to_dict())

    @classmethod
    def load(cls, path: str | Path) -> Observation:
        with np.load(path) as data:
            return cls.from_dict(data)


# --------------------------------------------------------------------------- network frame


def network_frame(obs: Observation) -> np.ndarray:
    """Origin (3,) of the networks' frame: object points' xy centroid, at the table top.

    The frame's axes are the world axes (gravity-aligned, z up); only the origin moves.
    """
    obj = obs.object_points.astype(np.float64)
    if len(obj) == 0:
        raise ValueError("observation has no object points: its network frame is undefined")
    cx, cy = obj[:, :2].mean(axis=0)
    return np.array([cx, cy, float(obs.table_top)])


def to_network_frame(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """World points -> network frame (a translation by ``-origin``); keeps the dtype."""
    p = np.asarray(points)
    return (p - np.asarray(origin, dtype=np.float64)).astype(p.dtype, copy=False)


def from_network_frame(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Network-frame points -> world (the inverse of :func:`to_network_frame`)."""
    p = np.asarray(points)
    return (p + np.asarray(origin, dtype=np.float64)).astype(p.dtype, copy=False)


#: A point (a grasp's contact) in another view of the same state: the nearest of that
#: view's object points within VIEW_CONTACT_RADIUS (m, about two point spacings at 4,096
#: points) whose normal is within 60 degrees of the first view's (a thin object's other
#: face lies as near), looked for among its VIEW_NEIGHBOURS nearest.
VIEW_CONTACT_RADIUS = 0.01
VIEW_NORMAL_COS = 0.5
VIEW_NEIGHBOURS = 8


def view_contacts(first: Observation, view: Observation, indices: list[int]) -> list[int]:
    """Indices into ``view`` of the object points that stand for ``first``'s points
    ``indices`` (-1 where none does; see VIEW_CONTACT_RADIUS)."""
    obj = np.flatnonzero(view.is_object)
    if not len(obj) or not len(indices):
        return [-1] * len(indices)
    k = min(VIEW_NEIGHBOURS, len(obj))
    dist, near = cKDTree(view.points[obj]).query(
        first.points[indices], k=k, distance_upper_bound=VIEW_CONTACT_RADIUS
    )
    dist, near = dist.reshape(len(indices), k), near.reshape(len(indices), k)
    out = []
    for i, d_row, n_row in zip(indices, dist, near, strict=True):
        found = [obj[n] for d, n in zip(d_row, n_row, strict=True) if np.isfinite(d)]
        facing = [j for j in found if view.normals[j] @ first.normals[i] >= VIEW_NORMAL_COS]
        out.append(int(facing[0]) if facing else -1)
    return out


# --------------------------------------------------------------------------- observe


def _box_triangles(box: Box) -> np.ndarray:
    return box.corners().astype(np.float32)


def _footprint_distance(box: Box, xy: np.ndarray) -> float:
    """Horizontal distance from a point to the box's footprint (0 inside it)."""
    ax = box.rotation()[:2, 0]
    n = float(np.linalg.norm(ax))
    u = ax / n if n > 1e-9 else np.array([1.0, 0.0])
    v = np.array([-u[1], u[0]])
    c = box.corners()[:, :2]
    cu, cv = c @ u, c @ v
    pu, pv = float(xy @ u), float(xy @ v)
    du = max(cu.min() - pu, 0.0, pu - cu.max())
    dv = max(cv.min() - pv, 0.0, pv - cv.max())
    return math.hypot(du, dv)


def _look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    f = target - position
    f /= np.linalg.norm(f)
    right = np.cross(f, (0.0, 0.0, 1.0))
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    return np.stack([right, down, f], axis=1)


def _window(
    corners: np.ndarray, position: np.ndarray, rot: np.ndarray, k: Intrinsics
) -> tuple[int, int, int, int]:
    """Integer pixel window [u0, u1) x [v0, v1) of the image covering projected corners."""
    q = (corners - position) @ rot
    if np.any(q[:, 2] <= 1e-6):  # a corner behind the camera: fall back to the whole image
        return 0, k.width, 0, k.height
    u = k.fx * q[:, 0] / q[:, 2] + k.cx
    v = k.fy * q[:, 1] / q[:, 2] + k.cy
    u0 = int(np.clip(math.floor(u.min()), 0, k.width))
    u1 = int(np.clip(math.ceil(u.max()), 0, k.width))
    v0 = int(np.clip(math.floor(v.min()), 0, k.height))
    v1 = int(np.clip(math.ceil(v.max()), 0, k.height))
    return u0, u1, v0, v1


def _grid_dirs(
    win: tuple[int, int, int, int], s: int, rot: np.ndarray, k: Intrinsics
) -> np.ndarray:
    """World ray directions (camera z component 1) through the sub-pixel centres of a window."""
    u0, u1, v0, v1 = win
    us = u0 + (np.arange((u1 - u0) * s) + 0.5) / s
    vs = v0 + (np.arange((v1 - v0) * s) + 0.5) / s
    x = (us - k.cx) / k.fx
    y = (vs - k.cy) / k.fy
    cam = np.empty((len(vs), len(us), 3))
    cam[..., 0] = x[None, :]
    cam[..., 1] = y[:, None]
    cam[..., 2] = 1.0
    return cam.reshape(-1, 3) @ rot.T


def _cast(rc: o3d.t.geometry.RaycastingScene, origin: np.ndarray, dirs: np.ndarray) -> dict:
    rays = np.empty((len(dirs), 6), dtype=np.float32)
    rays[:, :3] = origin
    rays[:, 3:] = dirs
    ans = rc.cast_rays(o3d.core.Tensor(rays))
    return {
        "t": ans["t_hit"].numpy(),
        "gid": ans["geometry_ids"].numpy(),
        "normal": ans["primitive_normals"].numpy(),
    }


def _supersample(window_px: int, want_rays: float, max_rays: int) -> int:
    if window_px <= 0:
        return 1
    s = max(1, math.ceil(math.sqrt(want_rays / window_px)))
    return max(1, min(s, math.floor(math.sqrt(max_rays / window_px))))


def observe(
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    seed: int = 0,
    *,
    config: CameraConfig | None = None,
) -> Observation:
    """Observe ``obj`` at ``state`` in ``scene`` from a viewpoint drawn from ``seed``.

    Returns exactly ``config.n_points`` world-frame points (see the module docstring).
    Raises ``ValueError`` when the object is not on or near the table, or is not visible
    from any of ``config.max_view_attempts`` sampled viewpoints.
    """
    cfg = config if config is not None else CameraConfig()
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    seed = int(seed)
    k = cfg.intrinsics

    # The object in the world.
    rot_obj = quat_to_matrix(state.quat)
    center = np.asarray(state.position, dtype=np.float64)
    verts = obj.vertices @ rot_obj.T + center
    lo, hi = verts.min(axis=0), verts.max(axis=0)

    # The crop region: a cylinder about the object centre, grown to cover the object.
    top = float(scene.table_top)
    support = [b for b in scene.boxes if b.role != "floor"] or list(scene.boxes)
    gap = min(_footprint_distance(b, center[:2]) for b in support)
    if gap > cfg.crop_radius or not (top - cfg.crop_z_below <= center[2] <= top + cfg.crop_z_above):
        raise ValueError(
            f"object {obj.name!r} at {tuple(round(float(v), 3) for v in center)} is outside the "
            f"observed region: its centre must be within crop_radius={cfg.crop_radius} m of the "
            f"table (it is {gap:.3f} m away) and its z within [{top - cfg.crop_z_below:.3f}, "
            f"{top + cfg.crop_z_above:.3f}] m; place the object on or near the table"
        )
    radius = max(cfg.crop_radius, float(np.max(np.linalg.norm(verts[:, :2] - center[:2], axis=1)))
                 + _OBJECT_MARGIN)  # fmt: skip
    z_lo = min(top - cfg.crop_z_below, float(lo[2]) - _OBJECT_MARGIN)
    z_hi = max(top + cfg.crop_z_above, float(hi[2]) + _OBJECT_MARGIN)
    sq = np.array([[sx, sy] for sx in (-1, 1) for sy in (-1, 1)]) * radius + center[:2]
    crop_corners = np.array([[x, y, z] for x, y in sq for z in (z_lo, z_hi)])
    obj_corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                            for z in (lo[2], hi[2])])  # fmt: skip

    # One geometry per box, one for the object.
    rc = o3d.t.geometry.RaycastingScene()
    box_of_gid: dict[int, int] = {}
    tri_box = o3d.core.Tensor(_BOX_FACES)
    for i, box in enumerate(scene.boxes):
        gid = rc.add_triangles(o3d.core.Tensor(_box_triangles(box)), tri_box)
        box_of_gid[int(gid)] = i
    obj_gid = int(
        rc.add_triangles(
            o3d.core.Tensor(verts.astype(np.float32)),
            o3d.core.Tensor(np.ascontiguousarray(obj.faces, dtype=np.uint32)),
        )
    )
    gid_to_box = np.full(max(max(box_of_gid), obj_gid) + 1, -1, dtype=np.int16)
    for gid, i in box_of_gid.items():
        gid_to_box[gid] = i

    n_obj_want = math.ceil(cfg.min_object_share * cfg.n_points - 1e-9)
    az_lo, az_hi = (math.radians(a) for a in cfg.azimuth_range_deg)
    el_lo, el_hi = (math.radians(a) for a in cfg.elevation_range_deg)

    for attempt in range(cfg.max_view_attempts):
        rng = np.random.default_rng([seed, _STREAM, attempt])
        target = center + rng.uniform(-cfg.look_at_jitter, cfg.look_at_jitter, size=3)
        dist = rng.uniform(*cfg.distance_range)
        el = rng.uniform(el_lo, el_hi)
        az = rng.uniform(az_lo, az_hi)
        position = target + dist * np.array(
            [math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)]
        )
        rot = _look_at(position, target)

        # Grid 1: the crop window at s_env.
        win = _window(crop_corners, position, rot, k)
        win_px = (win[1] - win[0]) * (win[3] - win[2])
        if win_px == 0:
            continue
        s_env = _supersample(win_px, cfg.crop_rays, cfg.max_rays)
        dirs = _grid_dirs(win, s_env, rot, k)
        hit = _cast(rc, position, dirs)
        t = hit["t"].astype(np.float64)
        valid = np.isfinite(t)
        p = position + dirs * np.where(valid, t, 0.0)[:, None]
        valid &= np.hypot(p[:, 0] - center[0], p[:, 1] - center[1]) <= radius
        valid &= (p[:, 2] >= z_lo) & (p[:, 2] <= z_hi)
        is_obj = valid & (hit["gid"] == obj_gid)
        n_obj_hits = int(is_obj.sum())
        if n_obj_hits / s_env**2 < cfg.min_object_pixels:
            continue  # occluded or out of view: draw another viewpoint
        env = np.flatnonzero(valid & ~is_obj)
        env_set = (dirs[env], hit["t"][env], hit["gid"][env], hit["normal"][env])
        obj_set = (dirs[is_obj], hit["t"][is_obj], hit["gid"][is_obj], hit["normal"][is_obj])

        # Grid 2: the object's window, supersampled further when the object is small.
        s_obj = s_env
        want_obj = cfg.object_oversample * n_obj_want
        if n_obj_hits < want_obj:
            owin = _window(obj_corners, position, rot, k)
            owin = (max(owin[0], win[0]), min(owin[1], win[1]),
                    max(owin[2], win[2]), min(owin[3], win[3]))  # fmt: skip
            opx = max(owin[1] - owin[0], 0) * max(owin[3] - owin[2], 0)
            # Object hits scale with the square of the factor.
            need = s_env * math.sqrt(want_obj / n_obj_hits)
            s_cap = math.floor(math.sqrt(cfg.max_rays / opx)) if opx else 1
            s_obj = max(s_env, min(math.ceil(need), s_cap))
            if s_obj > s_env:
                odirs = _grid_dirs(owin, s_obj, rot, k)
                ohit = _cast(rc, position, odirs)
                ot = ohit["t"].astype(np.float64)
                m = ohit["gid"] == obj_gid
                op = position + odirs * np.where(m, ot, 0.0)[:, None]
                m &= np.hypot(op[:, 0] - center[0], op[:, 1] - center[1]) <= radius
                m &= (op[:, 2] >= z_lo) & (op[:, 2] <= z_hi)
                obj_set = (odirs[m], ohit["t"][m], ohit["gid"][m], ohit["normal"][m])
        break
    else:
        raise ValueError(
            f"object {obj.name!r} is not visible from the sampled viewpoint (seed {seed}, "
            f"{cfg.max_view_attempts} viewpoints tried, fewer than {cfg.min_object_pixels:g} "
            "object pixels each): it is fully occluded or outside the view; try another seed, "
            "or check the object's pose (is it inside a box?)"
        )

    # Sampling: object points first, without replacement while hits last.
    n = cfg.n_points
    mo, me = len(obj_set[1]), len(env_set[1])
    obj_perm = rng.permutation(mo)
    env_perm = rng.permutation(me)
    n_obj = min(n_obj_want, mo)
    take_env = env_perm[: n - n_obj]
    take_obj = obj_perm[: n - len(take_env)]
    short = n - len(take_obj) - len(take_env)
    if short > 0:  # fewer hits than points in total: draw the rest with replacement
        extra = rng.integers(0, mo + me, size=short)
        take_obj = np.concatenate([take_obj, extra[extra < mo]])
        take_env = np.concatenate([take_env, extra[extra >= mo] - mo])

    def gather(i: int, dtype=None) -> np.ndarray:
        a = np.concatenate([obj_set[i][take_obj], env_set[i][take_env]])
        return a if dtype is None else a.astype(dtype)

    d = gather(0)
    depth = gather(1, np.float64)
    gid = gather(2)
    nrm = gather(3, np.float64)
    is_object = np.zeros(n, dtype=bool)
    is_object[: len(take_obj)] = True
    if cfg.depth_noise_std > 0:
        depth = depth + rng.normal(0.0, cfg.depth_noise_std, size=n)
    points = position + d * depth[:, None]

    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm *= np.where(np.einsum("ij,ij->i", nrm, d) > 0, -1.0, 1.0)[:, None]  # face the camera
    albedo = np.empty((n, 3))
    box_index = gid_to_box[gid]
    albedo[is_object] = obj.color
    roles = np.array([b.color for b in scene.boxes], dtype=np.float64).reshape(-1, 3)
    albedo[~is_object] = roles[box_index[~is_object]]
    light = np.asarray(cfg.light_direction) / np.linalg.norm(cfg.light_direction)
    shade = cfg.ambient + (1.0 - cfg.ambient) * np.clip(nrm @ light, 0.0, 1.0)
    colors = np.clip(albedo * shade[:, None], 0.0, 1.0)

    return Observation(
        points=points.astype(np.float32),
        normals=nrm.astype(np.float32),
        colors=colors.astype(np.float32),
        is_object=is_object,
        box_index=np.where(is_object, -1, box_index).astype(np.int16),
        camera_position=position,
        camera_target=target,
        camera_rotation=rot,
        intrinsics=k,
        seed=seed,
        table_top=top,
        crop_center=center.copy(),
        crop_radius=float(radius),
        crop_z=(float(z_lo), float(z_hi)),
        view_attempt=attempt,
        supersample=(int(s_env), int(s_obj)),
    )
