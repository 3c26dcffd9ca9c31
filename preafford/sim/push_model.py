"""Where a push carries an object, predicted from its observed points alone: quasi-static
planar pushing (an extension, not in the paper; the screen's turn check,
``PolicyConfig.turn_fall_margin``).

The push screen's other checks carry the object's points straight along the push. A push
off the object's centre also turns it, and the turn shortens how far its centroid goes
and moves it sideways. This model follows the object as the push primitive moves it:

- the object presses on its support over its footprint (the observed points' horizontal
  cells, FOOTPRINT_CELL wide), each cell with the weight of a solid column up to its
  observed top (:func:`columns`), so its friction is an ellipsoidal limit surface with
  ``c = m_max / f_max`` the cells' weighted mean distance from their weighted centroid,
  :func:`mass_centre`, about which it turns (Lee & Cutkosky 1991; Lynch, Maekawa & Tanie
  1992);
- the closed fingers' leading face (``2 * finger_thickness`` wide across the push) and the
  palm's (``palm_size[1]`` wide, ``(palm_size[0] - finger_width) / 2`` ahead of it; for a
  narrow push ``finger_width`` and ``palm_size[0]`` wide, the palm ``palm_size[1] / 2 -
  finger_thickness`` ahead) meet
  the first footprint cell whose observed top reaches above their lower edge, with
  Coulomb friction FACE_FRICTION; after that first touch the face moves ``|dx|`` on, as
  the primitive does;
- each MODEL_STEP of that travel the contact point sticks to the face if the force the
  limit surface asks for lies inside the friction cone, and slides along the face at the
  cone's edge otherwise; the contact is re-chosen every step (the first cell met), so a
  flat side that turns onto the face is pushed straight on, as a line contact is.

On the default pipeline's collected pushes (the observation before the push against the
true motion): of 672 that moved the object and kept it on the table, the centroid of the
observed points was carried to 0.024 m (median; mean 0.039) of where they went, against
0.052 m (mean 0.073) carried straight, the turn to 9.9 degrees (median) of a median true
turn of 22 (2026-12-25; with uniform pressure 0.023 m and 9 degrees); of 2,741 at the
edge, the centre of mass (:func:`mass_centre`) to 0.026 m of the true one (mean 0.037),
against 0.030 m (0.040) with the points' mean and uniform pressure and 0.055 m carried
straight. Only points are read; nothing about the object's mesh, mass or friction is
known.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from preafford.config import DEFAULT_SIM, SimConfig
from preafford.sim.primitives import push_lead, push_start

#: The footprint is read on a horizontal grid of this cell (m): every cell that holds an
#: observed point presses on the support by its column's height, however densely the
#: camera saw it.
FOOTPRINT_CELL = 0.005
#: A footprint cell's solid column is at least this tall (m), so that a cell seen only at
#: the object's lowest height (a thin object's top face) still weighs.
MIN_COLUMN = 0.001
#: The face's travel is followed in steps of this (m); 0.002 gave the same errors.
MODEL_STEP = 0.004
#: Coulomb friction between the finger face and the object: PhysX averages the pads' 1.0
#: with an object's (0.5 for the shipped categories). The measured errors were the same
#: at 0.4.
FACE_FRICTION = 0.75
#: The model gives up after this many steps (a safeguard; a 0.5 m push takes 125).
MAX_STEPS = 1000


@dataclass(frozen=True)
class PushMotion:
    """The planar rigid motion the model predicts for one push: a turn about the footprint
    centroid ``centre`` (xy, m), then a shift (xy, m)."""

    turn: float  # rad, anticlockwise seen from above
    shift: np.ndarray
    centre: np.ndarray

    def apply(self, xy: np.ndarray) -> np.ndarray:
        """Points (N, 2) carried by the motion."""
        rel = np.asarray(xy, np.float64) - self.centre
        return rel @ _turning(self.turn) + self.centre + self.shift


def _turning(turn: float) -> np.ndarray:
    """The matrix that turns row vectors (N, 2) anticlockwise by ``turn`` (rad): x @ R^T."""
    c, s = math.cos(turn), math.sin(turn)
    return np.array([[c, s], [-s, c]])


def footprint(obj_points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The observed points' footprint: one point per FOOTPRINT_CELL grid cell (the first
    in it, xy) and the highest observed height in the cell."""
    keys = np.floor(obj_points[:, :2] / FOOTPRINT_CELL).astype(np.int64)
    keys -= keys.min(axis=0)
    # One integer per cell, in the row order of the (x, y) pairs: np.unique over rows
    # (axis=0) gives the same cells ~8x slower, and the screen reads them for every push.
    flat = keys[:, 0] * (int(keys[:, 1].max()) + 1) + keys[:, 1]
    _, first, inverse = np.unique(flat, return_index=True, return_inverse=True)
    top = np.full(len(first), -np.inf)
    np.maximum.at(top, inverse, obj_points[:, 2])
    return obj_points[first, :2], top


def columns(obj_points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The footprint (:func:`footprint`) with each cell's weight: the height of a solid
    column from the lowest observed point up to the cell's top (at least MIN_COLUMN), the
    object's mass above the cell if it were solid and of one density."""
    xy, top = footprint(obj_points)
    return xy, top, np.maximum(top - float(obj_points[:, 2].min()), MIN_COLUMN)


def mass_centre(obj_points: np.ndarray) -> np.ndarray:
    """Where the object's centre of mass lies (xy), estimated from its observed points
    (N, 3): the centroid of :func:`columns` weighted by their heights. The points' own
    mean lies where the camera saw the object densely: for the shipped caps, on the side
    facing the camera, 37 mm from the true centre (median) against 15 mm for this; for the
    flat categories 4-14 mm against 3-8 mm (the default pipeline's collected pushes,
    2026-12-25)."""
    xy, _, weight = columns(np.asarray(obj_points, np.float64))
    return weight @ xy / weight.sum()


def push_motion(
    obj_points: np.ndarray,
    contact,
    displacement,
    cfg: SimConfig = DEFAULT_SIM,
    narrow: bool = False,
) -> PushMotion:
    """The motion a push (``contact``, ``displacement``; eq. 1) gives the object whose
    observed points are ``obj_points`` (N, 3), by the quasi-static model of the module
    docstring (``narrow``: a narrow push, :class:`preafford.sim.state.Push`). The identity
    when no part of the object lies in the face's way."""
    pts = np.asarray(obj_points, np.float64)
    d = np.asarray(displacement, np.float64)[:2]
    length = float(np.linalg.norm(d))
    if len(pts) == 0 or not math.isfinite(length) or length <= 0.0:
        raise ValueError("push_motion needs object points and a finite, non-zero displacement")
    u = d / length
    t = np.array([-u[1], u[0]])
    c = np.asarray(contact, np.float64)
    origin, _ = push_start(pts, c, np.array([*u, 0.0]), cfg, narrow)
    g = cfg.gripper
    tip = origin[2] - g.tip_z  # the fingertips' height
    xy, top, weight = columns(pts)
    weight = weight / weight.sum()
    centre = weight @ xy
    rel = xy - centre
    # A footprint of one cell turns like a disc of that cell's size.
    c2 = max(float(weight @ np.linalg.norm(rel, axis=1)), FOOTPRINT_CELL / 2) ** 2
    # Which cells each part of the pusher can meet (their tops above its lower edge), how
    # far across the push line it reaches, and how far ahead of the finger face it leads.
    fingers = top > tip
    palm = top > tip + g.finger_length
    lead = push_lead(cfg, narrow)
    half_fingers = g.finger_width / 2 if narrow else g.finger_thickness
    half_palm = g.palm_size[0 if narrow else 1] / 2
    palm_lead = g.palm_size[1 if narrow else 0] / 2 - lead
    line = float(c[:2] @ t)
    pos, turn, face, end = centre.copy(), 0.0, -math.inf, math.inf
    for _ in range(MAX_STEPS):
        if face >= end - 1e-9:
            break
        r = rel @ _turning(turn)
        q = pos + r
        across = np.abs(q @ t - line)
        along = q @ u
        # Where the finger face stands when each cell meets the pusher (inf: it never
        # does); the palm leads the fingers, so it meets a tall cell first.
        reach = np.where(fingers & (across <= half_fingers), along, np.inf)
        reach = np.minimum(reach, np.where(palm & (across <= half_palm), along - palm_lead, np.inf))
        if not np.isfinite(reach).any():
            break  # nothing in the pusher's way: it passes the object
        k = int(np.argmin(reach))
        if not math.isfinite(end):  # the first touch: then |dx| on, as the primitive does
            face, end = reach[k], reach[k] + length
        if face < reach[k] - 1e-9:  # the face has lost the object: catch up with it
            face = min(reach[k], end)
            continue
        step = min(MODEL_STEP, end - face)
        rx, ry = r[k]
        vx, vy = u * step
        den = c2 + rx * rx + ry * ry
        # Sticking contact: the contact point moves with the face (Lynch et al. 1992).
        v = np.array(
            [((c2 + rx * rx) * vx + rx * ry * vy) / den, ((c2 + ry * ry) * vy + rx * ry * vx) / den]
        )
        if abs(v @ t) > FACE_FRICTION * (v @ u):
            # Sliding: the force at the friction cone's edge, scaled to the face's step.
            force = u + math.copysign(FACE_FRICTION, v @ t) * t
            spin = (rx * force[1] - ry * force[0]) / c2
            normal = (force + spin * np.array([-ry, rx])) @ u
            scale = step / normal if normal > 1e-12 else 0.0
            v, omega = force * scale, spin * scale
        else:
            omega = (rx * v[1] - ry * v[0]) / c2
        pos, turn, face = pos + v, turn + omega, face + step
    return PushMotion(turn, pos - centre, centre)
