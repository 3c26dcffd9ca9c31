"""The one-command pipeline at a tiny size: every stage, the on-policy fine-tune, resume."""

import json
from dataclasses import asdict, replace

import pytest
from conftest import TINY_BACKBONE

from preafford.learning.dataset import TrialStore
from preafford.learning.networks import ModuleConfig
from preafford.learning.pipeline import PRESETS, PipelineConfig
from preafford.learning.train import TrainConfig
from preafford.policy import PolicyConfig, PreAffordPolicy


def _tiny(action: str) -> TrainConfig:
    return TrainConfig(
        module=ModuleConfig(action=action, backbone=TINY_BACKBONE),
        critic_steps=3,
        proposal_steps=2,
        affordance_steps=2,
        batch_size=2,
        validate_every=3,
    )


def _tiny_pipeline(**changes) -> PipelineConfig:
    """Every stage at a few trials and steps: 6 grasp states, 3 on-policy ones, 3 pushes."""
    base = dict(
        name="tiny",
        grasp_trials=6,
        pregrasp_trials=3,
        grasp_train=_tiny("grasp"),
        pregrasp_train=_tiny("push"),
        onpolicy_trials=3,
        onpolicy_steps=(2, 1, 1),
        n_points=256,
    )
    return PipelineConfig(**{**base, **changes})


def _fake_validation(scores, calls: list | None = None):
    """A stand-in for decisions.grasp_validation giving the models ``scores`` in order."""

    def validate(data, models, progress=True):
        if calls is not None:
            calls.append(([str(d) for d in data], list(models)))
        pairs = zip(models, scores, strict=True)
        return {
            "states": 7,
            "hard_states": 3,
            "models": {m: {"graspability_auc_hard": v} for m, v in pairs},
        }

    return validate


def test_pipeline_runs_every_stage_fine_tunes_on_policy_and_resumes(tmp_path):
    cfg = _tiny_pipeline(
        pregrasp_trials=4,
        onpolicy_rounds=2,
        fitted_trials=2,
        onpolicy_pushes=3,
        onpolicy_push_steps=(2, 1, 1),
        pivot_trials=3,
        pivot_steps=(2, 1, 1),
        loop_grasp_trials=2,
        loop_pushes=1,
        loop_grasp_steps=(2, 1, 1),
        policy=PolicyConfig(theta_g=0.6, views=2, max_steps=3),
    )
    summary = _run(cfg, tmp_path)
    out = tmp_path / "run"
    # The policy plans with the config's inference settings and names the relay's.
    assert PreAffordPolicy.load(out / "policy").config == cfg.policy
    assert PreAffordPolicy.load(out / "policy").meta["relay"] == asdict(cfg.relay)
    on = TrialStore(out / "data" / "grasp_onpolicy")
    # New states (indices after the first dataset's), each with the module's proposals.
    assert sorted(m["index"] for m in on.meta) == [6, 7, 8]
    assert all(m["grasps"][0]["sampler"] == "proposal" for m in on.meta if m["valid"])
    ft = json.loads((out / "grasp_onpolicy" / "metrics.json").read_text())
    assert ft["config"]["init"] == str(out / "grasp" / "module")
    assert ft["trials"] == 9 and ft["config"]["critic_steps"] == 2
    # Round 2 collects with round 1's module and fine-tunes it on all three datasets.
    on2 = TrialStore(out / "data" / "grasp_onpolicy2")
    assert sorted(m["index"] for m in on2.meta) == [9, 10, 11]
    assert on2.config["proposal_model"] == str(out / "grasp_onpolicy" / "module")
    ft2 = json.loads((out / "grasp_onpolicy2" / "metrics.json").read_text())
    assert ft2["config"]["init"] == str(out / "grasp_onpolicy" / "module")
    assert ft2["trials"] == 12
    # Every collection labels its grasps by the pipeline's rule (recorded with its physics).
    for data in (out / "data").iterdir():
        sim = json.loads((data / "dataset.json").read_text())["sim"]
        assert sim["grasp"]["max_slip"] == cfg.label_max_slip, data.name
    # The relay and the policy use the last fine-tuned grasp module.
    pre = json.loads((out / "pregrasp" / "metrics.json").read_text())
    assert pre["grasp_model"] == str(out / "grasp_onpolicy2" / "module")
    # The fitted pushes: new placements after the paper's mixture, trained on with it.
    fitted = TrialStore(out / "data" / "pregrasp_fitted")
    assert sorted(m["index"] for m in fitted.meta) == [4, 5]
    assert fitted.config["fitted_share"] == cfg.fitted_share > 0.0
    assert TrialStore(out / "data" / "pregrasp").config["fitted_share"] == 0.0
    assert pre["data"] == [str(out / "data" / "pregrasp"), str(out / "data" / "pregrasp_fitted")]
    # On-policy pushes: new placements, pushed by the first policy, then a fine-tune of
    # its pre-grasp module on all pushes, labelled once (the first run's labels carried).
    onp = TrialStore(out / "data" / "pregrasp_onpolicy")
    assert sorted(m["index"] for m in onp.meta) == [6, 7, 8]
    assert onp.config["proposal_model"] == str(out / "policy_first")
    assert {m["sampler"] for m in onp.meta if m["valid"]} <= {"policy", "explore", "mixture"}
    ft_pre = json.loads((out / "pregrasp_onpolicy" / "metrics.json").read_text())
    assert ft_pre["config"]["init"] == str(out / "pregrasp" / "module")
    assert ft_pre["trials"] == 9 and ft_pre["config"]["critic_steps"] == 2
    first = json.loads((out / "pregrasp" / "relay_labels.json").read_text())["labels"]
    both = json.loads((out / "pregrasp_onpolicy" / "relay_labels.json").read_text())["labels"]
    assert both[: len(first)] == first and len(both) == 9
    policy = PreAffordPolicy.load(out / "policy")
    assert policy.meta["data"]["onpolicy_pregrasp_trials"] == 3
    from preafford.learning.checkpoint import load_module

    tuned = load_module(out / "pregrasp_onpolicy" / "module", action="push")
    for k, v in tuned.state_dict().items():  # the policy holds the fine-tuned module
        assert (v == policy.pregrasp.state_dict()[k]).all(), k
    assert policy.meta["data"]["fitted_pregrasp_trials"] == 2
    # Loop-state grasp trials: new states where the first full policy's loop stopped
    # (its own grasp first), then the last grasp module fine-tuned on all grasp data; the
    # policy holds that module beside the pre-grasp module trained before it.
    loop = TrialStore(out / "data" / "grasp_loop")
    assert sorted(m["index"] for m in loop.meta) == [12, 13]
    assert loop.config["loop_policy"] == str(out / "policy_loop")
    assert PreAffordPolicy.load(out / "policy_loop").config == cfg.policy
    assert loop.config["loop_pushes"] == 1
    assert all(m["grasps"][0]["sampler"] == "choice" for m in loop.meta if m["valid"])
    assert all(0 <= m["loop_pushes"] <= 1 for m in loop.meta if m["valid"])
    ft_loop = json.loads((out / "grasp_loop" / "metrics.json").read_text())
    assert ft_loop["config"]["init"] == str(out / "grasp_onpolicy2" / "module")
    assert ft_loop["trials"] == 14 and ft_loop["config"]["critic_steps"] == 2
    tuned_grasp = load_module(out / "grasp_loop" / "module", action="grasp")
    for k, v in tuned_grasp.state_dict().items():
        assert (v == policy.grasp_module.state_dict()[k]).all(), k
    assert policy.meta["data"]["loop_grasp_trials"] == 2
    # The wall pivot module (an extension): its own trials, the final grasp module's relay.
    assert TrialStore(out / "data" / "pivot").kind == "pivot"
    piv = json.loads((out / "pivot" / "metrics.json").read_text())
    assert piv["grasp_model"] == str(out / "grasp_loop" / "module")
    assert piv["config"]["module"]["action"] == "pivot" and piv["trials"] == 3
    assert policy.pivot_module is not None and policy.meta["data"]["pivot_trials"] == 3
    assert "pivot" in policy.meta["validation"]
    assert policy.meta["data"]["onpolicy_grasp_trials"] == 3
    assert policy.meta["data"]["onpolicy_rounds"] == 2
    assert set(summary["stage_seconds"]) == {
        "collect_grasp",
        "train_grasp",
        "collect_grasp_onpolicy",
        "train_grasp_onpolicy",
        "collect_grasp_onpolicy2",
        "train_grasp_onpolicy2",
        "collect_pregrasp",
        "collect_pregrasp_fitted",
        "train_pregrasp",
        "collect_pregrasp_onpolicy",
        "train_pregrasp_onpolicy",
        "collect_grasp_loop",
        "train_grasp_loop",
        "collect_pivot",
        "train_pivot",
    }
    # A rerun finds every stage done: nothing is collected or trained again (only the
    # policy directory is assembled anew).
    written = {
        p: p.stat().st_mtime_ns
        for p in out.rglob("*")
        if p.suffix in (".npy", ".safetensors") and "policy" not in p.parts
    }
    again = _run(cfg, tmp_path)
    assert again["validation"] == summary["validation"]
    assert {p: p.stat().st_mtime_ns for p in written} == written


def test_fitted_push_shares_are_checked_when_the_config_is_built():
    with pytest.raises(ValueError, match="pivot_trials and pivot_steps"):
        replace(PRESETS["small"], pivot_trials=-1)
    with pytest.raises(ValueError, match="onpolicy_pushes and onpolicy_push_steps"):
        replace(PRESETS["small"], onpolicy_pushes=-1)
    with pytest.raises(ValueError, match="fitted_share must be in"):
        replace(PRESETS["small"], fitted_share=1.5)
    with pytest.raises(ValueError, match="fitted_trials must be >= 0"):
        replace(PRESETS["small"], fitted_trials=-1)
    with pytest.raises(ValueError, match="grasp_views must be >= 1"):
        replace(PRESETS["small"], grasp_views=0)
    # The relay verifies pushes by the rule the grasp labels were made with.
    with pytest.raises(ValueError, match=r"verify_max_slip \(0.02\) must equal label_max_slip"):
        replace(PRESETS["small"], label_max_slip=None)


def test_the_default_preset_writes_the_shipped_policys_settings_and_the_paper_its_own():
    from preafford.policy import PolicyConfig, policy_config

    # One command reproduces the shipped policy: weights and the inference settings.
    assert PRESETS["default"].policy == policy_config(None)
    assert PRESETS["small"].policy == PRESETS["default"].policy
    assert PRESETS["paper"].policy == PolicyConfig()
    assert PolicyConfig().theta_g == 0.8 and PolicyConfig().views == 1


def test_the_shipped_model_is_the_default_presets_output():
    from preafford.policy import PreAffordPolicy

    # The shipped weights come from `preafford pipeline --config default --seed S`: their
    # networks are the preset's, and policy.json names the preset and the seed.
    shipped = PreAffordPolicy.load()
    assert shipped.meta["pipeline"] == "default"
    seed = shipped.meta["seed"]
    assert shipped.meta["command"] == f"preafford pipeline --config default --seed {seed}"
    assert shipped.grasp_module.config == PRESETS["default"].grasp_train.module
    assert shipped.pregrasp.config == PRESETS["default"].pregrasp_train.module
    data = shipped.meta["data"]
    assert data["grasp_trials"] == PRESETS["default"].grasp_trials
    assert data["pregrasp_trials"] == PRESETS["default"].pregrasp_trials
    # ... and the relay that labelled its pushes is the preset's.
    assert shipped.meta["relay"] == asdict(PRESETS["default"].relay)


def test_presets_fine_tune_on_policy_except_the_papers_recipe():
    assert PRESETS["small"].onpolicy_trials > 0 and PRESETS["default"].onpolicy_trials > 0
    assert PRESETS["paper"].onpolicy_trials == 0


def test_cpu_presets_change_the_relay_and_the_papers_keeps_eq_8():
    for name in ("small", "default"):
        p = PRESETS[name]
        assert p.relay.verify_successes and p.relay.unsafe_reward < 0, name
        assert p.relay.strand_check, name
        assert p.pregrasp_train.value_loss == "mse", name
        assert p.grasp_train.value_loss == "l1", name  # unused by the BCE grasp critic
    paper = PRESETS["paper"]
    assert not paper.relay.verify_successes and paper.relay.unsafe_reward == 0.0
    assert not paper.relay.strand_check
    assert paper.pregrasp_train.value_loss == "l1"
    # The CPU presets label grasps as the shipped model was trained; the paper's preset by
    # the paper's lift and turn.
    assert PRESETS["small"].label_max_slip == PRESETS["default"].label_max_slip == 0.02
    assert paper.label_max_slip is None and paper.relay.verify_max_slip is None


def test_every_presets_grasp_critic_scores_a_grasp_and_its_half_turn_alike():
    # A preset trained without it (2026-12-24) gave a grasp module whose c2_hat ranked
    # held-out hard states at chance (README, Pipeline presets).
    for name, p in PRESETS.items():
        assert p.grasp_train.module.symmetric_critic, name


def _run(cfg: PipelineConfig, tmp_path):
    from preafford.learning.pipeline import run_pipeline

    return run_pipeline(cfg, tmp_path / "run", workers=1, progress=False)


def test_pipeline_cli_refuses_negative_pivot_trials_before_running(tmp_path):
    from typer.testing import CliRunner

    from preafford.cli import app

    out = tmp_path / "run"
    result = CliRunner().invoke(
        app, ["pipeline", "--config", "small", "--out", str(out), "--pivot-trials", "-5"]
    )
    assert result.exit_code == 2
    assert "pivot_trials and pivot_steps must be >= 0" in result.output
    assert not out.exists()  # nothing collected


def _pipeline_cli(tmp_path, monkeypatch):
    """(configs seen, invoke(flags)): ``preafford pipeline --config small`` with the
    flags, stopped where run_pipeline would start (each config it got is kept)."""
    from typer.testing import CliRunner

    import preafford.learning.pipeline as pipeline
    from preafford.cli import app

    seen = []

    def capture(cfg, out, workers=0):
        seen.append(cfg)
        raise ValueError("stopped before collecting")

    monkeypatch.setattr(pipeline, "run_pipeline", capture)
    base = ["pipeline", "--config", "small", "--out", str(tmp_path / "run")]
    return seen, lambda flags: CliRunner().invoke(app, [*base, *flags])


def test_pipeline_cli_paper_success_labels_every_stage_by_the_papers_rule(tmp_path, monkeypatch):
    """``pipeline --paper-success`` runs the preset with the paper's grasp success for the
    grasp labels and the relay's verification alike (the config refuses a mix)."""
    seen, invoke = _pipeline_cli(tmp_path, monkeypatch)
    for flag, rule in (([], 0.02), (["--paper-success"], None)):
        result = invoke(flag)
        assert result.exit_code == 2 and "stopped before collecting" in result.output
        assert seen[-1].label_max_slip == rule and seen[-1].relay.verify_max_slip == rule
        assert (
            replace(seen[-1], label_max_slip=0.02, relay=PRESETS["small"].relay) == PRESETS["small"]
        )


def test_pipeline_cli_weight_average_reaches_both_modules_and_their_fine_tunes(
    tmp_path, monkeypatch
):
    seen, invoke = _pipeline_cli(tmp_path, monkeypatch)
    assert "stopped before collecting" in invoke([]).output
    assert seen[-1] == PRESETS["small"]
    assert PRESETS["small"].grasp_train.weight_average == 0.0  # off in the presets
    assert "stopped before collecting" in invoke(["--weight-average", "0.999"]).output
    cfg = seen[-1]
    assert cfg.grasp_train.weight_average == cfg.pregrasp_train.weight_average == 0.999
    assert cfg.onpolicy_train(tmp_path / "g").weight_average == 0.999
    result = invoke(["--weight-average", "1"])
    assert result.exit_code == 2 and "weight_average must be in [0, 1)" in result.output
    assert len(seen) == 2  # refused before the pipeline was called


def test_pipeline_cli_shapes_per_category_reaches_every_collection(tmp_path, monkeypatch):
    """``pipeline --shapes-per-category N`` draws every stage's objects from N shapes per
    category; the config refuses a count that would leave no held-out shape or reach the
    evaluation's shape seeds."""
    from typer.testing import CliRunner

    import preafford.learning.pipeline as pipeline
    from preafford.cli import app

    seen = []

    def capture(cfg, out, n, **kwargs):
        seen.append(cfg)
        if cfg.kind == "pregrasp":
            raise ValueError("stopped before training the pre-grasp module")

    monkeypatch.setattr(pipeline, "collect", capture)
    monkeypatch.setattr(pipeline, "train_grasp", lambda *a, **k: {})
    base = ["pipeline", "--config", "small", "--out", str(tmp_path / "run")]
    result = CliRunner().invoke(app, [*base, "--shapes-per-category", "40"])
    assert result.exit_code == 2 and "stopped before training" in result.output
    assert [c.kind for c in seen] == ["grasp", "grasp", "pregrasp"]
    assert all(c.shapes_per_category == 40 for c in seen)
    with pytest.raises(ValueError, match=r"shapes_per_category must be in \[5, 100\]"):
        replace(PRESETS["small"], shapes_per_category=101)
    with pytest.raises(ValueError, match=r"shapes_per_category must be in \[5, 100\]"):
        replace(PRESETS["small"], shapes_per_category=4)
    assert PRESETS["default"].shapes_per_category == 10


def test_pipeline_with_two_grasp_seeds_keeps_the_better_ranked_module(tmp_path, monkeypatch):
    """``grasp_seeds`` 2: a second chain of grasp stages with the next training seed on the
    same first-stage data and on-policy states; the run goes on with the candidate whose
    c2_hat ranks the shared held-out states best, and a resume reuses the choice."""
    from preafford.learning import decisions
    from preafford.learning.checkpoint import load_module

    calls: list = []
    monkeypatch.setattr(decisions, "grasp_validation", _fake_validation((0.5, 0.7), calls))
    cfg = _tiny_pipeline(grasp_seeds=2)
    summary = _run(cfg, tmp_path)
    out = tmp_path / "run"
    first = json.loads((out / "grasp_seed1" / "metrics.json").read_text())
    assert first["config"]["seed"] == cfg.grasp_train.seed + 1 and first["trials"] == 6
    on = TrialStore(out / "data" / "grasp_onpolicy_seed1")
    assert sorted(m["index"] for m in on.meta) == [6, 7, 8]  # candidate 0's states
    assert on.config["proposal_model"] == str(out / "grasp_seed1" / "module")
    tuned = json.loads((out / "grasp_onpolicy_seed1" / "metrics.json").read_text())
    assert tuned["config"]["seed"] == 1 and tuned["trials"] == 9
    assert tuned["config"]["init"] == str(out / "grasp_seed1" / "module")
    candidates = [
        str(out / "grasp_onpolicy" / "module"),
        str(out / "grasp_onpolicy_seed1" / "module"),
    ]
    data = out / "data"
    assert calls == [
        (
            [str(data / "grasp"), str(data / "grasp_onpolicy"), str(data / "grasp_onpolicy_seed1")],
            candidates,
        )
    ]
    assert summary["grasp_seeds"]["chosen"] == 1
    assert summary["grasp_seeds"]["graspability_auc_hard"] == [0.5, 0.7]
    # The relay and the policy use the chosen candidate's module.
    pre = json.loads((out / "pregrasp" / "metrics.json").read_text())
    assert pre["grasp_model"] == candidates[1]
    policy = PreAffordPolicy.load(out / "policy")
    assert policy.meta["grasp_seeds"]["chosen"] == 1
    chosen = load_module(candidates[1], action="grasp")
    for k, v in chosen.state_dict().items():
        assert (v == policy.grasp_module.state_dict()[k]).all(), k
    assert {"train_grasp_seed1", "train_grasp_onpolicy_seed1", "choose_grasp_seed"} <= set(
        summary["stage_seconds"]
    )
    again = _run(cfg, tmp_path)  # resumed: the stored choice, nothing validated again
    assert again["grasp_seeds"]["chosen"] == 1 and len(calls) == 1


def test_grasp_seed_choice_ranks_undefined_scores_last_and_ties_to_the_first(tmp_path, monkeypatch):
    from preafford.learning import decisions
    from preafford.learning.pipeline import _choose_grasp_seed

    chains = [(tmp_path / f"g{k}", [tmp_path / "data"], {}) for k in range(3)]
    nan = float("nan")
    for scores, chosen in (((nan, 0.6, 0.6), 1), ((None, nan, 0.2), 2), ((None,) * 3, 0)):
        (tmp_path / "grasp_seeds.json").unlink(missing_ok=True)
        monkeypatch.setattr(decisions, "grasp_validation", _fake_validation(scores))
        assert _choose_grasp_seed(chains, tmp_path, False)["chosen"] == chosen


def test_grasp_seeds_are_checked_and_the_cli_sets_them(tmp_path, monkeypatch):
    with pytest.raises(ValueError, match="grasp_seeds must be >= 1"):
        replace(PRESETS["small"], grasp_seeds=0)
    assert all(p.grasp_seeds == 1 for p in PRESETS.values())
    seen, invoke = _pipeline_cli(tmp_path, monkeypatch)
    result = invoke(["--grasp-seeds", "3"])
    assert result.exit_code == 2 and seen[-1].grasp_seeds == 3
    assert replace(seen[-1], grasp_seeds=1) == PRESETS["small"]
    result = invoke(["--grasp-seeds", "-1"])
    assert result.exit_code == 2 and "grasp_seeds must be >= 1" in result.output
