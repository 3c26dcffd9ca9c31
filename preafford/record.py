"""Rerun recordings of sessions, reading them back, and replaying them in SAPIEN.

A *session* is one scene + one object + an initial :class:`~preafford.sim.state.ObjectState`
+ a sequence of steps (a push or a grasp with its outcome), possibly with undo markers.
:class:`SessionRecorder` writes one ``.rrd`` file per session (Rerun SDK 0.41);
:func:`read_session` reads it back, :func:`replay` re-executes it in SAPIEN and reports
the pose deviation per step, :func:`summary_table` / :func:`format_summary` list the steps.

Entity layout (see also README, "Recordings (Rerun)")
-----------------------------------------------------
=============================  ==================================================================
``/session``                   static TextDocument (JSON): the session record (scene name, seed,
                               yaw and boxes; object provenance ``ObjectSpec.to_dict()`` and
                               physical properties; initial state; the full SimConfig and its
                               hash; ``meta``; format tag :data:`SESSION_FORMAT`)
``/session/object_geometry``   static AnyValues: the object's exact float64 geometry
                               (``vertices``, ``faces``, ``part_sizes``, ``part_vertices``) from
                               which :func:`read_session` rebuilds the ObjectSpec
``/world``                     static view coordinates (right-handed, z up, metres)
``/world/scene/<box>``         static Boxes3D per scene box (pose, half size, ``Box.color``)
``/world/object``              Transform3D over time: the object pose (``step`` + ``sim_time``)
``/world/object/mesh``         static Mesh3D in the object's own frame
``/world/gripper``             Transform3D over time: the grasp frame of the gripper
``/world/gripper/palm``        static Boxes3D (GripperConfig.palm_size) in the gripper frame
``/world/gripper/finger_pos``  Transform3D over time: the +y finger's opening offset
  ``.../finger_pos/box``       static Boxes3D of the finger (also ``finger_neg``)
``/world/observation/points``  Points3D of the observed cloud, camera colours (``step``)
``/world/observation/<map>``   Points3D coloured by a heatmap (:func:`heatmap_colors`, viridis
                               over [0, 1]) + AnyValues ``score`` (float32), e.g. ``pregrasp``
``/world/actions/push``        Arrows3D from the contact point along the displacement
``/world/actions/grasp``       LineStrips3D: approach line, closing axis and gripper x axis
``/actions``                   AnyValues per step: ``type``, ``source``, ``contact_point``,
                               ``displacement`` or ``euler``, ``index`` and ``record`` (JSON)
``/outcomes``                  AnyValues per step: ``success``, ``safe``, flags, ``moved``,
                               ``rotation``, ``lift``, ``slip``, ``state_after_*``, ``record``
``/undo``                      AnyValues per undo: ``to_step``, ``before_step``, ``undo_index``
``/metrics/c2_hat``            Scalars: the graspability estimate of each observation
``/metrics/c2_before|after``   Scalars: c2_hat before / after each step
``/metrics/scores/<key>``      Scalars: numeric entries of a step's ``scores``
``/log``                       TextLog: one line per step and per undo
=============================  ==================================================================

Timelines: ``step`` (sequence; step ``i`` holds the observation made before step ``i``, its
action, its outcome and - for the object and gripper - the poses during and after it; an
undo marker is logged at the index of the step that follows it) and ``sim_time``
(duration; every step's trajectory is placed after the previous one, 0.2 s apart, so
steps never overlap). Readback never uses the float32 transforms: exact float64 values
live in the JSON ``record`` fields.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import math
import os
import re
import signal
import struct
import tempfile
import threading
import uuid
import warnings
import weakref
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from preafford.config import (
    DEFAULT_SIM,
    GraspConfig,
    GripperConfig,
    PhysicsConfig,
    PivotConfig,
    PushConfig,
    SimConfig,
)
from preafford.geometry.objects import ObjectSpec
from preafford.geometry.scenes import SceneSpec, make_scene
from preafford.sim.primitives import GraspOutcome, PushOutcome, grasp, grasp_pose, push
from preafford.sim.state import Grasp, ObjectState, Push, action_from_dict

__all__ = [
    "HEATMAP_COLORMAP",
    "SESSION_FORMAT",
    "RecordingError",
    "ReplayReport",
    "Session",
    "SessionRecorder",
    "StepDeviation",
    "StepRecord",
    "UndoMarker",
    "default_blueprint",
    "format_summary",
    "format_table",
    "heatmap_colors",
    "read_session",
    "record_run",
    "replay",
    "sim_config_hash",
    "summary_table",
]

#: Format tag of the session record; bumped when the layout changes incompatibly.
SESSION_FORMAT = "preafford.session/1"
#: Gap (s) on the ``sim_time`` timeline between consecutive steps.
STEP_GAP = 0.2
#: Gripper samples above this height (m) are the "parked" pose a push ends with
#: (teleported out of the way); they are not logged, the gripper stays where it was.
PARK_Z = 2.0
#: Where the gripper is shown before the first step: this far (m) above the object.
HOME_HEIGHT = 0.3
#: Colormap of heatmaps: viridis (matplotlib's table sampled at 9 anchors, linearly
#: interpolated): 0 -> dark purple, 0.5 -> teal, 1 -> yellow. Values are clipped to [0, 1].
HEATMAP_COLORMAP = "viridis"
_VIRIDIS = np.array(
    [
        [0.267004, 0.004874, 0.329415],
        [0.282623, 0.140926, 0.457517],
        [0.253935, 0.265254, 0.529983],
        [0.206756, 0.371758, 0.553117],
        [0.163625, 0.471133, 0.558148],
        [0.127568, 0.566949, 0.550556],
        [0.134692, 0.658636, 0.517649],
        [0.266941, 0.748751, 0.440573],
        [0.993248, 0.906157, 0.143936],
    ]
)
_SOURCES = ("user", "proposal", "policy")
_OK_COLOR = (40, 180, 70)
_BAD_COLOR = (220, 50, 40)
_PUSH_COLOR = (255, 140, 0)
_NAME_RE = re.compile(r"[^A-Za-z0-9_.-]+")
_READ_ENTITIES = ("/session", "/session/object_geometry", "/actions", "/outcomes", "/undo")


class RecordingError(ValueError):
    """A file that is not a readable PreAfford session recording; the message names it."""


# --------------------------------------------------------------------------- helpers


def heatmap_colors(values: np.ndarray, vmin: float = 0.0, vmax: float = 1.0) -> np.ndarray:
    """(N,) scores -> (N, 3) uint8 RGB with :data:`HEATMAP_COLORMAP` over [vmin, vmax]."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    span = vmax - vmin if vmax > vmin else 1.0
    t = np.clip(np.nan_to_num((v - vmin) / span, nan=0.0), 0.0, 1.0)
    x = t * (len(_VIRIDIS) - 1)
    i = np.minimum(x.astype(int), len(_VIRIDIS) - 2)
    f = (x - i)[:, None]
    rgb = _VIRIDIS[i] * (1 - f) + _VIRIDIS[i + 1] * f
    return np.round(rgb * 255).astype(np.uint8)


def _rgb8(color: Sequence[float]) -> tuple[int, int, int]:
    return tuple(int(round(float(np.clip(c, 0.0, 1.0)) * 255)) for c in color[:3])


def _xyzw(q_wxyz: Sequence[float]) -> list[float]:
    w, x, y, z = (float(v) for v in q_wxyz)
    return [x, y, z, w]


def _jsonable(value: Any) -> Any:
    """Plain JSON data from dataclasses, numpy values, tuples and paths."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, Path):
        return str(value)
    if value is None or isinstance(value, bool | int | float | str):
        return value
    return repr(value)


def _dumps(value: Any) -> str:
    # json writes floats with repr(): they read back bit for bit (NaN/inf as tokens).
    return json.dumps(_jsonable(value), sort_keys=True)


def sim_config_hash(cfg: SimConfig) -> str:
    """A 16-hex-digit hash of every SimConfig field (the "sim config version")."""
    return hashlib.sha256(_dumps(cfg).encode()).hexdigest()[:16]


def _sim_config_from_dict(d: dict) -> SimConfig:
    gripper = dict(d["gripper"])
    gripper["palm_size"] = tuple(gripper["palm_size"])
    nested = ("physics", "gripper", "push", "grasp", "pivot")
    top = {k: v for k, v in d.items() if k not in nested}
    return SimConfig(
        physics=PhysicsConfig(**d["physics"]),
        gripper=GripperConfig(**gripper),
        push=PushConfig(**d["push"]),
        grasp=GraspConfig(**d["grasp"]),
        # Recordings made before the pivot existed rebuild with its defaults.
        pivot=PivotConfig(**d["pivot"]) if "pivot" in d else PivotConfig(),
        **top,
    )


def _exact_state(d: dict) -> ObjectState:
    """An ObjectState holding exactly the logged float64 values.

    ``ObjectState`` re-normalises its quaternion, which can change the last bit of an
    already unit quaternion; a replay must start from the very values that were logged.
    """
    s = ObjectState.from_dict(d)
    q = tuple(float(v) for v in d["quat"])
    if max(abs(a - b) for a, b in zip(s.quat, q, strict=True)) < 1e-12:
        object.__setattr__(s, "quat", q)
    return s


def _outcome_dict(outcome: PushOutcome | GraspOutcome) -> dict:
    """``outcome.to_dict()`` without the trajectory (which asdict would deep-copy, ~2 ms)."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(outcome):
        if f.name == "trajectory":
            continue
        v = getattr(outcome, f.name)
        if isinstance(v, ObjectState):
            v = v.to_dict()
        elif dataclasses.is_dataclass(v):
            v = dataclasses.asdict(v)
        out[f.name] = v
    return out


def _rotation_angle(q0: Sequence[float], q1: Sequence[float]) -> float:
    a, b = np.asarray(q0, float), np.asarray(q1, float)
    dot = abs(float(np.dot(a / np.linalg.norm(a), b / np.linalg.norm(b))))
    return 2.0 * math.acos(min(1.0, dot))


def _scene_boxes(scene: SceneSpec) -> list[dict]:
    return json.loads(_dumps([dataclasses.asdict(b) for b in scene.boxes]))


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


# --------------------------------------------------------------------------- blueprint


def default_blueprint(
    target: Sequence[float] | None = None,
    hidden: Sequence[str] = ("/world/observation/grasp",),
) -> rrb.Blueprint:
    """A 3D view of /world, a time series of /metrics and the text log.

    ``target`` (world point, m): where the 3D view's camera looks, from about 1.3 m away
    (by default the viewer frames everything, and the 6 m floor dwarfs the table).
    ``hidden``: entities switched off in the 3D view (the grasp heatmap would cover the
    pre-grasp one; toggle it with its eye icon). Heatmap points are drawn larger than the
    camera-coloured cloud, so the pre-grasp map shows over it.
    """
    eye = None
    if target is not None:
        t = np.asarray(target, float)
        eye = rrb.EyeControls3D(
            position=t + np.array([-0.8, -0.8, 0.6]), look_target=t, eye_up=(0.0, 0.0, 1.0)
        )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial3DView(
                origin="/world",
                name="world",
                eye_controls=eye,
                overrides={e: rrb.EntityBehavior(visible=False) for e in hidden},
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/metrics", name="c2_hat and scores"),
                rrb.TextLogView(origin="/log", name="log"),
                row_shares=[1, 1],
            ),
            column_shares=[3, 2],
        ),
        collapse_panels=False,
    )


# --------------------------------------------------------------------------- SIGTERM

_OPEN: weakref.WeakSet[SessionRecorder] = weakref.WeakSet()
_HANDLER_LOCK = threading.Lock()
_PREVIOUS_HANDLER: Any = None
_INSTALLED = False


def _on_sigterm(signum: int, frame: Any) -> None:
    """Close every open recorder (writes the footers), then do what was there before."""
    for rec in list(_OPEN):
        with contextlib.suppress(Exception):
            rec.close()
    prev = _PREVIOUS_HANDLER
    if callable(prev):
        prev(signum, frame)
    elif prev == signal.SIG_IGN:
        return
    else:  # SIG_DFL (or a handler not set from Python): terminate, but cleanly.
        raise SystemExit(128 + signum)


def _install_sigterm() -> None:
    global _PREVIOUS_HANDLER, _INSTALLED
    if threading.current_thread() is not threading.main_thread():
        return
    with _HANDLER_LOCK:
        if _INSTALLED:
            return
        current = signal.getsignal(signal.SIGTERM)
        if current is _on_sigterm:
            _INSTALLED = True
            return
        _PREVIOUS_HANDLER = current
        signal.signal(signal.SIGTERM, _on_sigterm)
        _INSTALLED = True


def _uninstall_sigterm() -> None:
    global _INSTALLED
    if threading.current_thread() is not threading.main_thread():
        return
    with _HANDLER_LOCK:
        if not _INSTALLED or len(_OPEN) > 0:
            return
        if signal.getsignal(signal.SIGTERM) is _on_sigterm:
            prev = _PREVIOUS_HANDLER
            signal.signal(signal.SIGTERM, prev if prev is not None else signal.SIG_DFL)
        _INSTALLED = False


# --------------------------------------------------------------------------- recorder


def _default_path(recordings_dir: Path, scene: SceneSpec, obj: ObjectSpec) -> Path:
    stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")  # noqa: UP017 - py3.10
    stem = f"{stamp}-{_NAME_RE.sub('_', scene.name)}-{_NAME_RE.sub('_', obj.name)}"
    path = recordings_dir / f"{stem}.rrd"
    n = 2
    while path.exists():
        path = recordings_dir / f"{stem}-{n}.rrd"
        n += 1
    return path


class SessionRecorder:
    """Writes one session to one ``.rrd`` file (see the module docstring for the layout).

    ``path`` defaults to ``<recordings_dir>/<UTC timestamp>-<scene>-<object>.rrd``. Every
    session gets a fresh ``recording_id`` (uuid4). Data is flushed to disk after the
    session record and after every step and undo, so a killed process loses nothing
    logged before the kill; :meth:`close` (also on SIGTERM when the recorder was made in
    the main thread, and on leaving a ``with`` block) writes the file's footer.

    Thread-safe: calls are serialised by a lock and set their own time cursor.
    """

    def __init__(
        self,
        path: Path | str | None = None,
        *,
        scene: SceneSpec,
        obj: ObjectSpec,
        initial_state: ObjectState,
        app_id: str = "preafford",
        recordings_dir: Path | str = Path("recordings"),
        meta: dict | None = None,
        sim_config: SimConfig = DEFAULT_SIM,
    ) -> None:
        recordings_dir = Path(recordings_dir)
        self.path = Path(path) if path is not None else _default_path(recordings_dir, scene, obj)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.scene = scene
        self.obj = obj
        self.initial_state = initial_state
        self.sim_config = sim_config
        self.recording_id = str(uuid.uuid4())
        self.app_id = app_id
        self._lock = threading.RLock()
        self._closed = False
        self._next = 0  # index of the next step
        self._undos = 0
        self._t = 0.0  # sim_time cursor (s)
        self._states: dict[int, ObjectState] = {-1: initial_state}
        self.current_state = initial_state
        self._heatmaps: set[str] = set()
        self.bytes_written = 0

        self.rec = rr.RecordingStream(app_id, recording_id=self.recording_id)
        self.rec.save(self.path, default_blueprint=default_blueprint(initial_state.position))
        self.rec.send_recording_name(f"{scene.name} / {obj.name}")
        self._log_static(meta or {})
        self.rec.flush()
        _OPEN.add(self)
        _install_sigterm()

    # ------------------------------------------------------------------ static
    def _log_static(self, meta: dict) -> None:
        rec, scene, obj, cfg = self.rec, self.scene, self.obj, self.sim_config
        record = {
            "format": SESSION_FORMAT,
            "app_id": self.app_id,
            "recording_id": self.recording_id,
            "created": datetime.now(timezone.utc).isoformat(),  # noqa: UP017 - py3.10
            "rerun_sdk": rr.__version__,
            "scene": {
                "name": scene.name,
                "seed": scene.seed,
                "yaw": scene.yaw,
                "table_top": scene.table_top,
                "boxes": _scene_boxes(scene),
            },
            "object": {
                **obj.to_dict(),
                "color": list(obj.color),
                "n_vertices": len(obj.vertices),
                "n_faces": len(obj.faces),
                "n_parts": len(obj.parts),
            },
            "initial_state": self.initial_state.to_dict(),
            "sim_config": dataclasses.asdict(cfg),
            "sim_config_hash": sim_config_hash(cfg),
            "meta": meta,
        }
        rec.log(
            "/session", rr.TextDocument(_dumps(record), media_type="application/json"), static=True
        )
        parts = [np.asarray(p, np.float64) for p in obj.parts]
        rec.log(
            "/session/object_geometry",
            rr.AnyValues(
                vertices=np.asarray(obj.vertices, np.float64).reshape(-1),
                faces=np.asarray(obj.faces, np.int64).reshape(-1),
                part_sizes=np.array([len(p) for p in parts], np.int64),
                part_vertices=np.concatenate([p.reshape(-1) for p in parts]),
            ),
            static=True,
        )
        rec.log("/world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        for box in scene.boxes:
            rec.log(
                f"/world/scene/{_NAME_RE.sub('_', box.name)}",
                rr.Boxes3D(
                    centers=[box.center],
                    half_sizes=[box.half_size],
                    quaternions=[rr.Quaternion(xyzw=_xyzw(box.quat))],
                    colors=[_rgb8(box.color)],
                    fill_mode="solid",
                    labels=[box.name],
                    show_labels=False,
                ),
                static=True,
            )
        mesh = obj.trimesh()
        rec.log(
            "/world/object/mesh",
            rr.Mesh3D(
                vertex_positions=obj.vertices.astype(np.float32),
                triangle_indices=obj.faces.astype(np.uint32),
                vertex_normals=np.asarray(mesh.vertex_normals, np.float32),
                albedo_factor=_rgb8(obj.color),
            ),
            static=True,
        )
        g = cfg.gripper
        z_base = g.tip_z - g.finger_length
        px, py, pz = g.palm_size
        rec.log(
            "/world/gripper/palm",
            rr.Boxes3D(
                centers=[(0.0, 0.0, z_base - pz / 2)],
                half_sizes=[(px / 2, py / 2, pz / 2)],
                colors=[(90, 90, 100)],
                fill_mode="solid",
            ),
            static=True,
        )
        for name, side in (("finger_pos", 1.0), ("finger_neg", -1.0)):
            rec.log(
                f"/world/gripper/{name}/box",
                rr.Boxes3D(
                    centers=[(0.0, side * g.finger_thickness / 2, z_base + g.finger_length / 2)],
                    half_sizes=[(g.finger_width / 2, g.finger_thickness / 2, g.finger_length / 2)],
                    colors=[(60, 60, 70)],
                    fill_mode="solid",
                ),
                static=True,
            )
        # Initial poses: temporal, at step 0 / sim_time 0 (never static on these entities).
        s = self.initial_state
        home = (s.position[0], s.position[1], s.position[2] + HOME_HEIGHT)
        self._set_time(0, 0.0)
        rec.log(
            "/world/object",
            rr.Transform3D(translation=s.position, quaternion=rr.Quaternion(xyzw=_xyzw(s.quat))),
        )
        rec.log("/world/gripper", rr.Transform3D(translation=home, quaternion=[1.0, 0.0, 0.0, 0.0]))
        for name, side in (("finger_pos", 1.0), ("finger_neg", -1.0)):
            rec.log(
                f"/world/gripper/{name}",
                rr.Transform3D(translation=(0.0, side * g.max_opening / 2, 0.0)),
            )

    # ------------------------------------------------------------------ api
    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def next_step(self) -> int:
        """Index the next :meth:`log_step` will get."""
        return self._next

    def state_after(self, step: int) -> ObjectState:
        """The logged state after ``step`` (-1: the initial state)."""
        return self._states[step]

    def _set_time(self, step: int, sim_time: float) -> None:
        self.rec.set_time("step", sequence=int(step))
        self.rec.set_time("sim_time", duration=float(sim_time))

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError(f"recorder for {self.path} is closed")

    def _flush(self) -> None:
        self.rec.flush()
        with contextlib.suppress(OSError):
            self.bytes_written = self.path.stat().st_size

    def log_observation(
        self,
        obs: Any,
        heatmaps: dict[str, np.ndarray] | None = None,
        c2_hat: float | None = None,
    ) -> None:
        """Log an observation made before the next step (on ``step`` = :attr:`next_step`).

        ``obs`` is a :class:`~preafford.sim.camera.Observation`; ``heatmaps`` maps a name
        (e.g. ``"pregrasp"``, ``"grasp"``) to (N,) scores in [0, 1], one per point;
        ``c2_hat`` is the graspability estimate of this observation.
        """
        heatmaps = dict(heatmaps or {})
        pts = np.asarray(obs.points, np.float32)
        for name, values in heatmaps.items():
            if _NAME_RE.search(name) or name in ("points", ""):
                raise ValueError(f"heatmap name {name!r} must be a plain word other than 'points'")
            if np.asarray(values).reshape(-1).shape != (len(pts),):
                raise ValueError(
                    f"heatmap {name!r} has {np.asarray(values).size} values for {len(pts)} points"
                )
        with self._lock:
            self._check_open()
            self._set_time(self._next, self._t)
            colors = np.round(np.clip(np.asarray(obs.colors, np.float32), 0, 1) * 255)
            self.rec.log(
                "/world/observation/points",
                rr.Points3D(pts, colors=colors.astype(np.uint8), radii=0.002),
            )
            for name, values in heatmaps.items():
                v = np.asarray(values, np.float32).reshape(-1)
                self.rec.log(
                    f"/world/observation/{name}",
                    rr.Points3D(pts, colors=heatmap_colors(v), radii=0.003),
                    rr.AnyValues(score=v),
                )
            for gone in self._heatmaps - set(heatmaps):
                self.rec.log(f"/world/observation/{gone}", rr.Clear(recursive=False))
            self._heatmaps = set(heatmaps) | self._heatmaps
            if c2_hat is not None:
                self.rec.log("/metrics/c2_hat", rr.Scalars(float(c2_hat)))
            self._flush()

    def log_step(
        self,
        action: Push | Grasp,
        outcome: PushOutcome | GraspOutcome,
        *,
        source: str,
        c2_before: float | None = None,
        c2_after: float | None = None,
        scores: dict | None = None,
    ) -> int:
        """Log one executed step; returns its index. Flushes to disk before returning."""
        if source not in _SOURCES:
            raise ValueError(f"source must be one of {', '.join(_SOURCES)}, got {source!r}")
        is_push = isinstance(action, Push)
        if is_push and not isinstance(outcome, PushOutcome):
            raise TypeError("a Push needs a PushOutcome")
        if isinstance(action, Grasp) and not isinstance(outcome, GraspOutcome):
            raise TypeError("a Grasp needs a GraspOutcome")
        if not isinstance(action, Push | Grasp):
            raise TypeError(f"action must be a Push or a Grasp, got {type(action).__name__}")
        with self._lock:
            self._check_open()
            i = self._next
            t0 = self._t
            self._set_time(i, t0)
            rec = self.rec
            kind = "push" if is_push else "grasp"
            action_rec = {
                "index": i,
                "action": action.to_dict(),
                "source": source,
                "c2_before": None if c2_before is None else float(c2_before),
                "c2_after": None if c2_after is None else float(c2_after),
                "scores": _jsonable(scores) if scores is not None else None,
            }
            fields: dict[str, Any] = {
                "type": kind,
                "source": source,
                "index": i,
                "contact_point": np.asarray(action.contact, np.float64),
                "record": _dumps(action_rec),
            }
            if is_push:
                fields["displacement"] = np.asarray(action.displacement, np.float64)
            else:
                fields["euler"] = np.asarray(action.euler, np.float64)
            rec.log("/actions", rr.AnyValues(**fields))

            out = _outcome_dict(outcome)
            flags = outcome.flags
            safe = not (flags.fell_off or flags.gripper_collision or flags.start_in_collision
                        or flags.blew_up)  # fmt: skip
            out["safe"] = safe
            out["type"] = kind
            out["trajectory_samples"] = len(outcome.trajectory.t)
            moved = np.asarray(outcome.state_after.position) - np.asarray(
                outcome.state_before.position
            )
            ofields: dict[str, Any] = {
                "type": kind,
                "index": i,
                "safe": safe,
                "fell_off": flags.fell_off,
                "gripper_collision": flags.gripper_collision,
                "start_in_collision": flags.start_in_collision,
                "blew_up": flags.blew_up,
                "max_env_force": float(flags.max_env_force),
                "moved": float(np.linalg.norm(moved)),
                "rotation": float(outcome.rotation),
                "duration": float(outcome.sim_time),
                "state_after_position": np.asarray(outcome.state_after.position, np.float64),
                "state_after_quat": np.asarray(outcome.state_after.quat, np.float64),
                "record": _dumps(out),
            }
            if is_push:
                ofields["success"] = bool(outcome.contacted and safe)
                ofields["contacted"] = bool(outcome.contacted)
                ofields["object_displacement"] = np.asarray(outcome.object_displacement, float)
                ofields["gripper_object_displacement"] = float(outcome.gripper_object_displacement)
            else:
                ofields["success"] = bool(outcome.success)
                ofields["lift"] = float(outcome.lift)
                ofields["slip"] = float(outcome.slip)
                ofields["approach_blocked"] = bool(outcome.approach_blocked)
                ofields["reason"] = outcome.reason
            rec.log("/outcomes", rr.AnyValues(**ofields))

            self._log_glyph(action, outcome, safe)
            for name, value in (("c2_before", c2_before), ("c2_after", c2_after)):
                if value is not None:
                    rec.log(f"/metrics/{name}", rr.Scalars(float(value)))
            for key, value in (scores or {}).items():
                if isinstance(value, int | float | np.number) and math.isfinite(float(value)):
                    rec.log(
                        f"/metrics/scores/{_NAME_RE.sub('_', str(key))}", rr.Scalars(float(value))
                    )
            rec.log("/log", self._text(i, action, outcome, source, safe, c2_before, c2_after))
            duration = self._log_trajectory(i, t0, outcome)

            self._states[i] = outcome.state_after
            self.current_state = outcome.state_after
            self._next = i + 1
            self._t = t0 + duration + STEP_GAP
            self._flush()
            return i

    def log_undo(self, to_step: int) -> None:
        """Mark an undo: the next step starts from the state after ``to_step`` (-1: initial)."""
        with self._lock:
            self._check_open()
            if to_step not in self._states:
                raise ValueError(
                    f"cannot undo to step {to_step}: logged steps are 0..{self._next - 1} "
                    "(-1 is the initial state)"
                )
            state = self._states[to_step]
            self._set_time(self._next, self._t)
            self.rec.log(
                "/undo",
                rr.AnyValues(to_step=int(to_step), before_step=self._next, undo_index=self._undos),
            )
            self.rec.log(
                "/world/object",
                rr.Transform3D(
                    translation=state.position, quaternion=rr.Quaternion(xyzw=_xyzw(state.quat))
                ),
            )
            where = "the initial state" if to_step < 0 else f"the state after step {to_step}"
            self.rec.log("/log", rr.TextLog(f"undo: back to {where}", level=rr.TextLogLevel.INFO))
            self._undos += 1
            self.current_state = state
            self._t += STEP_GAP
            self._flush()

    def close(self) -> None:
        """Flush and write the footer; idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self.rec.flush()
                self.rec.disconnect()
            finally:
                _OPEN.discard(self)
                _uninstall_sigterm()
                with contextlib.suppress(OSError):
                    self.bytes_written = self.path.stat().st_size

    def __enter__(self) -> SessionRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else "open"
        return f"SessionRecorder({str(self.path)!r}, steps={self._next}, {state})"

    # ------------------------------------------------------------------ pieces
    def _log_glyph(self, action: Push | Grasp, outcome: Any, safe: bool) -> None:
        rec = self.rec
        if isinstance(action, Push):
            color = _PUSH_COLOR if safe else _BAD_COLOR
            rec.log(
                "/world/actions/push",
                rr.Arrows3D(
                    origins=[action.contact],
                    vectors=[(*action.displacement, 0.0)],
                    colors=[color],
                    radii=0.003,
                ),
            )
            rec.log("/world/actions/grasp", rr.Clear(recursive=False))
            return
        p, q = grasp_pose(action)
        from scipy.spatial.transform import Rotation

        rot = Rotation.from_quat(np.roll(q, -1))
        x, y, z = (rot.apply(a) for a in np.eye(3))
        g = self.sim_config
        pre = p - z * g.grasp.pregrasp_distance
        half = g.gripper.max_opening / 2
        strips = [
            [pre, p],
            [p - y * half, p + y * half],
            [p, p + x * g.gripper.finger_width],
        ]
        color = _OK_COLOR if outcome.success else _BAD_COLOR
        rec.log(
            "/world/actions/grasp",
            rr.LineStrips3D(strips, colors=[color, color, (80, 80, 255)], radii=0.002),
        )
        rec.log("/world/actions/push", rr.Clear(recursive=False))

    @staticmethod
    def _text(i, action, outcome, source, safe, c2_before, c2_after) -> rr.TextLog:
        c = ", ".join(f"{v:.3f}" for v in action.contact)
        if isinstance(action, Push):
            d = ", ".join(f"{v:.3f}" for v in action.displacement)
            moved = np.linalg.norm(outcome.object_displacement)
            narrow = ", narrow gripper" if action.narrow else ""
            what = f"push at ({c}) by ({d}) m{narrow}: object moved {moved:.3f} m"
            what += f", turned {math.degrees(outcome.rotation):.1f} deg"
            good = safe and outcome.contacted
        else:
            e = ", ".join(f"{v:.3f}" for v in action.euler)
            verdict = "success" if outcome.success else f"failed ({outcome.reason})"
            what = f"grasp at ({c}) euler ({e}): {verdict}, lift {outcome.lift:.3f} m"
            good = outcome.success
        if not safe:
            flags = [k for k, v in dataclasses.asdict(outcome.flags).items() if v is True]
            what += f" UNSAFE: {', '.join(flags)}"
        if c2_before is not None or c2_after is not None:
            fmt = lambda v: "-" if v is None else f"{v:.3f}"  # noqa: E731
            what += f"; c2_hat {fmt(c2_before)} -> {fmt(c2_after)}"
        level = rr.TextLogLevel.INFO if good else rr.TextLogLevel.WARN
        return rr.TextLog(f"step {i} ({source}): {what}", level=level)

    def _log_trajectory(self, i: int, t0: float, outcome: Any) -> float:
        """Object + gripper poses on ``sim_time`` (and ``step`` = i); returns the duration."""
        tr = outcome.trajectory
        t = np.asarray(tr.t, np.float64)
        duration = max(float(outcome.sim_time), float(t[-1]) if len(t) else 0.0)
        s = outcome.state_after
        obj = np.asarray(tr.object, np.float64).reshape(-1, 7)
        # The exact final state closes the trajectory.
        t_obj = np.append(t, duration)
        obj = np.vstack([obj, [*s.position, *s.quat]])
        self._send_poses("/world/object", i, t0 + t_obj, obj)
        grip = np.asarray(tr.gripper, np.float64).reshape(-1, 7)
        if len(grip):
            keep = grip[:, 2] < PARK_Z
            tg = t[: len(grip)][keep]
            if keep.any():
                self._send_poses("/world/gripper", i, t0 + tg, grip[keep])
                opening = np.asarray(tr.opening, np.float64)[: len(grip)][keep]
                for name, side in (("finger_pos", 1.0), ("finger_neg", -1.0)):
                    offs = np.zeros((len(tg), 3))
                    offs[:, 1] = side * opening / 2
                    self.rec.send_columns(
                        f"/world/gripper/{name}",
                        indexes=self._indexes(i, t0 + tg),
                        columns=rr.Transform3D.columns(translation=offs),
                    )
        return duration

    @staticmethod
    def _indexes(i: int, times: np.ndarray) -> list[rr.TimeColumn]:
        return [
            rr.TimeColumn("step", sequence=np.full(len(times), i, np.int64)),
            rr.TimeColumn("sim_time", duration=np.asarray(times, np.float64)),
        ]

    def _send_poses(self, entity: str, i: int, times: np.ndarray, poses: np.ndarray) -> None:
        quat = poses[:, [4, 5, 6, 3]]  # (w, x, y, z) -> (x, y, z, w)
        self.rec.send_columns(
            entity,
            indexes=self._indexes(i, times),
            columns=rr.Transform3D.columns(translation=poses[:, :3], quaternion=quat),
        )


def record_run(
    path: Path | str | None,
    *,
    scene: SceneSpec,
    obj: ObjectSpec,
    initial_state: ObjectState,
    run: Any,
    heatmaps: Callable[[Any], dict[str, np.ndarray]] | None = None,
    meta: dict | None = None,
    recordings_dir: Path | str = Path("recordings"),
) -> Path:
    """Write a closed-loop episode (:class:`preafford.policy.Run` from ``initial_state``)
    as one session: per step the observation it was planned on (with ``heatmaps(obs)``,
    e.g. the policy's affordance maps, and its c2_hat), then the step with
    ``RunStep.scores``. A run with pivots is refused before anything is written: sessions
    hold pushes and grasps."""
    odd = sorted({type(s.action).__name__ for s in run.steps} - {"Push", "Grasp"})
    if odd:
        raise ValueError(
            f"a session records pushes and grasps; this run also made {', '.join(odd)} "
            "steps (the wall pivot extension), which cannot be recorded"
        )
    with SessionRecorder(
        path, scene=scene, obj=obj, initial_state=initial_state, meta=meta,
        recordings_dir=recordings_dir,
    ) as recorder:  # fmt: skip
        for step in run.steps:
            obs = step.observation
            recorder.log_observation(
                obs, heatmaps(obs) if heatmaps is not None else None, c2_hat=step.c2_before
            )
            recorder.log_step(
                step.action,
                step.outcome,
                source="policy",
                c2_before=step.c2_before,
                c2_after=step.c2_after,
                scores=step.scores,
            )
    return recorder.path


# --------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class UndoMarker:
    """``before_step`` starts from the state after ``to_step`` (-1: the initial state)."""

    before_step: int
    to_step: int
    undo_index: int = 0


@dataclass
class StepRecord:
    """One logged step as read back. ``outcome`` is the logged outcome dict (no trajectory).

    ``start_step``: the step whose state_after this step started from (-1: the initial
    state), following undo markers.
    """

    index: int
    action: Push | Grasp
    source: str
    outcome: dict
    c2_before: float | None
    c2_after: float | None
    scores: dict | None = None
    start_step: int = -1

    @property
    def type(self) -> str:
        return "push" if isinstance(self.action, Push) else "grasp"

    @property
    def state_before(self) -> ObjectState:
        return _exact_state(self.outcome["state_before"])

    @property
    def state_after(self) -> ObjectState:
        return _exact_state(self.outcome["state_after"])


@dataclass
class Session:
    """A session read back from a recording."""

    path: Path
    application_id: str
    recording_id: str
    scene: SceneSpec
    obj: ObjectSpec
    initial_state: ObjectState
    steps: list[StepRecord]
    undos: list[UndoMarker]
    record: dict  # the raw session record
    sim_config: SimConfig | None  # rebuilt from the record; None if it no longer fits
    complete: bool  # the file has a footer (closed cleanly)

    @property
    def meta(self) -> dict:
        return self.record.get("meta") or {}

    def state_after(self, step: int) -> ObjectState:
        return self.initial_state if step < 0 else self.steps[step].state_after


def _start_steps(n: int, undos: list[UndoMarker]) -> list[int]:
    starts = []
    for i in range(n):
        marks = [u for u in undos if u.before_step == i]
        starts.append(max(marks, key=lambda u: u.undo_index).to_step if marks else i - 1)
    return starts


def _chunks(reader_stream: Any) -> Iterator[Any]:
    yield from reader_stream.filter(content=list(_READ_ENTITIES))


def _repaired_copy(path: Path) -> Path | None:
    """A temporary copy of ``path`` holding only its complete frames, or None.

    A writer killed while writing leaves a half-written last frame, which makes the
    0.41 reader reject the whole file. The RRD stream layout (header ``RRF2`` + version
    + options, 12 bytes; then frames of ``kind: u64, length: u64, payload``) lets us cut
    the file after the last complete frame.
    """
    data = path.read_bytes()
    if len(data) < 12 or data[:4] != b"RRF2":
        return None
    off, end = 12, 12
    while off + 16 <= len(data):
        kind, length = struct.unpack_from("<QQ", data, off)
        if kind not in (1, 2, 3) or off + 16 + length > len(data):
            break
        off += 16 + length
        end = off
    if end == 12 or end == len(data):
        return None
    fd, tmp = tempfile.mkstemp(suffix=".rrd", prefix="preafford-repair-")
    with os.fdopen(fd, "wb") as f:
        f.write(data[:end])
    return Path(tmp)


def _load_chunks(path: Path) -> tuple[list[Any], Any, bool]:
    """(chunks of the session entities, store entry, has footer)."""
    from rerun.chunk import RrdReader

    errors = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            reader = RrdReader(path)
            entry = reader.recordings()[0] if reader.recordings() else None
            if entry is None:
                raise RecordingError(f"{path}: the file holds no recording")
            try:
                return list(_chunks(reader.store(store=entry).stream())), entry, True
            except (RuntimeError, ValueError) as exc:
                errors.append(exc)
                return list(_chunks(reader.stream(store=entry))), entry, False
        except RecordingError:
            raise
        except Exception as exc:  # noqa: BLE001 - the reader raises RuntimeError/ValueError/...
            errors.append(exc)
        tmp = None
        try:
            tmp = _repaired_copy(path)
            if tmp is not None:
                reader = RrdReader(tmp)
                entries = reader.recordings()
                if entries:
                    return list(_chunks(reader.stream(store=entries[0]))), entries[0], False
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)
        finally:
            if tmp is not None:
                with contextlib.suppress(OSError):
                    tmp.unlink()
    why = _one_line(str(errors[0])) if errors else "unreadable"
    why = why.replace(f"Failed to read RRD file at {path}: ", "")
    raise RecordingError(f"{path}: not a readable Rerun recording ({why})")


def _rows(chunk: Any) -> Iterator[dict]:
    """The data columns of a chunk, row by row (index and control columns are skipped)."""
    batch = chunk.to_record_batch()
    names = [f.name for f in batch.schema if (f.metadata or {}).get(b"rerun:kind") == b"data"]
    cols = {n: batch.column(n).to_pylist() for n in names}
    for r in range(batch.num_rows):
        yield {n: cols[n][r] for n in names}


def _cell(row: dict, name: str) -> Any:
    v = row.get(name)
    if isinstance(v, list):
        return v[0] if len(v) == 1 else v
    return v


def read_session(path: Path | str) -> Session:
    """Read a session back; raises :class:`RecordingError` for anything else.

    Works on files without a footer (a killed writer): every flushed step is read.
    """
    path = Path(path)
    if not path.is_file():
        raise RecordingError(f"{path}: no such file")
    chunks, entry, complete = _load_chunks(path)
    try:
        return _parse(path, chunks, entry, complete)
    except RecordingError:
        raise
    except Exception as exc:  # noqa: BLE001 - a damaged record of any kind
        raise RecordingError(
            f"{path}: damaged session record ({type(exc).__name__}: {_one_line(str(exc))})"
        ) from exc


def _parse(path: Path, chunks: list[Any], entry: Any, complete: bool) -> Session:
    record = geometry = None
    actions: dict[int, dict] = {}
    outcomes: dict[int, dict] = {}
    undos: list[UndoMarker] = []
    for chunk in chunks:
        ent = chunk.entity_path
        for row in _rows(chunk):
            if ent == "/session" and row.get("TextDocument:text"):
                with contextlib.suppress(ValueError):
                    doc = json.loads(_cell(row, "TextDocument:text"))
                    if isinstance(doc, dict) and doc.get("format") == SESSION_FORMAT:
                        record = doc
            elif ent == "/session/object_geometry" and row.get("vertices") is not None:
                geometry = row
            elif ent == "/actions" and row.get("record") is not None:
                a = json.loads(_cell(row, "record"))
                actions[int(a["index"])] = a
            elif ent == "/outcomes" and row.get("record") is not None:
                outcomes[int(_cell(row, "index"))] = json.loads(_cell(row, "record"))
            elif ent == "/undo" and row.get("to_step") is not None:
                undos.append(
                    UndoMarker(
                        int(_cell(row, "before_step")),
                        int(_cell(row, "to_step")),
                        int(_cell(row, "undo_index")),
                    )
                )
    if record is None:
        app = getattr(entry, "application_id", "?")
        raise RecordingError(
            f"{path}: not a PreAfford session recording (application {app!r}, no /session record)"
        )
    if geometry is None:
        raise RecordingError(f"{path}: the session record has no object geometry")

    sc = record["scene"]
    scene = make_scene(sc["name"], int(sc["seed"]), yaw=float(sc["yaw"]))
    if scene.yaw != float(sc["yaw"]) or _scene_boxes(scene) != sc["boxes"]:
        raise RecordingError(
            f"{path}: scene {sc['name']!r} seed {sc['seed']} no longer rebuilds as recorded "
            "(the scene code changed)"
        )
    obj = _rebuild_object(path, record["object"], geometry)
    initial = _exact_state(record["initial_state"])
    try:
        cfg = _sim_config_from_dict(record["sim_config"])
    except (KeyError, TypeError, ValueError):
        cfg = None

    steps: list[StepRecord] = []
    n = 0
    while n in actions and n in outcomes:  # a killed writer may have lost the tail
        n += 1
    starts = _start_steps(n, undos)
    for i in range(n):
        a = actions[i]
        steps.append(
            StepRecord(
                index=i,
                action=action_from_dict(a["action"]),
                source=a["source"],
                outcome=outcomes[i],
                c2_before=a.get("c2_before"),
                c2_after=a.get("c2_after"),
                scores=a.get("scores"),
                start_step=starts[i],
            )
        )
    undos = sorted((u for u in undos if u.before_step <= n), key=lambda u: u.undo_index)
    return Session(
        path=path,
        application_id=getattr(entry, "application_id", ""),
        recording_id=getattr(entry, "recording_id", ""),
        scene=scene,
        obj=obj,
        initial_state=initial,
        steps=steps,
        undos=undos,
        record=record,
        sim_config=cfg,
        complete=complete,
    )


def _rebuild_object(path: Path, info: dict, geometry: dict) -> ObjectSpec:
    verts = np.asarray(geometry["vertices"], np.float64).reshape(-1, 3)
    faces = np.asarray(geometry["faces"], np.int64).reshape(-1, 3)
    sizes = np.asarray(geometry["part_sizes"], np.int64)
    flat = np.asarray(geometry["part_vertices"], np.float64).reshape(-1, 3)
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    parts = tuple(flat[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True))
    obj = ObjectSpec(
        category=info["category"],
        name=info["name"],
        vertices=verts,
        faces=faces,
        parts=parts,
        density=info["density"],  # as logged: the hash formats it (1300 vs 1300.0)
        friction=info["friction"],
        hard=bool(info["hard"]),
        seed=info.get("seed"),
        source=info.get("source", "procedural"),
        color=tuple(info.get("color", (0.35, 0.55, 0.85))),
    )
    if obj.content_hash() != info["hash"]:
        raise RecordingError(
            f"{path}: the rebuilt object {info['name']!r} has hash {obj.content_hash()}, "
            f"the recording says {info['hash']}"
        )
    return obj


# --------------------------------------------------------------------------- replay


@dataclass
class StepDeviation:
    """Replay of one step against its logged outcome."""

    index: int
    type: str
    source: str
    start_step: int
    position_deviation: float  # m, |replayed - logged| of state_after
    rotation_deviation: float  # rad, angle between replayed and logged state_after
    start_deviation: float  # m, replay's start state vs the logged state_before
    success_logged: bool
    success_replayed: bool
    ok: bool
    error: str = ""


@dataclass
class ReplayReport:
    path: Path
    tolerance: float
    steps: list[StepDeviation]
    config_matches: bool  # the recorded SimConfig was rebuilt (same hash) and used
    sim_config_hash: str

    @property
    def ok(self) -> bool:
        return all(s.ok for s in self.steps)

    @property
    def max_position_deviation(self) -> float:
        return max((s.position_deviation for s in self.steps), default=0.0)

    @property
    def max_rotation_deviation(self) -> float:
        return max((s.rotation_deviation for s in self.steps), default=0.0)

    def rows(self) -> list[dict]:
        return [
            {
                "step": s.index,
                "type": s.type,
                "source": s.source,
                "from": s.start_step,
                "d_pos (m)": f"{s.position_deviation:.2e}",
                "d_rot (rad)": f"{s.rotation_deviation:.2e}",
                "d_start (m)": f"{s.start_deviation:.2e}",
                "success": f"{s.success_logged}->{s.success_replayed}",
                "ok": "ok" if s.ok else ("ERROR: " + s.error if s.error else "DEVIATES"),
            }
            for s in self.steps
        ]

    def format(self) -> str:
        head = f"replay of {self.path}: {len(self.steps)} steps, tolerance {self.tolerance:g}"
        if not self.config_matches:
            head += " (replayed with a SimConfig other than the recorded one)"
        verdict = "OK" if self.ok else "NOT OK"
        tail = (
            f"{verdict}: max position deviation {self.max_position_deviation:.3e} m, "
            f"max rotation deviation {self.max_rotation_deviation:.3e} rad"
        )
        return "\n".join([head, format_table(self.rows()), tail])


def _success(d: dict) -> bool:
    if d.get("type") == "grasp":
        return bool(d.get("success"))
    return bool(d.get("contacted")) and bool(d.get("safe"))


def replay(
    path: Path | str | Session, tolerance: float = 1e-4, sim_config: SimConfig | None = None
) -> ReplayReport:
    """Re-execute every logged step in SAPIEN, chained from the logged initial state.

    Step ``i`` starts from the *re-executed* state after its start step (the previous
    step, or the target of an undo marker before it; -1 is the logged initial state) and
    is compared with the logged float64 ``state_after``. A step is ok when its position
    deviation (m), rotation deviation (rad) and start deviation (replay's start state vs
    the logged ``state_before``) are within ``tolerance`` and its success verdict is the
    same. A step that raises is not ok; the chain then continues from its logged state.
    The recorded SimConfig is used unless ``sim_config`` is given.
    """
    session = path if isinstance(path, Session) else read_session(path)
    cfg = sim_config or session.sim_config
    config_matches = (
        sim_config is None
        and session.sim_config is not None
        and sim_config_hash(session.sim_config) == session.record.get("sim_config_hash")
    )
    cfg = cfg or DEFAULT_SIM
    replayed: dict[int, ObjectState] = {-1: session.initial_state}
    out: list[StepDeviation] = []
    for step in session.steps:
        start = replayed[step.start_step]
        logged_after = step.outcome["state_after"]
        logged_before = step.outcome["state_before"]
        d_start = float(np.linalg.norm(np.subtract(start.position, logged_before["position"])))
        error = ""
        try:
            if isinstance(step.action, Push):
                after, res = push(session.scene, session.obj, start, step.action, cfg)
                res_d = res.to_dict()
            else:
                res = grasp(session.scene, session.obj, start, step.action, cfg)
                after = res.state_after
                res_d = {**res.to_dict(), "type": "grasp"}
            success = _success(res_d)
        except Exception as exc:  # noqa: BLE001 - report, do not abort the whole replay
            after = _exact_state(logged_after)
            success = False
            error = _one_line(f"{type(exc).__name__}: {exc}")
        d_pos = float(np.linalg.norm(np.subtract(after.position, logged_after["position"])))
        d_rot = _rotation_angle(after.quat, logged_after["quat"])
        logged_success = _success(step.outcome)
        ok = (
            not error
            and d_pos <= tolerance
            and d_rot <= tolerance
            and d_start <= tolerance
            and success == logged_success
        )
        replayed[step.index] = after
        out.append(
            StepDeviation(
                index=step.index,
                type=step.type,
                source=step.source,
                start_step=step.start_step,
                position_deviation=d_pos,
                rotation_deviation=d_rot,
                start_deviation=d_start,
                success_logged=logged_success,
                success_replayed=success,
                ok=ok,
                error=error,
            )
        )
    return ReplayReport(
        path=session.path,
        tolerance=float(tolerance),
        steps=out,
        config_matches=config_matches,
        sim_config_hash=session.record.get("sim_config_hash", ""),
    )


# --------------------------------------------------------------------------- summary


def _outcome_summary(d: dict) -> str:
    flags = d.get("flags") or {}
    bad = [k for k in ("fell_off", "gripper_collision", "start_in_collision", "blew_up")
           if flags.get(k)]  # fmt: skip
    if d.get("type") == "grasp":
        text = "success" if d.get("success") else f"failed: {d.get('reason', '')}"
        text += f", lift {float(d.get('lift', 0.0)):.3f} m"
    else:
        dx, dy = d.get("object_displacement", (0.0, 0.0))
        text = (
            f"moved {math.hypot(dx, dy):.3f} m, turned {math.degrees(d.get('rotation', 0)):.1f} deg"
        )
        if not d.get("contacted"):
            text += ", no contact"
    if bad:
        text += " [" + ", ".join(bad) + "]"
    return text


def summary_table(session: Session) -> list[dict]:
    """One row per step (and per undo marker, ``type="undo"``), in logged order.

    Keys: step, type, source, from (the step whose state it started from, -1 = initial),
    contact, displacement (push) / euler (grasp), c2_before, c2_after, outcome.
    """
    rows: list[dict] = []
    undos = sorted(session.undos, key=lambda u: u.undo_index)
    for s in session.steps:
        for u in (u for u in undos if u.before_step == s.index):
            where = "initial state" if u.to_step < 0 else f"state after step {u.to_step}"
            rows.append(_undo_row(u, where))
        a = s.action
        rows.append(
            {
                "step": s.index,
                "type": s.type,
                "source": s.source,
                "from": s.start_step,
                "contact": tuple(a.contact),
                "displacement": tuple(a.displacement) if isinstance(a, Push) else None,
                "euler": tuple(a.euler) if isinstance(a, Grasp) else None,
                "c2_before": s.c2_before,
                "c2_after": s.c2_after,
                "outcome": _outcome_summary(s.outcome),
            }
        )
    n = len(session.steps)
    for u in (u for u in undos if u.before_step >= n):
        where = "initial state" if u.to_step < 0 else f"state after step {u.to_step}"
        rows.append(_undo_row(u, where))
    return rows


def _undo_row(u: UndoMarker, where: str) -> dict:
    return {
        "step": u.before_step,
        "type": "undo",
        "source": "",
        "from": u.to_step,
        "contact": None,
        "displacement": None,
        "euler": None,
        "c2_before": None,
        "c2_after": None,
        "outcome": f"back to the {where}",
    }


def _fmt(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.3f}"
    if isinstance(value, tuple | list):
        return "(" + ", ".join(_fmt(v) for v in value) + ")"
    return str(value)


def format_table(rows: list[dict], columns: Sequence[str] | None = None) -> str:
    """Plain fixed-width text table of dict rows (floats to 3 decimals, None as '-')."""
    if not rows:
        return "(no steps)"
    columns = list(columns or rows[0].keys())
    cells = [[_fmt(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[k]) for row in cells)) for k, c in enumerate(columns)]
    line = lambda vals: "  ".join(v.ljust(w) for v, w in zip(vals, widths, strict=True))  # noqa: E731
    out = [line(columns).rstrip(), line(["-" * w for w in widths])]
    out += [line(row).rstrip() for row in cells]
    return "\n".join(out)


def format_summary(session: Session) -> str:
    """The step table of a session, with a header naming scene, object and file."""
    rows = summary_table(session)
    for r in rows:
        displacement, euler = r.pop("displacement"), r.pop("euler")
        r["displacement / euler"] = displacement if displacement is not None else euler
    cols = ["step", "type", "source", "from", "contact", "displacement / euler",
            "c2_before", "c2_after", "outcome"]  # fmt: skip
    head = (
        f"{session.path}: scene {session.scene.name} (seed {session.scene.seed}, "
        f"yaw {session.scene.yaw:.3f}), object {session.obj.name} "
        f"[{session.obj.content_hash()}], {len(session.steps)} steps"
        + ("" if session.complete else " (no footer: the writer did not close the file)")
    )
    return head + "\n" + format_table(rows, cols)
