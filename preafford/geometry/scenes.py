"""Scenes declared once, as data.

A :class:`SceneSpec` is a list of static boxes (table, wall, ramp plank, slot floor, floor)
plus named environmental :class:`Feature` s. Physics (``preafford.sim.world``), the camera,
the explorer and the Rerun recorder all read the same spec; nobody re-types a dimension.

All lengths are metres, angles radians, world z up. Each builder lays its scene out in a
canonical frame (the feature towards +x) and the whole scene is then turned by a seeded
yaw, so the learned modules cannot rely on a fixed world direction.

Seeded variation (documented bounds, uniform):

=========  ===================================================================
table      half extents 0.45-0.60 m (edge: x) / 0.55-0.70 m, 0.05 m thick, top 0.75 m
edge       the table's +x boundary; nothing beyond it down to the floor
wall       0.02 m thick, 0.12-0.20 m high, 0.15-0.30 m in from the +x edge
slope      plank 0.12-0.18 m long, 0.08-0.12 m wide, 0.02 m thick, 17-23 degrees,
           upper end at the +x edge, foot sunk 2 mm into the table: an object pushed up
           it overhangs the plank's top end (if longer) or its sides (if wider)
slot       channel 0.15-0.20 m wide, floor 0.10-0.14 m below the top, 0.10-0.20 m
           of table beyond it
multi      edge (+x), wall (-x), slope (+y) and slot (a pit on the -y side) at once:
           no training scene shows two features together
=========  ===================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Literal

import numpy as np

FeatureKind = Literal["edge", "wall", "slope", "slot"]
BoxRole = Literal["table", "wall", "ramp", "slot_floor", "floor"]

SCENES: tuple[str, ...] = ("edge", "wall", "slope", "slot", "multi")
TRAIN_SCENES: tuple[str, ...] = ("edge", "wall", "slope", "slot")

TABLE_TOP_Z = 0.75  # m, a standard table height
TABLE_THICKNESS = 0.05  # m
FLOOR_THICKNESS = 0.05  # m
TABLE_FRICTION = 0.5  # measured to work for push + grasp (notes/sapien.md)
WALL_FRICTION = 0.7
RAMP_FRICTION = 0.5
WALL_THICKNESS = 0.02
RAMP_THICKNESS = 0.02
RAMP_SINK = 0.002  # a flush ramp foot jams the object; sink it slightly into the table

ROLE_COLORS: dict[str, tuple[float, float, float]] = {
    "table": (0.72, 0.60, 0.46),
    "wall": (0.55, 0.62, 0.70),
    "ramp": (0.50, 0.68, 0.52),
    "slot_floor": (0.45, 0.40, 0.36),
    "floor": (0.85, 0.85, 0.85),
}


def _quat_z(yaw: float) -> tuple[float, float, float, float]:
    return (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))


def _quat_mul(a: tuple[float, ...], b: tuple[float, ...]) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_to_matrix(q: tuple[float, ...] | np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion given as (w, x, y, z) (SAPIEN's order)."""
    w, x, y, z = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


@dataclass(frozen=True)
class Box:
    """A static box: centre and orientation in the world, half extents along its own axes."""

    name: str
    role: BoxRole
    center: tuple[float, float, float]
    half_size: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)  # (w, x, y, z)
    friction: float = TABLE_FRICTION

    def __post_init__(self) -> None:
        if min(self.half_size) <= 0:
            raise ValueError(f"box {self.name!r}: half_size must be positive, got {self.half_size}")
        if self.friction < 0:
            raise ValueError(f"box {self.name!r}: friction must be >= 0, got {self.friction}")

    @property
    def color(self) -> tuple[float, float, float]:
        return ROLE_COLORS[self.role]

    def rotation(self) -> np.ndarray:
        return quat_to_matrix(self.quat)

    def corners(self) -> np.ndarray:
        """The eight corners in world coordinates, shape (8, 3)."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
        local = signs * np.asarray(self.half_size)
        return local @ self.rotation().T + np.asarray(self.center)

    def contains(self, points: np.ndarray, margin: float = 0.0) -> np.ndarray:
        """Whether each (N, 3) point lies inside the box grown by ``margin``."""
        local = (np.asarray(points, dtype=float) - np.asarray(self.center)) @ self.rotation()
        return np.all(np.abs(local) <= np.asarray(self.half_size) + margin, axis=-1)

    def turned(self, yaw: float) -> Box:
        c, s = math.cos(yaw), math.sin(yaw)
        x, y, z = self.center
        return replace(
            self, center=(c * x - s * y, s * x + c * y, z), quat=_quat_mul(_quat_z(yaw), self.quat)
        )


@dataclass(frozen=True)
class Feature:
    """A named environmental feature.

    ``entry`` is the midpoint of the line on the table top where an object starts to
    interact with the feature (the table edge, the wall's face, the ramp's foot, the
    slot's near lip); ``tangent_half_length`` is that line's half length and
    ``approach`` the horizontal unit vector pointing from the free table into the
    feature. ``region`` is an oriented box the feature occupies (for "which feature is
    near this point").
    """

    kind: FeatureKind
    name: str
    entry: tuple[float, float, float]
    approach: tuple[float, float]
    tangent_half_length: float
    region: Box

    def __post_init__(self) -> None:
        n = math.hypot(*self.approach)
        if abs(n - 1.0) > 1e-6:
            raise ValueError(f"feature {self.name!r}: approach must be a unit vector, got {n}")

    @property
    def tangent(self) -> tuple[float, float]:
        ax, ay = self.approach
        return (-ay, ax)

    def signed_distance(self, xy: np.ndarray) -> np.ndarray:
        """Distance along ``approach`` from each (N, 2) point to the entry line (> 0 before it)."""
        d = np.asarray(xy, dtype=float)[..., :2] - np.asarray(self.entry[:2])
        return -(d @ np.asarray(self.approach))

    def distance(self, xy: np.ndarray) -> np.ndarray:
        """Euclidean distance from each (N, 2) point to the entry segment."""
        d = np.asarray(xy, dtype=float)[..., :2] - np.asarray(self.entry[:2])
        t = np.clip(
            d @ np.asarray(self.tangent), -self.tangent_half_length, self.tangent_half_length
        )
        closest = np.asarray(self.entry[:2]) + t[..., None] * np.asarray(self.tangent)
        return np.linalg.norm(np.asarray(xy, dtype=float)[..., :2] - closest, axis=-1)

    def turned(self, yaw: float) -> Feature:
        c, s = math.cos(yaw), math.sin(yaw)
        x, y, z = self.entry
        ax, ay = self.approach
        return replace(
            self,
            entry=(c * x - s * y, s * x + c * y, z),
            approach=(c * ax - s * ay, s * ax + c * ay),
            region=self.region.turned(yaw),
        )


@dataclass(frozen=True)
class SceneSpec:
    """A scene: static boxes and features. ``table_top`` is the z of the support surface."""

    name: str
    seed: int
    boxes: tuple[Box, ...]
    features: tuple[Feature, ...]
    table_top: float = TABLE_TOP_Z
    yaw: float = 0.0
    #: Oriented rectangle (centre xy, half extents, yaw) of the table top the object may
    #: be placed on when no feature is requested.
    free_area: tuple[tuple[float, float], tuple[float, float], float] = field(
        default=((0.0, 0.0), (0.3, 0.3), 0.0)
    )

    def feature(self, kind_or_name: str) -> Feature:
        """The first feature whose kind or name matches."""
        for f in self.features:
            if kind_or_name in (f.kind, f.name):
                return f
        names = ", ".join(f.name for f in self.features)
        raise KeyError(f"scene {self.name!r} has no feature {kind_or_name!r} (has: {names})")

    def nearest_feature(
        self, point: np.ndarray | tuple[float, ...]
    ) -> tuple[Feature, float, np.ndarray]:
        """The feature nearest to a point, its distance, and the unit xy direction towards it."""
        xy = np.asarray(point, dtype=float)[:2]
        best = min(self.features, key=lambda f: float(f.distance(xy)))
        dist = float(best.distance(xy))
        d = np.asarray(best.entry[:2]) - xy
        t = np.clip(
            d @ -np.asarray(best.tangent), -best.tangent_half_length, best.tangent_half_length
        )
        closest = np.asarray(best.entry[:2]) + t * np.asarray(best.tangent)
        vec = closest - xy
        n = np.linalg.norm(vec)
        direction = vec / n if n > 1e-9 else np.asarray(best.approach)
        return best, dist, direction

    def static_boxes(self) -> tuple[Box, ...]:
        return self.boxes

    def to_dict(self) -> dict:
        """A plain-data description (enough to rebuild with :func:`make_scene`)."""
        return {"name": self.name, "seed": self.seed}


# --------------------------------------------------------------------------- builders


def _table_boxes(
    half_x: float, half_y: float, hole: tuple[float, float, float, float] | None, depth: float
) -> list[Box]:
    """Table top covering [-hx, hx] x [-hy, hy], minus an optional pit (x0, x1, y0, y1).

    Around a pit the table is a solid block reaching the pit floor so the pit has walls.
    """
    top = TABLE_TOP_Z
    if hole is None:
        return [
            Box(
                "table",
                "table",
                (0.0, 0.0, top - TABLE_THICKNESS / 2),
                (half_x, half_y, TABLE_THICKNESS / 2),
            )
        ]
    x0, x1, y0, y1 = hole
    thick = depth + TABLE_THICKNESS
    zc = top - thick / 2
    pieces = [  # (xmin, xmax, ymin, ymax)
        ("table_a", -half_x, x0, -half_y, half_y),
        ("table_b", x1, half_x, -half_y, half_y),
        ("table_c", x0, x1, -half_y, y0),
        ("table_d", x0, x1, y1, half_y),
    ]
    boxes = []
    for name, xa, xb, ya, yb in pieces:
        if xb - xa > 1e-6 and yb - ya > 1e-6:
            boxes.append(
                Box(
                    name,
                    "table",
                    ((xa + xb) / 2, (ya + yb) / 2, zc),
                    ((xb - xa) / 2, (yb - ya) / 2, thick / 2),
                )
            )
    floor_t = TABLE_THICKNESS
    boxes.append(
        Box(
            "slot_floor",
            "slot_floor",
            ((x0 + x1) / 2, (y0 + y1) / 2, top - depth - floor_t / 2),
            ((x1 - x0) / 2, (y1 - y0) / 2, floor_t / 2),
        )
    )
    return boxes


def _floor() -> Box:
    return Box("floor", "floor", (0.0, 0.0, -FLOOR_THICKNESS / 2), (3.0, 3.0, FLOOR_THICKNESS / 2))


def _edge_feature(name: str, x: float, half_y: float) -> Feature:
    region = Box(
        f"{name}_region", "table", (x + 0.05, 0.0, TABLE_TOP_Z - 0.05), (0.05, half_y, 0.05)
    )
    return Feature("edge", name, (x, 0.0, TABLE_TOP_Z), (1.0, 0.0), half_y, region)


def _wall(name: str, x: float, half_len: float, height: float) -> tuple[Box, Feature]:
    box = Box(
        name,
        "wall",
        (x + WALL_THICKNESS / 2, 0.0, TABLE_TOP_Z + height / 2),
        (WALL_THICKNESS / 2, half_len, height / 2),
        friction=WALL_FRICTION,
    )
    return box, Feature("wall", name, (x, 0.0, TABLE_TOP_Z), (1.0, 0.0), half_len, box)


def _ramp(
    name: str, x_top: float, length: float, width: float, angle: float
) -> tuple[Box, Feature]:
    """A plank rising towards +x whose upper surface ends at ``x_top``, foot sunk into the table."""
    c, s = math.cos(angle), math.sin(angle)
    # Upper-surface foot point sits RAMP_SINK below the table top.
    foot = np.array([x_top - length * c, 0.0, TABLE_TOP_Z - RAMP_SINK])
    along = np.array([c, 0.0, s])
    normal = np.array([-s, 0.0, c])
    center = foot + along * length / 2 - normal * RAMP_THICKNESS / 2
    quat = (math.cos(-angle / 2), 0.0, math.sin(-angle / 2), 0.0)  # rotate about y by -angle
    box = Box(
        name,
        "ramp",
        tuple(float(v) for v in center),
        (length / 2, width / 2, RAMP_THICKNESS / 2),
        quat=quat,
        friction=RAMP_FRICTION,
    )
    # The foot meets the table top RAMP_SINK / tan(angle) further up the plank.
    entry_x = float(foot[0] + RAMP_SINK / math.tan(angle))
    return box, Feature("slope", name, (entry_x, 0.0, TABLE_TOP_Z), (1.0, 0.0), width / 2, box)


def _ramp_dims(rng: np.random.Generator) -> tuple[float, float, float]:
    """Length (m), width (m) and angle (rad) of a slope plank."""
    return rng.uniform(0.12, 0.18), rng.uniform(0.08, 0.12), math.radians(rng.uniform(17.0, 23.0))


def _slot_feature(name: str, x0: float, x1: float, y0: float, y1: float, depth: float) -> Feature:
    region = Box(
        f"{name}_region",
        "slot_floor",
        ((x0 + x1) / 2, (y0 + y1) / 2, TABLE_TOP_Z - depth / 2),
        ((x1 - x0) / 2, (y1 - y0) / 2, depth / 2),
    )
    return Feature(
        "slot", name, (x0, (y0 + y1) / 2, TABLE_TOP_Z), (1.0, 0.0), (y1 - y0) / 2, region
    )


def _rotate_feature_frame(f: Feature, yaw: float) -> Feature:
    return f.turned(yaw)


def _build_edge(rng: np.random.Generator):
    hx, hy = rng.uniform(0.45, 0.60), rng.uniform(0.45, 0.60)
    boxes = _table_boxes(hx, hy, None, 0.0)
    feats = [_edge_feature("edge", hx, hy)]
    free = ((0.0, 0.0), (hx - 0.15, hy - 0.15), 0.0)
    return boxes, feats, free


def _build_wall(rng: np.random.Generator):
    hx, hy = rng.uniform(0.55, 0.70), rng.uniform(0.55, 0.70)
    x = hx - rng.uniform(0.15, 0.30)
    wall, feat = _wall("wall", x, hy, rng.uniform(0.12, 0.20))
    free = ((-0.05, 0.0), (hx - 0.25, hy - 0.2), 0.0)
    return _table_boxes(hx, hy, None, 0.0) + [wall], [feat], free


def _build_slope(rng: np.random.Generator):
    hx, hy = rng.uniform(0.55, 0.70), rng.uniform(0.55, 0.70)
    ramp, feat = _ramp("slope", hx, *_ramp_dims(rng))
    free = ((-0.1, 0.0), (hx - 0.4, hy - 0.2), 0.0)
    return _table_boxes(hx, hy, None, 0.0) + [ramp], [feat], free


def _build_slot(rng: np.random.Generator):
    hx, hy = rng.uniform(0.55, 0.70), rng.uniform(0.55, 0.70)
    width, depth = rng.uniform(0.15, 0.20), rng.uniform(0.10, 0.14)
    x1 = hx - rng.uniform(0.10, 0.20)
    x0 = x1 - width
    boxes = _table_boxes(hx, hy, (x0, x1, -hy, hy), depth)
    feat = _slot_feature("slot", x0, x1, -hy, hy, depth)
    free = ((-0.15, 0.0), (hx - 0.45, hy - 0.2), 0.0)
    return boxes, [feat], free


def _build_multi(rng: np.random.Generator):
    """Edge at +x, wall at -x, slope rising to the +y edge, a pit on the -y side."""
    hx, hy = rng.uniform(0.62, 0.72), rng.uniform(0.62, 0.72)
    width, depth = rng.uniform(0.15, 0.20), rng.uniform(0.10, 0.14)
    # Slot: a pit whose long axis runs along x, entered by moving towards -y.
    sy1 = -hy + rng.uniform(0.12, 0.20)  # far lip (closer to the -y edge)
    sy0 = sy1 + width  # near lip
    sx0, sx1 = -0.25, 0.25
    boxes = _table_boxes(hx, hy, (sx0, sx1, sy1, sy0), depth)
    region = Box(
        "slot_region",
        "slot_floor",
        (0.0, (sy0 + sy1) / 2, TABLE_TOP_Z - depth / 2),
        ((sx1 - sx0) / 2, width / 2, depth / 2),
    )
    slot = Feature("slot", "slot", (0.0, sy0, TABLE_TOP_Z), (0.0, -1.0), (sx1 - sx0) / 2, region)
    edge = _edge_feature("edge", hx, hy)
    edge = replace(edge, entry=(hx, 0.15, TABLE_TOP_Z), tangent_half_length=hy - 0.25)
    wall_box, wall = _wall("wall", 0.0, 0.35, rng.uniform(0.12, 0.20))
    # Built at +x, then turned to face -x.
    wall_box, wall = wall_box.turned(math.pi), wall.turned(math.pi)
    shift = -hx + rng.uniform(0.15, 0.25)
    wall_box = replace(wall_box, center=(wall_box.center[0] + shift, 0.15, wall_box.center[2]))
    wall = replace(wall, entry=(wall.entry[0] + shift, 0.15, wall.entry[2]), region=wall_box)
    ramp_box, ramp = _ramp("slope", hy, *_ramp_dims(rng))
    # Built rising to +x at y=0; turn to rise to +y and shift along x.
    ramp_box, ramp = ramp_box.turned(math.pi / 2), ramp.turned(math.pi / 2)
    rx = 0.0
    ramp_box = replace(ramp_box, center=(ramp_box.center[0] + rx, *ramp_box.center[1:]))
    ramp = replace(ramp, entry=(ramp.entry[0] + rx, *ramp.entry[1:]), region=ramp_box)
    free = ((0.05, 0.2), (0.2, 0.12), 0.0)
    return boxes + [wall_box, ramp_box], [edge, wall, ramp, slot], free


_BUILDERS = {
    "edge": _build_edge,
    "wall": _build_wall,
    "slope": _build_slope,
    "slot": _build_slot,
    "multi": _build_multi,
}


def make_scene(name: str, seed: int = 0, yaw: float | None = None) -> SceneSpec:
    """Build scene ``name`` (one of :data:`SCENES`) with seeded dimensions.

    ``yaw`` turns the whole scene about the world z axis; by default it is drawn from
    the seed. Pass ``yaw=0`` for the canonical layout (single-feature scenes face +x).
    """
    if name not in _BUILDERS:
        raise ValueError(f"unknown scene {name!r}: choose one of {', '.join(SCENES)}")
    rng = np.random.default_rng([int(seed), 0x5CE7E])
    boxes, feats, free = _BUILDERS[name](rng)
    turn = float(rng.uniform(0.0, 2 * math.pi)) if yaw is None else float(yaw)
    (fx, fy), half, fyaw = free
    c, s = math.cos(turn), math.sin(turn)
    free_turned = ((c * fx - s * fy, s * fx + c * fy), half, fyaw + turn)
    return SceneSpec(
        name=name,
        seed=int(seed),
        boxes=tuple([_floor()] + [b.turned(turn) for b in boxes]),
        features=tuple(f.turned(turn) for f in feats),
        yaw=turn,
        free_area=free_turned,
    )
