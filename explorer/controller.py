"""The explorer's world state and every action on it, with no UI code (no viser import).

One :class:`Controller` holds one shared world: the scene, the object, the current
:class:`~preafford.sim.state.ObjectState`, its observation, both affordance maps, the
grasp proposals and c2_hat, the clicked contact point with its P1 proposals, the push
vector, an undo stack and the step history, and the :class:`~preafford.record.SessionRecorder`
that writes the session to one ``.rrd``. Physics and the model are only *called* here
(``preafford.sim`` and :class:`~preafford.policy.PreAffordPolicy`).

Every public method takes the controller's lock (a re-entrant lock: viser runs plain
``def`` callbacks in a thread pool, so two browser tabs may act at the same time; their
actions run one after the other), validates its input and raises ``ValueError`` with a
message meant for the user. Methods that change the world return a fresh :class:`WorldView`
snapshot (plain data) that the UI draws; :attr:`WorldView.version` orders snapshots.

Modes: ``"live"`` (acting on the world, recording) and ``"browse"`` (a loaded recording:
:meth:`browse` shows the state after any of its steps, :meth:`resume` continues from it
in a new recording).

After a grasp the object is in the gripper (or wherever the attempt left it): the world
is *terminal* until :meth:`undo` (back to the state before the grasp) or a new placement.
The same holds when the object left the table or can no longer be observed.
"""

from __future__ import annotations

import copy
import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from preafford.config import DEFAULT_SIM
from preafford.geometry import CATEGORIES, SCENES, ObjectSpec, SceneSpec, make_object, make_scene
from preafford.policy import (
    STOP_TEXT,
    AffordanceMaps,
    PreAffordPolicy,
    RunStep,
    ScoredGrasp,
    ScoredPush,
)
from preafford.record import RecordingError, Session, SessionRecorder
from preafford.sim import Grasp, GraspOutcome, ObjectState, Push, PushOutcome, grasp, place, push
from preafford.sim.camera import Observation
from preafford.sim.push_model import PushMotion, push_motion
from preafford.sim.state import finite_vector

__all__ = [
    "FLAG_NAMES",
    "Controller",
    "HistoryEntry",
    "Selection",
    "StepResult",
    "WorldView",
    "pick_point",
]

#: Largest seed accepted from the UI (seeds feed numpy's SeedSequence).
MAX_SEED = 2**31 - 1
#: Click picking: points within this distance (m) of the click ray are candidates ...
PICK_RADIUS = 0.015
#: ... and of those, the ones within this depth (m) of the front-most one compete on
#: their distance to the ray (so a click picks the visible surface, not what lies behind).
PICK_DEPTH_SLAB = 0.02
#: Shortest push the UI accepts (m); the simulator itself refuses below 0.1 mm.
MIN_PUSH_LENGTH = 0.001
#: Longest push (m): the simulator's own limit.
MAX_PUSH_LENGTH = DEFAULT_SIM.push.max_displacement
#: Most pushes one Auto run may be asked for (the policy's own limit is its max_steps).
MAX_AUTO_STEPS = 100
#: Grasp proposals kept in a view (drawn as gripper glyphs).
VIEW_GRASPS = 8
#: Observation seeds of a session: base * OBS_SEED_STRIDE + running count.
OBS_SEED_STRIDE = 1000
#: The safety flags of an outcome, in the order the UI lists them.
FLAG_NAMES = ("fell_off", "gripper_collision", "start_in_collision", "blew_up")
#: The object key the UI uses for a mesh loaded with --object-file.
FILE_OBJECT = "file"

Animate = Callable[[PushOutcome | GraspOutcome], None]


# --------------------------------------------------------------------------- data


@dataclass(frozen=True)
class Selection:
    """A clicked contact point (an object point of the current observation)."""

    index: int
    point: tuple[float, float, float]
    proposals: tuple[ScoredPush, ...]  # m1 P1 proposals at the point, best C1 first


@dataclass(frozen=True)
class HistoryEntry:
    """One line of the history panel: a step (push / grasp) or an undo."""

    kind: str  # "push", "grasp" or "undo"
    step: int  # recording step index (undo: the step it returned to, -1 = initial)
    source: str = ""  # user, proposal or policy
    c2_before: float | None = None
    c2_after: float | None = None
    summary: str = ""
    flags: tuple[str, ...] = ()
    undone: bool = False


@dataclass(frozen=True)
class StepResult:
    """What one executed step did."""

    index: int
    action: Push | Grasp
    source: str
    outcome: PushOutcome | GraspOutcome
    c2_before: float | None
    c2_after: float | None
    flags: tuple[str, ...]
    summary: str

    @property
    def success(self) -> bool:
        """Grasp: lifted and held; push: touched the object and stayed safe."""
        if isinstance(self.outcome, GraspOutcome):
            return bool(self.outcome.success)
        return bool(self.outcome.contacted and self.outcome.safe)


@dataclass(frozen=True)
class _Frame:
    """A world state on the undo stack with everything derived from it."""

    state: ObjectState
    step: int  # recording step that produced it (-1: the session's initial state)
    obs: Observation | None
    maps: AffordanceMaps | None
    grasps: tuple[ScoredGrasp, ...]
    c2_hat: float | None
    terminal: str = ""  # why no further action is possible from here ("" = it is)
    #: The grasp the policy would execute (PreAffordPolicy.choose_grasp); None: no grasps.
    chosen: ScoredGrasp | None = None


@dataclass(frozen=True)
class BrowseInfo:
    """A loaded recording: its path, step labels and the step being shown."""

    path: Path
    labels: tuple[str, ...]  # one per position: "initial state", then one per step
    position: int  # index into labels (0 = initial state, k = after step k - 1)


@dataclass(frozen=True)
class WorldView:
    """A snapshot of everything the UI draws (plain data, safe to read without the lock)."""

    version: int
    world_id: int  # changes when the scene or the object changes
    session_id: int  # changes with every new session (placement, load, resume, recording)
    mode: str  # "live" or "browse"
    scene: SceneSpec
    obj: ObjectSpec
    scene_name: str
    object_key: str  # category, or FILE_OBJECT
    seed: int
    placement_seed: int
    state: ObjectState
    obs: Observation | None
    maps: AffordanceMaps | None
    grasps: tuple[ScoredGrasp, ...]
    #: The grasp the policy would execute (drawn highlighted; the Grasp button runs it).
    chosen_grasp: ScoredGrasp | None
    c2_hat: float | None
    theta_g: float
    selection: Selection | None
    push_vector: tuple[float, float] | None
    push_source: str
    #: The current push is a narrow push (preafford.sim.state.Push.narrow: the gripper
    #: turned a quarter turn); a proposal's, or the user's choice.
    push_narrow: bool
    #: What the observation shows would make the current push unsafe (one of
    #: preafford.sim.screen.HAZARDS), "" for none, None with no push or no observation.
    push_hazard: str | None
    #: Where the quasi-static push model (preafford.sim.push_model, the screen's turn check)
    #: carries the object for the current push, None with no push or no observation.
    push_prediction: PushMotion | None
    terminal: str
    history: tuple[HistoryEntry, ...]
    recording: Path | None
    browse: BrowseInfo | None
    last_step: StepResult | None

    @property
    def verdict(self) -> str:
        """The necessity check in words."""
        if self.c2_hat is None:
            return "unknown (no observation)"
        if self.c2_hat >= self.theta_g:
            return "graspable: grasp directly"
        return "pre-grasp needed"


# --------------------------------------------------------------------------- validation


_finite = finite_vector


def check_seed(value: object, what: str = "seed") -> int:
    """An integer seed in [0, MAX_SEED]; anything else raises ValueError."""
    if isinstance(value, bool):
        raise ValueError(f"{what} must be an integer, got {value!r}")
    try:
        f = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what} must be an integer, got {value!r}") from exc
    if not math.isfinite(f) or f != int(f):
        raise ValueError(f"{what} must be a whole number, got {value!r}")
    if not 0 <= int(f) <= MAX_SEED:
        raise ValueError(f"{what} must be between 0 and {MAX_SEED}, got {int(f)}")
    return int(f)


def check_push_vector(dx: object, dy: object) -> tuple[float, float]:
    """A finite horizontal displacement within [MIN_PUSH_LENGTH, MAX_PUSH_LENGTH] m."""
    d = _finite([dx, dy], 2, "push vector (dx, dy)")  # type: ignore[list-item]
    length = float(np.hypot(*d))
    if length < MIN_PUSH_LENGTH:
        raise ValueError(
            f"push vector ({d[0]:.4f}, {d[1]:.4f}) m is shorter than {MIN_PUSH_LENGTH} m: "
            "give a direction and a length"
        )
    if length > MAX_PUSH_LENGTH:
        raise ValueError(f"push length {length:.3f} m exceeds the limit of {MAX_PUSH_LENGTH} m")
    return float(d[0]), float(d[1])


def pick_point(
    points: np.ndarray, origin: Sequence[float], direction: Sequence[float]
) -> int | None:
    """The point a ray picks: of the points within PICK_RADIUS of the ray (in front of its
    origin), those within PICK_DEPTH_SLAB of the front-most one compete on their distance
    to the ray. None when no point is near the ray. ValueError for a bad ray."""
    o = _finite(origin, 3, "ray origin")
    d = _finite(direction, 3, "ray direction")
    norm = float(np.linalg.norm(d))
    if norm < 1e-9:
        raise ValueError("ray direction must be non-zero")
    d = d / norm
    rel = np.asarray(points, np.float64) - o
    t = rel @ d
    perp = np.linalg.norm(rel - t[:, None] * d, axis=1)
    near = np.flatnonzero((perp <= PICK_RADIUS) & (t > 0))
    if len(near) == 0:
        return None
    front = near[t[near] <= t[near].min() + PICK_DEPTH_SLAB]
    return int(front[np.argmin(perp[front])])


# --------------------------------------------------------------------------- text


def outcome_flags(outcome: PushOutcome | GraspOutcome) -> tuple[str, ...]:
    """The safety flags set on an outcome (names from FLAG_NAMES), plus "no_contact"."""
    flags = [n for n in FLAG_NAMES if getattr(outcome.flags, n)]
    if isinstance(outcome, PushOutcome) and not outcome.contacted:
        flags.append("no_contact")
    return tuple(flags)


def outcome_summary(outcome: PushOutcome | GraspOutcome) -> str:
    """One line about what happened."""
    if isinstance(outcome, GraspOutcome):
        text = "grasp succeeded" if outcome.success else f"grasp failed: {outcome.reason}"
        return f"{text} (lift {outcome.lift:.3f} m)"
    moved = math.hypot(*outcome.object_displacement)
    return f"moved {moved:.3f} m, turned {math.degrees(outcome.rotation):.1f} deg"


# --------------------------------------------------------------------------- controller


class Controller:
    """The shared explorer world (see the module docstring)."""

    def __init__(
        self,
        policy: PreAffordPolicy,
        scene: str = "edge",
        category: str = "tablet",
        seed: int = 0,
        *,
        object_file: Path | str | None = None,
        recordings_dir: Path | str = Path("recordings"),
        meta: dict | None = None,
        recording: Session | None = None,
    ) -> None:
        """``recording`` (from read_session): start by browsing it instead of building
        (scene, category, seed)."""
        # The explorer and its recordings know pushes and grasps: the wall pivot module (an
        # extension, evaluated by `preafford evaluate`) stays off here.
        self.policy = policy.with_config(pivot=False) if policy.config.pivot else policy
        self.recordings_dir = Path(recordings_dir)
        self.meta = dict(meta or {})
        self._lock = threading.RLock()
        #: Why the last Auto run stopped pushing (preafford.policy.STOP_REASONS; "" before).
        self.auto_stop = ""
        self._version = 0
        self._world_id = 0
        self._session_id = 0
        self._file_obj: ObjectSpec | None = None
        if object_file is not None:
            self._file_obj = self._load_file_object(Path(object_file), category)
        self._recorder: SessionRecorder | None = None
        self._session: Session | None = None
        self._browse_position = 0
        self._mode = "live"
        self._closed = False
        # Set by _start_session; placeholders keep attribute types obvious.
        self._stack: list[_Frame] = []
        self._history: list[HistoryEntry] = []
        self._selection: Selection | None = None
        self._push_vector: tuple[float, float] | None = None
        self._push_source = "user"
        self._push_score: float | None = None
        self._push_narrow = False
        self._last_step: StepResult | None = None
        self._obs_count = 0
        # The selected push's screen verdict and predicted motion, for the inputs they were
        # computed from: view() is called on every UI event and both cost a push model run.
        self._preview_key: tuple | None = None
        self._preview: tuple[str | None, PushMotion | None] = (None, None)
        if recording is not None:
            self.open_recording(recording)
        else:
            self.load_world(scene, FILE_OBJECT if object_file is not None else category, seed)

    # ------------------------------------------------------------------ world
    @staticmethod
    def _load_file_object(path: Path, category: str) -> ObjectSpec:
        from preafford.geometry import load_object

        if not path.is_file():
            raise ValueError(f"{path}: no such mesh file")
        return load_object(path, category=category)

    @property
    def categories(self) -> tuple[str, ...]:
        """Object keys the UI offers (FILE_OBJECT first when a mesh file was given)."""
        import preafford.geometry.categories  # noqa: F401 - registers the generators

        names = tuple(sorted(CATEGORIES))
        return ((FILE_OBJECT,) if self._file_obj is not None else ()) + names

    def load_world(self, scene: str, category: str, seed: object) -> WorldView:
        """Build scene + object from (name, category, seed) and drop the object (placement
        seed = ``seed``); starts a new session and recording."""
        seed_i = check_seed(seed, "shape seed")
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}: choose one of {', '.join(SCENES)}")
        if category not in self.categories:
            raise ValueError(
                f"unknown object {category!r}: choose one of {', '.join(self.categories)}"
            )
        with self._lock:
            self._check_open()
            scene_spec = make_scene(scene, seed_i)
            if category == FILE_OBJECT:
                assert self._file_obj is not None
                obj = self._file_obj
            else:
                obj = make_object(category, seed_i)
            state = _place(scene_spec, obj, seed_i)
            self._scene_name, self._object_key, self._seed = scene, category, seed_i
            self._scene, self._obj = scene_spec, obj
            self._world_id += 1
            self._start_session(state, placement_seed=seed_i, extra_meta={})
            return self._view()

    def new_placement(self, placement_seed: object | None = None) -> WorldView:
        """Drop the object again (next placement seed, or the given one): a new session."""
        with self._lock:
            self._check_open()
            if placement_seed is None:
                seed_i = self._placement_seed + 1
                if seed_i > MAX_SEED:
                    seed_i = 0
            else:
                seed_i = check_seed(placement_seed, "placement seed")
            state = _place(self._scene, self._obj, seed_i)
            self._start_session(state, placement_seed=seed_i, extra_meta={})
            return self._view()

    def _start_session(self, state: ObjectState, placement_seed: int, extra_meta: dict) -> None:
        """Fresh recording, undo stack and history starting at ``state``."""
        self._close_recorder()
        self._session_id += 1
        self._mode = "live"
        self._session = None
        self._placement_seed = placement_seed
        self._obs_base = placement_seed
        self._obs_count = 0
        meta = {
            "app": "preafford-explorer",
            "scene": self._scene_name,
            "object": self._object_key,
            "seed": self._seed,
            "placement_seed": placement_seed,
            **self.meta,
            **extra_meta,
        }
        self._recorder = SessionRecorder(
            scene=self._scene,
            obj=self._obj,
            initial_state=state,
            recordings_dir=self.recordings_dir,
            meta=meta,
        )
        frame = self._frame(state, step=-1)
        self._stack = [frame]
        self._history = []
        self._last_step = None
        self._clear_selection()
        self._log_frame(frame)

    def _next_obs_seed(self) -> int:
        seed = (self._obs_base * OBS_SEED_STRIDE + self._obs_count) % (MAX_SEED + 1)
        self._obs_count += 1
        return seed

    def _frame(self, state: ObjectState, step: int, terminal: str = "") -> _Frame:
        """Observe ``state`` and evaluate both modules on it. An object that cannot be
        observed (off the table, out of the camera's crop) gives a terminal frame."""
        try:
            obs = self.policy.observe(self._scene, self._obj, state, self._next_obs_seed())
        except ValueError as exc:
            why = terminal or f"the object cannot be observed any more ({exc})"
            return _Frame(state, step, None, None, (), None, why)
        maps = self.policy.affordance_maps(obs)
        grasps = self.policy.grasp_proposals(obs, maps)
        c2_hat = float(np.mean([g.score for g in grasps])) if grasps else 0.0
        chosen = self.policy.choose_grasp(obs, grasps) if grasps else None
        shown = tuple(grasps[:VIEW_GRASPS])
        return _Frame(state, step, obs, maps, shown, c2_hat, terminal, chosen)

    def _log_frame(self, frame: _Frame) -> None:
        if self._recorder is None or frame.obs is None or frame.maps is None:
            return
        self._recorder.log_observation(
            frame.obs,
            heatmaps=frame.maps.heatmaps(),
            c2_hat=frame.c2_hat,
        )

    # ------------------------------------------------------------------ selection
    def _clear_selection(self) -> None:
        self._selection = None
        self._push_vector = None
        self._push_source = "user"
        self._push_score = None
        self._push_narrow = False

    def _live_frame(self, what: str) -> _Frame:
        """The top frame, checked to allow ``what``."""
        self._check_open()
        if self._mode != "live":
            raise ValueError(
                f"cannot {what} while browsing a recording: press 'Resume from this step' first"
            )
        frame = self._stack[-1]
        if frame.terminal:
            raise ValueError(f"cannot {what}: {frame.terminal}")
        return frame

    def select_ray(self, origin: Sequence[float], direction: Sequence[float]) -> WorldView:
        """Select the observed point a click ray hits (see :func:`pick_point`). It must be
        an object point; an environment point or empty space raises ValueError saying so."""
        with self._lock:
            frame = self._live_frame("select a contact point")
            if frame.obs is None:
                raise ValueError("there is no observation to pick from")
            index = pick_point(frame.obs.points, origin, direction)
            if index is None:
                raise ValueError(
                    "no observed point there: click on the coloured points of the object"
                )
            return self._select(frame, index)

    def select_index(self, index: object) -> WorldView:
        """Select observed point ``index`` (it must be an object point)."""
        with self._lock:
            frame = self._live_frame("select a contact point")
            if frame.obs is None:
                raise ValueError("there is no observation to pick from")
            n = len(frame.obs.points)
            if isinstance(index, bool) or not isinstance(index, int | np.integer):
                raise ValueError(f"point index must be an integer, got {index!r}")
            if not 0 <= int(index) < n:
                raise ValueError(f"point index {index} is out of range 0..{n - 1}")
            return self._select(frame, int(index))

    def _select(self, frame: _Frame, index: int) -> WorldView:
        assert frame.obs is not None
        if not frame.obs.is_object[index]:
            box = int(frame.obs.box_index[index])
            what = self._scene.boxes[box].name if 0 <= box < len(self._scene.boxes) else "scene"
            raise ValueError(
                f"that point is on the environment ({what}), not on the object: "
                "click on the object to choose the contact point"
            )
        proposals = tuple(self.policy.push_proposals_at(frame.obs, index))
        if self.policy.config.push_screen:  # mark them all; the best clear one is adopted
            for p in proposals:
                p.hazard = self.policy.screen_push(frame.obs, p)
        point = tuple(float(v) for v in frame.obs.points[index])
        self._selection = Selection(index, point, proposals)  # type: ignore[arg-type]
        first = next((p for p in proposals if not p.hazard), proposals[0] if proposals else None)
        if first is not None and math.hypot(*first.displacement) >= MIN_PUSH_LENGTH:
            self._adopt(first)
        return self._changed()

    def _adopt(self, proposal: ScoredPush, source: str = "proposal") -> None:
        self._push_vector = check_push_vector(*proposal.displacement)
        self._push_source = source
        self._push_score = proposal.score
        self._push_narrow = proposal.narrow

    def set_push_vector(self, dx: object, dy: object) -> WorldView:
        """Set the push displacement (m) from the drag handle or the numeric fields."""
        vec = check_push_vector(dx, dy)
        with self._lock:
            self._live_frame("set a push")
            if self._selection is None:
                raise ValueError("click on the object first to choose the contact point")
            self._push_vector = vec
            self._push_source = "user"
            self._push_score = None
            return self._changed()

    def set_push_narrow(self, narrow: object) -> WorldView:
        """Push with the gripper turned a quarter turn (True: a narrow push, see
        preafford.sim.state.Push) or as the paper does (False)."""
        if not isinstance(narrow, bool):
            raise ValueError(f"narrow must be True or False, got {narrow!r}")
        with self._lock:
            self._live_frame("set a push")
            if self._push_narrow != narrow:
                self._push_narrow = narrow
                self._push_source = "user"
            return self._changed()

    def use_proposal(self, rank: int = 0) -> WorldView:
        """Take the ``rank``-th best P1 proposal at the selected point as the push vector."""
        with self._lock:
            self._live_frame("use a proposal")
            if self._selection is None:
                raise ValueError("click on the object first to choose the contact point")
            props = self._selection.proposals
            if not 0 <= rank < len(props):
                raise ValueError(f"proposal rank must be in 0..{len(props) - 1}, got {rank}")
            self._adopt(props[rank])
            return self._changed()

    def suggest(self) -> tuple[WorldView, str]:
        """What the policy would do next from the current state, without doing it: for a
        push, its contact point is selected and its displacement becomes the push vector
        (source "policy"; Run push executes it); for a grasp, the highlighted grasp is the
        one it would execute. Returns the view and the plan's reason in words."""
        with self._lock:
            frame = self._live_frame("ask the policy")
            if frame.obs is None:
                raise ValueError("there is no observation to plan on")
            plan = self.policy.plan(frame.obs)
            # The same grasp check (PolicyConfig.verify_views) as the closed loop's.
            plan = self.policy.verified(
                self._scene, self._obj, frame.state, frame.obs, plan, frame.obs.seed
            )
            c2 = f"c2_hat {plan.c2_hat:.2f} against theta_g {plan.theta_g:.2f}"
            if plan.verification:
                c2 += f"; C2 of its grasp from {len(plan.verification)} fresh views " + (
                    ", ".join("unseen" if math.isnan(s) else f"{s:.2f}" for s in plan.verification)
                )
                if plan.rejected:
                    c2 += f", below verify_score {self.policy.config.verify_score:.2f}"
            if plan.verdict == "grasp":
                why = STOP_TEXT.get(plan.reason, plan.reason)
                return self._changed(), f"it would grasp ({why}; {c2})"
            action = plan.action
            best = plan.push_proposals[0] if plan.push_proposals else None
            if not isinstance(action, Push) or best is None or best.action != action:
                raise ValueError("the policy's next step is not a push the explorer can show")
            self._select(frame, best.point_index)
            self._adopt(best, source="policy")
            dx, dy = best.displacement
            text = (
                f"it would push {math.hypot(dx, dy):.3f} m from the selected point "
                f"(C1 {best.score:.3f}, the best clear push of {len(plan.push_proposals)}; {c2})"
            )
            return self._changed(), text

    # ------------------------------------------------------------------ steps
    def push(self, animate: Animate | None = None) -> StepResult:
        """Run the push (selected point, push vector) in SAPIEN; re-observe; log the step.

        ``animate(outcome)`` (optional) runs in a helper thread while the new state is
        observed and evaluated, and is joined before this returns.
        """
        with self._lock:
            frame = self._live_frame("push")
            if self._selection is None:
                raise ValueError("click on the object first to choose the contact point")
            if self._push_vector is None:
                raise ValueError("set a push vector first (drag the handle or type dx, dy)")
            action = Push(self._selection.point, self._push_vector, self._push_narrow)
            scores = {"c1": self._push_score} if self._push_score is not None else {}
            _, outcome = push(self._scene, self._obj, frame.state, action)
            return self._apply(action, outcome, self._push_source, frame.c2_hat, scores, animate)

    def grasp(self, at_selection: bool = False, animate: Animate | None = None) -> StepResult:
        """Try the grasp the policy would choose from the necessity check's proposals (or
        from the P2 proposals at the selected point with ``at_selection``); the world is
        terminal afterwards."""
        with self._lock:
            frame = self._live_frame("grasp")
            if frame.obs is None:
                raise ValueError("there is no observation to plan a grasp on")
            if at_selection:
                if self._selection is None:
                    raise ValueError("click on the object first to choose the grasp point")
                props = self.policy.grasp_proposals_at(frame.obs, self._selection.index)
                best = self.policy.choose_grasp(frame.obs, props) if props else None
            else:
                best = frame.chosen
            if best is None:
                raise ValueError("the grasp module proposed no grasp for this observation")
            outcome = grasp(self._scene, self._obj, frame.state, best.action)
            return self._apply(
                best.action, outcome, "proposal", frame.c2_hat, {"c2": best.score}, animate
            )

    def auto(
        self,
        animate: Animate | None = None,
        on_step: Callable[[StepResult], None] | None = None,
        max_steps: int | None = None,
    ) -> list[StepResult]:
        """Run the closed-loop policy from the current state (pushes until c2_hat >= theta_g
        or the step limit, then a grasp); every step is logged and animated."""
        if max_steps is not None and (
            isinstance(max_steps, bool)
            or not isinstance(max_steps, int)
            or not 0 <= max_steps <= MAX_AUTO_STEPS
        ):
            raise ValueError(
                f"max_steps must be an integer in 0..{MAX_AUTO_STEPS}, got {max_steps!r}"
            )
        with self._lock:
            frame = self._live_frame("run the policy")
            results: list[StepResult] = []

            def step_done(step: RunStep) -> None:
                c2_before = self._stack[-1].c2_hat
                result = self._apply(
                    step.action, step.outcome, "policy", c2_before, step.scores, animate
                )
                results.append(result)
                if on_step is not None:
                    on_step(result)

            run = self.policy.run(
                self._scene,
                self._obj,
                frame.state,
                seed=self._next_obs_seed(),
                max_steps=max_steps,
                on_step=step_done,
            )
            self.auto_stop = run.stop
            return results

    def _apply(
        self,
        action: Push | Grasp,
        outcome: PushOutcome | GraspOutcome,
        source: str,
        c2_before: float | None,
        scores: dict,
        animate: Animate | None,
    ) -> StepResult:
        """Animate (concurrently) while deriving the next frame; log; push it on the stack."""
        errors: list[BaseException] = []
        thread = None
        if animate is not None:

            def run_animation() -> None:
                try:
                    animate(outcome)
                except BaseException as exc:  # noqa: BLE001 - reported after the join
                    errors.append(exc)

            thread = threading.Thread(target=run_animation, name="explorer-animate", daemon=True)
            thread.start()
        assert self._recorder is not None
        step_index = self._recorder.next_step
        flags = outcome_flags(outcome)
        if isinstance(outcome, GraspOutcome):
            verdict = "succeeded" if outcome.success else "failed"
            why = (
                f"the grasp {verdict}; the object is where the attempt left it: "
                "press Undo to return to the state before the grasp, or New placement"
            )
            prev = self._stack[-1]
            frame = _Frame(
                outcome.state_after, step_index, prev.obs, prev.maps, (), None, terminal=why
            )
        elif outcome.flags.fell_off:
            frame = _Frame(
                outcome.state_after,
                step_index,
                None,
                None,
                (),
                None,
                "the object fell off the table: press Undo or New placement",
            )
        else:
            frame = self._frame(outcome.state_after, step_index)
        if thread is not None:
            thread.join()
        c2_after = frame.c2_hat if not isinstance(outcome, GraspOutcome) else None
        index = self._recorder.log_step(
            action, outcome, source=source, c2_before=c2_before, c2_after=c2_after, scores=scores
        )
        if not isinstance(outcome, GraspOutcome):
            self._log_frame(frame)
        self._stack.append(frame)
        result = StepResult(
            index=index,
            action=action,
            source=source,
            outcome=outcome,
            c2_before=c2_before,
            c2_after=c2_after,
            flags=flags,
            summary=outcome_summary(outcome),
        )
        self._history.append(
            HistoryEntry(
                kind="push" if isinstance(action, Push) else "grasp",
                step=index,
                source=source,
                c2_before=c2_before,
                c2_after=c2_after,
                summary=result.summary,
                flags=flags,
            )
        )
        self._last_step = result
        self._clear_selection()
        self._changed()
        if errors:
            raise RuntimeError(f"the animation failed: {errors[0]!r}") from errors[0]
        return result

    def undo(self) -> WorldView:
        """Return to the state before the last step that is not undone yet."""
        with self._lock:
            self._check_open()
            if self._mode != "live":
                raise ValueError("nothing to undo while browsing a recording")
            if len(self._stack) < 2:
                raise ValueError("nothing to undo: this is the session's initial state")
            popped = self._stack.pop()
            top = self._stack[-1]
            assert self._recorder is not None
            self._recorder.log_undo(top.step)
            self._log_frame(top)
            if top.obs is not None:
                self.policy.encode(top.obs)  # so the next click's proposals are quick
            self._history = [
                replace(h, undone=True) if h.kind != "undo" and h.step == popped.step else h
                for h in self._history
            ]
            self._history.append(HistoryEntry(kind="undo", step=top.step))
            self._last_step = None
            self._clear_selection()
            return self._changed()

    # ------------------------------------------------------------------ recordings
    def open_recording(self, session: Session) -> WorldView:
        """Browse a recording read with :func:`preafford.record.read_session`, showing the
        state after its last step. Closes the current session's recording."""
        if not isinstance(session, Session):
            raise ValueError(f"expected a Session from read_session, got {type(session).__name__}")
        with self._lock:
            self._check_open()
            self._close_recorder()
            self._session_id += 1
            self._session = session
            self._mode = "browse"
            self._scene, self._obj = session.scene, session.obj
            self._scene_name = session.scene.name
            self._object_key = session.obj.category
            self._seed = int(session.scene.seed)
            self._placement_seed = 0
            self._obs_base = 0
            self._world_id += 1
            self._history = [
                HistoryEntry(
                    kind=s.type,
                    step=s.index,
                    source=s.source,
                    c2_before=s.c2_before,
                    c2_after=s.c2_after,
                    summary=_logged_summary(s.outcome),
                    flags=_logged_flags(s.outcome),
                )
                for s in session.steps
            ]
            self._last_step = None
            self._clear_selection()
            return self._browse_to(len(session.steps))

    def open_recording_file(self, path: Path | str) -> WorldView:
        """Read ``path`` and browse it; RecordingError (a ValueError) for a bad file."""
        from preafford.record import read_session

        return self.open_recording(read_session(path))

    def browse(self, position: object) -> WorldView:
        """Show the state at ``position`` (0: initial state, k: after step k - 1)."""
        with self._lock:
            self._check_open()
            if self._mode != "browse" or self._session is None:
                raise ValueError("no recording is loaded")
            n = len(self._session.steps)
            if isinstance(position, bool) or not isinstance(position, int | np.integer):
                raise ValueError(f"step position must be an integer, got {position!r}")
            if not 0 <= int(position) <= n:
                raise ValueError(f"step position must be in 0..{n}, got {position}")
            return self._browse_to(int(position))

    def _browse_state(self, position: int) -> tuple[ObjectState, str]:
        """(state to show, note) at a browse position; after a grasp, its start state."""
        assert self._session is not None
        if position == 0:
            return self._session.initial_state, ""
        step = self._session.steps[position - 1]
        if step.type == "grasp":
            return step.state_before, "after a grasp: showing (and resuming from) its start state"
        return step.state_after, ""

    def _browse_to(self, position: int) -> WorldView:
        state, note = self._browse_state(position)
        self._browse_position = position
        self._obs_count = position
        frame = self._frame(state, step=position - 1)
        self._stack = [replace(frame, terminal=frame.terminal or note)]
        return self._changed()

    def resume(self) -> WorldView:
        """Continue from the browsed step in a new live session (a new recording)."""
        with self._lock:
            self._check_open()
            if self._mode != "browse" or self._session is None:
                raise ValueError("no recording is loaded: there is nothing to resume")
            session, position = self._session, self._browse_position
            state, _ = self._browse_state(position)
            self._start_session(
                state,
                placement_seed=self._placement_seed,
                extra_meta={"resumed_from": str(session.path), "resumed_at_position": position},
            )
            return self._view()

    # ------------------------------------------------------------------ views & life
    def _changed(self) -> WorldView:
        self._version += 1
        return self._view()

    def view(self) -> WorldView:
        """The current snapshot."""
        with self._lock:
            return self._view()

    def _view(self) -> WorldView:
        top = self._stack[-1]
        browse = None
        if self._mode == "browse" and self._session is not None:
            labels = ("initial state",) + tuple(
                f"after step {s.index}: {s.type} ({s.source})" for s in self._session.steps
            )
            browse = BrowseInfo(self._session.path, labels, self._browse_position)
        hazard, prediction = self._push_preview(top.obs)
        return WorldView(
            version=self._version,
            world_id=self._world_id,
            session_id=self._session_id,
            mode=self._mode,
            scene=self._scene,
            obj=self._obj,
            scene_name=self._scene_name,
            object_key=self._object_key,
            seed=self._seed,
            placement_seed=self._placement_seed,
            state=top.state,
            obs=top.obs,
            maps=top.maps,
            grasps=top.grasps,
            chosen_grasp=top.chosen,
            c2_hat=top.c2_hat,
            theta_g=float(self.policy.config.theta_g),
            selection=self._selection,
            push_vector=self._push_vector,
            push_source=self._push_source,
            push_narrow=self._push_narrow,
            push_hazard=hazard,
            push_prediction=prediction,
            terminal=top.terminal,
            history=tuple(copy.copy(self._history)),
            recording=self._recorder.path if self._recorder is not None else None,
            browse=browse,
            last_step=self._last_step,
        )

    def _push_preview(self, obs: Observation | None) -> tuple[str | None, PushMotion | None]:
        """(screen verdict, predicted motion) of the selected push on ``obs``; (None, None)
        without one. Computed once per selection, push and observation."""
        if self._selection is None or self._push_vector is None or obs is None:
            return None, None
        point, vector, narrow = self._selection.point, self._push_vector, self._push_narrow
        # The key holds obs and the policy themselves, so that their ids cannot be reused.
        key = (obs, self.policy, tuple(np.asarray(point, float)), vector, narrow)
        cached = self._preview_key
        if cached is None or not (
            cached[0] is obs and cached[1] is self.policy and cached[2:] == key[2:]
        ):
            hazard = self.policy.push_hazard(obs, point, vector, narrow=narrow)
            motion = push_motion(obs.points[obs.is_object], point, vector, narrow=narrow)
            self._preview_key, self._preview = key, (hazard, motion)
        return self._preview

    @property
    def recording_path(self) -> Path | None:
        """The .rrd of the live session (None while browsing)."""
        with self._lock:
            return self._recorder.path if self._recorder is not None else None

    @property
    def lock(self) -> threading.RLock:
        """The lock serialising every action (the UI holds it to read consistent state)."""
        return self._lock

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError("the explorer session is closed")

    def _close_recorder(self) -> None:
        if self._recorder is not None:
            self._recorder.close()
            self._recorder = None

    def close(self) -> None:
        """Close the recording (writes its footer); idempotent."""
        with self._lock:
            self._close_recorder()
            self._closed = True

    def __enter__(self) -> Controller:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _place(scene: SceneSpec, obj: ObjectSpec, seed: int) -> ObjectState:
    """place(), with "no valid drop found" as a ValueError the user can act on."""
    try:
        return place(scene, obj, seed=seed)
    except RuntimeError as exc:
        raise ValueError(f"{exc}: try another seed or object") from exc


def _logged_flags(d: dict) -> tuple[str, ...]:
    flags = [n for n in FLAG_NAMES if (d.get("flags") or {}).get(n)]
    if d.get("type") != "grasp" and not d.get("contacted", True):
        flags.append("no_contact")
    return tuple(flags)


def _logged_summary(d: dict) -> str:
    if d.get("type") == "grasp":
        text = "grasp succeeded" if d.get("success") else f"grasp failed: {d.get('reason', '')}"
        return f"{text} (lift {float(d.get('lift', 0.0)):.3f} m)"
    dx, dy = d.get("object_displacement", (0.0, 0.0))
    return (
        f"moved {math.hypot(dx, dy):.3f} m, turned {math.degrees(d.get('rotation', 0.0)):.1f} deg"
    )


def load_recording(path: Path | str) -> Session:
    """read_session with the error type the CLI reports (RecordingError)."""
    from preafford.record import read_session

    try:
        return read_session(path)
    except RecordingError:
        raise
    except OSError as exc:
        raise RecordingError(f"{path}: {exc}") from exc
