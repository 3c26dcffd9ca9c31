"""The evaluation protocol end to end with a tiny policy: tables produced, consistent."""

import json

import pytest
from conftest import TINY_BACKBONE

from preafford.evaluate import ENDINGS, SETTING_LABELS, STOPS, best_theta, evaluate, wilson
from preafford.geometry.objects import SPLITS
from preafford.learning.networks import Module, ModuleConfig
from preafford.policy import PolicyConfig, PreAffordPolicy

TINY = TINY_BACKBONE
#: Endings where an unsafe push stopped the episode (no grasp step).
PUSH_ENDING_PREFIXES = ("fell_off", "push_")


def test_wilson_interval_contains_the_rate_and_narrows():
    lo, hi = wilson(7, 10)
    assert lo < 0.7 < hi
    lo2, hi2 = wilson(70, 100)
    assert hi2 - lo2 < hi - lo
    assert wilson(0, 0) == [0.0, 1.0]


@pytest.fixture(scope="module")
def tiny_policy(tmp_path_factory):
    root = tmp_path_factory.mktemp("policy")
    PreAffordPolicy(
        Module(ModuleConfig(action="push", backbone=TINY)),
        Module(ModuleConfig(action="grasp", backbone=TINY)),
        PolicyConfig(n_points=512, max_steps=1, theta_g=0.7),
        pivot_module=Module(ModuleConfig(action="pivot", backbone=TINY)),
    ).save(root)
    return root


def test_the_pivot_setting_is_evaluated_only_for_a_model_with_a_pivot_module(tiny_policy, tmp_path):
    import shutil

    from preafford.evaluate import default_settings
    from preafford.policy import PIVOT_SETTING

    assert default_settings(str(tiny_policy)) == list(SETTING_LABELS)
    shutil.copytree(tiny_policy, tmp_path / "push_only")
    shutil.rmtree(tmp_path / "push_only" / "pivot")
    assert PIVOT_SETTING not in default_settings(str(tmp_path / "push_only"))
    policy = PreAffordPolicy.load(tmp_path / "push_only")
    with pytest.raises(ValueError, match="needs a policy with a pivot module"):
        policy.baseline(PIVOT_SETTING)


def test_evaluate_writes_consistent_tables_and_resumes(tiny_policy, tmp_path):
    out = tmp_path / "eval"
    report = evaluate(
        out,
        str(tiny_policy),
        k=1,
        workers=1,
        scenes=["edge"],
        thetas=(0.8,),
        table3_k=1,
        progress=False,
    )
    t2 = json.loads((out / "table2.json").read_text())
    assert set(t2) == set(SETTING_LABELS)
    for splits in t2.values():
        assert set(splits) == {"train", "test"}
        for split, row in splits.items():
            assert set(row) == {"edge", "avg"}
            n = 5 if split == "train" else 4
            assert row["edge"]["trials"] == n == row["avg"]["trials"]
            for cell in row.values():
                assert 0 <= cell["success"] <= cell["trials"]
                assert cell["rate"] == pytest.approx(cell["success"] / cell["trials"])
                lo, hi = cell["ci95"]
                assert lo <= cell["rate"] <= hi
                assert cell["errors"] == 0
                # Every episode ended one way; the successes are the "success" endings.
                ended = cell["ended"]
                assert set(ended) == set(ENDINGS)
                assert sum(ended.values()) == cell["trials"]
                assert ended["success"] == cell["success"]
                assert ended["error"] == 0
                # ... and its loop stopped pushing for one reason.
                assert set(cell["stopped"]) == set(STOPS)
                assert sum(cell["stopped"].values()) == cell["trials"]
    # Per category, the same episodes: every category of its split, summing to the avg.
    tc = json.loads((out / "categories.json").read_text())
    assert tc == report["categories"] and set(tc) == set(t2)
    for setting, splits in tc.items():
        for split, cats in splits.items():
            assert set(cats) == set(SPLITS["hard"][split])
            for key in ("success", "trials"):
                assert sum(c[key] for c in cats.values()) == t2[setting][split]["avg"][key]
    header = report["markdown_categories"].splitlines()[0]
    assert all(f"{sp} {c}" in header for sp in ("train", "test") for c in SPLITS["hard"][sp])
    t3 = json.loads((out / "table3.json").read_text())
    for split in ("train", "test"):
        for g in ("G", "U"):
            cell = t3["0.8"][split][g]
            assert 0 <= cell["pregrasped"] <= cell["trials"] > 0
    lines = [json.loads(x) for x in (out / "trials.jsonl").read_text().splitlines()]
    # Table II runs at the policy's own theta_g (its policy.json), Table III at the sweep's.
    theta = {json.loads(r["key"])["table"]: json.loads(r["key"])["theta_g"] for r in lines}
    assert theta == {"table2": 0.7, "table3": 0.8}
    assert report["theta_g"] == 0.7 and report["best_theta_train"] == 0.8  # the only one
    # The policy that never pre-grasps never pushes.
    assert all(r["pushes"] == 0 for r in lines if '"setting": "no_pregrasp"' in r["key"])
    # An episode is judged on the grasp it ended with, or stopped by an unsafe push.
    for r in lines:
        steps = r["pushes"] + r["pivots"]
        assert len(r["c2"]) == steps + (not r["ended"].startswith(PUSH_ENDING_PREFIXES))
        # Only "Ours + wall pivot" may pivot; the paper's settings push alone.
        assert r["pivots"] == 0 or '"setting": "preafford_pivot"' in r["key"]
        assert all(0.0 <= c <= 1.0 for c in r["c2"])
        assert r["success"] == (r["ended"] == "success")
        if '"setting": "no_pregrasp"' in r["key"]:
            assert r["ended"] == "success" or r["ended"].startswith("grasp_")
            assert r["stop"] in ("graspable", "no_push")
        # An unsafe push is the loop's last step; a graspable stop means c2_hat reached
        # theta_g on the last observation; the step limit (1 here) means one push was made.
        assert (r["stop"] == "unsafe") == r["ended"].startswith(PUSH_ENDING_PREFIXES)
        if r["stop"] == "graspable":
            assert r["c2"][-1] >= json.loads(r["key"])["theta_g"] - 1e-4
        if r["stop"] == "limit":
            assert r["pushes"] + r["pivots"] == 1
    assert "| Ours |" in report["markdown_endings"]
    assert "| Ours |" in report["markdown_stops"]
    assert "| Ours |" in report["markdown2"]
    # Resuming runs nothing new and gives the same tables.
    n = len(lines)
    again = evaluate(
        out,
        str(tiny_policy),
        k=1,
        workers=1,
        scenes=["edge"],
        thetas=(0.8,),
        table3_k=1,
        progress=False,
    )
    assert len((out / "trials.jsonl").read_text().splitlines()) == n
    assert again["table2"] == report["table2"]


def test_evaluate_runs_meshes_from_an_object_dir_and_refuses_broken_ones(tiny_policy, tmp_path):
    """--object-dir: one folder per category; a paper category keeps its split, any other
    is "custom"; a file that cannot be loaded stops the run before any episode, named."""
    import trimesh

    root = tmp_path / "objects"
    (root / "tablet").mkdir(parents=True)
    (root / "crate").mkdir()
    trimesh.creation.box((0.24, 0.17, 0.009)).export(root / "tablet" / "slab.obj")
    trimesh.creation.box((0.10, 0.08, 0.06)).export(root / "crate" / "small.stl")
    (root / "crate" / "notes.txt").write_text("not a mesh: ignored")
    out = tmp_path / "eval"
    kw = dict(k=1, workers=1, scenes=["edge"], settings=["no_pregrasp", "preafford"])
    report = evaluate(out, str(tiny_policy), table3_k=0, object_dir=root, progress=False, **kw)
    lines = [json.loads(x) for x in (out / "trials.jsonl").read_text().splitlines()]
    keys = [json.loads(r["key"]) for r in lines]
    assert len(keys) == 4  # 2 settings x 2 meshes x 1 scene x k
    assert {k["object_file"] for k in keys} == {
        str(root / "tablet" / "slab.obj"),
        str(root / "crate" / "small.stl"),
    }
    assert all(r["ended"] != "error" for r in lines)
    t2 = report["table2"]
    for setting in ("no_pregrasp", "preafford"):
        assert set(t2[setting]) == {"train", "custom"}
        assert t2[setting]["train"]["avg"]["trials"] == 1
        assert t2[setting]["custom"]["avg"]["trials"] == 1
    cats = json.loads((out / "categories.json").read_text())
    assert set(cats["preafford"]["train"]) == {"tablet"}
    assert set(cats["preafford"]["custom"]) == {"crate"}
    assert "custom edge" in report["markdown2"] and "train edge" in report["markdown2"]
    assert "table3.json" not in {p.name for p in out.iterdir()}

    (root / "crate" / "broken.stl").write_bytes(b"\x00\xff" * 100)
    fresh = tmp_path / "eval2"
    with pytest.raises(ValueError, match=r"1 mesh file\(s\) under --object-dir") as err:
        evaluate(fresh, str(tiny_policy), table3_k=0, object_dir=root, progress=False, **kw)
    assert "broken.stl" in str(err.value) and "small.stl" not in str(err.value)
    assert not (fresh / "trials.jsonl").exists()


def test_evaluate_rejects_unknown_scenes_and_settings(tiny_policy, tmp_path):
    with pytest.raises(ValueError, match="unknown scenes"):
        evaluate(tmp_path, str(tiny_policy), k=1, scenes=["moon"], progress=False)
    with pytest.raises(ValueError, match="unknown settings"):
        evaluate(tmp_path, str(tiny_policy), k=1, settings=["magic"], progress=False)


def test_best_theta_counts_train_successes_and_breaks_ties_towards_the_papers():
    def cells(g: int, u: int, test: int = 0) -> dict:
        return {
            "train": {"G": {"success": g}, "U": {"success": u}},
            "test": {"G": {"success": test}, "U": {"success": test}},
        }

    t3 = {"0.5": cells(8, 5), "0.6": cells(8, 5), "0.9": cells(3, 9, test=9)}
    assert best_theta(t3) == 0.6  # 13 successes at 0.5 and 0.6: the nearer to 0.8
    assert best_theta(t3, split="test") == 0.9
    with pytest.raises(ValueError, match="no Table III results"):
        best_theta({})


def test_evaluate_refuses_a_corrupt_policy_file_before_running(tiny_policy, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(tiny_policy, bad)
    (bad / "policy.json").write_text('{"config": {"theta_g": 0.7, "warp": 9}}')
    with pytest.raises(ValueError, match="policy.json does not fit"):
        evaluate(tmp_path / "out", str(bad), k=1, scenes=["edge"], progress=False)
    (bad / "policy.json").write_text("{not json")
    with pytest.raises(ValueError, match="policy.json is corrupt"):
        evaluate(tmp_path / "out", str(bad), k=1, scenes=["edge"], progress=False)
    assert not (tmp_path / "out" / "trials.jsonl").exists()


def test_an_evaluation_episode_re_runs_alike_and_records_a_replayable_session(
    tiny_policy, tmp_path
):
    from types import SimpleNamespace

    from typer.testing import CliRunner

    from preafford.cli import app
    from preafford.evaluate import episode_spec, run_episode, stored_trial
    from preafford.record import read_session, record_run, replay
    from preafford.sim.state import Pivot

    out = tmp_path / "eval"
    evaluate(out, str(tiny_policy), k=1, workers=1, scenes=["edge"],
             settings=["preafford"], table3_k=0, progress=False)  # fmt: skip
    lines = (out / "trials.jsonl").read_text().splitlines()
    pushed = 1 + max(range(len(lines)), key=lambda i: json.loads(lines[i])["pushes"])
    spec, seed, model, stored = stored_trial(out, pushed)
    assert model == str(tiny_policy) and seed == 0
    # The spec a user names by its fields is the stored one (Table II, the model's theta_g).
    assert episode_spec(spec.setting, spec.category, spec.scene, spec.k, model=model) == spec
    result, path = run_episode(spec, seed, model, tmp_path / "episode.rrd")
    assert result == stored  # the same episode, step for step
    session = read_session(path)
    assert len(session.steps) == result["pushes"] + (result["stop"] != "unsafe")
    assert [s.type for s in session.steps][: result["pushes"]] == ["push"] * result["pushes"]
    c2 = [s.c2_before for s in session.steps]
    assert c2 == pytest.approx(result["c2"], abs=1e-4)
    assert session.meta["episode"]["ended"] == result["ended"]
    assert replay(session).ok
    # From the command line: the stored episode again, and clear errors.
    runner = CliRunner()
    res = runner.invoke(app, ["episode", "--from-eval", str(out), "--line", str(pushed),
                              "--record", str(tmp_path / "cli.rrd")])  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "(the same episode)" in res.output and f"ended {result['ended']}" in res.output
    res = runner.invoke(app, ["episode", "--from-eval", str(out)])  # no --line: the list
    assert res.exit_code == 0, res.output
    listed = res.output.splitlines()
    assert listed[0].split()[:2] == ["line", "setting"] and len(listed) == 2 + len(lines)
    assert listed[1 + pushed].split()[:2] == [str(pushed), "preafford"]
    assert listed[1 + pushed].split()[-2:] == [stored["ended"], stored["stop"]]
    res = runner.invoke(app, ["episode", "--object", "teapot", "--model", str(tiny_policy)])
    assert res.exit_code == 2 and "unknown category 'teapot'" in res.output
    res = runner.invoke(app, ["episode", "--from-eval", str(out), "--line", str(len(lines) + 1)])
    assert res.exit_code == 2 and f"choose a line in 1..{len(lines)}" in res.output
    # A run that pivoted cannot be a session: refused before any file is written.
    pivoted = SimpleNamespace(steps=[SimpleNamespace(action=Pivot((0.0, 0.0, 0.0), (1.0, 0.0)))])
    with pytest.raises(ValueError, match="made Pivot steps"):
        record_run(tmp_path / "pivot.rrd", scene=session.scene, obj=session.obj,
                   initial_state=session.initial_state, run=pivoted)  # fmt: skip
    assert not (tmp_path / "pivot.rrd").exists()
