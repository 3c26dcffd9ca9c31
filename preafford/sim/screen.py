"""Screening a push on an observation, before it runs: what a robot can tell from its
segmented point cloud alone that a push would end unsafely (an extension, not in the
paper; off-switch ``PolicyConfig.push_screen``).

A push (eq. 1) lowers the closed, fingers-down gripper behind the contact point, slides it
horizontally until it meets the object and then ``|dx|`` further, and lifts it. Three
things seen in the points make it unsafe, and each is checked:

- ``"start_collides"``: the gripper's volume while it is lowered onto its start pose holds
  observed points (it would start inside, or land on, the scene or the object);
- ``"path_collides"``: the volume it sweeps while sliding holds observed scene points (it
  would press a wall, a ramp or a step: the collision the primitive flags);
- ``"falls"``: the object's centroid, carried ``|dx|`` along the push, lands less than
  SUPPORT_MARGIN inside the support seen around it (the 2-D convex hull of the observed
  scene points near the object's height): pushed past an edge, the object tips off.

The gripper is taken as its bounding boxes (:func:`preafford.sim.gripper.swept_hits`), and
the object is assumed to travel with the gripper after contact; both err towards calling a
push unsafe. The tables and features are never special-cased: only points are read.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from preafford.config import DEFAULT_SIM, SimConfig
from preafford.sim.gripper import swept_hits
from preafford.sim.primitives import fingers_down, push_start

#: Support for the carried object is looked for among scene points within this horizontal
#: radius (m) of where it starts or of where it is carried: farther surfaces say nothing
#: about what is under it.
SUPPORT_RADIUS = 0.40
#: Scene points count as support between this far below (m) the object's lowest observed
#: point (a slot's floor, a ramp) and SUPPORT_RISE above it; lower ones (the floor) do not.
SUPPORT_DROP = 0.20
SUPPORT_RISE = 0.02
#: A push "falls" when the carried centroid lands less than this (m) inside the seen
#: support. Calibrated on the default pipeline's 3,953 training pushes at the edge, binned
#: by how far outside the support the carried centroid landed: the share that fell rises
#: from 0.01 at -0.06..-0.04 m, 0.04 at -0.04..-0.02 and 0.12 at -0.01..0 to 0.45 at
#: 0.04..0.05, while the share of verified successes stays 0.06-0.10 from -0.06 to
#: +0.07 m. The policy maximises C1 over the pushes the screen passes, so it picks pushes
#: just inside the margin: at 0.02 they fell in 4 % of the training pushes.
SUPPORT_MARGIN = 0.02
#: Fewer support points than this (none seen near the object) is not evidence of a fall.
MIN_SUPPORT_POINTS = 8
HAZARDS = ("start_collides", "path_collides", "falls")
#: Each hazard in words (for the explorer and reports).
HAZARD_TEXT = {
    "start_collides": "the gripper would start in, or land on, what is seen",
    "path_collides": "the gripper's path runs into the scene",
    "falls": "the object would be carried past the support seen under it",
}


def beyond_support(
    scene_points: np.ndarray, bottom: float, start: np.ndarray, target: np.ndarray
) -> float:
    """How far (m) ``target`` (xy) lies outside the convex hull of the support seen around
    ``start`` and ``target`` (< 0: inside; -inf: too little support seen to tell)."""
    band = scene_points[
        (scene_points[:, 2] > bottom - SUPPORT_DROP) & (scene_points[:, 2] < bottom + SUPPORT_RISE)
    ][:, :2]
    dist = np.minimum(np.linalg.norm(band - start, axis=1), np.linalg.norm(band - target, axis=1))
    near = band[dist < SUPPORT_RADIUS]
    if len(near) < MIN_SUPPORT_POINTS:
        return -math.inf
    try:
        hull = ConvexHull(near)
    except QhullError:  # all points on a line: nothing to tell inside from outside
        return -math.inf
    # Hull facets: normal . x + offset <= 0 inside; the distance outside is the max.
    return float(np.max(hull.equations[:, :2] @ target + hull.equations[:, 2]))


def push_hazard(
    points: np.ndarray,
    is_object: np.ndarray,
    contact,
    displacement,
    cfg: SimConfig = DEFAULT_SIM,
) -> str:
    """The first hazard (one of HAZARDS) the observation shows for this push, or ""."""
    pts = np.asarray(points, np.float64)
    mask = np.asarray(is_object, bool)
    obj, scene = pts[mask], pts[~mask]
    d = np.asarray(displacement, np.float64)[:2]
    length = float(np.linalg.norm(d))
    if len(obj) == 0 or not math.isfinite(length) or length <= 0.0:
        raise ValueError("push_hazard needs object points and a finite, non-zero displacement")
    u = np.array([d[0] / length, d[1] / length, 0.0])
    c = np.asarray(contact, np.float64)
    # The primitive's own start rule, on the observed object points; the fingers' leading
    # face is then ``gap`` behind the object.
    origin, back = push_start(obj, c, u, cfg)
    gap = back - cfg.gripper.finger_width / 2
    rot = fingers_down(u).as_matrix()[None]
    org = origin[None]
    approach = cfg.push.approach_height
    if swept_hits(cfg.gripper, pts, rot, org, approach, opening=0.0)[0]:
        return "start_collides"
    slide = gap + length
    if len(scene) and swept_hits(cfg.gripper, scene, rot, org, 0.0, opening=0.0, slide=slide)[0]:
        return "path_collides"
    centre = obj[:, :2].mean(axis=0)
    target = centre + u[:2] * length
    bottom = float(obj[:, 2].min())
    if len(scene) and beyond_support(scene, bottom, centre, target) > -SUPPORT_MARGIN:
        return "falls"
    return ""
