"""Data collection: determinism, resumability, crash handling, storage, Ray parity."""

import json
import os
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from preafford.cli import app
from preafford.learning import collect as collect_mod
from preafford.learning.collect import CollectConfig, collect, run_trial
from preafford.learning.dataset import (
    SHARDS,
    DatasetError,
    TrialStore,
    list_shards,
    merge,
    stats,
)

SMALL = dict(shard_size=4, n_points=256, scene_variants=3, shapes_per_category=2)


def crash_on_three(cfg, index):
    """A trial function whose worker process dies on trial 3 (module level: picklable)."""
    if index == 3:
        os._exit(1)
    return run_trial(cfg, index)


def _records(root: Path) -> dict[int, dict]:
    store = TrialStore(root)
    out = {}
    for i, m in enumerate(store.meta):
        arrays = store.arrays(
            i,
            ["points", "is_object"] if store.kind == "grasp" else ["before_points", "after_points"],
        )
        meta = {k: v for k, v in m.items() if k != "row"}  # row depends on shard layout
        out[m["index"]] = {"meta": meta, **{k: np.asarray(v) for k, v in arrays.items()}}
    return out


def test_config_rejects_multi_and_test_categories():
    with pytest.raises(ValueError, match="multi is only for evaluation"):
        CollectConfig(scenes=("edge", "multi"))
    with pytest.raises(ValueError, match="unseen test categories are never collected"):
        CollectConfig(categories=("phone",))
    assert "mug" not in CollectConfig(kind="pregrasp").categories
    assert "mug" in CollectConfig(kind="grasp").categories


def test_trials_are_deterministic_and_store_what_training_needs(tmp_path):
    cfg = CollectConfig(kind="pregrasp", **SMALL)
    a, b = run_trial(cfg, 5), run_trial(cfg, 5)
    assert a.meta == b.meta
    for k in a.arrays:
        assert np.array_equal(a.arrays[k], b.arrays[k])
    assert a.arrays["before_points"].shape == (256, 3)
    for key in (
        "displacement",
        "gripper_object_displacement",
        "rotation",
        "fell_off",
        "gripper_collision",
        "contact_index",
    ):
        assert key in a.meta
    assert run_trial(cfg, 6).meta["contact"] != a.meta["contact"]


def test_resume_never_duplicates_and_pool_equals_sequential(tmp_path):
    cfg = CollectConfig(kind="grasp", **SMALL)
    seq, par = tmp_path / "seq", tmp_path / "par"
    collect(cfg, seq, 10, workers=1, progress=False)
    report = collect(cfg, seq, 14, workers=1, progress=False)  # resume: 4 more
    assert report.already_done == 10 and report.collected == 4
    collect(cfg, par, 14, workers=2, progress=False)
    r_seq, r_par = _records(seq), _records(par)
    assert sorted(r_seq) == list(range(14)) == sorted(r_par)
    for i in r_seq:
        assert r_seq[i]["meta"] == r_par[i]["meta"]
        assert np.array_equal(r_seq[i]["points"], r_par[i]["points"])
    # Shards never overlap and cover each index once.
    covered = [i for s in list_shards(seq) for i in s.indices]
    assert sorted(covered) == list(range(14))


def test_a_trial_that_raises_is_recorded_invalid_not_dropped(tmp_path, monkeypatch):
    real = collect_mod.grasp_trial

    def flaky(cfg, index):
        if index == 2:
            raise RuntimeError("simulated failure in trial 2")
        return real(cfg, index)

    monkeypatch.setattr(collect_mod, "grasp_trial", flaky)
    report = collect(
        CollectConfig(kind="grasp", **SMALL), tmp_path / "d", 4, workers=1, progress=False
    )
    assert report.invalid == 1
    s = stats([tmp_path / "d"])
    assert s["trials"] == 4 and s["invalid"] == 1
    assert any("simulated failure in trial 2" in e for e in s["errors"])


def test_a_crashed_worker_is_recorded_and_the_run_goes_on(tmp_path):
    report = collect(
        CollectConfig(kind="grasp", **SMALL),
        tmp_path / "d",
        6,
        workers=2,
        progress=False,
        trial_fn=crash_on_three,
    )
    assert report.collected == 6 and report.invalid == 1
    metas = {m["index"]: m for m in TrialStore(tmp_path / "d").all_meta()}
    assert sorted(metas) == list(range(6))
    assert not metas[3]["valid"] and "crashed" in metas[3]["error"]
    assert all(metas[i]["valid"] for i in (0, 1, 2, 4, 5))


def test_interrupt_keeps_whole_shards_and_a_rerun_completes(tmp_path, monkeypatch):
    real = collect_mod.run_trial
    calls = {"n": 0}

    def interrupting(cfg, index):
        calls["n"] += 1
        if calls["n"] == 7:
            raise KeyboardInterrupt
        return real(cfg, index)

    cfg = CollectConfig(kind="grasp", **SMALL)
    report = collect(cfg, tmp_path / "d", 10, workers=1, progress=False, trial_fn=interrupting)
    assert report.interrupted
    assert [s.indices for s in list_shards(tmp_path / "d")] == [range(0, 4)]
    # A half-written shard directory left by a crash is ignored by readers.
    (tmp_path / "d" / SHARDS / ".tmp-grasp-000000004-000000007-999").mkdir()
    report = collect(cfg, tmp_path / "d", 10, workers=1, progress=False)
    assert report.already_done == 4 and report.collected == 6
    assert sorted(_records(tmp_path / "d")) == list(range(10))


def test_a_changed_config_refuses_to_mix(tmp_path):
    collect(CollectConfig(kind="grasp", **SMALL), tmp_path / "d", 1, workers=1, progress=False)
    with pytest.raises(DatasetError, match="different configuration"):
        collect(
            CollectConfig(kind="grasp", seed=9, **SMALL),
            tmp_path / "d",
            1,
            workers=1,
            progress=False,
        )


def test_a_dataset_from_before_a_new_field_resumes_at_its_default(tmp_path):
    """A stored config without a field added later (here the on-policy model) counts as
    having the default; any other value of it still refuses to mix."""
    cfg = CollectConfig(kind="grasp", **SMALL)
    collect(cfg, tmp_path / "d", 1, workers=1, progress=False)
    manifest = tmp_path / "d" / "dataset.json"
    record = json.loads(manifest.read_text())
    for key in collect_mod.ADDED_DEFAULTS:
        del record["config"][key]
    manifest.write_text(json.dumps(record))
    report = collect(cfg, tmp_path / "d", 2, workers=1, progress=False)
    assert (report.already_done, report.collected) == (1, 1)
    with pytest.raises(DatasetError, match="different configuration"):
        collect(
            CollectConfig(kind="grasp", proposal_grasps=2, **SMALL),
            tmp_path / "d",
            2,
            workers=1,
            progress=False,
        )


def test_merge_across_machines_and_stats_cli(tmp_path):
    cfg = CollectConfig(kind="pregrasp", **SMALL)
    collect(cfg, tmp_path / "a", 4, start=0, workers=1, progress=False)
    collect(cfg, tmp_path / "b", 4, start=4, workers=1, progress=False)
    assert merge([tmp_path / "a", tmp_path / "b"], tmp_path / "m") == 2
    assert sorted(_records(tmp_path / "m")) == list(range(8))
    with pytest.raises(DatasetError, match="overlaps"):
        collect(cfg, tmp_path / "c", 2, start=3, workers=1, progress=False)
        merge([tmp_path / "c"], tmp_path / "m")
    result = CliRunner().invoke(app, ["data", "stats", str(tmp_path / "m")])
    assert result.exit_code == 0, result.output
    s = json.loads(result.output)
    assert s["kind"] == "pregrasp" and s["valid"] == 8
    assert sum(r["trials"] for r in s["by_scene"].values()) == 8
    bad = CliRunner().invoke(app, ["data", "stats", str(tmp_path)])
    assert bad.exit_code == 2 and "not a preafford dataset" in bad.output


@pytest.mark.slow
def test_ray_backend_matches_the_process_pool(tmp_path):
    ray = pytest.importorskip("ray")
    cfg = CollectConfig(kind="grasp", **SMALL)
    collect(cfg, tmp_path / "pool", 6, workers=2, progress=False)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        collect(cfg, tmp_path / "ray", 6, workers=2, backend="ray", progress=False)
    finally:
        ray.shutdown()
    a, b = _records(tmp_path / "pool"), _records(tmp_path / "ray")
    assert sorted(a) == sorted(b) == list(range(6))
    for i in a:
        assert a[i]["meta"] == b[i]["meta"]
        assert np.array_equal(a[i]["points"], b[i]["points"])


def test_a_grasp_trial_labels_several_grasps_of_one_state(tmp_path):
    from preafford.learning.collect import cached_object, cached_scene
    from preafford.learning.train import load_grasp_examples
    from preafford.sim import grasp
    from preafford.sim.state import Grasp, ObjectState

    cfg = CollectConfig(kind="grasp", grasps_per_state=3, **SMALL)
    collect(cfg, tmp_path / "d", 4, workers=1, progress=False)
    store = TrialStore(tmp_path / "d")
    m = store.meta[0]
    assert len(m["grasps"]) == 3 and m["successes"] == sum(g["success"] for g in m["grasps"])
    assert m["success"] == (m["successes"] > 0)
    # Every grasp ran from the stored state: replaying it gives the recorded outcome.
    s = store.arrays(0, ["state"])["state"]
    state = ObjectState(tuple(s[:3]), tuple(s[3:]))
    scene = cached_scene(m["scene"], m["scene_seed"])
    obj = cached_object(m["category"], m["shape"])
    for g in m["grasps"]:  # by the labels' success rule (CollectConfig.grasp_max_slip)
        action = Grasp(tuple(g["contact"]), tuple(g["euler"]))
        assert grasp(scene, obj, state, action, collect_mod.labelling(cfg)).success == g["success"]
    # Stats count actions, training sees every grasp of every state.
    st = stats([tmp_path / "d"])
    assert st["actions"] == 3 * st["valid"]
    examples = load_grasp_examples([tmp_path / "d"])
    assert [len(e.contacts) for e in examples] == [3] * len(store)
    assert examples[0].actions.shape == (3, 3)
    with pytest.raises(ValueError, match="grasps_per_state must be >= 1"):
        CollectConfig(kind="grasp", grasps_per_state=0)


def test_further_grasp_views_carry_each_grasp_to_the_same_surface(tmp_path):
    from dataclasses import replace

    from preafford.learning.train import load_grasp_examples
    from preafford.sim.camera import VIEW_CONTACT_RADIUS, VIEW_NORMAL_COS

    one = CollectConfig(kind="grasp", grasps_per_state=3, **SMALL)
    collect(one, tmp_path / "one", 3, workers=1, progress=False)
    collect(replace(one, grasp_views=2), tmp_path / "two", 3, workers=1, progress=False)
    a, b = TrialStore(tmp_path / "one"), TrialStore(tmp_path / "two")
    keys = ["points", "normals", "origin", "view1_points", "view1_normals", "view1_origin"]
    seen = 0
    for i, (ma, mb) in enumerate(zip(a.meta, b.meta, strict=True)):
        # The extra view is drawn after the grasps: the grasps and first view are unchanged.
        picks = [g.pop("view_contacts") for g in mb["grasps"]]
        assert ma["grasps"] == mb["grasps"] and all(len(p) == 1 for p in picks)
        arr = b.arrays(i, keys)
        assert np.array_equal(a.arrays(i, ["points"])["points"], arr["points"])
        assert not np.array_equal(arr["points"], arr["view1_points"])  # a fresh view
        first = arr["points"].astype(np.float64) + arr["origin"]
        other = arr["view1_points"].astype(np.float64) + arr["view1_origin"]
        for g, (pick,) in zip(mb["grasps"], picks, strict=True):
            if pick < 0:
                continue
            seen += 1
            c = g["contact_index"]
            # float16 storage rounds each coordinate by < 0.25 mm
            assert np.linalg.norm(other[pick] - first[c]) <= VIEW_CONTACT_RADIUS + 1e-3
            n0 = arr["normals"][c].astype(np.float64)
            assert n0 @ arr["view1_normals"][pick] >= VIEW_NORMAL_COS - 1e-2
    assert seen > 0
    # Training sees each view with the grasps seen in it.
    ex_a, ex_b = load_grasp_examples([tmp_path / "one"]), load_grasp_examples([tmp_path / "two"])
    assert len(ex_a) == 3 and 3 < len(ex_b) <= 6
    assert sum(len(e.contacts) for e in ex_b) == 9 + seen
    with pytest.raises(ValueError, match="grasp_views is for grasp trials"):
        CollectConfig(kind="pregrasp", grasp_views=2)
    with pytest.raises(ValueError, match="grasp_views must be >= 1"):
        CollectConfig(kind="grasp", grasp_views=0)


def test_view_contacts_match_only_near_points_facing_the_same_way():
    from dataclasses import replace

    from preafford.geometry import make_object, make_scene
    from preafford.sim import observe, place
    from preafford.sim.camera import view_contacts

    scene, obj = make_scene("edge", 0), make_object("tablet", 0)
    obs = observe(scene, obj, place(scene, obj, seed=0), seed=0)
    idx = [int(i) for i in np.flatnonzero(obs.is_object)[:20]]
    assert view_contacts(obs, obs, idx) == idx
    far = replace(obs, points=obs.points + np.array([0.0, 0.0, 0.05], np.float32))  # above it
    assert view_contacts(obs, far, idx) == [-1] * len(idx)
    flipped = replace(obs, normals=-obs.normals)
    assert view_contacts(obs, flipped, idx) == [-1] * len(idx)
    no_object = replace(obs, is_object=np.zeros_like(obs.is_object))
    assert view_contacts(obs, no_object, idx) == [-1] * len(idx)


def test_wall_grasp_states_stood_up_by_the_pivot():
    """pivot_share 1: every hard object pushed against a wall is then pivoted; slabs stand
    (tilted > 80 degrees) in the stored state. The default, 0, never pivots."""
    from scipy.spatial.transform import Rotation

    base = dict(SMALL, scenes=("wall",), categories=("tablet", "keyboard"))
    pivoted = CollectConfig(kind="grasp", pivot_share=1.0, grasps_per_state=1, **base)
    tilts = []
    for i in range(6):
        t = run_trial(pivoted, i)
        assert t.meta["pivoted"] <= t.meta["pushed"]
        if t.meta["pivoted"]:
            up = Rotation.from_quat(np.roll(t.arrays["state"][3:], -1)).apply([0, 0, 1])
            tilts.append(np.degrees(np.arccos(abs(up[2]))))
    assert len(tilts) >= 3 and sum(t > 80.0 for t in tilts) >= len(tilts) // 2
    plain = CollectConfig(kind="grasp", grasps_per_state=1, **base)
    assert plain.pivot_share == 0.0
    assert not any(run_trial(plain, i).meta["pivoted"] for i in range(3))
    with pytest.raises(ValueError, match="pivot_share must be in"):
        CollectConfig(kind="grasp", pivot_share=1.5)


def test_a_dataset_refuses_to_resume_under_other_physics(tmp_path, monkeypatch):
    """The manifest records the SimConfig: resuming with another (here a stronger squeeze)
    names the field and refuses; a manifest from before the record resumes."""
    from dataclasses import replace

    cfg = CollectConfig(kind="grasp", grasps_per_state=1, **SMALL)
    collect(cfg, tmp_path / "d", 1, workers=1, progress=False)
    manifest = tmp_path / "d" / "dataset.json"
    sim = collect_mod.DEFAULT_SIM
    force = sim.gripper.finger_force_limit
    assert json.loads(manifest.read_text())["sim"]["gripper"]["finger_force_limit"] == force
    stronger = replace(sim, gripper=replace(sim.gripper, finger_force_limit=force + 30.0))
    monkeypatch.setattr(collect_mod, "DEFAULT_SIM", stronger)
    with pytest.raises(DatasetError, match=rf"other physics \(gripper.finger_force_limit {force}"):
        collect(cfg, tmp_path / "d", 2, workers=1, progress=False)
    assert len(TrialStore(tmp_path / "d")) == 1  # nothing was added
    record = json.loads(manifest.read_text())
    del record["sim"]
    manifest.write_text(json.dumps(record))
    monkeypatch.setattr(collect_mod, "DEFAULT_SIM", sim)
    report = collect(cfg, tmp_path / "d", 2, workers=1, progress=False)
    assert (report.already_done, report.collected) == (1, 1)


def test_the_labels_grasp_success_rule_is_recorded_and_never_mixed(tmp_path):
    """Grasp labels follow CollectConfig.grasp_max_slip (the shipped model's rule by
    default, None for the paper's lift and turn); the manifest's physics record it, and
    a dataset labelled by one rule refuses trials labelled by the other."""
    from dataclasses import replace

    from preafford.config import LABEL_MAX_SLIP

    cfg = CollectConfig(kind="grasp", grasps_per_state=1, **SMALL)
    collect(cfg, tmp_path / "d", 1, workers=1, progress=False)
    recorded = json.loads((tmp_path / "d" / "dataset.json").read_text())["sim"]["grasp"]
    assert recorded["max_slip"] == LABEL_MAX_SLIP
    with pytest.raises(DatasetError, match="different configuration"):
        collect(replace(cfg, grasp_max_slip=None), tmp_path / "d", 2, workers=1, progress=False)
    assert len(TrialStore(tmp_path / "d")) == 1
    args = ["collect", "grasp", "--out", str(tmp_path / "p"), "--trials", "1", "--points", "256"]
    done = CliRunner().invoke(app, [*args, "--workers", "1", "--paper-success"])
    assert done.exit_code == 0, done.output
    paper = json.loads((tmp_path / "p" / "dataset.json").read_text())["sim"]["grasp"]
    assert paper["max_slip"] is None
    with pytest.raises(ValueError, match="grasp_max_slip must be a distance"):
        CollectConfig(kind="grasp", grasp_max_slip=0.0)


def test_fitted_pushes_carry_the_object_onto_the_edge():
    """fitted_share 1 with every push preset: the push length carries the object past the
    edge's entry line (an overhang) unless the push turned it; the default never fits."""
    from scipy.spatial.transform import Rotation

    from preafford.learning.collect import cached_object, cached_scene

    base = dict(SMALL, scenes=("edge",), categories=("tablet", "keyboard"))
    fitted = CollectConfig(kind="pregrasp", feature_share=1.0, fitted_share=1.0, **base)
    overhangs = []
    for i in range(12):
        trial = run_trial(fitted, i)
        m = trial.meta
        assert m["fitted_length"] and m["preset_direction"]
        if not m["safe"]:
            continue
        scene, obj = cached_scene("edge", m["scene_seed"]), cached_object(m["category"], m["shape"])
        state = trial.arrays["state_after"]
        verts = Rotation.from_quat(np.roll(state[3:], -1)).apply(obj.vertices) + state[:3]
        feature = scene.features[0]
        u = np.asarray(m["displacement"]) / np.linalg.norm(m["displacement"])
        overhangs.append(float(((verts[:, :2] - np.asarray(feature.entry[:2])) @ u).max()))
    # Drawn lengths (fitted_share 0) on the same trials: 5 of 10 safe pushes overhang.
    assert len(overhangs) >= 8 and sum(o > 0.0 for o in overhangs) >= 0.7 * len(overhangs)
    plain = CollectConfig(kind="pregrasp", feature_share=1.0, **base)
    assert not any(run_trial(plain, i).meta["fitted_length"] for i in range(2))
    with pytest.raises(ValueError, match="fitted_share must be in"):
        CollectConfig(kind="pregrasp", fitted_share=-0.1)


def test_collections_draw_their_shapes_below_the_evaluated_ones(tmp_path):
    from preafford.geometry import EVAL_SHAPE_OFFSET

    # Every shape seed 0..N-1 is drawn, none at or above N.
    rng = np.random.default_rng(0)
    cfg = CollectConfig(kind="grasp", shapes_per_category=40)
    shapes = {collect_mod._draw_setup(cfg, rng)[2]["shape"] for _ in range(600)}
    assert shapes == set(range(40))
    # A count that reaches the evaluation's shape seeds is refused, by the CLI too, and
    # nothing is collected.
    with pytest.raises(ValueError, match=f"shapes_per_category must be <= {EVAL_SHAPE_OFFSET}"):
        CollectConfig(shapes_per_category=EVAL_SHAPE_OFFSET + 1)
    out = tmp_path / "d"
    result = CliRunner().invoke(
        app,
        ["collect", "grasp", "--out", str(out), "--trials", "2", "--shapes-per-category", "101"],
    )
    assert result.exit_code == 2 and "must be <= 100" in result.output
    assert not out.exists()
