"""PointNet++ backbone: geometry against brute force, Hierarchy I/O, equivariance, gradients."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from preafford.learning.pointnet2 import (
    Backbone,
    FeaturePropagation,
    Hierarchy,
    PointNet2Config,
    SetAbstraction,
    ball_query,
    ball_query_cpu,
    build_hierarchy,
    collate,
    farthest_point_sample,
    farthest_point_sample_cpu,
    farthest_point_sample_numpy,
    index_points,
    three_nn,
    three_nn_cpu,
)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny tensors: a second intra-op thread only adds contention on shared cores."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


#: A backbone small enough for 256-point test clouds.
TINY = PointNet2Config(
    in_channels=4,
    sa_points=(64, 16, 4),
    sa_radii=(0.15, 0.3, 0.8),
    sa_neighbours=(8, 8, 4),
    sa_mlps=((8, 16), (16, 32), (32, 32)),
    fp_mlps=((16,), (16,), (32,)),
    out_channels=160,
)


def cloud(n: int, seed: int) -> np.ndarray:
    """Random float32 points in a 0.8 x 0.8 x 0.3 m box (no distance ties)."""
    rng = np.random.default_rng(seed)
    return (rng.random((n, 3)) * [0.8, 0.8, 0.3]).astype(np.float32)


def brute_fps(points: np.ndarray, m: int, start: int) -> np.ndarray:
    """O(N^2) reference: full distance matrix, farthest from the chosen set each step."""
    pts = points.astype(np.float64)
    dist = ((pts[:, None] - pts[None]) ** 2).sum(-1)
    chosen = [start]
    for _ in range(m - 1):
        chosen.append(int(np.argmax(dist[:, chosen].min(axis=1))))
    return np.array(chosen)


def brute_ball(
    points: np.ndarray, centroids: np.ndarray, radius: float, k: int, mode: str
) -> np.ndarray:
    """Reference groups: inside (< r^2) points, nearest-first or index order, first k,
    padded with the first entry (the nearest point when nothing is inside)."""
    pts, cen = points.astype(np.float64), centroids.astype(np.float64)
    out = []
    for c in cen:
        d2 = ((pts - c) ** 2).sum(-1)
        inside = np.flatnonzero(d2 < radius * radius)
        if mode == "nearest":
            inside = inside[np.argsort(d2[inside], kind="stable")]
        group = list(inside[:k]) if len(inside) else [int(np.argmin(d2))]
        out.append(group + [group[0]] * (k - len(group)))
    return np.array(out)


def brute_three_nn(points: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.sqrt(((points[:, None].astype(np.float64) - known[None]) ** 2).sum(-1))
    idx = np.argsort(d, axis=1)[:, :3]
    recip = 1.0 / (np.take_along_axis(d, idx, 1) + 1e-8)
    return idx, recip / recip.sum(1, keepdims=True)


# ---- farthest point sampling -----------------------------------------------------------


@pytest.mark.parametrize("seed,start", [(0, 0), (1, 0), (2, 17)])
def test_fps_matches_brute_force(seed: int, start: int) -> None:
    pts = cloud(300, seed)
    ref = brute_fps(pts, 40, start)
    torch_idx = farthest_point_sample(torch.from_numpy(pts)[None], 40, start)[0].numpy()
    np.testing.assert_array_equal(torch_idx, ref)
    np.testing.assert_array_equal(farthest_point_sample_numpy(pts, 40, start), ref)
    # The Open3D sampler returns the same set, sorted ascending.
    np.testing.assert_array_equal(farthest_point_sample_cpu(pts, 40, start=start), np.sort(ref))


def test_fps_batched_rows_are_independent() -> None:
    batch = np.stack([cloud(200, 3), cloud(200, 4)])
    out = farthest_point_sample(torch.from_numpy(batch), 25)
    for b in range(2):
        np.testing.assert_array_equal(out[b].numpy(), brute_fps(batch[b], 25, 0))


def test_fps_cpu_with_duplicate_points_falls_back_to_unique_indices() -> None:
    pts = cloud(50, 5)
    pts = np.concatenate([pts, pts[:20]])  # 20 exact duplicates
    idx = farthest_point_sample_cpu(pts, 60)
    assert len(np.unique(idx)) == 60
    np.testing.assert_array_equal(idx, np.sort(farthest_point_sample_numpy(pts, 60)))


def test_fps_rejects_impossible_requests() -> None:
    with pytest.raises(ValueError, match="cannot take 20 of 10"):
        farthest_point_sample(torch.zeros(1, 10, 3), 20)


# ---- ball query ------------------------------------------------------------------------


@pytest.mark.parametrize("mode", ["nearest", "first"])
def test_ball_query_matches_brute_force(mode: str) -> None:
    pts = cloud(400, 6)
    cen = pts[brute_fps(pts, 30, 0)]
    ref = brute_ball(pts, cen, 0.12, 16, mode)
    got_torch = ball_query(
        torch.from_numpy(pts)[None], torch.from_numpy(cen)[None], 0.12, 16, mode
    )[0].numpy()
    from scipy.spatial import cKDTree

    got_cpu = ball_query_cpu(
        cKDTree(pts.astype(np.float64)),
        pts.astype(np.float64),
        cen.astype(np.float64),
        0.12,
        16,
        mode,
    )
    for got in (got_torch, got_cpu):
        assert got.shape == (30, 16)
        # Same neighbour multisets; "first" also in the same (index) order.
        np.testing.assert_array_equal(np.sort(got, 1), np.sort(ref, 1))
        if mode == "first":
            np.testing.assert_array_equal(got, ref)
        np.testing.assert_array_equal(got[:, 0], ref[:, 0])
    # Some balls are full and some padded, so both branches were exercised.
    counts = np.array([len(set(row)) for row in ref])
    assert counts.max() == 16 and counts.min() < 16


def test_ball_query_pads_with_first_neighbour() -> None:
    pts = np.array([[0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [1, 1, 1]], dtype=np.float32)
    cen = pts[[0, 3]]
    for mode in ("nearest", "first"):
        got = ball_query(torch.from_numpy(pts)[None], torch.from_numpy(cen)[None], 0.05, 6, mode)[
            0
        ].tolist()
        assert sorted(set(got[0])) == [0, 1, 2] and got[0][3:] == [got[0][0]] * 3
        assert got[1] == [3] * 6  # an isolated centroid groups itself only


# ---- 3-NN interpolation ----------------------------------------------------------------


def test_three_nn_matches_brute_force() -> None:
    pts, known = cloud(200, 7), cloud(30, 8)
    ref_idx, ref_w = brute_three_nn(pts, known)
    idx, w = three_nn(torch.from_numpy(pts)[None], torch.from_numpy(known)[None])
    np.testing.assert_array_equal(idx[0].numpy(), ref_idx)
    np.testing.assert_allclose(w[0].numpy(), ref_w, rtol=1e-4, atol=1e-6)
    from scipy.spatial import cKDTree

    cidx, cw = three_nn_cpu(cKDTree(known.astype(np.float64)), len(known), pts)
    np.testing.assert_array_equal(cidx, ref_idx)
    np.testing.assert_allclose(cw, ref_w, rtol=1e-5, atol=1e-7)


def test_three_nn_coincident_point_takes_all_the_weight() -> None:
    pts = cloud(50, 9)
    _, w = three_nn(torch.from_numpy(pts)[None], torch.from_numpy(pts[:10])[None])
    np.testing.assert_allclose(w[0, :10, 0].numpy(), 1.0, atol=1e-5)


# ---- Hierarchy -------------------------------------------------------------------------


def test_cpu_and_torch_hierarchies_agree() -> None:
    xyz = torch.from_numpy(np.stack([cloud(256, 10), cloud(256, 11)]))
    a, b = build_hierarchy(xyz, TINY, "cpu"), build_hierarchy(xyz, TINY, "torch")
    for lv in range(TINY.num_levels):
        assert torch.equal(a.sample_idx[lv], b.sample_idx[lv])
        assert torch.equal(a.group_idx[lv].sort(-1).values, b.group_idx[lv].sort(-1).values)
        assert torch.equal(a.interp_idx[lv], b.interp_idx[lv])
        torch.testing.assert_close(a.interp_weight[lv], b.interp_weight[lv], atol=1e-5, rtol=1e-4)
    assert a.level_sizes() == (256, 64, 16, 4)


def test_hierarchy_dict_round_trip_collate_and_checks() -> None:
    xyz = torch.from_numpy(np.stack([cloud(256, 12), cloud(256, 13)]))
    whole = build_hierarchy(xyz, TINY)
    back = Hierarchy.from_dict(whole.to_dict())
    parts = collate([build_hierarchy(xyz[i : i + 1], TINY) for i in range(2)])
    for h in (back, parts, whole.to("cpu"), collate([whole.item(0), whole.item(1)])):
        for name in ("sample_idx", "group_idx", "interp_idx", "interp_weight"):
            for x, y in zip(getattr(whole, name), getattr(h, name), strict=True):
                assert x.dtype == y.dtype and torch.equal(x, y)
    with pytest.raises(ValueError, match="built for 256 points but the cloud has 300"):
        whole.validate(300)
    broken = whole.to_dict()
    del broken["group_idx.1"]
    with pytest.raises(ValueError, match=r"missing \['group_idx.1'\]"):
        Hierarchy.from_dict(broken)
    other = build_hierarchy(torch.from_numpy(cloud(300, 14))[None], TINY)
    with pytest.raises(ValueError, match="equal level sizes"):
        collate([whole, other])


def test_build_hierarchy_rejects_too_few_points() -> None:
    with pytest.raises(ValueError, match="first level samples 64"):
        build_hierarchy(torch.rand(1, 50, 3), TINY)


def test_config_validation_messages() -> None:
    with pytest.raises(ValueError, match="strictly decreasing"):
        PointNet2Config(sa_points=(128, 256, 32, 8))
    with pytest.raises(ValueError, match="sa_radii has 2 entries"):
        PointNet2Config(sa_radii=(0.1, 0.2))
    with pytest.raises(ValueError, match="ball_query must be one of"):
        PointNet2Config(ball_query="random")
    assert PointNet2Config.from_dict(PointNet2Config.paper().to_dict()) == PointNet2Config.paper()


# ---- Backbone --------------------------------------------------------------------------


def _inputs(n: int, seed: int, batch: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    xyz = torch.from_numpy(np.stack([cloud(n, seed + b) for b in range(batch)]))
    gen = torch.Generator().manual_seed(seed)
    return xyz, torch.rand(batch, n, 4, generator=gen)


def test_backbone_output_shape_for_both_configs() -> None:
    torch.manual_seed(0)
    xyz, feats = _inputs(256, 20, batch=2)
    out = Backbone(TINY).eval()(xyz, feats, build_hierarchy(xyz, TINY))
    assert out.shape == (2, 256, 160)
    xyz, feats = _inputs(1100, 21)
    for cfg in (PointNet2Config.small(), PointNet2Config.paper()):
        with torch.no_grad():
            out = Backbone(cfg).eval()(xyz, feats, build_hierarchy(xyz, cfg))
        assert out.shape == (1, 1100, 160)
    with pytest.raises(ValueError, match="features must have shape"):
        Backbone(TINY)(xyz, feats[..., :3], build_hierarchy(xyz, TINY))


def test_hierarchy_from_another_config_is_rejected() -> None:
    xyz, feats = _inputs(600, 22)
    with pytest.raises(ValueError, match="rebuild it"):
        Backbone(PointNet2Config.small())(xyz, feats, build_hierarchy(xyz, TINY))
    assert PointNet2Config.small().geometry == PointNet2Config(sa_mlps=((8,),) * 4).geometry
    assert PointNet2Config.small().geometry != PointNet2Config.paper().geometry


@pytest.mark.parametrize("method", ["cpu", "torch"])
def test_features_are_permutation_equivariant(method: str) -> None:
    torch.manual_seed(0)
    net = Backbone(TINY).eval()
    xyz, feats = _inputs(256, 30)
    perm = torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.randperm(255)])  # 0 first
    with torch.no_grad():
        out = net(xyz, feats, build_hierarchy(xyz, TINY, method))
        out_p = net(xyz[:, perm], feats[:, perm], build_hierarchy(xyz[:, perm], TINY, method))
    torch.testing.assert_close(out_p, out[:, perm], atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(out_p.amax(1), out.amax(1), atol=1e-5, rtol=1e-4)
    assert out.std() > 0  # not trivially constant


def test_layers_match_the_naive_gather_then_mlp_formulation() -> None:
    """The first layers run before the gather / interpolation; that must be exact."""
    torch.manual_seed(0)
    xyz, feats = _inputs(128, 50, batch=2)
    h = build_hierarchy(xyz, TINY)
    centroids = index_points(xyz, h.sample_idx[0])
    sa = SetAbstraction(4, (8, 16)).eval()
    grouped = torch.cat(
        [
            index_points(xyz, h.group_idx[0]) - centroids.unsqueeze(2),
            index_points(feats, h.group_idx[0]),
        ],
        -1,
    )
    with torch.no_grad():
        naive = sa.mlp(sa.first(grouped)).amax(2)
        torch.testing.assert_close(sa(xyz, feats, centroids, h.group_idx[0]), naive)
        fp = FeaturePropagation(16, 4, (8,)).eval()
        coarse = torch.randn(2, centroids.shape[1], 16)
        w = h.interp_weight[0].unsqueeze(-1)
        interpolated = (index_points(coarse, h.interp_idx[0]) * w).sum(2)
        naive = fp.mlp(fp.coarse(interpolated) + fp.skip(feats))
        torch.testing.assert_close(fp(coarse, feats, h.interp_idx[0], h.interp_weight[0]), naive)


def test_gradient_reaches_every_parameter() -> None:
    torch.manual_seed(0)
    net = Backbone(TINY).train()
    xyz, feats = _inputs(256, 40, batch=2)
    out = net(xyz, feats, build_hierarchy(xyz, TINY))
    (out * torch.randn_like(out)).sum().backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_index_points_gathers_per_batch_item() -> None:
    values = torch.arange(24.0).view(2, 4, 3)
    idx = torch.tensor([[3, 0], [1, 1]])
    assert torch.equal(
        index_points(values, idx), torch.stack([values[0, [3, 0]], values[1, [1, 1]]])
    )
