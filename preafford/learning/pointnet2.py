"""Pure-PyTorch PointNet++ (single-scale grouping) segmentation backbone.

No compiled CUDA operator is used: the same code runs on CPU and on CUDA.

Geometry is split from learning
-------------------------------
A PointNet++ pass does two different kinds of work: *geometry* (farthest point sampling,
ball queries, 3-nearest-neighbour interpolation weights) that depends on the point
coordinates only, and *learning* (gathers and shared MLPs). :func:`build_hierarchy`
does all the geometry for a batch of clouds once, without gradients, and returns a
:class:`Hierarchy`: a dataclass of index and weight tensors. :meth:`Backbone.forward`
then only gathers and runs MLPs. Hence

* several networks that see the same points (the grasp module and the pre-grasp module
  on one observation) share one Hierarchy;
* a training dataset can precompute the Hierarchy of every cloud
  (:meth:`Hierarchy.to_dict` / :meth:`Hierarchy.from_dict`, :func:`collate`).

A Hierarchy is valid only for the exact points it was built from (and for the config's
``sa_points`` / ``sa_radii`` / ``sa_neighbours`` / ``ball_query``): **rebuild it whenever
the points change** (a new observation, an augmentation that moves points, a different
subsample). The backbone checks the shapes, not the coordinates.

Levels
------
Level 0 is the input cloud (``N`` points, ``in_channels`` features). Set abstraction
``l`` (1-based) samples ``sa_points[l-1]`` centroids from level ``l-1`` by farthest
point sampling, groups ``sa_neighbours[l-1]`` points of level ``l-1`` within
``sa_radii[l-1]`` of each centroid, and runs a shared MLP on (relative xyz, features)
followed by a max over the group. Feature propagation then goes back from the coarsest
level to level 0: each level-``l`` point gets the inverse-distance weighted mean of the
features of its 3 nearest level-``l+1`` points, concatenated with its own (skip)
features, through a shared MLP (``fp_mlps[l]``). A last shared layer gives
``out_channels`` features per input point.

Determinism and canonical order
-------------------------------
FPS starts from input index :data:`FPS_START_INDEX` (0) at every level, and the sampled
indices are stored **sorted ascending** (the fast CPU sampler returns them that way, and
the torch sampler's output is sorted to match), so a Hierarchy does not depend on which
sampler built it. Sorting keeps point 0 at position 0 of every level, so every level's
FPS starts from the same physical point. Every later operation is equivariant in the
order of the centroids, so the order does not change any feature.

Deviations from the reference implementation (Qi et al., ``pointnet2_ops``)
---------------------------------------------------------------------------
* Ball query, ``ball_query="nearest"`` (default): the group is the ``k`` *nearest*
  points within the radius. The reference takes the *first* ``k`` points within the
  radius in index order, which makes the features depend on the order of the input
  points; our camera lists object points before environment points, so the reference
  rule would prefer object points in every ball that straddles the object's border.
  "nearest" makes the Hierarchy (and every feature) a function of the point *set*
  alone, up to distance ties. The cost: when a ball holds more than ``k`` points, the
  group covers a smaller neighbourhood than the radius. ``ball_query="first"``
  reproduces the reference. In both modes a group with fewer than ``k`` points is
  padded by repeating its first entry (the reference's rule; for "nearest" the first
  entry is the centroid itself).
* 3-NN weights are ``1 / (d + 1e-8)`` normalised to sum to 1, with ``d`` the Euclidean
  distance (as in ``pointnet2_ops``' ``three_nn``, which returns square-rooted distances).
* Layers work channel-last with ``nn.Linear`` (identical to the reference's 1x1
  convolutions). The first layer of every set abstraction is applied *before* the gather
  (the relative-xyz term ``W (x_j - x_c)`` is split into ``W x_j - W x_c``), and the first
  layer of every feature propagation is applied to the coarse features *before* the
  interpolation. Both are exact by linearity and cut the first layer's cost by the group
  size (32x) or by the level's up-sampling ratio.

Fast CPU path
-------------
On CPU (``method="auto"`` or ``"cpu"``) FPS uses Open3D's compiled
``PointCloud.farthest_point_down_sample`` (measured at 4096 -> 1024 points on 2 busy
cores: 5 ms, against 45 ms for a vectorised numpy loop, 59 ms for the batched torch loop
and 420 ms for Open3D's tensor API); it returns points, whose indices are recovered
exactly with a k-d tree (the cloud's own points, distance 0). Ball queries and 3-NN use
``scipy.spatial.cKDTree`` (3-4 ms against 50-90 ms for dense torch distance matrices on
CPU). Open3D and SciPy compute distances in float64; the torch path, used for CUDA
tensors, in float32: the two can differ only at near-ties.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields
from typing import Literal

import numpy as np
import torch
from torch import Tensor, nn

#: Every level's farthest point sampling starts from this input index.
FPS_START_INDEX = 0
#: Feature propagation interpolates from this many nearest coarser points.
INTERP_NEIGHBOURS = 3
#: Added to 3-NN distances before inverting them (as in pointnet2_ops).
INTERP_EPS = 1e-8
#: Ball query rules (see the module docstring).
BALL_QUERY_MODES = ("nearest", "first")
#: Hierarchy builders: "auto" picks "cpu" for CPU tensors and "torch" otherwise.
HIERARCHY_METHODS = ("auto", "cpu", "torch")
#: Point-feature layout the project feeds the backbone: normal (3) + is_object flag (1).
DEFAULT_IN_CHANNELS = 4

BallQueryMode = Literal["nearest", "first"]
HierarchyMethod = Literal["auto", "cpu", "torch"]


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


def _tuple_of_ints(value: Sequence[int]) -> tuple[int, ...]:
    return tuple(int(v) for v in value)


@dataclass(frozen=True)
class PointNet2Config:
    """Shape of a PointNet++ SSG segmentation backbone.

    The default is :meth:`small`, sized for CPU inference on 2048-4096 input points;
    :meth:`paper` is the official PreAfford code's network (notes/sapien.md).
    Level ``l`` of the tuples below is set abstraction ``l+1`` (finest first).
    """

    #: Per-point input feature channels besides xyz (normal 3 + is_object 1; 0: xyz only).
    in_channels: int = DEFAULT_IN_CHANNELS
    #: Centroids sampled at each set abstraction level, strictly decreasing. The input
    #: cloud must have at least sa_points[0] points.
    sa_points: tuple[int, ...] = (512, 128, 32, 8)
    #: Ball query radius (m, in the network frame) of each level.
    sa_radii: tuple[float, ...] = (0.1, 0.2, 0.4, 0.8)
    #: Group size k (neighbours per centroid) of each level.
    sa_neighbours: tuple[int, ...] = (32, 32, 32, 32)
    #: Shared-MLP output widths of each set abstraction level; the last is its feature width.
    sa_mlps: tuple[tuple[int, ...], ...] = (
        (16, 16, 32),
        (32, 32, 64),
        (64, 64, 128),
        (128, 128, 256),
    )
    #: Shared-MLP widths of the feature propagation that produces level l's features
    #: (fp_mlps[0] produces the input points' features; fp_mlps[-1] the first one run).
    fp_mlps: tuple[tuple[int, ...], ...] = ((64,), (64,), (128,), (128,))
    #: Width of the per-point output feature (the paper's f_o: 160).
    out_channels: int = 160
    #: "nearest": the k nearest points inside the radius (default, order-independent);
    #: "first": the first k inside the radius in index order (the reference's rule).
    ball_query: str = "nearest"

    def __post_init__(self) -> None:
        object.__setattr__(self, "sa_points", _tuple_of_ints(self.sa_points))
        object.__setattr__(self, "sa_radii", tuple(float(r) for r in self.sa_radii))
        object.__setattr__(self, "sa_neighbours", _tuple_of_ints(self.sa_neighbours))
        object.__setattr__(self, "sa_mlps", tuple(_tuple_of_ints(m) for m in self.sa_mlps))
        object.__setattr__(self, "fp_mlps", tuple(_tuple_of_ints(m) for m in self.fp_mlps))
        name = type(self).__name__
        levels = len(self.sa_points)
        if levels < 1:
            raise ValueError(f"{name}.sa_points must list at least one level, e.g. (512, 128)")
        for field_name in ("sa_radii", "sa_neighbours", "sa_mlps", "fp_mlps"):
            if len(getattr(self, field_name)) != levels:
                raise ValueError(
                    f"{name}.{field_name} has {len(getattr(self, field_name))} entries but "
                    f"sa_points has {levels} levels; give one entry per level"
                )
        if self.in_channels < 0:
            raise ValueError(f"{name}.in_channels must be >= 0, got {self.in_channels}")
        if any(p < 1 for p in self.sa_points) or any(
            a <= b for a, b in zip(self.sa_points, self.sa_points[1:], strict=False)
        ):
            raise ValueError(
                f"{name}.sa_points must be positive and strictly decreasing, got "
                f"{self.sa_points}; e.g. (512, 128, 32, 8)"
            )
        if any(not (r > 0 and np.isfinite(r)) for r in self.sa_radii):
            raise ValueError(f"{name}.sa_radii must be positive metres, got {self.sa_radii}")
        if any(k < 1 for k in self.sa_neighbours):
            raise ValueError(f"{name}.sa_neighbours must be >= 1, got {self.sa_neighbours}")
        for field_name in ("sa_mlps", "fp_mlps"):
            for widths in getattr(self, field_name):
                if not widths or any(w < 1 for w in widths):
                    raise ValueError(
                        f"{name}.{field_name} entries must be non-empty tuples of positive "
                        f"widths, got {getattr(self, field_name)}"
                    )
        if self.out_channels < 1:
            raise ValueError(f"{name}.out_channels must be >= 1, got {self.out_channels}")
        if self.ball_query not in BALL_QUERY_MODES:
            raise ValueError(
                f"{name}.ball_query must be one of {BALL_QUERY_MODES}, got {self.ball_query!r}"
            )

    @classmethod
    def small(cls, in_channels: int = DEFAULT_IN_CHANNELS) -> PointNet2Config:
        """CPU default, for 2048-4096 input points: 512/128/32/8 centroids (radii and
        group sizes as the paper), set abstraction MLPs at half the paper's widths, and
        one-layer feature propagation MLPs of 64-128 channels (the paper: 2-3 layers of
        128-256); output still 160 channels. 0.19 M parameters (paper: 0.97 M).

        Measured (preafford/learning/speed.py, 2 threads, 2 shared cores): one backbone +
        affordance pass on 4096 points 14 ms (paper config 35-57 ms), one Hierarchy 10 ms
        (paper 16-27 ms), a batch-16 x 2048-point training step 0.56 s (paper 2.7 s)."""
        return cls(in_channels=in_channels)

    @classmethod
    def paper(cls, in_channels: int = DEFAULT_IN_CHANNELS) -> PointNet2Config:
        """The official PreAfford network: SA 1024/256/64/16 centroids, radii
        0.1/0.2/0.4/0.8 m, 32 neighbours, the reference SSG segmentation widths."""
        return cls(
            in_channels=in_channels,
            sa_points=(1024, 256, 64, 16),
            sa_radii=(0.1, 0.2, 0.4, 0.8),
            sa_neighbours=(32, 32, 32, 32),
            sa_mlps=((32, 32, 64), (64, 64, 128), (128, 128, 256), (256, 256, 512)),
            fp_mlps=((128, 128, 128), (256, 128), (256, 256), (256, 256)),
        )

    @property
    def num_levels(self) -> int:
        return len(self.sa_points)

    @property
    def geometry(self) -> tuple:
        """What a Hierarchy depends on. Backbones whose configs have equal ``geometry``
        (the MLP widths may differ) can share one Hierarchy per cloud."""
        return (self.sa_points, self.sa_radii, self.sa_neighbours, self.ball_query)

    def to_dict(self) -> dict:
        """Plain JSON-ready dict (tuples become lists)."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> PointNet2Config:
        """Inverse of :meth:`to_dict`; unknown or missing keys raise ``ValueError``."""
        _check_keys(cls, data)
        return cls(**data)


def _check_keys(cls: type, data: dict) -> None:
    """Raise a ValueError naming the unknown / missing fields of a config dict."""
    if not isinstance(data, dict):
        raise ValueError(f"{cls.__name__} must be read from a dict, got {type(data).__name__}")
    names = {f.name for f in fields(cls)}
    unknown = sorted(set(data) - names)
    missing = sorted(names - set(data))
    if unknown or missing:
        raise ValueError(
            f"{cls.__name__} fields do not match: unknown {unknown}, missing {missing}; "
            f"expected exactly {sorted(names)}"
        )


# --------------------------------------------------------------------------------------
# Gathering
# --------------------------------------------------------------------------------------


def index_points(values: Tensor, idx: Tensor) -> Tensor:
    """``values[b, idx[b, ...]]`` for every batch item.

    values: (B, N, C); idx: (B, ...) int64 indices into N. Returns (B, ..., C).
    """
    batch, n, channels = values.shape
    offset = torch.arange(batch, device=idx.device).view(batch, *([1] * (idx.dim() - 1))) * n
    flat = (idx + offset).reshape(-1)
    return values.reshape(batch * n, channels).index_select(0, flat).view(*idx.shape, channels)


# --------------------------------------------------------------------------------------
# Geometry: torch implementations (any device, batched)
# --------------------------------------------------------------------------------------


def farthest_point_sample(xyz: Tensor, m: int, start: int = FPS_START_INDEX) -> Tensor:
    """Farthest point sampling, batched, in sampling order.

    xyz: (B, N, 3). Returns (B, m) int64 indices; the first is ``start``, each next one
    the point farthest (squared Euclidean, float32) from those taken; ties go to the
    lowest index. Indices are distinct even when points coincide (a taken point is never
    taken again; the reference can repeat its start point). Exact, O(m N) work in m
    sequential steps.
    """
    batch, n, _ = xyz.shape
    if not 1 <= m <= n:
        raise ValueError(f"farthest_point_sample: cannot take {m} of {n} points")
    if not 0 <= start < n:
        raise ValueError(f"farthest_point_sample: start {start} is not an index of {n} points")
    out = torch.empty(batch, m, dtype=torch.long, device=xyz.device)
    nearest = torch.full((batch, n), float("inf"), dtype=xyz.dtype, device=xyz.device)
    last = torch.full((batch,), start, dtype=torch.long, device=xyz.device)
    rows = torch.arange(batch, device=xyz.device)
    for i in range(m):
        out[:, i] = last
        d2 = (xyz - xyz[rows, last].unsqueeze(1)).square().sum(-1)
        nearest = torch.minimum(nearest, d2)
        nearest[rows, last] = -1.0  # never again: indices stay distinct with duplicates
        last = nearest.argmax(-1)
    return out


def _square_distances(a: Tensor, b: Tensor) -> Tensor:
    """(B, M, 3), (B, N, 3) -> (B, M, N) squared Euclidean distances.

    Computed from coordinate differences, not ``|a|^2 + |b|^2 - 2 a.b`` (cancellation there
    turns a zero distance into ~1e-4 m and spoils the 3-NN weights of coincident points)."""
    return torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist").square()


def _pad_groups(idx: Tensor, valid: Tensor, k: int) -> Tensor:
    """Replace invalid entries by each row's first entry and pad rows to k columns."""
    idx = torch.where(valid, idx, idx[..., :1])
    if idx.shape[-1] < k:
        idx = torch.cat([idx, idx[..., :1].expand(*idx.shape[:-1], k - idx.shape[-1])], -1)
    return idx


def ball_query(
    xyz: Tensor, centroids: Tensor, radius: float, k: int, mode: BallQueryMode = "nearest"
) -> Tensor:
    """Neighbour indices of each centroid, padded with the group's first entry.

    xyz: (B, N, 3) points searched; centroids: (B, M, 3). A point is inside when its
    squared distance is < radius**2 (strict, as in pointnet2_ops). "nearest": the k
    nearest inside points, nearest first; "first": the k inside points of lowest index,
    in index order. Returns (B, M, k) int64 indices into N. A centroid with no point
    inside gets its nearest point (which, for centroids taken from xyz, is itself).
    """
    if mode not in BALL_QUERY_MODES:
        raise ValueError(f"ball_query mode must be one of {BALL_QUERY_MODES}, got {mode!r}")
    n = xyz.shape[1]
    kk = min(k, n)
    d2 = _square_distances(centroids, xyz)
    if mode == "nearest":
        dist, idx = d2.topk(kk, dim=-1, largest=False, sorted=True)
        valid = dist < radius * radius
    else:
        order = torch.arange(n, device=xyz.device).expand_as(d2)
        key = torch.where(d2 < radius * radius, order, n)
        key, _ = key.topk(kk, dim=-1, largest=False, sorted=True)
        valid = key < n
        nearest = d2.argmin(-1, keepdim=True)
        first = torch.where(valid[..., :1], key[..., :1], nearest)
        idx = torch.where(valid, key, first)
    return _pad_groups(idx, valid, k)


def _interp_weights(dist: Tensor) -> Tensor:
    recip = 1.0 / (dist + INTERP_EPS)
    return recip / recip.sum(-1, keepdim=True)


def three_nn(xyz: Tensor, known: Tensor) -> tuple[Tensor, Tensor]:
    """3-NN inverse-distance interpolation of ``known`` points onto ``xyz``.

    xyz: (B, N, 3); known: (B, M, 3). Returns indices (B, N, 3) into M, nearest first, and
    weights (B, N, 3) summing to 1. With M < 3 the missing neighbours repeat the nearest
    one with weight 0.
    """
    kk = min(INTERP_NEIGHBOURS, known.shape[1])
    d2, idx = _square_distances(xyz, known).topk(kk, dim=-1, largest=False, sorted=True)
    weight = _interp_weights(d2.sqrt())
    return _pad_interp(idx, weight)


def _pad_interp(idx: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
    short = INTERP_NEIGHBOURS - idx.shape[-1]
    if short > 0:
        idx = torch.cat([idx, idx[..., :1].expand(*idx.shape[:-1], short)], -1)
        weight = torch.cat([weight, weight.new_zeros(*weight.shape[:-1], short)], -1)
    return idx, weight


# --------------------------------------------------------------------------------------
# Geometry: fast CPU implementations (one cloud, numpy)
# --------------------------------------------------------------------------------------


def farthest_point_sample_numpy(
    points: np.ndarray, m: int, start: int = FPS_START_INDEX
) -> np.ndarray:
    """Vectorised numpy FPS of one (N, 3) cloud, in sampling order (the fallback of
    :func:`farthest_point_sample_cpu` for clouds with duplicate points)."""
    n = len(points)
    if not 1 <= m <= n:
        raise ValueError(f"farthest_point_sample_numpy: cannot take {m} of {n} points")
    pts = np.asarray(points, dtype=np.float64)
    out = np.empty(m, dtype=np.int64)
    nearest = np.full(n, np.inf)
    last = start
    for i in range(m):
        out[i] = last
        diff = pts - pts[last]
        np.minimum(nearest, np.einsum("ij,ij->i", diff, diff), out=nearest)
        nearest[last] = -1.0  # never again: indices stay distinct with duplicates
        last = int(np.argmax(nearest))
    return out


def farthest_point_sample_cpu(
    points: np.ndarray, m: int, tree: object | None = None, start: int = FPS_START_INDEX
) -> np.ndarray:
    """FPS of one (N, 3) cloud with Open3D's compiled sampler; indices sorted ascending.

    Open3D returns the sampled points, not their indices; they are exact copies of input
    points, so a k-d tree query (``tree``: a ``cKDTree`` of ``points``, built if None)
    recovers the indices. If that is ambiguous (duplicate points in the cloud), the numpy
    sampler is used instead. Same set as :func:`farthest_point_sample` up to ties.
    """
    import open3d as o3d
    from scipy.spatial import cKDTree

    n = len(points)
    if not 1 <= m <= n:
        raise ValueError(f"farthest_point_sample_cpu: cannot take {m} of {n} points")
    pts = np.ascontiguousarray(points, dtype=np.float64)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    picked = np.asarray(cloud.farthest_point_down_sample(m, start).points)
    tree = cKDTree(pts) if tree is None else tree
    dist, idx = tree.query(picked, k=1)
    idx = np.sort(idx.astype(np.int64))
    if len(idx) != m or np.any(dist != 0) or np.any(idx[1:] == idx[:-1]):
        idx = np.sort(farthest_point_sample_numpy(pts, m, start))
    return idx


def ball_query_cpu(
    tree: object,
    points: np.ndarray,
    centroids: np.ndarray,
    radius: float,
    k: int,
    mode: BallQueryMode = "nearest",
) -> np.ndarray:
    """:func:`ball_query` for one cloud with a ``cKDTree`` of ``points``: (M, k) int64."""
    n = len(points)
    kk = min(k, n)
    if mode == "nearest":
        dist, idx = tree.query(centroids, k=kk)
        idx = idx.reshape(len(centroids), kk)
        dist = dist.reshape(len(centroids), kk)
        valid = dist * dist < radius * radius
    elif mode == "first":
        lists = tree.query_ball_point(centroids, radius, return_sorted=True)
        idx = np.empty((len(centroids), kk), dtype=np.int64)
        valid = np.zeros((len(centroids), kk), dtype=bool)
        for row, found in enumerate(lists):
            found = np.asarray(found, dtype=np.int64)
            diff = points[found] - centroids[row]
            found = found[np.einsum("ij,ij->i", diff, diff) < radius * radius][:kk]
            if len(found) == 0:  # nothing strictly inside: the nearest point
                found = np.array([tree.query(centroids[row], k=1)[1]], dtype=np.int64)
            else:
                valid[row, : len(found)] = True
            idx[row, : len(found)] = found
            idx[row, len(found) :] = found[0]
    else:
        raise ValueError(f"ball_query mode must be one of {BALL_QUERY_MODES}, got {mode!r}")
    idx = np.where(valid, idx, idx[:, :1]).astype(np.int64)
    if kk < k:
        idx = np.concatenate([idx, np.repeat(idx[:, :1], k - kk, axis=1)], axis=1)
    return idx


def three_nn_cpu(tree: object, n_known: int, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`three_nn` for one cloud with a ``cKDTree`` of the known points."""
    kk = min(INTERP_NEIGHBOURS, n_known)
    dist, idx = tree.query(points, k=kk)
    dist = dist.reshape(len(points), kk)
    idx = idx.reshape(len(points), kk).astype(np.int64)
    recip = 1.0 / (dist + INTERP_EPS)
    weight = (recip / recip.sum(-1, keepdims=True)).astype(np.float32)
    short = INTERP_NEIGHBOURS - kk
    if short:
        idx = np.concatenate([idx, np.repeat(idx[:, :1], short, axis=1)], axis=1)
        weight = np.concatenate([weight, np.zeros((len(points), short), np.float32)], axis=1)
    return idx, weight


# --------------------------------------------------------------------------------------
# Hierarchy
# --------------------------------------------------------------------------------------


_HIERARCHY_FIELDS = ("sample_idx", "group_idx", "interp_idx", "interp_weight")


@dataclass
class Hierarchy:
    """All geometry of one PointNet++ pass over a batch of B clouds of N points.

    For set abstraction level ``l`` = 1..L (tuple entry ``l-1``):

    * ``sample_idx[l-1]``: (B, M_l) int64, the level's centroids as indices into level
      ``l-1``'s points (level 0: the input), sorted ascending;
    * ``group_idx[l-1]``: (B, M_l, k_l) int64, each centroid's group, into level ``l-1``.

    For feature propagation onto level ``l`` = 0..L-1 (tuple entry ``l``):

    * ``interp_idx[l]``: (B, N_l, 3) int64, the 3 nearest level ``l+1`` points of each
      level ``l`` point; ``interp_weight[l]``: (B, N_l, 3) float32, summing to 1.

    Valid only for the points it was built from: rebuild when the points change.
    """

    sample_idx: tuple[Tensor, ...]
    group_idx: tuple[Tensor, ...]
    interp_idx: tuple[Tensor, ...]
    interp_weight: tuple[Tensor, ...]

    def __post_init__(self) -> None:
        for name in _HIERARCHY_FIELDS:
            object.__setattr__(self, name, tuple(getattr(self, name)))
        levels = len(self.sample_idx)
        lengths = [len(getattr(self, f)) for f in _HIERARCHY_FIELDS]
        if levels < 1 or any(n != levels for n in lengths):
            raise ValueError(
                f"Hierarchy needs one tensor per level in each of {_HIERARCHY_FIELDS}; "
                f"got lengths {lengths}"
            )

    @property
    def num_levels(self) -> int:
        return len(self.sample_idx)

    @property
    def batch_size(self) -> int:
        return int(self.sample_idx[0].shape[0])

    @property
    def num_points(self) -> int:
        """N, the number of input points it was built for."""
        return int(self.interp_idx[0].shape[1])

    @property
    def device(self) -> torch.device:
        return self.sample_idx[0].device

    def level_sizes(self) -> tuple[int, ...]:
        """(N, M_1, ..., M_L)."""
        return (self.num_points, *(int(s.shape[1]) for s in self.sample_idx))

    def to(self, device: torch.device | str) -> Hierarchy:
        """A copy with every tensor on ``device``."""
        return Hierarchy(
            *(tuple(t.to(device) for t in getattr(self, f)) for f in _HIERARCHY_FIELDS)
        )

    def item(self, b: int) -> Hierarchy:
        """The Hierarchy of batch item ``b`` alone (batch size 1)."""
        return Hierarchy(
            *(tuple(t[b : b + 1] for t in getattr(self, f)) for f in _HIERARCHY_FIELDS)
        )

    def to_dict(self) -> dict[str, Tensor]:
        """Flat dict of tensors (``"group_idx.0"``, ...) for safetensors / torch.save.

        Indices are stored as int32 (half the size; N is far below 2**31)."""
        out: dict[str, Tensor] = {}
        for name in _HIERARCHY_FIELDS:
            for level, t in enumerate(getattr(self, name)):
                t = t.to(torch.int32) if name != "interp_weight" else t.to(torch.float32)
                out[f"{name}.{level}"] = t.contiguous()
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Tensor]) -> Hierarchy:
        """Inverse of :meth:`to_dict`; checks that the keys and shapes fit together."""
        levels = sum(1 for key in data if key.startswith("sample_idx."))
        expected = {f"{name}.{lv}" for name in _HIERARCHY_FIELDS for lv in range(levels)}
        if set(data) != expected:
            raise ValueError(
                f"Hierarchy dict keys do not match: missing {sorted(expected - set(data))}, "
                f"unexpected {sorted(set(data) - expected)}"
            )
        parts = {
            name: tuple(
                data[f"{name}.{lv}"].to(torch.float32 if name == "interp_weight" else torch.long)
                for lv in range(levels)
            )
            for name in _HIERARCHY_FIELDS
        }
        hierarchy = cls(**parts)
        hierarchy.validate()
        return hierarchy

    def validate(self, num_points: int | None = None) -> None:
        """Raise ValueError if the tensors' shapes do not chain level to level."""
        sizes = self.level_sizes()
        batch = self.batch_size
        if num_points is not None and num_points != sizes[0]:
            raise ValueError(
                f"the Hierarchy was built for {sizes[0]} points but the cloud has "
                f"{num_points}; rebuild it with build_hierarchy(xyz, config)"
            )
        for lv in range(self.num_levels):
            checks = {
                f"sample_idx.{lv}": (self.sample_idx[lv], (batch, sizes[lv + 1])),
                f"group_idx.{lv}": (self.group_idx[lv], (batch, sizes[lv + 1], None)),
                f"interp_idx.{lv}": (self.interp_idx[lv], (batch, sizes[lv], INTERP_NEIGHBOURS)),
                f"interp_weight.{lv}": (
                    self.interp_weight[lv],
                    (batch, sizes[lv], INTERP_NEIGHBOURS),
                ),
            }
            for key, (tensor, shape) in checks.items():
                ok = tensor.dim() == len(shape) and all(
                    want is None or have == want
                    for have, want in zip(tensor.shape, shape, strict=True)
                )
                if not ok:
                    raise ValueError(
                        f"Hierarchy {key} has shape {tuple(tensor.shape)}, expected {shape} "
                        "(None: any); the hierarchy is inconsistent, rebuild it"
                    )

    def check_config(self, config: PointNet2Config) -> None:
        """Raise ValueError if this Hierarchy was not built with ``config``'s levels."""
        built = self.level_sizes()[1:]
        groups = tuple(int(g.shape[2]) for g in self.group_idx)
        if built != config.sa_points or groups != config.sa_neighbours:
            raise ValueError(
                f"the Hierarchy has levels {built} with groups {groups}, the backbone wants "
                f"{config.sa_points} with {config.sa_neighbours}; rebuild it with "
                "build_hierarchy(xyz, backbone_config)"
            )


def collate(hierarchies: Sequence[Hierarchy]) -> Hierarchy:
    """Concatenate Hierarchies of clouds with equal N (and equal configs) along the batch."""
    if not hierarchies:
        raise ValueError("collate needs at least one Hierarchy")
    sizes = {h.level_sizes() for h in hierarchies}
    groups = {tuple(int(g.shape[2]) for g in h.group_idx) for h in hierarchies}
    if len(sizes) != 1 or len(groups) != 1:
        raise ValueError(
            f"collate needs Hierarchies of equal level sizes and group sizes, got {sorted(sizes)} "
            f"and {sorted(groups)}; resample the clouds to one N and use one config"
        )
    return Hierarchy(
        *(
            tuple(
                torch.cat([getattr(h, name)[lv] for h in hierarchies], 0)
                for lv in range(hierarchies[0].num_levels)
            )
            for name in _HIERARCHY_FIELDS
        )
    )


def _check_cloud(xyz: Tensor, config: PointNet2Config) -> None:
    if xyz.dim() != 3 or xyz.shape[-1] != 3:
        raise ValueError(f"xyz must have shape (B, N, 3), got {tuple(xyz.shape)}")
    if xyz.shape[1] < config.sa_points[0]:
        raise ValueError(
            f"the cloud has {xyz.shape[1]} points but the first level samples "
            f"{config.sa_points[0]}; use more points or smaller PointNet2Config.sa_points"
        )
    if not torch.isfinite(xyz).all():
        raise ValueError("xyz contains NaN or infinite coordinates")


def _build_one_cpu(points: np.ndarray, config: PointNet2Config) -> dict[str, list[np.ndarray]]:
    from scipy.spatial import cKDTree

    out: dict[str, list[np.ndarray]] = {name: [] for name in _HIERARCHY_FIELDS}
    level_pts = np.asarray(points, dtype=np.float64)
    tree = cKDTree(level_pts)
    for m, radius, k in zip(config.sa_points, config.sa_radii, config.sa_neighbours, strict=True):
        sample = farthest_point_sample_cpu(level_pts, m, tree)
        centroids = level_pts[sample]
        out["sample_idx"].append(sample)
        out["group_idx"].append(
            ball_query_cpu(tree, level_pts, centroids, radius, k, config.ball_query)
        )
        coarse_tree = cKDTree(centroids)
        idx, weight = three_nn_cpu(coarse_tree, m, level_pts)
        out["interp_idx"].append(idx)
        out["interp_weight"].append(weight)
        level_pts, tree = centroids, coarse_tree
    return out


def _build_torch(xyz: Tensor, config: PointNet2Config) -> Hierarchy:
    parts: dict[str, list[Tensor]] = {name: [] for name in _HIERARCHY_FIELDS}
    level_pts = xyz.float()
    for m, radius, k in zip(config.sa_points, config.sa_radii, config.sa_neighbours, strict=True):
        sample, _ = farthest_point_sample(level_pts, m).sort(dim=-1)
        centroids = index_points(level_pts, sample)
        parts["sample_idx"].append(sample)
        parts["group_idx"].append(ball_query(level_pts, centroids, radius, k, config.ball_query))
        idx, weight = three_nn(level_pts, centroids)
        parts["interp_idx"].append(idx)
        parts["interp_weight"].append(weight)
        level_pts = centroids
    return Hierarchy(**parts)


@torch.no_grad()
def build_hierarchy(
    xyz: Tensor, config: PointNet2Config | None = None, method: HierarchyMethod = "auto"
) -> Hierarchy:
    """All FPS, ball-query and 3-NN indices / weights for a batch of clouds.

    xyz: (B, N, 3) in the network frame. ``method``: "cpu" (Open3D + SciPy, one cloud at
    a time), "torch" (batched, any device) or "auto" ("cpu" for CPU tensors, "torch"
    otherwise). Returns a Hierarchy on xyz's device. No gradients.
    """
    config = PointNet2Config() if config is None else config
    _check_cloud(xyz, config)
    if method not in HIERARCHY_METHODS:
        raise ValueError(
            f"build_hierarchy method must be one of {HIERARCHY_METHODS}, got {method!r}"
        )
    if method == "auto":
        method = "cpu" if xyz.device.type == "cpu" else "torch"
    if method == "torch":
        return _build_torch(xyz, config)
    clouds = xyz.detach().to("cpu", torch.float32).numpy()
    built = [_build_one_cpu(cloud, config) for cloud in clouds]
    parts = {
        name: tuple(
            torch.from_numpy(np.stack([b[name][lv] for b in built])).to(xyz.device)
            for lv in range(config.num_levels)
        )
        for name in _HIERARCHY_FIELDS
    }
    return Hierarchy(**parts)


# --------------------------------------------------------------------------------------
# Layers
# --------------------------------------------------------------------------------------


def _norm_relu(x: Tensor, norm: nn.BatchNorm1d) -> Tensor:
    """Batch norm over the last (channel) axis of a channel-last tensor, then ReLU."""
    # In place: batch norm's backward does not need its output.
    return torch.relu_(norm(x.reshape(-1, x.shape[-1]))).view_as(x)


class _SharedMLP(nn.Module):
    """Linear -> BatchNorm -> ReLU layers on channel-last tensors (a 1x1 conv stack).

    The first Linear is not included: callers apply it (before a gather) themselves,
    then pass its output through :meth:`first_norm` and :meth:`forward`."""

    def __init__(self, first_width: int, widths: Sequence[int]) -> None:
        super().__init__()
        self.first_norm = nn.BatchNorm1d(first_width)
        self.linears = nn.ModuleList()
        self.norms = nn.ModuleList()
        prev = first_width
        for width in widths:
            self.linears.append(nn.Linear(prev, width, bias=False))
            self.norms.append(nn.BatchNorm1d(width))
            prev = width

    def forward(self, first_linear_out: Tensor) -> Tensor:
        x = _norm_relu(first_linear_out, self.first_norm)
        for linear, norm in zip(self.linears, self.norms, strict=True):
            x = _norm_relu(linear(x), norm)
        return x


class SetAbstraction(nn.Module):
    """One SSG set abstraction: group, shared MLP on (x_j - x_c, f_j), max over the group."""

    def __init__(self, in_channels: int, widths: Sequence[int]) -> None:
        super().__init__()
        self.in_channels = in_channels
        self.first = nn.Linear(3 + in_channels, widths[0], bias=False)
        self.mlp = _SharedMLP(widths[0], widths[1:])
        self.out_channels = widths[-1]

    def forward(
        self, xyz: Tensor, features: Tensor | None, centroids: Tensor, group_idx: Tensor
    ) -> Tensor:
        """xyz (B, N, 3), features (B, N, C) or None, centroids (B, M, 3),
        group_idx (B, M, k) -> (B, M, out_channels)."""
        per_point = xyz if features is None else torch.cat([xyz, features], dim=-1)
        pre = self.first(per_point)  # W [x_j, f_j] on the N points, before the gather
        centre = nn.functional.linear(centroids, self.first.weight[:, :3])  # W_x x_c
        grouped = index_points(pre, group_idx) - centre.unsqueeze(2)
        # max (with indices) rather than amax: its backward is a scatter, 3x cheaper than
        # amax's tie-splitting mask on CPU.
        return self.mlp(grouped).max(dim=2).values


class FeaturePropagation(nn.Module):
    """3-NN interpolation of coarse features, concatenated with skip features, shared MLP."""

    def __init__(self, coarse_channels: int, skip_channels: int, widths: Sequence[int]) -> None:
        super().__init__()
        self.coarse = nn.Linear(coarse_channels, widths[0], bias=False)
        self.skip = nn.Linear(skip_channels, widths[0], bias=False) if skip_channels else None
        self.mlp = _SharedMLP(widths[0], widths[1:])
        self.out_channels = widths[-1]

    def forward(self, coarse: Tensor, skip: Tensor | None, idx: Tensor, weight: Tensor) -> Tensor:
        """coarse (B, M, Cc), skip (B, N, Cs) or None, idx / weight (B, N, 3) -> (B, N, out)."""
        pre = self.coarse(coarse)  # applied on the M coarse points, before interpolating
        x = (index_points(pre, idx) * weight.unsqueeze(-1)).sum(dim=2)
        if self.skip is not None and skip is not None:
            x = x + self.skip(skip)
        return self.mlp(x)


class Backbone(nn.Module):
    """PointNet++ SSG segmentation network: (xyz, features, Hierarchy) -> (B, N, out)."""

    def __init__(self, config: PointNet2Config | None = None) -> None:
        super().__init__()
        self.config = PointNet2Config() if config is None else config
        cfg = self.config
        self.sa = nn.ModuleList()
        channels = [cfg.in_channels]
        for widths in cfg.sa_mlps:
            self.sa.append(SetAbstraction(channels[-1], widths))
            channels.append(widths[-1])
        # fp[l] produces level l's features from level l+1's; they run coarsest first, so
        # fp[L-1] reads the last set abstraction and fp[l] (l < L-1) reads fp[l+1].
        self.fp = nn.ModuleList()
        last = cfg.num_levels - 1
        for lv in range(cfg.num_levels):
            coarse = channels[-1] if lv == last else cfg.fp_mlps[lv + 1][-1]
            self.fp.append(FeaturePropagation(coarse, channels[lv], cfg.fp_mlps[lv]))
        self.head = nn.Linear(cfg.fp_mlps[0][-1], cfg.out_channels, bias=False)
        self.head_norm = nn.BatchNorm1d(cfg.out_channels)

    @property
    def out_channels(self) -> int:
        return self.config.out_channels

    def forward(self, xyz: Tensor, features: Tensor | None, hierarchy: Hierarchy) -> Tensor:
        """xyz (B, N, 3); features (B, N, in_channels) or None when in_channels is 0;
        hierarchy from ``build_hierarchy(xyz, config)``. Returns (B, N, out_channels)."""
        cfg = self.config
        if xyz.dim() != 3 or xyz.shape[-1] != 3:
            raise ValueError(f"xyz must have shape (B, N, 3), got {tuple(xyz.shape)}")
        if cfg.in_channels:
            if features is None or features.shape != (*xyz.shape[:2], cfg.in_channels):
                got = None if features is None else tuple(features.shape)
                raise ValueError(
                    f"features must have shape (B, N, {cfg.in_channels}) = "
                    f"{(*xyz.shape[:2], cfg.in_channels)}, got {got}"
                )
        else:
            features = None
        if hierarchy.batch_size != xyz.shape[0]:
            raise ValueError(
                f"the Hierarchy has batch size {hierarchy.batch_size}, xyz {xyz.shape[0]}"
            )
        if hierarchy.device != xyz.device:
            raise ValueError(
                f"the Hierarchy is on {hierarchy.device} but xyz is on {xyz.device}; "
                "use hierarchy.to(xyz.device)"
            )
        hierarchy.validate(xyz.shape[1])
        hierarchy.check_config(cfg)
        level_xyz = [xyz]
        level_feat = [features]
        for lv, layer in enumerate(self.sa):
            centroids = index_points(level_xyz[-1], hierarchy.sample_idx[lv])
            level_feat.append(
                layer(level_xyz[-1], level_feat[-1], centroids, hierarchy.group_idx[lv])
            )
            level_xyz.append(centroids)
        x = level_feat[-1]
        for lv in reversed(range(cfg.num_levels)):
            x = self.fp[lv](
                x, level_feat[lv], hierarchy.interp_idx[lv], hierarchy.interp_weight[lv]
            )
        return _norm_relu(self.head(x), self.head_norm)
