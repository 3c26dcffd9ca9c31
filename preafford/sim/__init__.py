"""SAPIEN 3 (PhysX CPU) simulation: fresh world per call, pure (state, action) -> outcome."""

from preafford.sim.primitives import (
    Flags,
    GraspOutcome,
    PushOutcome,
    Trajectory,
    grasp,
    grasp_pose,
    place,
    push,
    surface_distance,
)
from preafford.sim.state import Grasp, ObjectState, Push, action_from_dict, grasp_euler

__all__ = [
    "Flags",
    "Grasp",
    "GraspOutcome",
    "ObjectState",
    "Observation",
    "Push",
    "PushOutcome",
    "Trajectory",
    "action_from_dict",
    "grasp",
    "grasp_euler",
    "grasp_pose",
    "observe",
    "place",
    "push",
    "surface_distance",
]


def __getattr__(name: str):
    # The camera pulls in Open3D; import it on first use.
    if name in ("observe", "Observation"):
        from preafford.sim import camera

        return getattr(camera, name)
    raise AttributeError(name)
