"""Objects declared once, as data: :class:`ObjectSpec`, the category registry and the split.

An ObjectSpec carries the object's surface mesh (for the camera, the explorer and the
recorder) and its convex collision parts (for PhysX), both in the object frame, in
metres. Procedural categories build their shapes from convex primitives, so their
decomposition is exact and costs nothing; meshes from disk are decomposed with CoACD
(see :mod:`preafford.geometry.meshes`).

Object frame: origin at the centre of the shape's axis-aligned bounding box, the shape
lying in its natural rest pose (largest face down), z up.

Mass rule: mass = density * volume of the surface mesh when it is watertight, else
density * summed volume of the convex parts. Densities are per category
(:class:`Category.density`), in kg/m^3.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import trimesh

#: Largest dimension an object may have (m); anything larger is almost surely in mm/cm.
MAX_OBJECT_EXTENT = 1.0
#: Smallest largest-dimension an object may have (m).
MIN_OBJECT_EXTENT = 0.01
DEFAULT_FRICTION = 0.5


@dataclass(frozen=True, eq=False)
class ObjectSpec:
    """A rigid object: surface mesh + convex collision parts + physical properties."""

    category: str
    name: str
    vertices: np.ndarray  # (V, 3) float64, object frame, m
    faces: np.ndarray  # (F, 3) int64
    parts: tuple[np.ndarray, ...]  # convex pieces, each (K, 3) vertices in the object frame
    density: float = 500.0  # kg / m^3
    friction: float = DEFAULT_FRICTION
    hard: bool = True  # hard to grasp (needs a pre-grasp) by category
    seed: int | None = None
    source: str = "procedural"
    color: tuple[float, float, float] = (0.35, 0.55, 0.85)
    mass: float = field(init=False)
    com: np.ndarray = field(init=False)  # (3,) centre of mass, object frame
    inertia: np.ndarray = field(init=False)  # (3, 3) about the centre of mass, kg m^2

    def __post_init__(self) -> None:
        v = np.asarray(self.vertices, dtype=np.float64)
        f = np.asarray(self.faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4 or f.ndim != 2 or len(f) < 4:
            raise ValueError(f"object {self.name!r}: mesh is empty or malformed")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"object {self.name!r}: mesh has non-finite vertices")
        if not self.parts:
            raise ValueError(f"object {self.name!r}: no convex collision parts")
        if self.density <= 0 or self.friction < 0:
            raise ValueError(f"object {self.name!r}: density must be > 0 and friction >= 0")
        ext = float(np.max(v.max(0) - v.min(0)))
        if not (MIN_OBJECT_EXTENT <= ext <= MAX_OBJECT_EXTENT):
            raise ValueError(
                f"object {self.name!r}: largest dimension {ext:.4g} m is outside "
                f"[{MIN_OBJECT_EXTENT}, {MAX_OBJECT_EXTENT}] m; "
                "check the mesh units or pass a scale"
            )
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(
            self, "parts", tuple(np.asarray(p, dtype=np.float64) for p in self.parts)
        )
        mesh = self.trimesh()
        if mesh.is_watertight and mesh.volume > 0:
            props = mesh
        else:
            props = trimesh.util.concatenate([trimesh.convex.convex_hull(p) for p in self.parts])
        props.density = self.density
        object.__setattr__(self, "mass", float(props.mass))
        object.__setattr__(self, "com", np.asarray(props.center_mass, dtype=np.float64))
        object.__setattr__(self, "inertia", np.asarray(props.moment_inertia, dtype=np.float64))

    def trimesh(self) -> trimesh.Trimesh:
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @property
    def extents(self) -> np.ndarray:
        return self.vertices.max(0) - self.vertices.min(0)

    @property
    def bottom_z(self) -> float:
        return float(self.vertices[:, 2].min())

    def content_hash(self) -> str:
        h = hashlib.sha256()
        for a in (self.vertices, self.faces, *self.parts):
            h.update(np.ascontiguousarray(a).tobytes())
        h.update(f"{self.density}:{self.friction}".encode())
        return h.hexdigest()[:16]

    def to_dict(self) -> dict:
        """Provenance as plain data; procedural objects rebuild from (category, seed)."""
        return {
            "category": self.category,
            "name": self.name,
            "seed": self.seed,
            "source": self.source,
            "hard": self.hard,
            "density": self.density,
            "friction": self.friction,
            "mass": self.mass,
            "hash": self.content_hash(),
        }


@dataclass(frozen=True)
class Category:
    """A procedural object category.

    ``generate(rng)`` returns the convex primitives (trimesh meshes, metres, any frame)
    whose union is the shape; the registry centres it and builds the ObjectSpec.
    """

    name: str
    hard: bool
    density: float  # kg/m^3 of the solid shape
    description: str
    generate: Callable[[np.random.Generator], list[trimesh.Trimesh]]
    friction: float = DEFAULT_FRICTION
    color: tuple[float, float, float] = (0.35, 0.55, 0.85)


CATEGORIES: dict[str, Category] = {}

#: Shape seeds of evaluated objects start here; collections draw theirs below it, so a
#: training shape is never evaluated.
EVAL_SHAPE_OFFSET = 100

#: Which categories are hard/easy to grasp and which are held out for testing. The one
#: place the split is declared; a test asserts train and test are disjoint.
SPLITS: dict[str, dict[str, list[str]]] = {
    "hard": {
        "train": ["hat", "laptop", "scissors", "keyboard", "tablet"],
        "test": ["phone", "pliers", "switch", "window"],
    },
    "easy": {
        "train": ["mug", "bottle", "can", "box", "jar"],
        "test": ["cup", "vase", "flashlight", "block"],
    },
}


def register(category: Category) -> Category:
    if category.name in CATEGORIES:
        raise ValueError(f"category {category.name!r} is registered twice")
    CATEGORIES[category.name] = category
    return category


def object_from_parts(
    parts: list[trimesh.Trimesh],
    *,
    category: str,
    name: str,
    density: float,
    hard: bool,
    friction: float = DEFAULT_FRICTION,
    seed: int | None = None,
    source: str = "procedural",
    color: tuple[float, float, float] = (0.35, 0.55, 0.85),
) -> ObjectSpec:
    """Union convex primitives into a watertight surface and centre the object frame."""
    if not parts:
        raise ValueError(f"object {name!r}: generator returned no parts")
    hulls = [trimesh.convex.convex_hull(p.vertices) for p in parts]
    surface = _union(hulls)
    lo, hi = surface.bounds
    center = (lo + hi) / 2
    surface.apply_translation(-center)
    part_vertices = tuple(np.asarray(h.vertices) - center for h in hulls)
    return ObjectSpec(
        category=category,
        name=name,
        vertices=np.asarray(surface.vertices),
        faces=np.asarray(surface.faces),
        parts=part_vertices,
        density=density,
        friction=friction,
        hard=hard,
        seed=seed,
        source=source,
        color=color,
    )


def _union(meshes: list[trimesh.Trimesh]) -> trimesh.Trimesh:
    """Boolean union with manifold3d (watertight output); fall back to concatenation."""
    if len(meshes) == 1:
        return meshes[0].copy()
    try:
        out = trimesh.boolean.union(meshes, engine="manifold")
        if out.is_watertight and len(out.faces) > 0:
            return _drop_slivers(out)
    except Exception:  # noqa: BLE001 - any failure of the optional engine falls back
        pass
    return trimesh.util.concatenate(meshes)


#: Shells of a union smaller than this (m^3) are numerical debris where faces coincided.
SLIVER_VOLUME = 1e-9


def _drop_slivers(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    bodies = mesh.split(only_watertight=False)
    keep = [b for b in bodies if abs(b.volume) >= SLIVER_VOLUME]
    if len(keep) == len(bodies) or not keep:
        return mesh
    return keep[0] if len(keep) == 1 else trimesh.util.concatenate(keep)


def make_object(category: str, seed: int = 0) -> ObjectSpec:
    """A procedural object of ``category`` (see :data:`CATEGORIES`); the seed picks the shape."""
    from preafford.geometry import categories as _  # noqa: F401 - registers the generators

    if category not in CATEGORIES:
        raise ValueError(
            f"unknown category {category!r}: choose one of {', '.join(sorted(CATEGORIES))}"
        )
    cat = CATEGORIES[category]
    rng = np.random.default_rng([int(seed), sum(map(ord, category))])
    return object_from_parts(
        cat.generate(rng),
        category=category,
        name=f"{category}_{seed}",
        density=cat.density,
        hard=cat.hard,
        friction=cat.friction,
        seed=int(seed),
        source=f"procedural:{category}",
        color=cat.color,
    )
