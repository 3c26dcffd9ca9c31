"""The procedural categories: registry and split, watertight shapes, realistic sizes and masses,
variety across seeds, and the gripper-geometry rules that make a category hard or easy.

The gripper is Franka-like: finger pads open to 0.080 m and begin 0.012 m above the
fingertip, so nothing lower than 12 mm above the table can be pinched.

* Hard objects, as they lie: for every height t at which the fingertips could stand, each
  connected piece of the object above t that still rises more than 11 mm over t must be wider
  than 0.09 m in every horizontal direction (a flat object no thicker than 11 mm has no such
  piece at all).
* Easy objects: some horizontal width is at most 0.072 m over a 0.03 m band that starts 0.015 m
  above the table (for objects lower than 0.048 m, from 0.015 m up to 3 mm below their top),
  and they rest stably.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import trimesh
from shapely.geometry import MultiPoint, Point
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
EASY_MAX_WIDTH = 0.072
EASY_BAND = (0.015, 0.03)  # (start above the table, height)

#: Realistic bounds per category: (longer horizontal side, shorter horizontal side, height)
#: in m, and mass in kg. They mirror the table in preafford.geometry.categories.
EXPECTED: dict[str, tuple[tuple[float, float], tuple[float, float], tuple[float, float], tuple[float, float]]] = {
    "hat": ((0.22, 0.30), (0.15, 0.19), (0.08, 0.11), (0.05, 0.15)),
    "laptop": ((0.28, 0.385), (0.19, 0.265), (0.014, 0.025), (1.0, 2.0)),
    "scissors": ((0.11, 0.23), (0.03, 0.10), (0.004, 0.011), (0.05, 0.15)),
    "keyboard": ((0.28, 0.47), (0.11, 0.24), (0.018, 0.035), (0.4, 1.0)),
    "tablet": ((0.19, 0.285), (0.13, 0.21), (0.006, 0.0105), (0.3, 0.7)),
    "phone": ((0.13, 0.17), (0.06, 0.085), (0.007, 0.0105), (0.13, 0.25)),
    "pliers": ((0.14, 0.24), (0.03, 0.08), (0.006, 0.011), (0.1, 0.35)),
    "switch": ((0.07, 0.25), (0.07, 0.125), (0.005, 0.0105), (0.02, 0.2)),
    "window": ((0.25, 0.50), (0.18, 0.40), (0.006, 0.011), (0.25, 2.0)),
    "mug": ((0.075, 0.115), (0.06, 0.072), (0.08, 0.11), (0.2, 0.42)),
    "bottle": ((0.05, 0.072), (0.03, 0.072), (0.15, 0.30), (0.07, 0.5)),
    "can": ((0.052, 0.070), (0.052, 0.070), (0.07, 0.17), (0.15, 0.55)),
    "box": ((0.08, 0.145), (0.04, 0.072), (0.08, 0.20), (0.05, 0.5)),
    "jar": ((0.056, 0.072), (0.05, 0.072), (0.055, 0.155), (0.12, 0.55)),
    "cup": ((0.042, 0.092), (0.042, 0.092), (0.07, 0.155), (0.05, 0.25)),
    "vase": ((0.05, 0.135), (0.05, 0.135), (0.12, 0.28), (0.08, 0.6)),
    "flashlight": ((0.10, 0.25), (0.025, 0.061), (0.025, 0.062), (0.05, 0.5)),
    "block": ((0.035, 0.10), (0.03, 0.07), (0.045, 0.085), (0.05, 0.35)),
}  # fmt: skip


@pytest.fixture(scope="module")
def objects() -> dict[str, list[ObjectSpec]]:
    return {c: [make_object(c, s) for s in SEEDS] for c in ALL}


# ------------------------------------------------------------------------------- geometry --


def _parts_on_table(spec: ObjectSpec) -> list[np.ndarray]:
    """Convex parts with the table at z = 0 (the object frame is centred on the bbox)."""
    return [p - np.array([0.0, 0.0, spec.bottom_z]) for p in spec.parts]


def _slice_points(part: np.ndarray, z: float) -> np.ndarray:
    """(k, 2) points whose convex hull is the convex part's section at height z."""
    lo, hi = part[part[:, 2] < z], part[part[:, 2] >= z]
    if len(lo) == 0 or len(hi) == 0:
        return np.zeros((0, 2))
    a, b = lo[:, None, :], hi[None, :, :]
    f = (z - a[..., 2]) / (b[..., 2] - a[..., 2])
    return (a[..., :2] + f[..., None] * (b[..., :2] - a[..., :2])).reshape(-1, 2)


def _projection_above(part: np.ndarray, t: float):
    """Plan view (shapely polygon) of the part's material above height t, or None."""
    above = part[part[:, 2] >= t]
    if len(above) == 0:
        return None
    pts = np.vstack([above[:, :2], _slice_points(part, t)])
    return MultiPoint([tuple(p) for p in pts]).convex_hull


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
    parts = _parts_on_table(spec)
    top = max(float(p[:, 2].max()) for p in parts)
    bad = []
    for t in np.arange(0.0, top - PAD_LIFT, 0.002):
        proj = [(_projection_above(p, t), float(p[:, 2].max())) for p in parts]
        proj = [(g, z) for g, z in proj if g is not None and g.area > 0]
        union = unary_union([g for g, _ in proj])
        for comp in getattr(union, "geoms", [union]):
            high = max(z for g, z in proj if g.intersects(comp))
            if high > t + PAD_LIFT and _min_width(comp) <= HARD_MIN_WIDTH:
                bad.append((float(t), _min_width(comp)))
    return bad


def _narrowest_band_width(spec: ObjectSpec) -> float:
    """Smallest (over closing directions) of the widest section in the graspable band."""
    parts = _parts_on_table(spec)
    height = float(spec.extents[2])
    start, band = EASY_BAND
    end = min(start + band, height - 0.003)
    assert end - start >= 0.01, f"{spec.name}: only {end - start:.3f} m to pinch above 15 mm"
    angles = np.radians(np.arange(0.0, 180.0, 2.0))
    dirs = np.column_stack([np.cos(angles), np.sin(angles)])
    widths = []
    for z in np.linspace(start, end, 7):
        pts = np.vstack([_slice_points(p, z) for p in parts])
        assert len(pts) >= 3, f"{spec.name}: no material at {z:.3f} m"
        d = pts @ dirs.T
        widths.append(d.max(axis=0) - d.min(axis=0))
    return float(np.max(widths, axis=0).min())


def _support_margin(spec: ObjectSpec) -> float:
    """Distance of the centre of mass, seen from above, inside the support polygon (< 0: out)."""
    v = spec.vertices
    foot = v[v[:, 2] < spec.bottom_z + 0.0005][:, :2]
    poly = MultiPoint([tuple(p) for p in foot]).convex_hull
    com = Point(spec.com[:2])
    d = poly.exterior.distance(com) if poly.geom_type == "Polygon" else 0.0
    return d if poly.contains(com) else -d


#: Heights (fractions of the object's height) at which the signature samples its sections.
SIGNATURE_LEVELS = (0.05, 0.25, 0.5, 0.75, 0.95)


def _signature(spec: ObjectSpec) -> np.ndarray:
    """Scale-free shape signature: log normalised extents (plan sides sorted, height), fill
    (volume / bbox volume) and the section area at five heights over the bbox's plan area."""
    e = spec.extents
    plan = np.sort(e[:2])[::-1]
    fill = spec.trimesh().volume / float(np.prod(e))
    parts = _parts_on_table(spec)
    areas = []
    for f in SIGNATURE_LEVELS:
        z = f * e[2]
        hulls = [_slice_points(p, z) for p in parts]
        polys = [MultiPoint([tuple(q) for q in h]).convex_hull for h in hulls if len(h) >= 3]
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
        assert mesh.body_count == 1, f"{spec.name}: {mesh.body_count} separate bodies"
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
            assert prim.is_watertight and abs(prim.volume - hull.volume) <= 1e-6 * hull.volume + 1e-12
    for spec in objects[category]:
        # the surface is the union of the collision parts, nothing more
        parts_volume = sum(trimesh.convex.convex_hull(p).volume for p in spec.parts)
        assert spec.trimesh().volume <= parts_volume * (1 + 1e-6), spec.name
        assert spec.trimesh().volume >= max(trimesh.convex.convex_hull(p).volume for p in spec.parts) * (1 - 1e-6)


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
        parts = _parts_on_table(spec)
        top = float(spec.extents[2])
        narrow = []
        for z in np.arange(PAD_LIFT, top, 0.0005):
            pts = np.vstack([_slice_points(p, z) for p in parts])
            if len(pts) < 3 or _min_width(MultiPoint([tuple(q) for q in pts])) < 0.085:
                narrow.append(z)
        assert narrow and max(narrow) - min(narrow) < 0.008, spec.name


def test_keyboard_keys_stand_on_a_continuous_base_plate(objects):
    """Everything that rises above pad height stands over the base plate (the first part),
    which is at least 0.11 m deep, and no key rises more than KEY_MAX_RISE above it."""
    for spec in objects["keyboard"]:
        parts = _parts_on_table(spec)
        base = MultiPoint([tuple(q) for q in parts[0][:, :2]]).convex_hull
        assert _min_width(base) >= 0.11, spec.name
        base_top = float(parts[0][:, 2].max())
        for p in parts[1:]:
            if float(p[:, 2].max()) > PAD_LIFT:
                plan = MultiPoint([tuple(q) for q in p[:, :2]]).convex_hull
                assert base.buffer(0.002).contains(plan), spec.name
                assert float(p[:, 2].max()) <= base_top + categories.KEY_MAX_RISE + 1e-4, spec.name


@pytest.mark.parametrize("category", EASY)
def test_easy_objects_fit_the_gripper_and_stand(objects, category):
    for spec in objects[category]:
        width = _narrowest_band_width(spec)
        assert width <= EASY_MAX_WIDTH, f"{spec.name}: narrowest band width {width:.4f}"
        margin = _support_margin(spec)
        need = 0.001 if category == "flashlight" else 0.01
        assert margin >= need, f"{spec.name}: centre of mass {margin:.4f} m inside its support"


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
