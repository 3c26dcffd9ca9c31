"""Plain-data states and actions: what goes into and comes out of the simulator.

``Push`` and ``Grasp`` are the paper's actions (eqs. 1 and 2); ``Pivot`` is an extension
pre-grasp action (the wall pivot, not in the paper; see ``preafford.sim.primitives.pivot``).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

#: Direction vectors shorter than this count as zero (no direction).
MIN_DIRECTION_NORM = 1e-9


def finite_vector(values, n: int, what: str) -> np.ndarray:
    """``values`` as a float64 array of exactly ``n`` finite numbers, or a ValueError
    that names ``what`` and says what is wrong."""
    try:
        arr = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be {n} numbers, got {values!r}") from exc
    if arr.shape != (n,):
        raise ValueError(f"{what} must be {n} numbers, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what} must be finite numbers, got {arr.tolist()}")
    return arr


def _vec(values, n: int, what: str) -> tuple[float, ...]:
    return tuple(float(v) for v in finite_vector(values, n, what))


@dataclass(frozen=True)
class ObjectState:
    """The object's pose in the world (it is at rest between actions).

    ``quat`` is (w, x, y, z), SAPIEN's order.
    """

    position: Vec3
    quat: Quat = (1.0, 0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _vec(self.position, 3, "position"))
        q = np.asarray(_vec(self.quat, 4, "quat"))
        n = float(np.linalg.norm(q))
        if n < 1e-6:
            raise ValueError("quat must be a non-zero quaternion")
        object.__setattr__(self, "quat", tuple(float(v) for v in q / n))

    def to_dict(self) -> dict:
        return {"position": list(self.position), "quat": list(self.quat)}

    @classmethod
    def from_dict(cls, d: dict) -> ObjectState:
        return cls(tuple(d["position"]), tuple(d["quat"]))


@dataclass(frozen=True)
class Push:
    """Pre-grasp push, eq. (1): contact point p1 (world, m) and horizontal displacement (m).

    ``narrow`` (an extension, not in the paper) turns the gripper a quarter turn about the
    vertical, its closing axis along the push: the leading finger's ``finger_width`` and
    the palm's ``palm_size[0]`` side then face the object (0.02 and 0.06 m across the push
    instead of the closed pair's 0.04 and the palm's 0.20), so a push can run along a wall
    or beside a slope (``PolicyConfig.narrow_pushes``)."""

    contact: Vec3
    displacement: tuple[float, float]
    narrow: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "contact", _vec(self.contact, 3, "push contact"))
        object.__setattr__(self, "displacement", _vec(self.displacement, 2, "push displacement"))
        if not isinstance(self.narrow, bool | np.bool_):
            raise ValueError(f"push narrow must be True or False, got {self.narrow!r}")
        object.__setattr__(self, "narrow", bool(self.narrow))

    @property
    def length(self) -> float:
        return math.hypot(*self.displacement)

    def to_dict(self) -> dict:
        return {
            "type": "push",
            "contact": list(self.contact),
            "displacement": list(self.displacement),
            "narrow": self.narrow,
        }


@dataclass(frozen=True)
class Grasp:
    """Grasp, eq. (2): contact point p2 (world, m) and gripper orientation.

    ``euler`` are extrinsic xyz angles in radians (scipy ``from_euler("xyz", ...)``) of the
    gripper frame: origin between the fingertips, +z approach (palm -> fingertips), +-y the
    closing direction. A top-down grasp is ``(pi, 0, yaw)``.
    """

    contact: Vec3
    euler: Vec3

    def __post_init__(self) -> None:
        object.__setattr__(self, "contact", _vec(self.contact, 3, "grasp contact"))
        object.__setattr__(self, "euler", _vec(self.euler, 3, "grasp euler"))

    def to_dict(self) -> dict:
        return {"type": "grasp", **{k: list(v) for k, v in asdict(self).items()}}


@dataclass(frozen=True)
class Pivot:
    """Wall pivot, an extension pre-grasp action (not in the paper).

    ``contact`` (world, m) is a point on the object's end face away from the wall: the
    fingertips press there, at its height. ``direction`` is the horizontal way the end is
    pushed and lifted over, towards the wall; it is normalised on creation (it must be
    finite and non-zero).
    """

    contact: Vec3
    direction: tuple[float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "contact", _vec(self.contact, 3, "pivot contact"))
        d = finite_vector(self.direction, 2, "pivot direction")
        n = float(np.linalg.norm(d))
        if n < MIN_DIRECTION_NORM:
            raise ValueError(
                f"pivot direction must be a non-zero horizontal vector, got {d.tolist()}"
            )
        object.__setattr__(self, "direction", tuple(float(v) for v in d / n))

    def to_dict(self) -> dict:
        return {"type": "pivot", **{k: list(v) for k, v in asdict(self).items()}}

    @classmethod
    def from_dict(cls, d: dict) -> Pivot:
        return cls(tuple(d["contact"]), tuple(d["direction"]))


def action_from_dict(d: dict) -> Push | Grasp | Pivot:
    if d.get("type") == "push":
        return Push(tuple(d["contact"]), tuple(d["displacement"]), d.get("narrow", False))
    if d.get("type") == "grasp":
        return Grasp(tuple(d["contact"]), tuple(d["euler"]))
    if d.get("type") == "pivot":
        return Pivot.from_dict(d)
    raise ValueError(f"unknown action record {d!r}")


def grasp_euler(approach, closing) -> Vec3:
    """Euler angles (extrinsic xyz, rad) of a gripper frame with the given approach (+z)
    and closing (+y) directions; ``closing`` is made orthogonal to ``approach``."""
    from scipy.spatial.transform import Rotation

    z = _unit(np.asarray(approach, dtype=float), "approach")
    y = np.asarray(closing, dtype=float)
    y = _unit(y - z * float(y @ z), "closing (must not be parallel to approach)")
    x = np.cross(y, z)
    return euler_of(Rotation.from_matrix(np.stack([x, y, z], axis=1)))


def euler_of(rot) -> Vec3:
    """Extrinsic xyz Euler angles (rad) of a scipy Rotation, the interface convention."""
    with warnings.catch_warnings():
        # At gimbal lock scipy warns but still returns angles of the same rotation.
        warnings.simplefilter("ignore", UserWarning)
        return tuple(float(v) for v in rot.as_euler("xyz"))


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"{what} direction must be a non-zero finite vector")
    return v / n
