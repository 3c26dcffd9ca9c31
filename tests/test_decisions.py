"""Grasp decisions at stored states: each policy's stop decision and executed grasp."""

import json
import shutil

import pytest
from typer.testing import CliRunner

from preafford.cli import app
from preafford.evaluate import THETA_SWEEP
from preafford.learning.collect import CollectConfig, cached_object, cached_scene, collect
from preafford.learning.dataset import DatasetError, TrialStore
from preafford.learning.decisions import OBSERVATION_SEED, grasp_decisions, replay_state
from preafford.policy import DEFAULT_MODEL, PreAffordPolicy
from preafford.sim import ObjectState, grasp, observe

DATA = dict(n_points=256, shard_size=8, shapes_per_category=5, scene_variants=3)


@pytest.fixture(scope="module")
def grasp_data(tmp_path_factory):
    root = tmp_path_factory.mktemp("decisions")
    cfg = CollectConfig(kind="grasp", categories=("tablet", "bottle", "mug"), **DATA)
    collect(cfg, root / "grasp", 6, workers=1, progress=False)
    strict = root / "strict"  # the shipped policy with a stricter theta_g
    shutil.copytree(DEFAULT_MODEL, strict)
    record = json.loads((strict / "policy.json").read_text())
    record["config"]["theta_g"] = 0.95
    (strict / "policy.json").write_text(json.dumps(record))
    return root


def test_decisions_replay_each_policys_stop_and_grasp_at_the_stored_states(grasp_data):
    data, strict = grasp_data / "grasp", str(grasp_data / "strict")
    report = grasp_decisions(data, ["", strict], held_out_only=False, workers=1, progress=False)
    shipped, other = report["models"]["default"], report["models"][strict]
    assert other["theta_g"] == 0.95 and shipped["theta_g"] == PreAffordPolicy.load().config.theta_g
    store = TrialStore(data)
    hard = sum(cached_object(m["category"], m["shape"]).hard for m in store.meta)
    for group, n in (("hard", hard), ("easy", len(store) - hard)):
        a, b = shipped[group], other[group]
        assert a["states"] == b["states"] == n
        # Same weights, same observation: the same c2_hat and grasp; only the stops move.
        assert a["lifts"] == b["lifts"] and a["mean_c2"] == b["mean_c2"]
        assert a["sweep"] == b["sweep"] and set(a["sweep"]) == {str(t) for t in THETA_SWEEP}
        assert a["stops"] >= b["stops"] and b["stops"] == a["sweep"]["0.95"]["stops"]
        stops = [a["sweep"][str(t)]["stops"] for t in THETA_SWEEP]
        assert stops == sorted(stops, reverse=True) and stops[0] <= n
        for s in a["sweep"].values():
            assert 0 <= s["stop_lifts"] <= min(s["stops"], a["lifts"])
        if a["stops"]:
            assert a["precision"] == pytest.approx(a["stop_lifts"] / a["stops"])
    # One state by hand: the policy's c2_hat and chosen grasp on the replayed observation.
    m = store.meta[0]
    row = replay_state((str(data), m["index"], [""]))
    policy = PreAffordPolicy.load()
    a = store.arrays(0, ["state"])["state"]
    state = ObjectState(tuple(a[:3]), tuple(a[3:]))
    scene, obj = cached_scene(m["scene"], m["scene_seed"]), cached_object(m["category"], m["shape"])
    obs = observe(scene, obj, state, seed=OBSERVATION_SEED + m["index"], config=policy.camera())
    props = policy.grasp_proposals(obs)
    assert row["models"][0]["c2"] == pytest.approx(sum(g.score for g in props) / len(props))
    chosen = policy.choose_grasp(obs, props)
    assert row["models"][0]["lifted"] == grasp(scene, obj, state, chosen.action).success


def test_decisions_refuse_other_datasets_and_report_errors_on_the_command_line(
    grasp_data, tmp_path
):
    collect(CollectConfig(kind="pregrasp", **DATA), tmp_path / "pre", 1, workers=1, progress=False)
    with pytest.raises(DatasetError, match="need grasp trials"):
        grasp_decisions(tmp_path / "pre", [""], progress=False)
    with pytest.raises(ValueError, match="at least one policy"):
        grasp_decisions(grasp_data / "grasp", [], progress=False)
    runner = CliRunner()
    res = runner.invoke(app, ["data", "decisions", str(tmp_path / "missing")])
    assert res.exit_code == 2 and "error:" in res.output
    res = runner.invoke(
        app, ["data", "decisions", str(grasp_data / "grasp"), "--model", str(tmp_path / "none")]
    )
    assert res.exit_code == 2 and "error:" in res.output
    res = runner.invoke(
        app, ["data", "decisions", str(grasp_data / "grasp"), "--all-shapes", "--limit", "2"]
    )
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout[res.stdout.index("{") :])
    got = out["models"]["default"]
    assert got["hard"]["states"] + got["easy"]["states"] == 2


def test_grasp_validation_puts_modules_from_policies_and_runs_on_one_set_of_states(grasp_data):
    from preafford.learning.decisions import grasp_validation
    from preafford.learning.train import is_validation

    # The shipped backbone samples 512 points first: the fixture's 256-point clouds are
    # refused with a clear error, so these states are stored at 1,024.
    with pytest.raises(ValueError, match="use more points"):
        grasp_validation([grasp_data / "grasp"], [""], held_out_only=False, progress=False)
    data, strict = grasp_data / "grasp1024", str(grasp_data / "strict")
    cfg = CollectConfig(kind="grasp", categories=("tablet", "mug"), **{**DATA, "n_points": 1024})
    collect(cfg, data, 4, workers=1, progress=False)
    module_dir = str(DEFAULT_MODEL / "grasp")
    report = grasp_validation([data], ["", strict, module_dir], held_out_only=False, progress=False)
    store = TrialStore(data)
    assert report["states"] == len(store)
    assert report["hard_states"] == sum(
        cached_object(m["category"], m["shape"]).hard for m in store.meta
    )
    # The same weights reached as a policy, another policy directory and a module directory.
    a, b, c = (report["models"][k] for k in ("default", strict, module_dir))
    assert a == b == c
    assert 0.0 <= a["critic_accuracy"] <= 1.0
    # Coverage needs a grasp that lifted, the AUCs both outcomes: absent or a rate.
    for key in ("proposal_coverage", "critic_auc", "graspability_auc_hard"):
        assert a.get(key) is None or 0.0 <= a[key] <= 1.0, key
    # Held out: only the validation shapes' states, or a clear error when there are none.
    held = sum(is_validation(int(m["shape"])) for m in store.meta)
    if held:
        assert grasp_validation([data], [""], progress=False)["states"] == held
    else:
        with pytest.raises(DatasetError, match="no held-out states"):
            grasp_validation([data], [""], progress=False)
    res = CliRunner().invoke(app, ["data", "validate", str(data), "--all-shapes"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout[res.stdout.index("{") :])["models"]["default"] == a


def test_grasp_validation_refuses_push_data_and_missing_models(grasp_data, tmp_path):
    from preafford.learning.decisions import grasp_validation

    collect(CollectConfig(kind="pregrasp", **DATA), tmp_path / "pre", 1, workers=1, progress=False)
    with pytest.raises(DatasetError, match="expected grasp trials"):
        grasp_validation([tmp_path / "pre"], [""], held_out_only=False, progress=False)
    with pytest.raises(ValueError, match="at least one policy or module"):
        grasp_validation([grasp_data / "grasp"], [], progress=False)
    res = CliRunner().invoke(
        app, ["data", "validate", str(grasp_data / "grasp"), "--model", str(tmp_path / "none")]
    )
    assert res.exit_code == 2 and "error:" in res.output
