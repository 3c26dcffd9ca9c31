"""SAPIEN 3 (PhysX CPU) simulation: fresh world per call, pure (state, action) -> outcome.

``push`` and ``grasp`` are the paper's primitives; ``pivot`` (the wall pivot) is an
extension pre-grasp primitive, reported separately.
"""

from preafford.sim.primitives import (
    Flags,
    GraspOutcome,
    PivotOutcome,
    PushOutcome,
    Trajectory,
    grasp,
    grasp_pose,
    pivot,
    place,
    push,
    surface_distance,
)
from preafford.sim.state import Grasp, ObjectState, Pivot, Push, action_from_dict, grasp_euler

__all__ = [
    "Flags",
    "Grasp",
    "GraspOutcome",
    "ObjectState",
    "Observation",
    "Pivot",
    "PivotOutcome",
    "Push",
    "PushOutcome",
    "Trajectory",
    "action_from_dict",
    "grasp",
    "grasp_euler",
    "grasp_pose",
    "observe",
    "pivot",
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
