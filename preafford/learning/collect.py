"""Data collection: grasp and pre-grasp trials (paper section III-F) on a process pool or Ray.

A trial is a pure function of ``(CollectConfig, index)``: its random generator is seeded
by ``(seed, kind, index)`` and every simulation builds a fresh world, so a trial gives the
same record in any process, on any machine, in any order. That makes collection resumable
(trial indices already on disk are skipped), mergeable and trivially parallel.

Grasp trials (for the grasp module)
    Train categories (hard and easy) in the four single-feature scenes. The object is
    placed near a feature (or anywhere) and, in ``pushed_share`` of the trials, first
    pushed towards the feature by a random amount so that the states include overhanging,
    tilted and raised poses as well as ungraspable rest poses ("sometimes on environmental
    features"). The contact is a random visible object point of the observation; the
    orientation comes from the hemisphere above the point's tangent plane, or, in
    ``axis_share`` of the trials, from a grasp aligned with the object's own axes (the
    grasps that overhanging flat objects afford), perturbed. Hemisphere grasps alone
    succeed too rarely to give the paper's 1:3 success share at this scale.

Pre-grasp trials (for the pre-grasp module)
    Hard-to-grasp train categories placed at a random distance from a feature; a push at
    a random visible object point with a normally distributed length, its direction preset
    towards the nearest feature (Gaussian spread) in ``feature_share`` (paper: 30 %) of the
    trials. The observation before and after, the action and the outcome fields the
    paper's penalties need are stored; the grasp module labels them later (relay).

``multi`` and the unseen test categories are never collected (checked on creation).
"""

from __future__ import annotations

import math
import traceback
from dataclasses import asdict, dataclass, field, fields
from functools import lru_cache
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from preafford.config import DEFAULT_SIM, LABEL_MAX_SLIP, SimConfig, check_max_slip, labelling_sim
from preafford.geometry import (
    EVAL_SHAPE_OFFSET,
    SPLITS,
    TRAIN_SCENES,
    ObjectSpec,
    SceneSpec,
    make_object,
    make_scene,
)
from preafford.learning.dataset import view_prefix
from preafford.sim import grasp, observe, pivot, place, push
from preafford.sim.camera import CameraConfig, Observation, network_frame, view_contacts
from preafford.sim.primitives import grasp_start_free, place_near_random_feature
from preafford.sim.sampling import (
    axis_grasps,
    observed_pivot_point,
    pivot_contact,
    sample_grasp,
    sample_pivot,
    sample_push,
)
from preafford.sim.state import Grasp, ObjectState, Pivot, Push, euler_of

Kind = Literal["grasp", "pregrasp", "pivot"]
KINDS: tuple[str, ...] = ("grasp", "pregrasp", "pivot")
_KIND_SALT = {"grasp": 0x6A5, "pregrasp": 0x9E1, "pivot": 0x7B3}

#: Stored observation resolution (points); the networks train on these.
DEFAULT_POINTS = 2048
#: Orientation noise (rad) added to axis-aligned and vertical grasps.
AXIS_GRASP_NOISE = math.radians(12.0)
#: Vertical grasps pick points whose normal has at least this z component (facing up).
VERTICAL_MIN_NORMAL_Z = 0.7


@dataclass(frozen=True)
class CollectConfig:
    """What to collect. Two runs with equal configs produce identical trials."""

    #: "grasp" (grasp module data), "pregrasp" (push data for the pre-grasp module) or
    #: "pivot" (wall pivot data for the pivot module, an extension).
    kind: str = "grasp"
    #: Scenes to draw from; only the four single-feature training scenes are allowed.
    scenes: tuple[str, ...] = TRAIN_SCENES
    #: Categories to draw from; default: hard + easy train (grasp), hard train (pregrasp).
    categories: tuple[str, ...] = ()
    #: Shape seeds 0..shapes_per_category-1 of every category are drawn from; training
    #: holds out those with ``shape % 5 == 4`` for validation (train.VAL_MODULO).
    shapes_per_category: int = 10
    #: Scene variations drawn per trial: scene seed in [0, scene_variants).
    scene_variants: int = 50
    #: Points stored per observation.
    n_points: int = DEFAULT_POINTS
    #: Trials per shard (the unit written to disk atomically).
    shard_size: int = 128
    #: Base seed: trial i draws from (seed, kind, i).
    seed: int = 0
    #: Grasp trials: share placed near a feature (the rest anywhere on the free table).
    near_feature_share: float = 0.8
    #: Grasp and pivot trials: share whose object is first pushed towards the nearest
    #: feature, for hard objects (which need it to become graspable; a pivot stands a slab
    #: pushed against a wall) and easy ones (which mostly topple).
    pushed_share: float = 0.9
    pushed_share_easy: float = 0.2
    #: Grasp and pivot trials: share of the pushed ones placed with the object's long axis
    #: along the push (the states in which flat objects become graspable, and a slab meets
    #: a wall with its end face); the rest have random yaw.
    aligned_share: float = 0.7
    #: Grasp trials: share of axis-aligned grasps (first collision-free of the object's
    #: axis grasps), of near-vertical top-down grasps, the rest from the hemisphere.
    axis_share: float = 0.4
    vertical_share: float = 0.2
    #: The same shares for hard objects, whose only successes are axis grasps at an
    #: overhang or a raised end (top-down grasps never lift a flat object).
    axis_share_hard: float = 0.7
    vertical_share_hard: float = 0.05
    #: Grasp trials: grasps executed from each observed state (each from the same state,
    #: in a fresh world). One observation then labels several actions, so the critic sees
    #: which grasps of one pose work and which do not, at a fraction of the cost of as
    #: many new states (placing, pushing and observing dominate a one-grasp trial).
    grasps_per_state: int = 8
    #: Grasp trials: camera views recorded of each grasped state (not in the paper; 1: the
    #: paper's one). The first is the view the grasps were drawn on; each further one is a
    #: fresh seeded view of the same state, in which every grasp's contact stands for the
    #: nearest object point that also faces its way (see view_contacts; a grasp not seen
    #: there is left out of that view). The labels are the same grasps', so the critic
    #: learns one score for one grasp seen from several views: the shipped grasp module
    #: scored fresh views of one state anywhere from 0.0 to 1.0 (README, Evaluation).
    grasp_views: int = 1
    #: On-policy data. Grasp trials: a trained grasp module (its directory, e.g.
    #: ``RUN/grasp/module``) whose best proposals (the necessity check's, after the
    #: collision check; the best at each of its top points) are executed as
    #: ``proposal_grasps`` of each state's grasps; the rest come from the mixture above.
    #: Pre-grasp trials: a policy directory (``RUN/policy``, with both modules) whose own
    #: screened pushes are executed (see ``prior_pushes`` and ``explore_share``); the
    #: mixture's push only when the screen passes none. A critic trained on random actions
    #: alone over-scores actions it never saw, and the policy executes exactly its
    #: highest-scored ones: labelling those teaches it where it is wrong. Empty: no model,
    #: the mixture only.
    proposal_model: str = ""
    proposal_grasps: int = 4
    #: On-policy pre-grasp trials: before the recorded push, the policy makes 0 to this
    #: many of its own best clear pushes (drawn uniformly), so that the states of the
    #: closed loop after earlier pushes are in the data, not only first placements. An
    #: unsafe one is undone (the recorded push starts from the last safe state).
    prior_pushes: int = 1
    #: Loop-state grasp trials (not in the paper): a policy directory (``RUN/policy``)
    #: whose closed loop brings each state to where it would grasp. The object is placed
    #: like a pre-grasp trial, then the policy observes and plans up to k times (k drawn
    #: uniformly from 0..``loop_pushes``), making its screened best push each time and
    #: stopping early at its grasp verdict (c2_hat >= theta_g, or no clear push); the
    #: state where it stopped is grasped ``grasps_per_state`` times, the first the grasp
    #: the loop would execute, then the module's best at ``proposal_grasps - 1`` other
    #: points, the rest from the mixture. A grasp critic trained on random states is
    #: over-confident on exactly these states (README, Evaluation). Empty: no loop.
    loop_policy: str = ""
    loop_pushes: int = 6
    #: On-policy pre-grasp trials: share of recorded pushes that are the first clear one
    #: of the policy's proposals in random order, instead of its best by C1 (the critic
    #: then also learns the pushes next to its choice).
    explore_share: float = 0.5
    #: Grasp trials pushed against a wall: share then stood up by the wall pivot (an
    #: extension primitive, see primitives.pivot) with its scripted contact, so that the
    #: grasp module knows standing objects before a pivot is learned with its c2_hat.
    #: 0: the paper's pushes only.
    pivot_share: float = 0.0
    #: Pre-grasp trials: share of pushes preset towards the nearest feature (paper: 0.3);
    #: pivot trials: share of pivot directions preset so.
    feature_share: float = 0.3
    #: Pre-grasp trials: share of the preset pushes whose length is fitted to the feature
    #: (carrying the object onto it as the grasp trials' preparatory pushes do, see
    #: PAST_FEATURE) instead of drawn from the normal length. Not in the paper (0.0): with
    #: drawn lengths 1.7 % of the pushes succeed (measured: fitted ones raise that, but a
    #: pre-grasp module trained on both did not do better, see README).
    fitted_share: float = 0.0
    #: Pivot trials: share whose contact is the observed object point nearest (across the
    #: direction) to the scripted contact on the end face away from the feature
    #: (sampling.pivot_contact, an oracle like the grasp trials' axis grasps), the
    #: direction aimed at the feature; the rest at a random visible point. Random pivots
    #: alone stood a slab up at the wall 5 times in 1,006 trials (verified).
    pivot_scripted_share: float = 0.5
    #: Pre-grasp placement: distance range (m) of the object from the feature.
    feature_distance: tuple[float, float] = (0.0, 0.25)
    #: The grasps' success rule for the labels (GraspConfig.max_slip, m): the object's
    #: origin must also move less than this in the hand. The default is the rule the
    #: shipped model was trained with (config.LABEL_MAX_SLIP); None: the paper's lift and
    #: turn alone, which the evaluation counts. Recorded with the physics of every kind.
    grasp_max_slip: float | None = LABEL_MAX_SLIP
    #: The success share training aims for; reported by `data stats` and used to
    #: reweight classes at training time (paper: 10k successes to 30k failures).
    target_success_share: float = 0.25

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"CollectConfig.kind must be one of {KINDS}, got {self.kind!r}")
        bad = [s for s in self.scenes if s not in TRAIN_SCENES]
        if bad or not self.scenes:
            raise ValueError(
                f"CollectConfig.scenes must be a non-empty subset of {TRAIN_SCENES}; {bad} are "
                "not training scenes (multi is only for evaluation)"
            )
        if not self.categories:
            default = SPLITS["hard"]["train"] + (
                SPLITS["easy"]["train"] if self.kind == "grasp" else []
            )
            object.__setattr__(self, "categories", tuple(default))
        train = set(SPLITS["hard"]["train"]) | set(SPLITS["easy"]["train"])
        held = [c for c in self.categories if c not in train]
        if held:
            raise ValueError(
                f"CollectConfig.categories {held} are not training categories; the unseen test "
                "categories are never collected"
            )
        object.__setattr__(self, "scenes", tuple(self.scenes))
        object.__setattr__(self, "categories", tuple(self.categories))
        if (
            self.axis_share + self.vertical_share > 1.0
            or self.axis_share_hard + self.vertical_share_hard > 1.0
        ):
            raise ValueError("CollectConfig axis_share + vertical_share must be <= 1")
        for name in (
            "near_feature_share",
            "pushed_share",
            "pushed_share_easy",
            "aligned_share",
            "axis_share",
            "vertical_share",
            "feature_share",
            "fitted_share",
            "pivot_share",
            "explore_share",
            "pivot_scripted_share",
            "target_success_share",
        ):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"CollectConfig.{name} must be in [0, 1], got {v}")
        for name in (
            "shapes_per_category",
            "scene_variants",
            "n_points",
            "shard_size",
            "grasps_per_state",
            "grasp_views",
            "proposal_grasps",
        ):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"CollectConfig.{name} must be >= 1")
        if self.shapes_per_category > EVAL_SHAPE_OFFSET:
            raise ValueError(
                f"CollectConfig.shapes_per_category must be <= {EVAL_SHAPE_OFFSET} (evaluation "
                f"draws its shapes from seed {EVAL_SHAPE_OFFSET} on), "
                f"got {self.shapes_per_category}"
            )
        if self.prior_pushes < 0:
            raise ValueError(f"CollectConfig.prior_pushes must be >= 0, got {self.prior_pushes}")
        if self.proposal_model and self.kind == "pivot":
            raise ValueError("CollectConfig.proposal_model is for grasp and pre-grasp trials")
        if self.grasp_views > 1 and self.kind != "grasp":
            raise ValueError("CollectConfig.grasp_views is for grasp trials (leave it at 1)")
        if self.loop_policy and self.kind != "grasp":
            raise ValueError("CollectConfig.loop_policy is for grasp trials")
        if self.loop_policy and self.proposal_model:
            raise ValueError(
                "CollectConfig.loop_policy and proposal_model exclude each other: loop-state "
                "trials take their proposals from the loop policy's grasp module"
            )
        if self.loop_pushes < 0:
            raise ValueError(f"CollectConfig.loop_pushes must be >= 0, got {self.loop_pushes}")
        if (self.proposal_model or self.loop_policy) and self.kind == "grasp":
            if self.proposal_grasps > self.grasps_per_state:
                raise ValueError(
                    f"CollectConfig.proposal_grasps ({self.proposal_grasps}) must be <= "
                    f"grasps_per_state ({self.grasps_per_state})"
                )
        lo, hi = self.feature_distance
        if not 0.0 <= lo <= hi:
            raise ValueError("CollectConfig.feature_distance must satisfy 0 <= lo <= hi")
        check_max_slip(self.grasp_max_slip, "CollectConfig.grasp_max_slip")

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CollectConfig:
        d = dict(d)
        for k in ("scenes", "categories", "feature_distance"):
            if k in d:
                d[k] = tuple(d[k])
        return cls(**d)


#: CollectConfig fields added after datasets were first written, with their defaults: a
#: dataset whose stored config lacks them resumes as if they were at these values.
ADDED_FIELDS = (
    "proposal_model",
    "proposal_grasps",
    "pivot_share",
    "fitted_share",
    "prior_pushes",
    "explore_share",
    "pivot_scripted_share",
    "loop_policy",
    "loop_pushes",
    "grasp_views",
    "grasp_max_slip",
)
ADDED_DEFAULTS = {f.name: f.default for f in fields(CollectConfig) if f.name in ADDED_FIELDS}


def labelling(cfg: CollectConfig) -> SimConfig:
    """The physics the trials run with: DEFAULT_SIM with the labels' grasp success rule
    (CollectConfig.grasp_max_slip)."""
    return labelling_sim(cfg.grasp_max_slip, DEFAULT_SIM)


@lru_cache(maxsize=512)
def cached_object(category: str, seed: int) -> ObjectSpec:
    """Procedural objects are deterministic; generating one costs up to ~0.3 s."""
    return make_object(category, seed)


@lru_cache(maxsize=512)
def cached_scene(name: str, seed: int) -> SceneSpec:
    return make_scene(name, seed)


@dataclass
class Trial:
    """One record. Arrays are per-observation; scalars go to the metadata columns."""

    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict = field(default_factory=dict)


def trial_rng(cfg: CollectConfig, index: int) -> np.random.Generator:
    return np.random.default_rng([int(cfg.seed), _KIND_SALT[cfg.kind], int(index)])


def _obs_arrays(obs: Observation, prefix: str) -> dict[str, np.ndarray]:
    """Points in the network frame (float16 is < 0.25 mm at the crop radius) + normals."""
    origin = network_frame(obs)
    return {
        f"{prefix}points": (obs.points - origin).astype(np.float16),
        f"{prefix}normals": obs.normals.astype(np.float16),
        f"{prefix}is_object": obs.is_object.astype(bool),
        f"{prefix}origin": np.asarray(origin, np.float64),
    }


def _camera(cfg: CollectConfig) -> CameraConfig:
    return CameraConfig(n_points=cfg.n_points)


#: Grasp trials: how far a preparatory push carries the object past a feature's entry
#: line, as a share of the object's extent along the push (edge: overhang; slot: drop in).
PAST_FEATURE = {"edge": (0.15, 0.55), "slot": (0.3, 0.9), "wall": (0.0, 0.2)}
#: Slope: the trailing end stops this far (m) before the plank's foot.
SLOPE_STOP = (0.003, 0.05)
#: Heading noise (rad) of preparatory pushes and of feature-aligned placements.
PREP_ANGLE_STD = math.radians(10.0)


def _aligned_yaw(feature, obj: ObjectSpec, rng: np.random.Generator) -> float:
    """A placement yaw with the object's long axis along ``feature``'s approach (noisy)."""
    ax, ay = feature.approach
    long_axis = int(np.argmax(obj.extents[:2]))  # 0: object x, 1: object y
    return math.atan2(ay, ax) - long_axis * math.pi / 2 + rng.normal(0.0, PREP_ANGLE_STD)


def _feature_push(
    scene: SceneSpec, obj: ObjectSpec, state: ObjectState, rng: np.random.Generator
) -> Push:
    """A push through the object's centre towards the nearest feature, carrying it onto
    the feature by a random amount (see PAST_FEATURE and SLOPE_STOP)."""
    feature, _, direction = scene.nearest_feature(state.position)
    ang = rng.normal(0.0, PREP_ANGLE_STD)
    c, s = math.cos(ang), math.sin(ang)
    u = np.array([c * direction[0] - s * direction[1], s * direction[0] + c * direction[1]])
    length = _fitted_length(feature, obj, state, u, rng)
    top = np.asarray(state.position) + np.array([0.0, 0.0, obj.extents[2] / 2])
    return Push(tuple(map(float, top)), tuple(map(float, u * length)))


#: Clip range (m) of a push length fitted to a feature.
FITTED_LENGTH_RANGE = (0.02, 0.45)


def _fitted_length(
    feature, obj: ObjectSpec, state: ObjectState, u: np.ndarray, rng: np.random.Generator
) -> float:
    """A push length along the unit xy vector ``u`` that carries the object onto
    ``feature`` by a random amount (see PAST_FEATURE and SLOPE_STOP), were it to slide
    along ``u`` without turning."""
    rot = Rotation.from_quat(np.roll(np.asarray(state.quat), -1))
    verts = rot.apply(obj.vertices) + np.asarray(state.position)
    along = (verts[:, :2] - np.asarray(feature.entry[:2])) @ u
    lead, trail = float(along.max()), float(along.min())
    if feature.kind == "slope":
        length = -trail - rng.uniform(*SLOPE_STOP)
    else:
        length = -lead + rng.uniform(*PAST_FEATURE[feature.kind]) * (lead - trail)
    return float(np.clip(length, *FITTED_LENGTH_RANGE))


def _wall_pivot(scene: SceneSpec, obj: ObjectSpec, state: ObjectState) -> tuple[ObjectState, bool]:
    """Stand an object lying against its nearest feature, a wall, with the scripted pivot;
    (state, whether it pivoted). Any other feature, an object too thin to press, or an
    unsafe pivot leaves the state as it was."""
    feature, _, direction = scene.nearest_feature(state.position)
    if feature.kind != "wall":
        return state, False
    toward = (float(direction[0]), float(direction[1]))
    try:
        after, out = pivot(scene, obj, state, Pivot(pivot_contact(obj, state, toward), toward))
    except ValueError:
        return state, False
    return (after, True) if out.safe else (state, False)


def _draw_setup(cfg: CollectConfig, rng: np.random.Generator):
    scene_name = str(rng.choice(cfg.scenes))
    category = str(rng.choice(cfg.categories))
    shape = int(rng.integers(0, cfg.shapes_per_category))
    scene_seed = int(rng.integers(0, cfg.scene_variants))
    scene = cached_scene(scene_name, scene_seed)
    obj = cached_object(category, shape)
    meta = {
        "scene": scene_name,
        "scene_seed": scene_seed,
        "category": category,
        "shape": shape,
        "hard": bool(obj.hard),
    }
    return scene, obj, meta


def _axis_grasp_at(
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    obs: Observation,
    rng: np.random.Generator,
    queue: list[Grasp],
) -> tuple[int, Grasp]:
    """The next axis-aligned grasp of ``queue`` (the state's candidates, shuffled, consumed
    so that one state's grasps try different ends) whose pre-grasp pose is collision-free,
    moved to the nearest visible object point and perturbed."""
    obj_idx = np.flatnonzero(obs.is_object)
    chosen = None
    while queue:
        g = queue.pop()
        d = np.linalg.norm(obs.points[obj_idx] - np.asarray(g.contact), axis=1)
        idx = int(obj_idx[int(np.argmin(d))])
        noise = Rotation.from_rotvec(rng.normal(0.0, AXIS_GRASP_NOISE / math.sqrt(3), size=3))
        rot = noise * Rotation.from_euler("xyz", g.euler)
        chosen = (idx, Grasp(tuple(map(float, obs.points[idx])), euler_of(rot)))
        if grasp_start_free(scene, obj, state, chosen[1]):
            break
    if chosen is None:  # every candidate used: start a new round
        queue.extend(_shuffled_axis_grasps(obj, state, rng))
        return _axis_grasp_at(scene, obj, state, obs, rng, queue)
    return chosen


def _shuffled_axis_grasps(
    obj: ObjectSpec, state: ObjectState, rng: np.random.Generator
) -> list[Grasp]:
    candidates = axis_grasps(obj, state)
    return [candidates[int(k)] for k in rng.permutation(len(candidates))]


def _vertical_grasp_at(obs: Observation, rng: np.random.Generator) -> tuple[int, Grasp]:
    """A near-vertical top-down grasp at a random upward-facing visible object point."""
    obj_idx = np.flatnonzero(obs.is_object)
    up = obj_idx[obs.normals[obj_idx, 2] > VERTICAL_MIN_NORMAL_Z]
    pool = up if len(up) else obj_idx
    idx = int(pool[int(rng.integers(0, len(pool)))])
    tilt = Rotation.from_rotvec(
        rng.normal(0.0, AXIS_GRASP_NOISE / math.sqrt(2), size=3) * [1, 1, 0]
    )
    rot = tilt * Rotation.from_euler("xyz", [math.pi, 0.0, rng.uniform(-math.pi, math.pi)])
    return idx, Grasp(tuple(map(float, obs.points[idx])), euler_of(rot))


@lru_cache(maxsize=2)
def _proposal_policy(path: str, full: bool = False):
    """A policy loaded once per process: ``full``, the policy directory at ``path`` (both
    modules: on-policy pushes, loop states); otherwise a grasp-only policy on the grasp
    module at ``path`` (on-policy grasp proposals)."""
    import multiprocessing

    import torch

    from preafford.learning.checkpoint import load_module
    from preafford.policy import PreAffordPolicy

    if multiprocessing.current_process().name != "MainProcess":
        torch.set_num_threads(1)  # one pool worker per core
    if full:
        return PreAffordPolicy.load(path)
    return PreAffordPolicy(None, load_module(Path(path), action="grasp"))


def _distinct_points(grasps, k: int, seen: set[int] | None = None) -> list:
    """The first ``k`` of ``grasps`` (best first) at points not in ``seen``, one per point."""
    seen = set() if seen is None else set(seen)
    out = []
    for g in grasps:
        if len(out) == k:
            break
        if g.point_index not in seen:
            seen.add(g.point_index)
            out.append(g)
    return out


def proposal_grasps(model: str, obs: Observation, k: int) -> list[tuple[int, Grasp, float]]:
    """The ``k`` best grasps of the module at ``model`` on ``obs``, at distinct points:
    (point index, grasp, C2 score after the collision check), best first."""
    props = _proposal_policy(str(model)).grasp_proposals(obs)
    return [(g.point_index, g.action, g.score) for g in _distinct_points(props, k)]


def loop_grasps(policy, obs: Observation, k: int) -> list[tuple[str, int, Grasp, float]]:
    """``k`` grasps of ``policy`` on ``obs``: the one its closed loop would execute (the
    grasp choice), then its best proposals at other points, best first."""
    props = policy.grasp_proposals(obs)
    if not props or k < 1:
        return []
    chosen = policy.choose_grasp(obs, props)
    rest = _distinct_points(props, k - 1, {chosen.point_index})
    return [("choice", chosen.point_index, chosen.action, chosen.score)] + [
        ("proposal", g.point_index, g.action, g.score) for g in rest
    ]


def _loop_state(
    cfg: CollectConfig,
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    rng: np.random.Generator,
) -> tuple[ObjectState, dict]:
    """Run the closed loop of ``cfg.loop_policy`` from ``state`` for up to k ~ U{0..
    loop_pushes} pushes, stopping where it would grasp; an unsafe push is undone and
    ends the loop (the state where it stopped is the last safe one). Returns that state
    and what happened on the way."""
    policy = _proposal_policy(str(cfg.loop_policy), True)
    budget = int(rng.integers(0, cfg.loop_pushes + 1))
    made, c2, stop = 0, [], "drawn"
    while True:
        # The loop's own observation rule (PolicyConfig.views; one view: observe + plan).
        _, plan = policy.observe_and_plan(scene, obj, state, int(rng.integers(0, 2**31 - 1)))
        c2.append(float(plan.c2_hat))
        if plan.verdict == "grasp":
            stop = plan.reason
            break
        if made >= budget:
            break
        act = pivot if isinstance(plan.action, Pivot) else push  # a pivot module's choice
        after, out = act(scene, obj, state, plan.action)
        if not out.safe:
            stop = "unsafe"
            break
        state, made = after, made + 1
    return state, {"loop_pushes": made, "loop_budget": budget, "loop_stop": stop, "loop_c2": c2}


def sample_training_grasps(
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    obs: Observation,
    rng: np.random.Generator,
    cfg: CollectConfig,
    k: int,
) -> list[tuple[str, int, Grasp]]:
    """Draw ``k`` grasps from the collection mixture: (sampler name, point index, grasp)."""
    axis, vertical = (
        (cfg.axis_share_hard, cfg.vertical_share_hard)
        if obj.hard
        else (cfg.axis_share, cfg.vertical_share)
    )
    obj_idx = np.flatnonzero(obs.is_object)
    queue = _shuffled_axis_grasps(obj, state, rng)
    out: list[tuple[str, int, Grasp]] = []
    for _ in range(k):
        u = rng.uniform()
        if u < axis:
            out.append(("axis", *_axis_grasp_at(scene, obj, state, obs, rng, queue)))
        elif u < axis + vertical:
            out.append(("vertical", *_vertical_grasp_at(obs, rng)))
        else:
            idx = int(obj_idx[int(rng.integers(0, len(obj_idx)))])
            out.append(("hemisphere", idx, sample_grasp(obs.points[idx], obs.normals[idx], rng)))
    return out


def grasp_trial(cfg: CollectConfig, index: int) -> Trial:
    if cfg.loop_policy:
        return _grasp_trial_at_loop_state(cfg, index)
    rng = trial_rng(cfg, index)
    scene, obj, meta = _draw_setup(cfg, rng)
    near = None
    if rng.uniform() < cfg.near_feature_share:
        near = str(rng.choice([f.name for f in scene.features]))
    will_push = bool(rng.uniform() < (cfg.pushed_share if obj.hard else cfg.pushed_share_easy))
    yaw = None
    if will_push and near is not None and rng.uniform() < cfg.aligned_share:
        yaw = _aligned_yaw(scene.feature(near), obj, rng)
    state = place(scene, obj, seed=int(rng.integers(0, 2**31 - 1)), near=near, yaw=yaw)
    pushed = pivoted = False
    if will_push:
        pushed_state, out = push(scene, obj, state, _feature_push(scene, obj, state, rng))
        if out.safe:
            state, pushed = pushed_state, True
    # Drawn only when enabled, so that datasets written before pivot_share keep their trials.
    if pushed and cfg.pivot_share > 0 and rng.uniform() < cfg.pivot_share:
        state, pivoted = _wall_pivot(scene, obj, state)
    obs = observe(scene, obj, state, seed=int(rng.integers(0, 2**31 - 1)), config=_camera(cfg))
    drawn: list[tuple[str, int, Grasp, float | None]] = []
    if cfg.proposal_model:
        drawn += [
            ("proposal", idx, g, score)
            for idx, g, score in proposal_grasps(cfg.proposal_model, obs, cfg.proposal_grasps)
        ]
    meta.update(near=near or "", pushed=pushed, pivoted=pivoted, aligned=yaw is not None)
    return _grasp_record(cfg, scene, obj, state, obs, rng, drawn, meta)


def _grasp_trial_at_loop_state(cfg: CollectConfig, index: int) -> Trial:
    """A grasp trial at a state the loop policy's closed loop reached (see loop_policy)."""
    rng = trial_rng(cfg, index)
    scene, obj, meta = _draw_setup(cfg, rng)
    feature, state = place_near_random_feature(scene, obj, rng, cfg.feature_distance)
    state, loop = _loop_state(cfg, scene, obj, state, rng)
    obs = observe(scene, obj, state, seed=int(rng.integers(0, 2**31 - 1)), config=_camera(cfg))
    policy = _proposal_policy(str(cfg.loop_policy), True)
    drawn = loop_grasps(policy, obs, cfg.proposal_grasps)
    meta.update(
        near=feature.name,
        pushed=loop["loop_pushes"] > 0,
        pivoted=False,
        aligned=False,
        **loop,
    )
    return _grasp_record(cfg, scene, obj, state, obs, rng, drawn, meta)


def _grasp_record(
    cfg: CollectConfig,
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    obs: Observation,
    rng: np.random.Generator,
    drawn: list[tuple[str, int, Grasp, float | None]],
    meta: dict,
) -> Trial:
    """Execute ``drawn`` and, to fill ``grasps_per_state``, the mixture's grasps from
    ``state``; the trial's arrays and its meta with one record per grasp."""
    drawn = list(drawn) + [
        (sampler, idx, g, None)
        for sampler, idx, g in sample_training_grasps(
            scene, obj, state, obs, rng, cfg, cfg.grasps_per_state - len(drawn)
        )
    ]
    grasps = []
    for sampler, idx, action, score in drawn:
        out = grasp(scene, obj, state, action, labelling(cfg))
        grasps.append(
            {
                "sampler": sampler,
                "score": score,
                "contact_index": idx,
                "contact": list(action.contact),
                "euler": list(action.euler),
                "success": bool(out.success),
                "lift": out.lift,
                "rotation": out.rotation,
                "slip": out.slip,
                "start_in_collision": out.flags.start_in_collision,
                "blew_up": out.flags.blew_up,
                "approach_blocked": out.approach_blocked,
            }
        )
    arrays = _obs_arrays(obs, "")
    arrays["state"] = np.asarray([*state.position, *state.quat], np.float64)
    contacts = [idx for _, idx, _, _ in drawn]
    for v in range(1, cfg.grasp_views):  # drawn after the grasps: one view changes nothing
        prefix = view_prefix(v)
        try:
            seen = observe(
                scene, obj, state, seed=int(rng.integers(0, 2**31 - 1)), config=_camera(cfg)
            )
        except ValueError:  # too little of the object in this view: no example from it
            arrays.update(_empty_obs(prefix, len(obs.points)))
            picks = [-1] * len(contacts)
        else:
            arrays.update(_obs_arrays(seen, prefix))
            picks = view_contacts(obs, seen, contacts)
        for g, pick in zip(grasps, picks, strict=True):
            g.setdefault("view_contacts", []).append(pick)
    successes = sum(g["success"] for g in grasps)
    meta.update(grasps=grasps, successes=successes, success=successes > 0)
    return Trial(arrays, meta)


def policy_push(policy, obs: Observation, explore: bool, rng: np.random.Generator):
    """The policy's push on ``obs``: its best clear one by C1, or (``explore``) the first
    clear one of its proposals in random order; None when the screen passes none."""
    maps = policy.affordance_maps(obs)
    pushes = policy.choose_pushes(obs, maps)
    if explore:
        pushes = [pushes[int(i)] for i in rng.permutation(len(pushes))]
    screened = policy.screen_pushes(obs, pushes)
    return screened[0] if screened and not screened[0].hazard else None


def _prior_pushes(
    cfg: CollectConfig,
    scene: SceneSpec,
    obj: ObjectSpec,
    state: ObjectState,
    rng: np.random.Generator,
) -> tuple[ObjectState, int]:
    """Up to ``cfg.prior_pushes`` of the policy's best clear pushes from ``state``."""
    policy = _proposal_policy(str(cfg.proposal_model), True)
    made = 0
    for _ in range(int(rng.integers(0, cfg.prior_pushes + 1))):
        obs = observe(scene, obj, state, seed=int(rng.integers(0, 2**31 - 1)), config=_camera(cfg))
        chosen = policy_push(policy, obs, False, rng)
        if chosen is None:
            break
        after, out = push(scene, obj, state, chosen.action)
        if not out.safe:  # undone: the recorded push starts from the last safe state
            break
        state, made = after, made + 1
    return state, made


def pregrasp_trial(cfg: CollectConfig, index: int) -> Trial:
    rng = trial_rng(cfg, index)
    scene, obj, meta = _draw_setup(cfg, rng)
    feature, state = place_near_random_feature(scene, obj, rng, cfg.feature_distance)
    cam = _camera(cfg)
    prior = 0
    if cfg.proposal_model:
        state, prior = _prior_pushes(cfg, scene, obj, state, rng)
    obs = observe(scene, obj, state, seed=int(rng.integers(0, 2**31 - 1)), config=cam)
    chosen = None
    if cfg.proposal_model:
        policy = _proposal_policy(str(cfg.proposal_model), True)
        explore = bool(rng.uniform() < cfg.explore_share)
        chosen = policy_push(policy, obs, explore, rng)
    preset = fitted = False
    if chosen is not None:
        idx, action = chosen.point_index, chosen.action
        sampler, score = ("explore" if explore else "policy"), float(chosen.score)
    else:
        sampler, score = "mixture", None
        obj_idx = np.flatnonzero(obs.is_object)
        idx = int(obj_idx[int(rng.integers(0, len(obj_idx)))])
        preset = bool(rng.uniform() < cfg.feature_share)
        near, _, toward = scene.nearest_feature(obs.points[idx])
        action = sample_push(obs.points[idx], rng, toward=toward if preset else None)
        # Drawn only when fitted lengths are on: the paper's mixture stays as it was.
        fitted = preset and cfg.fitted_share > 0.0 and bool(rng.uniform() < cfg.fitted_share)
        if fitted:
            u = np.asarray(action.displacement) / np.linalg.norm(action.displacement)
            length = _fitted_length(near, obj, state, u, rng)
            action = Push(action.contact, tuple(map(float, u * length)))
    after, out = push(scene, obj, state, action)
    arrays, observed_after = _before_after(cfg, scene, obj, obs, state, after, out, rng)
    meta.update(
        feature=feature.name,
        sampler=sampler,
        score=score,
        prior_pushes=prior,
        preset_direction=preset,
        fitted_length=fitted,
        contact_index=idx,
        contact=list(action.contact),
        displacement=list(action.displacement),
        gripper_object_displacement=out.gripper_object_displacement,
        **_outcome_meta(out, observed_after),
    )
    return Trial(arrays, meta)


def _before_after(
    cfg: CollectConfig,
    scene: SceneSpec,
    obj: ObjectSpec,
    obs: Observation,
    state: ObjectState,
    after: ObjectState,
    out,
    rng: np.random.Generator,
) -> tuple[dict[str, np.ndarray], bool]:
    """A pre-grasp trial's arrays: the observations and states before and after the
    action (the one after empty when the object fell, blew up or left the view)."""
    arrays = _obs_arrays(obs, "before_")
    after_seed = int(rng.integers(0, 2**31 - 1))
    observed_after = False
    if not (out.flags.fell_off or out.flags.blew_up):
        try:
            seen = observe(scene, obj, after, seed=after_seed, config=_camera(cfg))
            arrays.update(_obs_arrays(seen, "after_"))
            observed_after = True
        except ValueError:  # e.g. the object left the observed region
            pass
    if not observed_after:
        arrays.update(_empty_obs("after_", cfg.n_points))
    arrays["state_before"] = np.asarray([*state.position, *state.quat], np.float64)
    arrays["state_after"] = np.asarray([*after.position, *after.quat], np.float64)
    return arrays, observed_after


def _outcome_meta(out, observed_after: bool) -> dict:
    """The metadata a push's or a pivot's outcome gives the relay's penalties and flags."""
    return {
        "contacted": out.contacted,
        "moved": float(np.linalg.norm(out.object_displacement)),
        "rotation": out.rotation,
        "yaw_change": out.yaw_change,
        "fell_off": out.flags.fell_off,
        "gripper_collision": out.flags.gripper_collision,
        "start_in_collision": out.flags.start_in_collision,
        "blew_up": out.flags.blew_up,
        "safe": out.safe,
        "observed_after": observed_after,
    }


#: Pivot trials with a scripted contact: the observed point picked minimises its distance
#: across the direction plus this share of its distance along it (the line matters, the
#: point on it hardly: the fingers come along it from behind the object).
PIVOT_ALONG_WEIGHT = 0.1


def _pivot_direction(rng: np.random.Generator, toward: np.ndarray | None) -> np.ndarray:
    """A unit pivot direction: uniform, or around ``toward`` (sampling.sample_pivot's)."""
    return np.asarray(sample_pivot(np.zeros(3), rng, toward=toward).direction)


def pivot_trial(cfg: CollectConfig, index: int) -> Trial:
    """A wall pivot (an extension): the object placed near a random feature and, in
    ``pushed_share`` of the trials, first pushed onto it (against the wall, over the
    edge; ``aligned_share`` of those with the long axis along the push), the states where
    a pivot can stand it up. The contact is the point nearest the scripted one with the
    direction aimed at the feature (``pivot_scripted_share``), or a random visible object
    point with a direction uniform or (``feature_share``) aimed at the nearest feature."""
    rng = trial_rng(cfg, index)
    scene, obj, meta = _draw_setup(cfg, rng)
    feature = scene.feature(str(rng.choice([f.name for f in scene.features])))
    will_push = bool(rng.uniform() < cfg.pushed_share)
    yaw = None
    if will_push and rng.uniform() < cfg.aligned_share:
        yaw = _aligned_yaw(feature, obj, rng)
    seed = int(rng.integers(0, 2**31 - 1))
    state = place(scene, obj, seed=seed, near=feature.name, distance=cfg.feature_distance, yaw=yaw)
    prepared = False
    if will_push:
        pushed, out = push(scene, obj, state, _feature_push(scene, obj, state, rng))
        if out.safe:
            state, prepared = pushed, True
    obs = observe(scene, obj, state, seed=int(rng.integers(0, 2**31 - 1)), config=_camera(cfg))
    obj_idx = np.flatnonzero(obs.is_object)
    scripted = bool(rng.uniform() < cfg.pivot_scripted_share)
    if scripted:
        _, _, toward = scene.nearest_feature(state.position)
        u = _pivot_direction(rng, toward)
        try:
            oracle = np.asarray(pivot_contact(obj, state, u))
        except ValueError:  # no end face at that height along u (e.g. open scissors)
            scripted = False
    if scripted:
        # Nearest across the direction: the line the fingers come along.
        across = (obs.points[obj_idx, :2] - oracle[:2]) @ np.array([-u[1], u[0]])
        along = (obs.points[obj_idx, :2] - oracle[:2]) @ u
        idx = int(obj_idx[np.argmin(np.abs(across) + PIVOT_ALONG_WEIGHT * np.abs(along))])
        preset = True
    else:
        idx = int(obj_idx[int(rng.integers(0, len(obj_idx)))])
        preset = bool(rng.uniform() < cfg.feature_share)
        _, _, toward = scene.nearest_feature(obs.points[idx])
        u = _pivot_direction(rng, toward if preset else None)
    point = observed_pivot_point(obs.points, obs.is_object, idx)
    action = Pivot(point, (float(u[0]), float(u[1])))
    after, out = pivot(scene, obj, state, action)
    arrays, observed_after = _before_after(cfg, scene, obj, obs, state, after, out, rng)
    meta.update(
        feature=feature.name,
        sampler="scripted" if scripted else "mixture",
        prepared=prepared,
        aligned=yaw is not None,
        preset_direction=preset,
        contact_index=idx,
        contact=list(action.contact),
        direction=list(action.direction),
        tilt=out.tilt,
        # The fingertips ride the end face up by design: no relative displacement (p_d 1).
        gripper_object_displacement=0.0,
        reason=out.reason,
        **_outcome_meta(out, observed_after),
    )
    return Trial(arrays, meta)


def _empty_obs(prefix: str, n: int) -> dict[str, np.ndarray]:
    return {
        f"{prefix}points": np.zeros((n, 3), np.float16),
        f"{prefix}normals": np.zeros((n, 3), np.float16),
        f"{prefix}is_object": np.zeros(n, bool),
        f"{prefix}origin": np.zeros(3, np.float64),
    }


def run_trial(cfg: CollectConfig, index: int) -> Trial:
    """Run trial ``index``; an exception becomes an invalid trial carrying the error."""
    fn = {"grasp": grasp_trial, "pregrasp": pregrasp_trial, "pivot": pivot_trial}[cfg.kind]
    try:
        t = fn(cfg, index)
        t.meta.update(index=int(index), valid=True, error="")
        return t
    except Exception as exc:  # noqa: BLE001 - recorded, never fatal to the run
        tb = traceback.format_exception_only(type(exc), exc)[-1].strip()
        return Trial({}, {"index": int(index), "valid": False, "error": tb, "success": False})


# ---------------------------------------------------------------------------- running


@dataclass
class CollectReport:
    requested: int
    already_done: int
    collected: int
    invalid: int
    successes: int
    seconds: float
    interrupted: bool = False

    def to_dict(self) -> dict:
        return asdict(self)


def _outcome(trial: Trial, kind: str) -> bool:
    return bool(trial.meta.get("success" if kind == "grasp" else "safe"))


def _crashed(index: int) -> Trial:
    return Trial(
        {},
        {
            "index": index,
            "valid": False,
            "success": False,
            "error": "worker process crashed (the trial killed its process)",
        },
    )


def _local_results(cfg: CollectConfig, indices: list[int], workers: int, trial_fn=None):
    """Yield trials as they finish on a local process pool.

    When a worker process dies, the trials that were in flight are re-run one at a time
    in a fresh process, so exactly the trial that kills its process is recorded as
    invalid and every other one is still collected.
    """
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    trial_fn = trial_fn or run_trial
    if workers <= 1:
        for i in indices:
            yield trial_fn(cfg, i)
        return
    ctx = mp.get_context("spawn")  # no inherited PhysX/Embree state in the workers
    pending = list(reversed(indices))
    suspects: list[int] = []
    while pending or suspects:
        isolate = bool(suspects)
        queue = suspects if isolate else pending
        limit = 1 if isolate else workers * 4
        with ProcessPoolExecutor(1 if isolate else workers, mp_context=ctx) as ex:
            futures: dict = {}
            while queue or futures:
                while queue and len(futures) < limit:
                    i = queue.pop()
                    futures[ex.submit(trial_fn, cfg, i)] = i
                done, _ = wait(list(futures), return_when=FIRST_COMPLETED)
                broken = False
                for fut in done:
                    i = futures.pop(fut)
                    try:
                        yield fut.result()
                    except BrokenProcessPool:
                        broken = True
                        if isolate:
                            yield _crashed(i)
                        else:
                            suspects.append(i)
                if broken:
                    suspects.extend(futures.values())  # in flight when the pool died
                    ex.shutdown(cancel_futures=True)
                    break


def _ray_results(
    cfg: CollectConfig, indices: list[int], address: str | None, workers: int, trial_fn=None
):
    """Yield trials computed as Ray tasks (same trial function as the local pool)."""
    try:
        import ray
    except ImportError as exc:
        raise RuntimeError("the ray backend needs `pip install -e .[cluster]`") from exc
    started = False
    if not ray.is_initialized():
        ray.init(
            address=address,
            num_cpus=None if address else workers,
            include_dashboard=False,
            log_to_driver=False,
        )
        started = True
    remote = ray.remote(num_cpus=1, max_retries=1)(trial_fn or run_trial)
    try:
        refs = {remote.remote(cfg, i): i for i in indices[: workers * 8]}
        queue = list(reversed(indices[workers * 8 :]))
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1)
            for ref in ready:
                i = refs.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # noqa: BLE001 - worker died or the task failed
                    yield Trial(
                        {},
                        {
                            "index": i,
                            "valid": False,
                            "success": False,
                            "error": f"ray task failed: {type(exc).__name__}",
                        },
                    )
                if queue:
                    j = queue.pop()
                    refs[remote.remote(cfg, j)] = j
    finally:
        if started:
            ray.shutdown()


def collect(
    cfg: CollectConfig,
    out: Path,
    trials: int,
    *,
    start: int = 0,
    workers: int = 0,
    backend: str = "local",
    address: str | None = None,
    progress: bool = True,
    trial_fn=None,
) -> CollectReport:
    """Collect trials ``start .. start + trials - 1`` into ``out`` (resumable).

    ``trial_fn(cfg, index) -> Trial`` replaces :func:`run_trial` (it must be picklable);
    tests use it to inject crashes.
    """
    import os
    import time

    from preafford.learning.dataset import (
        contiguous_chunks,
        init_dataset,
        missing_indices,
        write_shard,
    )
    from preafford.progress import tqdm

    if trials < 1 or start < 0:
        raise ValueError("--trials must be >= 1 and --start >= 0")
    for model, full in ((cfg.proposal_model, cfg.kind == "pregrasp"), (cfg.loop_policy, True)):
        if not model:
            continue
        try:  # fail here, not in every trial (in-process trials reuse the loaded policy)
            _proposal_policy(str(model), full)
        except (OSError, ValueError) as exc:
            raise ValueError(f"proposal model {model!r}: {exc}") from exc
    workers = workers or os.cpu_count() or 1
    out = Path(out)
    init_dataset(out, cfg.kind, cfg.to_dict(), ADDED_DEFAULTS, sim=asdict(labelling(cfg)))
    wanted = list(range(start, start + trials))
    todo = missing_indices(out, wanted)
    # Shards are aligned to multiples of shard_size so reruns fill the same slots.
    chunks = []
    for chunk in contiguous_chunks(todo, cfg.shard_size):
        cur: list[int] = []
        for i in chunk:
            if cur and i // cfg.shard_size != cur[-1] // cfg.shard_size:
                chunks.append(cur)
                cur = []
            cur.append(i)
        chunks.append(cur)
    chunk_of = {i: k for k, c in enumerate(chunks) for i in c}
    buffers: dict[int, dict[int, Trial]] = {}
    report = CollectReport(trials, trials - len(todo), 0, 0, 0, 0.0)
    t0 = time.perf_counter()
    if backend == "local":
        results = _local_results(cfg, todo, workers, trial_fn)
    elif backend == "ray":
        results = _ray_results(cfg, todo, address, workers, trial_fn)
    else:
        raise ValueError(f"unknown backend {backend!r}: use local or ray")
    bar = tqdm(total=len(todo), disable=not progress, unit="trial", desc=f"collect {cfg.kind}")
    try:
        for trial in results:
            k = chunk_of[trial.meta["index"]]
            buffers.setdefault(k, {})[trial.meta["index"]] = trial
            report.collected += 1
            report.invalid += int(not trial.meta.get("valid", False))
            report.successes += int(_outcome(trial, cfg.kind))
            if len(buffers[k]) == len(chunks[k]):
                write_shard(out, cfg.kind, [buffers[k][i] for i in chunks[k]])
                del buffers[k]
            bar.update(1)
            label = "success" if cfg.kind == "grasp" else "safe"
            bar.set_postfix(
                {
                    f"{label}": f"{report.successes / report.collected:.2f}",
                    "invalid": report.invalid,
                },
                refresh=False,
            )
    except KeyboardInterrupt:
        report.interrupted = True
    finally:
        bar.close()
        close = getattr(results, "close", None)
        if close is not None:
            close()
    report.seconds = time.perf_counter() - t0
    return report
