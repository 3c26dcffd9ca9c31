"""Mesh-file and ShapeNet loading: formats, units, repair, CoACD cache, errors."""

from __future__ import annotations

import shutil
import warnings

import coacd
import numpy as np
import pytest
import trimesh

from preafford.geometry import meshes
from preafford.geometry.meshes import (
    DEFAULT_DENSITY,
    SHAPENET_SIZES,
    SHAPENET_SYNSETS,
    default_cache_dir,
    iter_shapenet,
    load_object,
    load_shapenet,
)
from preafford.geometry.objects import CATEGORIES, SPLITS

_REAL_RUN_COACD = coacd.run_coacd

# Small CoACD settings: every decomposition in this file takes well under 3 s on 2 cores.
FAST = {
    "max_parts": 6,
    "threshold": 0.1,
    "coacd_options": {
        "resolution": 300,
        "preprocess_resolution": 20,
        "mcts_iterations": 30,
        "mcts_nodes": 8,
        "mcts_max_depth": 2,
    },
}


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    """Never touch ~/.cache: the default cache goes under the test's tmp_path."""
    monkeypatch.setenv("PREAFFORD_CACHE", str(tmp_path / "default_cache"))


def _density(category: str) -> float:
    try:
        from preafford.geometry import categories as _  # noqa: F401
    except ImportError:
        pass
    cat = CATEGORIES.get(category)
    return cat.density if cat is not None else DEFAULT_DENSITY


def _torus(minor: float = 0.015) -> trimesh.Trimesh:
    return trimesh.creation.torus(0.05, minor, major_sections=12, minor_sections=6)


def _write(mesh: trimesh.Trimesh, path) -> str:
    mesh.export(str(path))
    return str(path)


def _part_volume(spec) -> float:
    return float(sum(trimesh.convex.convex_hull(p).volume for p in spec.parts))


def _write_obj(path, vertices, faces) -> str:
    lines = [f"v {float(x)!r} {float(y)!r} {float(z)!r}" for x, y, z in vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in faces]
    path.write_text("\n".join(lines) + "\n")
    return str(path)


# ------------------------------------------------------------------------- formats


@pytest.mark.parametrize("ext", ["obj", "stl", "ply", "glb"])
def test_formats_load_centred_with_mass(tmp_path, ext):
    box = trimesh.creation.box([0.1, 0.06, 0.04])
    box.apply_translation([0.3, -0.2, 0.05])
    path = _write(box, tmp_path / f"box.{ext}")
    spec = load_object(path, "box", cache_dir=tmp_path / "c", **FAST)
    assert spec.category == "box" and spec.name == "box"
    assert spec.hard is False  # "box" is in SPLITS["easy"]
    assert spec.source == f"file:{path}"
    np.testing.assert_allclose(spec.extents, [0.1, 0.06, 0.04], atol=1e-9)
    lo, hi = spec.vertices.min(0), spec.vertices.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
    assert spec.trimesh().is_watertight  # STL's unshared vertices got merged
    assert len(spec.parts) == 1  # a box is convex
    assert spec.density == pytest.approx(_density("box"))
    assert spec.mass == pytest.approx(spec.density * 0.1 * 0.06 * 0.04, rel=1e-6)
    np.testing.assert_allclose(spec.com, 0.0, atol=1e-9)


def test_unregistered_category_uses_default_density_and_given_hard(tmp_path):
    path = _write(trimesh.creation.box([0.05, 0.05, 0.05]), tmp_path / "w.obj")
    spec = load_object(path, "widget", hard=True, decomposition="hull")
    assert spec.density == DEFAULT_DENSITY == 500.0
    assert spec.hard is True
    assert spec.mass == pytest.approx(500.0 * 0.05**3)
    spec = load_object(path, "widget", hard=False, density=1000.0, friction=0.9)
    assert (spec.hard, spec.density, spec.friction) == (False, 1000.0, 0.9)
    assert spec.mass == pytest.approx(1000.0 * 0.05**3)


def test_hard_defaults_from_splits(tmp_path):
    path = _write(trimesh.creation.box([0.05, 0.04, 0.03]), tmp_path / "b.obj")
    assert load_object(path, "laptop", decomposition="hull").hard is True
    assert load_object(path, "pliers", decomposition="hull").hard is True  # test split
    assert load_object(path, "mug", decomposition="hull").hard is False


def test_glb_scene_is_flattened_with_node_transforms(tmp_path):
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box([0.1, 0.05, 0.05]), node_name="a")
    moved = trimesh.transformations.translation_matrix([0.2, 0.0, 0.0])
    scene.add_geometry(trimesh.creation.box([0.1, 0.05, 0.05]), node_name="b", transform=moved)
    path = tmp_path / "scene.glb"
    path.write_bytes(scene.export(file_type="glb"))
    spec = load_object(path, "box", decomposition="hull")
    np.testing.assert_allclose(spec.extents, [0.3, 0.05, 0.05], atol=1e-6)
    assert len(spec.faces) == 24  # both boxes are there


def test_up_axis_and_rest(tmp_path):
    # Tall along y: a y-up file of a 15 cm high object.
    path = _write(trimesh.creation.box([0.02, 0.15, 0.05]), tmp_path / "yup.obj")
    as_is = load_object(path, "box", decomposition="hull")
    np.testing.assert_allclose(as_is.extents, [0.02, 0.15, 0.05], atol=1e-9)
    turned = load_object(path, "box", up_axis="y", decomposition="hull")
    np.testing.assert_allclose(turned.extents, [0.02, 0.05, 0.15], atol=1e-9)
    # Largest face (0.15 x 0.05, normal along x) goes down: the 2 cm side becomes z.
    rested = load_object(path, "box", rest="largest_face", decomposition="hull")
    assert rested.extents[2] == pytest.approx(0.02, abs=1e-9)
    assert sorted(rested.extents) == pytest.approx([0.02, 0.05, 0.15], abs=1e-9)
    with pytest.raises(ValueError, match="up_axis"):
        load_object(path, "box", up_axis="x")


def test_up_axis_y_sends_plus_y_to_plus_z_and_rest_puts_the_base_down(tmp_path):
    # Square pyramid, apex towards +y: base 10 x 10 cm in the xz plane, 10 cm high.
    base = [[x, 0.0, z] for x in (-0.05, 0.05) for z in (-0.05, 0.05)]
    pyramid = trimesh.convex.convex_hull(np.array([*base, [0.0, 0.1, 0.0]]))
    path = _write(pyramid, tmp_path / "pyramid.obj")

    def n_top(spec) -> int:  # vertices at the top: 1 = apex up, 4 = base up
        z = spec.vertices[:, 2]
        return int(np.sum(z > z.max() - 1e-9))

    assert n_top(load_object(path, "box", up_axis="y", decomposition="hull")) == 1
    assert n_top(load_object(path, "box", rest="largest_face", decomposition="hull")) == 1
    flipped = pyramid.copy()
    flipped.apply_transform(trimesh.transformations.rotation_matrix(np.pi, [1, 0, 0]))
    path = _write(flipped, tmp_path / "flipped.obj")  # apex towards -y
    assert n_top(load_object(path, "box", up_axis="y", decomposition="hull")) == 4
    assert n_top(load_object(path, "box", rest="largest_face", decomposition="hull")) == 1


# -------------------------------------------------------------------- decomposition


def test_torus_coacd_gives_several_parts_lighter_than_hull(tmp_path):
    torus = _torus()
    path = _write(torus, tmp_path / "torus.obj")
    spec = load_object(path, "mug", cache_dir=tmp_path / "c", **FAST)
    hull = load_object(path, "mug", decomposition="hull")
    assert len(spec.parts) > 1
    assert len(hull.parts) == 1
    assert _part_volume(spec) < 0.8 * _part_volume(hull)  # the hole is not filled
    # Watertight surface: mass is density * surface volume, below the hull's.
    assert spec.trimesh().is_watertight
    assert spec.mass == pytest.approx(spec.density * torus.volume, rel=1e-6)
    assert spec.mass < 0.8 * spec.density * torus.convex_hull.volume


def test_open_torus_mass_comes_from_parts_and_hull_inflates_it(tmp_path):
    # A torus with a non-manifold fin (an edge shared by three faces) cannot be closed:
    # its mass comes from the convex parts.
    torus = _torus(minor=0.012)
    e = torus.edges_unique[0]
    fin = torus.vertices[e].mean(axis=0) + [0.0, 0.0, 0.03]
    v = np.vstack([torus.vertices, fin])
    f = np.vstack([torus.faces, [[e[0], e[1], len(torus.vertices)]]])
    path = _write_obj(tmp_path / "fin.obj", v, f)
    spec = load_object(path, "mug", cache_dir=tmp_path / "c", **FAST)
    hull = load_object(path, "mug", decomposition="hull")
    assert not spec.trimesh().is_watertight
    assert len(spec.parts) > 1
    assert spec.mass == pytest.approx(spec.density * _part_volume(spec), rel=1e-6)
    assert 0 < spec.mass < 0.95 * hull.mass
    assert hull.mass == pytest.approx(hull.density * trimesh.Trimesh(v, f).convex_hull.volume)


def test_open_box_with_duplicate_and_inner_faces_loads(tmp_path):
    box = trimesh.creation.box([0.1, 0.06, 0.04])
    faces = np.vstack([box.faces[2:], box.faces[2:6]])  # one side deleted, four duplicated
    inner = np.array([[0.0, 0.0, 0.0], [0.02, 0.0, 0.0], [0.0, 0.02, 0.01]])
    v = np.vstack([box.vertices, inner])
    faces = np.vstack([faces, [[8, 9, 10]]])
    raw = trimesh.Trimesh(v, faces, process=False)
    assert not raw.is_watertight
    path = _write_obj(tmp_path / "open.obj", v, faces)
    spec = load_object(path, "box", cache_dir=tmp_path / "c", **FAST)
    expected = spec.density * 0.1 * 0.06 * 0.04
    assert spec.mass > 0
    assert 0.9 * expected < spec.mass < 1.3 * expected
    np.testing.assert_allclose(spec.extents, [0.1, 0.06, 0.04], atol=1e-9)


# ------------------------------------------------------------------------------ units


def test_millimetre_file_is_scaled(tmp_path):
    path = _write(trimesh.creation.box([120.0, 60.0, 40.0]), tmp_path / "mm.stl")
    spec = load_object(path, "box", decomposition="hull")
    np.testing.assert_allclose(spec.extents, [0.12, 0.06, 0.04], atol=1e-9)
    explicit = load_object(path, "box", scale=0.001, decomposition="hull")
    np.testing.assert_allclose(explicit.vertices, spec.vertices, atol=1e-12)


def test_metre_file_is_kept_and_scale_multiplies(tmp_path):
    path = _write(trimesh.creation.box([0.4, 0.2, 0.1]), tmp_path / "m.obj")
    np.testing.assert_allclose(
        load_object(path, "box", decomposition="hull").extents, [0.4, 0.2, 0.1], atol=1e-9
    )
    np.testing.assert_allclose(
        load_object(path, "box", scale=0.5, decomposition="hull").extents,
        [0.2, 0.1, 0.05],
        atol=1e-9,
    )


def test_target_size_sets_the_largest_extent(tmp_path):
    path = _write(trimesh.creation.box([3.0, 1.5, 0.5]), tmp_path / "big.obj")
    spec = load_object(path, "box", target_size=0.3, decomposition="hull")
    np.testing.assert_allclose(spec.extents, [0.3, 0.15, 0.05], atol=1e-9)
    with pytest.raises(ValueError, match="not both"):
        load_object(path, "box", target_size=0.3, scale=0.1)


# ------------------------------------------------------------------------------ cache


def _count_coacd(monkeypatch) -> list[int]:
    """Count calls of the real CoACD (even if a test has patched it meanwhile)."""
    real = _REAL_RUN_COACD
    calls = [0]

    def counting(*args, **kwargs):
        calls[0] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(coacd, "run_coacd", counting)
    return calls


def test_cache_serves_same_content_and_survives_corruption(tmp_path, monkeypatch):
    calls = _count_coacd(monkeypatch)
    cache = tmp_path / "cache"
    torus = _torus()
    first = load_object(_write(torus, tmp_path / "t.obj"), "mug", cache_dir=cache, **FAST)
    assert calls[0] == 1
    files = list(cache.iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz"  # no temporary file left

    # Same content under another name: served from the cache (the key is the content).
    (tmp_path / "copy").mkdir()
    shutil.copy(tmp_path / "t.obj", tmp_path / "copy" / "other.obj")
    second = load_object(tmp_path / "copy" / "other.obj", "mug", cache_dir=cache, **FAST)
    assert calls[0] == 1
    assert len(second.parts) == len(first.parts)
    for a, b in zip(first.parts, second.parts, strict=True):
        np.testing.assert_allclose(a, b)

    def boom(*args, **kwargs):
        raise AssertionError("CoACD must not run on a cache hit")

    monkeypatch.setattr(coacd, "run_coacd", boom)
    load_object(tmp_path / "t.obj", "mug", cache_dir=cache, **FAST)
    with pytest.raises(ValueError, match="CoACD failed"):  # other parameters: other key
        load_object(tmp_path / "t.obj", "mug", cache_dir=cache, **{**FAST, "max_parts": 5})

    # Corrupt (garbage, truncated, inconsistent) files are ignored and recomputed.
    calls = _count_coacd(monkeypatch)
    good = files[0].read_bytes()
    bad_contents = [b"not an npz file", good[: len(good) // 2]]
    for content in bad_contents:
        files[0].write_bytes(content)
        spec = load_object(tmp_path / "t.obj", "mug", cache_dir=cache, **FAST)
        assert len(spec.parts) == len(first.parts)
    with files[0].open("wb") as fh:  # counts do not add up to the vertices
        np.savez(fh, vertices=np.zeros((7, 3)), counts=np.array([4, 4]))
    load_object(tmp_path / "t.obj", "mug", cache_dir=cache, **FAST)
    assert calls[0] == len(bad_contents) + 1
    load_object(tmp_path / "t.obj", "mug", cache_dir=cache, **FAST)  # rewritten, valid
    assert calls[0] == len(bad_contents) + 1


def test_cache_dir_from_environment_and_use_cache_false(tmp_path, monkeypatch):
    calls = _count_coacd(monkeypatch)
    monkeypatch.setenv("PREAFFORD_CACHE", str(tmp_path / "env"))
    assert default_cache_dir() == tmp_path / "env" / "coacd"
    path = _write(_torus(), tmp_path / "t.obj")
    load_object(path, "mug", **FAST)
    assert len(list((tmp_path / "env" / "coacd").glob("*.npz"))) == 1
    load_object(path, "mug", cache_dir=tmp_path / "off", use_cache=False, **FAST)
    load_object(path, "mug", cache_dir=tmp_path / "off", use_cache=False, **FAST)
    assert calls[0] == 3
    assert not (tmp_path / "off").exists()
    monkeypatch.delenv("PREAFFORD_CACHE")
    assert default_cache_dir().parts[-3:] == (".cache", "preafford", "coacd")


def test_zero_parts_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setattr(coacd, "run_coacd", lambda *a, **k: [])
    path = _write(_torus(), tmp_path / "t.obj")
    with pytest.raises(ValueError, match="no parts") as err:
        load_object(path, "mug", cache_dir=tmp_path / "c", **FAST)
    assert path in str(err.value)


# ----------------------------------------------------------------------------- errors


def _collinear(p):
    v = [[0.01 * i, 0.02 * i, 0.0] for i in range(6)]
    return _write_obj(p, v, [[0, 1, 2], [1, 2, 3], [2, 3, 4], [3, 4, 5]])


def _coplanar(p):
    v = [[0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0], [0, 0.1, 0], [0.05, 0.05, 0]]
    return _write_obj(p, v, [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])


def _raw(p, content: bytes) -> str:
    p.write_bytes(content)
    return str(p)


def _all_nan(p):
    p.write_text("v nan 0 0\nv 0 nan 0\nv 0 0 nan\nv nan nan nan\nf 1 2 3\nf 1 2 4\n")
    return str(p)


def _partly_nan(p):
    # A tetrahedron with one NaN vertex: the one face left is a flat triangle.
    p.write_text("v 0 0 0\nv nan 0 0\nv 0 0.1 0\nv 0 0 0.1\nf 1 2 3\nf 1 2 4\nf 1 3 4\nf 2 3 4\n")
    return str(p)


ERROR_CASES = {
    "empty": ("e.obj", lambda p: _raw(p, b""), "empty"),
    "garbage_obj": ("g.obj", lambda p: _raw(p, bytes(range(256)) * 8), "empty"),
    "garbage_ply": ("g.ply", lambda p: _raw(p, bytes(range(256)) * 8), "read"),
    "garbage_glb": ("g.glb", lambda p: _raw(p, b"\x00\xff" * 500), "read"),
    "unsupported": ("m.txt", lambda p: _raw(p, b"hello"), "unsupported"),
    "collinear": ("line.obj", _collinear, "collinear"),
    "coplanar": ("flat.obj", _coplanar, "coplanar"),
    "nan": ("nan.obj", _all_nan, "non-finite"),
    "partly_nan": ("pnan.obj", _partly_nan, "3 of 4 faces touch a non-finite"),
    "5mm": ("tiny.obj", lambda p: _write(trimesh.creation.box([0.005] * 3), p), "too small"),
    "3m": ("huge.obj", lambda p: _write(trimesh.creation.box([3.0, 1, 1]), p), "too large"),
    "2m_in_mm": (
        "huge_mm.stl",
        lambda p: _write(trimesh.creation.box([2000.0, 10, 10]), p),
        "millimetres",
    ),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_bad_files_raise_naming_the_file(tmp_path, case):
    filename, make, fragment = ERROR_CASES[case]
    path = make(tmp_path / filename)
    with pytest.raises(ValueError) as err:
        load_object(path, "box", cache_dir=tmp_path / "c", **FAST)
    message = str(err.value)
    assert path in message
    assert fragment in message
    if case in ("5mm", "3m", "2m_in_mm"):
        assert "scale=" in message


def test_missing_file_and_unknown_category(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(FileNotFoundError, match="nope.obj"):
        load_object(missing, "box")
    path = _write(trimesh.creation.box([0.05] * 3), tmp_path / "b.obj")
    with pytest.raises(ValueError, match="hard=") as err:
        load_object(path, "teapot")
    assert path in str(err.value)


def test_partially_nan_mesh_drops_the_bad_faces(tmp_path):
    box = trimesh.creation.box([0.1, 0.06, 0.04])
    v = np.vstack([box.vertices, [[np.nan, 0.0, 0.0]]])
    f = np.vstack([box.faces, [[0, 1, 8]]])
    spec = load_object(_write_obj(tmp_path / "n.obj", v, f), "box", decomposition="hull")
    assert len(spec.faces) == 12
    assert spec.mass == pytest.approx(spec.density * 0.1 * 0.06 * 0.04)


# --------------------------------------------------------------------------- ShapeNet


def _shapenet_model(root, synset, model_id, extents=(0.6, 0.1, 0.4), content=None):
    """A ShapeNet-v2-like model: y-up (thin along y here), unit bounding-box diagonal."""
    folder = root / synset / model_id / "models"
    folder.mkdir(parents=True)
    path = folder / "model_normalized.obj"
    if content is not None:
        path.write_bytes(content)
        return path
    box = trimesh.creation.box(extents)
    box.apply_scale(1.0 / np.linalg.norm(extents))
    box.export(str(path))
    return path


@pytest.fixture
def shapenet_root(tmp_path):
    root = tmp_path / "ShapeNetCore.v2"
    _shapenet_model(root, "03642806", "lap_a")
    _shapenet_model(root, "03642806", "lap_b", extents=(0.5, 0.2, 0.3))
    _shapenet_model(root, "04401088", "phone_a", extents=(0.07, 0.3, 0.01))
    _shapenet_model(root, "12345678", "odd_a")  # not a mapped synset
    (root / "03642806" / "no_model" / "models").mkdir(parents=True)  # no mesh inside
    return root


def test_shapenet_tables_are_consistent():
    paper = {c for split in SPLITS.values() for names in split.values() for c in names}
    assert set(SHAPENET_SYNSETS) <= paper
    assert paper <= set(SHAPENET_SIZES)
    ids = [s for ss in SHAPENET_SYNSETS.values() for s in ss]
    assert len(ids) == len(set(ids))
    assert all(len(s) == 8 and s.isdigit() for s in ids)
    assert SHAPENET_SYNSETS["laptop"] == ("03642806",)
    assert SHAPENET_SYNSETS["mug"] == ("03797390",)
    assert all(0.01 <= size <= 1.0 for size in SHAPENET_SIZES.values())


def test_iter_shapenet_maps_categories(shapenet_root):
    found = list(iter_shapenet(shapenet_root))
    assert [(m.category, m.synset, m.model_id) for m in found] == [
        ("laptop", "03642806", "lap_a"),
        ("laptop", "03642806", "lap_b"),
        ("phone", "04401088", "phone_a"),
    ]
    assert found[0].path.name == "model_normalized.obj"
    assert [m.model_id for m in iter_shapenet(shapenet_root, "phone")] == ["phone_a"]
    assert [m.model_id for m in iter_shapenet(shapenet_root, synset="03642806")] == [
        "lap_a",
        "lap_b",
    ]


def test_load_shapenet_rescales_and_turns_z_up(shapenet_root):
    specs = load_shapenet(shapenet_root, decomposition="hull")
    by_name = {s.name: s for s in specs}
    assert set(by_name) == {
        "shapenet_laptop_lap_a",
        "shapenet_laptop_lap_b",
        "shapenet_phone_phone_a",
    }
    lap = by_name["shapenet_laptop_lap_a"]
    assert lap.category == "laptop" and lap.hard is True
    assert lap.source == "shapenet:03642806/lap_a"
    # Largest extent = the laptop size; the file's y (thin) axis is now z.
    assert max(lap.extents) == pytest.approx(SHAPENET_SIZES["laptop"])
    np.testing.assert_allclose(lap.extents, np.array([0.6, 0.4, 0.1]) * 0.33 / 0.6, atol=1e-9)
    phone = by_name["shapenet_phone_phone_a"]
    np.testing.assert_allclose(phone.extents, np.array([0.07, 0.01, 0.3]) * 0.15 / 0.3, atol=1e-9)
    assert phone.mass > 0


def test_load_shapenet_filters_limit_and_jitter(shapenet_root):
    assert len(load_shapenet(shapenet_root, "laptop", limit=1, decomposition="hull")) == 1
    assert len(load_shapenet(shapenet_root, limit=1, decomposition="hull")) == 2  # per category
    only = load_shapenet(shapenet_root, model_id="lap_b", decomposition="hull")
    assert [s.name for s in only] == ["shapenet_laptop_lap_b"]

    jit = load_shapenet(shapenet_root, "laptop", size_jitter=0.1, seed=3, decomposition="hull")
    sizes = [max(s.extents) for s in jit]
    assert all(0.33 * 0.9 <= x <= 0.33 * 1.1 for x in sizes)
    assert abs(sizes[0] - sizes[1]) > 1e-6
    again = load_shapenet(
        shapenet_root, model_id="lap_b", size_jitter=0.1, seed=3, decomposition="hull"
    )
    assert max(again[0].extents) == pytest.approx(sizes[1], abs=1e-12)
    other_seed = load_shapenet(
        shapenet_root, model_id="lap_b", size_jitter=0.1, seed=4, decomposition="hull"
    )
    assert max(other_seed[0].extents) != pytest.approx(sizes[1], abs=1e-9)


def test_load_shapenet_custom_synsets_and_errors(shapenet_root, tmp_path):
    tablets = load_shapenet(
        shapenet_root, "tablet", synsets={"tablet": "12345678"}, decomposition="hull"
    )
    assert [s.category for s in tablets] == ["tablet"]
    assert tablets[0].hard is True
    assert max(tablets[0].extents) == pytest.approx(SHAPENET_SIZES["tablet"])

    with pytest.raises(ValueError, match="synsets="):
        load_shapenet(shapenet_root, "tablet")
    with pytest.raises(ValueError, match="not mapped"):
        load_shapenet(shapenet_root, synset="12345678")
    with pytest.raises(ValueError, match="sizes="):
        load_shapenet(shapenet_root, "gizmo", synsets={"gizmo": "12345678"}, hard=True)
    with pytest.raises(ValueError, match="no ShapeNet models"):
        load_shapenet(shapenet_root, "mug")
    with pytest.raises(FileNotFoundError):
        load_shapenet(tmp_path / "absent")


def test_load_shapenet_broken_model_raises_or_is_skipped(shapenet_root):
    bad = _shapenet_model(shapenet_root, "03642806", "lap_0_broken", content=b"garbage\n")
    with pytest.raises(ValueError) as err:
        load_shapenet(shapenet_root, "laptop", decomposition="hull")
    assert str(bad) in str(err.value)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        specs = load_shapenet(shapenet_root, "laptop", on_error="skip", decomposition="hull")
    assert [s.name for s in specs] == ["shapenet_laptop_lap_a", "shapenet_laptop_lap_b"]
    assert any(str(bad) in str(w.message) for w in caught)


def test_module_is_lazily_exposed():
    import preafford.geometry as geometry

    assert geometry.load_object is meshes.load_object
    assert geometry.load_shapenet is meshes.load_shapenet
