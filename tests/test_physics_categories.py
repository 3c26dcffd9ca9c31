"""The phenomenon itself: hard-to-grasp categories lying in the open cannot be grasped,
easy-to-grasp ones can. Grasps are drawn exactly as the data collection draws them."""

from dataclasses import replace

import numpy as np
import pytest

from preafford.geometry import SPLITS, make_object, make_scene
from preafford.learning.collect import CollectConfig, sample_training_grasps
from preafford.sim import grasp, observe, place

SHAPES = (0, 2, 4, 6, 8)
GRASPS_PER_SHAPE = 50
HARD = SPLITS["hard"]["train"] + SPLITS["hard"]["test"]
EASY = SPLITS["easy"]["train"] + SPLITS["easy"]["test"]


@pytest.fixture(scope="module")
def open_table():
    """A table with nothing near the object: dropped within 5 cm of the table centre."""
    scene = make_scene("edge", seed=0)
    return replace(scene, free_area=((0.0, 0.0), (0.05, 0.05), 0.0))


def best_of_sampled(scene, obj, seed: int, n: int) -> tuple[int, int]:
    """(successes, tried) of n collection-mixture grasps on the object dropped in the open."""
    state = place(scene, obj, seed=seed)
    cfg = CollectConfig(kind="grasp")
    rng = np.random.default_rng(seed)
    obs = observe(scene, obj, state, seed=seed)
    drawn = sample_training_grasps(scene, obj, state, obs, rng, cfg, n)
    return sum(grasp(scene, obj, state, action).success for _, _, action in drawn), n


@pytest.mark.slow
@pytest.mark.parametrize("category", HARD)
def test_hard_category_flat_in_the_open_is_ungraspable(open_table, category):
    shapes_graspable = 0
    for shape in SHAPES:
        wins, _ = best_of_sampled(open_table, make_object(category, shape), shape, GRASPS_PER_SHAPE)
        shapes_graspable += wins > 0
    # >= 90 % of shapes fail every one of the sampled grasps.
    assert shapes_graspable <= int(0.1 * len(SHAPES)), f"{shapes_graspable} shapes were graspable"


@pytest.mark.slow
@pytest.mark.parametrize("category", EASY)
def test_easy_category_is_graspable_directly(open_table, category):
    graspable = sum(
        best_of_sampled(open_table, make_object(category, shape), shape, GRASPS_PER_SHAPE)[0] > 0
        for shape in SHAPES
    )
    assert graspable >= 0.8 * len(SHAPES)
