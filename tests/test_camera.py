"""The virtual RGB-D camera: exact labels, surfaces, frames, determinism, errors."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import open3d as o3d
import pytest
import trimesh

from preafford.geometry.objects import object_from_parts
from preafford.geometry.scenes import make_scene, quat_to_matrix
from preafford.sim.camera import (
    CameraConfig,
    Observation,
    from_network_frame,
    network_frame,
    observe,
    to_network_frame,
)
from preafford.sim.state import ObjectState

TABLET = object_from_parts(
    [trimesh.creation.box((0.25, 0.17, 0.008))],
    category="tablet",
    name="t",
    density=1400,
    hard=True,
)
PHONE = object_from_parts(
    [trimesh.creation.box((0.07, 0.14, 0.008))], category="phone", name="p", density=1400, hard=True
)
ON_TABLE = ObjectState((0.1, 0.0, 0.75 + 0.004))
NOISELESS = CameraConfig(depth_noise_std=0.0)


@pytest.fixture(scope="module")
def edge():
    return make_scene("edge", 0)


@pytest.fixture(scope="module")
def obs(edge):
    return observe(edge, TABLET, ON_TABLE, 3)


def _world_mesh(obj, state) -> trimesh.Trimesh:
    m = obj.trimesh()
    t = np.eye(4)
    t[:3, :3] = quat_to_matrix(state.quat)
    t[:3, 3] = state.position
    m.apply_transform(t)
    return m


def _box_surface_distance(box, points: np.ndarray) -> np.ndarray:
    """Distance from each point to the surface of a box (inside or outside)."""
    local = (np.asarray(points, dtype=float) - np.asarray(box.center)) @ box.rotation()
    q = np.abs(local) - np.asarray(box.half_size)
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=1)
    inside = np.minimum(q.max(axis=1), 0.0)
    return np.abs(outside + inside)


def test_exact_count_and_dtypes(obs):
    n = CameraConfig().n_points
    assert obs.points.shape == (n, 3) and obs.points.dtype == np.float32
    assert obs.normals.shape == (n, 3) and obs.normals.dtype == np.float32
    assert obs.colors.shape == (n, 3) and obs.colors.dtype == np.float32
    assert obs.is_object.shape == (n,) and obs.is_object.dtype == np.bool_
    assert obs.camera_position.shape == (3,) and obs.camera_target.shape == (3,)
    assert len(obs.intrinsics) == 6 and obs.intrinsics.width == 448
    assert obs.seed == 3
    assert np.all((obs.colors >= 0) & (obs.colors <= 1))
    small = observe(make_scene("wall", 1), TABLET, ON_TABLE, 0, config=CameraConfig(n_points=777))
    assert small.points.shape == (777, 3) and small.is_object.shape == (777,)


def test_same_seed_is_bit_identical_and_seeds_differ(edge):
    a = observe(edge, TABLET, ON_TABLE, 5)
    b = observe(edge, TABLET, ON_TABLE, 5)
    for key, value in a.to_dict().items():
        assert np.array_equal(value, b.to_dict()[key]), key
    c = observe(edge, TABLET, ON_TABLE, 6)
    assert np.linalg.norm(a.camera_position - c.camera_position) > 1e-3
    assert not np.array_equal(a.points, c.points)


def test_object_share_and_object_points_first(edge):
    for seed in range(4):
        o = observe(edge, TABLET, ON_TABLE, seed)
        assert o.object_share >= 0.5
        k = int(o.is_object.sum())
        assert np.all(o.is_object[:k]) and not np.any(o.is_object[k:])
        assert np.array_equal(o.object_indices, np.arange(k))
    o = observe(edge, TABLET, ON_TABLE, 0, config=CameraConfig(min_object_share=0.8))
    assert o.object_share >= 0.8


def test_small_object_is_supersampled_without_duplicates(edge):
    o = observe(edge, PHONE, ON_TABLE, 2, config=NOISELESS)
    assert o.object_share >= 0.5
    assert o.supersample[1] > o.supersample[0]
    assert len(np.unique(o.points, axis=0)) == o.n_points


@pytest.mark.parametrize(
    ("scene_name", "position", "quat"),
    [
        ("edge", (0.1, 0.0, 0.754), (1.0, 0.0, 0.0, 0.0)),
        ("wall", (-0.1, 0.05, 0.754), (math.cos(0.4), 0.0, 0.0, math.sin(0.4))),
        ("slope", (-0.15, 0.0, 0.754), (1.0, 0.0, 0.0, 0.0)),
        ("slot", (-0.1, 0.0, 0.754), (1.0, 0.0, 0.0, 0.0)),
    ],
)
def test_points_lie_on_the_surfaces_they_are_labelled_with(scene_name, position, quat):
    scene = make_scene(scene_name, 1, yaw=0.0)
    state = ObjectState(position, quat)
    o = observe(scene, TABLET, state, 1, config=NOISELESS)
    _, dist, _ = trimesh.proximity.closest_point(_world_mesh(TABLET, state), o.object_points)
    assert dist.max() < 0.002
    env = ~o.is_object
    assert env.sum() > 0
    assert np.all(o.box_index[o.is_object] == -1) and np.all(o.box_index[env] >= 0)
    for i in np.unique(o.box_index[env]):
        sel = o.box_index == i
        assert _box_surface_distance(scene.boxes[i], o.points[sel]).max() < 0.002, scene.boxes[i]
    # Environment points are not on the object (labels are exact, not a proximity guess).
    _, env_dist, _ = trimesh.proximity.closest_point(_world_mesh(TABLET, state), o.points[env])
    assert np.median(env_dist) > 0.005


def test_normals_unit_and_facing_the_camera(obs):
    assert np.allclose(np.linalg.norm(obs.normals, axis=1), 1.0, atol=1e-5)
    to_cam = obs.camera_position - obs.points.astype(np.float64)
    assert np.all(np.einsum("ij,ij->i", obs.normals.astype(np.float64), to_cam) > 0)
    # The tablet lies flat: its visible normals point up (top face) or sideways (8 mm rim).
    nz = obs.normals[obs.is_object, 2]
    assert np.mean(nz > 0.999) > 0.8
    assert np.all((nz > 0.999) | (np.abs(nz) < 1e-3))


def test_viewpoint_within_configured_ranges(edge):
    cfg = CameraConfig()
    for seed in range(6):
        o = observe(edge, TABLET, ON_TABLE, seed)
        offset = o.camera_position - o.camera_target
        d = np.linalg.norm(offset)
        assert 3.0 <= d <= 5.0
        elevation = math.degrees(math.asin(offset[2] / d))
        assert 35.0 - 1e-9 <= elevation <= 65.0 + 1e-9
        assert np.all(np.abs(o.camera_target - ON_TABLE.position) <= cfg.look_at_jitter + 1e-12)
        # The optical axis points at the target.
        forward = o.camera_rotation[:, 2]
        assert np.allclose(forward, -offset / d)


def test_points_within_crop_region_and_image(obs):
    centre = np.asarray(ON_TABLE.position)
    p = obs.points.astype(np.float64)
    assert obs.crop_radius == pytest.approx(0.4)
    horizontal = np.hypot(p[:, 0] - centre[0], p[:, 1] - centre[1])
    tol = 0.01  # depth noise is 1 mm
    assert horizontal.max() <= obs.crop_radius + tol
    assert np.all((p[:, 2] >= obs.crop_z[0] - tol) & (p[:, 2] <= obs.crop_z[1] + tol))
    assert obs.crop_z[0] == pytest.approx(0.75 - 0.15) and obs.crop_z[1] == pytest.approx(1.0)
    uvz = obs.project(p)
    k = obs.intrinsics
    assert np.all((uvz[:, 0] >= 0) & (uvz[:, 0] <= k.width) & (uvz[:, 1] >= 0))
    assert np.all((uvz[:, 1] <= k.height) & (uvz[:, 2] > 0))


def test_network_frame(obs):
    origin = network_frame(obs)
    centroid = obs.object_points.astype(np.float64).mean(axis=0)
    assert origin[:2] == pytest.approx(centroid[:2])
    assert origin[2] == pytest.approx(0.75)
    # The visible top face of the tablet is centred on the object.
    assert np.allclose(origin[:2], ON_TABLE.position[:2], atol=0.01)
    local = to_network_frame(obs.points, origin)
    assert local.dtype == np.float32
    assert np.allclose(local[obs.is_object, :2].mean(axis=0), 0.0, atol=1e-4)
    assert np.allclose(from_network_frame(local, origin), obs.points, atol=1e-5)


def test_moving_the_object_moves_its_points(edge):
    a = observe(edge, TABLET, ON_TABLE, 4)
    moved = ObjectState((0.2, 0.0, 0.754))
    b = observe(edge, TABLET, moved, 4)
    shift = b.object_points.mean(axis=0) - a.object_points.mean(axis=0)
    assert shift == pytest.approx([0.1, 0.0, 0.0], abs=0.005)


def test_crop_window_equals_full_image_render(edge):
    """Casting through the crop window only gives exactly the hits of the full image."""
    cfg = CameraConfig(
        width=160, height=160, crop_rays=1, min_object_share=0.0, n_points=40_000,
        depth_noise_std=0.0,
    )  # fmt: skip
    o = observe(edge, TABLET, ON_TABLE, 7, config=cfg)
    assert o.supersample == (1, 1)
    # Reference: every pixel of the full image, then the crop.
    rc = o3d.t.geometry.RaycastingScene()
    faces = np.array(
        [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]], dtype=np.uint32,
    )  # fmt: skip
    for box in edge.boxes:
        rc.add_triangles(o3d.core.Tensor(box.corners().astype(np.float32)), o3d.core.Tensor(faces))
    world = _world_mesh(TABLET, ON_TABLE)
    rc.add_triangles(
        o3d.core.Tensor(np.asarray(world.vertices, np.float32)),
        o3d.core.Tensor(np.asarray(world.faces, np.uint32)),
    )
    k = o.intrinsics
    u, v = np.meshgrid(np.arange(k.width) + 0.5, np.arange(k.height) + 0.5)
    cam = np.stack([(u - k.cx) / k.fx, (v - k.cy) / k.fy, np.ones_like(u)], -1).reshape(-1, 3)
    dirs = cam @ o.camera_rotation.T
    rays = np.concatenate([np.broadcast_to(o.camera_position, dirs.shape), dirs], 1)
    t = rc.cast_rays(o3d.core.Tensor(rays.astype(np.float32)))["t_hit"].numpy().astype(float)
    hit = np.isfinite(t)
    p = o.camera_position + dirs[hit] * t[hit, None]
    c = o.crop_center
    keep = (np.hypot(p[:, 0] - c[0], p[:, 1] - c[1]) <= o.crop_radius) & (
        (p[:, 2] >= o.crop_z[0]) & (p[:, 2] <= o.crop_z[1])
    )
    reference = np.unique(p[keep].astype(np.float32), axis=0)
    assert 0 < len(reference) < cfg.n_points
    got = np.unique(o.points, axis=0)
    assert len(got) == len(reference)
    assert np.abs(got - reference).max() < 1e-5


def test_depth_noise_moves_points_along_rays(edge):
    clean = observe(edge, TABLET, ON_TABLE, 2, config=NOISELESS)
    noisy = observe(edge, TABLET, ON_TABLE, 2, config=CameraConfig(depth_noise_std=0.01))
    delta = noisy.points.astype(np.float64) - clean.points
    ray = clean.points - clean.camera_position
    ray /= np.linalg.norm(ray, axis=1, keepdims=True)
    along = np.einsum("ij,ij->i", delta, ray)
    assert np.allclose(np.linalg.norm(delta, axis=1), np.abs(along), atol=1e-4)
    assert 0.008 < along.std() < 0.013


def test_colors_are_shaded_albedo(obs):
    ratio = obs.colors[obs.is_object] / np.asarray(TABLET.color, dtype=np.float32)
    assert np.allclose(ratio, ratio[:, :1], atol=1e-4)
    assert 0.3 <= ratio.min() and ratio.max() <= 1.0 + 1e-6


def test_save_load_round_trip(obs, tmp_path):
    path = tmp_path / "obs.npz"
    obs.save(path)
    back = Observation.load(path)
    for key, value in obs.to_dict().items():
        assert np.array_equal(value, back.to_dict()[key]), key
    assert back.intrinsics == obs.intrinsics and back.crop_z == obs.crop_z
    again = Observation.from_dict(obs.to_dict())
    assert np.array_equal(again.points, obs.points)


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"distance_range": (5.0, 3.0)}, "distance_range"),
        ({"distance_range": (0.0, 3.0)}, "distance_range"),
        ({"elevation_range_deg": (35.0, 90.0)}, "elevation_range_deg"),
        ({"vfov_deg": 0.0}, "vfov_deg"),
        ({"width": 0}, "width"),
        ({"n_points": 0}, "n_points"),
        ({"n_points": 10.5}, "n_points"),
        ({"crop_radius": -0.1}, "crop_radius"),
        ({"min_object_share": 1.5}, "min_object_share"),
        ({"depth_noise_std": -0.001}, "depth_noise_std"),
        ({"look_at_jitter": 0.5}, "look_at_jitter"),
        ({"max_rays": 100}, "max_rays"),
        ({"max_view_attempts": 0}, "max_view_attempts"),
        ({"light_direction": (0.0, 0.0, 0.0)}, "light_direction"),
    ],
)
def test_invalid_config_raises_helpful_error(kwargs, field):
    with pytest.raises(ValueError, match=f"CameraConfig.{field} must"):
        CameraConfig(**kwargs)


def test_config_is_a_documented_dataclass():
    names = {f.name for f in dataclasses.fields(CameraConfig)}
    assert {"distance_range", "vfov_deg", "n_points", "min_object_share", "crop_radius"} <= names
    assert CameraConfig().intrinsics.fy == pytest.approx(224 / math.tan(math.radians(17.5)))


def test_bad_seed_raises(edge):
    with pytest.raises(ValueError, match="seed"):
        observe(edge, TABLET, ON_TABLE, -1)


def test_object_far_from_the_table_raises(edge):
    with pytest.raises(ValueError, match="outside the observed region.*near the table"):
        observe(edge, TABLET, ObjectState((2.5, 0.0, 0.754)), 0)
    with pytest.raises(ValueError, match="outside the observed region"):
        observe(edge, TABLET, ObjectState((0.1, 0.0, 0.02)), 0)  # fallen to the floor


def test_hidden_object_raises_not_visible(edge):
    inside_table = ObjectState((0.1, 0.0, 0.725))  # within the table top slab
    with pytest.raises(ValueError, match="not visible from the sampled viewpoint.*another seed"):
        observe(edge, TABLET, inside_table, 0)


def test_partly_occluded_viewpoints_are_redrawn():
    """Behind a wall the object hides from some viewpoints; observe() redraws them."""
    scene = make_scene("wall", 0, yaw=0.0)
    wall = next(b for b in scene.boxes if b.role == "wall")
    x = wall.center[0] + wall.half_size[0] + 0.03  # just behind the wall, lower than it
    low = object_from_parts(
        [trimesh.creation.box((0.04, 0.3, 0.03))], category="block", name="b", density=500,
        hard=False,
    )  # fmt: skip
    state = ObjectState((x, 0.0, 0.75 + 0.015))
    cfg = CameraConfig(elevation_range_deg=(35.0, 40.0))
    attempts = []
    for seed in range(12):
        try:
            attempts.append(observe(scene, low, state, seed, config=cfg).view_attempt)
        except ValueError as exc:
            assert "not visible" in str(exc)
            attempts.append(cfg.max_view_attempts)
    assert max(attempts) > 0  # some first viewpoints were hidden and redrawn
    assert min(attempts) < cfg.max_view_attempts  # and the redraw found a view
