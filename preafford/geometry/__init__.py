"""Scenes and objects declared once, as data, read by physics, camera, UI and recorder."""

from preafford.geometry.objects import (
    CATEGORIES,
    EVAL_SHAPE_OFFSET,
    SPLITS,
    ObjectSpec,
    make_object,
)
from preafford.geometry.scenes import SCENES, TRAIN_SCENES, Box, Feature, SceneSpec, make_scene

__all__ = [
    "CATEGORIES",
    "EVAL_SHAPE_OFFSET",
    "SCENES",
    "SPLITS",
    "TRAIN_SCENES",
    "Box",
    "Feature",
    "ObjectSpec",
    "SceneSpec",
    "load_object",
    "load_shapenet",
    "make_object",
    "make_scene",
]


def __getattr__(name: str):
    # Mesh loading pulls in coacd; import it only when asked for.
    if name in ("load_object", "load_shapenet"):
        from preafford.geometry import meshes

        return getattr(meshes, name)
    raise AttributeError(name)
