"""Explorer without a browser: the controller (picking, push, undo, grasp, Auto, bad input,
serialised actions, recordings read back and replayed, resume), the viser app driven
in-process, and the ``explore`` / ``bench explore`` commands' error paths.

The policy is freshly initialised (meaningless scores, every code path) with a small
backbone so the tests stay quick.
"""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import threading
import time
import urllib.request

import numpy as np
import pytest
import rerun as rr
import torch
from typer.testing import CliRunner

import explorer.controller as controller_module
from explorer.app import ExplorerApp, make_server
from explorer.controller import MAX_PUSH_LENGTH, PICK_RADIUS, Controller
from explorer.serve import is_loopback
from preafford.cli import app as cli
from preafford.learning.networks import Module, ModuleConfig
from preafford.learning.pointnet2 import PointNet2Config
from preafford.policy import STOP_TEXT, PolicyConfig, PreAffordPolicy
from preafford.record import read_session, replay
from preafford.sim import Grasp

SMALL = PointNet2Config(
    sa_points=(128, 32),
    sa_radii=(0.05, 0.2),
    sa_neighbours=(16, 16),
    sa_mlps=((16, 16, 32), (32, 32, 64)),
    fp_mlps=((32,), (32,)),
    out_channels=160,
)
N_POINTS = 1024
PUSH_LENGTH = 0.08
#: A push that carries the object this far (m) past the table edge.
OVER_THE_EDGE = 0.2


def small_policy() -> PreAffordPolicy:
    torch.manual_seed(0)
    return PreAffordPolicy(
        Module(ModuleConfig(action="push", backbone=SMALL)),
        Module(ModuleConfig(action="grasp", backbone=SMALL)),
        PolicyConfig(n_points=N_POINTS, pregrasp_points=4, grasp_points=4, max_steps=1),
    )


@pytest.fixture(autouse=True)
def _quiet_rerun(monkeypatch):
    monkeypatch.setenv("CI", "1")
    monkeypatch.setenv("RERUN_ANALYTICS", "0")


@pytest.fixture(scope="module")
def policy() -> PreAffordPolicy:
    return small_policy()


@pytest.fixture
def ctl(policy, tmp_path):
    c = Controller(policy, "edge", "tablet", 0, recordings_dir=tmp_path / "rec")
    yield c
    c.close()


def ray_to(c: Controller, index: int) -> tuple[np.ndarray, np.ndarray]:
    """A click ray from the observation's camera through observed point ``index``."""
    obs = c.view().obs
    origin = obs.camera_position
    return origin, obs.points[index].astype(np.float64) - origin


def push_through_centre(c: Controller) -> tuple[int, tuple[float, float]]:
    """An object point on the trailing side and a push through the object's centre."""
    obs = c.view().obs
    idx = obs.object_indices
    pts = obs.points[idx].astype(np.float64)
    centre = pts.mean(0)
    u = np.array([1.0, 0.0])
    rel = pts[:, :2] - centre[:2]
    along, across = rel @ u, np.abs(rel[:, 1])
    trailing = along <= np.quantile(along, 0.1)
    k = int(np.flatnonzero(trailing)[np.argmin(across[trailing])])
    return int(idx[k]), (PUSH_LENGTH * u[0], PUSH_LENGTH * u[1])


def do_push(c: Controller, **kw):
    index, vec = push_through_centre(c)
    c.select_index(index)
    c.set_push_vector(*vec)
    return c.push(**kw)


# --------------------------------------------------------------------------- picking


def test_click_ray_selects_the_front_object_point_and_its_proposals(ctl, policy):
    view = ctl.view()
    obs = view.obs
    target = int(obs.object_indices[len(obs.object_indices) // 2])
    view = ctl.select_ray(*ray_to(ctl, target))
    sel = view.selection
    assert sel is not None and obs.is_object[sel.index]
    assert np.linalg.norm(np.subtract(sel.point, obs.points[target])) <= 2 * PICK_RADIUS
    scores = [p.score for p in sel.proposals]
    assert len(scores) == policy.config.pregrasp_proposals
    assert scores == sorted(scores, reverse=True)
    assert all(p.point_index == sel.index for p in sel.proposals)
    # Every proposal is screened; the push vector starts as the best clear one (when it is
    # long enough to run), and the view screens whatever vector is current.
    assert all(p.hazard is not None for p in sel.proposals)
    if view.push_vector is not None:
        assert view.push_source == "proposal"
        first = next((p for p in sel.proposals if not p.hazard), sel.proposals[0])
        assert view.push_vector == pytest.approx(first.displacement)
        assert view.push_hazard == first.hazard
        assert ("screen: clear" in ExplorerApp._selection_text(view)) == (first.hazard == "")


def test_click_on_the_environment_or_on_nothing_explains_itself(ctl):
    obs = ctl.view().obs
    env = int(np.flatnonzero(~obs.is_object)[-1])
    with pytest.raises(ValueError, match="environment"):
        ctl.select_ray(*ray_to(ctl, env))
    with pytest.raises(ValueError, match="no observed point"):
        ctl.select_ray(obs.camera_position, -(obs.points[0] - obs.camera_position))
    assert ctl.view().selection is None


# --------------------------------------------------------------------------- steps


def test_push_changes_the_pose_and_undo_restores_it(ctl):
    start = ctl.view().state
    result = do_push(ctl)
    view = ctl.view()
    assert result.outcome.contacted
    assert math.dist(view.state.position, start.position) > 0.01
    assert result.c2_before is not None and result.c2_after is not None
    assert view.c2_hat == pytest.approx(result.c2_after)
    assert view.selection is None  # the old point belongs to the old observation
    assert [h.kind for h in view.history] == ["push"]
    view = ctl.undo()
    assert view.state == start
    assert [(h.kind, h.undone) for h in view.history] == [("push", True), ("undo", False)]
    with pytest.raises(ValueError, match="nothing to undo"):
        ctl.undo()


def test_grasp_is_terminal_until_undo(ctl, policy):
    view = ctl.view()
    before = view.state
    result = ctl.grasp()
    assert isinstance(result.action, Grasp) and result.source == "proposal"
    # The grasp the view highlights, which is the policy's own choice.
    assert view.chosen_grasp == policy.choose_grasp(view.obs, list(view.grasps))
    assert result.action == view.chosen_grasp.action
    assert ctl.view().terminal
    for act in (ctl.grasp, lambda: ctl.select_index(0), ctl.auto):
        with pytest.raises(ValueError, match="Undo"):
            act()
    assert ctl.undo().state == before and not ctl.view().terminal


def test_the_policys_next_step_is_shown_and_runs_only_on_request(ctl, policy, tmp_path):
    view = ctl.view()
    plan = policy.plan(view.obs)
    assert plan.verdict == "pregrasp"  # a flat tablet on the table
    best = plan.push_proposals[0]
    shown, text = ctl.suggest()
    assert shown.state == view.state and len(shown.history) == 0  # nothing ran
    assert shown.selection.index == best.point_index
    assert shown.push_vector == pytest.approx(best.displacement)
    assert shown.push_source == "policy" and text.startswith("it would push")
    result = ctl.push()
    assert result.source == "policy" and result.action == best.action
    # A policy that finds everything graspable would grasp: the text says why.
    sure = policy.with_config(theta_g=0.0, verify_views=0)
    sure_ctl = Controller(sure, "edge", "tablet", 0, recordings_dir=tmp_path)
    try:
        shown, text = sure_ctl.suggest()
        assert shown.selection is None and shown.push_vector is None
        assert text.startswith("it would grasp (c2_hat reached theta_g")
    finally:
        sure_ctl.close()
    # With the closed loop's grasp check on, a grasp the fresh views doubt is not taken.
    doubt = sure.with_config(verify_views=2, verify_score=1.0)
    doubt_ctl = Controller(doubt, "edge", "tablet", 0, recordings_dir=tmp_path)
    try:
        shown, text = doubt_ctl.suggest()
        assert "of its grasp from 2 fresh views" in text and "below verify_score 1.00" in text
        assert text.startswith("it would push") and shown.push_source == "policy"
    finally:
        doubt_ctl.close()


def test_bad_input_is_rejected_with_a_clear_message(ctl):
    with pytest.raises(ValueError, match="click on the object first"):
        ctl.set_push_vector(0.1, 0.0)
    with pytest.raises(ValueError, match="contact point"):
        ctl.push()
    ctl.select_index(int(ctl.view().obs.object_indices[0]))
    for dx, dy, why in [
        (float("nan"), 0.0, "finite"),
        (float("inf"), 0.0, "finite"),
        (1e9, 0.0, "exceeds"),
        (0.0, 0.0, "shorter"),
        ("ten", 0.0, "numbers"),
    ]:
        with pytest.raises(ValueError, match=why):
            ctl.set_push_vector(dx, dy)
    for seed in (-1, 1.5, "x", float("nan"), 2**40, True):
        with pytest.raises(ValueError, match="seed"):
            ctl.load_world("edge", "tablet", seed)
    with pytest.raises(ValueError, match="unknown scene"):
        ctl.load_world("moon", "tablet", 0)
    with pytest.raises(ValueError, match="unknown object"):
        ctl.load_world("edge", "teapot", 0)
    with pytest.raises(ValueError, match="out of range"):
        ctl.select_index(10**6)
    with pytest.raises(ValueError, match="finite"):
        ctl.select_ray((0.0, 0.0, float("nan")), (0.0, 0.0, -1.0))
    with pytest.raises(ValueError, match="non-zero"):
        ctl.select_ray((0.0, 0.0, 1.0), (0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="no recording"):
        ctl.resume()
    assert ctl.view().history == ()  # nothing was executed


def test_a_push_off_the_table_is_allowed_and_flagged(policy, tmp_path):
    c = Controller(policy, "edge", "tablet", 0, recordings_dir=tmp_path)
    try:
        edge = c.view().scene.feature("edge")
        obs = c.view().obs
        pts = obs.points[obs.object_indices].astype(np.float64)
        u = np.asarray(edge.approach)
        k = int(obs.object_indices[np.argmin(pts[:, :2] @ u)])
        c.select_index(k)
        to_edge = float(edge.signed_distance(pts[:, :2]).max())  # the object's far side
        view = c.set_push_vector(*(min(MAX_PUSH_LENGTH, to_edge + OVER_THE_EDGE) * u))
        # The screen foresees the fall and says so; the push is still the user's to run.
        assert view.push_hazard == "falls"
        assert "screen: unsafe" in ExplorerApp._selection_text(view)
        result = c.push()
        assert "fell_off" in result.flags
        assert "fell off" in c.view().terminal
        assert c.undo().terminal == ""
    finally:
        c.close()


def test_auto_runs_the_closed_loop_and_logs_policy_steps(ctl):
    seen = []
    results = ctl.auto(on_step=seen.append)
    assert results and seen == results
    assert all(r.source == "policy" for r in results)
    assert isinstance(results[-1].action, Grasp) or results[-1].flags
    assert len(results) <= ctl.policy.config.max_steps + 1
    if isinstance(results[-1].action, Grasp):
        assert ctl.view().terminal


def test_max_pushes_input_limits_the_auto_run(ctl):
    """The Max pushes field starts at the policy's max_steps; at 0 Auto grasps at once, and
    a limit out of range is refused before anything runs."""
    server = make_server(port=0)
    try:
        ui = ExplorerApp(server, ctl)
        assert not ctl.view().history
        assert ui.max_pushes_input.value == ctl.policy.config.max_steps
        ui.max_pushes_input.value = 150  # typed past the field's max
        with pytest.raises(ValueError, match="integer in 0..100, got 150"):
            ui.run_auto()
        assert not ctl.view().history  # nothing ran
        with pytest.raises(ValueError, match="integer in 0..100"):
            ctl.auto(max_steps=2.5)
        ui.max_pushes_input.value = 0
        client = FakeClient()
        results = ui.run_auto(client)
        assert len(results) == 1 and isinstance(results[0].action, Grasp)
        # It says why it stopped: at once graspable, or the limit of 0 pushes.
        assert ctl.auto_stop in ("graspable", "limit")
        assert client.notes[-1] == ("Auto finished", f"stopped pushing: {STOP_TEXT[ctl.auto_stop]}")
    finally:
        server.stop()


def test_actions_from_two_threads_are_serialised(ctl, monkeypatch):
    """A push in one thread and an undo arriving mid-push in another: the undo waits for
    the push and then undoes it (it would fail with "nothing to undo" otherwise)."""
    active, overlaps = [0], []
    entered = threading.Event()
    real_push = controller_module.push

    def slow_push(*args, **kw):
        active[0] += 1
        overlaps.append(active[0])
        entered.set()
        time.sleep(0.3)
        try:
            return real_push(*args, **kw)
        finally:
            active[0] -= 1

    monkeypatch.setattr(controller_module, "push", slow_push)
    start = ctl.view().state
    errors: list[BaseException] = []

    def guarded(fn):
        def run():
            try:
                fn()
            except BaseException as exc:  # noqa: BLE001
                errors.append(exc)

        return run

    pusher = threading.Thread(target=guarded(lambda: do_push(ctl)))
    undoer = threading.Thread(target=guarded(lambda: entered.wait(10) and ctl.undo()))
    pusher.start()
    undoer.start()
    pusher.join()
    undoer.join()
    assert not errors, errors
    assert overlaps == [1]
    assert ctl.view().state == start
    assert [h.kind for h in ctl.view().history] == ["push", "undo"]


# --------------------------------------------------------------------------- recordings


def test_session_recording_reads_back_and_replays_with_zero_deviation(ctl):
    do_push(ctl)
    ctl.grasp()
    ctl.undo()
    do_push(ctl)
    path = ctl.recording_path
    ctl.close()
    session = read_session(path)
    assert session.complete
    assert [s.type for s in session.steps] == ["push", "grasp", "push"]
    assert session.steps[1].source == "proposal"
    assert [(u.before_step, u.to_step) for u in session.undos] == [(2, 0)]
    assert session.steps[2].start_step == 0
    assert all(s.c2_before is not None for s in session.steps)
    report = replay(path)
    assert report.ok, report.format()
    assert report.max_position_deviation == 0.0 and report.max_rotation_deviation == 0.0


def test_a_narrow_push_is_screened_run_recorded_and_replayed_narrow(ctl):
    """The Narrow gripper choice (preafford.sim.state.Push.narrow) reaches the screen, the
    push model, the simulator and the recording, which replays it exactly."""
    index, vec = push_through_centre(ctl)
    ctl.select_index(index)
    ctl.set_push_vector(*vec)
    with pytest.raises(ValueError, match="narrow must be True or False"):
        ctl.set_push_narrow("yes")
    assert not ctl.view().push_narrow
    view = ctl.set_push_narrow(True)
    assert view.push_narrow and view.push_source == "user"
    point = view.selection.point
    assert view.push_hazard == ctl.policy.push_hazard(view.obs, point, vec, narrow=True)
    result = ctl.push()
    assert result.action.narrow and result.outcome.contacted
    assert not ctl.view().push_narrow  # a new observation starts with the paper's push
    path = ctl.recording_path
    ctl.close()
    session = read_session(path)
    assert [s.action.narrow for s in session.steps] == [True]
    report = replay(path)
    assert report.ok and report.max_position_deviation == 0.0, report.format()


def test_the_selected_pushs_preview_is_computed_once_per_push(ctl, monkeypatch):
    """view() runs on every UI event: the screen's verdict and the push model's motion of
    the selected push are computed once, and again only when the push or the state
    changes."""
    calls = []
    screen = ctl.policy.push_hazard

    def counted(*args, **kwargs):
        calls.append(args[2:])
        return screen(*args, **kwargs)

    monkeypatch.setattr(ctl.policy, "push_hazard", counted)
    index, vec = push_through_centre(ctl)
    ctl.select_index(index)
    ctl.set_push_vector(*vec)  # selecting a point screens its proposals as well
    calls.clear()
    first = ctl.view()
    for _ in range(3):
        again = ctl.view()
        assert again.push_hazard == first.push_hazard
        assert again.push_prediction is first.push_prediction
    assert calls == []  # the verdict of set_push_vector's own view is reused
    moved = ctl.set_push_vector(vec[0] * 0.5, vec[1] * 0.5)
    assert len(calls) == 1 and moved.push_prediction is not first.push_prediction
    # A shorter push through the centre carries the object a shorter way.
    assert np.hypot(*moved.push_prediction.shift) < np.hypot(*first.push_prediction.shift)
    ctl.push()
    assert ctl.view().push_hazard is None and ctl.view().push_prediction is None


def test_a_recording_can_be_browsed_and_resumed_in_a_new_recording(policy, tmp_path):
    with Controller(policy, "edge", "tablet", 0, recordings_dir=tmp_path) as c:
        first = do_push(c)
        do_push(c)
        old = c.recording_path
    session = read_session(old)
    server = make_server(port=0)
    with Controller(policy, recordings_dir=tmp_path, recording=session) as c:
        ui = ExplorerApp(server, c)
        view = c.view()
        assert view.mode == "browse" and view.recording is None
        assert len(view.browse.labels) == 3 and view.browse.position == 2
        assert ui.browse_input.visible and tuple(ui.browse_input.options) == view.browse.labels
        with pytest.raises(ValueError, match="Resume"):
            c.push()
        with pytest.raises(ValueError, match="0..2"):
            c.browse(7)
        view = c.browse(1)
        assert view.state.position == first.outcome.state_after.position
        view = c.resume()
        ui.draw(view)
        assert not ui.resume_button.visible
        assert view.mode == "live" and view.recording not in (None, old)
        do_push(c)
        new = c.recording_path
    server.stop()
    resumed = read_session(new)
    assert resumed.initial_state == session.steps[0].state_after
    assert resumed.meta["resumed_from"] == str(old)
    assert len(resumed.steps) == 1 and replay(new).ok


# --------------------------------------------------------------------------- app


def test_the_app_draws_clicks_and_pushes_and_reports_errors(ctl):
    server = make_server(port=0)
    try:
        ui = ExplorerApp(server, ctl)
        index, vec = push_through_centre(ctl)
        view = ui.click(*ray_to(ctl, index))
        assert view.selection is not None and ui.contact.visible
        view = ctl.set_push_vector(*vec)
        ui.draw(view)
        # The push model's prediction: a push through the centre carries the object
        # straight, and the app draws its points there and says so.
        motion = view.push_prediction
        assert abs(motion.turn) < 0.1
        assert np.hypot(*(np.asarray(motion.shift) - vec)) < 0.3 * np.hypot(*vec)
        predicted = ui._nodes["predicted"]
        held = view.obs.points[view.obs.is_object]
        assert predicted.visible and len(predicted.points) == len(held)
        assert predicted.points[:, :2].mean(0) == pytest.approx(
            held[:, :2].mean(0) + motion.shift, abs=5e-3
        )
        assert "push model: the object turns" in ExplorerApp._selection_text(view)
        ui.narrow_input.value = True  # as the browser's checkbox does
        view = ctl.set_push_narrow(True)
        ui.draw(view)
        assert ui.narrow_input.value and "narrow gripper" in ui.selection_md.content
        view = ctl.set_push_narrow(False)
        ui.draw(view)
        assert not ui.narrow_input.value and "narrow" not in ui.selection_md.content
        before = tuple(ui.object_frame.position)
        result = ui.run_push()
        assert np.allclose(ui.object_frame.position, result.outcome.state_after.position)
        assert tuple(ui.object_frame.position) != before
        assert ui.cloud.visible and "push" in ui.history_md.content

        class Event:
            client = None

        def boom(event):
            raise RuntimeError("simulated failure")

        ui.reported("Test")(boom)(Event())  # reported, not raised
        ui.reported("Test")(lambda e: ctl.set_push_vector(float("nan"), 0))(Event())
        assert ctl.view().history[-1].kind == "push"  # the server state is intact
    finally:
        server.stop()


class FakeClient:
    """Collects the notifications the app sends to one tab."""

    def __init__(self) -> None:
        self.notes: list[tuple[str, str]] = []

    def add_notification(self, title, body, **kw):
        self.notes.append((title, body))


def test_drag_handle_and_numeric_fields_set_the_push_vector(ctl):
    server = make_server(port=0)
    try:
        ui = ExplorerApp(server, ctl)
        index, _ = push_through_centre(ctl)
        ui.draw(ctl.select_index(index))
        p = np.asarray(ctl.view().selection.point)
        client = FakeClient()

        def drag(dx: float, dy: float, phase: str = "end") -> None:
            target = type("Target", (), {"position": np.array([p[0] + dx, p[1] + dy, 1.0])})
            event = type("Event", (), {"client": client, "target": target, "phase": phase})
            ui._on_handle(event)

        drag(0.05, -0.02)
        view = ctl.view()
        assert view.push_vector == pytest.approx((0.05, -0.02))
        assert view.push_source == "user"
        assert ui.dx_input.value == pytest.approx(0.05) and ui.dy_input.value == pytest.approx(
            -0.02
        )
        assert ui.handle.position[2] > max(view.obs.points[view.obs.is_object, 2])  # above it
        drag(3.0, 0.0)  # absurd: rejected with a notification, the vector is unchanged
        assert client.notes and "exceeds" in client.notes[-1][1]
        assert ctl.view().push_vector == pytest.approx((0.05, -0.02))
        ui.dx_input.value, ui.dy_input.value = 0.03, 0.01
        ui._typed_vector()
        assert ctl.view().push_vector == pytest.approx((0.03, 0.01))
    finally:
        server.stop()


# --------------------------------------------------------------------------- CLI


def test_explore_rejects_corrupt_and_foreign_recordings_in_one_line(policy, tmp_path):
    model = policy.save(tmp_path / "model")
    corrupt = tmp_path / "corrupt.rrd"
    corrupt.write_bytes(b"RRF2" + bytes(range(256)) * 4)
    foreign = tmp_path / "foreign.rrd"
    rec = rr.RecordingStream("someone-else")
    rec.save(foreign)
    rec.log("points", rr.Points3D([[0.0, 0.0, 0.0]]))
    rec.flush()
    rec.disconnect()
    runner = CliRunner()
    for path, why in ((corrupt, "readable"), (foreign, "not a PreAfford session")):
        res = runner.invoke(cli, ["explore", "--model", str(model), "--recording", str(path)])
        assert res.exit_code == 2, res.output
        assert len(res.output.strip().splitlines()) == 1 and why in res.output
        assert "Traceback" not in res.output


def test_explore_prints_its_url_and_closes_the_recording_on_sigterm(policy, tmp_path):
    model = policy.save(tmp_path / "model")
    rec_dir = tmp_path / "rec"
    cmd = [sys.executable, "-m", "preafford.cli", "explore", "--model", str(model)]
    cmd += ["--port", "0", "--recordings-dir", str(rec_dir)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        lines = []
        for line in proc.stdout:
            lines.append(line)
            if "http://" in line and "Explorer" in line:
                break
        url = lines[-1].split()[-1]
        port = int(url.rsplit(":", 1)[1])
        assert url.startswith("http://127.0.0.1:") and port > 0
        with urllib.request.urlopen(url, timeout=10) as page:
            assert page.status == 200
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    (path,) = rec_dir.glob("*.rrd")
    assert read_session(path).complete  # the footer was written


def test_loopback_detection():
    assert is_loopback("127.0.0.1") and is_loopback("localhost") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.5")


def test_bench_explore_prints_one_json_object(policy, tmp_path):
    model = policy.save(tmp_path / "model")
    res = CliRunner().invoke(cli, ["bench", "explore", "--model", str(model), "--repeats", "1"])
    assert res.exit_code == 0, res.output
    line = [ln for ln in res.output.splitlines() if ln.startswith("{")][-1]
    out = json.loads(line)
    assert out["click_to_proposals_s"] > 0 and out["push_round_trip_s"] > 0


def test_bench_infer_reports_heatmaps_plan_and_loop_step(policy, tmp_path):
    model = policy.save(tmp_path / "model")
    res = CliRunner().invoke(cli, ["bench", "infer", "--model", str(model), "--repeats", "1"])
    assert res.exit_code == 0, res.output
    out = json.loads([ln for ln in res.output.splitlines() if ln.startswith("{")][-1])
    assert out["views"] == policy.config.views
    # A plan computes the heatmaps and more; a loop step renders and plans >= 1 view.
    assert 0 < out["heatmaps_s"] < out["plan_s"] and out["step_s"] > 0
    # Screening one push, with and without the turn check, is a small part of a plan.
    assert 0 < out["screen_push_s"] < out["plan_s"] and 0 < out["screen_push_turn_s"]
