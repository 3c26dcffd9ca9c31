"""Inference (paper section III-D): necessity check, pre-grasp selection, grasp selection,
closed loop; and the paper's baselines as policies with the same interface.

One observation is encoded once: its points go to the network frame, one PointNet++
hierarchy is built and both modules' backbones run on it (:meth:`PreAffordPolicy.encode`,
cached for the last observation, so a UI that asks for maps, proposals and a plan of the
same observation pays once).

Necessity check: c2_hat = mean C2 over the top n2 object points by A2 x m2 proposals of
P2 (eq. 3). If c2_hat >= theta_g the object is grasped directly (the paper: with the
best-scoring (point, proposal); here with the one of the top few whose score survives
small tilts of the gripper best, :meth:`PreAffordPolicy.choose_grasp`); otherwise the top
n1 object points by A1 get m1 proposals each from P1 and the best by C1 is pushed.
:meth:`run` repeats this until c2_hat >= theta_g or ``max_steps`` pushes were made, then
grasps.

The wall pivot (an extension, not in the paper): a policy may hold a third module (A3 /
P3 / C3, ``pivot/`` in its directory) learned like the push; with ``PolicyConfig.pivot``
on (the ``preafford_pivot`` setting) its best clear pivot is executed where the screen
passes no push (``PolicyConfig.pivot_rule``; "compete" weighs it against the best clear
push at every step, by the critics' predicted rise of c2_hat).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from preafford.geometry import ObjectSpec, SceneSpec
from preafford.learning.checkpoint import load_module, save_module
from preafford.learning.networks import (
    Module,
    axis_tilts,
    canonical_turn,
    euler_to_matrix,
    input_features,
    matrix_to_euler,
    rotate_actions,
    rotz,
)
from preafford.learning.pointnet2 import Hierarchy, build_hierarchy
from preafford.sim import (
    Grasp,
    GraspOutcome,
    ObjectState,
    Pivot,
    PivotOutcome,
    Push,
    PushOutcome,
    grasp,
    observe,
    pivot,
    push,
)
from preafford.sim.camera import CameraConfig, Observation, network_frame, view_contacts
from preafford.sim.sampling import (
    PUSH_LENGTH_MEAN,
    PUSH_LENGTH_RANGE,
    PUSH_LENGTH_STD,
    observed_pivot_point,
)
from preafford.sim.screen import (
    APPROACH_HAZARDS,
    DROP_MARGIN,
    SUPPORT_MARGIN,
    grasp_hits,
    pivot_hazard,
    push_hazard,
)

#: Where the shipped default model lives (package data).
DEFAULT_MODEL = Path(__file__).resolve().parent / "checkpoints" / "default"
POLICY_FILE = "policy.json"
#: The paper's settings (Table II). Its baselines (ii) and (iii) change the pre-grasp
#: action of "Ours w/o closed-loop" (one push) and are run like it; the same two inside
#: the closed loop (up to max_steps pushes, as "Ours") carry LOOP_SUFFIX.
PAPER_SETTINGS = ("no_pregrasp", "random_direction", "center_point", "open_loop", "preafford")
LOOP_SUFFIX = "_loop"
LOOP_BASELINES = ("random_direction", "center_point")
#: "Ours" with the wall pivot module (an extension, not in the paper): needs a policy with
#: a pivot module (PolicyConfig.pivot on).
PIVOT_SETTING = "preafford_pivot"
SETTINGS = (*PAPER_SETTINGS, *(f"{b}{LOOP_SUFFIX}" for b in LOOP_BASELINES), PIVOT_SETTING)
#: Accepted fall margins (m): negative lets the carried centroid land that far outside
#: the seen support; beyond these the screen would pass every push or none.
FALL_MARGIN_RANGE = (-0.1, 0.2)
#: Largest PolicyConfig.object_floor_radius (m): wider than any object's footprint.
OBJECT_FLOOR_RADIUS_MAX = 0.5
#: Accepted tilts (rad) of the grasp choice's robustness test (beyond a quarter turn a
#: tilted grasp is another grasp).
GRASP_TILT_RANGE = (0.0, math.pi / 4)
#: Lengths (m) of the spread pushes (PolicyConfig.fallback_directions): the collection's
#: push length, mean and one standard deviation either side.
FALLBACK_LENGTHS = (
    PUSH_LENGTH_MEAN - PUSH_LENGTH_STD,
    PUSH_LENGTH_MEAN,
    PUSH_LENGTH_MEAN + PUSH_LENGTH_STD,
)
#: When the pivot is considered (PolicyConfig.pivot_rule).
PIVOT_RULES = ("compete", "fallback")
#: The pivot module's directory in a policy directory (optional).
PIVOT_DIR = "pivot"
#: Salt of the verification views' seeds (PolicyConfig.verify_views), so that they are
#: never the views observe_and_plan planned on.
VERIFY_SALT = 7_771


def derived_seed(seed: int, *salt: int) -> int:
    """A seed in [0, 2**31) drawn from ``seed`` and ``salt``: the further camera views' of
    one step (observe_and_plan, verify_grasp), apart from each other and from ``seed``."""
    return int(np.random.default_rng([seed, *salt]).integers(2**31))


@dataclass(frozen=True)
class PolicyConfig:
    """Inference settings (paper section III-D)."""

    #: theta_g: grasp directly when c2_hat reaches it (paper: 0.8).
    theta_g: float = 0.8
    #: n1 / m1: pre-grasp points (top by A1) and proposals per point (P1).
    pregrasp_points: int = 10
    pregrasp_proposals: int = 20
    #: n2 / m2: points (top by A2) and proposals per point (P2) of the necessity check;
    #: the grasp executed is the best of them by C2.
    grasp_points: int = 10
    grasp_proposals: int = 20
    #: Candidate points (top by A2) whose m2 proposals are scored before the n2 with the
    #: highest mean score are kept (>= grasp_points; equal to it: the paper's top n2 by
    #: A2). A2 is learned from the critic alone, without the collision check, so it also
    #: ranks points high whose grasps all collide; scoring more candidates finds the
    #: points where a collision-free grasp exists.
    grasp_candidates: int = 64
    #: The grasp executed (not in the paper, whose is the best by C2): of the top this many
    #: proposals by C2, the one whose score stays highest when the gripper is tilted by
    #: ``grasp_choice_tilt`` about each of its own axes, both ways (the mean of C2 over the
    #: proposal and its 6 tilts, each through the collision check). The maximum of C2 over
    #: 200 proposals lands where the critic over-scores: measured on a validation seed,
    #: the best proposal lifted the object less often than any of the next 11. 1: the
    #: paper's rule.
    grasp_choice_candidates: int = 6
    #: The tilt (rad) of the grasp choice's robustness test.
    grasp_choice_tilt: float = 0.15
    #: Score each grasp proposal as the grasp it executes (not in the paper): P2's raw 6-D
    #: tensor projected onto the rotations (GraspSpace.project) before C2 scores it. P2
    #: is trained through Gram-Schmidt and leaves its columns' lengths free (0.2-16 on the
    #: shipped model) while C2 only saw unit ones, so unprojected C2 scores tensors unlike
    #: any it learned. On 2,988 top proposals executed at the loop's final states the
    #: projected score told the lifting ones with an AUC of 0.881 against 0.832, but the
    #: shipped model's loop, tuned on the raw scores, gained nothing (README, Evaluation,
    #: Measured and not adopted). False: the paper's (and the shipped) rule.
    project_grasps: bool = False
    #: Pushes of the closed loop before the grasp is tried anyway (the paper sets no
    #: limit; 60 since the evening of 2026-12-25, chosen on three validation seeds with
    #: the shipped weights and screen, see the README's Evaluation; 40 that morning, 20
    #: before, 12 before that).
    max_steps: int = 60
    #: Grasp instead of pushing when the best push's C1 score (its predicted rise of
    #: c2_hat, eq. 8) is below this: no push is expected to help, and a push can only
    #: lose the object. None: the paper's rule (push whenever c2_hat < theta_g).
    min_push_gain: float | None = None
    #: Points per observation at inference (the camera's n_points).
    n_points: int = 4096
    #: Give grasp proposals a score of 0 when the open gripper, swept along its approach
    #: from the pre-grasp pose, passes through observed points (scene or object): a check
    #: on the observation, not the simulator. The critic never saw such grasps at every
    #: point (e.g. approaching a flat object's end face with a finger inside the table),
    #: and maximising over proposals finds exactly where it over-scores.
    collision_check: bool = True
    #: The collision check also sweeps the gripper on through the grasp's dive against
    #: the seen scene, each scene point read as the top of a solid column
    #: (preafford.sim.screen.grasp_hits with ``is_object``; not in the paper): the
    #: primitive's contact guard stops a gripper whose palm or finger meets the table, a
    #: wall or a slot's lip on the way, short of the material. Measured on collected
    #: grasp trials (README, Inference).
    solid_check: bool = False
    #: With solid_check, the seen object is read as solid too: each observed object point
    #: near the grasp is the top of a column down to the lowest observed object point
    #: within this horizontal radius (m) of it (a local height field; not in the paper).
    #: The camera does not see the object's far faces, and a finger swept into one shoves
    #: a light object away before the pads close (the caps' failed grasps at c2_hat >=
    #: theta_g, README, Inference). The radius keeps a tilted or overhanging part's
    #: column short of the air under it. None: the object's seen surface points only.
    object_floor_radius: float | None = None
    #: Use the pivot module (the wall pivot, an extension, not in the paper) when the
    #: policy has one: its best pivot (top n1 object points by A3, m1 proposals of P3
    #: each, best by C3) is a candidate as pivot_rule says (C1 and C3 learn the same
    #: reward, eq. 8). False: the paper's push alone.
    pivot: bool = False
    #: When the pivot is on, when it is considered: "fallback" (only when the screen passed
    #: none of the pushes: the critics are then never compared) or "compete" (at every
    #: step, against the best clear push by C3 against C1). Fallback by default: C3 and C1
    #: are not comparable (README, Evaluation: "compete" lost half of Ours' successes).
    pivot_rule: str = "fallback"
    #: Screen pushes on the observation before executing them (preafford.sim.screen, not
    #: in the paper): in C1 order, the first push whose start pose or sliding path hits
    #: observed points, or which would carry the object past the support seen around it,
    #: is passed over for the next; with no clear push left the object is grasped.
    #: Applies to every setting (the baselines' pushes too).
    push_screen: bool = True
    #: When the screen passes none of the pushes at the top n1 points, look this many
    #: points further down A1's ranking (m1 proposals each, screened in C1 order) before
    #: grasping (not in the paper; 0: grasp at once). Only the settings whose contact
    #: comes from A1 widen; the centre-point and random-direction baselines keep theirs.
    wider_points: int = 0
    #: Then also score pushes in this many evenly spread directions (at each of
    #: FALLBACK_LENGTHS) at the top n1 points by C1 (not in the paper; 0: off): P1's
    #: proposals point where its training pushes succeeded, towards the feature, and at a
    #: wall or a slot's lip all of them may be screened hazardous where a push along the
    #: feature is clear (measured with the jam and drop checks, README, Evaluation).
    fallback_directions: int = 0
    #: Also score P1's pushes at the object's centre point (the centre-point baseline's
    #: contact) next to the top n1 points by A1 (not in the paper).
    centre_contact: bool = False
    #: The screen's fall margin (m): a push "falls" when the object's carried centroid
    #: lands less than this inside the support seen around it
    #: (preafford.sim.screen.SUPPORT_MARGIN, where its calibration is written down).
    fall_margin: float = SUPPORT_MARGIN
    #: The fall margin grows by this much (m) per metre of the push's length (0: a fixed
    #: margin). The closed loop's falls are long pushes passed at the margin that turn the
    #: object on its way (replayed: 0.15-0.30 m pushes passed 0.02-0.06 m inside, the
    #: object turning 1.2-3.1 rad); a short push moves it about as its centroid is carried.
    fall_margin_growth: float = 0.0
    #: A second fall check (m; None: off; not in the paper): a push also "falls" when the
    #: object's centroid, carried by the quasi-static push model that turns it as well as
    #: shifting it (preafford.sim.push_model), lands less than this inside the seen
    #: support. The straight carry above misses the turn of an off-centre push, which
    #: carries the centroid sideways, off an edge the push runs along.
    turn_fall_margin: float | None = None
    #: The screen also passes over pushes that carry the object off the support at its own
    #: level into a pit seen beside it (a slot narrower objects drop into; the hazard
    #: "drops", preafford.sim.screen.drop_beyond; not in the paper).
    drop_screen: bool = True
    #: The drop check's margin (m): the carried centroid must stay this far short of a
    #: pit's lip (preafford.sim.screen.DROP_MARGIN, where its choice is written down).
    drop_margin: float = DROP_MARGIN
    #: The drop check reads a carried point as over empty space where the observing
    #: camera saw the scene behind it (preafford.sim.screen.seen_through), not by its
    #: nearest seen scene point alone: a slot's lip hides the floor next to it (off: on
    #: the slot episodes of nine validation seeds and the multi ones of five, its gains
    #: were within the noise; README, Evaluation, "Measured and not adopted").
    drop_see_through: bool = False
    #: The screen also passes over pushes that press the object against a wall seen in
    #: its way (the hazard "jams", preafford.sim.screen.jam_shift; not in the paper).
    jam_screen: bool = True
    #: The jam check's margin (m): a push that brings the object closer to a wall face
    #: seen around it must leave its carried outline this far from it, in any direction
    #: (preafford.sim.screen.wall_clearance; 0: it may end touching it). Not in the paper.
    jam_margin: float = 0.0
    #: When the screen finds a push's start pose or sliding path in the scene, screen it
    #: again as a narrow push (preafford.sim.state.Push.narrow: the gripper turned a
    #: quarter turn, 0.06 m of palm across the push instead of 0.20; not in the paper) and
    #: execute it so when that is clear. The wide palm is what stops every push of a
    #: narrow object lying against a wall: along the wall it runs into it, and away from
    #: it the fingers cannot get behind the object. The push keeps its C1 score (C1 does
    #: not see the gripper's turn). The shipped policy.json sets True: 554 of 810 on six
    #: validation seeds against 527 (README, Evaluation, "The narrow push").
    narrow_pushes: bool = False
    #: The closed loop executes at most this much (m) of each push, along its direction,
    #: and then observes and plans again (a receding horizon; not in the paper, whose loop
    #: executes every push whole). The push is chosen and scored by C1 whole, and
    #: screened as executed. None: the whole push. One-push settings always push whole.
    #: At 0.10 m the falls all but vanished and the loop stalled at slots (README,
    #: Evaluation, Measured and not adopted).
    max_push_step: float | None = None
    #: Camera views the closed loop observes each state from (not in the paper, whose
    #: robot sees one view per step): it plans on one view after another, stops at the
    #: first whose c2_hat reaches theta_g, and otherwise acts on the view with the highest
    #: c2_hat. c2_hat depends strongly on the view: at states where the loop grasped, three
    #: fresh views of the same state gave c2_hat from 0.0 to 1.0, and each view's own grasp
    #: lifted the object in 84 % of the views scored >= theta_g, 10 % of the rest; three
    #: views per step gave Ours 331 of 675 on five validation seeds against 309 with one,
    #: with 51 falls against 84 (README, Evaluation). The shipped policy.json sets 3;
    #: 1 (the default, and what ``preafford pipeline`` writes): one view per step.
    views: int = 1
    #: Fresh camera views that check the grasp before the loop grasps at c2_hat >=
    #: theta_g (not in the paper): the chosen grasp's contact is found again in each view
    #: (preafford.sim.camera.view_contacts) and scored there by C2 with that view's
    #: collision check; when the mean of those scores is below ``verify_score`` the loop
    #: pushes on instead (Plan.verification; views that do not see the contact do not
    #: count, and a grasp no view sees is not checked). 0: no check (the paper's). Why: at
    #: the loop's grasp decisions the planned view's c2_hat told success from failure with
    #: an AUC of 0.67, the fresh views' mean C2 of the same grasp with 0.84 (README,
    #: Inference). The shipped policy.json sets 2.
    verify_views: int = 0
    #: The mean C2 over the verification views that a grasp needs (see verify_views):
    #: low, because only a grasp the other views all but rule out was reliably a failure.
    verify_score: float = 0.05
    #: "cpu" or "cuda".
    device: str = "cpu"

    def __post_init__(self) -> None:
        if not 0.0 <= self.theta_g <= 1.0:
            raise ValueError(f"PolicyConfig.theta_g must be in [0, 1], got {self.theta_g}")
        for name in (
            "pregrasp_points",
            "pregrasp_proposals",
            "grasp_points",
            "grasp_proposals",
            "grasp_candidates",
            "grasp_choice_candidates",
            "n_points",
            "views",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"PolicyConfig.{name} must be >= 1")
        lo, hi = GRASP_TILT_RANGE
        if not (math.isfinite(self.grasp_choice_tilt) and lo < self.grasp_choice_tilt <= hi):
            raise ValueError(
                f"PolicyConfig.grasp_choice_tilt must be an angle in radians in ({lo}, {hi}], "
                f"got {self.grasp_choice_tilt}"
            )
        if self.max_steps < 0:
            raise ValueError("PolicyConfig.max_steps must be >= 0")
        if self.verify_views < 0:
            raise ValueError("PolicyConfig.verify_views must be >= 0 (0: no check)")
        if not 0.0 <= self.verify_score <= 1.0:
            raise ValueError(
                f"PolicyConfig.verify_score must be a C2 score in [0, 1], got {self.verify_score}"
            )
        lo, hi = FALL_MARGIN_RANGE
        # A negative jam margin would shorten the push the jam check follows.
        for name, low in (("fall_margin", lo), ("drop_margin", lo), ("jam_margin", 0.0)):
            value = getattr(self, name)
            if not (math.isfinite(value) and low <= value <= hi):
                raise ValueError(
                    f"PolicyConfig.{name} must be a distance in metres in [{low}, {hi}], "
                    f"got {value}"
                )
        if not (math.isfinite(self.fall_margin_growth) and 0.0 <= self.fall_margin_growth <= 1.0):
            raise ValueError(
                "PolicyConfig.fall_margin_growth must be in [0, 1] (metres of margin per "
                f"metre of push; e.g. 0.1), got {self.fall_margin_growth}"
            )
        if self.turn_fall_margin is not None and not (
            math.isfinite(self.turn_fall_margin) and lo <= self.turn_fall_margin <= hi
        ):
            raise ValueError(
                f"PolicyConfig.turn_fall_margin must be None (off) or a distance in metres in "
                f"[{lo}, {hi}], got {self.turn_fall_margin}"
            )
        if self.pivot_rule not in PIVOT_RULES:
            raise ValueError(
                f"PolicyConfig.pivot_rule must be one of {PIVOT_RULES}, got {self.pivot_rule!r}"
            )
        if self.wider_points < 0:
            raise ValueError("PolicyConfig.wider_points must be >= 0 (0: no wider search)")
        if self.fallback_directions < 0:
            raise ValueError(
                "PolicyConfig.fallback_directions must be >= 0 (0: no spread directions)"
            )
        if self.max_push_step is not None and not (
            math.isfinite(self.max_push_step) and self.max_push_step > 0.0
        ):
            raise ValueError(
                f"PolicyConfig.max_push_step must be a length in metres > 0 or None, "
                f"got {self.max_push_step}"
            )
        radius = self.object_floor_radius
        if radius is not None:
            if not (math.isfinite(radius) and 0.0 < radius <= OBJECT_FLOOR_RADIUS_MAX):
                raise ValueError(
                    "PolicyConfig.object_floor_radius must be None (off) or a radius in metres "
                    f"in (0, {OBJECT_FLOOR_RADIUS_MAX}], e.g. 0.08; got {radius}"
                )
            if not (self.collision_check and self.solid_check):
                raise ValueError(
                    "PolicyConfig.object_floor_radius extends the solid check: set "
                    "collision_check=True and solid_check=True too, or object_floor_radius=None"
                )
        if self.min_push_gain is not None and not math.isfinite(self.min_push_gain):
            raise ValueError(
                f"PolicyConfig.min_push_gain must be a finite number or None, "
                f"got {self.min_push_gain}"
            )


def _policy_root(path: str | Path | None) -> Path:
    root = DEFAULT_MODEL if path is None or path == "" else Path(path)
    if not root.is_dir():
        raise FileNotFoundError(
            f"{root}: no policy directory here (expected pregrasp/, grasp/ and {POLICY_FILE})"
        )
    return root


def has_pivot_module(path: str | Path | None = None) -> bool:
    """Whether the policy directory at ``path`` (the shipped default: None) holds a wall
    pivot module (``pivot/``)."""
    return (_policy_root(path) / PIVOT_DIR).is_dir()


def _policy_record(root: Path) -> dict:
    if not (root / POLICY_FILE).exists():
        return {}
    try:
        return json.loads((root / POLICY_FILE).read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{root / POLICY_FILE} is corrupt: {exc}") from exc


def _config_of(record: dict, root: Path, device: str) -> PolicyConfig:
    try:
        return PolicyConfig(**{**record.get("config", {}), "device": device})
    except TypeError as exc:  # an unknown or missing field
        raise ValueError(f"{root}: {POLICY_FILE} does not fit: {exc}") from exc


def policy_config(path: str | Path | None = None, device: str = "cpu") -> PolicyConfig:
    """The inference settings of a policy directory (its policy.json; the defaults where
    it has none), without loading its weights; the shipped default when ``path`` is None."""
    root = _policy_root(path)
    return _config_of(_policy_record(root), root, device)


@dataclass
class AffordanceMaps:
    """Per-point scores in [0, 1]: A1 (where to push) and A2 (where to grasp); 0 off the
    object. ``pivot``: A3 (where to pivot), None without a pivot module."""

    pregrasp: np.ndarray
    grasp: np.ndarray
    pivot: np.ndarray | None = None

    def heatmaps(self) -> dict[str, np.ndarray]:
        """The maps a recording logs with an observation (SessionRecorder.log_observation)."""
        return {"pregrasp": self.pregrasp, "grasp": self.grasp}


@dataclass
class ScoredPush:
    point_index: int
    contact: tuple[float, float, float]
    displacement: tuple[float, float]
    score: float  # C1
    #: What the observation shows would make the push unsafe (one of
    #: preafford.sim.screen.HAZARDS), "" when screened and clear, None when not screened.
    hazard: str | None = None
    #: Executed as a narrow push (PolicyConfig.narrow_pushes): the screen found the wide
    #: gripper's approach in the scene and the narrow one's clear.
    narrow: bool = False

    @property
    def action(self) -> Push:
        return Push(self.contact, self.displacement, self.narrow)


@dataclass
class ScoredPivot:
    """A wall pivot proposal (an extension): the direction from P3 at an object point,
    pressed at :func:`observed_pivot_point` of it, scored by C3."""

    point_index: int
    contact: tuple[float, float, float]
    direction: tuple[float, float]
    score: float  # C3
    #: What the observation shows would make the pivot's approach unsafe (see
    #: preafford.sim.screen.pivot_hazard), "" when screened and clear, None when not.
    hazard: str | None = None

    @property
    def action(self) -> Pivot:
        return Pivot(self.contact, self.direction)


@dataclass
class ScoredGrasp:
    point_index: int
    contact: tuple[float, float, float]
    euler: tuple[float, float, float]
    score: float  # C2

    @property
    def action(self) -> Grasp:
        return Grasp(self.contact, self.euler)


#: Why a plan grasps (``Plan.reason``) or why a closed loop stopped pushing (``Run.stop``),
#: each in words (for the explorer and reports). A plan that pushes has the reason
#: "pregrasp".
STOP_TEXT = {
    "graspable": "c2_hat reached theta_g",
    "no_push": "this setting does not push",
    "no_gain": "no push was expected to gain min_push_gain",
    "all_unsafe": "the screen passed none of the proposed pushes",
    "limit": "the step limit (max_steps) was reached",
    "unsafe": "a push ended the episode unsafely",
}
STOP_REASONS = tuple(STOP_TEXT)


@dataclass(frozen=True)
class Necessity:
    """The necessity check of one observation (PreAffordPolicy.necessity_check): its
    affordance maps, the grasp proposals of c2_hat (best first) and c2_hat (eq. 3)."""

    obs: Observation
    maps: AffordanceMaps
    grasps: list[ScoredGrasp]
    c2_hat: float


@dataclass
class Plan:
    """What the policy would do with one observation."""

    #: "grasp" (c2_hat >= theta_g, no push expected to gain min_push_gain, or every push
    #: screened hazardous) or "pregrasp"
    verdict: str
    c2_hat: float
    theta_g: float
    action: Push | Grasp
    source: str  # which policy chose it
    #: The grasp the plan executes when it grasps (PreAffordPolicy.choose_grasp).
    best_grasp: ScoredGrasp
    push_proposals: list[ScoredPush] = field(default_factory=list)
    grasp_proposals: list[ScoredGrasp] = field(default_factory=list)
    #: The pivot module's proposals, best first (empty unless PolicyConfig.pivot is on).
    pivot_proposals: list[ScoredPivot] = field(default_factory=list)
    #: "pregrasp", or why the plan grasps (one of STOP_REASONS).
    reason: str = ""
    #: The necessity check's grasp scored by C2 from PolicyConfig.verify_views fresh views
    #: (NaN where a view does not see its contact); empty when it was not checked.
    verification: list[float] = field(default_factory=list)
    #: The check rejected that grasp, so the plan pre-grasps at c2_hat >= theta_g.
    rejected: bool = False

    @property
    def verification_mean(self) -> float | None:
        """Mean of ``verification`` over the views that saw the grasp (None: none did, or
        the grasp was not checked)."""
        seen = [s for s in self.verification if math.isfinite(s)]
        return float(np.mean(seen)) if seen else None

    @property
    def needs_pregrasp(self) -> bool:
        return self.verdict == "pregrasp"


@dataclass
class RunStep:
    """One executed step of :meth:`PreAffordPolicy.run`."""

    index: int
    action: Push | Pivot | Grasp
    outcome: PushOutcome | PivotOutcome | GraspOutcome
    #: c2_hat of the observation the step was planned on.
    c2_before: float
    #: A push's c2_hat of the next observation (filled in when the next step is planned,
    #: after ``on_step`` saw this one); None for the grasp and a push that ended the run.
    c2_after: float | None
    plan: Plan
    observation: Observation

    @property
    def scores(self) -> dict[str, float]:
        """What a recording logs beside the step: c2_hat of the view it was planned on,
        C1 of the executed push or C2 of the executed grasp, and the grasp check's mean
        where it ran."""
        scores = {"c2_hat_policy": float(self.c2_before)}
        if isinstance(self.action, Push) and self.plan.push_proposals:
            scores["c1"] = float(self.plan.push_proposals[0].score)  # the clear one leads
        if isinstance(self.action, Grasp):
            scores["c2"] = float(self.plan.best_grasp.score)
        mean = self.plan.verification_mean
        if mean is not None:
            scores["c2_verify"] = mean
        return scores


@dataclass
class Run:
    """A closed-loop episode: pre-grasp actions (pushes, pivots), then one grasp."""

    steps: list[RunStep]
    final: GraspOutcome | None
    pregrasped: bool  # at least one pre-grasp action was made
    #: Why the loop stopped pushing (one of STOP_REASONS).
    stop: str = ""

    @property
    def success(self) -> bool:
        return bool(self.final is not None and self.final.success)


@dataclass
class _Encoded:
    obs: Observation
    origin: np.ndarray
    xyz: torch.Tensor  # (1, N, 3) network frame
    obj: torch.Tensor  # (1, N) bool
    hierarchy: Hierarchy
    f_pre: torch.Tensor | None  # (1, N, F); None for a grasp-only policy
    f_grasp: torch.Tensor
    #: The turn (rad) about the vertical from the world-aligned into the network frame.
    turn: float = 0.0
    f_pivot: torch.Tensor | None = None  # None without a pivot module


class PreAffordPolicy:
    """The two modules and the inference procedure."""

    name = "preafford"

    def __init__(
        self,
        pregrasp: Module | None,
        grasp_module: Module,
        config: PolicyConfig | None = None,
        meta: dict | None = None,
        pivot_module: Module | None = None,
    ) -> None:
        """``pregrasp`` None gives a grasp-only policy (grasp proposals and c2_hat, as the
        on-policy grasp collection uses before a pre-grasp module exists); its A1 map is
        zero and asking it for pushes raises. ``pivot_module``: the wall pivot module (an
        extension), used when ``config.pivot`` is on."""
        if grasp_module.config.action != "grasp" or (
            pregrasp is not None and pregrasp.config.action != "push"
        ):
            raise ValueError("PreAffordPolicy needs a push (pre-grasp) and a grasp module")
        if pregrasp is not None and pregrasp.config.backbone != grasp_module.config.backbone:
            raise ValueError("both modules must share one backbone layout (one hierarchy)")
        if pregrasp is not None and pregrasp.config.frame != grasp_module.config.frame:
            raise ValueError("both modules must see the same network frame (world or canonical)")
        if pivot_module is not None and (
            pivot_module.config.action != "pivot"
            or pivot_module.config.backbone != grasp_module.config.backbone
            or pivot_module.config.frame != grasp_module.config.frame
        ):
            raise ValueError(
                "the pivot module must have the pivot action space and share the grasp "
                "module's backbone layout and network frame"
            )
        self.config = config or PolicyConfig()
        self.device = torch.device(self.config.device)
        self.pregrasp = None if pregrasp is None else pregrasp.to(self.device).eval()
        self.grasp_module = grasp_module.to(self.device).eval()
        self.pivot_module = None if pivot_module is None else pivot_module.to(self.device).eval()
        self.meta = meta or {}
        self._cache: _Encoded | None = None
        self._gen = torch.Generator(device=self.device)

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(
        cls, path: str | Path | None = None, config: PolicyConfig | None = None, device: str = "cpu"
    ) -> PreAffordPolicy:
        """Load a policy directory (``pregrasp/``, ``grasp/``, optionally ``pivot/``,
        ``policy.json``); the shipped default when ``path`` is None. Weights are
        safetensors: nothing is executed."""
        root = _policy_root(path)
        settings = _policy_record(root)
        cfg = config or _config_of(settings, root, device)
        pre = load_module(root / "pregrasp", action="push", device=device)
        gr = load_module(root / "grasp", action="grasp", device=device)
        piv = None
        if has_pivot_module(root):
            piv = load_module(root / PIVOT_DIR, action="pivot", device=device)
        return cls(pre, gr, cfg, settings.get("meta", {}), piv)

    def save(self, path: str | Path, meta: dict | None = None) -> Path:
        root = Path(path)
        root.mkdir(parents=True, exist_ok=True)
        if self.pregrasp is None:
            raise ValueError("a grasp-only policy cannot be saved as a policy directory")
        save_module(root / "pregrasp", self.pregrasp)
        save_module(root / "grasp", self.grasp_module)
        if self.pivot_module is not None:
            save_module(root / PIVOT_DIR, self.pivot_module)
        record = {
            "config": {k: v for k, v in asdict(self.config).items() if k != "device"},
            "meta": {**self.meta, **(meta or {})},
        }
        (root / POLICY_FILE).write_text(json.dumps(record, indent=2))
        return root

    # ------------------------------------------------------------------ encoding
    def camera(self) -> CameraConfig:
        return CameraConfig(n_points=self.config.n_points)

    def observe(
        self, scene: SceneSpec, obj: ObjectSpec, state: ObjectState, seed: int
    ) -> Observation:
        return observe(scene, obj, state, seed=seed, config=self.camera())

    @torch.no_grad()
    def encode(self, obs: Observation) -> _Encoded:
        if self._cache is not None and self._cache.obs is obs:
            return self._cache
        origin = network_frame(obs)
        dev = self.device
        xyz = torch.from_numpy((obs.points - origin).astype(np.float32))[None].to(dev)
        nrm = torch.from_numpy(obs.normals.astype(np.float32))[None].to(dev)
        obj = torch.from_numpy(obs.is_object.astype(bool))[None].to(dev)
        turn = 0.0
        if self.grasp_module.config.frame == "canonical":
            turn = canonical_turn(obs.points - origin, obs.is_object)
            rz = rotz(torch.tensor([turn], dtype=torch.float32)).to(dev)
            xyz, nrm = xyz @ rz.transpose(1, 2), nrm @ rz.transpose(1, 2)
        h = build_hierarchy(xyz, self.grasp_module.config.backbone)
        feats = input_features(nrm, obj)
        enc = _Encoded(
            obs,
            origin,
            xyz,
            obj,
            h,
            None if self.pregrasp is None else self.pregrasp.features(xyz, feats, h),
            self.grasp_module.features(xyz, feats, h),
            turn,
            None if self.pivot_module is None else self.pivot_module.features(xyz, feats, h),
        )
        self._cache = enc
        return enc

    def _seed(self, obs: Observation, salt: int) -> None:
        self._gen.manual_seed(int(obs.seed) * 7919 + salt)

    # ------------------------------------------------------------------ maps & proposals
    @torch.no_grad()
    def affordance_maps(self, obs: Observation) -> AffordanceMaps:
        enc = self.encode(obs)
        on = enc.obj[0].nonzero()[:, 0]  # the heads run on the object's points only

        def heat(module: Module | None, features: torch.Tensor | None) -> np.ndarray:
            out = np.zeros(enc.xyz.shape[1], np.float32)
            if module is not None and len(on):
                score = module.affordance(features[:, on], enc.xyz[:, on])[0]
                out[on.cpu().numpy()] = score.cpu().numpy()
            return out

        a3 = None if self.pivot_module is None else heat(self.pivot_module, enc.f_pivot)
        return AffordanceMaps(
            heat(self.pregrasp, enc.f_pre), heat(self.grasp_module, enc.f_grasp), a3
        )

    def _top_object_points(self, scores: np.ndarray, obs: Observation, k: int) -> np.ndarray:
        idx = np.flatnonzero(obs.is_object)
        order = np.argsort(-scores[idx], kind="stable")
        return idx[order[:k]]

    @torch.no_grad()
    def _proposals_at(
        self,
        obs: Observation,
        point_indices,
        m: int,
        module: Module,
        features: torch.Tensor,
        salt: int,
        make,
    ) -> list:
        """m proposals of ``module``'s P at each point, scored by its C, best first;
        ``make(point_index, contact, action_values, score)`` builds each result."""
        enc = self.encode(obs)
        idx = torch.as_tensor(np.atleast_1d(point_indices), device=self.device).long()
        if idx.numel() == 0:
            return []
        self._seed(obs, salt + int(idx[0]))
        f, p = features[0, idx], enc.xyz[0, idx]
        props = module.propose(f, p, m, self._gen)
        if self.config.project_grasps and module.action_space.name == "grasp":
            props = module.action_space.project(props)
        scores = module.critic(f, p, props).cpu().numpy()
        values = module.action_space.decode(props)
        if enc.turn:  # back from the network frame to the world
            flat = values.reshape(-1, values.shape[-1])
            back = torch.full((flat.shape[0],), -enc.turn, device=flat.device)
            values = rotate_actions(module.action_space.name, flat, back).reshape(values.shape)
        values = values.cpu().numpy()
        if module.action_space.name == "grasp":
            scores = self._collision_checked(obs, idx.cpu().numpy(), values, scores)
        # Python floats once for the whole batch: per element it was ~10 % of a plan.
        where, actions, scores = (
            enc.obs.points[idx.cpu().numpy()].tolist(),
            values.tolist(),
            scores.tolist(),
        )
        out = [
            make(int(i), tuple(where[j]), tuple(actions[j][k]), scores[j][k])
            for j, i in enumerate(idx.tolist())
            for k in range(m)
        ]
        return sorted(out, key=lambda s: -s.score)

    def push_proposals_at(
        self, obs: Observation, point_indices, m: int | None = None
    ) -> list[ScoredPush]:
        """m1 proposals of P1 at each given point, scored by C1, best first."""
        if self.pregrasp is None:
            raise ValueError("this policy has no pre-grasp module: it cannot propose pushes")
        return self._proposals_at(
            obs,
            point_indices,
            m or self.config.pregrasp_proposals,
            self.pregrasp,
            self.encode(obs).f_pre,
            1,
            ScoredPush,
        )

    def pivot_proposals_at(
        self, obs: Observation, point_indices, m: int | None = None
    ) -> list[ScoredPivot]:
        """m1 proposals of P3 (the pivot module) at each given point, scored by C3."""
        if self.pivot_module is None:
            raise ValueError("this policy has no pivot module: it cannot propose pivots")

        pressed: dict[int, tuple[float, float, float]] = {}  # once per point, not per proposal

        def make(i: int, _point, direction, score: float) -> ScoredPivot:
            if i not in pressed:
                pressed[i] = observed_pivot_point(obs.points, obs.is_object, i)
            return ScoredPivot(i, pressed[i], direction, score)

        return self._proposals_at(
            obs,
            point_indices,
            m or self.config.pregrasp_proposals,
            self.pivot_module,
            self.encode(obs).f_pivot,
            200_003,
            make,
        )

    def choose_pivots(self, obs: Observation, maps: AffordanceMaps) -> list[ScoredPivot]:
        """Top n1 points by A3, m1 proposals each, best by C3 first; none when the policy
        has no pivot module or PolicyConfig.pivot is off."""
        if not self.config.pivot or self.pivot_module is None or maps.pivot is None:
            return []
        top = self._top_object_points(maps.pivot, obs, self.config.pregrasp_points)
        return self.pivot_proposals_at(obs, top)

    def grasp_proposals_at(
        self, obs: Observation, point_indices, m: int | None = None
    ) -> list[ScoredGrasp]:
        """m2 proposals of P2 at each given point, scored by C2, best first."""
        return self._proposals_at(
            obs,
            point_indices,
            m or self.config.grasp_proposals,
            self.grasp_module,
            self.encode(obs).f_grasp,
            100_003,
            ScoredGrasp,
        )

    def grasp_proposals(
        self, obs: Observation, maps: AffordanceMaps | None = None
    ) -> list[ScoredGrasp]:
        """The necessity check's proposals, best first: of the top ``grasp_candidates``
        points by A2, the n2 whose m2 proposals score highest on average."""
        maps = maps or self.affordance_maps(obs)
        n2 = self.config.grasp_points
        top = self._top_object_points(maps.grasp, obs, max(n2, self.config.grasp_candidates))
        props = self.grasp_proposals_at(obs, top)
        if len(top) <= n2:
            return props
        total: dict[int, float] = {}
        for g in props:
            total[g.point_index] = total.get(g.point_index, 0.0) + g.score
        keep = set(sorted(total, key=lambda i: (-total[i], i))[:n2])
        return [g for g in props if g.point_index in keep]

    @torch.no_grad()
    def score_grasps(self, obs: Observation, point_indices, euler) -> np.ndarray:
        """C2 of given grasps: ``point_indices`` (K,) object points, ``euler`` (K, J, 3)
        world xyz Euler angles -> (K, J) scores, 0 where the collision check (when on)
        finds observed points in the gripper's approach."""
        idx = np.atleast_1d(np.asarray(point_indices, np.int64))
        scores = self._critic_at(obs, self.grasp_module, self.encode(obs).f_grasp, idx, euler)
        return self._collision_checked(obs, idx, np.asarray(euler), scores)

    def score_pushes(self, obs: Observation, point_indices, displacements) -> np.ndarray:
        """C1 of given pushes: ``point_indices`` (K,) object points, ``displacements``
        (K, J, 2) world horizontal displacements (m) -> (K, J) scores."""
        if self.pregrasp is None:
            raise ValueError("this policy has no pre-grasp module: it cannot score pushes")
        idx = np.atleast_1d(np.asarray(point_indices, np.int64))
        return self._critic_at(obs, self.pregrasp, self.encode(obs).f_pre, idx, displacements)

    @torch.no_grad()
    def _critic_at(
        self, obs: Observation, module: Module, features: torch.Tensor, idx: np.ndarray, values
    ) -> np.ndarray:
        """``module``'s C of given world-frame interface actions ``values`` (K, J, d) at the
        object points ``idx`` (K,) -> (K, J) scores."""
        enc = self.encode(obs)
        vals = torch.as_tensor(np.asarray(values, np.float32), device=self.device)
        k, j = vals.shape[:2]
        space = module.action_space
        flat = vals.reshape(-1, space.interface_dim)
        if enc.turn:  # into the network frame
            flat = rotate_actions(
                space.name, flat, torch.full((k * j,), enc.turn, device=self.device)
            )
        actions = space.encode(flat).reshape(k, j, space.dim)
        ti = torch.as_tensor(idx, device=self.device)
        return module.critic(features[0, ti], enc.xyz[0, ti], actions).cpu().numpy()

    def _collision_checked(
        self, obs: Observation, idx: np.ndarray, euler: np.ndarray, scores: np.ndarray
    ) -> np.ndarray:
        """Grasp ``scores`` (K, m) with 0 where the open gripper's approach sweeps through
        observed points (PolicyConfig.collision_check; unchanged when it is off)."""
        if not self.config.collision_check:
            return scores
        solid = obs.is_object if self.config.solid_check else None
        radius = self.config.object_floor_radius
        hits = grasp_hits(obs.points, idx, euler, is_object=solid, object_floor_radius=radius)
        return scores * ~hits

    def choose_grasp(self, obs: Observation, grasps: list[ScoredGrasp]) -> ScoredGrasp:
        """The grasp to execute from proposals sorted best first by C2: of the top
        ``grasp_choice_candidates``, the highest mean C2 over the grasp and its tilts
        (PolicyConfig.grasp_choice_tilt); ties go to the higher C2."""
        top = grasps[: self.config.grasp_choice_candidates]
        if len(top) <= 1:
            return grasps[0]
        base = euler_to_matrix(torch.tensor([g.euler for g in top], dtype=torch.float64))
        tilted = base[:, None] @ axis_tilts(self.config.grasp_choice_tilt).double()[None]
        euler = matrix_to_euler(tilted).numpy()  # (K, 6, 3): tilts about the gripper's axes
        tilt_scores = self.score_grasps(obs, [g.point_index for g in top], euler)
        smoothed = (np.array([g.score for g in top]) + tilt_scores.sum(1)) / (1 + euler.shape[1])
        return top[int(np.argmax(smoothed))]  # argmax keeps the first (higher C2) on ties

    def graspability(self, obs: Observation) -> float:
        """c2_hat (eq. 3); 0 where there are no proposals."""
        check = self.necessity_check(obs)
        return check.c2_hat if check.grasps else 0.0

    # ------------------------------------------------------------------ planning
    def plan(self, obs: Observation, rejected: bool = False) -> Plan:
        """The necessity check, then the pre-grasp action or the grasp. ``rejected``: the
        check's grasp failed verification from other views (observe_and_plan), so the plan
        pre-grasps even at c2_hat >= theta_g."""
        return self.plan_checked(self.necessity_check(obs), rejected)

    def necessity_check(self, obs: Observation) -> Necessity:
        """The necessity check's half of :meth:`plan`: the maps, the grasp proposals and
        c2_hat (eq. 3) of ``obs``."""
        maps = self.affordance_maps(obs)
        grasps = self.grasp_proposals(obs, maps)
        return Necessity(obs, maps, grasps, float(np.mean([g.score for g in grasps])))

    def plan_checked(self, check: Necessity, rejected: bool = False) -> Plan:
        """The rest of :meth:`plan` after its necessity check ``check``: the pre-grasp
        action or the grasp."""
        obs, maps, grasps, c2_hat = check.obs, check.maps, check.grasps, check.c2_hat
        ready = c2_hat >= self.config.theta_g and not rejected
        pushes = [] if ready else self.choose_pushes(obs, maps)
        pushes = self._stepped(pushes)
        if pushes and self.config.push_screen:
            pushes = self.screen_pushes(obs, pushes)
            if pushes[0].hazard:
                wider = self._stepped(self.wider_pushes(obs, maps))
                wider = self.screen_pushes(obs, wider) if wider else []
                # A clear push found further down leads; the hazardous ones follow.
                pushes = [*wider, *pushes] if wider and not wider[0].hazard else pushes + wider
        gain = self.config.min_push_gain
        # Pushes without a C1 score (the random-direction baseline) are never vetoed.
        vetoed = gain is not None and bool(pushes) and pushes[0].score < gain
        # Every push would end unsafely (screened): grasp instead.
        no_clear_push = bool(pushes) and bool(pushes[0].hazard)
        push_now = bool(pushes) and not (vetoed or no_clear_push)
        best_grasp = self.choose_grasp(obs, grasps)
        action = pushes[0].action if push_now else best_grasp.action
        consider = not ready and (self.config.pivot_rule == "compete" or no_clear_push)
        pivots = self.choose_pivots(obs, maps) if consider else []
        if pivots and self.config.push_screen:
            pivots = self.screen_pivots(obs, pivots)
        clear = bool(pivots) and not pivots[0].hazard
        # "compete": the pivot wins when C3 predicts a larger rise of c2_hat than C1 for
        # the push; "fallback": it is only considered when no push is clear.
        if clear and (gain is None or pivots[0].score >= gain):
            if not push_now or pivots[0].score > pushes[0].score:
                push_now, action = True, pivots[0].action
        if push_now:
            reason = "pregrasp"
        elif ready:
            reason = "graspable"
        elif not pushes:
            reason = "no_push"
        else:
            reason = "all_unsafe" if no_clear_push else "no_gain"
        return Plan(
            "pregrasp" if push_now else "grasp",
            c2_hat,
            self.config.theta_g,
            action,
            self.name,
            best_grasp,
            pushes,
            grasps,
            pivots,
            reason,
            rejected=rejected,
        )

    def _stepped(self, pushes: list[ScoredPush]) -> list[ScoredPush]:
        """``pushes`` cut to PolicyConfig.max_push_step in the closed loop (each keeps
        its direction and its C1 score of the whole push)."""
        step = self.config.max_push_step
        if step is None or not self.closed_loop:
            return pushes
        out = []
        for q in pushes:
            length = math.hypot(*q.displacement)
            if length > step:
                scale = step / length
                q = replace(q, displacement=(q.displacement[0] * scale, q.displacement[1] * scale))
            out.append(q)
        return out

    def push_hazard(self, obs: Observation, contact, displacement, narrow: bool = False) -> str:
        """The screen's verdict on one push (one of preafford.sim.screen.HAZARDS, or "")
        at this policy's fall margin (``narrow``: as a narrow push)."""
        return push_hazard(
            obs.points,
            obs.is_object,
            contact,
            displacement,
            support_margin=self.config.fall_margin,
            support_margin_growth=self.config.fall_margin_growth,
            turn_margin=self.config.turn_fall_margin,
            drop_check=self.config.drop_screen,
            jam_check=self.config.jam_screen,
            drop_margin=self.config.drop_margin,
            camera=obs.camera_position if self.config.drop_see_through else None,
            jam_margin=self.config.jam_margin,
            narrow=narrow,
        )

    def screen_pivots(self, obs: Observation, pivots: list[ScoredPivot]) -> list[ScoredPivot]:
        """Screen ``pivots`` (best first) like :meth:`screen_pushes`."""
        return _screened(
            pivots, lambda p: pivot_hazard(obs.points, obs.is_object, p.contact, p.direction)
        )

    def screen_pushes(self, obs: Observation, pushes: list[ScoredPush]) -> list[ScoredPush]:
        """Screen ``pushes`` (best first) in order until one is clear; return them with
        that one first and the hazardous ones it passed over last (:meth:`screen_push`
        on every screened push)."""
        return _screened(pushes, lambda p: self.screen_push(obs, p))

    def screen_push(self, obs: Observation, p: ScoredPush) -> str:
        """The screen's verdict on ``p`` (:meth:`push_hazard`), with ``p.narrow`` set when
        only the narrow push is clear (PolicyConfig.narrow_pushes): then ""."""
        found = self.push_hazard(obs, p.contact, p.displacement)
        p.narrow = False
        if found in APPROACH_HAZARDS and self.config.narrow_pushes:
            p.narrow = not self.push_hazard(obs, p.contact, p.displacement, narrow=True)
            if p.narrow:
                return ""
        return found

    def choose_pushes(self, obs: Observation, maps: AffordanceMaps) -> list[ScoredPush]:
        """Top n1 points by A1 (and the centre point with PolicyConfig.centre_contact), m1
        proposals each, best by C1 first."""
        top = self._top_object_points(maps.pregrasp, obs, self.config.pregrasp_points)
        if self.config.centre_contact:
            centre = centre_point_index(obs)
            if centre not in top:
                top = np.append(top, centre)
        return self.push_proposals_at(obs, top)

    def wider_pushes(self, obs: Observation, maps: AffordanceMaps) -> list[ScoredPush]:
        """The next ``wider_points`` points by A1 after the top n1, m1 proposals each,
        then (PolicyConfig.fallback_directions) pushes in evenly spread directions at the
        top n1 points, best by C1 first (see PolicyConfig.wider_points)."""
        n1, more = self.config.pregrasp_points, self.config.wider_points
        out = []
        if more:
            out = self.push_proposals_at(
                obs, self._top_object_points(maps.pregrasp, obs, n1 + more)[n1:]
            )
        if self.config.fallback_directions:
            out += self.spread_pushes(obs, self._top_object_points(maps.pregrasp, obs, n1))
        return sorted(out, key=lambda q: -q.score)

    def spread_pushes(self, obs: Observation, point_indices) -> list[ScoredPush]:
        """At each point, pushes in ``fallback_directions`` evenly spread directions at
        each of FALLBACK_LENGTHS, scored by C1, best first."""
        n = self.config.fallback_directions
        turns = np.arange(n) * (2 * math.pi / n)
        disp = np.array(
            [(r * math.cos(a), r * math.sin(a)) for a in turns for r in FALLBACK_LENGTHS]
        )
        idx = np.atleast_1d(np.asarray(point_indices, np.int64))
        scores = self.score_pushes(obs, idx, np.broadcast_to(disp, (len(idx), *disp.shape)))
        pts = obs.points
        out = [
            ScoredPush(int(i), tuple(map(float, pts[i])), tuple(map(float, d)), float(sc))
            for i, row in zip(idx, scores, strict=True)
            for d, sc in zip(disp, row, strict=True)
        ]
        return sorted(out, key=lambda q: -q.score)

    # ------------------------------------------------------------------ closed loop
    closed_loop = True
    #: Whether observe_and_plan checks a grasp decision from other views
    #: (PolicyConfig.verify_views; a setting that never pre-grasps has nothing to gain).
    verifies = True

    def observe_and_plan(
        self, scene: SceneSpec, obj: ObjectSpec, state: ObjectState, seed: int
    ) -> tuple[Observation, Plan]:
        """Observe ``state`` and plan on it: from PolicyConfig.views camera views (the
        first seeded by ``seed``), the first view whose c2_hat reaches theta_g, else the
        view with the highest c2_hat. Only the necessity check runs on every view; the
        rest of the plan (pushes, screen, grasp choice) on the chosen one: the plan is
        the one :meth:`plan` makes on it."""
        best: Necessity | None = None
        for v in range(self.config.views):
            view_seed = seed if v == 0 else derived_seed(seed, v)
            check = self.necessity_check(self.observe(scene, obj, state, view_seed))
            if best is None or check.c2_hat > best.c2_hat:
                best, encoded = check, self._cache
            if check.c2_hat >= self.config.theta_g:
                break
        self._cache = encoded  # the chosen view's encoding: not computed again
        plan = self.plan_checked(best)
        return best.obs, self.verified(scene, obj, state, best.obs, plan, seed)

    def verified(
        self,
        scene: SceneSpec,
        obj: ObjectSpec,
        state: ObjectState,
        obs: Observation,
        plan: Plan,
        seed: int,
    ) -> Plan:
        """``plan`` (made on ``obs`` of ``state``) after the grasp check of
        PolicyConfig.verify_views: unchanged when the check is off or the plan does not
        grasp for c2_hat >= theta_g; else with Plan.verification, and planned again to
        pre-grasp when the check rejects the grasp."""
        if not (self.verifies and self.config.verify_views and plan.reason == "graspable"):
            return plan
        scores = self.verify_grasp(scene, obj, state, obs, plan.best_grasp, seed)
        checked = replace(plan, verification=scores)
        mean = checked.verification_mean
        if mean is not None and mean < self.config.verify_score:
            checked = replace(self.plan(obs, rejected=True), verification=scores)
        return checked

    def verify_grasp(
        self,
        scene: SceneSpec,
        obj: ObjectSpec,
        state: ObjectState,
        obs: Observation,
        grasp_: ScoredGrasp,
        seed: int,
    ) -> list[float]:
        """C2 of ``grasp_`` (planned on ``obs``) from PolicyConfig.verify_views fresh views
        of ``state`` (seeded apart from observe_and_plan's), each with its own collision
        check; NaN where a view does not see the grasp's contact."""
        planned = self._cache  # keep ``obs``'s encoding for the plan that follows
        out = []
        for v in range(self.config.verify_views):
            view_seed = derived_seed(seed, VERIFY_SALT, v)
            view = self.observe(scene, obj, state, view_seed)
            (j,) = view_contacts(obs, view, [grasp_.point_index])
            score = float("nan")
            if j >= 0:
                score = float(self.score_grasps(view, [j], np.array([[grasp_.euler]]))[0, 0])
            out.append(score)
        self._cache = planned
        return out

    def run(
        self,
        scene: SceneSpec,
        obj: ObjectSpec,
        state: ObjectState,
        seed: int = 0,
        max_steps: int | None = None,
        on_step=None,
    ) -> Run:
        """Observe, plan, act until the object is graspable (or ``max_steps`` pushes), then
        grasp. ``on_step(RunStep)`` is called after each executed step."""
        limit = self.config.max_steps if max_steps is None else max_steps
        if not self.closed_loop:
            limit = min(limit, 1)
        steps: list[RunStep] = []
        pushed = 0
        while True:
            obs, plan = self.observe_and_plan(scene, obj, state, seed * 1000 + len(steps))
            if steps:
                steps[-1].c2_after = plan.c2_hat
            force_grasp = pushed >= limit or (not self.closed_loop and pushed >= 1)
            if plan.verdict == "grasp" or force_grasp:
                g = plan.best_grasp.action
                outcome = grasp(scene, obj, state, g)
                step = RunStep(len(steps), g, outcome, plan.c2_hat, None, plan, obs)
                steps.append(step)
                if on_step:
                    on_step(step)
                stop = plan.reason if plan.verdict == "grasp" else "limit"
                return Run(steps, outcome, pushed > 0, stop)
            action = plan.action
            act = pivot if isinstance(action, Pivot) else push
            state_after, outcome = act(scene, obj, state, action)
            pushed += 1
            step = RunStep(len(steps), action, outcome, plan.c2_hat, None, plan, obs)
            steps.append(step)
            if on_step:
                on_step(step)
            if not outcome.safe:  # fell off, hit the scene, blew up: the episode fails
                return Run(steps, None, True, "unsafe")
            state = state_after

    # ------------------------------------------------------------------ baselines
    def baseline(self, name: str) -> PreAffordPolicy:
        """The same modules behind one of the evaluated settings (see SETTINGS): the
        paper's settings push only; PIVOT_SETTING is "Ours" with the pivot module on."""
        classes = {
            "preafford": PreAffordPolicy,
            "no_pregrasp": NoPregraspPolicy,
            "random_direction": RandomDirectionPolicy,
            "center_point": CenterPointPolicy,
            "open_loop": OpenLoopPolicy,
        }
        if name not in SETTINGS:
            raise ValueError(f"unknown setting {name!r}: choose one of {', '.join(SETTINGS)}")
        if name == PIVOT_SETTING and self.pivot_module is None:
            raise ValueError(
                f"setting {PIVOT_SETTING!r} needs a policy with a pivot module "
                f"({PIVOT_DIR}/ in its directory)"
            )
        base = "preafford" if name == PIVOT_SETTING else name
        looped = base not in classes  # a LOOP_BASELINES name with LOOP_SUFFIX
        cls = classes[base.removesuffix(LOOP_SUFFIX) if looped else base]
        p = cls.__new__(cls)
        p.__dict__.update(self.__dict__)
        p.name = name
        p.closed_loop = True if looped else cls.closed_loop
        p.config = replace(self.config, pivot=name == PIVOT_SETTING)
        p._cache = None
        p._gen = torch.Generator(device=self.device)
        return p

    def with_config(self, **changes) -> PreAffordPolicy:
        p = self.baseline(self.name)
        p.config = replace(self.config, **changes)
        return p


def centre_point_index(obs: Observation) -> int:
    """The object point nearest the centroid of the observed object points (the
    centre-point baseline's contact)."""
    idx = np.flatnonzero(obs.is_object)
    centre = obs.points[idx].mean(0)
    return int(idx[np.argmin(np.linalg.norm(obs.points[idx] - centre, axis=1))])


def _screened(actions: list, hazard_of: Callable[[Any], str]) -> list:
    """``actions`` (best first) screened in order until one is clear (``hazard`` set on
    each screened one): that one first, then the unscreened rest, then the hazardous ones
    it passed over."""
    hazardous = []
    for j, a in enumerate(actions):
        a.hazard = hazard_of(a)
        if not a.hazard:
            return [*actions[j:], *hazardous]
        hazardous.append(a)
    return hazardous


class NoPregraspPolicy(PreAffordPolicy):
    """(i) W/o pre-grasping: grasp directly with the best proposal."""

    name = "no_pregrasp"
    verifies = False

    def plan_checked(self, check: Necessity, rejected: bool = False) -> Plan:
        obs, grasps, c2_hat = check.obs, check.grasps, check.c2_hat
        reason = "graspable" if c2_hat >= self.config.theta_g else "no_push"
        best = self.choose_grasp(obs, grasps)
        return Plan(
            "grasp",
            c2_hat,
            self.config.theta_g,
            best.action,
            self.name,
            best,
            [],
            grasps,
            reason=reason,
        )


class OpenLoopPolicy(PreAffordPolicy):
    """(iv) Ours w/o closed loop: at most one push, then the grasp."""

    name = "open_loop"
    closed_loop = False


class RandomDirectionPolicy(PreAffordPolicy):
    """(ii) Random-direction push: contact from A1, displacement random (the collection's
    length distribution, uniform direction); one push, as "Ours w/o closed-loop"."""

    name = "random_direction"
    closed_loop = False

    def choose_pushes(self, obs: Observation, maps: AffordanceMaps) -> list[ScoredPush]:
        best = super().choose_pushes(obs, maps)[0]
        rng = np.random.default_rng([int(obs.seed), 0xD1])
        ang = rng.uniform(-math.pi, math.pi)
        length = float(np.clip(rng.normal(PUSH_LENGTH_MEAN, PUSH_LENGTH_STD), *PUSH_LENGTH_RANGE))
        disp = (length * math.cos(ang), length * math.sin(ang))
        return [ScoredPush(best.point_index, best.contact, disp, float("nan"))]

    def wider_pushes(self, obs: Observation, maps: AffordanceMaps) -> list[ScoredPush]:
        return []  # one random push per observation, as the paper's baseline


class CenterPointPolicy(PreAffordPolicy):
    """(iii) Centre-point push: displacement from P1/C1 at the object point nearest to the
    object's geometric centre (the centroid of its observed points); one push, as "Ours
    w/o closed-loop"."""

    name = "center_point"
    closed_loop = False

    def choose_pushes(self, obs: Observation, maps: AffordanceMaps) -> list[ScoredPush]:
        return self.push_proposals_at(obs, [centre_point_index(obs)])

    def wider_pushes(self, obs: Observation, maps: AffordanceMaps) -> list[ScoredPush]:
        return []  # the contact is the centre, by definition
