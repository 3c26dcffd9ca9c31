"""Objects from mesh files and from a ShapeNet-v2 tree: :func:`load_object`, :func:`load_shapenet`.

A file becomes an :class:`~preafford.geometry.objects.ObjectSpec` in six steps, each
with a fixed, documented rule:

1. **Read.** Any format trimesh reads (OBJ, STL, PLY, OFF, GLB/GLTF, ...). A scene is
   flattened: every triangle mesh in it is baked with its node transform and the results
   are concatenated; points and paths are dropped. Materials and textures are ignored.
2. **Orient.** The file's axes are kept (z up) unless ``up_axis="y"``, which rotates
   +90 deg about x so that the file's +y becomes +z (ShapeNet, and glTF by its spec, are
   y-up). ``rest="largest_face"`` then turns the shape so that the largest face of its
   convex hull faces down (a cheap stable-pose heuristic); the default ``rest="file"``
   keeps the file's pose.
3. **Repair.** Faces touching non-finite vertices are dropped, vertices are merged,
   degenerate and duplicate faces are removed, unreferenced vertices are dropped. If the
   mesh is not watertight, its holes are filled on a copy (:func:`trimesh.repair.fill_holes`),
   kept only if that makes it watertight. Winding and normals are then made consistent
   and outward (:func:`trimesh.repair.fix_normals`). A mesh that stays open (inner faces,
   large holes) still loads: its surface is used as it is for rendering and the convex
   decomposition, which does not need a closed surface, supplies the mass.
4. **Units.** (a) ``scale=s`` multiplies the mesh by ``s`` (no guessing); (b) else
   ``target_size=L`` rescales it so that its largest extent is ``L`` metres (used for
   ShapeNet, whose models are normalised); (c) else the file is taken to be in metres,
   except that a largest extent above :data:`MM_EXTENT_THRESHOLD` (5 units) means
   millimetres (x 0.001; STL/CAD exports are usually mm). After this the largest extent
   must lie in [MIN_OBJECT_EXTENT, MAX_OBJECT_EXTENT] = [0.01, 1.0] m, or the load fails
   and the message suggests ``scale=``. So a file whose largest extent is 1-5 units is
   rejected (metres would be too big; cm or mm are ambiguous: pass ``scale=0.01`` or
   ``scale=0.001``).
5. **Centre.** The object frame's origin is the centre of the axis-aligned bounding box
   (the convention of :func:`~preafford.geometry.objects.object_from_parts`).
6. **Decompose.** ``decomposition="coacd"`` (default) runs CoACD on the repaired,
   scaled, centred surface; ``decomposition="hull"`` uses the single convex hull, which
   is fast but fills every concavity (a mug's cavity, a torus' hole): collisions are
   those of the hull and, for a surface that is not watertight (whose mass comes from
   the parts, see below), so is the mass, inflated for concave shapes. CoACD results are
   cached (see below).

Mass rule (that of ObjectSpec): mass = density * volume of the surface when the repaired
surface is watertight with positive volume, else density * summed volume of the convex
parts. An open ShapeNet-like mesh therefore gets the volume of its decomposition, which
is positive by construction (parts with zero volume are dropped; no part left is an
error). Density defaults to the registered category's
:attr:`~preafford.geometry.objects.Category.density` when the category is registered in
:data:`~preafford.geometry.objects.CATEGORIES`, else :data:`DEFAULT_DENSITY`
(500 kg/m^3). ``hard`` defaults to the category's membership of
:data:`~preafford.geometry.objects.SPLITS` and must be given for other categories.

Cache: CoACD parts are stored under ``cache_dir`` (argument), else
``$PREAFFORD_CACHE/coacd`` when the environment variable PREAFFORD_CACHE (the root of
preafford's cache) is set, else ``~/.cache/preafford/coacd``. A file is
``<sha256>.npz`` where the SHA-256 covers the repaired, scaled, centred vertices and
faces and every decomposition parameter; it holds ``vertices`` (all parts' hull vertices
stacked) and ``counts`` (vertices per part). It is written under a temporary name and
renamed (:func:`os.replace`), so a crash never leaves a half-written file; an unreadable
or inconsistent file is ignored and recomputed. CoACD runs in-process (ctypes); SAPIEN's
own decomposition cache, which writes next to the mesh, is not used.

Errors name the file: :class:`FileNotFoundError` for a missing file, :class:`ValueError`
for an unreadable or unsupported file, a mesh without faces, a mesh that stays unusable
after repair (all vertices coincident, collinear or coplanar, no non-degenerate face), an
absurd size, or a decomposition that leaves no convex part.

ShapeNet: see :func:`load_shapenet`, :data:`SHAPENET_SYNSETS` and :data:`SHAPENET_SIZES`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import tempfile
import time
import warnings
from collections.abc import Iterable, Iterator, Mapping
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import trimesh

from preafford.geometry.objects import (
    DEFAULT_FRICTION,
    MAX_OBJECT_EXTENT,
    MIN_OBJECT_EXTENT,
    SPLITS,
    ObjectSpec,
)

log = logging.getLogger(__name__)

#: Density (kg/m^3) of a category that is not registered in objects.CATEGORIES.
DEFAULT_DENSITY = 500.0
#: Without ``scale``/``target_size``, a largest extent above this (file units) means mm.
MM_EXTENT_THRESHOLD = 5.0
#: Default CoACD concavity threshold (CoACD's own default).
DEFAULT_THRESHOLD = 0.05
#: Default cap on the number of convex parts (keeps PhysX contact generation cheap).
DEFAULT_MAX_PARTS = 16
#: Bumped whenever the cache content or key changes meaning.
_CACHE_VERSION = "preafford-coacd-v1"
#: Relative singular-value tolerance below which a mesh counts as flat / collinear.
_FLAT_TOL = 1e-7

_COLOR = (0.35, 0.55, 0.85)


# --------------------------------------------------------------------------- load_object


def load_object(
    path: str | os.PathLike,
    category: str,
    *,
    scale: float | None = None,
    target_size: float | None = None,
    density: float | None = None,
    friction: float | None = None,
    hard: bool | None = None,
    name: str | None = None,
    up_axis: str = "z",
    rest: str = "file",
    decomposition: str = "coacd",
    threshold: float = DEFAULT_THRESHOLD,
    max_parts: int | None = DEFAULT_MAX_PARTS,
    coacd_options: Mapping[str, Any] | None = None,
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
    source: str | None = None,
    color: tuple[float, float, float] | None = None,
) -> ObjectSpec:
    """Load a mesh file as an ObjectSpec of ``category`` (rules in the module docstring).

    Args:
        path: mesh file (any format trimesh reads).
        category: category label; decides the defaults of ``hard``, ``density`` and
            ``friction``.
        scale: multiply the file's coordinates by this (e.g. 0.001 for mm). Excludes
            ``target_size``.
        target_size: rescale so that the largest extent is this many metres.
        density: kg/m^3; default: the registered category's, else DEFAULT_DENSITY.
        friction: default: the registered category's, else objects.DEFAULT_FRICTION.
        hard: hard to grasp; default from objects.SPLITS, required for other categories.
        name: default: the file's stem.
        up_axis: ``"z"`` (keep) or ``"y"`` (the file is y-up: rotate y to z).
        rest: ``"file"`` (keep the pose) or ``"largest_face"`` (largest hull face down).
        decomposition: ``"coacd"`` or ``"hull"`` (one convex hull; fills the concavities
            of the collision shape and, when the surface is not watertight, inflates the
            mass of concave objects).
        threshold: CoACD concavity threshold (smaller: more, finer parts).
        max_parts: CoACD ``max_convex_hull``; None for no cap.
        coacd_options: further keyword arguments for :func:`coacd.run_coacd`
            (``resolution``, ``preprocess_mode``, ``mcts_iterations``, ``seed``, ...).
        cache_dir: CoACD cache folder (see the module docstring for the default).
        use_cache: read and write the CoACD cache.
        source: provenance string; default ``"file:<path>"``.
        color: render colour; default: the registered category's.
    """
    path = Path(path).expanduser()
    label = str(path)
    if scale is not None and target_size is not None:
        raise ValueError(f"{label}: pass either scale= or target_size=, not both")
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise ValueError(f"{label}: scale must be a positive number, got {scale!r}")
    if target_size is not None and not (np.isfinite(target_size) and target_size > 0):
        raise ValueError(f"{label}: target_size must be a positive number, got {target_size!r}")
    if up_axis not in ("z", "y"):
        raise ValueError(f"{label}: up_axis must be 'z' or 'y', got {up_axis!r}")
    if rest not in ("file", "largest_face"):
        raise ValueError(f"{label}: rest must be 'file' or 'largest_face', got {rest!r}")
    if decomposition not in ("coacd", "hull"):
        raise ValueError(f"{label}: decomposition must be 'coacd' or 'hull', got {decomposition!r}")
    if not path.exists():
        raise FileNotFoundError(f"mesh file not found: {label}")
    hard = _default_hard(category, hard, label)
    cat = _registered_category(category)
    if density is None:
        density = cat.density if cat is not None else DEFAULT_DENSITY
    if friction is None:
        friction = cat.friction if cat is not None else DEFAULT_FRICTION
    if color is None:
        color = cat.color if cat is not None else _COLOR

    mesh = _read_mesh(path)
    if up_axis == "y":
        mesh.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    mesh = _repair(mesh, label)
    if rest == "largest_face":
        mesh.apply_transform(_largest_face_down(mesh))
    mesh = _apply_units(mesh, label, scale=scale, target_size=target_size)
    lo, hi = mesh.bounds
    mesh.apply_translation(-(lo + hi) / 2)

    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float64)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    if decomposition == "hull":
        parts = _valid_parts([vertices])
    else:
        parts = decompose(
            vertices,
            faces,
            threshold=threshold,
            max_parts=max_parts,
            coacd_options=coacd_options,
            cache_dir=cache_dir,
            use_cache=use_cache,
            label=label,
        )
    if not parts:
        raise ValueError(f"{label}: the convex decomposition ({decomposition}) produced no parts")

    spec = ObjectSpec(
        category=category,
        name=name if name is not None else path.stem,
        vertices=vertices,
        faces=faces,
        parts=tuple(parts),
        density=float(density),
        friction=float(friction),
        hard=bool(hard),
        seed=None,
        source=source if source is not None else f"file:{path}",
        color=tuple(color),
    )
    if not (np.isfinite(spec.mass) and spec.mass > 0):
        raise ValueError(f"{label}: computed mass {spec.mass!r} kg is not positive")
    return spec


def _default_hard(category: str, hard: bool | None, label: str) -> bool:
    if hard is not None:
        return bool(hard)
    if any(category in names for names in SPLITS["hard"].values()):
        return True
    if any(category in names for names in SPLITS["easy"].values()):
        return False
    raise ValueError(
        f"{label}: category {category!r} is in neither SPLITS['hard'] nor SPLITS['easy']; "
        "pass hard=True or hard=False"
    )


def _registered_category(category: str):
    """The registered Category, or None; imports the procedural registry lazily."""
    try:
        from preafford.geometry import categories as _  # noqa: F401 - registers categories
    except ImportError:
        pass
    from preafford.geometry.objects import CATEGORIES

    return CATEGORIES.get(category)


def _read_mesh(path: Path) -> trimesh.Trimesh:
    label = str(path)
    if not path.exists():
        raise FileNotFoundError(f"mesh file not found: {label}")
    if not path.is_file():
        raise ValueError(f"{label}: not a file")
    ext = path.suffix.lower().lstrip(".")
    formats = trimesh.available_formats()
    if ext not in formats:
        raise ValueError(
            f"{label}: unsupported mesh format {path.suffix or '(no extension)'!r}; "
            f"trimesh reads {', '.join(sorted(formats))}"
        )
    if path.stat().st_size == 0:
        raise ValueError(f"{label}: file is empty")
    try:
        kwargs = {"skip_materials": True} if ext == "obj" else {}
        loaded = trimesh.load(str(path), process=False, **kwargs)
    except Exception as exc:  # noqa: BLE001 - any reader failure is an unreadable file
        raise ValueError(f"{label}: cannot read mesh ({type(exc).__name__}: {exc})") from exc
    if isinstance(loaded, trimesh.Scene):
        meshes = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh) and len(g.faces)]
        mesh = trimesh.util.concatenate(meshes) if meshes else None
    elif isinstance(loaded, trimesh.Trimesh):
        mesh = loaded
    else:
        mesh = None
    if mesh is None or not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{label}: mesh is empty (no triangle faces)")
    # Plain geometry only: drop visuals so that repairs do not drag texture data along.
    return trimesh.Trimesh(
        np.asarray(mesh.vertices, dtype=np.float64),
        np.asarray(mesh.faces, dtype=np.int64),
        process=False,
    )


def _repair(mesh: trimesh.Trimesh, label: str) -> trimesh.Trimesh:
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError(f"{label}: faces index vertices that do not exist")
    finite = np.all(np.isfinite(v), axis=1)
    dropped = 0
    if not finite.all():
        kept = finite[f].all(axis=1)
        dropped = int((~kept).sum())
        f = f[kept]
        if len(f) == 0:
            raise ValueError(f"{label}: every face touches a non-finite (NaN/inf) vertex")
    used = np.unique(f)
    try:
        _check_not_flat(v[used], label)
    except ValueError as exc:
        if not dropped:
            raise
        raise ValueError(
            f"{exc} ({dropped} of {dropped + len(f)} faces touch a non-finite (NaN/inf) vertex "
            "and were dropped)"
        ) from None

    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.remove_unreferenced_vertices()
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.update_faces(mesh.unique_faces())
    mesh.remove_unreferenced_vertices()
    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise ValueError(f"{label}: no non-degenerate face is left after repair")
    if not mesh.is_watertight:
        filled = mesh.copy()
        try:
            if trimesh.repair.fill_holes(filled) and filled.is_watertight:
                mesh = filled
        except Exception:  # noqa: BLE001 - hole filling is best effort
            log.debug("%s: fill_holes failed", label, exc_info=True)
    try:
        trimesh.repair.fix_normals(mesh)
    except Exception:  # noqa: BLE001 - a soup may defeat winding repair; it still loads
        log.debug("%s: fix_normals failed", label, exc_info=True)
    if mesh.is_watertight and mesh.volume < 0:
        mesh.invert()
    return mesh


def _check_not_flat(v: np.ndarray, label: str) -> None:
    s = np.linalg.svd(v - v.mean(axis=0), compute_uv=False)
    if len(s) == 0 or s[0] <= 0:
        raise ValueError(f"{label}: all vertices coincide (the mesh has no extent)")
    if len(s) < 2 or s[1] <= _FLAT_TOL * s[0]:
        raise ValueError(f"{label}: all vertices are collinear (zero area and volume)")
    if len(s) < 3 or s[2] <= _FLAT_TOL * s[0]:
        raise ValueError(
            f"{label}: all vertices are coplanar (a flat sheet has no volume; "
            "give the shape some thickness)"
        )


def _largest_face_down(mesh: trimesh.Trimesh) -> np.ndarray:
    """4x4 rotation turning the largest (coplanar-merged) convex-hull face to face -z."""
    hull = mesh.convex_hull
    areas = [np.asarray(hull.facets_area, dtype=np.float64)]
    normals = [np.asarray(hull.facets_normal, dtype=np.float64).reshape(-1, 3)]
    in_facet = np.zeros(len(hull.faces), dtype=bool)
    for facet in hull.facets:
        in_facet[facet] = True
    areas.append(hull.area_faces[~in_facet])
    normals.append(hull.face_normals[~in_facet])
    area = np.concatenate(areas)
    normal = np.concatenate(normals)[int(np.argmax(area))]
    return trimesh.geometry.align_vectors(normal, [0.0, 0.0, -1.0])


def _apply_units(
    mesh: trimesh.Trimesh, label: str, *, scale: float | None, target_size: float | None
) -> trimesh.Trimesh:
    ext = float(np.max(mesh.extents))
    if scale is not None:
        factor, how = float(scale), f"scale={scale:g}"
    elif target_size is not None:
        factor, how = float(target_size) / ext, f"target_size={target_size:g}"
    elif ext > MM_EXTENT_THRESHOLD:
        factor = 0.001
        how = f"read as millimetres (file extent {ext:.4g} > {MM_EXTENT_THRESHOLD:g})"
    else:
        factor, how = 1.0, "read as metres"
    mesh.apply_scale(factor)
    size = ext * factor
    if size < MIN_OBJECT_EXTENT:
        raise ValueError(
            f"{label}: object is too small: largest extent {size:.4g} m ({how}) is below "
            f"{MIN_OBJECT_EXTENT} m; pass scale= with the file's unit in metres "
            "(e.g. scale=1000 if it is in km) or target_size="
        )
    if size > MAX_OBJECT_EXTENT:
        raise ValueError(
            f"{label}: object is too large: largest extent {size:.4g} m ({how}) is above "
            f"{MAX_OBJECT_EXTENT} m; pass scale= with the file's unit in metres "
            "(scale=0.01 for cm, scale=0.001 for mm) or target_size="
        )
    return mesh


# ------------------------------------------------------------------------ decomposition


def default_cache_dir() -> Path:
    """``$PREAFFORD_CACHE/coacd`` if PREAFFORD_CACHE is set, else ``~/.cache/preafford/coacd``."""
    root = os.environ.get("PREAFFORD_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "preafford"
    return base / "coacd"


def decompose(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    threshold: float = DEFAULT_THRESHOLD,
    max_parts: int | None = DEFAULT_MAX_PARTS,
    coacd_options: Mapping[str, Any] | None = None,
    cache_dir: str | os.PathLike | None = None,
    use_cache: bool = True,
    label: str = "mesh",
) -> list[np.ndarray]:
    """CoACD convex parts of a mesh (each an array of hull vertices), through the cache."""
    vertices = np.ascontiguousarray(vertices, dtype="<f8")
    faces = np.ascontiguousarray(faces, dtype="<i8")
    params = {
        "threshold": float(threshold),
        "max_convex_hull": -1 if max_parts is None else int(max_parts),
        **dict(coacd_options or {}),
    }
    key = _cache_key(vertices, faces, params)
    cache_file = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()
    cache_file = cache_file / f"{key}.npz"
    if use_cache:
        parts = _read_cache(cache_file)
        if parts is not None:
            log.debug("%s: CoACD parts from cache %s", label, cache_file)
            return parts

    import coacd

    _quiet_coacd(coacd)
    t0 = time.perf_counter()
    try:
        result = coacd.run_coacd(coacd.Mesh(vertices, faces.astype(np.int32)), **params)
    except Exception as exc:  # noqa: BLE001 - report any CoACD failure against the file
        raise ValueError(f"{label}: CoACD failed ({type(exc).__name__}: {exc})") from exc
    parts = _valid_parts([np.asarray(p[0], dtype=np.float64) for p in result])
    log.info("%s: CoACD gave %d parts in %.2f s", label, len(parts), time.perf_counter() - t0)
    if not parts:
        raise ValueError(f"{label}: the convex decomposition (coacd) produced no parts")
    if use_cache:
        _write_cache(cache_file, parts)
    return parts


def _cache_key(vertices: np.ndarray, faces: np.ndarray, params: Mapping[str, Any]) -> str:
    h = hashlib.sha256()
    h.update(_CACHE_VERSION.encode())
    for a in (vertices, faces):
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    h.update(json.dumps(params, sort_keys=True, default=str).encode())
    return h.hexdigest()


def _valid_parts(point_sets: Iterable[np.ndarray]) -> list[np.ndarray]:
    """Hull vertices of each point set that spans a solid; flat or tiny sets are dropped."""
    parts = []
    for pts in point_sets:
        pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        if len(pts) < 4 or not np.all(np.isfinite(pts)):
            continue
        s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
        if s[0] <= 0 or s[2] <= _FLAT_TOL * s[0]:
            continue
        try:
            hull = trimesh.convex.convex_hull(pts)
        except Exception:  # noqa: BLE001 - qhull rejects near-degenerate sets
            continue
        if hull.volume > 0 and len(hull.vertices) >= 4:
            parts.append(np.asarray(hull.vertices, dtype=np.float64))
    return parts


def _read_cache(path: Path) -> list[np.ndarray] | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            verts = np.asarray(data["vertices"], dtype=np.float64)
            counts = np.asarray(data["counts"], dtype=np.int64)
        if (
            verts.ndim != 2
            or verts.shape[1] != 3
            or counts.ndim != 1
            or len(counts) == 0
            or np.any(counts < 4)
            or int(counts.sum()) != len(verts)
            or not np.all(np.isfinite(verts))
        ):
            raise ValueError("inconsistent arrays")
    except Exception as exc:  # noqa: BLE001 - a bad cache file is recomputed
        log.warning("ignoring unreadable CoACD cache file %s (%s)", path, exc)
        return None
    return list(np.split(verts, np.cumsum(counts)[:-1]))


def _write_cache(path: Path, parts: list[np.ndarray]) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                np.savez(
                    fh,
                    vertices=np.concatenate(parts, axis=0),
                    counts=np.array([len(p) for p in parts], dtype=np.int64),
                )
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
    except OSError as exc:  # an unwritable cache only costs a recomputation
        log.warning("could not write CoACD cache file %s (%s)", path, exc)


_COACD_QUIETED = False


def _quiet_coacd(coacd) -> None:
    global _COACD_QUIETED
    if not _COACD_QUIETED and hasattr(coacd, "set_log_level"):
        coacd.set_log_level("error")
        _COACD_QUIETED = True


# ----------------------------------------------------------------------------- ShapeNet

#: The paper's categories -> ShapeNetCore v2 synset ids (WordNet offsets). The one place
#: this mapping is declared. ShapeNetCore v2 has two phone synsets: 04401088 "telephone"
#: and 02992529 "cellular telephone"; both map to "phone". Scissors, tablet, pliers,
#: switch, window, box, cup, vase, flashlight and block have no ShapeNetCore synset (cups
#: and vases appear inside "mug" 03797390 and "jar" 03593526, mixed with other shapes);
#: pass ``synsets={"tablet": "<id>"}`` for your own folders. Other ShapeNetCore ids one
#: may pass this way: bowl 02880940, knife 03624134, lamp 03636649, remote 04074963,
#: camera 02942699, helmet 03513137.
SHAPENET_SYNSETS: dict[str, tuple[str, ...]] = {
    "hat": ("02954340",),  # "cap"
    "laptop": ("03642806",),
    "keyboard": ("03085013",),  # "computer keyboard"
    "phone": ("04401088", "02992529"),  # "telephone", "cellular telephone"
    "mug": ("03797390",),
    "bottle": ("02876657",),
    "can": ("02946921",),  # "tin can"
    "jar": ("03593526",),
}

#: Real-world largest extent (m) given to every model of a category (ShapeNet models are
#: normalised to a unit bounding-box diagonal, so their size carries no information).
#: Covers the paper's categories, with or without a ShapeNet synset, and a few others.
SHAPENET_SIZES: dict[str, float] = {
    # hard to grasp
    "hat": 0.24,  # cap, crown to brim tip
    "laptop": 0.33,  # 13-14" laptop width
    "scissors": 0.18,
    "keyboard": 0.44,  # full-size keyboard
    "tablet": 0.25,  # 10-11" tablet
    "phone": 0.15,
    "pliers": 0.20,
    "switch": 0.11,  # wall switch plate
    "window": 0.40,
    # easy to grasp
    "mug": 0.12,  # with handle
    "bottle": 0.25,
    "can": 0.12,  # 330 ml can height
    "box": 0.20,
    "jar": 0.15,
    "cup": 0.10,
    "vase": 0.25,
    "flashlight": 0.20,
    "block": 0.08,
    # other ShapeNetCore categories
    "bowl": 0.16,
    "knife": 0.22,
    "lamp": 0.45,
    "remote": 0.18,
    "camera": 0.12,
}

#: Model files looked for inside ``<root>/<synset>/<model_id>/`` (v2 first, then v1).
_SHAPENET_FILES = ("models/model_normalized.obj", "model.obj")


class ShapeNetModel(NamedTuple):
    category: str
    synset: str
    model_id: str
    path: Path


def _synset_table(synsets: Mapping[str, str | Iterable[str]] | None) -> dict[str, tuple[str, ...]]:
    table = dict(SHAPENET_SYNSETS)
    for cat, ids in (synsets or {}).items():
        table[cat] = (ids,) if isinstance(ids, str) else tuple(ids)
    return table


def iter_shapenet(
    root: str | os.PathLike,
    category: str | Iterable[str] | None = None,
    synset: str | None = None,
    model_id: str | None = None,
    *,
    synsets: Mapping[str, str | Iterable[str]] | None = None,
) -> Iterator[ShapeNetModel]:
    """Yield ``(category, synset, model_id, path)`` for the models under a ShapeNet-v2 root.

    The tree is ``<root>/<synset>/<model_id>/models/model_normalized.obj`` (v1's
    ``<model_id>/model.obj`` is accepted too). Categories come from
    :data:`SHAPENET_SYNSETS`, updated by ``synsets`` (category -> id or ids). Order is
    sorted by category, synset and model id. Filters: ``category`` (one or several
    names), ``synset`` and ``model_id``.
    """
    root = Path(root).expanduser()
    if not root.is_dir():
        raise FileNotFoundError(f"ShapeNet root not found (or not a folder): {root}")
    table = _synset_table(synsets)
    if category is None:
        cats = sorted(table)
    else:
        cats = [category] if isinstance(category, str) else list(category)
        unknown = [c for c in cats if c not in table]
        if unknown:
            raise ValueError(
                f"no ShapeNet synset for categor{'y' if len(unknown) == 1 else 'ies'} "
                f"{', '.join(map(repr, unknown))} (known: {', '.join(sorted(table))}); "
                "pass synsets={name: synset_id}"
            )
    if synset is not None and not any(synset in table[c] for c in cats):
        raise ValueError(
            f"synset {synset!r} is not mapped to "
            f"{'any category' if category is None else 'the requested categories'}; "
            "pass synsets={name: synset_id}"
        )
    for cat in cats:
        for sid in sorted(table[cat]):
            if synset is not None and sid != synset:
                continue
            folder = root / sid
            if not folder.is_dir():
                continue
            for model_dir in sorted(p for p in folder.iterdir() if p.is_dir()):
                if model_id is not None and model_dir.name != model_id:
                    continue
                for rel in _SHAPENET_FILES:
                    path = model_dir / rel
                    if path.is_file():
                        yield ShapeNetModel(cat, sid, model_dir.name, path)
                        break


def load_shapenet(
    root: str | os.PathLike,
    category: str | Iterable[str] | None = None,
    synset: str | None = None,
    model_id: str | None = None,
    *,
    limit: int | None = None,
    synsets: Mapping[str, str | Iterable[str]] | None = None,
    sizes: Mapping[str, float] | None = None,
    size_jitter: float = 0.0,
    seed: int = 0,
    up_axis: str = "y",
    on_error: str = "raise",
    **load_kwargs: Any,
) -> list[ObjectSpec]:
    """Load ShapeNet-v2 models as ObjectSpecs (see :func:`iter_shapenet` for the tree).

    Scale rule: each model is rescaled so that its largest extent equals its category's
    real-world size (:data:`SHAPENET_SIZES`, updated by ``sizes``) times a jitter factor
    drawn uniformly from ``[1 - size_jitter, 1 + size_jitter]``; the factor is seeded by
    ``(seed, model_id)``, so a model's size does not depend on which others are loaded.
    Orientation rule: ShapeNet is y-up, so ``up_axis="y"`` rotates the file's +y to +z
    and keeps ShapeNet's canonical upright pose (mugs, bottles upright, laptops open on
    their base); ``rest="largest_face"`` (a ``load_kwargs`` entry) would instead put the
    largest hull face down, which tips an open laptop onto its slanted side.

    ``limit`` caps the models loaded per category. ``on_error="skip"`` warns about and
    skips models that fail to load (real ShapeNet has a few broken ones) instead of
    raising. Further keyword arguments go to :func:`load_object` (``hard``, ``density``,
    ``max_parts``, ``cache_dir``, ...).
    """
    if on_error not in ("raise", "skip"):
        raise ValueError(f"on_error must be 'raise' or 'skip', got {on_error!r}")
    if not 0.0 <= size_jitter < 1.0:
        raise ValueError(f"size_jitter must be in [0, 1), got {size_jitter!r}")
    if limit is not None and limit < 0:
        raise ValueError(f"limit must be >= 0, got {limit!r}")
    for key in ("scale", "target_size", "name", "source"):
        if key in load_kwargs:
            raise TypeError(f"load_shapenet sets {key}= itself")
    size_table = {**SHAPENET_SIZES, **dict(sizes or {})}
    out: list[ObjectSpec] = []
    per_category: dict[str, int] = {}
    found = 0
    for model in iter_shapenet(root, category, synset, model_id, synsets=synsets):
        found += 1
        if limit is not None and per_category.get(model.category, 0) >= limit:
            continue
        if model.category not in size_table:
            raise ValueError(
                f"{model.path}: no real-world size for category {model.category!r}; "
                "pass sizes={name: largest_extent_in_m}"
            )
        factor = 1.0
        if size_jitter > 0:
            digest = hashlib.sha256(model.model_id.encode()).digest()
            rng = np.random.default_rng([int(seed), int.from_bytes(digest[:8], "little")])
            factor = float(rng.uniform(1.0 - size_jitter, 1.0 + size_jitter))
        try:
            spec = load_object(
                model.path,
                model.category,
                target_size=size_table[model.category] * factor,
                up_axis=up_axis,
                name=f"shapenet_{model.category}_{model.model_id}",
                source=f"shapenet:{model.synset}/{model.model_id}",
                **load_kwargs,
            )
        except (ValueError, FileNotFoundError) as exc:
            if on_error == "raise":
                raise
            warnings.warn(f"skipping ShapeNet model: {exc}", stacklevel=2)
            continue
        out.append(spec)
        per_category[model.category] = per_category.get(model.category, 0) + 1
    if found == 0:
        what = ", ".join(
            f"{k}={v!r}"
            for k, v in (("category", category), ("synset", synset), ("model_id", model_id))
            if v is not None
        )
        raise ValueError(
            f"no ShapeNet models found under {root}"
            + (f" for {what}" if what else "")
            + " (expected <root>/<synset>/<model_id>/models/model_normalized.obj)"
        )
    return out


__all__ = [
    "DEFAULT_DENSITY",
    "MM_EXTENT_THRESHOLD",
    "SHAPENET_SIZES",
    "SHAPENET_SYNSETS",
    "ShapeNetModel",
    "decompose",
    "default_cache_dir",
    "iter_shapenet",
    "load_object",
    "load_shapenet",
]
