"""Scenes: layout, seeded variation within the documented bounds, feature queries."""

import math

import numpy as np
import pytest

from preafford.geometry import SCENES, TRAIN_SCENES, make_scene
from preafford.geometry.scenes import TABLE_TOP_Z


@pytest.mark.parametrize("name", SCENES)
def test_scene_has_its_features_and_a_table_at_075(name):
    s = make_scene(name, seed=3)
    kinds = sorted(f.kind for f in s.features)
    expected = ["edge", "slope", "slot", "wall"] if name == "multi" else [name]
    assert kinds == expected
    tables = [b for b in s.boxes if b.role == "table"]
    assert tables, "no table boxes"
    assert max(b.corners()[:, 2].max() for b in tables) == pytest.approx(TABLE_TOP_Z)
    assert any(b.role == "floor" for b in s.boxes)


def test_multi_combination_is_never_a_training_scene():
    train = {
        tuple(sorted(f.kind for f in make_scene(n, k).features))
        for n in TRAIN_SCENES
        for k in range(5)
    }
    assert all(len(kinds) == 1 for kinds in train)
    assert tuple(sorted(f.kind for f in make_scene("multi", 0).features)) not in train


def test_seed_varies_dimensions_and_is_deterministic():
    a, b, c = make_scene("slot", 1), make_scene("slot", 1), make_scene("slot", 2)
    assert a == b
    assert a.boxes != c.boxes


@pytest.mark.parametrize("seed", range(10))
def test_documented_bounds(seed):
    wall = make_scene("wall", seed, yaw=0).feature("wall").region
    assert 0.12 - 1e-9 <= 2 * wall.half_size[2] <= 0.20 + 1e-9
    slot = make_scene("slot", seed, yaw=0).feature("slot").region
    assert 0.15 - 1e-9 <= 2 * slot.half_size[0] <= 0.20 + 1e-9
    ramp = make_scene("slope", seed, yaw=0).feature("slope").region
    w, x, y, z = ramp.quat
    angle = 2 * math.degrees(math.asin(abs(y)))
    assert 17 - 1e-6 <= angle <= 23 + 1e-6
    # The ramp's foot is sunk slightly below the table top; its top end meets the edge.
    lowest = ramp.corners()[:, 2].min()
    assert lowest < TABLE_TOP_Z


def test_nearest_feature_direction_points_at_the_feature():
    s = make_scene("multi", 0)
    for f in s.features:
        probe = np.asarray(f.entry[:2]) - 0.1 * np.asarray(f.approach)
        near, dist, direction = s.nearest_feature(probe)
        assert near.name == f.name
        assert dist == pytest.approx(0.1, abs=1e-6)
        assert np.dot(direction, f.approach) == pytest.approx(1.0, abs=1e-6)


def test_unknown_scene_and_feature_errors():
    with pytest.raises(ValueError, match="unknown scene 'kitchen'"):
        make_scene("kitchen")
    with pytest.raises(KeyError, match="has no feature 'wall'"):
        make_scene("edge").feature("wall")
