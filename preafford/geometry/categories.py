"""The 18 procedural object categories, each a seeded generator of convex primitives.

Importing this module registers every category in :data:`preafford.geometry.objects.CATEGORIES`
(``make_object`` imports it on first use). A generator ``generate(rng)`` returns a list of
CONVEX trimesh primitives (boxes, cylinders, convex hulls of point sets) whose union is the
object, in metres, lying in its natural rest pose on z = 0: flat things on their largest face,
mugs, bottles, cans, jars, cups, vases, boxes and blocks upright, the flashlight on its side.
Every primitive becomes one PhysX convex collision shape, so nothing here may be concave;
concave features (finger loops, mug handles, arches, frames) are built from several convex
pieces that overlap by :data:`FUSE` so that manifold3d fuses them into one watertight body.

The size ranges are chosen against a Franka-like parallel gripper (finger pads open to at most
0.080 m and begin 0.012 m above the fingertip, so nothing lower than 12 mm can be pinched):

* HARD categories are truly ungraspable as they lie: they are either at most
  :data:`FLAT_MAX_HEIGHT` thick (phone, tablet, switch plate, window, scissors, pliers) or every
  part rising more than 11 mm above the table belongs to a connected cross-section wider than
  0.09 m in every horizontal direction (laptop, keyboard, the hat's crown, whose top is a broad
  flattened dome: sections narrower than 0.085 m span less than 8 mm). Keys sit 1-3 mm apart
  (no fingertip fits between) on a continuous base plate and rise at most
  :data:`KEY_MAX_RISE` above it.
* EASY categories can be pinched top-down: some horizontal width is at most
  :data:`EASY_MAX_WIDTH` over a 0.03 m tall band of heights more than 0.015 m above the table
  (for the flashlight lying on its side, which is lower than 0.048 m, everything from 0.015 m
  up to 3 mm below its top), and they rest stably: upright on a flat foot, the flashlight
  settled onto its head rim and tail.

Sizes (m; length x width x height as the object lies; the bounds the generators keep to,
checked over seeds 0-99) and densities (kg/m^3, effective: shells and part-filled containers are
hollow in reality, so the density is the one that gives the real object's mass to the solid
shape; the mass column is what seeds 0-99 give):

==========  ====  ===========================================================  =======  =========
category    hard  size range (m)                                               density  mass (kg)
==========  ====  ===========================================================  =======  =========
hat         yes   crown 0.17-0.21 x 0.15-0.19 at its base, 0.08-0.11 tall;          45  0.06-0.12
                  visor reaching 0.055-0.08 beyond it: 0.23-0.29 long overall
laptop      yes   0.28-0.38 x 0.19-0.265, closed 0.015-0.024 thick                1000  1.08-1.90
scissors    yes   0.10-0.24 long, 0.05-0.09 wide, 0.005-0.0105 thick              7800  0.05-0.15
keyboard    yes   0.29-0.47 x 0.11-0.25 (palm rest), 0.019-0.035 high              600  0.44-0.98
tablet      yes   0.19-0.29 x 0.13-0.21, 0.006-0.0105 thick with the camera       1800  0.36-0.70
phone       yes   0.13-0.175 x 0.06-0.09, 0.007-0.0105 thick with the camera      2300  0.15-0.25
pliers      yes   0.14-0.25 long, 0.035-0.075 wide, 0.007-0.0105 thick            5500  0.11-0.36
switch      yes   plate 0.08-0.23 x 0.068-0.125 (1-3 gangs), 0.007-0.0105          900  0.02-0.10
window      yes   0.25-0.50 x 0.18-0.40, frame 0.006-0.0105 thick                 1500  0.33-1.62
mug         no    body 0.062-0.071 across, 0.085-0.11 tall; 0.07-0.105 long       1000  0.24-0.42
                  with the handle
bottle      no    body 0.05-0.071 across (oval: 0.034 thin), 0.15-0.30 tall        450  0.09-0.41
can         no    0.053-0.069 across, 0.07-0.17 tall                               850  0.12-0.46
box         no    0.08-0.14 x 0.04-0.068, 0.08-0.20 tall                           250  0.08-0.38
jar         no    0.05-0.071 across with the lid, 0.055-0.17 tall                  950  0.16-0.45
cup         no    0.05-0.09 across (foot 0.042-0.058), 0.07-0.20 tall (straw)      450  0.05-0.24
vase        no    0.04-0.13 across, 0.12-0.28 tall                                 400  0.06-0.56
flashlight  no    0.10-0.25 long, tube 0.025-0.045 across, head <= 0.06           1100  0.06-0.44
block       no    0.045-0.10 x 0.03-0.07, 0.045-0.08 tall (cube, brick,            750  0.06-0.18
                  cylinder/prism, triangular prism, arch, bridge, frustum)
==========  ====  ===========================================================  =======  =========

The evaluated shapes (shape seed EVAL_SHAPE_OFFSET + k + 1000 x seed: 300 per category for
k < 3 and seeds 0-99, measured 2026-12-25) stay within 0.02 kg of that column except the
window (0.32-1.85 kg), the laptop (0.98-1.87), the bottle (0.07-0.46), the box (0.06-0.41)
and the cup (0.05-0.28).

Every generator varies proportions and features (key layouts, hinges, loops, brims, frames,
muntins, handles, lids, bevels, camera bumps, ...) so seeds 0..9 give clearly different shapes,
and keeps to at most 40 primitives so that physics and the union stay fast.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TypeVar

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from preafford.geometry.objects import Category, register

Parts = list[trimesh.Trimesh]
GenerateFn = Callable[[np.random.Generator], Parts]
T = TypeVar("T")

#: Overlap (m) between primitives that touch, so the union fuses them into one body.
FUSE = 0.0005
#: Thickest a flat hard object may be (m): finger pads start 12 mm above the fingertip.
FLAT_MAX_HEIGHT = 0.0105
#: How far a cap's panel seams stand proud of the crown (m).
SEAM_RISE = 0.0012
#: Widest cross-section (m) an easy object offers the 0.080 m gripper opening.
EASY_MAX_WIDTH = 0.072
#: Largest radius (m) of a round easy object's graspable part (slightly under half the width).
EASY_MAX_RADIUS = 0.0355
#: Facets of round primitives.
ROUND = 28
SMALL_ROUND = 16
#: Facets of a body lying on its side (coarser, so the facet it rests on is broad enough
#: for PhysX to settle it), and the ring phase that puts a facet, not an edge, down.
LYING_ROUND = 20
FACET_DOWN = math.pi / LYING_ROUND
#: Most primitives per object (physics speed).
MAX_PARTS = 40


# --------------------------------------------------------------------------------------------
# random helpers
# --------------------------------------------------------------------------------------------


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _pick(rng: np.random.Generator, options: Sequence[T]) -> T:
    return options[int(rng.integers(len(options)))]


def _coin(rng: np.random.Generator, p: float = 0.5) -> bool:
    return bool(rng.random() < p)


# --------------------------------------------------------------------------------------------
# convex primitives
# --------------------------------------------------------------------------------------------


def _hull(points: np.ndarray | Sequence[Sequence[float]]) -> trimesh.Trimesh:
    """Convex hull of a 3D point set (the one primitive everything else reduces to)."""
    return trimesh.convex.convex_hull(np.asarray(points, dtype=np.float64))


def _box(extents: Sequence[float], center: Sequence[float] = (0.0, 0.0, 0.0)) -> trimesh.Trimesh:
    mesh = trimesh.creation.box(extents=np.asarray(extents, dtype=np.float64))
    mesh.apply_translation(np.asarray(center, dtype=np.float64))
    return mesh


def _ellipse(
    rx: float, ry: float, n: int, center: Sequence[float] = (0.0, 0.0), phase: float = 0.0
) -> np.ndarray:
    """(n, 2) points of an ellipse (a regular n-gon when rx == ry)."""
    t = phase + np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.column_stack([center[0] + rx * np.cos(t), center[1] + ry * np.sin(t)])


def _rounded_rect(
    lx: float, ly: float, r: float, n_corner: int = 5, center: Sequence[float] = (0.0, 0.0)
) -> np.ndarray:
    """(k, 2) outline of an lx x ly rectangle with corner radius r."""
    r = float(np.clip(r, 0.0, 0.5 * min(lx, ly) - 1e-5))
    hx, hy = lx / 2 - r, ly / 2 - r
    if r < 1e-5:
        pts = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    else:
        pts = []
        for k, (sx, sy) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
            a = np.linspace(k * np.pi / 2, (k + 1) * np.pi / 2, n_corner)
            pts.append(np.column_stack([sx * hx + r * np.cos(a), sy * hy + r * np.sin(a)]))
        pts = np.vstack(pts)
    return pts + np.asarray(center, dtype=np.float64)


def _loft(layers: Sequence[tuple[np.ndarray, float | np.ndarray]]) -> trimesh.Trimesh:
    """Convex hull of 2D outlines stacked at heights z (a scalar or one z per outline point)."""
    pts = []
    for outline, z in layers:
        outline = np.asarray(outline, dtype=np.float64)
        zz = np.broadcast_to(np.asarray(z, dtype=np.float64), (len(outline),))
        pts.append(np.column_stack([outline, zz]))
    return _hull(np.vstack(pts))


def _prism(outline: np.ndarray, z0: float, z1: float) -> trimesh.Trimesh:
    return _loft([(outline, z0), (outline, z1)])


def _frustum(
    r0: float,
    r1: float,
    z0: float,
    z1: float,
    sections: int = ROUND,
    center: Sequence[float] = (0.0, 0.0),
) -> trimesh.Trimesh:
    """Upright truncated cone (a cylinder when r0 == r1)."""
    return _loft(
        [(_ellipse(r0, r0, sections, center), z0), (_ellipse(r1, r1, sections, center), z1)]
    )


def _cylinder(
    radius: float,
    height: float,
    center: Sequence[float],
    axis: str = "z",
    sections: int = ROUND,
    phase: float = 0.0,
) -> trimesh.Trimesh:
    """Cylinder of ``height`` along ``axis`` ('x', 'y' or 'z') centred on ``center``."""
    ring = _ellipse(radius, radius, sections, phase=phase)
    h = height / 2
    local = np.vstack(
        [
            np.column_stack([ring, np.full(len(ring), -h)]),
            np.column_stack([ring, np.full(len(ring), h)]),
        ]
    )
    order = {"z": [0, 1, 2], "x": [2, 0, 1], "y": [1, 2, 0]}[axis]
    return _hull(local[:, order] + np.asarray(center, dtype=np.float64))


def _revolve(
    profile: Sequence[tuple[float, float]],
    unit: np.ndarray,
    center: Sequence[float] = (0.0, 0.0),
) -> Parts:
    """Stacked lofts of a unit outline scaled by r along a (z, r) profile (a lathe in pieces).

    Each consecutive pair of profile knots gives one convex loft, so the union may have any
    profile: waists, shoulders and lips included.
    """
    c = np.asarray(center, dtype=np.float64)
    parts = []
    for (z0, r0), (z1, r1) in zip(profile[:-1], profile[1:], strict=True):
        if z1 - z0 < 1e-5:
            continue
        parts.append(_loft([(unit * r0 + c, z0), (unit * r1 + c, z1 + FUSE)]))
    return parts


def _revolve_x(profile: Sequence[tuple[float, float]], sections: int = LYING_ROUND) -> Parts:
    """:func:`_revolve` for a body lying along x: (x, r) profile, a flat facet facing down."""
    ring = _ellipse(1.0, 1.0, sections, phase=math.pi / sections)
    parts = []
    for (x0, r0), (x1, r1) in zip(profile[:-1], profile[1:], strict=True):
        if x1 - x0 < 1e-5:
            continue
        ends = [
            np.column_stack([np.full(sections, x), ring * r])
            for x, r in ((x0, r0), (x1 + FUSE, r1))
        ]
        parts.append(_hull(np.vstack(ends)))
    return parts


def _rod(
    p0: Sequence[float],
    p1: Sequence[float],
    hw0: float,
    hw1: float,
    z0: float,
    z1: float,
    chamfer: float = 0.0,
) -> trimesh.Trimesh:
    """Flat bar lying on the table from plan point p0 to p1, half-width hw0 -> hw1, z0..z1.

    ``chamfer`` bevels the four long edges (a rounded-ish handle section).
    """
    a, b = np.asarray(p0, dtype=np.float64), np.asarray(p1, dtype=np.float64)
    d = (b - a) / max(float(np.linalg.norm(b - a)), 1e-9)
    n = np.array([-d[1], d[0]])
    c = min(chamfer, 0.45 * (z1 - z0), 0.45 * min(hw0, hw1))
    pts = []
    for p, hw in ((a, hw0), (b, hw1)):
        for s in (-1.0, 1.0):
            for off, z in ((hw - c, z0), (hw, z0 + c), (hw, z1 - c), (hw - c, z1)):
                q = p + s * off * n
                pts.append([q[0], q[1], z])
    return _hull(pts)


def _arc_band(
    center: Sequence[float],
    radii: Sequence[float],
    width: float,
    w_range: tuple[float, float],
    theta: tuple[float, float],
    n: int,
    plane: str = "xy",
    exponent: float = 2.0,
) -> Parts:
    """A loop (or part of one) around a hole, as n convex trapezoidal segments.

    The centre line is the superellipse ``|u/a|^p + |v/b|^p = 1`` (p = ``exponent``; 2 is an
    ellipse, larger is squarer) in the (u, v) plane, from angle theta[0] to theta[1]; the band
    is ``width`` wide in-plane and spans ``w_range`` out of plane. ``plane`` 'xy' puts (u, v)
    on the table (scissors loops, w = z); 'xz' stands it up (mug handles, w = y).
    """
    a, b = radii
    ts = np.linspace(theta[0], theta[1], n + 1)
    dt = (theta[1] - theta[0]) / n

    def point(t: float) -> np.ndarray:
        c, s = math.cos(t), math.sin(t)
        e = 2.0 / exponent
        return np.array(
            [
                center[0] + a * math.copysign(abs(c) ** e, c),
                center[1] + b * math.copysign(abs(s) ** e, s),
            ]
        )

    def offsets(t: float) -> tuple[np.ndarray, np.ndarray]:
        p = point(t)
        tan = point(t + 1e-4) - point(t - 1e-4)
        nrm = np.array([tan[1], -tan[0]]) / max(float(np.linalg.norm(tan)), 1e-12)
        return p - nrm * width / 2, p + nrm * width / 2

    parts = []
    for t0, t1 in zip(ts[:-1], ts[1:], strict=True):
        uv = [*offsets(t0 - 0.08 * dt), *offsets(t1 + 0.08 * dt)]  # overlap the neighbours
        pts = []
        for u, v in uv:
            for w in w_range:
                pts.append([u, v, w] if plane == "xy" else [u, w, v])
        parts.append(_hull(pts))
    return parts


def _transform(parts: Parts, matrix: np.ndarray) -> Parts:
    out = []
    for p in parts:
        q = p.copy()
        q.apply_transform(matrix)
        out.append(q)
    return out


def _rotate_z(parts: Parts, angle: float, about: Sequence[float] = (0.0, 0.0, 0.0)) -> Parts:
    return _transform(parts, trimesh.transformations.rotation_matrix(angle, [0, 0, 1], about))


def _settle_about_y(parts: Parts) -> Parts:
    """Tilt a body lying along x about the y axis onto the facet of its (x, z) silhouette's
    lower hull that is under its centre of mass (e.g. a flashlight on head rim and tail)."""
    pts = np.vstack([p.vertices[:, [0, 2]] for p in parts])
    vols = np.array([p.volume for p in parts])
    com_x = float(np.sum(vols * np.array([p.center_mass[0] for p in parts])) / vols.sum())
    hull = ConvexHull(pts)
    for simplex, eq in zip(hull.simplices, hull.equations, strict=True):
        if eq[1] >= -1e-9:  # not facing down
            continue
        (xa, za), (xb, zb) = sorted(pts[simplex].tolist())
        if xa - 1e-9 <= com_x <= xb + 1e-9:
            angle = math.atan2(zb - za, xb - xa)
            return _transform(parts, trimesh.transformations.rotation_matrix(angle, [0, 1, 0]))
    return parts


def _drop_to_table(parts: Parts) -> Parts:
    """Translate so the lowest vertex is on z = 0."""
    z = min(float(p.vertices[:, 2].min()) for p in parts)
    return _transform(parts, trimesh.transformations.translation_matrix([0.0, 0.0, -z]))


# --------------------------------------------------------------------------------------------
# hard: train
# --------------------------------------------------------------------------------------------

#: Fractions of the crown height at which its superellipse profile is sampled.
_CROWN_LEVELS = (0.0, 0.2, 0.38, 0.54, 0.67, 0.78, 0.86, 0.92, 0.96, 0.985, 1.0)


def _hat(rng: np.random.Generator) -> Parts:
    """Baseball cap: a flattened-dome crown (one hull, optional 5/6 panel seams), a flat,
    curved (3 pieces) or squared visor, and an optional snap-back strap; no top button."""
    rx = _u(rng, 0.085, 0.105)  # half length (front-back, brim towards +x)
    ry = _u(rng, 0.075, min(0.095, rx - 0.004))
    h = _u(rng, 0.08, 0.11)
    n = _u(rng, 3.6, 5.0)  # superellipse exponent: the higher, the broader and flatter the top
    lean = _u(rng, 0.0, 0.025)  # the apex sits towards the back
    narrow = _u(rng, 0.0, 0.08)  # the crown narrows sideways towards the top
    pts = []
    for f in _CROWN_LEVELS:
        s = (1.0 - f**n) ** (1.0 / n) if f < 1.0 else 0.0
        z = f * h
        cx = -lean * f**2
        if s < 1e-6:
            pts.append([cx, 0.0, z])
        else:
            ring = _ellipse(rx * s, ry * s * (1.0 - narrow * f), 24, (cx, 0.0))
            pts.extend(np.column_stack([ring, np.full(len(ring), z)]))
    parts = [_hull(pts)]
    seams = _pick(rng, (0, 5, 6))  # plain, five- or six-panel crown
    for k in range(seams):
        phi = (2 * np.pi * k / seams) + (0.0 if seams == 6 else np.pi / 5)
        ribbon = []
        for f in _CROWN_LEVELS[1:-1]:
            s = (1.0 - f**n) ** (1.0 / n)
            c = np.array([-lean * f**2, 0.0])
            axes = np.array([rx * s, ry * s * (1.0 - narrow * f)])
            for dphi in (-0.012, 0.012):
                p = c + axes * [math.cos(phi + dphi), math.sin(phi + dphi)]
                out = (p - c) / np.linalg.norm(p - c)
                for o in (SEAM_RISE, -0.003):
                    ribbon.append([*(p + o * out), f * h])
        parts.append(_hull(ribbon))

    style = _pick(rng, ("flat", "curved", "square"))
    reach = _u(rng, 0.055, 0.08)
    half = ry * _u(rng, 0.82, 1.0)
    t = _u(rng, 0.0025, 0.004)
    x0 = 0.25 * rx  # the visor starts inside the crown so the two fuse
    x1 = rx + reach

    def strip(ya: float, yb: float, za: float, zb: float) -> trimesh.Trimesh:
        """The visor between y = ya and y = yb, its underside rising linearly from za to zb."""
        phi = np.linspace(math.asin(ya / half), math.asin(yb / half), 7)
        plan = np.vstack(
            [
                [[x0, ya], [x0, yb]],
                np.column_stack([x0 + (x1 - x0) * np.cos(phi), half * np.sin(phi)]),
            ]
        )
        z = za + (zb - za) * (plan[:, 1] - ya) / (yb - ya)
        return _loft([(plan, z), (plan, z + t)])

    if style == "flat":
        parts.append(strip(-half, half, 0.0, 0.0))
    elif style == "curved":
        lift = _u(rng, 0.003, 0.005)  # the middle of a curved visor stands off the table
        yc = half * _u(rng, 0.3, 0.45)
        parts += [
            strip(-half, -yc + 0.002, 0.0, lift),
            strip(-yc, yc, lift, lift),
            strip(yc - 0.002, half, lift, 0.0),
        ]
    else:
        corner = _u(rng, 0.012, 0.03)
        plan = _rounded_rect(x1 - x0, 2 * half, corner, 6, ((x0 + x1) / 2, 0.0))
        parts.append(_prism(plan, 0.0, t))
    if _coin(rng, 0.5):  # the snap-back strap at the back, below pinching height
        parts.append(_box((0.012, _u(rng, 0.04, 0.065), 0.009), (-rx + 0.004, 0.0, 0.0045)))
    return parts


def _laptop(rng: np.random.Generator) -> Parts:
    """Closed laptop: base + lid slabs, hinge barrel(s), optional feet, bevel, wedge, rear block."""
    hinge = _pick(rng, ("bar", "pair", "block"))
    rear = _u(rng, 0.012, 0.022) if hinge == "block" else 0.0  # depth of a rear vent block
    w = _u(rng, 0.28, 0.38)
    d = float(np.clip(w * _u(rng, 0.63, 0.72), 0.19, 0.26 - rear))
    mass = _u(rng, 1.15, 1.8)
    total = float(np.clip(mass / (LAPTOP_DENSITY * w * d * 0.93), 0.015, 0.024))
    feet = _pick(rng, ("none", "round", "strips"))
    foot_h = 0.0 if feet == "none" else _u(rng, 0.0012, 0.0025)
    body = total - foot_h
    lid_t = body * _u(rng, 0.3, 0.42)
    base_t = body - lid_t
    corner = _u(rng, 0.004, 0.016)
    style = _pick(rng, ("slab", "bevel", "wedge"))
    front = _u(rng, 0.55, 0.75) if style == "wedge" else 1.0  # base thickness at the front
    z0 = foot_h

    def seam(outline: np.ndarray) -> np.ndarray:
        """Height of the base top (the lid's underside) at each outline point."""
        v = (outline[:, 1] + d / 2) / d
        return z0 + base_t * (front + (1.0 - front) * v)

    outline = _rounded_rect(w, d, corner)
    if style == "bevel":
        inset = _u(rng, 0.002, 0.005)
        bottom = _rounded_rect(w - 2 * inset, d - 2 * inset, max(corner - inset, 0.001))
        base = _loft([(bottom, z0), (outline, z0 + 0.6 * base_t), (outline, seam(outline) + FUSE)])
    else:
        base = _loft([(outline, z0), (outline, seam(outline) + FUSE)])
    lid_in = _u(rng, -0.0015, 0.002)  # negative: the lid overhangs the base
    lid_outline = _rounded_rect(w - 2 * lid_in, d - 2 * lid_in, max(corner - lid_in, 0.001))
    lid_seam = seam(lid_outline)
    parts = [base, _loft([(lid_outline, lid_seam), (lid_outline, lid_seam + lid_t)])]

    back_seam = z0 + base_t
    r = 0.9 * min(base_t, lid_t)
    y_h = d / 2 - 0.4 * r
    if hinge in ("bar", "block"):
        parts.append(_cylinder(r, w * _u(rng, 0.55, 0.85), (0.0, y_h, back_seam), "x", SMALL_ROUND))
    else:
        length, x = _u(rng, 0.03, 0.06), w * _u(rng, 0.28, 0.38)
        parts += [_cylinder(r, length, (s * x, y_h, back_seam), "x", SMALL_ROUND) for s in (-1, 1)]
    if hinge == "block":  # a rear vent block behind the hinge, as on gaming laptops
        parts.append(
            _box(
                (w * _u(rng, 0.5, 0.8), rear + 0.002, base_t * 0.9),
                (0.0, d / 2 + rear / 2 - 0.001, z0 + base_t * 0.45),
            )
        )
    if feet == "round":
        fr, m = _u(rng, 0.004, 0.008), _u(rng, 0.02, 0.04)
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(
                    _frustum(
                        fr,
                        fr,
                        0.0,
                        foot_h + FUSE,
                        SMALL_ROUND,
                        (sx * (w / 2 - m), sy * (d / 2 - m)),
                    )
                )
    elif feet == "strips":
        for sy in (-1, 1):
            parts.append(
                _box(
                    (w * _u(rng, 0.6, 0.8), 0.006, foot_h + FUSE),
                    (0.0, sy * (d / 2 - 0.02), (foot_h + FUSE) / 2),
                )
            )
    return parts


#: Scissors: a blade is this far behind the pivot at its root (m).
_BLADE_ROOT_BACK = 0.012


def _scissors(rng: np.random.Generator) -> Parts:
    """Closed or slightly open scissors: two stacked blades, two finger loops, a pivot screw."""
    blade_len = _u(rng, 0.05, 0.13)
    root_w = _u(rng, 0.012, 0.02)
    tip_w = _pick(rng, (0.0012, _u(rng, 0.004, 0.008)))  # pointed or blunt
    bt = _u(rng, 0.0015, 0.0025)  # blade thickness
    plastic = _coin(rng, 0.6)
    rw = _u(rng, 0.004, 0.0065) if plastic else _u(rng, 0.0025, 0.0038)  # loop band width
    style = _pick(rng, ("classic", "office", "shears"))
    small = (_u(rng, 0.009, 0.012), _u(rng, 0.008, 0.011))  # inner semi-axes (along x, y)
    long_ = (_u(rng, 0.018, 0.03), _u(rng, 0.009, 0.012))
    loops = {"classic": (small, small), "office": (long_, small), "shears": (long_, long_)}[style]
    shank = _u(rng, 0.008, 0.03)
    # handle thickness from a target mass: the blades are steel plates, the rest is handle
    blades = 2 * bt * (blade_len + _BLADE_ROOT_BACK) * (root_w + tip_w) / 2
    handle_area = sum(np.pi * ((ai + rw) * (bi + rw) - ai * bi) + shank * rw for ai, bi in loops)
    ht_range = (0.005, 0.0095) if plastic else (max(2 * bt, 0.003), 0.005)
    ht = float(np.clip((_u(rng, 0.07, 0.13) / SCISSORS_DENSITY - blades) / handle_area, *ht_range))
    opening = math.radians(_u(rng, 0.0, 9.0))
    curve = math.radians(_u(rng, 8.0, 16.0)) if _coin(rng, 0.3) else 0.0
    parts: Parts = []
    for side, (ai, bi), z_blade in ((-1, loops[0], 0.0), (1, loops[1], bt - FUSE)):
        # lever = one blade (towards +x) + the loop on the other side of the pivot (towards -x)
        lever: Parts = []
        off = side * _u(rng, 0.0, 0.002)
        if curve == 0.0:
            blade = np.array(
                [
                    [-_BLADE_ROOT_BACK, off - root_w / 2],
                    [-_BLADE_ROOT_BACK, off + root_w / 2],
                    [blade_len, off + tip_w / 2],
                    [blade_len, off - tip_w / 2],
                ]
            )
            lever.append(_prism(blade, z_blade, z_blade + bt))
        else:  # curved (nail) scissors: the outer 40 % of both blades bends the same way
            xk = 0.6 * blade_len
            wk = root_w + (tip_w - root_w) * (xk + _BLADE_ROOT_BACK) / (
                blade_len + _BLADE_ROOT_BACK
            )
            root = np.array(
                [
                    [-_BLADE_ROOT_BACK, off - root_w / 2],
                    [-_BLADE_ROOT_BACK, off + root_w / 2],
                    [xk + 0.002, off + wk / 2],
                    [xk + 0.002, off - wk / 2],
                ]
            )
            tip = np.array(
                [
                    [xk - 0.002, off - wk / 2],
                    [xk - 0.002, off + wk / 2],
                    [blade_len, off + tip_w / 2],
                    [blade_len, off - tip_w / 2],
                ]
            )
            lever.append(_prism(root, z_blade, z_blade + bt))
            lever += _rotate_z([_prism(tip, z_blade, z_blade + bt)], curve, (xk, off, 0.0))
        ao, bo = ai + rw, bi + rw
        cx, cy = -shank - _BLADE_ROOT_BACK - ao, side * (bo + 0.001)
        segments = (10 if plastic else 8) + (2 if ai > 0.015 else 0)
        lever += _arc_band(
            (cx, cy), (ai + rw / 2, bi + rw / 2), rw, (0.0, ht), (0.0, 2 * np.pi), segments, "xy"
        )
        lever.append(
            _rod(
                (-0.004, side * 0.002),
                (cx + ai + rw * 0.5, cy),
                root_w * 0.35,
                rw * 0.75,
                0.0,
                max(ht, 2 * bt),
                0.0,
            )
        )
        if style != "classic" and side == -1 and _coin(rng, 0.6):  # finger rest spur
            spur_x = cx - ao * 0.4
            lever.append(
                _rod(
                    (spur_x, cy + side * (bo - rw)),
                    (spur_x + 0.01, cy + side * (bo + 0.011)),
                    rw * 0.5,
                    rw * 0.35,
                    0.0,
                    ht * 0.8,
                )
            )
        parts += _rotate_z(lever, -side * opening / 2)
    if plastic and _coin(rng, 0.5):  # moulded bolster around the pivot
        parts.append(
            _prism(
                _ellipse(_u(rng, 0.012, 0.02), root_w * 0.6, 12, (-0.006, 0.0)),
                0.0,
                min(ht, 2 * bt + 0.002),
            )
        )
    pivot_top = min(FLAT_MAX_HEIGHT, max(ht, 2 * bt) + _u(rng, 0.0008, 0.0015))
    parts.append(
        _frustum(_u(rng, 0.003, 0.0055), _u(rng, 0.003, 0.0055), 0.0, pivot_top, SMALL_ROUND)
    )
    return parts


#: Key blocks of a keyboard as (row, x, width, rows tall) in key units; row 0 is the
#: function row, rows 1-5 the main block (number row to space bar).
_KEYS_FUNCTION = ((0, 0.0, 1.0, 1), (0, 2.0, 4.0, 1), (0, 6.5, 4.0, 1), (0, 11.0, 4.0, 1))
_KEYS_MAIN = (
    (1, 0.0, 13.0, 1), (1, 13.0, 2.0, 1),
    (2, 0.0, 1.5, 1), (2, 1.5, 12.0, 1), (2, 13.5, 1.5, 1),
    (3, 0.0, 1.75, 1), (3, 1.75, 11.0, 1), (3, 12.75, 2.25, 1),
    (4, 0.0, 2.25, 1), (4, 2.25, 10.0, 1), (4, 12.25, 2.75, 1),
    (5, 0.0, 3.75, 1), (5, 3.75, 6.25, 1), (5, 10.0, 5.0, 1),
)  # fmt: skip
_KEYS_NAV = (
    (0, 15.25, 3.0, 1),
    (1, 15.25, 3.0, 1),
    (2, 15.25, 3.0, 1),
    (4, 16.25, 1.0, 1),
    (5, 15.25, 3.0, 1),
)
_KEYS_NUMPAD = (
    (1, 18.5, 4.0, 1), (2, 18.5, 3.0, 1), (3, 18.5, 3.0, 1), (2, 21.5, 1.0, 2),
    (4, 18.5, 3.0, 1), (5, 18.5, 2.0, 1), (5, 20.5, 1.0, 1), (4, 21.5, 1.0, 2),
)  # fmt: skip
#: 75 %: the bottom rows' right modifiers shrink to make room for the arrows and a column.
_KEYS_COMPACT = _KEYS_MAIN[:8] + (
    (4, 0.0, 2.25, 1), (4, 2.25, 10.0, 1), (4, 12.25, 1.75, 1), (4, 14.0, 1.0, 1),
    (5, 0.0, 3.75, 1), (5, 3.75, 6.25, 1), (5, 10.0, 3.0, 1), (5, 13.0, 3.0, 1),
    (0, 15.25, 0.75, 1), (1, 15.0, 1.0, 2), (3, 15.0, 1.0, 2),
)  # fmt: skip
#: layout name -> (key blocks, gap in rows between the function row and the main block).
_KEYBOARD_LAYOUTS: dict[str, tuple[tuple[tuple[float, float, float, float], ...], float]] = {
    "full": (_KEYS_FUNCTION + _KEYS_MAIN + _KEYS_NAV + _KEYS_NUMPAD, 0.5),
    "numpad_only": (
        _KEYS_FUNCTION + _KEYS_MAIN + tuple((r, x - 3.25, w, h) for r, x, w, h in _KEYS_NUMPAD),
        0.5,
    ),
    "tenkeyless": (_KEYS_FUNCTION + _KEYS_MAIN + _KEYS_NAV, 0.5),
    "compact": (_KEYS_FUNCTION + _KEYS_COMPACT, 0.15),
    "sixty": (_KEYS_MAIN, 0.0),
}
#: Highest a key top rises above the base plate (m): below the 11 mm a pad could pinch.
KEY_MAX_RISE = 0.0095


def _keyboard(rng: np.random.Generator) -> Parts:
    """Keyboard: one continuous base plate with a grid of key blocks 1-3 mm apart on it."""
    layout = _pick(rng, tuple(_KEYBOARD_LAYOUTS))
    blocks, fgap = _KEYBOARD_LAYOUTS[layout]
    u = _u(rng, 0.0182, 0.0195)  # key pitch
    gap = _u(rng, 0.001, 0.003)
    mechanical = _coin(rng, 0.55)
    rise = _u(rng, 0.0065, KEY_MAX_RISE) if mechanical else _u(rng, 0.003, 0.005)
    taper = _u(rng, 0.0012, 0.0028) if mechanical else 0.0
    first_row = min(r for r, *_ in blocks)
    x_units = max(x + w for _, x, w, _ in blocks)
    rows = 6 - first_row + fgap
    kw, kd = x_units * u, rows * u
    frame = len(blocks) <= 26 and _coin(rng, 0.5)
    fg, fw = (_u(rng, 0.001, 0.003), _u(rng, 0.003, 0.006)) if frame else (0.0, 0.0)
    m0 = 0.006 + fg + fw  # the plate's margin round the keys (and their bezel)
    side, back, front = _u(rng, m0, m0 + 0.014), _u(rng, m0, m0 + 0.024), _u(rng, m0, m0 + 0.014)
    media = int(rng.integers(3, 7)) if len(blocks) <= 26 and _coin(rng, 0.35) else 0
    if media:  # a row of round media buttons in the plate's back margin
        back = max(back, m0 + 0.016)
    front = max(front, 0.112 - kd - back)  # the short side is at least 0.11 m deep
    w, d = kw + 2 * side, kd + back + front
    wrist = _coin(rng, 0.3)
    wrist_d = _u(rng, 0.04, 0.07) if wrist else 0.0
    tilt = math.radians(_u(rng, 2.0, 5.0)) if _coin(rng, 0.5) else 0.0
    mass = _u(rng, 0.5, 0.8)
    hb = float(np.clip(mass / (KEYBOARD_DENSITY * w * (d + 0.6 * wrist_d)), 0.012, 0.024))
    hb = min(hb, 0.0345 - rise - (d + wrist_d) * math.sin(tilt))
    hb = max(hb, 0.0185 - rise)
    corner = _u(rng, 0.002, 0.012)
    outline = _rounded_rect(w, d, corner)
    if _coin(rng, 0.5):
        parts = [_prism(outline, 0.0, hb)]
    else:  # chamfered top edges
        c = _u(rng, 0.002, 0.004)
        parts = [
            _loft(
                [
                    (outline, 0.0),
                    (outline, hb - c),
                    (_rounded_rect(w - 2 * c, d - 2 * c, max(corner - c, 0.001)), hb),
                ]
            )
        ]
    x0, y0 = -w / 2 + side, d / 2 - back
    for row, x, bw, bh in blocks:
        ry = (row - first_row) + (fgap if row >= 1 and first_row == 0 else 0.0)
        cx = x0 + (x + bw / 2) * u
        cy = y0 - (ry + bh / 2) * u
        ex, ey = bw * u - gap, bh * u - gap
        foot = _rounded_rect(ex, ey, 0.001, 2, (cx, cy))
        top = _rounded_rect(ex - 2 * taper, ey - 2 * taper, 0.001, 2, (cx, cy))
        parts.append(_loft([(foot, hb - FUSE), (top, hb + rise)]))
    for k in range(media):  # behind the keys (and their bezel), in the back margin
        centre = (x0 + kw - (k + 0.5) * 0.016, y0 + fg + fw + 0.008)
        parts.append(_frustum(0.005, 0.0045, hb - FUSE, hb + 0.5 * rise, SMALL_ROUND, centre))
    if layout == "full" and _coin(rng, 0.6):  # a volume knob over the numpad's indicator area
        r = _u(rng, 0.006, 0.009)
        parts.append(
            _frustum(r, r, hb - FUSE, hb + rise, SMALL_ROUND, (x0 + 20.5 * u, y0 - 0.5 * u))
        )
    if frame:  # a raised bezel around the keys, 1-3 mm away from them
        fh = rise * _u(rng, 0.4, 0.8)
        ow, od = kw + 2 * (fg + fw), kd + 2 * (fg + fw)
        cxk, cyk = x0 + kw / 2, y0 - kd / 2
        for sy in (-1, 1):
            parts.append(_box((ow, fw, fh + FUSE), (cxk, cyk + sy * (od - fw) / 2, hb + fh / 2)))
        for sx in (-1, 1):
            parts.append(
                _box(
                    (fw, od - 2 * fw + FUSE, fh + FUSE),
                    (cxk + sx * (ow - fw) / 2, cyk, hb + fh / 2),
                )
            )
    if wrist:
        wh = hb * _u(rng, 0.6, 0.95)
        parts.append(
            _prism(
                _rounded_rect(
                    w * _u(rng, 0.85, 1.0),
                    wrist_d + 0.004,
                    0.01,
                    4,
                    (0.0, -d / 2 - wrist_d / 2 + 0.002),
                ),
                0.0,
                wh,
            )
        )
    if tilt > 0.0:  # flip-out feet at the back raise it; it pivots on its front bottom edge
        front_y = -d / 2 - wrist_d
        parts = _transform(
            parts, trimesh.transformations.rotation_matrix(tilt, [1, 0, 0], [0, front_y, 0])
        )
        fy = d / 2 - 0.012
        z_top = (fy - front_y) * math.sin(tilt) + 0.002
        fx = w / 2 - _u(rng, 0.02, 0.05)
        parts += [_box((0.025, 0.012, z_top), (s * fx, fy, z_top / 2)) for s in (-1, 1)]
    return _drop_to_table(parts)


def _slate(
    rng: np.random.Generator,
    length: float,
    width: float,
    body_t: float,
    corner: float,
    bezel: tuple[float, float],
    camera: tuple[float, float],
) -> Parts:
    """A flat device lying screen down (phone, tablet): rounded slab, screen glass, camera bump.

    ``bezel`` is the range of the screen glass inset from the edge (its step is on the table
    side), ``camera`` the range of the camera island's side; everything stays within
    :data:`FLAT_MAX_HEIGHT`.
    """
    step = _u(rng, 0.0004, 0.0009) if _coin(rng, 0.6) else 0.0
    z0 = step
    outline = _rounded_rect(length, width, corner, 6)
    edge = _pick(rng, ("flat", "round", "chamfer"))
    if edge == "flat":
        body = _prism(outline, z0, z0 + body_t)
    elif edge == "round":
        e = body_t * _u(rng, 0.2, 0.35)
        inner = _rounded_rect(length - 2 * e, width - 2 * e, max(corner - e, 0.001), 6)
        body = _loft(
            [(inner, z0), (outline, z0 + e), (outline, z0 + body_t - e), (inner, z0 + body_t)]
        )
    else:
        e = body_t * _u(rng, 0.25, 0.45)
        inner = _rounded_rect(length - 2 * e, width - 2 * e, max(corner - e, 0.001), 6)
        body = _loft([(outline, z0), (outline, z0 + body_t - e), (inner, z0 + body_t)])
    parts = [body]
    if step > 0:
        b = _u(rng, *bezel)
        glass = _rounded_rect(length - 2 * b, width - 2 * b, max(corner - b, 0.001), 6)
        parts.append(_prism(glass, 0.0, z0 + FUSE))
    top = z0 + body_t
    room = FLAT_MAX_HEIGHT - top  # what the camera may stand proud of the back
    kind = _pick(rng, ("none", "lens", "island", "strip", "dual"))
    s = _u(rng, *camera)
    m = _u(rng, 0.004, 0.012)  # margin from the corner
    cx, cy = length / 2 - m - s / 2, width / 2 - m - s / 2
    hb = min(room, _u(rng, 0.0006, 0.0016))
    if kind == "lens":
        parts.append(_frustum(s * 0.3, s * 0.28, top - FUSE, top + hb, SMALL_ROUND, (cx, cy)))
    elif kind in ("island", "dual"):
        isl = _rounded_rect(s, s * (1.0 if kind == "island" else 0.55), s * 0.25, 4, (cx, cy))
        parts.append(_prism(isl, top - FUSE, top + hb * 0.6))
        n_lens = int(rng.integers(1, 4)) if kind == "island" else 2
        for k in range(n_lens):
            ang = 2 * np.pi * k / n_lens + 0.6
            off = 0.0 if n_lens == 1 else s * 0.22
            parts.append(
                _frustum(
                    s * 0.16,
                    s * 0.15,
                    top,
                    top + hb,
                    SMALL_ROUND,
                    (
                        cx + off * math.cos(ang),
                        cy + off * math.sin(ang) * (0.55 if kind == "dual" else 1),
                    ),
                )
            )
    elif kind == "strip":  # a bar across the width, as on some phones
        bar = _rounded_rect(s * 0.7, width - 2 * m, s * 0.3, 5, (cx, 0.0))
        parts.append(_prism(bar, top - FUSE, top + hb))
    case = _pick(rng, ("none", "none", "bumpers", "lip"))
    if case == "bumpers":  # rugged corner bumpers, flush with the back
        br = min(corner, 0.006) + 0.0015
        for sx in (-1, 1):
            for sy in (-1, 1):
                c = (sx * (length / 2 - br + 0.0015), sy * (width / 2 - br + 0.0015))
                parts.append(_frustum(br, br, 0.0, top, SMALL_ROUND, c))
    elif case == "lip":  # a case rim standing 0.6 mm proud of the screen side
        lw = 0.0025
        for sy in (-1, 1):
            parts.append(
                _box(
                    (length - 2 * corner, lw, z0 + body_t * 0.5),
                    (0.0, sy * (width / 2 - lw / 2), (z0 + body_t * 0.5) / 2),
                )
            )
        for sx in (-1, 1):
            parts.append(
                _box(
                    (lw, width - 2 * corner, z0 + body_t * 0.5),
                    (sx * (length / 2 - lw / 2), 0.0, (z0 + body_t * 0.5) / 2),
                )
            )
    if _coin(rng, 0.6):  # side buttons, flush with the thickness
        bl = _u(rng, 0.008, 0.03)
        for k in range(int(rng.integers(1, 3))):
            parts.append(
                _box(
                    (bl, 0.0012, body_t * 0.4),
                    (length * (0.15 + 0.15 * k), width / 2, z0 + body_t / 2),
                )
            )
    return parts


def _thickness_for_mass(
    mass: float, density: float, area: float, bounds: tuple[float, float]
) -> float:
    """Slab thickness that gives a flat device of plan ``area`` about ``mass`` (clipped)."""
    return float(np.clip(mass / (density * area * 0.95), *bounds))


def _tablet(rng: np.random.Generator) -> Parts:
    length = _u(rng, 0.19, 0.285)
    width = float(np.clip(length * _u(rng, 0.66, 0.76), 0.13, 0.21))
    body_t = _thickness_for_mass(
        _u(rng, 0.34, 0.62), TABLET_DENSITY, length * width, (0.006, 0.0085)
    )
    return _slate(rng, length, width, body_t, _u(rng, 0.008, 0.025), (0.004, 0.014), (0.012, 0.03))


# --------------------------------------------------------------------------------------------
# hard: unseen test
# --------------------------------------------------------------------------------------------


def _phone(rng: np.random.Generator) -> Parts:
    length = _u(rng, 0.13, 0.17)
    width = length * _u(rng, 0.46, 0.52)
    body_t = _thickness_for_mass(
        _u(rng, 0.145, 0.215), PHONE_DENSITY, length * width, (0.007, 0.0088)
    )
    return _slate(rng, length, width, body_t, _u(rng, 0.005, 0.014), (0.001, 0.004), (0.012, 0.035))


def _pliers(rng: np.random.Generator) -> Parts:
    """Pliers lying flat: two (gripped) handles, a joint with rivet, jaws of one of four kinds."""
    length = _u(rng, 0.14, 0.24)
    jaw = _pick(rng, ("combination", "needle", "diagonal", "duckbill"))
    frac, root_hw, tip_hw = {
        "combination": (_u(rng, 0.22, 0.28), _u(rng, 0.009, 0.012), _u(rng, 0.005, 0.007)),
        "needle": (_u(rng, 0.33, 0.42), _u(rng, 0.008, 0.01), _u(rng, 0.0012, 0.0025)),
        "diagonal": (_u(rng, 0.16, 0.22), _u(rng, 0.01, 0.013), _u(rng, 0.005, 0.008)),
        "duckbill": (_u(rng, 0.25, 0.3), _u(rng, 0.008, 0.01), _u(rng, 0.008, 0.011)),
    }[jaw]
    jr = _u(rng, 0.009, 0.014)  # joint radius
    jaw_len = length * frac
    hl = length - jaw_len - jr
    ts = _u(rng, 0.006, 0.0088)  # steel thickness
    grips = _coin(rng, 0.75)
    stops = grips and _coin(rng, 0.4)
    tg = min(FLAT_MAX_HEIGHT, ts + _u(rng, 0.001, 0.0025))
    spread = _u(rng, 0.012, 0.028)
    bow = _u(rng, 0.0, 0.01)
    hw0, hw1 = _u(rng, 0.004, 0.006), _u(rng, 0.005, 0.008)
    parts: Parts = []
    for side in (-1, 1):
        line = [
            (-jr * 0.3, side * 0.003),
            (-jr - 0.45 * hl, side * (0.5 * spread + bow)),
            (-jr - hl, side * spread),
        ]
        hws = (hw0, 0.5 * (hw0 + hw1), hw1)
        for k in range(2):
            parts.append(_rod(line[k], line[k + 1], hws[k], hws[k + 1], 0.0, ts, 0.0015))
        if grips:
            g0 = np.array(line[1]) + 0.35 * (np.array(line[0]) - np.array(line[1]))
            gh = _u(rng, 0.0012, 0.002)
            parts.append(_rod(g0, line[1], hws[1] + gh * 0.5, hws[1] + gh, 0.0, tg, 0.002))
            parts.append(_rod(line[1], line[2], hws[1] + gh, hws[2] + gh, 0.0, tg, 0.002))
            parts.append(_frustum(hws[2] + gh, hws[2] + gh, 0.0, tg, SMALL_ROUND, line[2]))
            if stops:  # a finger stop at the front of the grip
                parts.append(
                    _rod(
                        g0,
                        g0 + (np.array(line[1]) - g0) * 0.2,
                        hws[1] + gh + 0.0025,
                        hws[1] + gh + 0.0025,
                        0.0,
                        tg,
                        0.002,
                    )
                )
    if _coin(rng, 0.3):  # leaf spring between the handles, lying flat
        a, b = np.array([-jr - 0.15 * hl, 0.0]), np.array([-jr - 0.4 * hl, 0.0])
        parts.append(
            _rod(
                a + [0.0, -(0.25 * spread + 0.004)],
                a + [0.0, 0.25 * spread + 0.004],
                0.0015,
                0.0015,
                0.0,
                ts * 0.5,
            )
        )
        parts.append(
            _rod(
                b + [0.0, -(0.5 * spread + bow)],
                b + [0.0, 0.5 * spread + bow],
                0.0015,
                0.0015,
                0.0,
                ts * 0.5,
            )
        )
    if _coin(rng, 0.4):  # slip joint: an elongated pivot plate
        parts.append(_prism(_rounded_rect(2.4 * jr, 2 * jr, jr * 0.99, 6), 0.0, ts))
    else:
        parts.append(_frustum(jr, jr, 0.0, ts, ROUND))
    rivet_r = _u(rng, 0.003, 0.005)
    parts.append(
        _frustum(
            rivet_r,
            rivet_r * 0.9,
            0.0,
            min(FLAT_MAX_HEIGHT, ts + _u(rng, 0.0005, 0.0012)),
            SMALL_ROUND,
        )
    )
    opening = math.radians(_u(rng, 0.0, 6.0)) if _coin(rng, 0.5) else 0.0
    tip_t = ts * _u(rng, 0.6, 0.85)
    for side in (-1, 1):  # each jaw half, y >= 0 or y <= 0, meeting at the centre line
        plan = np.array(
            [
                [-jr * 0.5, -side * FUSE],
                [jaw_len, -side * FUSE],
                [jaw_len, side * tip_hw],
                [jaw_len * 0.25, side * root_hw],
                [-jr * 0.5, side * root_hw],
            ]
        )
        if jaw == "diagonal":  # cutting edges angled across the tip
            plan[2] = [jaw_len - 0.4 * tip_hw, side * tip_hw]
        z_top = ts + (tip_t - ts) * np.clip(plan[:, 0] / jaw_len, 0.0, 1.0)
        half = _loft([(plan, 0.0), (plan, z_top)])
        parts += _rotate_z([half], side * opening / 2)
    return parts


def _switch(rng: np.random.Generator) -> Parts:
    """Wall switch plate lying face up: bevelled plate, 1-3 gangs of rockers or toggles, screws."""
    gangs = int(rng.integers(1, 4))
    style = _pick(rng, ("us", "eu"))
    if style == "us":
        pitch = 0.0465
        h = _u(rng, 0.113, 0.125)
        w = _u(rng, 0.068, 0.078) + (gangs - 1) * pitch
    else:
        pitch = 0.071
        side = _u(rng, 0.08, 0.087)
        h, w = side, side + (gangs - 1) * pitch
    tp = _u(rng, 0.003, 0.0055)
    bevel = _u(rng, 0.001, 0.004)
    corner = _u(rng, 0.001, 0.01)
    plate = _loft(
        [
            (_rounded_rect(w, h, corner), 0.0),
            (_rounded_rect(w - 2 * bevel, h - 2 * bevel, max(corner - bevel, 0.0005)), tp),
        ]
    )
    parts = [plate]
    top_room = FLAT_MAX_HEIGHT - tp
    for g in range(gangs):
        cx = (g - (gangs - 1) / 2) * pitch
        kind = _pick(rng, ("rocker", "toggle", "double") if style == "us" else ("rocker", "double"))
        if kind == "toggle":
            parts.append(_box((0.011, 0.025, 0.0012 + FUSE), (cx, 0.0, tp + 0.0006)))
            lever_h = min(top_room, _u(rng, 0.003, 0.005))
            up = _pick(rng, (-1, 1))
            lever = np.array(
                [
                    [-0.0035, -0.004],
                    [0.0035, -0.004],
                    [0.003, 0.004 + up * 0.004],
                    [-0.003, 0.004 + up * 0.004],
                ]
            )
            parts.append(_loft([(lever, tp), (lever * [0.8, 1.0] + [0, up * 0.002], tp + lever_h)]))
        else:
            n = 1 if kind == "rocker" else 2
            rw = (_u(rng, 0.031, 0.034) if style == "us" else _u(rng, 0.048, 0.055)) / n
            rh = _u(rng, 0.064, 0.068) if style == "us" else rw * n
            lo, hi = _u(rng, 0.0012, 0.002), min(top_room, _u(rng, 0.003, 0.0045))
            for k in range(n):
                x = cx + (k - (n - 1) / 2) * (rw + 0.0012)
                foot = _rounded_rect(rw, rh, 0.0015, 3, (x, 0.0))
                up = _pick(rng, (-1, 1))  # which end of the rocker is pressed in
                z = tp + lo + (hi - lo) * (0.5 + 0.5 * up * foot[:, 1] / (rh / 2))
                parts.append(_loft([(foot, tp - FUSE), (foot * [0.97, 0.97] + [x * 0.03, 0], z)]))
        if style == "us" or _coin(rng, 0.3):  # plate screws above and below the switch
            sy = h / 2 - _u(rng, 0.01, 0.014)
            for s in (-1, 1):
                parts.append(
                    _frustum(0.003, 0.0026, tp - FUSE, tp + 0.0007, SMALL_ROUND, (cx, s * sy))
                )
    return parts


def _frame_bars(lx: float, ly: float, fw: float, z0: float, z1: float, bevel: float) -> Parts:
    """Four mitred frame bars around an lx x ly rectangle, fw wide, inner top edge bevelled."""
    parts = []
    e = 2 * FUSE  # each bar runs a little past its mitre so the corners fuse
    for ang, half_len, half_w in (
        (0.0, lx / 2, ly / 2),
        (np.pi / 2, ly / 2, lx / 2),
        (np.pi, lx / 2, ly / 2),
        (1.5 * np.pi, ly / 2, lx / 2),
    ):
        # bar along +x' at y' = half_w (outer edge) .. half_w - fw (inner edge)
        bottom = np.array(
            [
                [-half_len - e, half_w],
                [half_len + e, half_w],
                [half_len - fw + e, half_w - fw],
                [-half_len + fw - e, half_w - fw],
            ]
        )
        top = bottom.copy()
        top[2:, 1] += bevel
        top[2, 0] -= bevel
        top[3, 0] += bevel
        c, s = math.cos(ang), math.sin(ang)
        rot = np.array([[c, -s], [s, c]])
        parts.append(_loft([(bottom @ rot.T, z0), (top @ rot.T, z1)]))
    return parts


def _window(rng: np.random.Generator) -> Parts:
    """A small window sash lying flat: mitred or butt-jointed frame, pane, muntins, latch."""
    lx = _u(rng, 0.25, 0.5)
    ly = _u(rng, 0.18, min(0.4, lx))
    fw = _u(rng, 0.015, 0.045)
    latch = _coin(rng, 0.4)
    tf = _u(rng, 0.006, 0.0088 if latch else FLAT_MAX_HEIGHT)
    tp = _u(rng, 0.003, min(0.005, tf - 0.002))
    zp = _pick(rng, (0.0, (tf - tp) / 2))  # the pane on the bottom or in the middle
    bevel = _u(rng, 0.0, min(0.004, fw / 4)) if _coin(rng) else 0.0
    if _coin(rng, 0.6):
        parts = _frame_bars(lx, ly, fw, 0.0, tf, bevel)
    else:  # butt joints: stiles run full length, rails between them
        parts = [_box((fw, ly, tf), (s * (lx - fw) / 2, 0.0, tf / 2)) for s in (-1, 1)]
        rail = fw * _u(rng, 1.0, 1.5)
        parts += [
            _box((lx - 2 * fw + 2 * FUSE, rail, tf), (0.0, s * (ly - rail) / 2, tf / 2))
            for s in (-1, 1)
        ]
    rebate = _u(rng, 0.004, min(0.008, fw * 0.6))
    parts.append(
        _box((lx - 2 * fw + 2 * rebate, ly - 2 * fw + 2 * rebate, tp), (0.0, 0.0, zp + tp / 2))
    )
    pattern = _pick(rng, ("none", "cross", "grid", "rail", "bars"))
    mw = _u(rng, 0.008, 0.02)
    tm = _u(rng, max(tp + 0.001, 0.004), tf)
    nx, ny = {
        "none": (0, 0),
        "cross": (1, 1),
        "grid": (int(rng.integers(2, 4)), int(rng.integers(1, 3))),
        "rail": (0, 1),
        "bars": (int(rng.integers(2, 5)), 0),
    }[pattern]
    ix, iy = lx - 2 * fw, ly - 2 * fw
    for k in range(nx):  # vertical bars (along y)
        x = -ix / 2 + ix * (k + 1) / (nx + 1)
        parts.append(_box((mw, iy + 2 * FUSE, tm), (x, 0.0, tm / 2)))
    for k in range(ny):
        y = -iy / 2 + iy * (k + 1) / (ny + 1)
        width = mw * (2.5 if pattern == "rail" else 1.0)
        parts.append(
            _box(
                (ix + 2 * FUSE, width, tm if pattern != "rail" else tf),
                (0.0, y, (tm if pattern != "rail" else tf) / 2),
            )
        )
    if latch:  # a flat sash latch on the frame
        lh = _u(rng, 0.001, FLAT_MAX_HEIGHT - tf)
        parts.append(
            _box(
                (_u(rng, 0.025, 0.045), min(fw * 0.8, 0.015), lh + FUSE),
                (0.0, -ly / 2 + fw / 2, tf + lh / 2),
            )
        )
    return parts


# --------------------------------------------------------------------------------------------
# easy: train
# --------------------------------------------------------------------------------------------


def _circle(n: int = ROUND) -> np.ndarray:
    return _ellipse(1.0, 1.0, n)


def _radius_at(profile: Sequence[tuple[float, float]], z: float) -> float:
    zs, rs = zip(*profile, strict=True)
    return float(np.interp(z, zs, rs))


def _mug(rng: np.random.Generator) -> Parts:
    """Mug: polygonal body (straight, tapered, barrel, bell), optional foot and lip, a handle."""
    h = _u(rng, 0.085, 0.11)
    body = _pick(rng, ("straight", "tapered", "barrel", "bell"))
    shape = {
        "straight": [(0.0, 1.0), (1.0, 1.0)],
        "tapered": [(0.0, _u(rng, 0.8, 0.9)), (1.0, 1.0)],
        "barrel": [(0.0, 0.9), (0.5, 1.0), (1.0, _u(rng, 0.88, 0.95))],
        "bell": [(0.0, 1.0), (_u(rng, 0.45, 0.65), _u(rng, 0.86, 0.92)), (1.0, _u(rng, 0.93, 1.0))],
    }[body]
    r = _u(rng, 0.031, EASY_MAX_RADIUS)
    profile = [(f * h, s * r) for f, s in shape]
    if _coin(rng, 0.5):  # foot ring
        profile = [
            (0.0, profile[0][1] * _u(rng, 0.84, 0.92)),
            (_u(rng, 0.003, 0.006), profile[0][1]),
        ] + profile[1:]
    if _coin(rng, 0.4):  # rolled lip
        top = profile[-1][1]
        profile = profile[:-1] + [(h - 0.004, top), (h - 0.004, top + 0.0012), (h, top + 0.0012)]
    scale = min(1.0, EASY_MAX_RADIUS / max(rr for _, rr in profile))
    profile = [(z, rr * scale) for z, rr in profile]
    parts = _revolve(profile, _circle())
    zc = h * _u(rng, 0.48, 0.6)
    span = h * _u(rng, 0.45, 0.68)
    reach = _u(rng, 0.016, 0.032)
    hw = _u(rng, 0.006, 0.01)  # radial width of the handle band
    ty = _u(rng, 0.008, 0.014)  # its thickness across
    xa = min(_radius_at(profile, zc - span / 2), _radius_at(profile, zc + span / 2)) - 0.003
    handle = _pick(rng, ("round", "d", "square", "ear"))
    if handle == "ear":
        span, reach = span * 0.6, reach * 0.7
    if handle == "square":
        xo = xa + reach
        for z in (zc - span / 2, zc + span / 2):
            parts.append(
                _box(
                    (reach + hw / 2 + 0.003, ty, hw),
                    (xa + (reach + hw / 2 - 0.003) / 2 + 0.003, 0.0, z),
                )
            )
        parts.append(_box((hw, ty, span + hw), (xo, 0.0, zc)))
    else:
        p, segments = {"round": (2.0, 7), "d": (3.5, 6), "ear": (2.0, 5)}[handle]
        parts += _arc_band(
            (xa, zc),
            (reach, span / 2),
            hw,
            (-ty / 2, ty / 2),
            (-np.pi / 2, np.pi / 2),
            segments,
            "xz",
            p,
        )
    if _coin(rng, 0.35):  # thumb rest on top of the handle
        parts.append(
            _box((0.012, ty * 0.9, 0.004), (xa + 0.008, 0.0, zc + span / 2 + hw / 2 + 0.0015))
        )
    return parts


def _bottle(rng: np.random.Generator) -> Parts:
    """Bottle: round/square/oval body (optional grip waist), shoulder, neck, cap (sports nozzle)."""
    section = _pick(rng, ("round", "square", "oval"))
    unit = {
        "round": _circle(),
        "square": _rounded_rect(2.0, 2.0, _u(rng, 0.3, 0.7), 5),
        "oval": _ellipse(1.0, _u(rng, 0.6, 0.8), ROUND),
    }[section]
    r = _u(rng, 0.025, EASY_MAX_RADIUS)
    height = _u(rng, 0.15, 0.3)
    rn = _u(rng, 0.0105, 0.016)  # neck radius
    cap_h = _u(rng, 0.012, 0.025)
    cap_r = rn + _u(rng, 0.001, 0.003)
    zb = height * _u(rng, 0.45, 0.68)  # top of the body
    zs = zb + (height - zb - cap_h) * _u(rng, 0.35, 0.75)  # top of the shoulder
    profile = [(0.0, r * 0.9), (0.008, r)]
    if _coin(rng, 0.4):  # a grip waist
        zw = zb * _u(rng, 0.35, 0.6)
        profile += [(zw - 0.015, r), (zw, r * _u(rng, 0.8, 0.9)), (zw + 0.015, r)]
    profile.append((zb, r))
    shoulder = _pick(rng, ("round", "conical", "stepped"))
    if shoulder == "round":
        for f in (0.3, 0.55, 0.8):
            profile.append((zb + f * (zs - zb), rn + (r - rn) * math.sqrt(1 - f * f)))
    elif shoulder == "stepped":
        profile += [(zb + 0.4 * (zs - zb), r * 0.8), (zb + 0.45 * (zs - zb), r * 0.62)]
    body = _revolve(profile, unit)
    round_unit = _circle(ROUND)
    body.append(_loft([(unit * profile[-1][1], profile[-1][0]), (round_unit * rn, zs + FUSE)]))
    z_cap = height - cap_h
    body += _revolve([(zs, rn), (z_cap, rn)], round_unit)
    if _coin(rng, 0.5):  # support ring under the cap
        body.append(_frustum(rn + 0.003, rn + 0.003, z_cap - 0.006, z_cap - 0.004, SMALL_ROUND))
    nozzle = _coin(rng, 0.3)
    cap_top = height - (0.01 if nozzle else 0.0)
    body.append(_frustum(cap_r, cap_r, z_cap, cap_top, _pick(rng, (12, 20, ROUND))))
    if nozzle:
        body.append(_frustum(cap_r * 0.7, cap_r * 0.45, cap_top - FUSE, height, SMALL_ROUND))
    return body


def _can(rng: np.random.Generator) -> Parts:
    """Drink or food can: tapered foot and neck with rim, or seamed food can with ribs; pull tab."""
    kind = _pick(rng, ("soda", "slim", "tall", "food", "stubby", "bottlecan"))
    r, h = {
        "soda": (_u(rng, 0.03, 0.034), _u(rng, 0.1, 0.13)),
        "slim": (_u(rng, 0.026, 0.03), _u(rng, 0.12, 0.17)),
        "tall": (_u(rng, 0.03, 0.034), _u(rng, 0.135, 0.17)),
        "food": (_u(rng, 0.028, 0.034), _u(rng, 0.07, 0.12)),
        "stubby": (_u(rng, 0.026, 0.032), _u(rng, 0.07, 0.1)),
        "bottlecan": (_u(rng, 0.028, 0.033), _u(rng, 0.13, 0.17)),
    }[kind]
    if kind == "food":
        seam = 0.001
        parts = _revolve([(0.0, r + seam), (0.004, r + seam)], _circle())
        parts += _revolve([(0.004 - FUSE, r), (h - 0.004, r)], _circle())
        parts += _revolve([(h - 0.004, r + seam), (h, r + seam)], _circle())
        n_ribs = int(rng.integers(0, 4))
        for k in range(n_ribs):
            z = 0.004 + (h - 0.008) * (k + 1) / (n_ribs + 1)
            parts.append(_frustum(r + 0.0006, r + 0.0006, z - 0.002, z + 0.002))
        return parts
    foot, neck = _u(rng, 0.005, 0.013), _u(rng, 0.007, 0.016)
    rn = r * _u(rng, 0.8, 0.9)
    if kind == "bottlecan":  # aluminium bottle: long shoulder, threaded neck, screw cap
        zs = h * _u(rng, 0.6, 0.72)
        rn, cap_h = _u(rng, 0.012, 0.015), _u(rng, 0.012, 0.018)
        profile = [(0.0, r * 0.8), (foot, r), (zs, r), (h - cap_h - 0.012, rn), (h - cap_h, rn)]
        parts = _revolve(profile, _circle())
        parts.append(_frustum(rn + 0.0015, rn + 0.0015, h - cap_h, h, 20))
        return parts
    profile = [
        (0.0, r * _u(rng, 0.72, 0.85)),
        (foot, r),
        (h - neck, r),
        (h - 0.0025, rn),
        (h - 0.0025, rn * 1.03),
        (h, rn * 1.03),
    ]
    parts = _revolve(profile, _circle())
    for _ in range(int(rng.integers(0, 3))):  # embossed beads round the body
        z = foot + (h - neck - foot) * _u(rng, 0.1, 0.9)
        parts.append(_frustum(r + 0.0005, r + 0.0005, z - 0.0015, z + 0.0015))
    if _coin(rng, 0.6):  # pull tab
        parts.append(_box((0.019, 0.012, 0.0012), (rn * 0.35, 0.0, h - 0.0015)))
    return parts


def _box_carton(rng: np.random.Generator) -> Parts:
    """Small carton standing upright: a body with sharp, rounded or chamfered vertical edges
    and one of six tops (flat, telescoping lid, gable with fin, bevelled, carry handle, tuck
    flap)."""
    a = _u(rng, 0.04, 0.068)  # the narrow side: what the gripper closes on
    b = _u(rng, max(0.08, 1.15 * a), 0.14)
    h = _u(rng, 0.08, min(0.2, 3.5 * a))
    edge = _pick(rng, ("sharp", "rounded", "chamfered"))
    cut = {"sharp": 0.0, "rounded": _u(rng, 0.004, 0.012), "chamfered": _u(rng, 0.004, 0.012)}[edge]
    outline = _rounded_rect(b, a, cut, 4 if edge == "rounded" else 2)

    def body(z1: float) -> trimesh.Trimesh:
        return _prism(outline, 0.0, z1)

    top = _pick(rng, ("flat", "lid", "gable", "bevel", "handle", "flap"))
    if top == "flat":
        return [body(h)]
    if top == "lid":  # telescoping lid over the top
        lid_h, lip = _u(rng, 0.015, 0.035), _u(rng, 0.001, 0.002)
        lid = _rounded_rect(
            b + 2 * lip, a + 2 * lip, cut + lip if cut else 0.0, 4 if edge == "rounded" else 2
        )
        return [body(h - lid_h + FUSE), _prism(lid, h - lid_h, h)]
    if top == "gable":  # milk-carton roof and sealing fin
        fin, roof = _u(rng, 0.007, 0.012), _u(rng, 0.02, 0.035)
        zb = h - roof - fin
        ridge = np.array([[-b / 2, -0.0015], [b / 2, -0.0015], [b / 2, 0.0015], [-b / 2, 0.0015]])
        return [
            body(zb + FUSE),
            _loft([(outline, zb), (ridge, zb + roof)]),
            _box((b, 0.004, fin + FUSE), (0.0, 0.0, h - fin / 2 - FUSE / 2)),
        ]
    if top == "bevel":
        inset, zb = _u(rng, 0.004, 0.01), h * _u(rng, 0.75, 0.9)
        inner = _rounded_rect(
            b - 2 * inset, a - 2 * inset, max(cut - inset, 0.0), 4 if edge == "rounded" else 2
        )
        return [_loft([(outline, 0.0), (outline, zb), (inner, h)])]
    if top == "handle":  # carry handle: two uprights and a grip bar over the top
        hh, hw = _u(rng, 0.015, 0.03), _u(rng, 0.035, min(0.07, b - 0.01))
        zb = h - hh
        return [
            body(zb),
            _box((0.006, 0.004, hh + FUSE), (-hw / 2, 0.0, zb + hh / 2)),
            _box((0.006, 0.004, hh + FUSE), (hw / 2, 0.0, zb + hh / 2)),
            _box((hw + 0.006, 0.004, 0.008), (0.0, 0.0, h - 0.004)),
        ]
    ft = _u(rng, 0.008, 0.018)  # tuck-end top: the flap's tongue stands up at the back edge
    return [
        body(h - ft),
        _box(
            (b * _u(rng, 0.6, 0.9), 0.002, ft + FUSE), (0.0, a / 2 - 0.001 - cut * 0.3, h - ft / 2)
        ),
    ]


def _jar(rng: np.random.Generator) -> Parts:
    """Jar with a lid: mason (shoulder, neck), straight, hexagonal, round-shouldered, squat."""
    style = _pick(rng, ("mason", "straight", "hex", "round", "squat"))
    lid_gap = 0.0015  # a lid overhangs its neck by this much
    if style == "squat":
        r, h = _u(rng, 0.031, EASY_MAX_RADIUS - lid_gap), _u(rng, 0.055, 0.075)
    else:
        r, h = _u(rng, 0.028, EASY_MAX_RADIUS - lid_gap), _u(rng, 0.08, 0.14)
    lid_h = _u(rng, 0.012, 0.022)
    zl = h - lid_h
    unit = _ellipse(1.0, 1.0, 6) if style == "hex" else _circle()
    if style in ("mason", "round"):
        rn = r * _u(rng, 0.78, 0.9)
        zs = zl - _u(rng, 0.006, 0.012)
        zb = zs - (r - rn) * (1.6 if style == "round" else 0.8)
        prof = [(0.0, r * 0.94), (0.005, r), (zb, r)]
        if style == "round":
            prof += [(zb + 0.5 * (zs - zb), rn + (r - rn) * 0.8)]
        prof += [(zs, rn), (zl, rn)]
        lid_r = rn + lid_gap
    else:
        prof = [(0.0, r * 0.95), (0.004, r), (zl, r)]
        lid_r = (r * (0.87 if style == "hex" else 1.0)) + (0.0 if style == "hex" else lid_gap)
    parts = _revolve(prof, unit)
    lid = _pick(rng, ("flat", "domed", "knob", "dipper", "clamp"))
    lid_top = h - 0.004 if lid in ("domed", "knob") else h
    parts.append(_frustum(lid_r, lid_r, zl, lid_top, _pick(rng, (ROUND, 24, 36))))
    if lid_r <= EASY_MAX_RADIUS - 0.001 and _coin(rng, 0.4):  # knurled lid rim
        k = int(rng.integers(8, 13))
        for i in range(k):
            a = 2 * np.pi * i / k
            c = (lid_r * math.cos(a), lid_r * math.sin(a), (zl + lid_top) / 2)
            rib = _box((0.0016, 0.003, lid_top - zl - 0.002))
            rib.apply_transform(trimesh.transformations.rotation_matrix(a, [0, 0, 1]))
            rib.apply_translation(c)
            parts.append(rib)
    if _coin(rng, 0.35):  # embossed label panel on the side
        zp = zl * _u(rng, 0.3, 0.5)
        parts.append(
            _box(
                (0.002, r * 0.9, zl * 0.35),
                (r * (0.85 if style == "hex" else 1.0) - 0.0005, 0.0, zp),
            )
        )
    if lid == "domed":
        parts.append(_frustum(lid_r * 0.97, lid_r * 0.75, h - 0.004 - FUSE, h))
    elif lid == "dipper":  # honey dipper through the lid
        sr = _u(rng, 0.003, 0.005)
        parts.append(_frustum(sr, sr, h - FUSE, h + _u(rng, 0.02, 0.04), 12))
        parts.append(_frustum(sr * 2.2, sr * 2.2, h - FUSE, h + 0.003, 12, (0.0, 0.0)))
    elif lid == "clamp":  # clip-top: wire clamp down the side and a hinge at the back
        parts.append(
            _box(
                (0.004, 0.01, lid_h + 0.012),
                (lid_r - 0.002, 0.0, zl - 0.006 + (lid_h + 0.012) / 2 - 0.006),
            )
        )
        parts.append(_box((0.005, 0.014, 0.006), (-lid_r + 0.0025, 0.0, zl)))
    elif lid == "knob":
        kr = _u(rng, 0.006, 0.01)
        parts.append(_frustum(lid_r * 0.95, kr, h - 0.004 - FUSE, h, SMALL_ROUND))
        parts.append(_frustum(kr, kr * 1.2, h - FUSE, h + _u(rng, 0.008, 0.014), SMALL_ROUND))
    return parts


# --------------------------------------------------------------------------------------------
# easy: unseen test
# --------------------------------------------------------------------------------------------


def _cup(rng: np.random.Generator) -> Parts:
    """Tapered cup: paper (rolled rim), tumbler, sleeved, lidded take-away, faceted, stemmed."""
    style = _pick(rng, ("paper", "tumbler", "sleeve", "lidded", "faceted", "stemmed"))
    h = _u(rng, 0.07, 0.14)
    rb = _u(rng, 0.021, 0.029)
    rt = _u(rng, rb + 0.006, 0.043) if style != "tumbler" else rb + _u(rng, 0.002, 0.006)
    z_band = 0.048  # the graspable band ends here; keep it narrow enough
    rt = min(rt, rb + (EASY_MAX_RADIUS - 0.0012 - rb) * h / z_band)  # ribs stand 1 mm proud
    unit = (
        _ellipse(1.0, 1.0, int(rng.integers(8, 13)), phase=0.2) if style == "faceted" else _circle()
    )
    z0 = 0.0
    parts: Parts = []
    if style == "stemmed":
        foot_r = _u(rng, 0.03, 0.036)
        stem_r = _u(rng, 0.006, 0.011)
        z0 = _u(rng, 0.025, 0.04)
        parts += _revolve(
            [(0.0, foot_r), (0.004, foot_r * 0.9), (0.007, stem_r), (z0, stem_r)],
            _circle(SMALL_ROUND),
        )
        h = max(h, z0 + 0.06)
        rb = rb * 0.6
        parts += _revolve([(z0 - FUSE, rb), (h, rt)], unit)
        return parts
    if style == "tumbler":
        parts += _revolve([(0.0, rb * 0.93), (0.006, rb), (h, rt)], unit)
    else:
        parts += _revolve([(0.0, rb), (h, rt)], unit)

    def r_at(z: float) -> float:
        return rb + (rt - rb) * z / h

    if style in ("paper", "lidded"):  # rolled rim
        parts.append(_frustum(r_at(h) + 0.0015, r_at(h) + 0.0015, h - 0.003, h, ROUND))
    if style in ("paper", "faceted") and _coin(rng, 0.5):  # ribbed grip rings
        for k in range(int(rng.integers(2, 5))):
            z = h * (0.3 + 0.12 * k)
            parts.append(_frustum(r_at(z) + 0.001, r_at(z + 0.004) + 0.001, z, z + 0.004, ROUND))
    if style == "sleeve":
        za, zb = h * _u(rng, 0.25, 0.4), h * _u(rng, 0.65, 0.8)
        g = 0.0018
        parts.append(_frustum(min(r_at(za) + g, EASY_MAX_RADIUS), r_at(zb) + g, za, zb, ROUND))
    if style == "lidded":
        lt = rt + 0.002
        lh = _u(rng, 0.005, 0.008)
        parts.append(_frustum(lt, lt, h - 0.002, h + lh))
        dome = _u(rng, 0.004, 0.012)
        parts.append(_frustum(lt * 0.92, lt * _u(rng, 0.5, 0.75), h + lh - FUSE, h + lh + dome))
        if _coin(rng, 0.5):  # a straw standing out of the lid
            straw = min(_u(rng, 0.03, 0.06), CUP_MAX_HEIGHT - (h + lh + dome))
            parts.append(_frustum(0.003, 0.003, h, h + lh + dome + straw, 10, (lt * 0.3, 0.0)))
        else:  # sip opening bump
            parts.append(_box((0.012, 0.008, 0.005), (lt * 0.6, 0.0, h + lh + 0.002)))
    return parts


def _vase(rng: np.random.Generator) -> Parts:
    """Vase: a smooth profile (foot, belly, straight neck, flared lip) of stacked frustums.

    Sections are round or faceted (square, hexagonal, octagonal); the neck is always at
    most 0.066 m across over at least 0.035 m so a pad can close on it.
    """
    style = _pick(rng, ("amphora", "bud", "bulb", "cylinder", "gourd"))
    h = _u(rng, 0.12, 0.28)
    facets = _pick(rng, (ROUND, ROUND, 4, 6, 8))
    unit = _circle(facets) if facets == ROUND else _ellipse(1.0, 1.0, facets, phase=np.pi / facets)
    r_max = 0.065 if style != "bud" else EASY_MAX_RADIUS
    rn = _u(rng, 0.014, 0.028)  # neck
    neck = _u(rng, 0.035, 0.06)
    if style == "cylinder":
        rb, shoulder = _u(rng, 0.03, 0.05), _u(rng, 0.012, 0.03)
        z_neck = h - 0.01 - neck
        knots = [
            (0.0, rb * 0.95),
            (0.006, rb),
            (z_neck - shoulder, rb),
            (z_neck, rn),
            (h - 0.01, rn),
            (h, rn * 1.4),
        ]
    else:
        rf = _u(rng, 0.025, 0.042) if style != "bud" else _u(rng, 0.022, 0.03)
        rb = _u(rng, max(rf, 0.036 if style != "bud" else 0.026), r_max)
        zb = (
            h
            * {
                "amphora": _u(rng, 0.35, 0.5),
                "bud": _u(rng, 0.2, 0.35),
                "bulb": _u(rng, 0.3, 0.4),
                "gourd": 0.25,
            }[style]
        )
        zn = max(zb + 0.03, h - neck - _u(rng, 0.012, 0.03))
        neck = min(neck, h - zn - 0.012)
        rl = rn * _u(rng, 1.1, 1.5)
        ctrl_z = [0.0, zb, zn, zn + neck, h]
        ctrl_r = [rf, rb, rn, rn, rl]
        if style == "gourd":  # a second, smaller bulb under the neck
            ctrl_z = [0.0, zb, zb + 0.4 * (zn - zb), zb + 0.7 * (zn - zb), zn, zn + neck, h]
            ctrl_r = [rf, rb, 0.5 * (rb + rn), 0.75 * rb, rn, rn, rl]
        if style == "bud":
            ctrl_r = [min(v, EASY_MAX_RADIUS) for v in ctrl_r]
        from scipy.interpolate import PchipInterpolator

        zs = np.unique(
            np.concatenate([np.linspace(0.0, zn, int(rng.integers(4, 8))), [zn + neck, h]])
        )
        rs = PchipInterpolator(ctrl_z, ctrl_r)(zs)
        knots = list(zip(zs.tolist(), rs.tolist(), strict=True))
    # keep the mass realistic: shrink radii of a too voluminous vase
    vol = sum(
        np.pi * (z1 - z0) * (r0 * r0 + r0 * r1 + r1 * r1) / 3
        for (z0, r0), (z1, r1) in zip(knots[:-1], knots[1:], strict=True)
    )
    scale = min(1.0, math.sqrt(VASE_MAX_VOLUME / vol))
    knots = [(z, max(rr * scale, 0.012)) for z, rr in knots]
    parts = _revolve(knots, unit)
    if _coin(rng, 0.4):  # foot ring
        rf = knots[0][1]
        parts.append(_loft([(unit * (rf + 0.002), 0.0), (unit * (rf + 0.002), 0.005)]))
    if _coin(rng, 0.4):  # rolled lip
        rl = knots[-1][1]
        parts.append(_loft([(unit * (rl + 0.0015), h - 0.004), (unit * (rl + 0.0015), h)]))
    if style in ("amphora", "bulb") and _coin(rng, 0.6):  # a pair of ear handles (along x)
        zs, rs = zip(*knots, strict=True)
        z_lo, z_hi = knots[-3][0] - 0.4 * (knots[-3][0] - knots[-4][0]), knots[-2][0] - 0.005
        apothem = math.cos(math.pi / facets)  # the faceted body's faces face +-x
        xa = min(float(np.interp(z_lo, zs, rs)), float(np.interp(z_hi, zs, rs))) * apothem - 0.002
        reach, hw = _u(rng, 0.01, 0.018), _u(rng, 0.005, 0.008)
        for sx in (-1, 1):
            parts += _arc_band(
                (sx * xa, (z_lo + z_hi) / 2),
                (sx * reach, (z_hi - z_lo) / 2),
                hw,
                (-0.003, 0.003),
                (-np.pi / 2, np.pi / 2),
                4,
                "xz",
            )
    return parts


def _flashlight(rng: np.random.Generator) -> Parts:
    """Flashlight lying on its side: tube, wider head, tail cap, grip rings, clip, switch."""
    length = _u(rng, 0.1, 0.25)
    rb = _u(rng, 0.0125, 0.0225)  # body radius
    head = _pick(rng, ("flared", "straight", "lantern"))
    rh = {
        "flared": rb + _u(rng, 0.003, 0.008),
        "straight": rb + 0.0008,
        "lantern": min(0.0295, rb + _u(rng, 0.008, 0.014)),
    }[head]
    hl = length * _u(rng, 0.18, 0.3)  # head length
    tl = _u(rng, 0.01, 0.02)  # tail cap length
    # profile along x (axis), as (x, r), tail at x = 0
    prof = [(tl * 0.5, rb), (length - hl, rb)]  # the tube starts inside the tail cap
    if head == "straight":
        prof += [(length - hl, rh), (length, rh)]
    else:
        prof += [(length - hl * 0.55, rh), (length, rh)]
    parts = _revolve_x(prof)
    n_rings = int(rng.integers(0, 4))
    for k in range(n_rings):  # grip rings
        x = tl + (length - hl - tl) * (k + 1) / (n_rings + 1)
        parts.append(_cylinder(rb + 0.0008, 0.004, (x, 0.0, 0.0), "x", LYING_ROUND, FACET_DOWN))
    tail = [(0.0, rb * 0.9), (0.002, rb + 0.0006), (tl, rb + 0.0006)]  # chamfered tail cap
    parts += _revolve_x(tail)
    if _coin(rng, 0.5):  # pocket clip on top
        cl = _u(rng, 0.03, 0.05)
        parts.append(_box((cl, 0.008, 0.003), (tl + cl / 2, 0.0, rb + 0.0008)))
    if head != "straight" and _coin(rng, 0.5):  # crenellated strike bezel
        k = int(rng.integers(4, 7))
        for i in range(k):
            a = 2 * np.pi * i / k
            parts.append(
                _box(
                    (0.004, 0.005, 0.004),
                    (length + 0.0015, (rh - 0.002) * math.cos(a), (rh - 0.002) * math.sin(a)),
                )
            )
    elif _coin(rng, 0.5):  # hexagonal anti-roll collar behind the head
        hx = length - hl - 0.006
        ring = _ellipse(rb + 0.004, rb + 0.004, 6)
        parts.append(
            _hull(
                np.vstack(
                    [
                        np.column_stack([np.full(6, hx), ring]),
                        np.column_stack([np.full(6, hx + 0.008), ring]),
                    ]
                )
            )
        )
    switch = _pick(rng, ("tail", "side", "none"))
    if switch == "tail":
        parts.append(_cylinder(rb * 0.45, 0.004, (-0.0015, 0.0, 0.0), "x", SMALL_ROUND))
    elif switch == "side":
        parts.append(_box((0.012, 0.008, 0.004), (length - hl - 0.01, 0.0, rb + 0.0005)))
    return _drop_to_table(_settle_about_y(parts))


def _block(rng: np.random.Generator) -> Parts:
    """Toy block: bevelled cube, brick, cylinder/prism, triangular prism, arch, bridge, frustum."""
    shape = _pick(rng, ("cube", "brick", "cylinder", "prism", "arch", "bridge", "frustum"))
    if shape == "cube":
        a = _u(rng, 0.045, 0.06)
        c = _u(rng, 0.002, 0.008)
        inner = _rounded_rect(a - 2 * c, a - 2 * c, 0.0)
        outer = _rounded_rect(a, a, 0.0)
        return [_loft([(inner, 0.0), (outer, c), (outer, a - c), (inner, a)])]
    if shape == "brick":
        w, lng, h = _u(rng, 0.03, 0.045), _u(rng, 0.06, 0.1), _u(rng, 0.046, 0.06)
        parts = [_box((lng, w, h), (0.0, 0.0, h / 2))]
        if _coin(rng):  # studs on top
            n = int(rng.integers(2, 5))
            for k in range(n):
                x = -lng / 2 + lng * (k + 0.5) / n
                parts.append(_frustum(0.0045, 0.0045, h - FUSE, h + 0.003, SMALL_ROUND, (x, 0.0)))
        return parts
    if shape == "cylinder":
        n = _pick(rng, (ROUND, 6, 8, 5))
        r, h = _u(rng, 0.025, 0.031), _u(rng, 0.048, 0.08)
        return [_prism(_ellipse(r, r, n), 0.0, h)]
    if shape == "frustum":
        r0, h = _u(rng, 0.029, 0.035), _u(rng, 0.05, 0.07)
        return [_frustum(r0, r0 * _u(rng, 0.55, 0.8), 0.0, h, _pick(rng, (ROUND, 6, 8)))]
    if shape == "prism":  # triangular prism lying on a rectangular face, ridge up
        w, h, lng = _u(rng, 0.045, 0.06), _u(rng, 0.046, 0.06), _u(rng, 0.07, 0.09)
        apex = _u(rng, -0.3, 0.3) * w  # isosceles or skewed
        tri = np.array([[-w / 2, 0.0], [w / 2, 0.0], [apex, h]])
        pts = [[x, y, z] for x in (-lng / 2, lng / 2) for y, z in tri]
        return [_hull(pts)]
    lng, d, h = _u(rng, 0.07, 0.1), _u(rng, 0.03, 0.045), _u(rng, 0.045, 0.065)
    if shape == "bridge":  # rectangular opening: two legs and a beam
        ow, oh = lng * _u(rng, 0.3, 0.4), h * _u(rng, 0.4, 0.6)
        leg = (lng - ow) / 2
        return [
            _box((leg, d, h), (-(lng - leg) / 2, 0.0, h / 2)),
            _box((leg, d, h), ((lng - leg) / 2, 0.0, h / 2)),
            _box((ow + 2 * FUSE, d, h - oh), (0.0, 0.0, oh + (h - oh) / 2)),
        ]
    # arch: rectangular block minus a round-topped opening, in vertical convex strips
    rr = _u(rng, 0.012, min(0.022, lng * 0.3))
    zc = _u(rng, 0.0, max(0.0, h - rr - 0.012))
    parts = [
        _box((lng / 2 - rr, d, h), (-(lng / 2 + rr) / 2, 0.0, h / 2)),
        _box((lng / 2 - rr, d, h), ((lng / 2 + rr) / 2, 0.0, h / 2)),
    ]
    xs = rr * np.cos(np.linspace(np.pi, 0.0, 7))
    for xa, xb in zip(xs[:-1], xs[1:], strict=True):
        za, zb = (
            zc + math.sqrt(max(rr * rr - xa * xa, 0.0)),
            zc + math.sqrt(max(rr * rr - xb * xb, 0.0)),
        )
        pts = [
            [x, y, z]
            for y in (-d / 2, d / 2)
            for x, z in ((xa - FUSE, za), (xb + FUSE, zb), (xa - FUSE, h), (xb + FUSE, h))
        ]
        parts.append(_hull(pts))
    return parts


# --------------------------------------------------------------------------------------------
# registry
# --------------------------------------------------------------------------------------------

LAPTOP_DENSITY = 1000.0
SCISSORS_DENSITY = 7800.0  # steel; the handles' thickness keeps the mass realistic
TABLET_DENSITY = 1800.0
PHONE_DENSITY = 2300.0
KEYBOARD_DENSITY = 600.0
#: Solid volume (m^3) above which a vase's radii are scaled down (keeps it under 0.6 kg).
VASE_MAX_VOLUME = 0.0014
#: Tallest a cup may be, straw included (m).
CUP_MAX_HEIGHT = 0.2

_SPECS: tuple[tuple[str, bool, float, GenerateFn, tuple[float, float, float], str], ...] = (
    ("hat", True, 45.0, _hat, (0.20, 0.35, 0.60), "baseball cap, crown on the table, visor out"),
    ("laptop", True, LAPTOP_DENSITY, _laptop, (0.55, 0.56, 0.60), "closed laptop lying flat"),
    ("scissors", True, SCISSORS_DENSITY, _scissors, (0.80, 0.25, 0.25), "scissors lying flat"),
    ("keyboard", True, KEYBOARD_DENSITY, _keyboard, (0.18, 0.18, 0.20), "computer keyboard"),
    ("tablet", True, TABLET_DENSITY, _tablet, (0.25, 0.25, 0.28), "tablet lying screen down"),
    ("phone", True, PHONE_DENSITY, _phone, (0.12, 0.12, 0.14), "smartphone lying screen down"),
    ("pliers", True, 5500.0, _pliers, (0.85, 0.20, 0.15), "pliers lying flat"),
    ("switch", True, 900.0, _switch, (0.92, 0.91, 0.86), "wall switch plate lying face up"),
    ("window", True, 1500.0, _window, (0.70, 0.85, 0.95), "small window sash lying flat"),
    ("mug", False, 1000.0, _mug, (0.85, 0.35, 0.30), "mug standing upright"),
    ("bottle", False, 450.0, _bottle, (0.30, 0.65, 0.85), "bottle standing upright"),
    ("can", False, 850.0, _can, (0.80, 0.10, 0.15), "drink or food can standing upright"),
    ("box", False, 250.0, _box_carton, (0.80, 0.65, 0.40), "small carton standing upright"),
    ("jar", False, 950.0, _jar, (0.90, 0.75, 0.35), "lidded jar standing upright"),
    ("cup", False, 450.0, _cup, (0.95, 0.95, 0.90), "tapered cup standing upright"),
    ("vase", False, 400.0, _vase, (0.35, 0.60, 0.50), "vase standing upright"),
    ("flashlight", False, 1100.0, _flashlight, (0.25, 0.25, 0.25), "flashlight lying on its side"),
    ("block", False, 750.0, _block, (0.95, 0.60, 0.20), "wooden toy block"),
)

for _name, _hard, _density, _gen, _color, _desc in _SPECS:
    register(
        Category(
            name=_name, hard=_hard, density=_density, description=_desc, generate=_gen, color=_color
        )
    )
