"""The explorer's web UI: a viser server that draws the controller's world and wires its widgets.

:class:`ExplorerApp` puts one shared world on a :class:`viser.ViserServer` (``server.scene``
and ``server.gui`` are shared by every browser tab; notifications go to the tab that
acted, through ``event.client``). It holds no physics and no model code: every action is
a call on :class:`explorer.controller.Controller`, which serialises them with its lock.

Scene nodes (all under the server's shared scene):

=====================  ==============================================================
``/scene/<box>``       the scene's static boxes (table, wall, ramp, slot floor, floor)
``/object``            the object's pose; ``/object/mesh`` its mesh (semi-transparent)
``/gripper``           the gripper (palm and fingers) at its home pose or animated
``/cloud/object``      the observed object points coloured by A1 or A2 (viridis over
                       [0, 1], as in the Rerun recordings)
``/cloud/environment`` the observed environment points in their camera colours
``/grasps``            the best grasp proposals as gripper glyphs coloured by C2
``/grasps_chosen``     the one the policy would execute (thicker, magenta)
``/selection/*``       the contact point; above it, in a horizontal "push plane" clear
                       of the object, the P1 proposals (arrows coloured by C1), the push
                       arrow and its drag handle (transform controls restricted to the
                       horizontal plane, so it is never inside the object);
                       ``/selection/predicted`` the observed object points where the
                       quasi-static push model (the screen's turn check) carries them
=====================  ==============================================================

Callbacks are plain ``def`` functions registered with decorators next to their widgets;
each is wrapped by :meth:`ExplorerApp.reported`, which turns a ``ValueError`` into a
warning notification and any other exception into an error notification, so the server
keeps running.
"""

from __future__ import annotations

import functools
import math
import threading
import time
import traceback
from collections.abc import Callable
from typing import Any

import numpy as np
import viser
from scipy.spatial.transform import Rotation

from explorer.controller import MAX_AUTO_STEPS, Controller, StepResult, WorldView
from preafford.config import DEFAULT_SIM
from preafford.geometry import SCENES
from preafford.policy import STOP_TEXT
from preafford.record import PARK_Z, heatmap_colors
from preafford.sim import GraspOutcome, PushOutcome
from preafford.sim.screen import HAZARD_TEXT

__all__ = ["HEATMAPS", "ExplorerApp", "make_server"]

TITLE = "PreAfford Explorer"
#: Heatmap choices: dropdown label -> AffordanceMaps attribute.
HEATMAPS = {"A1 pre-grasp (where to push)": "pregrasp", "A2 grasp (where to grasp)": "grasp"}
#: Point sprite sizes (m) of the observed object and environment points.
POINT_SIZE = 0.0035
ENV_POINT_SIZE = 0.0022
#: Drawn points are lifted this far (m) along their normals so the boxes and the object
#: mesh they lie on do not hide them (picking uses the true points).
CLOUD_LIFT = 0.002
#: Environment points are drawn in their camera colours times this (to stand out from
#: the boxes they lie on).
ENV_SHADE = 0.75
#: Opacity of the object mesh (the cloud shows through it).
MESH_OPACITY = 0.45
#: The P1 proposals, the push arrow and its drag handle are drawn in a horizontal "push
#: plane" this far (m) above the object's highest observed point, so the handle is never
#: inside the object; thin drop lines join it to the contact point.
PUSH_PLANE_CLEARANCE = 0.05
HANDLE_SCALE = 0.08
#: Arrow geometry (m).
PROPOSAL_SHAFT = 0.0015
PROPOSAL_HEAD = 0.004
PUSH_SHAFT = 0.003
PUSH_HEAD = 0.008
HEAD_LENGTH = 0.012
CONTACT_RADIUS = 0.006
GLYPH_THICKNESS = 0.002
#: The grasp the policy would execute is drawn thicker, in CHOSEN_GRASP_COLOR.
CHOSEN_GLYPH_THICKNESS = 0.005
CHOSEN_GRASP_COLOR = (255, 40, 200)
STEM_THICKNESS = 0.001
#: Colours (RGB 0-255).
PUSH_COLOR = (255, 120, 0)
#: The object points carried by the push model: the push arrow's colour, paler.
PREDICTED_COLOR = (255, 200, 140)
CONTACT_COLOR = (255, 40, 40)
STEM_COLOR = (150, 150, 150)
PALM_COLOR = (90, 90, 100)
FINGER_COLOR = (60, 60, 70)
#: The gripper's idle pose: this offset (m) from the object (up, and away from the
#: initial camera), pointing down, fully open.
HOME_OFFSET = np.array([0.25, 0.25, 0.12])
TOP_DOWN_WXYZ = (0.0, 1.0, 0.0, 0.0)
#: Initial camera: this offset (m) from the object, looking at it.
CAMERA_OFFSET = np.array([-0.32, -0.32, 0.32])
#: Animation: real time, but sped up so that no step plays longer than MAX_ANIMATION_S
#: (a 0.1 m push takes 1.85 s of simulated time); frames are capped at MAX_FPS.
PLAYBACK_SPEED = 1.0
MAX_ANIMATION_S = 0.8
MAX_FPS = 30.0
#: Seconds a notification stays up.
NOTIFY_SECONDS = 6.0
#: viridis anchors for the legend bar (the same colormap as preafford.record.heatmap_colors).
LEGEND_STOPS = 9


def make_server(host: str = "127.0.0.1", port: int = 8080) -> viser.ViserServer:
    """A viser server with z up (``port=0``: any free port; see ``server.get_port()``)."""
    server = viser.ViserServer(host=host, port=port, label=TITLE, verbose=False)
    server.scene.set_up_direction("+z")
    return server


def _wxyz(q: Any) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in q)  # type: ignore[return-value]


def _euler_matrix(euler: tuple[float, float, float]) -> np.ndarray:
    return Rotation.from_euler("xyz", euler).as_matrix()


def _legend_html() -> str:
    values = np.linspace(0.0, 1.0, LEGEND_STOPS)
    stops = ", ".join(f"rgb({r},{g},{b})" for r, g, b in heatmap_colors(values))
    return (
        '<div style="padding: 0 0.5em">'
        f'<div style="height: 12px; border-radius: 3px; background: linear-gradient(to right, '
        f'{stops})"></div>'
        '<div style="display: flex; justify-content: space-between; font-size: 0.8em">'
        "<span>0</span><span>affordance / score (object points)</span><span>1</span></div></div>"
    )


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


class ExplorerApp:
    """Draws a :class:`Controller`'s world on a viser server and wires the GUI to it."""

    def __init__(self, server: viser.ViserServer, controller: Controller) -> None:
        self.server = server
        self.controller = controller
        self.heatmap = "pregrasp"
        self.show_mesh = True
        self._draw_lock = threading.RLock()
        self._drawn_version = -1
        self._drawn_world = -1
        self._drawn_session = -1
        self._box_nodes: list[Any] = []
        self._nodes: dict[str, Any] = {}
        self._plane_z = 0.0
        self._gripper_cfg = DEFAULT_SIM.gripper
        self._build_static_nodes()
        self._build_gui()
        self.draw(controller.view(), force=True)

    # ------------------------------------------------------------------ reporting
    def notify(
        self,
        client: viser.ClientHandle | None,
        title: str,
        body: str,
        *,
        color: str | None = None,
        loading: bool = False,
    ) -> Any:
        """A notification for one tab (None: the action came from code; print it)."""
        if client is None:
            print(f"[explorer] {title}: {body}")
            return None
        return client.add_notification(
            title,
            body,
            loading=loading,
            with_close_button=True,
            auto_close_seconds=None if loading else NOTIFY_SECONDS,
            color=color,  # type: ignore[arg-type]
        )

    def reported(self, what: str) -> Callable[[Callable[[Any], None]], Callable[[Any], None]]:
        """Decorator for callbacks: errors become notifications, never crash the server."""

        def wrap(fn: Callable[[Any], None]) -> Callable[[Any], None]:
            @functools.wraps(fn)
            def inner(event: Any) -> None:
                client = getattr(event, "client", None)
                try:
                    fn(event)
                except ValueError as exc:
                    self.notify(client, f"{what}: not done", str(exc), color="yellow")
                    self.draw(self.controller.view(), force=True)
                except Exception as exc:  # noqa: BLE001 - report it, keep serving
                    traceback.print_exc()
                    self.notify(
                        client, f"{what} failed", f"{type(exc).__name__}: {exc}", color="red"
                    )
                    self.draw(self.controller.view(), force=True)

            return inner

        return wrap

    # ------------------------------------------------------------------ scene nodes
    def _build_static_nodes(self) -> None:
        scene = self.server.scene
        self.object_frame = scene.add_frame("/object", show_axes=False)
        self.gripper_frame = scene.add_frame("/gripper", show_axes=False)
        g = self._gripper_cfg
        z_base = g.tip_z - g.finger_length
        px, py, pz = g.palm_size
        scene.add_box(
            "/gripper/palm",
            color=PALM_COLOR,
            dimensions=(px, py, pz),
            position=(0.0, 0.0, z_base - pz / 2),
        )
        self.fingers = []
        for name, side in (("finger_pos", 1.0), ("finger_neg", -1.0)):
            frame = scene.add_frame(f"/gripper/{name}", show_axes=False)
            scene.add_box(
                f"/gripper/{name}/box",
                color=FINGER_COLOR,
                dimensions=(g.finger_width, g.finger_thickness, g.finger_length),
                position=(0.0, side * g.finger_thickness / 2, z_base + g.finger_length / 2),
            )
            self.fingers.append((frame, side))
        self.cloud, self.env_cloud = (
            scene.add_point_cloud(
                name,
                np.zeros((1, 3), np.float32),
                np.zeros((1, 3), np.uint8),
                point_size=size,
                point_shape="circle",
                point_shading="flat",
                precision="float32",
            )
            for name, size in (
                ("/cloud/object", POINT_SIZE),
                ("/cloud/environment", ENV_POINT_SIZE),
            )
        )
        self.contact = scene.add_icosphere(
            "/selection/contact", radius=CONTACT_RADIUS, color=CONTACT_COLOR, visible=False
        )
        self.handle = scene.add_transform_controls(
            "/selection/handle",
            scale=HANDLE_SCALE,
            disable_rotations=True,
            active_axes=(True, True, False),
            depth_test=False,
            visible=False,
        )

        @self.handle.on_update
        def _(event: viser.TransformControlsEvent) -> None:
            self._on_handle(event)

        @scene.on_click()
        @self.reported("Select")
        def _(event: viser.SceneClickEvent) -> None:
            self.click(event.ray_origin, event.ray_direction, event.client)

    def _rebuild_world(self, view: WorldView) -> None:
        """Scene boxes and object mesh of a new world."""
        scene = self.server.scene
        for node in self._box_nodes:
            node.remove()
        self._box_nodes = []
        for i, box in enumerate(view.scene.boxes):
            node = scene.add_box(
                f"/scene/{i:02d}_{box.name}",
                color=tuple(int(round(c * 255)) for c in box.color),
                dimensions=tuple(2 * h for h in box.half_size),
                position=box.center,
                wxyz=box.quat,
                cast_shadow=False,
            )
            self._box_nodes.append(node)
        obj = view.obj
        self.mesh = scene.add_mesh_simple(
            "/object/mesh",
            obj.vertices.astype(np.float32),
            obj.faces.astype(np.uint32),
            color=tuple(int(round(c * 255)) for c in obj.color),
            opacity=MESH_OPACITY,
            visible=self.show_mesh,
        )

    def _aim_cameras(self, view: WorldView) -> None:
        target = np.asarray(view.state.position)
        eye = target + CAMERA_OFFSET
        self.server.initial_camera.position = eye
        self.server.initial_camera.look_at = target
        for client in self.server.get_clients().values():
            client.camera.position = eye
            client.camera.look_at = target

    # ------------------------------------------------------------------ drawing
    def draw(self, view: WorldView, force: bool = False) -> None:
        """Bring every node and panel up to ``view`` (older snapshots are skipped).

        Lock order: the controller's lock may be held when this is called (Auto draws each
        step), so nothing under the draw lock may wait for the controller; GUI values
        assigned here fire their callbacks with ``event.client is None``, which return
        at once."""
        with self._draw_lock:
            if view.version < self._drawn_version and not force:
                return
            with self.server.atomic():
                if view.world_id != self._drawn_world:
                    self._rebuild_world(view)
                    self._drawn_world = view.world_id
                if view.session_id != self._drawn_session:
                    self._aim_cameras(view)
                    self._drawn_session = view.session_id
                self.set_object_pose(view.state.position, view.state.quat)
                self._draw_gripper_idle(view)
                self._draw_cloud(view)
                self._draw_grasps(view)
                self._draw_selection(view)
                self._update_panels(view)
            self._drawn_version = max(self._drawn_version, view.version)

    def set_object_pose(self, position: Any, wxyz: Any) -> None:
        self.object_frame.position = tuple(float(v) for v in position)
        self.object_frame.wxyz = _wxyz(wxyz)

    def set_gripper(self, pose: Any, opening: float) -> None:
        """Gripper at a (x, y, z, qw, qx, qy, qz) pose; hidden when parked far above."""
        parked = float(pose[2]) > PARK_Z
        self.gripper_frame.visible = not parked
        if parked:
            return
        self.gripper_frame.position = tuple(float(v) for v in pose[:3])
        self.gripper_frame.wxyz = _wxyz(pose[3:7])
        for frame, side in self.fingers:
            frame.position = (0.0, side * float(opening) / 2, 0.0)

    def _draw_gripper_idle(self, view: WorldView) -> None:
        last = view.last_step
        if last is not None and isinstance(last.outcome, GraspOutcome) and view.terminal:
            tr = last.outcome.trajectory
            if tr.gripper:
                self.set_gripper(tr.gripper[-1], tr.opening[-1])
                return
        home = np.asarray(view.state.position) + HOME_OFFSET
        self.set_gripper((*home, *TOP_DOWN_WXYZ), self._gripper_cfg.max_opening)

    def _draw_cloud(self, view: WorldView) -> None:
        obs = view.obs
        if obs is None or view.maps is None:
            self.cloud.visible = self.env_cloud.visible = False
            return
        shown = (obs.points + obs.normals * CLOUD_LIFT).astype(np.float32)
        on = obs.is_object
        self.cloud.points = shown[on]
        self.cloud.colors = heatmap_colors(getattr(view.maps, self.heatmap)[on])
        env = np.round(np.clip(obs.colors[~on] * ENV_SHADE, 0.0, 1.0) * 255).astype(np.uint8)
        self.env_cloud.points = shown[~on]
        self.env_cloud.colors = env
        self.cloud.visible = self.env_cloud.visible = True

    def _draw_grasps(self, view: WorldView) -> None:
        if not view.grasps or view.terminal:
            for name in ("/grasps", "/grasps_chosen"):
                self.server.scene.add_line_segments(
                    name, np.zeros((1, 2, 3), np.float32), (0, 0, 0), visible=False
                )
            return
        g = self._gripper_cfg
        half = g.max_opening / 2
        base = g.tip_z - g.finger_length
        stem = base - g.palm_size[2] / 2
        # One glyph in the gripper frame: two fingers, the palm bar, the approach stem.
        local = np.array(
            [
                [[0, half, base], [0, half, g.tip_z]],
                [[0, -half, base], [0, -half, g.tip_z]],
                [[0, -half, base], [0, half, base]],
                [[0, 0, stem], [0, 0, base]],
            ],
            dtype=np.float64,
        )

        def glyph(gr) -> np.ndarray:
            return local @ _euler_matrix(gr.euler).T + np.asarray(gr.contact)

        segments, colors = [], []
        scores = np.array([gr.score for gr in view.grasps])
        for gr, color in zip(view.grasps, heatmap_colors(scores), strict=True):
            segments.append(glyph(gr))
            colors.append(np.broadcast_to(color, (len(local), 2, 3)))
        self.server.scene.add_line_segments(
            "/grasps",
            np.concatenate(segments).astype(np.float32),
            np.concatenate(colors).astype(np.uint8),
            thickness=GLYPH_THICKNESS,
        )
        chosen = view.chosen_grasp
        self.server.scene.add_line_segments(
            "/grasps_chosen",
            (glyph(chosen) if chosen else local).astype(np.float32),
            CHOSEN_GRASP_COLOR,
            thickness=CHOSEN_GLYPH_THICKNESS,
            visible=chosen is not None,
        )

    def _hide(self, name: str) -> None:
        node = self._nodes.get(name)
        if node is not None:
            node.visible = False

    def _draw_selection(self, view: WorldView) -> None:
        sel = view.selection
        if sel is None or view.terminal or view.mode != "live" or view.obs is None:
            for node in (self.contact, self.handle):
                node.visible = False
            for name in ("proposals", "push", "stem", "tip", "predicted"):
                self._hide(name)
            return
        p = np.asarray(sel.point, np.float64)
        self.contact.position = tuple(p)
        self.contact.visible = True
        self._plane_z = float(view.obs.points[view.obs.is_object, 2].max()) + PUSH_PLANE_CLEARANCE
        origin = np.array([p[0], p[1], self._plane_z])
        self._segments("stem", np.array([[p, origin]]), STEM_COLOR)
        if sel.proposals:
            ends = origin + np.array([[*s.displacement, 0.0] for s in sel.proposals])
            scores = np.array([s.score for s in sel.proposals])
            self._nodes["proposals"] = self.server.scene.add_arrows(
                "/selection/proposals",
                np.stack([np.broadcast_to(origin, ends.shape), ends], axis=1).astype(np.float32),
                heatmap_colors(scores),
                shaft_radius=PROPOSAL_SHAFT,
                head_radius=PROPOSAL_HEAD,
                head_length=HEAD_LENGTH,
            )
        else:
            self._hide("proposals")
        vec = view.push_vector
        if vec is None:
            self.handle.visible = False
            for name in ("push", "tip", "predicted"):
                self._hide(name)
            return
        self._draw_prediction(view)
        self._draw_push_arrow(p, vec)
        self.handle.position = (p[0] + vec[0], p[1] + vec[1], self._plane_z)
        self.handle.visible = True

    def _draw_prediction(self, view: WorldView) -> None:
        """The observed object points where the push model carries them (their heights
        kept, lifted like the cloud so the table does not hide them)."""
        motion, obs = view.push_prediction, view.obs
        if motion is None or obs is None:
            self._hide("predicted")
            return
        held = obs.points[obs.is_object].astype(np.float64)
        carried = np.column_stack([motion.apply(held[:, :2]), held[:, 2] + CLOUD_LIFT])
        self._nodes["predicted"] = self.server.scene.add_point_cloud(
            "/selection/predicted",
            carried.astype(np.float32),
            PREDICTED_COLOR,
            point_size=ENV_POINT_SIZE,
            point_shape="circle",
            precision="float32",
        )

    def _segments(self, name: str, points: np.ndarray, color: tuple[int, int, int]) -> None:
        self._nodes[name] = self.server.scene.add_line_segments(
            f"/selection/{name}", points.astype(np.float32), color, thickness=STEM_THICKNESS
        )

    def _draw_push_arrow(self, p: np.ndarray, vec: tuple[float, float]) -> None:
        """The push vector in the push plane (above the object) and a drop line from its
        tip to the contact height, where the gripper will travel."""
        origin = np.array([p[0], p[1], self._plane_z])
        tip = origin + np.array([vec[0], vec[1], 0.0])
        self._nodes["push"] = self.server.scene.add_arrows(
            "/selection/push",
            np.array([[origin, tip]], np.float32),
            PUSH_COLOR,
            shaft_radius=PUSH_SHAFT,
            head_radius=PUSH_HEAD,
            head_length=HEAD_LENGTH,
        )
        self._segments("tip", np.array([[tip, (tip[0], tip[1], p[2])]]), STEM_COLOR)

    # ------------------------------------------------------------------ animation
    def animate(self, outcome: PushOutcome | GraspOutcome) -> None:
        """Play an outcome's 30 Hz object and gripper trajectory (see MAX_ANIMATION_S)."""
        tr = outcome.trajectory
        if not tr.t:
            return
        t = np.asarray(tr.t, np.float64)
        speed = max(PLAYBACK_SPEED, (t[-1] - t[0]) / MAX_ANIMATION_S)
        start = time.perf_counter()
        min_gap = 1.0 / MAX_FPS
        last = -math.inf
        for k in range(len(t)):
            due = start + (t[k] - t[0]) / speed
            now = time.perf_counter()
            if now < due:
                time.sleep(due - now)
            elif k < len(t) - 1 and now - last < min_gap:
                continue  # behind schedule: drop the frame, keep the last one
            with self.server.atomic():
                row = tr.object[k]
                self.set_object_pose(row[:3], row[3:7])
                if k < len(tr.gripper):
                    self.set_gripper(tr.gripper[k], tr.opening[k])
            last = time.perf_counter()

    # ------------------------------------------------------------------ actions
    def click(
        self, origin: Any, direction: Any, client: viser.ClientHandle | None = None
    ) -> WorldView:
        """A click ray: select the contact point and draw its proposals."""
        view = self.controller.select_ray(origin, direction)
        self.draw(view)
        return view

    def _on_handle(self, event: viser.TransformControlsEvent) -> None:
        if event.client is None:
            return
        view = self.controller.view()
        if view.selection is None:
            return
        p = np.asarray(view.selection.point)
        pos = np.asarray(event.target.position)
        dx, dy = float(pos[0] - p[0]), float(pos[1] - p[1])
        if event.phase != "end":
            with self._draw_lock:
                self._draw_push_arrow(p, (dx, dy))
            return
        try:
            self.draw(self.controller.set_push_vector(dx, dy))
        except ValueError as exc:
            self.notify(event.client, "Push vector not set", str(exc), color="yellow")
            self.draw(self.controller.view(), force=True)

    def run_step(
        self, what: str, client: viser.ClientHandle | None, step: Callable[[], StepResult]
    ) -> StepResult:
        """Run one controller step with a progress notification and report its outcome."""
        note = self.notify(client, what, "running in SAPIEN ...", loading=True)
        try:
            result = step()
        finally:
            if note is not None:
                note.remove()
        self.draw(self.controller.view())
        self._report(client, result)
        return result

    def _report(self, client: viser.ClientHandle | None, result: StepResult) -> None:
        kind = "Push" if isinstance(result.outcome, PushOutcome) else "Grasp"
        body = result.summary
        if result.c2_before is not None or result.c2_after is not None:
            body += f"; c2_hat {_fmt(result.c2_before)} -> {_fmt(result.c2_after)}"
        if result.flags:
            body += "; flagged: " + ", ".join(result.flags)
        color = "green" if result.success and not result.flags else "yellow"
        if result.flags and set(result.flags) - {"no_contact"}:
            color = "red"
        self.notify(client, f"{kind} (step {result.index}, {result.source})", body, color=color)

    def run_push(self, client: viser.ClientHandle | None = None) -> StepResult:
        return self.run_step("Push", client, lambda: self.controller.push(animate=self.animate))

    def run_grasp(
        self, client: viser.ClientHandle | None = None, at_selection: bool = False
    ) -> StepResult:
        return self.run_step(
            "Grasp",
            client,
            lambda: self.controller.grasp(at_selection=at_selection, animate=self.animate),
        )

    def run_auto(self, client: viser.ClientHandle | None = None) -> list[StepResult]:
        """The closed loop from the current state, with at most "Max pushes" pushes (the
        field holds whole numbers; the controller refuses one out of range)."""
        limit = int(self.max_pushes_input.value)
        note = self.notify(client, "Auto", "closed-loop policy running ...", loading=True)

        def step_done(result: StepResult) -> None:
            self.draw(self.controller.view())
            self._report(client, result)

        try:
            results = self.controller.auto(animate=self.animate, on_step=step_done, max_steps=limit)
        finally:
            if note is not None:
                note.remove()
        self.draw(self.controller.view())
        stop = self.controller.auto_stop
        self.notify(client, "Auto finished", f"stopped pushing: {STOP_TEXT.get(stop, stop)}")
        return results

    # ------------------------------------------------------------------ GUI
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.configure_theme(control_width="large", show_share_button=False)
        self._build_world_panel(gui)
        self._build_view_panel(gui)
        self._build_push_panel(gui)
        self._build_act_panel(gui)
        self._build_history_panel(gui)
        self._build_recording_panel(gui)

    def _build_world_panel(self, gui: viser.GuiApi) -> None:
        view = self.controller.view()
        with gui.add_folder("World"):
            self.scene_input = gui.add_dropdown("Scene", SCENES, initial_value=view.scene_name)
            self.object_input = gui.add_dropdown(
                "Object", self.controller.categories, initial_value=view.object_key
            )
            self.seed_input = gui.add_number("Shape seed", view.seed, step=1)
            load = gui.add_button("Load world", hint="Build scene + object and drop the object")

            @load.on_click
            @self.reported("Load world")
            def _(event: viser.GuiEvent) -> None:
                seed = self.seed_input.value
                view = self.controller.load_world(
                    self.scene_input.value, self.object_input.value, seed
                )
                self.draw(view)

            place = gui.add_button("New placement", hint="Drop the object again (next seed)")

            @place.on_click
            @self.reported("New placement")
            def _(event: viser.GuiEvent) -> None:
                self.draw(self.controller.new_placement())

    def _build_view_panel(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Affordance"):
            self.heatmap_input = gui.add_dropdown(
                "Heatmap", tuple(HEATMAPS), initial_value=next(iter(HEATMAPS))
            )

            @self.heatmap_input.on_update
            @self.reported("Heatmap")
            def _(event: viser.GuiEvent) -> None:
                self.heatmap = HEATMAPS[self.heatmap_input.value]
                self.draw(self.controller.view(), force=True)

            gui.add_html(_legend_html())
            mesh = gui.add_checkbox("Show object mesh", self.show_mesh)

            @mesh.on_update
            def _(event: viser.GuiEvent) -> None:
                self.show_mesh = bool(mesh.value)
                self.mesh.visible = self.show_mesh

            self.status_md = gui.add_markdown("")

    def _build_push_panel(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Push"):
            self.selection_md = gui.add_markdown("Click on the object to choose the contact point.")
            self.dx_input = gui.add_number("dx (m)", 0.0, step=0.005)
            self.dy_input = gui.add_number("dy (m)", 0.0, step=0.005)

            @self.dx_input.on_update
            @self.reported("Push vector")
            def _(event: viser.GuiEvent) -> None:
                if event.client is not None:
                    self._typed_vector()

            @self.dy_input.on_update
            @self.reported("Push vector")
            def _(event: viser.GuiEvent) -> None:
                if event.client is not None:
                    self._typed_vector()

            self.narrow_input = gui.add_checkbox(
                "Narrow gripper",
                False,
                hint="Turn the gripper a quarter turn: 0.06 m of palm across the push, not 0.20",
            )

            @self.narrow_input.on_update
            @self.reported("Narrow gripper")
            def _(event: viser.GuiEvent) -> None:
                if event.client is not None:
                    self.draw(self.controller.set_push_narrow(bool(self.narrow_input.value)))

            best = gui.add_button("Use best proposal", hint="Push vector := best P1 proposal")

            @best.on_click
            @self.reported("Use best proposal")
            def _(event: viser.GuiEvent) -> None:
                self.draw(self.controller.use_proposal(0))

            push = gui.add_button("Run push", color="orange")

            @push.on_click
            @self.reported("Push")
            def _(event: viser.GuiEvent) -> None:
                self.run_push(event.client)

    def _typed_vector(self) -> None:
        self.draw(self.controller.set_push_vector(self.dx_input.value, self.dy_input.value))

    def _build_act_panel(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Grasp and policy"):
            best = gui.add_button("Grasp (policy's choice)", color="green")

            @best.on_click
            @self.reported("Grasp")
            def _(event: viser.GuiEvent) -> None:
                self.run_grasp(event.client)

            at_point = gui.add_button("Grasp at clicked point")

            @at_point.on_click
            @self.reported("Grasp")
            def _(event: viser.GuiEvent) -> None:
                self.run_grasp(event.client, at_selection=True)

            nxt = gui.add_button("Policy's next step")

            @nxt.on_click
            @self.reported("Policy's next step")
            def _(event: viser.GuiEvent) -> None:
                view, text = self.controller.suggest()
                self.draw(view)
                self.notify(event.client, "Policy's next step", text)

            self.max_pushes_input = gui.add_number(
                "Max pushes",
                self.controller.policy.config.max_steps,
                min=0,
                max=MAX_AUTO_STEPS,
                step=1,
                hint="Auto pushes at most this often, then grasps (the policy's max_steps)",
            )
            auto = gui.add_button("Auto (closed loop)", color="violet")

            @auto.on_click
            @self.reported("Auto")
            def _(event: viser.GuiEvent) -> None:
                self.run_auto(event.client)

    def _build_history_panel(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("History"):
            undo = gui.add_button("Undo")

            @undo.on_click
            @self.reported("Undo")
            def _(event: viser.GuiEvent) -> None:
                self.draw(self.controller.undo())

            self.history_md = gui.add_markdown("")

    def _build_recording_panel(self, gui: viser.GuiApi) -> None:
        with gui.add_folder("Recording"):
            self.recording_md = gui.add_markdown("")
            self.browse_input = gui.add_dropdown("Step", ("initial state",), visible=False)

            @self.browse_input.on_update
            @self.reported("Browse")
            def _(event: viser.GuiEvent) -> None:
                if event.client is None:  # set by draw(): never call the controller here
                    return
                view = self.controller.view()
                if view.browse is None:
                    return
                labels = view.browse.labels
                if self.browse_input.value in labels:
                    self.draw(self.controller.browse(labels.index(self.browse_input.value)))

            self.resume_button = gui.add_button("Resume from this step", visible=False)

            @self.resume_button.on_click
            @self.reported("Resume")
            def _(event: viser.GuiEvent) -> None:
                self.draw(self.controller.resume())
                self.notify(event.client, "Resumed", "a new recording continues from this step")

    # ------------------------------------------------------------------ panels
    def _update_panels(self, view: WorldView) -> None:
        self.scene_input.value = view.scene_name
        if view.object_key in self.object_input.options:
            self.object_input.value = view.object_key
        self.seed_input.value = view.seed
        self.status_md.content = self._status_text(view)
        self.selection_md.content = self._selection_text(view)
        if view.push_vector is not None:
            self.dx_input.value = round(view.push_vector[0], 4)
            self.dy_input.value = round(view.push_vector[1], 4)
        self.narrow_input.value = view.push_narrow
        self.history_md.content = self._history_text(view)
        self._update_recording(view)

    @staticmethod
    def _status_text(view: WorldView) -> str:
        lines = [
            f"**{view.scene_name}** / **{view.obj.name}** (placement {view.placement_seed})",
            f"c2_hat **{_fmt(view.c2_hat)}** (theta_g {view.theta_g:.2f}): **{view.verdict}**",
        ]
        if view.terminal:
            lines.append(f"_{view.terminal}_")
        return "\n\n".join(lines)

    @staticmethod
    def _selection_text(view: WorldView) -> str:
        sel = view.selection
        if sel is None:
            return "Click on the object to choose the contact point."
        x, y, z = sel.point
        best = f", best C1 {sel.proposals[0].score:.3f}" if sel.proposals else ""
        text = f"contact ({x:.3f}, {y:.3f}, {z:.3f}); {len(sel.proposals)} proposals{best}"
        if view.push_vector is not None:
            length = math.hypot(*view.push_vector)
            source = f"{view.push_source}, narrow gripper" if view.push_narrow else view.push_source
            text += f"\n\npush {length:.3f} m ({source}); drag the handle to change it"
            if view.push_hazard:
                text += f"\n\n**screen: unsafe**: {HAZARD_TEXT[view.push_hazard]}"
            elif view.push_hazard == "":
                text += "\n\nscreen: clear"
            motion = view.push_prediction
            if motion is not None:
                turn = math.degrees(motion.turn)
                moved = float(np.hypot(*motion.shift))
                text += (
                    f"\n\npush model: the object turns {turn:+.0f} deg and its centre "
                    f"moves {moved:.3f} m (pale points)"
                )
        return text

    @staticmethod
    def _history_text(view: WorldView) -> str:
        if not view.history:
            return "_no steps yet_"
        rows = ["| # | action | source | c2 before -> after | outcome |", "|---|---|---|---|---|"]
        for h in view.history:
            if h.kind == "undo":
                where = "initial state" if h.step < 0 else f"after step {h.step}"
                rows.append(f"| | undo | | | back to {where} |")
                continue
            outcome = h.summary + (" **" + ", ".join(h.flags) + "**" if h.flags else "")
            name = f"~~{h.kind}~~" if h.undone else h.kind
            rows.append(
                f"| {h.step} | {name} | {h.source} | {_fmt(h.c2_before)} -> {_fmt(h.c2_after)} "
                f"| {outcome} |"
            )
        return "\n".join(rows)

    def _update_recording(self, view: WorldView) -> None:
        browsing = view.browse is not None
        self.browse_input.visible = browsing
        self.resume_button.visible = browsing
        if view.browse is not None:
            self.recording_md.content = (
                f"Browsing `{view.browse.path.name}`: pick a step, then resume from it "
                "(a new recording)."
            )
            labels = view.browse.labels
            if tuple(self.browse_input.options) != labels:
                self.browse_input.options = labels
            self.browse_input.value = labels[view.browse.position]
        elif view.recording is not None:
            self.recording_md.content = f"Recording to `{view.recording}`"
