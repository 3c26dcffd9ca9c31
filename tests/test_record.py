"""Rerun session recordings: write, read back exactly, replay, undo, crashes, bad files, CLI."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
import trimesh
from typer.testing import CliRunner

from preafford import record
from preafford.cli import app
from preafford.geometry import make_scene
from preafford.geometry.objects import object_from_parts
from preafford.record import (
    RecordingError,
    SessionRecorder,
    format_summary,
    heatmap_colors,
    read_session,
    replay,
    summary_table,
)
from preafford.sim import ObjectState, Push, grasp, observe, push
from preafford.sim.sampling import axis_grasps

REPO = Path(__file__).resolve().parents[1]
START = ObjectState((0.0, 0.0, 0.754))


@pytest.fixture(autouse=True)
def _no_rerun_analytics(monkeypatch):
    # Rerun's analytics are off on CI (re_analytics checks $CI); no first-run notice.
    monkeypatch.setenv("CI", "1")
    monkeypatch.setenv("RERUN_ANALYTICS", "0")


def make_slab():
    return object_from_parts(
        [trimesh.creation.box((0.25, 0.17, 0.008))],
        category="tablet",
        name="slab",
        density=1300,
        hard=True,
    )


def push_behind(state: ObjectState, length: float) -> Push:
    """Push along +x at the slab's trailing (-x) end."""
    return Push((state.position[0] - 0.125, state.position[1], 0.756), (length, 0.0))


@pytest.fixture(scope="module")
def world():
    return make_scene("edge", 0, yaw=0.0), make_slab()


@pytest.fixture(scope="module")
def executed(world):
    """Two pushes towards the edge (the second makes the slab overhang) and a grasp."""
    scene, obj = world
    a0 = push_behind(START, 0.10)
    s1, o0 = push(scene, obj, START, a0)
    a1 = push_behind(s1, 0.25)
    s2, o1 = push(scene, obj, s1, a1)
    a2 = axis_grasps(obj, s2)[1]
    o2 = grasp(scene, obj, s2, a2)
    assert o2.success, o2.reason  # the overhang makes it graspable
    return [(a0, o0), (a1, o1), (a2, o2)]


SOURCES = ("user", "proposal", "policy")
C2 = [(0.05, 0.35), (0.35, 0.91), (0.91, None)]


@pytest.fixture(scope="module")
def session_file(world, executed, tmp_path_factory):
    scene, obj = world
    path = tmp_path_factory.mktemp("rec") / "session.rrd"
    obs = observe(scene, obj, START, seed=0)
    n = obs.n_points
    maps = {"pregrasp": np.linspace(0.0, 1.0, n), "grasp": np.linspace(1.0, 0.0, n)}
    with SessionRecorder(
        path, scene=scene, obj=obj, initial_state=START, meta={"who": "test"}
    ) as r:
        for k, ((action, outcome), src, (cb, ca)) in enumerate(
            zip(executed, SOURCES, C2, strict=True)
        ):
            r.log_observation(obs, heatmaps=maps, c2_hat=cb)
            index = r.log_step(
                action, outcome, source=src, c2_before=cb, c2_after=ca, scores={"c1": 0.5 + k}
            )
            assert index == k
    assert r.closed
    return path


# --------------------------------------------------------------------------- round trip


def test_session_reads_back_exactly(world, executed, session_file):
    scene, obj = world
    s = read_session(session_file)
    assert s.complete
    assert s.application_id == "preafford"
    assert s.scene.name == "edge" and s.scene.seed == 0 and s.scene.yaw == 0.0
    assert s.scene.boxes == scene.boxes
    assert s.obj.content_hash() == obj.content_hash()
    assert np.array_equal(s.obj.vertices, obj.vertices) and np.array_equal(s.obj.faces, obj.faces)
    assert s.obj.mass == obj.mass and s.obj.density == obj.density
    assert s.initial_state.position == START.position and s.initial_state.quat == START.quat
    assert s.meta == {"who": "test"}
    assert [st.index for st in s.steps] == [0, 1, 2]
    assert [st.start_step for st in s.steps] == [-1, 0, 1]
    for st, (action, outcome), src, (cb, ca) in zip(s.steps, executed, SOURCES, C2, strict=True):
        assert st.action == action  # dataclass equality of float64 tuples: exact
        assert st.source == src
        assert st.c2_before == cb and st.c2_after == ca
        assert st.outcome["state_after"] == outcome.state_after.to_dict()
        assert st.outcome["state_before"] == outcome.state_before.to_dict()
        assert st.state_after.position == outcome.state_after.position
        assert st.state_after.quat == outcome.state_after.quat
        assert st.outcome["flags"] == dataclasses.asdict(outcome.flags)
        assert st.outcome["sim_time"] == outcome.sim_time
    assert s.steps[0].scores == {"c1": 0.5}
    assert s.steps[2].outcome["success"] is True
    assert s.steps[2].outcome["lift"] == executed[2][1].lift
    assert s.steps[0].outcome["object_displacement"] == list(executed[0][1].object_displacement)


def test_entity_layout(session_file):
    """The structured columns a dataframe query sees, and the float32 pose timelines."""
    from rerun.chunk import RrdReader

    store = RrdReader(session_file).store().stream().collect()
    acts = store.reader(index="step", contents=["/actions"]).to_arrow_table()
    contacts = acts.column("/actions:contact_point").to_pylist()  # a cell: the 3 floats
    s = read_session(session_file)
    assert [tuple(c) for c in contacts] == [st.action.contact for st in s.steps]
    assert [t[0] for t in acts.column("/actions:type").to_pylist()] == ["push", "push", "grasp"]
    outs = store.reader(index="step", contents=["/outcomes"]).to_arrow_table()
    assert [v[0] for v in outs.column("/outcomes:success").to_pylist()] == [True, True, True]

    seen: dict[str, set[bool]] = {}
    for chunk in store.stream():
        seen.setdefault(chunk.entity_path, set()).add(chunk.is_static)
    for ent in ("/world/object", "/world/gripper", "/world/gripper/finger_pos"):
        assert seen[ent] == {False}, ent  # poses only over time, never static
    for ent in ("/world/object/mesh", "/world/gripper/palm", "/world/scene/table", "/session"):
        assert seen[ent] == {True}, ent
    for ent in ("/world/observation/points", "/world/observation/pregrasp", "/metrics/c2_hat"):
        assert seen[ent] == {False}, ent
    assert {"/world/actions/push", "/world/actions/grasp", "/log", "/metrics/c2_before"} <= set(
        seen
    )

    poses = store.reader(index="sim_time", contents=["/world/object"]).to_arrow_table()
    t = np.array(poses.column("sim_time").cast("int64").to_pylist()) / 1e9
    assert len(t) > 60 and np.all(np.diff(t) >= 0)  # three steps, one after the other
    xyz = np.array(
        [v[0] for v in poses.column("/world/object:Transform3D:translation").to_pylist()]
    )
    final = s.steps[1].state_after.position  # the grasp lifts the slab afterwards
    assert np.min(np.linalg.norm(xyz - final, axis=1)) < 1e-6  # float32


def test_recording_ids_unique_and_default_path(world, tmp_path):
    scene, obj = world
    with SessionRecorder(scene=scene, obj=obj, initial_state=START, recordings_dir=tmp_path) as a:
        with SessionRecorder(
            scene=scene, obj=obj, initial_state=START, recordings_dir=tmp_path
        ) as b:
            assert a.path != b.path
            assert a.recording_id != b.recording_id
    assert a.path.parent == tmp_path and a.path.name.endswith("-edge-slab.rrd")
    assert a.path.name[:8].isdigit() and a.path.name[8] == "T"
    ra, rb = read_session(a.path), read_session(b.path)
    assert ra.recording_id == a.recording_id and rb.recording_id == b.recording_id
    assert ra.steps == [] and rb.complete


def test_close_is_idempotent_and_restores_sigterm(world, tmp_path):
    scene, obj = world
    before = signal.getsignal(signal.SIGTERM)
    r = SessionRecorder(tmp_path / "x.rrd", scene=scene, obj=obj, initial_state=START)
    assert signal.getsignal(signal.SIGTERM) is record._on_sigterm
    r.close()
    r.close()
    assert signal.getsignal(signal.SIGTERM) == before
    with pytest.raises(RuntimeError, match="closed"):
        r.log_undo(-1)
    assert read_session(r.path).complete


def test_log_step_validates(world, executed, tmp_path):
    scene, obj = world
    (a0, o0), _, (a2, o2) = executed
    with SessionRecorder(tmp_path / "v.rrd", scene=scene, obj=obj, initial_state=START) as r:
        with pytest.raises(ValueError, match="source"):
            r.log_step(a0, o0, source="robot")
        with pytest.raises(TypeError):
            r.log_step(a0, o2, source="user")
        with pytest.raises(ValueError, match="undo to step 0"):
            r.log_undo(0)
        assert r.next_step == 0


def test_heatmap_colormap_is_viridis():
    c = heatmap_colors(np.array([0.0, 0.5, 1.0, -3.0, 7.0, np.nan]))
    assert c.dtype == np.uint8 and c.shape == (6, 3)
    assert tuple(c[0]) == (68, 1, 84)  # viridis(0)
    assert tuple(c[2]) == (253, 231, 37)  # viridis(1)
    assert tuple(c[1]) == (42, 120, 142)  # viridis(0.5), teal
    assert tuple(c[3]) == tuple(c[0]) and tuple(c[4]) == tuple(c[2]) and tuple(c[5]) == tuple(c[0])


# --------------------------------------------------------------------------- replay


def test_replay_reproduces_the_session(session_file):
    rep = replay(session_file)
    assert rep.ok and rep.config_matches
    assert len(rep.steps) == 3
    for s in rep.steps:
        assert s.position_deviation < 1e-6 and s.rotation_deviation < 1e-6
        assert s.start_deviation < 1e-6 and s.success_logged and s.success_replayed
    assert "OK" in rep.format()


def test_tampered_recording_fails_replay(world, executed, tmp_path):
    scene, obj = world
    (a0, o0), (a1, o1), _ = executed
    wrong = ObjectState(
        tuple(np.add(o0.state_after.position, (0.01, 0.0, 0.0))), o0.state_after.quat
    )
    path = tmp_path / "tampered.rrd"
    with SessionRecorder(path, scene=scene, obj=obj, initial_state=START) as r:
        r.log_step(a0, dataclasses.replace(o0, state_after=wrong), source="user")
        r.log_step(a1, o1, source="user")
    rep = replay(path)
    assert not rep.ok
    assert not rep.steps[0].ok and abs(rep.steps[0].position_deviation - 0.01) < 1e-9
    # Step 1 starts from the re-executed (true) state, which is what it logged as its start.
    assert rep.steps[1].ok and rep.steps[1].position_deviation < 1e-6
    assert replay(path, tolerance=0.02).ok

    res = CliRunner().invoke(app, ["replay", str(path)])
    assert res.exit_code == 1, res.output
    assert "DEVIATES" in res.output and "NOT OK" in res.output
    res = CliRunner().invoke(app, ["replay", str(path), "--tolerance", "0.02"])
    assert res.exit_code == 0, res.output


def test_undo_markers(world, executed, tmp_path):
    scene, obj = world
    (a0, o0), (a1, o1), _ = executed
    s1 = o0.state_after
    a2 = Push((s1.position[0] - 0.125, s1.position[1] + 0.03, 0.756), (0.05, 0.02))
    _, o2 = push(scene, obj, s1, a2)
    a3 = Push((-0.125, -0.03, 0.756), (0.06, -0.01))
    _, o3 = push(scene, obj, START, a3)
    path = tmp_path / "undo.rrd"
    with SessionRecorder(path, scene=scene, obj=obj, initial_state=START) as r:
        r.log_step(a0, o0, source="user")
        r.log_step(a1, o1, source="policy")
        r.log_undo(0)
        assert r.current_state == s1
        r.log_step(a2, o2, source="user")
        r.log_undo(1)  # undo twice before the next step: the last one counts
        r.log_undo(-1)
        r.log_step(a3, o3, source="user")
    s = read_session(path)
    assert [st.start_step for st in s.steps] == [-1, 0, 0, -1]
    assert [(u.before_step, u.to_step) for u in s.undos] == [(2, 0), (3, 1), (3, -1)]
    rep = replay(path)
    assert rep.ok, rep.format()
    assert [d.start_step for d in rep.steps] == [-1, 0, 0, -1]
    # Ignoring the undo would start step 2 from step 1's state: a different result.
    assert np.linalg.norm(np.subtract(o1.state_after.position, s1.position)) > 0.1
    rows = summary_table(s)
    assert [r["type"] for r in rows] == ["push", "push", "undo", "push", "undo", "undo", "push"]
    assert rows[2]["outcome"] == "back to the state after step 0"
    assert rows[5]["outcome"] == "back to the initial state"


# --------------------------------------------------------------------------- crashes

WRITER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    import trimesh
    from preafford.geometry import make_scene
    from preafford.geometry.objects import object_from_parts
    from preafford.record import SessionRecorder
    from preafford.sim import ObjectState, Push, push

    obj = object_from_parts([trimesh.creation.box((0.25, 0.17, 0.008))], category="tablet",
                            name="slab", density=1300, hard=True)
    scene = make_scene("edge", 0, yaw=0.0)
    s = ObjectState((0.0, 0.0, 0.754))
    rec = SessionRecorder(Path(sys.argv[1]), scene=scene, obj=obj, initial_state=s)
    for i in range(int(sys.argv[2])):
        a = Push((s.position[0] - 0.125, s.position[1], 0.756), (0.04, 0.0))
        s, out = push(scene, obj, s, a)
        rec.log_step(a, out, source="user", c2_before=0.1 * i)
        print("flushed", i, repr(s.position[0]), flush=True)
    time.sleep(60)
    """
)


def _run_writer(path: Path, steps: int) -> tuple[subprocess.Popen, list[str]]:
    env = {**os.environ, "CI": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path), str(steps)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    lines = []
    deadline = time.monotonic() + 60
    while len(lines) < steps and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line.split())
    if len(lines) < steps:
        proc.kill()
        raise AssertionError(f"writer died: {proc.stderr.read()}")
    return proc, lines


def test_sigkilled_writer_keeps_flushed_steps(tmp_path):
    path = tmp_path / "killed.rrd"
    proc, lines = _run_writer(path, 3)
    proc.kill()  # SIGKILL: no footer
    assert proc.wait(10) == -signal.SIGKILL
    s = read_session(path)
    assert not s.complete
    assert len(s.steps) == 3
    assert [st.c2_before for st in s.steps] == [0.0, 0.1, 0.2]
    assert [repr(st.state_after.position[0]) for st in s.steps] == [ln[2] for ln in lines]
    assert replay(path).ok


def test_sigterm_closes_cleanly(tmp_path):
    path = tmp_path / "terminated.rrd"
    proc, _ = _run_writer(path, 2)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(20) == 128 + signal.SIGTERM  # SystemExit(143) after writing the footer
    s = read_session(path)
    assert s.complete and len(s.steps) == 2


def test_half_written_tail_is_cut(session_file, tmp_path):
    """A writer killed mid-write leaves a partial frame; the complete frames still read."""
    data = session_file.read_bytes()
    full = read_session(session_file)
    cut = tmp_path / "cut.rrd"
    got = set()
    for frac in (0.5, 0.8, 0.95):
        cut.write_bytes(data[: int(len(data) * frac)])
        s = read_session(cut)
        assert not s.complete
        assert s.steps == full.steps[: len(s.steps)]
        got.add(len(s.steps))
    assert len(got) > 1  # different cuts keep different numbers of steps
    cut.write_bytes(data[:40])
    with pytest.raises(RecordingError, match="cut.rrd"):
        read_session(cut)


# --------------------------------------------------------------------------- bad files


@pytest.fixture()
def bad_files(tmp_path):
    files = {}
    files["garbage"] = tmp_path / "garbage.rrd"
    files["garbage"].write_bytes(b"this is not a recording\n" * 40)
    files["empty"] = tmp_path / "empty.rrd"
    files["empty"].write_bytes(b"")
    files["random"] = tmp_path / "random.rrd"
    files["random"].write_bytes(np.random.default_rng(0).bytes(4096))
    files["text"] = tmp_path / "notes.txt"
    files["text"].write_text("# hello\n")
    files["header_only"] = tmp_path / "header.rrd"
    files["header_only"].write_bytes(b"RRF2" + bytes(8) + np.random.default_rng(1).bytes(500))
    foreign = tmp_path / "foreign.rrd"
    rec = rr.RecordingStream("other_app")
    rec.save(foreign)
    rec.log("/points", rr.Points3D(np.zeros((5, 3))))
    rec.log("/session", rr.TextDocument("not json"), static=True)
    rec.disconnect()
    files["foreign"] = foreign
    files["missing"] = tmp_path / "missing.rrd"
    return files


def test_bad_files_raise_recording_error(bad_files):
    for kind, path in bad_files.items():
        with pytest.raises(RecordingError) as info:
            read_session(path)
        msg = str(info.value)
        assert str(path) in msg and "\n" not in msg, (kind, msg)
        assert isinstance(info.value, ValueError)
    with pytest.raises(RecordingError, match="other_app"):
        read_session(bad_files["foreign"])


def test_cli_bad_files_exit_2(bad_files):
    for kind in ("garbage", "empty", "foreign", "missing"):
        path = bad_files[kind]
        for extra in ([], ["--summary"]):
            res = CliRunner().invoke(app, ["replay", str(path), *extra])
            assert res.exit_code == 2, (kind, res.output)
            assert "Traceback" not in res.output
            lines = [ln for ln in res.output.splitlines() if ln.strip()]
            assert len(lines) == 1 and lines[0].startswith("error: ") and str(path) in lines[0]


# --------------------------------------------------------------------------- CLI summary


def test_cli_summary_prints_the_table(session_file):
    res = CliRunner().invoke(app, ["replay", str(session_file), "--summary"])
    assert res.exit_code == 0, res.output
    lines = res.output.splitlines()
    assert "scene edge" in lines[0] and "slab" in lines[0] and "3 steps" in lines[0]
    header = lines[1].split()
    assert header[:5] == ["step", "type", "source", "from", "contact"]
    body = [ln.split() for ln in lines[3:]]
    assert [b[1] for b in body] == ["push", "push", "grasp"]
    assert [b[2] for b in body] == list(SOURCES)
    assert "(-0.125," in lines[3] and "(0.100, 0.000)" in lines[3]
    assert "success" in lines[5] and "0.910" in lines[5]
    # The same rows as the library's table, and the summary does not simulate.
    s = read_session(session_file)
    assert format_summary(s) == res.output.rstrip("\n")
    rows = summary_table(s)
    assert rows[1]["displacement"] == (0.25, 0.0) and rows[2]["euler"] == s.steps[2].action.euler
    assert rows[0]["c2_before"] == 0.05 and rows[2]["c2_after"] is None


def test_cli_replay_ok(session_file):
    res = CliRunner().invoke(app, ["replay", str(session_file)])
    assert res.exit_code == 0, res.output
    rows = res.output.splitlines()[3:6]
    assert all(r.split()[-1] == "ok" and r.split()[4] == "0.00e+00" for r in rows), res.output
    assert res.output.splitlines()[-1].startswith("OK")


def test_session_record_is_plain_json(session_file):
    """The /session record parses as JSON with the documented keys (for other tools)."""
    s = read_session(session_file)
    rec = json.loads(json.dumps(s.record))
    assert rec["format"] == record.SESSION_FORMAT
    assert rec["object"]["hash"] == s.obj.content_hash()
    assert rec["sim_config_hash"] == record.sim_config_hash(s.sim_config)
    assert math.isclose(rec["sim_config"]["grasp"]["theta_v"], 0.10)
