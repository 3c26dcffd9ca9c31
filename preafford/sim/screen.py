"""Screening actions on an observation, before they run: what a robot can tell from its
segmented point cloud alone that a push would end unsafely (an extension, not in the
paper; off-switch ``PolicyConfig.push_screen``), and which grasps would sweep the open
gripper through what is seen (:func:`grasp_hits`, ``PolicyConfig.collision_check``).

A push (eq. 1) lowers the closed, fingers-down gripper behind the contact point, slides it
horizontally until it meets the object and then ``|dx|`` further, and lifts it. Five
things seen in the points make it unsafe, and each is checked:

- ``"start_collides"``: the gripper's volume while it is lowered onto its start pose holds
  observed points (it would start inside, or land on, the scene or the object);
- ``"path_collides"``: the volume it sweeps while sliding holds observed scene points (it
  would press a wall, a ramp or a step: the collision the primitive flags);
- ``"falls"``: the object's centre of mass (estimated from its observed points,
  :func:`preafford.sim.push_model.mass_centre`), carried ``|dx|`` along the push, lands
  less than SUPPORT_MARGIN inside the support seen around it (the 2-D convex hull of the
  observed scene points near the object's height, holding a disc of that radius around
  where the centre rests: it rests there, on support the object hides): pushed past an
  edge, the object tips off. With a ``turn_margin`` the centre is also carried by
  the quasi-static push model (:mod:`preafford.sim.push_model`), which turns the object
  as well: an off-centre push along an edge carries it sideways, over the edge.
- ``"drops"`` (``drop_check``): a pit is seen beside the object (scene points more than
  LEVEL_DROP but less than SUPPORT_DROP below its lowest point: a slot's floor and
  walls, not the floor past a table's edge), and on the way the carried centroid comes
  within DROP_MARGIN of where the carried object leaves the support at its own level
  (:func:`drop_beyond`): an object shorter than a slot is wide drops in, where no grasp
  reaches it. The convex hull of ``"falls"`` spans a slot from lip to lip, so it cannot
  see this; an object long enough to bridge the slot keeps support on both lips.
- ``"jams"`` (``jam_check``): on the way, the carried object first meets seen scene
  points more than RIDE_STEP above its lowest point (:func:`jam_shift`): a wall's face,
  not a ramp's foot, which it rides up. The gripper then presses it against what it
  met, and a flat object so pressed is stuck: it does not tip up (README, Scenes), and
  every later push starts in or runs into the wall. With a ``jam_margin`` a push that
  ends the object nearer a wall face than that, in any direction, is a jam too
  (:func:`wall_clearance`: a glancing push slides it along the wall into contact).

:func:`stranded` asks the same of a state rather than a push: whether any of a fixed set
of probe pushes is clear, i.e. whether the loop could push the object on from there (the
relay's ``RelayConfig.strand_check``).

The gripper is taken as its bounding boxes (:func:`preafford.sim.gripper.swept_hits`), and
the object is assumed to travel with the gripper after contact; both err towards calling a
push unsafe. What is seen of the scene is taken as solid down to the fingertips' height (a
height field, as a tabletop scene is): the foot of a wall behind a lying object, or the
ramp under a push up a slope, is hidden from the camera by the object itself. Against
scene points the boxes are also grown by CLEARANCE across the approach. The two rules cut
the unsafe endings of the shipped model's 270 Table II episodes (README, Evaluation) from
60 (23 of them pushes at the wall the screen had passed) to 25. The tables and features
are never special-cased: only points are read.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import minimum_filter
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.transform import Rotation

from preafford.config import DEFAULT_SIM, GripperConfig, SimConfig
from preafford.sim.gripper import swept_columns, swept_hits
from preafford.sim.primitives import pivot_start, push_lead, push_pose, push_start
from preafford.sim.push_model import mass_centre, push_motion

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
#: The drop check's margin (m): the carried centroid must stay this far short of where the
#: carried object leaves the support at its own level (:func:`drop_beyond`). Wider than
#: the fall margin: the level reading under the object is only as fine as the seen points
#: (~0.02 m), and the policy, maximising C1 over what the screen passes, picked pushes
#: that the replay found 0.020-0.029 m short of the lip and that tipped the object into
#: the slot. Chosen on Ours' episodes of two validation seeds no reported table uses
#: (README, Evaluation: 132 successes of 270 at 0.04 against 128 at 0.02).
DROP_MARGIN = 0.04
#: Fewer support points than this (none seen near the object) is not evidence of a fall.
MIN_SUPPORT_POINTS = 8
#: Grid cell (m) of the object's solid columns in the grasp check (:func:`object_columns`):
#: half a finger's width, so every finger sweeping through the object meets one.
OBJECT_COLUMN_CELL = 0.01
#: Object columns shorter than this (m) are left out of the grasp check: a thin part's
#: column is its seen surface, already checked.
MIN_OBJECT_COLUMN = 0.01
#: Points farther than this (m) from a grasp's contact are not collision-checked: the open
#: gripper swept back along its approach from the pre-grasp pose reaches < 0.22 m from it.
GRASP_CHECK_RADIUS = 0.25
#: :func:`grasp_hits` first meets every this-many-th point, then all of them only for the
#: grasps still free: the same verdict in about half the time (most grasps at a flat
#: object run into the table, and a few of its points show it).
COARSE_STRIDE = 8
#: Scene points are copied this far apart (m) down their columns (see the module
#: docstring): finer than the gripper's thinnest part, the 0.02 m finger.
SOLID_STEP = 0.01
#: The gripper's boxes are grown by this (m) across its approach against scene points: an
#: environment surface in the crop holds a point every ~0.02 m, so a palm end grazing a
#: wall's top edge (measured: 119 N on the wall, the edge within 2 mm of the palm) lay
#: between them.
CLEARANCE = 0.02
#: Horizontal reach (m) of the gripper around its origin: only scene points this close to
#: a push's start or sliding path can be hit.
PUSH_REACH = 0.15 + CLEARANCE
#: Scene points more than this (m) below the object's lowest observed point are not
#: support at its level (a slot's floor 0.10-0.14 m down, its walls): a flat object
#: resting on the table is at most ~0.01 m above the surface seen around it.
LEVEL_DROP = 0.03
#: The drop check follows the carried object every DROP_STEP (m) along the push, on at
#: most about DROP_POINTS of its observed points (its outline is what matters).
DROP_STEP = 0.02
DROP_POINTS = 256
#: ... in this many horizontal directions (a slot's lip may lie at any angle to the push).
DROP_AXES = 16
#: With the camera's position known, a carried point is over empty space where the camera
#: saw the scene behind it (:func:`seen_through`): every observed scene point within
#: SEE_THROUGH_RADIUS (m) of the ray from the camera through it lies more than
#: SEE_THROUGH_DEPTH (m) farther along that ray. The radius is about 1.5 times the spacing
#: of the observed points (at 0.015 m, 6 of 15 rays through a slot's far half met none in
#: a replayed view); one table point near the ray is enough to read it as not seen
#: through. The depth is past the ~0.035 m a ray 0.025 m from a point runs on before it
#: meets a table seen at 35 degrees, and short of a slot's 0.10 m.
SEE_THROUGH_RADIUS = 0.025
SEE_THROUGH_DEPTH = 0.04
#: Up to this many scene points near each ray are compared (the nearest to it).
SEE_THROUGH_NEIGHBOURS = 8
#: With the camera known, a carried point is held only where the support also reaches
#: this far (m) behind it along the push: the top of a far lip's face, seen behind the
#: slot, reads as level, and a front end arriving over it is held only once it is on it.
DROP_BITE = DROP_STEP
#: Scene points up to this (m) above the object's lowest point are met and ridden over (a
#: ramp's foot, sunk into the table, rises from 0 here); a face the object first meets
#: higher than this stops it (a wall).
RIDE_STEP = 0.03
#: The carried object meets a scene point within this (m) of one of its own points,
#: about the spacing of the observed points.
MEET_RADIUS = 0.015
#: ... when it lies within this cosine of the push's direction (45 degrees): an object
#: slides along a wall it meets at a glancing angle.
AHEAD_COS = math.cos(math.pi / 4)
#: The look-ahead's probe pushes (:func:`probe_pushes`): directions evenly spread about
#: the vertical, and lengths (m), a short nudge and one of a typical P1 push.
PROBE_DIRECTIONS = 16
PROBE_LENGTHS = (0.06, 0.15)
HAZARDS = ("start_collides", "path_collides", "falls", "drops", "jams")
#: The hazards of the gripper's own approach (the rest are where the object goes).
APPROACH_HAZARDS = HAZARDS[:2]
#: Each hazard in words (for the explorer and reports).
HAZARD_TEXT = {
    "start_collides": "the gripper would start in, or land on, what is seen",
    "path_collides": "the gripper's path runs into the scene",
    "falls": "the object would be carried past the support seen under it",
    "drops": "the object would be carried off its level into a pit seen beside it",
    "jams": "the object would be pressed against a wall seen in its way",
}


def near_path(points: np.ndarray, origin: np.ndarray, u: np.ndarray, slide: float) -> np.ndarray:
    """The ``points`` within PUSH_REACH (horizontally) of the segment a push's gripper
    origin slides along: from ``origin`` ``slide`` metres along the unit vector ``u``."""
    rel = points[:, :2] - origin[:2]
    along = np.clip(rel @ u[:2], 0.0, slide)
    return points[np.linalg.norm(rel - along[:, None] * u[:2], axis=1) < PUSH_REACH]


def solid_below(points: np.ndarray, floor: float, step: float = SOLID_STEP) -> np.ndarray:
    """``points`` (N, 3) and, under each one above ``floor``, copies every ``step`` down to
    it: the seen surface taken as the top of solid matter (see the module docstring)."""
    tall = points[points[:, 2] > floor]
    if not len(tall):
        return points
    n = np.ceil((tall[:, 2] - floor) / step).astype(np.int64)
    copies = np.repeat(tall, n, axis=0)
    # 1..n_i steps down under point i
    k = np.arange(len(copies)) - np.repeat(np.cumsum(n) - n, n) + 1
    copies[:, 2] = np.maximum(copies[:, 2] - k * step, floor)
    return np.vstack([points, copies])


def beyond_support(
    scene_points: np.ndarray,
    bottom: float,
    start: np.ndarray,
    target: np.ndarray,
    margin: float = 0.0,
) -> float:
    """How far (m) ``target`` (xy) lies outside the convex hull of the support seen around
    ``start`` and ``target`` (< 0: inside; -inf: too little support seen to tell).

    ``start`` is where the object's centre rests, so the support reaches at least
    ``margin`` around it (the hull holds a disc of that radius there): an object that
    overhangs an edge hides the table under it, and without the disc its resting pose
    can read outside the seen support, which made every push from it a fall."""
    band = scene_points[
        (scene_points[:, 2] > bottom - SUPPORT_DROP) & (scene_points[:, 2] < bottom + SUPPORT_RISE)
    ][:, :2]
    dist = np.minimum(np.linalg.norm(band - start, axis=1), np.linalg.norm(band - target, axis=1))
    near = band[dist < SUPPORT_RADIUS]
    if len(near) < MIN_SUPPORT_POINTS:
        return -math.inf
    if margin > 0.0:  # an octagon around the disc: its sides ``margin`` from ``start``
        turns = np.arange(8) * (math.pi / 4)
        ring = margin / math.cos(math.pi / 8) * np.stack([np.cos(turns), np.sin(turns)], 1)
        near = np.vstack([near, start + ring])
    try:
        hull = ConvexHull(near)
    except QhullError:  # all points on a line: nothing to tell inside from outside
        return -math.inf
    # Hull facets: normal . x + offset <= 0 inside; the distance outside is the max.
    return float(np.max(hull.equations[:, :2] @ target + hull.equations[:, 2]))


def _carry_steps(obj_points: np.ndarray, length: float) -> tuple[np.ndarray, np.ndarray]:
    """The object's outline (about DROP_POINTS of its observed points, xy) and the shifts
    (m, every DROP_STEP from 0 to ``length``) at which the drop and jam checks follow it."""
    outline = obj_points[:: max(1, len(obj_points) // DROP_POINTS), :2]
    return outline, np.linspace(0.0, length, max(2, math.ceil(length / DROP_STEP) + 1))


def seen_through(scene_points: np.ndarray, camera: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Whether the camera at ``camera`` saw the scene behind each ``query`` point (M, 3):
    the scene points near the ray through it (within SEE_THROUGH_RADIUS of it) all lie
    more than SEE_THROUGH_DEPTH beyond it, so the point is empty space. False where no
    scene point is seen near the ray (the object hides it, or it is outside the crop):
    nothing to tell."""
    camera = np.asarray(camera, float)
    rays = scene_points - camera
    depth = np.linalg.norm(rays, axis=1)
    to_query = np.asarray(query, float) - camera
    q_depth = np.linalg.norm(to_query, axis=1)
    # Unit directions: their chord distance is the angle, radius / depth across the ray.
    tree = cKDTree(rays / depth[:, None])
    angle = SEE_THROUGH_RADIUS / q_depth
    dist, idx = tree.query(
        to_query / q_depth[:, None],
        k=min(SEE_THROUGH_NEIGHBOURS, len(scene_points)),
        distance_upper_bound=float(angle.max()),
    )
    dist, idx = dist.reshape(len(query), -1), idx.reshape(len(query), -1)
    near = dist <= angle[:, None]
    # A missing neighbour has index len(depth): it reads the appended inf.
    front = np.where(near, np.append(depth, np.inf)[idx], np.inf)
    return near.any(axis=1) & (front.min(axis=1) > q_depth + SEE_THROUGH_DEPTH)


def drop_beyond(
    scene_points: np.ndarray,
    obj_points: np.ndarray,
    u: np.ndarray,
    length: float,
    margin: float = DROP_MARGIN,
    camera: np.ndarray | None = None,
) -> float:
    """How far (m) the object's centroid, carried along the unit vector ``u`` (xy) up to
    ``length``, comes past the support at the object's level, at worst along the way
    (< 0: always that far short of it; -inf: no pit seen near the path, or nothing to
    tell). In each of DROP_AXES horizontal directions (one along ``u``) in which part
    of the carried object reaches past the carried points held by support, the centroid
    must stay short of the farthest held one; where the object ends on support, its own
    outline is no limit. Along the way, because an object too short to reach a slot's far
    lip before its centroid passes the near one tips in on the way. The ground under the
    object is hidden by it, so each carried point takes the level of the nearest seen
    scene point; where that reading puts the resting centroid less than ``margin`` short
    of the support, the support reaches at least that much farther under the object
    (it rests there), and every carried pose is read with that correction: the resting
    pose itself then reads exactly ``margin`` short, and only a push that carries the
    centroid farther out along that axis comes closer. Without it, every push of an
    object resting near a slot's lip, away from the slot too, read as a drop.

    With ``camera`` (the observing camera's position), a carried point the camera saw
    the scene behind (:func:`seen_through`) is not held whatever its nearest scene point
    is: a slot's lip hides the part of its floor next to it, and the nearest-point reading
    carried the lip's level some 0.06 m out over the slot, so a push whose centroid
    passed the lip there read as supported and dropped the object in."""
    bottom = float(obj_points[:, 2].min())
    centre = obj_points[:, :2].mean(axis=0)
    reach = SUPPORT_RADIUS + length
    near = scene_points[
        (np.linalg.norm(scene_points[:, :2] - centre, axis=1) < reach)
        & (scene_points[:, 2] > bottom - SUPPORT_DROP)  # the floor past an edge: "falls"
    ]
    level = near[:, 2] >= bottom - LEVEL_DROP
    if level.all() or level.sum() < MIN_SUPPORT_POINTS:
        return -math.inf
    outline, shifts = _carry_steps(obj_points, length)
    carried = outline[None] - centre + shifts[:, None, None] * u[:2]  # about the start centre
    ground = cKDTree(near[:, :2] - centre)
    held = level[ground.query(carried.reshape(-1, 2))[1]]
    if camera is not None:
        # Held where the camera did not see through the point, nor DROP_BITE behind it.
        flat = carried.reshape(-1, 2) + centre
        behind = flat - DROP_BITE * u[:2]
        points = np.column_stack([np.vstack([flat, behind]), np.full(2 * len(flat), bottom)])
        through = seen_through(scene_points, camera, points).reshape(2, -1)
        back = level[ground.query(behind - centre)[1]]
        held &= ~through[0] & ~through[1] & back
    held = held.reshape(carried.shape[:2])
    turn = math.atan2(u[1], u[0]) + np.arange(DROP_AXES) * (2 * math.pi / DROP_AXES)
    axes = np.stack([np.cos(turn), np.sin(turn)], axis=1)  # the first along u
    worst = -math.inf
    # Where the reading puts the resting centroid less than ``margin`` short of the
    # support, the hidden support reaches at least that much farther: read every pose
    # with that correction.
    at_rest = np.zeros(len(axes))
    for k, shift in enumerate(shifts):
        if held[k].all():
            continue
        if not held[k].any():  # at rest: the reading is wrong here; later: it drops
            return -math.inf if k == 0 else math.inf
        reach_all = (carried[k] @ axes.T).max(axis=0)  # the object's extent per axis
        reach_held = (carried[k][held[k]] @ axes.T).max(axis=0)  # the support's
        past = reach_all > reach_held + DROP_STEP  # the object reaches past its support
        beyond = axes @ (u[:2] * shift) - reach_held
        if k == 0:
            at_rest = np.maximum(beyond + margin, 0.0)
        if past.any():
            worst = max(worst, float(np.max((beyond - at_rest)[past])))
    return worst


def _above(
    scene_points: np.ndarray, obj_points: np.ndarray, rise: float
) -> tuple[float, np.ndarray]:
    """The object's lowest observed height and the scene points more than ``rise`` (m)
    above it."""
    bottom = float(obj_points[:, 2].min())
    return bottom, scene_points[scene_points[:, 2] > bottom + rise]


def jam_shift(
    scene_points: np.ndarray, obj_points: np.ndarray, u: np.ndarray, length: float
) -> float:
    """How far (m) the object, carried along the unit vector ``u`` (xy), travels before it
    first meets seen scene points above its level ahead of it and within the band its
    outline sweeps, if what it meets first rises more than RIDE_STEP above its lowest
    point (a wall); inf when it meets nothing or only what it rides up (a ramp's foot)
    within ``length``."""
    bottom, above = _above(scene_points, obj_points, SUPPORT_RISE)
    if not len(above):
        return math.inf
    outline, shifts = _carry_steps(obj_points, length)
    tree = cKDTree(above[:, :2])
    # The band the object sweeps across the push: a wall beside it, parallel to the push,
    # lies outside it however close the object lies to it.
    across = np.array([-u[1], u[0]])
    side = outline @ across
    lo, hi = float(side.min()), float(side.max())
    for shift in shifts:
        carried = outline + u[:2] * shift
        met = tree.query_ball_point(carried, MEET_RADIUS)
        own = np.repeat(np.arange(len(carried)), [len(m) for m in met])
        if not len(own):
            continue
        hit = np.concatenate([np.asarray(m, dtype=np.int64) for m in met])
        # Only what lies ahead stops the object: a wall it already touches behind it, or
        # slides along beside it, does not.
        gap = above[hit, :2] - carried[own]
        band = above[hit, :2] @ across
        hit = hit[
            (gap @ u[:2] > AHEAD_COS * np.linalg.norm(gap, axis=1)) & (band >= lo) & (band <= hi)
        ]
        if len(hit):
            return float(shift) if above[hit, 2].max() > bottom + RIDE_STEP else math.inf
    return math.inf


def wall_clearance(
    scene_points: np.ndarray, obj_points: np.ndarray, u: np.ndarray, length: float
) -> float:
    """How close (m, horizontally) the object, carried ``length`` along the unit vector
    ``u`` (xy), ends to seen scene points more than RIDE_STEP above its lowest point (a
    wall's face, in any direction: a push at a glancing angle slides it along the wall
    into contact, which :func:`jam_shift` lets pass); inf when the push does not bring it
    closer to them than it was (a push away from a wall, or along one it already
    touches) or none are seen."""
    _, high = _above(scene_points, obj_points, RIDE_STEP)
    if not len(high):
        return math.inf
    outline, _ = _carry_steps(obj_points, length)
    tree = cKDTree(high[:, :2])
    before = float(tree.query(outline)[0].min())
    after = float(tree.query(outline + u[:2] * length)[0].min())
    return after if after < before else math.inf


def _approach_hazard(
    obj: np.ndarray,
    scene: np.ndarray,
    origin: np.ndarray,
    u: np.ndarray,
    approach: float,
    slide: float,
    cfg: SimConfig,
    narrow: bool = False,
) -> str:
    """ "start_collides", "path_collides" or "" for the closed, fingers-down gripper
    lowered ``approach`` onto ``origin`` and slid ``slide`` along ``u`` (a push's and a
    pivot's approach; ``narrow``: turned as for a narrow push, :func:`push_pose`): object
    points are checked without clearance (the fingers start only a start gap behind the
    object), scene points, read as a height field, with it."""
    rot = push_pose(u, narrow).as_matrix()[None]
    org = origin[None]
    solid = solid_below(near_path(scene, origin, u, slide), origin[2] - cfg.gripper.tip_z)
    if (
        swept_hits(cfg.gripper, obj, rot, org, approach, opening=0.0)[0]
        or swept_hits(cfg.gripper, solid, rot, org, approach, opening=0.0, clearance=CLEARANCE)[0]
    ):
        return "start_collides"
    slid = swept_hits(
        cfg.gripper,
        solid,
        rot,
        org,
        0.0,
        opening=0.0,
        slide=slide,
        clearance=CLEARANCE,
        slide_axis=1 if narrow else 0,
    )
    return "path_collides" if slid[0] else ""


def _parse(points, is_object, contact, vector, what: str):
    """(object points, scene points, contact, horizontal unit vector u (3,), |vector|) of
    one screened action; ValueError without object points or for a zero or non-finite
    ``vector``."""
    pts = np.asarray(points, np.float64)
    mask = np.asarray(is_object, bool)
    obj, scene = pts[mask], pts[~mask]
    d = np.asarray(vector, np.float64)[:2]
    length = float(np.linalg.norm(d))
    if len(obj) == 0 or not math.isfinite(length) or length <= 0.0:
        raise ValueError(f"{what}_hazard needs object points and a finite, non-zero {_NOUN[what]}")
    u = np.array([d[0] / length, d[1] / length, 0.0])
    return obj, scene, np.asarray(contact, np.float64), u, length


#: What each screened action's vector is called in error messages.
_NOUN = {"push": "displacement", "pivot": "direction"}


def pivot_hazard(
    points: np.ndarray,
    is_object: np.ndarray,
    contact,
    direction,
    cfg: SimConfig = DEFAULT_SIM,
) -> str:
    """The first approach hazard ("start_collides", "path_collides") the observation shows
    for a wall pivot (preafford.sim.primitives.pivot: lowered behind the object on the
    line through ``contact`` along ``direction``, fingertips at the contact's height
    clamped into the object's observed height, then moved until they touch), or "".
    The lift itself is not screened: it turns the object up against what is ahead."""
    obj, scene, c, u, _ = _parse(points, is_object, contact, direction, "pivot")
    # The primitive's own start rule, on the observed object points.
    origin, _ = pivot_start(obj, c, u[:2], cfg)
    vc = cfg.pivot
    return _approach_hazard(obj, scene, origin, u, vc.approach_height, vc.start_gap, cfg)


def push_hazard(
    points: np.ndarray,
    is_object: np.ndarray,
    contact,
    displacement,
    cfg: SimConfig = DEFAULT_SIM,
    support_margin: float = SUPPORT_MARGIN,
    drop_check: bool = True,
    jam_check: bool = True,
    drop_margin: float = DROP_MARGIN,
    camera: np.ndarray | None = None,
    jam_margin: float = 0.0,
    support_margin_growth: float = 0.0,
    turn_margin: float | None = None,
    narrow: bool = False,
) -> str:
    """The first hazard (one of HAZARDS) the observation shows for this push (``narrow``:
    a narrow push, see :class:`preafford.sim.state.Push`), or "";
    ``support_margin`` (m) is how far inside the seen support the carried centre of mass
    (:func:`preafford.sim.push_model.mass_centre`) must land (see SUPPORT_MARGIN), plus
    ``support_margin_growth`` (m per m) times the push's length (a longer push turns the
    object further from where its centre is carried), ``drop_margin`` (m) how far short
    of a pit's lip it must stay (DROP_MARGIN), ``jam_margin`` (m) how far from a wall's
    face the carried object must end when the push brings it closer
    (:func:`wall_clearance`; 0: it may end touching it); ``drop_check`` / ``jam_check``
    False skip ``"drops"`` / ``"jams"``; ``camera`` (the observing camera's position) lets
    the drop check tell empty space the camera saw through from hidden support
    (:func:`drop_beyond`). With ``turn_margin`` (m) a push also "falls" when the centre of
    mass carried by the quasi-static push model
    (:func:`preafford.sim.push_model.push_motion`: turned as well as shifted) lands less
    than that inside the seen support."""
    obj, scene, c, u, length = _parse(points, is_object, contact, displacement, "push")
    # The primitive's own start rule, on the observed object points; the fingers' leading
    # face is then ``gap`` behind the object.
    origin, back = push_start(obj, c, u, cfg, narrow)
    gap = back - push_lead(cfg, narrow)
    hazard = _approach_hazard(
        obj, scene, origin, u, cfg.push.approach_height, gap + length, cfg, narrow
    )
    if hazard:
        return hazard
    centre = mass_centre(obj)
    target = centre + u[:2] * length
    bottom = float(obj[:, 2].min())
    margin = support_margin + support_margin_growth * length
    if len(scene) and beyond_support(scene, bottom, centre, target, margin) > -margin:
        return "falls"
    if turn_margin is not None and len(scene):
        (turned,) = push_motion(obj, c, displacement, cfg, narrow=narrow).apply(centre[None])
        if beyond_support(scene, bottom, centre, turned, turn_margin) > -turn_margin:
            return "falls"
    if drop_check and len(scene):
        if drop_beyond(scene, obj, u, length, drop_margin, camera) > -drop_margin:
            return "drops"
    if jam_check and len(scene):
        if jam_shift(scene, obj, u, length) < length:
            return "jams"
        if jam_margin > 0.0 and wall_clearance(scene, obj, u, length) < jam_margin:
            return "jams"
    return ""


def probe_pushes(obj_points: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """(contact, displacement) pairs that probe whether any push can move the object: every
    one of PROBE_DIRECTIONS evenly spread directions at each of PROBE_LENGTHS, at the
    object point nearest its centroid and at the points nearest a third of the way to
    either end of its longest horizontal axis. The directions alternate between opposite
    sides (0, 202.5, 45, 247.5 degrees, ...), so that a state with room on any side meets
    a clear probe early."""
    xy = obj_points[:, :2]
    centre = xy.mean(axis=0)
    rel = xy - centre
    # The longest horizontal axis: the principal direction of the observed points.
    _, _, vt = np.linalg.svd(rel, full_matrices=False)
    axis = vt[0]
    reach = float(np.max(np.abs(rel @ axis)))
    anchors = [centre, centre + axis * reach / 3, centre - axis * reach / 3]
    contacts = [obj_points[int(np.argmin(np.linalg.norm(xy - a, axis=1)))] for a in anchors]
    half = PROBE_DIRECTIONS // 2
    probes = []
    for j in range(PROBE_DIRECTIONS):
        k = (j + half * (j % 2)) % PROBE_DIRECTIONS  # 0, 8+1, 2, 8+3, ...: alternating sides
        turn = k * (2 * math.pi / PROBE_DIRECTIONS)
        u = np.array([math.cos(turn), math.sin(turn)])
        for length in PROBE_LENGTHS:
            probes.extend((c, u * length) for c in contacts)
    return probes


def stranded(
    points: np.ndarray,
    is_object: np.ndarray,
    support_margin: float = SUPPORT_MARGIN,
    drop_margin: float = DROP_MARGIN,
) -> bool:
    """Whether the observation shows the object stuck: none of its :func:`probe_pushes`
    is clear of every hazard (screened as the closed loop screens, at these margins).
    Pressed against a wall or sunk in a slot, an object is where the loop can push no
    more, and its grasp there seldom lifts it (README, Evaluation)."""
    pts = np.asarray(points, np.float64)
    mask = np.asarray(is_object, bool)
    if not mask.any():
        raise ValueError("stranded needs object points")
    return not any(
        not push_hazard(pts, mask, c, d, support_margin=support_margin, drop_margin=drop_margin)
        for c, d in probe_pushes(pts[mask])
    )


def object_columns(obj_points: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The seen object as solid columns: one under the highest point (C, 3) of each
    OBJECT_COLUMN_CELL grid cell it was seen in, and where each ends (C,): the lowest
    observed object point in the cells within ``radius`` (m). A floor for the
    whole object would stand the raised end of a tilted object, or a part overhanging
    an edge, on a column through the air under it."""
    pts = np.asarray(obj_points, np.float64)
    if not len(pts):
        return np.zeros((0, 3)), np.zeros(0)
    cell = OBJECT_COLUMN_CELL
    keys = np.floor(pts[:, :2] / cell).astype(np.int64)
    keys -= keys.min(axis=0)
    shape = tuple(keys.max(axis=0) + 1)
    low = np.full(shape, np.inf)
    np.minimum.at(low, (keys[:, 0], keys[:, 1]), pts[:, 2])
    # The lowest point of the cells whose centres lie within ``radius``: a disc filter.
    r = int(radius // cell)
    di, dj = np.mgrid[-r : r + 1, -r : r + 1]
    disc = di**2 + dj**2 <= (radius / cell) ** 2
    floor = minimum_filter(low, footprint=disc, mode="constant", cval=np.inf)
    # Each cell's highest point stands for it (the last of its cell in height order).
    flat = keys[:, 0] * shape[1] + keys[:, 1]
    order = np.lexsort((pts[:, 2], flat))
    cells = flat[order]
    last = order[np.r_[cells[1:] != cells[:-1], True]]
    bottoms = floor[keys[last, 0], keys[last, 1]]
    # A shorter column is the seen surface itself, which the check already reads.
    tall = pts[last, 2] - bottoms > MIN_OBJECT_COLUMN
    return pts[last[tall]], bottoms[tall]


def grasp_hits(
    points: np.ndarray,
    contacts: np.ndarray,
    euler: np.ndarray,
    cfg: SimConfig = DEFAULT_SIM,
    is_object: np.ndarray | None = None,
    object_floor_radius: float | None = None,
) -> np.ndarray:
    """Observed points (N, 3) in the volume the open gripper sweeps approaching each grasp:
    ``contacts`` (K,) point indices, ``euler`` (K, m, 3) xyz Euler angles in the points'
    frame (any frame that keeps the vertical: a turn about it and a shift are fine) ->
    (K, m) booleans, True where the grasp starts in, or runs into, what is seen.

    With ``is_object`` (N,) the scene points are also checked against the rest of the
    approach: the primitive drives the gripper on ``dive`` beyond the contact unless its
    contact guard stops it, and a palm or finger stopped on the table, a wall or a slot's
    lip leaves the pads short of the material. Against that longer sweep each seen scene
    point is read as the top of a solid column (a height field, as the push screen reads
    the scene; :func:`preafford.sim.gripper.swept_columns`), so a finger under a seen
    surface counts too. Measured on collected grasp trials (README, Inference).

    With ``object_floor_radius`` (m; needs ``is_object``) the seen object is read as
    solid too (:func:`object_columns`), against the same sweep as its surface points: the
    camera does not see the object's far faces, and a finger swept into one shoves a
    light object out of the grasp."""
    pts = np.asarray(points, np.float64)
    e = np.asarray(euler, np.float64)
    k, m = e.shape[:2]
    rot = Rotation.from_euler("xyz", e.reshape(-1, 3)).as_matrix().reshape(k, m, 3, 3)
    idx = np.asarray(contacts, np.int64)
    free = np.ones((k, m), bool)
    back, dive = cfg.grasp.pregrasp_distance, cfg.grasp.dive
    tops = tree = None
    if is_object is not None and k:
        tops = pts[~np.asarray(is_object, bool)]
        tree = cKDTree(tops) if len(tops) else None
    body = floors = None
    if object_floor_radius is not None and is_object is not None and k:
        body, floors = object_columns(pts[np.asarray(is_object, bool)], object_floor_radius)
    for j, i in enumerate(idx):
        near = pts[np.linalg.norm(pts - pts[i], axis=1) < GRASP_CHECK_RADIUS]
        origins = np.repeat(pts[i][None], m, axis=0)
        _clear_of(swept_hits, cfg.gripper, near, rot[j], origins, back, free[j])
        if body is not None and free[j].any():
            sel = np.linalg.norm(body - pts[i], axis=1) < GRASP_CHECK_RADIUS
            cols, bottoms = body[sel], floors[sel]
            _clear_of(swept_columns, cfg.gripper, cols, rot[j], origins, back, free[j], bottoms)
        if tree is not None and free[j].any():
            cols = tops[tree.query_ball_point(pts[i], GRASP_CHECK_RADIUS)]
            dived = origins + rot[j][:, :, 2] * dive  # the approach axis is z
            _clear_of(swept_columns, cfg.gripper, cols, rot[j], dived, back + dive, free[j])
    return ~free


def _clear_of(
    swept,
    gripper: GripperConfig,
    items: np.ndarray,
    rotations: np.ndarray,
    origins: np.ndarray,
    approach: float,
    free: np.ndarray,
    floors: np.ndarray | None = None,
) -> None:
    """Clear ``free`` (m,) in place where ``swept`` (:func:`swept_hits` or
    :func:`swept_columns`) finds one of ``items`` in the way of the gripper approaching
    the poses. Most proposals at a flat object run into the table: every
    COARSE_STRIDE-th item finds those at a fraction of the cost, and only the poses still
    free meet the rest."""
    coarse = np.zeros(len(items), bool)
    coarse[::COARSE_STRIDE] = True
    for sel in (coarse, ~coarse):
        part = items[sel]
        if not len(part) or not free.any():
            return
        extra = {} if floors is None else {"floors": floors[sel]}
        free[free] = swept(gripper, part, rotations[free], origins[free], approach, **extra) == 0
