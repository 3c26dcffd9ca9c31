"""The procedural categories: registry and split, watertight shapes, realistic sizes and masses,
variety across seeds, and the gripper-geometry rules that make a category hard or easy.

The gripper is Franka-like: finger pads open to 0.080 m and begin 0.012 m above the
fingertip, so nothing lower than 12 mm above the table can be pinched.

* Hard objects, as they lie: for every height t at which the fingertips could stand, each
  connected piece of the object above t that still rises more than 11 mm over t must be wider
  than 0.09 m in every horizontal direction (a flat object no thicker than 11 mm has no such
  piece at all). Pieces less than 4 mm apart count as one: no fingertip fits between them
  (keyboard keys are 1-3 mm apart).
* Easy objects: some horizontal width is at most 0.072 m over a 0.03 m tall band of heights
  that lies more than 0.015 m above the table (for objects lower than 0.048 m, everything from
  0.015 m up to 3 mm below their top), and they rest stably.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull
from shapely.geometry import Point, Polygon
from shapely.ops import unary_union

from preafford.geometry import categories
from preafford.geometry.objects import CATEGORIES, SPLITS, ObjectSpec, make_object

SEEDS = range(10)
ALL = [c for group in SPLITS.values() for names in group.values() for c in names]
HARD = SPLITS["hard"]["train"] + SPLITS["hard"]["test"]
EASY = SPLITS["easy"]["train"] + SPLITS["easy"]["test"]
FLAT = ["tablet", "phone", "switch", "window", "scissors", "pliers"]

PAD_LIFT = 0.011  # material this far above the fingertips' level can be pinched
HARD_MIN_WIDTH = 0.09
FINGER_GAP = 0.004  # no fingertip fits into a gap narrower than this (key gaps are 1-3 mm)
EASY_MAX_WIDTH = 0.072
EASY_BAND = (0.015, 0.03)  # (start above the table, height)

#: Realistic bounds per category: (longer horizontal side, shorter horizontal side, height)
#: in m, and mass in kg: the table in preafford.geometry.categories, rounded outward.
Range = tuple[float, float]
EXPECTED: dict[str, tuple[Range, Range, Range, Range]] = {
    "hat": ((0.22, 0.30), (0.15, 0.19), (0.08, 0.11), (0.05, 0.15)),
    "laptop": ((0.28, 0.385), (0.19, 0.265), (0.0145, 0.0245), (1.0, 2.0)),
    "scissors": ((0.10, 0.24), (0.045, 0.095), (0.004, 0.011), (0.045, 0.16)),
    "keyboard": ((0.28, 0.475), (0.11, 0.25), (0.018, 0.035), (0.4, 1.0)),
    "tablet": ((0.19, 0.29), (0.13, 0.21), (0.006, 0.0105), (0.3, 0.7)),
    "phone": ((0.13, 0.175), (0.06, 0.09), (0.007, 0.0105), (0.13, 0.26)),
    "pliers": ((0.14, 0.25), (0.03, 0.08), (0.006, 0.011), (0.1, 0.4)),
    "switch": ((0.065, 0.25), (0.065, 0.125), (0.005, 0.0105), (0.02, 0.15)),
    "window": ((0.25, 0.51), (0.18, 0.40), (0.006, 0.011), (0.25, 2.0)),
    "mug": ((0.07, 0.115), (0.06, 0.072), (0.085, 0.115), (0.2, 0.45)),
    "bottle": ((0.05, 0.072), (0.03, 0.072), (0.15, 0.30), (0.07, 0.5)),
    "can": ((0.052, 0.070), (0.052, 0.070), (0.07, 0.17), (0.12, 0.5)),
    "box": ((0.08, 0.145), (0.04, 0.072), (0.08, 0.20), (0.05, 0.45)),
    "jar": ((0.056, 0.072), (0.048, 0.072), (0.055, 0.175), (0.12, 0.5)),
    "cup": ((0.042, 0.092), (0.042, 0.092), (0.07, 0.20), (0.05, 0.3)),
    "vase": ((0.038, 0.135), (0.038, 0.135), (0.12, 0.28), (0.06, 0.6)),
    "flashlight": ((0.10, 0.25), (0.025, 0.061), (0.025, 0.062), (0.05, 0.5)),
    "block": ((0.035, 0.10), (0.03, 0.07), (0.045, 0.085), (0.05, 0.2)),
}  # fmt: skip


@pytest.fixture(scope="module")
def objects() -> dict[str, list[ObjectSpec]]:
    return {c: [make_object(c, s) for s in SEEDS] for c in ALL}


# ------------------------------------------------------------------------------- geometry --


class _Part:
    """A convex collision part with the table at z = 0, and its hull edges."""

    def __init__(self, vertices: np.ndarray, bottom_z: float):
        self.v = vertices - np.array([0.0, 0.0, bottom_z])
        hull = ConvexHull(self.v)
        tri = hull.simplices
        e = np.sort(np.vstack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [0, 2]]]), axis=1)
        self.edges = np.unique(e, axis=0)
        self.top = float(self.v[:, 2].max())

    def section(self, z: float) -> np.ndarray:
        """(k, 2) points whose convex hull is the part's horizontal section at height z."""
        a, b = self.v[self.edges[:, 0]], self.v[self.edges[:, 1]]
        cross = (a[:, 2] - z) * (b[:, 2] - z) < 0
        a, b = a[cross], b[cross]
        f = (z - a[:, 2]) / (b[:, 2] - a[:, 2])
        return a[:, :2] + f[:, None] * (b[:, :2] - a[:, :2])

    def above(self, t: float) -> np.ndarray:
        """(k, 2) points whose convex hull is the plan view of the part's material above t."""
        return np.vstack([self.v[self.v[:, 2] >= t][:, :2], self.section(t)])


def _parts(spec: ObjectSpec) -> list[_Part]:
    return [_Part(p, spec.bottom_z) for p in spec.parts]


def _polygon(points: np.ndarray):
    """Shapely convex polygon of 2D points, or None when they enclose no area."""
    if len(points) < 3:
        return None
    try:
        hull = ConvexHull(points)
    except Exception:  # noqa: BLE001 - collinear / degenerate points
        return None
    poly = Polygon(points[hull.vertices])
    return poly if poly.area > 1e-10 else None


def _min_width(geom) -> float:
    """Smallest width over all horizontal directions (rotating calipers on the hull)."""
    hull = np.asarray(geom.convex_hull.exterior.coords)[:-1]
    best = math.inf
    for i in range(len(hull)):
        e = hull[(i + 1) % len(hull)] - hull[i]
        n = np.array([-e[1], e[0]]) / max(np.linalg.norm(e), 1e-12)
        d = (hull - hull[i]) @ n
        best = min(best, float(d.max() - d.min()))
    return best


def _pinchable_pieces(spec: ObjectSpec) -> list[tuple[float, float]]:
    """(t, width) of every piece that a gripper standing at height t could pinch and that is
    narrower than HARD_MIN_WIDTH: it must come back empty for a hard object."""
    parts = _parts(spec)
    top = max(p.top for p in parts)
    bad = []
    for t in np.arange(0.0, top - PAD_LIFT, 0.002):
        proj = [(_polygon(p.above(t)), p.top) for p in parts]
        proj = [(g, z) for g, z in proj if g is not None]
        # a finger cannot enter a gap narrower than FINGER_GAP: pieces that close are one
        union = unary_union([g for g, _ in proj]).buffer(FINGER_GAP / 2).buffer(-FINGER_GAP / 2)
        for comp in getattr(union, "geoms", [union]):
            high = max(z for g, z in proj if g.intersects(comp))
            if high > t + PAD_LIFT and _min_width(comp) <= HARD_MIN_WIDTH:
                bad.append((float(t), _min_width(comp)))
    return bad


def _graspable_band(spec: ObjectSpec) -> tuple[float, float]:
    """(tallest band, needed band) in m: the tallest run of heights above EASY_BAND[0] over
    which the object is at most EASY_MAX_WIDTH wide along one closing direction."""
    parts = _parts(spec)
    height = float(spec.extents[2])
    start, band = EASY_BAND
    need = min(band, height - start - 0.003)
    if need < 0.01:  # too low to offer a pad anything to close on
        return 0.0, max(need, 0.01)
    top = height - 0.003
    levels = np.linspace(start, top, max(2, int(math.ceil((top - start) / 0.0025)) + 1))
    step = float(levels[1] - levels[0])
    angles = np.radians(np.arange(0.0, 180.0, 2.0))
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    fits = []
    for z in levels:
        pts = np.vstack([p.section(z) for p in parts])
        assert len(pts) >= 3, f"{spec.name}: no material at {z:.3f} m"
        d = pts @ dirs.T
        fits.append(d.max(axis=0) - d.min(axis=0) <= EASY_MAX_WIDTH)
    fits = np.array(fits)  # (levels, directions)
    best = 0
    for k in range(len(dirs)):
        run = 0
        for ok in fits[:, k]:
            run = run + 1 if ok else 0
            best = max(best, run)
    return (best - 1) * step if best else 0.0, need


def _support_margin(spec: ObjectSpec) -> float:
    """Distance of the centre of mass, seen from above, inside the support polygon (< 0: out)."""
    v = spec.vertices
    foot = _polygon(v[v[:, 2] < spec.bottom_z + 0.0005][:, :2])
    if foot is None:
        return -math.inf
    com = Point(spec.com[:2])
    d = foot.exterior.distance(com)
    return d if foot.contains(com) else -d


#: Heights (fractions of the object's height) at which the signature samples its sections.
SIGNATURE_LEVELS = (0.05, 0.25, 0.5, 0.75, 0.95)


def _signature(spec: ObjectSpec) -> np.ndarray:
    """Scale-free shape signature: log normalised extents (plan sides sorted, height), fill
    (volume / bbox volume) and the section area at five heights over the bbox's plan area."""
    e = spec.extents
    plan = np.sort(e[:2])[::-1]
    fill = spec.trimesh().volume / float(np.prod(e))
    parts = _parts(spec)
    areas = []
    for f in SIGNATURE_LEVELS:
        polys = [_polygon(p.section(f * e[2])) for p in parts]
        polys = [g for g in polys if g is not None]
        areas.append(unary_union(polys).area / (e[0] * e[1]) if polys else 0.0)
    return np.array([*(np.log(np.r_[plan, e[2]] / e.max())), fill, *areas])


def _nearly_identical(a: np.ndarray, b: np.ndarray) -> bool:
    """Proportions within 6 %, fill within 0.03 and every sampled section within 0.04."""
    return bool(
        np.all(np.abs(a[:3] - b[:3]) < 0.06)
        and abs(a[3] - b[3]) < 0.03
        and np.all(np.abs(a[4:] - b[4:]) < 0.04)
    )


# ---------------------------------------------------------------------------------- tests --


def test_registry_matches_splits_exactly():
    assert sorted(CATEGORIES) == sorted(ALL)
    assert len(ALL) == len(set(ALL)) == 18
    for group in SPLITS.values():
        assert not set(group["train"]) & set(group["test"])
    assert not set(HARD) & set(EASY)
    train = SPLITS["hard"]["train"] + SPLITS["easy"]["train"]
    test = SPLITS["hard"]["test"] + SPLITS["easy"]["test"]
    assert not set(train) & set(test)
    for name, cat in CATEGORIES.items():
        assert cat.hard == (name in HARD), name
        assert cat.density > 0 and cat.description


@pytest.mark.parametrize("category", ALL)
def test_watertight_connected_and_in_documented_ranges(objects, category):
    (lo_l, hi_l), (lo_s, hi_s), (lo_h, hi_h), (lo_m, hi_m) = EXPECTED[category]
    for spec in objects[category]:
        mesh = spec.trimesh()
        assert mesh.is_watertight, spec.name
        assert mesh.volume > 0, spec.name
        # one solid: manifold may leave a zero-volume sliver shell where faces coincide
        solids = [b for b in mesh.split(only_watertight=False) if abs(b.volume) > 1e-9]
        assert len(solids) == 1, f"{spec.name}: {len(solids)} separate bodies"
        assert 0.02 <= spec.extents.max() <= 0.6, spec.name
        long_side, short_side = sorted(spec.extents[:2])[::-1]
        assert lo_l <= long_side <= hi_l, f"{spec.name}: long side {long_side:.4f}"
        assert lo_s <= short_side <= hi_s, f"{spec.name}: short side {short_side:.4f}"
        assert lo_h <= spec.extents[2] <= hi_h, f"{spec.name}: height {spec.extents[2]:.4f}"
        assert lo_m <= spec.mass <= hi_m, f"{spec.name}: mass {spec.mass:.3f} kg"
        assert 0.05 <= spec.mass <= 0.6 or category in HARD, spec.name


@pytest.mark.parametrize("category", ALL)
def test_primitives_are_convex_solid_and_few(objects, category):
    for seed in SEEDS:
        rng = np.random.default_rng([seed, sum(map(ord, category))])  # as make_object seeds it
        prims = CATEGORIES[category].generate(rng)
        assert 1 <= len(prims) <= categories.MAX_PARTS, f"{category}_{seed}: {len(prims)} parts"
        for k, prim in enumerate(prims):
            hull = trimesh.convex.convex_hull(prim.vertices)
            assert hull.volume > 1e-9, f"{category}_{seed} part {k} is degenerate"
            # convex: the primitive is its own hull (object_from_parts would silently fill it)
            convex = abs(prim.volume - hull.volume) <= 1e-6 * hull.volume + 1e-12
            assert prim.is_watertight and convex, f"{category}_{seed} part {k} is not convex"
    for spec in objects[category]:
        # the surface is the union of the collision parts, nothing more
        parts_volume = sum(trimesh.convex.convex_hull(p).volume for p in spec.parts)
        assert spec.trimesh().volume <= parts_volume * (1 + 1e-6), spec.name
        assert spec.trimesh().volume >= max(
            trimesh.convex.convex_hull(p).volume for p in spec.parts
        ) * (1 - 1e-6)


@pytest.mark.parametrize("category", ALL)
def test_ten_seeds_give_clearly_different_shapes(objects, category):
    specs = objects[category]
    sigs = [_signature(s) for s in specs]
    counts = [len(s.parts) for s in specs]
    for i, j in itertools.combinations(range(len(specs)), 2):
        same = counts[i] == counts[j] and _nearly_identical(sigs[i], sigs[j])
        assert not same, f"{category}: seeds {i} and {j} are nearly identical"
    # features vary, not just proportions: several different part structures
    assert len(set(counts)) >= 3, f"{category}: part counts {counts}"


@pytest.mark.parametrize("category", HARD)
def test_hard_objects_offer_nothing_to_pinch(objects, category):
    for spec in objects[category]:
        assert _pinchable_pieces(spec) == [], spec.name


@pytest.mark.parametrize("category", FLAT)
def test_flat_hard_objects_are_thinner_than_the_pad_height(objects, category):
    for spec in objects[category]:
        assert spec.extents[2] <= PAD_LIFT, f"{spec.name}: {spec.extents[2]:.4f} m thick"


def test_hat_crown_top_is_broad(objects):
    """Sections of the crown narrower than 0.085 m span less than 8 mm of height."""
    for spec in objects["hat"]:
        parts = _parts(spec)
        narrow = []
        for z in np.arange(PAD_LIFT, float(spec.extents[2]), 0.0005):
            polys = [_polygon(p.section(z)) for p in parts]
            polys = [g for g in polys if g is not None]
            if not polys or _min_width(unary_union(polys)) < 0.085:
                narrow.append(z)
        assert narrow and max(narrow) - min(narrow) < 0.008, spec.name


def test_keyboard_keys_stand_on_a_continuous_base_plate(objects):
    """Everything that rises above pad height stands over the plate (the base, the first part,
    with the palm rest and feet that share its bottom), which is at least 0.11 m deep, and no
    key rises more than KEY_MAX_RISE above the plate's top."""
    for spec in objects["keyboard"]:
        parts = _parts(spec)
        assert _min_width(_polygon(parts[0].v[:, :2])) >= 0.11, spec.name
        floor = float(parts[0].v[:, 2].min()) + 0.002
        plate = [p for p in parts if float(p.v[:, 2].min()) < floor]
        outline = unary_union([_polygon(p.v[:, :2]) for p in plate]).buffer(0.002)
        plate_top = max(p.top for p in plate)
        for p in parts:
            if p.top > PAD_LIFT and p not in plate:
                assert outline.contains(_polygon(p.v[:, :2])), spec.name
                assert p.top <= plate_top + categories.KEY_MAX_RISE + 0.001, spec.name


@pytest.mark.parametrize("category", EASY)
def test_easy_objects_fit_the_gripper_and_stand(objects, category):
    for spec in objects[category]:
        band, need = _graspable_band(spec)
        assert band >= need - 1e-9, f"{spec.name}: pinchable over {band:.3f} m, needs {need:.3f}"
        margin = _support_margin(spec)
        need_margin = 0.001 if category == "flashlight" else 0.01
        assert margin >= need_margin, f"{spec.name}: centre of mass {margin:.4f} m inside its foot"


def test_the_rules_tell_hard_from_easy(objects):
    """The two geometric rules are not vacuous: each rejects the other group's objects."""
    for category in ("mug", "can", "box", "vase"):
        assert _pinchable_pieces(objects[category][0]), category
    for category in ("hat", "laptop", "keyboard", "tablet", "window"):
        band, need = _graspable_band(objects[category][0])
        assert band < need, category


@pytest.mark.parametrize("category", HARD)
def test_hard_objects_rest_on_their_support(objects, category):
    for spec in objects[category]:
        assert _support_margin(spec) >= 0.005, spec.name


def test_same_seed_same_shape_and_seeds_differ():
    for category in ALL:
        a, b = make_object(category, 3), make_object(category, 3)
        assert np.array_equal(a.vertices, b.vertices), category
        assert a.content_hash() == b.content_hash(), category
        assert make_object(category, 4).content_hash() != a.content_hash(), category
