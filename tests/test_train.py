"""Relay training and inference on a tiny dataset: stages, checkpoints, resume,
determinism, relay labels and the policy built from the result."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from conftest import TINY_BACKBONE
from safetensors.torch import load_file

from preafford.learning.collect import CollectConfig, collect
from preafford.learning.dataset import TrialStore
from preafford.learning.networks import ModuleConfig
from preafford.learning.train import (
    Example,
    RelayConfig,
    TrainConfig,
    _WeightAverage,
    push_penalty,
    push_reward,
    top_up_successes,
    train_grasp,
    train_pregrasp,
)
from preafford.policy import (
    FALLBACK_LENGTHS,
    PIVOT_SETTING,
    SETTINGS,
    STOP_REASONS,
    STOP_TEXT,
    PreAffordPolicy,
)

TINY = TINY_BACKBONE
DATA = dict(n_points=256, shard_size=8, shapes_per_category=5, scene_variants=3)


def tiny(action: str, steps: int = 6, **kw) -> TrainConfig:
    return TrainConfig(
        module=ModuleConfig(action=action, backbone=TINY),
        critic_steps=steps,
        affordance_steps=3,
        batch_size=4,
        checkpoint_every=3,
        validate_every=3,
        **kw,
    )


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    collect(CollectConfig(kind="grasp", **DATA), root / "grasp", 24, workers=1, progress=False)
    collect(CollectConfig(kind="pregrasp", **DATA), root / "pre", 12, workers=1, progress=False)
    return root


@pytest.fixture(scope="module")
def grasp_run(datasets, tmp_path_factory):
    out = tmp_path_factory.mktemp("grasp")
    summary = train_grasp([datasets / "grasp"], out, tiny("grasp"), progress=False)
    return out, summary


def test_grasp_training_writes_a_module_and_validation_metrics(grasp_run):
    out, summary = grasp_run
    assert (out / "module" / "weights.safetensors").exists()
    m = summary["metrics"]
    for key in ("critic_accuracy", "critic_auc", "affordance_l1", "val_examples"):
        assert key in m
    assert 0.0 <= m["critic_accuracy"] <= 1.0
    state = json.loads((out / "train_state.json").read_text())
    assert state["state"]["stage"] == "done"


def test_training_is_deterministic_given_a_seed(datasets, tmp_path, grasp_run):
    out, _ = grasp_run
    train_grasp([datasets / "grasp"], tmp_path / "again", tiny("grasp"), progress=False)
    a = (out / "module" / "weights.safetensors").read_bytes()
    b = (tmp_path / "again" / "module" / "weights.safetensors").read_bytes()
    assert a == b


def _interrupted_grasp_run(datasets, out, cfg: TrainConfig, monkeypatch) -> None:
    """Train the grasp module until its fifth optimiser step raises KeyboardInterrupt
    (after the checkpoint of step 3), then let Adam step normally again."""
    calls = {"n": 0}
    real_step = torch.optim.Adam.step

    def flaky_step(self, *a, **k):
        calls["n"] += 1
        if calls["n"] == 5:
            raise KeyboardInterrupt
        return real_step(self, *a, **k)

    with monkeypatch.context() as patch:
        patch.setattr(torch.optim.Adam, "step", flaky_step)
        with pytest.raises(KeyboardInterrupt):
            train_grasp([datasets / "grasp"], out, cfg, progress=False)


def test_an_interrupted_run_resumes_from_its_checkpoint(datasets, tmp_path, monkeypatch, grasp_run):
    _interrupted_grasp_run(datasets, tmp_path / "r", tiny("grasp"), monkeypatch)
    saved = json.loads((tmp_path / "r" / "train_state.json").read_text())["state"]
    assert saved["stage"] == "critic" and saved["step"] == 3
    summary = train_grasp([datasets / "grasp"], tmp_path / "r", tiny("grasp"), progress=False)
    assert json.loads((tmp_path / "r" / "train_state.json").read_text())["state"]["stage"] == "done"
    assert "critic_accuracy" in summary["metrics"]
    # The checkpoint holds the generators too: the resumed run draws the batches and the
    # proposal noise the uninterrupted one did, so it ends with the same weights.
    whole, _ = grasp_run
    resumed = load_file(tmp_path / "r" / "module" / "weights.safetensors")
    reference = load_file(whole / "module" / "weights.safetensors")
    assert resumed.keys() == reference.keys()
    assert all(torch.equal(resumed[k], reference[k]) for k in reference)
    assert summary["metrics"] == grasp_run[1]["metrics"]


def test_a_changed_config_is_not_resumed(datasets, grasp_run):
    out, _ = grasp_run
    with pytest.raises(ValueError, match="different configuration"):
        train_grasp([datasets / "grasp"], out, tiny("grasp", steps=7), progress=False)


def test_a_run_from_before_a_new_config_field_resumes_at_its_old_value(grasp_run, datasets):
    import shutil

    out, _ = grasp_run
    copy = out.parent / "before_value_loss"
    shutil.copytree(out, copy)
    state_file = copy / "train_state.json"
    state = json.loads(state_file.read_text())
    # as written before the fields existed
    del state["config"]["value_loss"], state["config"]["weight_average"]
    state_file.write_text(json.dumps(state))
    summary = train_grasp([datasets / "grasp"], copy, tiny("grasp"), progress=False)
    assert "critic_accuracy" in summary["metrics"]
    with pytest.raises(ValueError, match="different configuration"):
        train_grasp([datasets / "grasp"], copy, tiny("grasp", value_loss="mse"), progress=False)
    with pytest.raises(ValueError, match="value_loss must be one of l1, mse"):
        tiny("push", value_loss="huber")


def test_the_weight_average_follows_its_ramped_decay_and_restores_the_module():
    net = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.BatchNorm1d(2))
    with torch.no_grad():
        net[0].weight.fill_(1.0)
    average = _WeightAverage(0.5, net.state_dict())
    expected = torch.ones(2, 2)
    for step, value in enumerate((3.0, 5.0, 9.0), start=1):
        with torch.no_grad():
            net[0].weight.fill_(value)
        net(torch.randn(4, 2))  # a training-mode pass counts a batch-norm step
        average.update(net, step)
        keep = min(0.5, (1 + step) / (10 + step))  # the ramp: 0.18, 0.25, 0.31
        expected = keep * expected + (1 - keep) * value
    assert torch.allclose(average.values["0.weight"], expected)
    assert average.values["1.num_batches_tracked"] == 3  # integers follow the module
    with average.applied(net):
        assert torch.allclose(net[0].weight, expected)
    assert torch.equal(net[0].weight, torch.full((2, 2), 9.0))


def test_a_weight_averaged_run_resumes_and_hands_the_average_on(
    datasets, tmp_path, monkeypatch, grasp_run
):
    cfg = tiny("grasp", weight_average=0.9)
    whole = tmp_path / "whole"
    train_grasp([datasets / "grasp"], whole, cfg, progress=False)
    assert not (whole / "weight_average.pt").exists()  # only the critic stage keeps one
    # The average reaches the saved module: its backbone (frozen after the critic
    # stage) is not the plain run's; with a decay of ~0 it is.
    averaged = load_file(whole / "module" / "weights.safetensors")
    plain = load_file(grasp_run[0] / "module" / "weights.safetensors")
    backbone = [k for k in plain if k.startswith("backbone.") and plain[k].is_floating_point()]
    assert backbone and not all(torch.allclose(averaged[k], plain[k]) for k in backbone)
    train_grasp(
        [datasets / "grasp"], tmp_path / "near0", tiny("grasp", weight_average=1e-9), progress=False
    )
    near0 = load_file(tmp_path / "near0" / "module" / "weights.safetensors")
    assert all(torch.allclose(near0[k], plain[k], atol=1e-6) for k in backbone)

    _interrupted_grasp_run(datasets, tmp_path / "r", cfg, monkeypatch)
    assert (tmp_path / "r" / "weight_average.pt").exists()
    train_grasp([datasets / "grasp"], tmp_path / "r", cfg, progress=False)
    resumed = load_file(tmp_path / "r" / "module" / "weights.safetensors")
    assert all(torch.equal(resumed[k], averaged[k]) for k in averaged)
    with pytest.raises(ValueError, match=r"weight_average must be in \[0, 1\)"):
        tiny("grasp", weight_average=1.0)


def test_a_head_weighted_zero_leaves_the_backbone_to_the_other(datasets, tmp_path):
    """critic_weight 0: the backbone learns for P alone and the critic stays at its
    initialisation (the paper's separate backbones, measured in the README)."""
    from preafford.learning.checkpoint import load_module
    from preafford.learning.networks import Module

    cfg = tiny("grasp", critic_weight=0.0)
    train_grasp([datasets / "grasp"], tmp_path / "p_only", cfg, progress=False)
    trained = load_module(tmp_path / "p_only" / "module", action="grasp")
    torch.manual_seed(cfg.seed)
    init = Module(cfg.module)
    for name, head in (("critic", "critic_head"), ("backbone", "backbone")):
        same = all(
            torch.equal(a, b)
            for a, b in zip(
                getattr(trained, head).parameters(), getattr(init, head).parameters(), strict=True
            )
        )
        assert same == (name == "critic"), name
    for bad in ((0.0, 0.0), (-1.0, 1.0), (1.0, float("nan"))):
        with pytest.raises(ValueError, match="critic_weight and proposal_weight must be finite"):
            tiny("grasp", critic_weight=bad[0], proposal_weight=bad[1])


@pytest.mark.parametrize(("loss", "fit"), [("l1", 0.0), ("mse", 0.3)])
def test_value_losses_fit_the_median_or_the_mean_reward(loss, fit):
    from preafford.learning.train import VALUE_LOSSES

    # 3 of 10 pushes from one state gain 1.0: L1 fits the median (0), MSE the mean (0.3).
    y = torch.tensor([1.0] * 3 + [0.0] * 7)
    c = torch.zeros(1, requires_grad=True)
    opt = torch.optim.SGD([c], lr=0.01)
    for _ in range(2000):
        opt.zero_grad()
        VALUE_LOSSES[loss](c.expand(10), y).backward()
        opt.step()
    assert c.item() == pytest.approx(fit, abs=0.02)


def test_push_penalty_follows_eq_8():
    safe = {
        "safe": True,
        "observed_after": True,
        "gripper_object_displacement": 0.15,
        "yaw_change": 0.0,
    }
    assert push_penalty(safe) == pytest.approx(math.exp(-1.0))
    assert push_penalty(
        {**safe, "gripper_object_displacement": 0.0, "yaw_change": -1.0}
    ) == pytest.approx(math.exp(-1.0))
    assert push_penalty({**safe, "safe": False}) == 0.0


def test_an_unsafe_push_is_rewarded_below_one_that_does_nothing():
    safe = {
        "safe": True,
        "observed_after": True,
        "gripper_object_displacement": 0.0,
        "yaw_change": 0.0,
    }
    cfg = RelayConfig()
    assert push_reward(safe, 0.1, 0.7, cfg) == pytest.approx(0.6)
    assert push_reward(safe, 0.1, 0.1, cfg) == 0.0
    fell = {**safe, "safe": False, "fell_off": True}
    assert push_reward(fell, 0.1, 0.9, cfg) == cfg.unsafe_reward < 0
    assert push_reward(fell, 0.1, 0.9, RelayConfig(unsafe_reward=0.0)) == 0.0  # eq. 8
    with pytest.raises(ValueError, match="unsafe_reward must lie in"):
        RelayConfig(unsafe_reward=0.5)


def test_verified_gain_only_keeps_positive_targets_for_verified_pushes_alone():
    from preafford.learning.train import label_outcome

    safe = {"safe": True, "observed_after": True, "gripper_object_displacement": 0.0}
    safe["yaw_change"] = 0.0
    cfg = RelayConfig(verify_successes=True, verified_gain_only=True)
    plain = RelayConfig(verify_successes=True)

    def row(before, after, success, verified=None):
        r = {"c2_before": before, "c2_after": after, "success": success}
        return r if verified is None else {**r, "verified": verified}

    small_rise = row(0.1, 0.4, False)  # below the 0.4 bar: never verified
    assert label_outcome(safe, small_rise, plain) == (pytest.approx(0.3), False)
    assert label_outcome(safe, small_rise, cfg) == (0.0, False)
    drop = row(0.6, 0.2, False)  # a loss stays a loss
    assert label_outcome(safe, drop, cfg) == (pytest.approx(-0.4), False)
    confirmed = row(0.0, 0.9, True, verified=True)
    assert label_outcome(safe, confirmed, cfg) == (pytest.approx(0.9), True)
    refuted = row(0.1, 0.9, True, verified=False)  # its c2_after counts as 0
    assert label_outcome(safe, refuted, cfg) == (pytest.approx(-0.1), False)
    fell = {**safe, "safe": False}
    assert label_outcome(fell, confirmed, cfg)[0] == cfg.unsafe_reward
    with pytest.raises(ValueError, match="verified_gain_only needs verify_successes"):
        RelayConfig(verified_gain_only=True)


def test_a_push_that_strands_the_object_is_rewarded_as_unsafe_unless_a_grasp_lifted_it():
    from preafford.learning.train import label_outcome

    safe = {"safe": True, "observed_after": True, "gripper_object_displacement": 0.0}
    safe["yaw_change"] = 0.0
    cfg = RelayConfig(verify_successes=True, strand_check=True)
    rise = {"c2_before": 0.0, "c2_after": 0.3, "success": False}
    assert label_outcome(safe, rise, cfg) == (pytest.approx(0.3), False)
    stuck = {**rise, "stranded": True}
    assert label_outcome(safe, stuck, cfg) == (cfg.unsafe_reward, False)
    assert label_outcome(safe, stuck, RelayConfig(verify_successes=True)) == (
        pytest.approx(0.3),
        False,
    )
    # A grasp lifted the object from the stuck state: it keeps its success.
    lifted = {"c2_before": 0.0, "c2_after": 0.9, "success": True, "stranded": True}
    assert label_outcome(safe, {**lifted, "verified": True}, cfg) == (pytest.approx(0.9), True)
    assert label_outcome(safe, {**lifted, "verified": False}, cfg) == (cfg.unsafe_reward, False)


def test_the_strand_check_marks_safe_observed_pushes_once(datasets, monkeypatch):
    """mark_stranded reads each safe, observed push's stored after-observation once; an
    interrupted pass resumes with the rows it has marked."""
    from preafford.learning import train

    meta = TrialStore([datasets / "pre"]).meta
    labels = [{"index": m["index"]} for m in meta]
    seen = []
    real = train.stranded

    def counted(points, is_object):
        seen.append(len(points))
        return real(points, is_object)

    monkeypatch.setattr(train, "stranded", counted)
    saved = []
    train.mark_stranded([datasets / "pre"], labels, progress=False, on_rows=saved.append)
    observed = [m for m in meta if m["safe"] and m.get("observed_after")]
    assert len(seen) == len(observed) > 0 and saved
    for m, r in zip(meta, labels, strict=True):
        assert ("stranded" in r) == (m in observed)
        if m in observed:
            assert isinstance(r["stranded"], bool)
    train.mark_stranded([datasets / "pre"], labels, progress=False)
    assert len(seen) == len(observed)


def _push_example(shape: int, reward: float, success: bool) -> Example:
    xyz = np.zeros((4, 3), np.float32)
    return Example(
        xyz, xyz, np.ones(4, bool), [0], [[0.1, 0.0]], [reward], [success], ("cat", shape)
    )


def test_top_up_successes_adds_best_rewarded_safe_training_pushes_only():
    # Shapes 0-3 train, shape 4 is held out (VAL_MODULO 5).
    examples = [
        _push_example(0, 0.5, True),  # a paper success
        _push_example(1, 0.3, False),
        _push_example(2, 0.1, False),
        _push_example(3, 0.2, False),
        _push_example(0, 0.0, False),  # no gain: never a P1 example
        _push_example(1, -0.5, False),  # unsafe
        _push_example(4, 0.9, False),  # validation: keeps the paper's rule
    ]
    rule = top_up_successes(examples, 3)
    marked = [bool(e.successes[0]) for e in examples]
    assert marked == [True, True, False, True, False, False, False]
    assert "(1 training pushes), topped up to 3" in rule and "reward >= 0.2000" in rule
    # Asked for more than the positive rewards give: every one of them, and no more.
    assert "topped up to 4" in top_up_successes(examples, 10)
    assert [bool(e.successes[0]) for e in examples] == [True] * 4 + [False] * 3
    assert "none with a positive reward" in top_up_successes(examples, 10)
    # Enough successes already: the paper's rule alone, nothing changed.
    enough = [_push_example(0, 0.5, True), _push_example(1, 0.3, False)]
    assert top_up_successes(enough, 1) == "safe and c2_hat rise > 0.4"
    assert not enough[1].successes[0]
    with pytest.raises(ValueError, match="min_proposal_pushes must be >= 1"):
        RelayConfig(min_proposal_pushes=0)


def test_verify_top_up_checks_the_pushes_it_would_add_best_first(monkeypatch):
    import preafford.learning.train as train

    still = {"safe": True, "observed_after": True, "gripper_object_displacement": 0.0}
    still["yaw_change"] = 0.0
    # (index, shape, c2 rise, paper success, what the simulator says); shape 4 is held out.
    trials = [(0, 0, 0.5, True, True), (1, 1, 0.3, False, False), (2, 2, 0.25, False, True)]
    trials += [(3, 3, 0.2, False, True), (4, 0, 0.1, False, True), (5, 4, 0.9, False, True)]
    meta = [{**still, "index": i, "shape": shape} for i, shape, *_ in trials]
    labels = [
        {"index": i, "c2_before": 0.05, "c2_after": 0.05 + rise, "success": ok}
        for i, _, rise, ok, _ in trials
    ]
    labels[0]["verified"] = True
    truth = {i: sim for i, *_, sim in trials}
    calls = []

    def fake_verify(dirs, model, rows_of, cfg, workers, progress, on_rows, rows):
        calls.append([r["index"] for r in rows])
        for r in rows:
            r["verified"] = truth[r["index"]]
        return rows_of

    monkeypatch.setattr(train, "TrialStore", lambda dirs: type("S", (), {"meta": meta})())
    monkeypatch.setattr(train, "verify_successes", fake_verify)
    cfg = RelayConfig(verify_successes=True, min_proposal_pushes=3)
    train.verify_top_up([], "model", labels, cfg, progress=False)
    # Two more were needed: pushes 1 and 2 first. 1 is refuted, and with half passing so
    # far the one still missing takes two more checks: 3 and 4.
    assert calls == [[1, 2], [3, 4]]
    assert [r.get("verified") for r in labels] == [True, False, True, True, True, None]
    # The refuted push now counts as a loss (its c2_after as 0), never a P1 example.
    assert train.label_outcome(meta[1], labels[1], cfg) == (pytest.approx(-0.05), False)


def test_train_pregrasp_cli_refuses_a_proposal_floor_below_one(datasets, grasp_run, tmp_path):
    from typer.testing import CliRunner

    from preafford.cli import app

    out, _ = grasp_run
    args = ["train", "pregrasp", "--data", str(datasets / "pre"), "--grasp-model"]
    args += [str(out / "module"), "--out", str(tmp_path / "pre"), "--min-proposal-pushes", "0"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert "min_proposal_pushes must be >= 1" in result.output
    assert not (tmp_path / "pre").exists()  # refused before anything is written


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--weight-average", "1.5"], "weight_average must be in [0, 1)"),
        (["--backbone", "huge"], "--backbone must be small or paper, got 'huge'"),
        (["--lr", "nan"], "lr must be a positive number"),
    ],
)
def test_train_grasp_cli_names_a_bad_option(datasets, tmp_path, option, message):
    from typer.testing import CliRunner

    from preafford.cli import app

    args = ["train", "grasp", "--data", str(datasets / "grasp"), "--out", str(tmp_path / "g")]
    result = CliRunner().invoke(app, args + option)
    assert result.exit_code == 2
    assert message in result.output
    assert not (tmp_path / "g").exists()


def test_relay_labels_and_pregrasp_training(datasets, grasp_run, tmp_path):
    out, _ = grasp_run
    summary = train_pregrasp(
        [datasets / "pre"], out / "module", tmp_path / "pre", tiny("push"), progress=False
    )
    stored = json.loads((tmp_path / "pre" / "relay_labels.json").read_text())
    labels = stored["labels"]
    assert len(labels) == 12 and len(stored["grasp_model_sha256"]) == 64
    for r in labels:
        assert 0.0 <= r["c2_before"] <= 1.0 and 0.0 <= r["c2_after"] <= 1.0
    metas = {m["index"]: m for m in TrialStore([datasets / "pre"]).meta}
    for r in labels:
        if metas[r["index"]]["safe"]:
            assert r["reward"] == pytest.approx(r["penalty"] * (r["c2_after"] - r["c2_before"]))
        else:  # an unsafe push ends the closed loop: ranked below one that does nothing
            assert r["penalty"] == 0.0 and r["reward"] == RelayConfig().unsafe_reward < 0
        assert r["success"] == (r["penalty"] > 0 and r["c2_after"] - r["c2_before"] > 0.4)
    assert "critic_l1" in summary["metrics"]
    # P1 always has examples: the paper's successes topped up with the best-rewarded safe
    # pushes (12 trials hold fewer than the 256 it asks for).
    assert summary["push_success_share"] > 0
    assert "topped up" in summary["push_success_rule"]
    assert (tmp_path / "pre" / "module" / "weights.safetensors").exists()
    # Resuming with another grasp module would mix its judgement with the stored labels.
    other = tmp_path / "other"
    train_grasp([datasets / "grasp"], other, tiny("grasp", seed=5), progress=False)
    with pytest.raises(ValueError, match="relay labels of another grasp module"):
        train_pregrasp(
            [datasets / "pre"], other / "module", tmp_path / "pre", tiny("push"), progress=False
        )
    # ... and so would labels whose c2_hat was computed, or whose pushes would be
    # verified, by another rule.
    assert stored["c2_rule"] == {
        "top_points": 10,
        "proposals": 10,
        "collision_check": False,
        "verify_max_slip": 0.02,
    }
    for changed, said in (
        (RelayConfig(collision_check=True), "collision_check=False; now collision_check=True"),
        (RelayConfig(verify_max_slip=None), "verify_max_slip=0.02; now verify_max_slip=None"),
    ):
        with pytest.raises(ValueError, match=rf"another c2_hat or verification rule \({said}\)"):
            train_pregrasp(
                [datasets / "pre"],
                out / "module",
                tmp_path / "pre",
                tiny("push"),
                changed,
                progress=False,
            )


def test_relay_c2_hat_with_the_collision_check_zeroes_grasps_through_observed_points():
    from preafford.geometry import make_object, make_scene
    from preafford.learning.networks import Module, input_features
    from preafford.learning.pointnet2 import build_hierarchy
    from preafford.learning.train import graspability
    from preafford.sim import observe, place
    from preafford.sim.camera import CameraConfig, network_frame
    from preafford.sim.screen import grasp_hits

    torch.manual_seed(3)
    module = Module(ModuleConfig(action="grasp", backbone=TINY)).eval()
    clouds = []
    for seed in (1, 2):  # flat tablets on the table: most random grasps hit it
        scene, obj = make_scene("edge", seed), make_object("tablet", seed)
        state = place(scene, obj, seed=seed)
        obs = observe(scene, obj, state, seed=seed, config=CameraConfig(n_points=512))
        clouds.append(obs)
    xyz = torch.from_numpy(
        np.stack([o.points - network_frame(o) for o in clouds]).astype(np.float32)
    )
    nrm = torch.from_numpy(np.stack([o.normals for o in clouds]).astype(np.float32))
    obj = torch.from_numpy(np.stack([o.is_object for o in clouds]))
    h = build_hierarchy(xyz, TINY)
    feats = input_features(nrm, obj)
    cfg = RelayConfig(top_points=4, proposals=6)

    def c2(check: bool) -> torch.Tensor:
        gen = torch.Generator().manual_seed(7)
        with torch.no_grad():
            relay = replace(cfg, collision_check=check)
            return graspability(module, xyz, feats, h, obj, relay, gen)

    plain, checked = c2(False), c2(True)
    # The same proposals, rescored by hand: C2 where the sweep is clear, else 0.
    with torch.no_grad():
        f = module.features(xyz, feats, h)
        a = torch.where(obj, module.affordance(f, xyz), torch.full_like(obj, -1.0, dtype=f.dtype))
        top = a.topk(4, dim=1).indices
        rows = torch.arange(2)[:, None]
        fk, pk = f[rows, top].reshape(-1, f.shape[-1]), xyz[rows, top].reshape(-1, 3)
        props = module.propose(fk, pk, 6, torch.Generator().manual_seed(7))
        c = module.critic(fk, pk, props).view(2, 4, 6).numpy()
        euler = module.action_space.decode(props).view(2, 4, 6, 3).numpy()
    for b in range(2):
        hits = grasp_hits(xyz[b].numpy(), top[b].numpy(), euler[b])
        assert (hits > 0).any()
        assert checked[b].item() == pytest.approx(float((c[b] * (hits == 0)).mean()), abs=1e-6)
        assert plain[b].item() == pytest.approx(float(c[b].mean()), abs=1e-6)
        assert checked[b] < plain[b]


def test_verification_executes_the_grasp_and_refutes_failed_successes(
    datasets, grasp_run, tmp_path, monkeypatch
):
    from preafford.learning import train as train_mod
    from preafford.learning.train import label_outcome, verify_push, verify_successes

    out, _ = grasp_run
    train_pregrasp(
        [datasets / "pre"], out / "module", tmp_path / "pre", tiny("push"), progress=False
    )
    labels = json.loads((tmp_path / "pre" / "relay_labels.json").read_text())["labels"]
    for r in labels[:4]:  # pretend the relay called these successful
        r["success"] = True
    cfg = RelayConfig(verify_successes=True, verify_points=512)
    writes = []
    verify_successes(
        [datasets / "pre"],
        out / "module",
        labels,
        cfg,
        workers=1,
        progress=False,
        on_rows=lambda rows: writes.append(len(rows)),
    )
    assert writes, "the labels are written (an interrupted verification resumes)"
    checked = [r for r in labels if "verified" in r]
    assert {r["index"] for r in labels if r["success"]} == {r["index"] for r in checked}
    store = TrialStore([datasets / "pre"])
    pos = {m["index"]: i for i, m in enumerate(store.meta)}
    job = train_mod._VerifyJob(
        (str(datasets / "pre"),), str(out / "module"), 512, cfg.verify_max_slip
    )
    for r in checked:  # the grasp really was executed in the simulator: same outcome again
        assert verify_push(job, pos[r["index"]]) == (r["index"], r["verified"])
        meta = store.meta[pos[r["index"]]]
        reward, success = label_outcome(meta, r, cfg)
        assert success == r["verified"]
        if not r["verified"] and meta["safe"]:
            assert reward == pytest.approx(-r["penalty"] * r["c2_before"])
    # Verified rows are not checked again.
    monkeypatch.setattr(train_mod, "verify_push", lambda *a: pytest.fail("re-verified"))
    verify_successes([datasets / "pre"], out / "module", labels, cfg, workers=1, progress=False)


def test_an_interrupted_relay_resumes_with_the_same_labels(
    datasets, grasp_run, tmp_path, monkeypatch
):
    from preafford.learning import train as train_mod

    out, _ = grasp_run
    monkeypatch.setattr(train_mod, "RELAY_BATCH", 4)
    monkeypatch.setattr(train_mod, "RELAY_SAVE_EVERY", 4)
    cfg = tiny("push")
    train_pregrasp([datasets / "pre"], out / "module", tmp_path / "whole", cfg, progress=False)
    whole = json.loads((tmp_path / "whole" / "relay_labels.json").read_text())["labels"]

    real = train_mod.graspability
    calls = {"n": 0}

    def flaky(*a, **k):
        calls["n"] += 1
        if calls["n"] == 5:  # the third batch's "before" observations
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(train_mod, "graspability", flaky)
    with pytest.raises(KeyboardInterrupt):
        train_pregrasp([datasets / "pre"], out / "module", tmp_path / "cut", cfg, progress=False)
    saved = json.loads((tmp_path / "cut" / "relay_labels.json").read_text())["labels"]
    assert [r["index"] for r in saved] == [r["index"] for r in whole[:8]]
    calls["n"] = -100  # no more interrupts: the resume labels only the last batch
    train_pregrasp([datasets / "pre"], out / "module", tmp_path / "cut", cfg, progress=False)
    assert calls["n"] == -100 + 2
    resumed = json.loads((tmp_path / "cut" / "relay_labels.json").read_text())["labels"]
    assert resumed == whole


def test_a_finished_run_on_other_data_is_not_resumed(datasets, grasp_run, tmp_path):
    import shutil

    out, _ = grasp_run
    shutil.copytree(out, tmp_path / "run")
    shutil.copytree(datasets / "grasp", tmp_path / "grown")
    collect(
        CollectConfig(kind="grasp", **DATA),
        tmp_path / "grown",
        4,
        workers=1,
        progress=False,
        start=24,
    )
    with pytest.raises(ValueError, match="holds a run on 24 trials, the data now has 28"):
        train_grasp([tmp_path / "grown"], tmp_path / "run", tiny("grasp"), progress=False)


def test_policy_from_trained_modules_plans_and_runs_every_setting(
    datasets, grasp_run, tmp_path, monkeypatch
):
    from preafford.geometry import make_object, make_scene
    from preafford.learning.checkpoint import load_module
    from preafford.policy import PolicyConfig
    from preafford.sim import Grasp, Push, place

    out, _ = grasp_run
    train_pregrasp(
        [datasets / "pre"], out / "module", tmp_path / "pre", tiny("push"), progress=False
    )
    policy = PreAffordPolicy(
        load_module(tmp_path / "pre" / "module", action="push"),
        load_module(out / "module", action="grasp"),
        PolicyConfig(n_points=512, max_steps=1),
    )
    policy.save(tmp_path / "policy")
    loaded = PreAffordPolicy.load(tmp_path / "policy", config=PolicyConfig(n_points=512))
    scene, obj = make_scene("edge", 1), make_object("tablet", 1)
    state = place(scene, obj, seed=1)
    obs = loaded.observe(scene, obj, state, seed=3)
    maps = loaded.affordance_maps(obs)
    assert maps.pregrasp.shape == maps.grasp.shape == (512,)
    assert np.all(maps.grasp[~obs.is_object] == 0) and np.all((maps.grasp >= 0) & (maps.grasp <= 1))
    plan = loaded.plan(obs)
    assert isinstance(plan.action, Push if plan.verdict == "pregrasp" else Grasp)
    assert plan.action.contact in {tuple(map(float, p)) for p in obs.points[obs.is_object]}
    assert plan.grasp_proposals == sorted(plan.grasp_proposals, key=lambda g: -g.score)
    for name in (s for s in SETTINGS if s != PIVOT_SETTING):  # no pivot module here
        run = policy.baseline(name).run(scene, obj, state, seed=0)
        assert run.steps, name
        pushes = sum(isinstance(s.action, Push) for s in run.steps)
        if name == "no_pregrasp":
            assert pushes == 0
        if name == "open_loop":
            assert pushes <= 1
        assert run.stop in STOP_REASONS and run.stop in STOP_TEXT, name
        assert (run.stop == "unsafe") == (run.final is None)
        for before, after in zip(run.steps, run.steps[1:], strict=False):
            if isinstance(before.action, Push):  # the next plan's c2_hat
                assert after.c2_before == before.c2_after
        assert run.steps[-1].c2_after is None
    # The paper's baselines (ii) and (iii) push once, as "Ours w/o closed-loop"; their
    # "_loop" variants push up to max_steps, as "Ours" (theta_g 1: never graspable).
    eager = policy.with_config(theta_g=1.0, max_steps=3, push_screen=False)
    for name in ("center_point", "center_point_loop", "random_direction_loop"):
        b = eager.baseline(name)
        assert b.name == name == b.with_config().name
        run = b.run(scene, obj, state, seed=0)
        pushes = sum(isinstance(s.action, Push) for s in run.steps)
        if name.endswith("_loop"):  # all three, unless a push ended the episode
            assert pushes == 3 or run.final is None, name
        else:
            assert pushes == 1, name
        assert run.stop == ("limit" if run.final is not None else "unsafe"), name
    with pytest.raises(ValueError, match="unknown setting 'centre'"):
        policy.baseline("centre")
    with pytest.raises(FileNotFoundError, match="no policy directory"):
        PreAffordPolicy.load(tmp_path / "missing")
    # min_push_gain: grasp when no push's C1 score reaches it (the pushes are still shown).
    never = loaded.with_config(theta_g=1.0)
    assert never.plan(obs).verdict == "pregrasp"
    best = never.plan(obs).push_proposals[0].score
    veto = never.with_config(min_push_gain=best + 1e-3).plan(obs)
    assert veto.verdict == "grasp" and isinstance(veto.action, Grasp)
    assert veto.reason == "no_gain" and never.plan(obs).reason == "pregrasp"
    assert loaded.with_config(theta_g=0.0).plan(obs).reason == "graspable"
    assert veto.push_proposals[0].score == best
    assert never.with_config(min_push_gain=best - 1e-3).plan(obs).verdict == "pregrasp"
    # centre_contact: the centre-point baseline's contact joins the top n1 points by A1.
    from preafford.policy import centre_point_index

    centre = centre_point_index(obs)
    plain = {p.point_index for p in never.plan(obs).push_proposals}
    both = {p.point_index for p in never.with_config(centre_contact=True).plan(obs).push_proposals}
    assert both == plain | {centre} and len(plain) == never.config.pregrasp_points
    centre_plan = never.baseline("center_point").plan(obs)
    assert {p.point_index for p in centre_plan.push_proposals} == {centre}
    # The random-direction baseline has no C1 score to veto with.
    rand = never.baseline("random_direction").with_config(min_push_gain=best + 1e-3)
    assert rand.plan(obs).verdict == "pregrasp"
    with pytest.raises(ValueError, match="min_push_gain must be a finite number"):
        PolicyConfig(min_push_gain=float("nan"))
    # Push screening: hazardous pushes are passed over (screened in the order given) and
    # moved last; the first clear one leads. 1.2 m towards the edge ends past it.
    from preafford.policy import ScoredPush

    c = tuple(map(float, obs.points[obs.is_object][0]))
    a = np.asarray(scene.feature("edge").approach)
    off, back = (
        ScoredPush(0, c, (1.2 * a[0], 1.2 * a[1]), 1.0),
        ScoredPush(0, c, (-0.05 * a[0], -0.05 * a[1]), 0.5),
    )
    assert loaded.screen_pushes(obs, [off, back]) == [back, off]
    assert (off.hazard, back.hazard) == ("falls", "")
    planned = never.plan(obs)
    chosen = planned.push_proposals[0]
    assert planned.action == chosen.action and chosen.hazard == ""
    unscreened = never.with_config(push_screen=False).plan(obs)
    assert all(p.hazard is None for p in unscreened.push_proposals)
    # With every push hazardous the object is grasped instead (the pushes still shown).
    import preafford.policy as policy_module

    monkeypatch.setattr(policy_module, "push_hazard", lambda *a, **k: "falls")
    blocked = never.plan(obs)
    assert blocked.verdict == "grasp" and blocked.action == blocked.best_grasp.action
    assert blocked.reason == "all_unsafe"
    assert blocked.push_proposals and all(p.hazard == "falls" for p in blocked.push_proposals)
    # wider_points: the top n1 points' pushes all hazardous, the next points by A1 are
    # tried before grasping; the centre-point baseline keeps its one contact point.
    maps = never.affordance_maps(obs)
    n1 = never.config.pregrasp_points
    ranked = never._top_object_points(maps.pregrasp, obs, n1 + 3)
    top = {tuple(map(float, obs.points[i])) for i in ranked[:n1]}
    monkeypatch.setattr(
        policy_module, "push_hazard", lambda pts, obj, c, d, **k: "falls" if tuple(c) in top else ""
    )
    assert never.plan(obs).reason == "all_unsafe"  # wider_points 0: grasp at once
    wide = never.with_config(wider_points=3).plan(obs)
    assert wide.verdict == "pregrasp" and wide.reason == "pregrasp"
    assert wide.push_proposals[0].point_index in ranked[n1:]
    assert wide.action == wide.push_proposals[0].action
    assert {p.point_index for p in wide.push_proposals} == set(ranked)
    monkeypatch.setattr(policy_module, "push_hazard", lambda *a, **k: "falls")
    assert never.with_config(wider_points=3).plan(obs).reason == "all_unsafe"
    centre = never.with_config(wider_points=3).baseline("center_point_loop").plan(obs)
    assert (
        centre.reason == "all_unsafe" and len({p.point_index for p in centre.push_proposals}) == 1
    )
    with pytest.raises(ValueError, match="wider_points must be >= 0"):
        PolicyConfig(wider_points=-1)
    # fallback_directions: with P1's pushes all hazardous, pushes in spread directions at
    # the top n1 points are scored by C1 and the best clear one is made. Here only spread
    # lengths pointing away from P1's best direction are clear.
    monkeypatch.undo()
    first = never.plan(obs).push_proposals[0]
    ahead = np.asarray(first.displacement) / np.linalg.norm(first.displacement)

    def spread_away(pts, obj, c, d, **k):
        spread_length = min(abs(np.linalg.norm(d) - r) for r in FALLBACK_LENGTHS) < 1e-6
        return "" if spread_length and np.dot(d, ahead) <= 0 else "jams"

    monkeypatch.setattr(policy_module, "push_hazard", spread_away)
    assert never.plan(obs).reason == "all_unsafe"  # fallback_directions 0: grasp at once
    spread = never.with_config(fallback_directions=8)
    planned = spread.plan(obs)
    chosen = planned.push_proposals[0]
    assert planned.verdict == "pregrasp" and chosen.hazard == ""
    assert np.dot(chosen.displacement, ahead) <= 0
    assert planned.action == chosen.action
    length = float(np.linalg.norm(chosen.displacement))
    assert min(abs(length - r) for r in FALLBACK_LENGTHS) < 1e-6
    # Its score is C1's for that push (score_pushes), the same as for P1's own proposals.
    again = spread.score_pushes(obs, [chosen.point_index], [[chosen.displacement]])
    assert again[0, 0] == pytest.approx(chosen.score, abs=1e-5)
    own = never.score_pushes(obs, [first.point_index], [[first.displacement]])
    assert own[0, 0] == pytest.approx(first.score, abs=1e-5)
    with pytest.raises(ValueError, match="fallback_directions must be >= 0"):
        PolicyConfig(fallback_directions=-2)


def test_examples_with_different_action_counts_batch_with_a_mask():
    from preafford.learning.train import Example, _rows

    def ex(k: int) -> Example:
        return Example(
            np.zeros((8, 3), np.float32),
            np.zeros((8, 3), np.float32),
            np.ones(8, bool),
            np.arange(k),
            np.full((k, 3), 0.5),
            np.ones(k),
            np.arange(k) % 2 == 0,
            ("tablet", 0),
        )

    contacts, actions, labels, ok, valid = _rows([ex(1), ex(3)], np.array([0, 1]))
    assert contacts.shape == (2, 3) and actions.shape == (2, 3, 3)
    assert valid.tolist() == [[True, False, False], [True, True, True]]
    assert ok.tolist() == [[True, False, False], [True, False, True]]
    assert labels[0, 1:].tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="differ in length"):
        Example(
            np.zeros((8, 3)),
            np.zeros((8, 3)),
            np.ones(8, bool),
            [0, 1],
            [[0, 0, 0]] * 2,
            [1.0],
            [True, False],
            ("tablet", 0),
        )


def test_a_canonical_frame_policy_is_equivariant_to_turning_the_scene():
    """Turn the observed cloud about the vertical by a: the canonical frame sees the same
    input, so the world actions proposed at the same point turn by a too."""
    from dataclasses import replace

    from preafford.geometry import make_object, make_scene
    from preafford.learning.networks import Module, euler_to_matrix
    from preafford.policy import PolicyConfig
    from preafford.sim import observe, place
    from preafford.sim.camera import CameraConfig, network_frame

    torch.manual_seed(0)
    modules = [
        Module(ModuleConfig(action=a, backbone=TINY, frame="canonical")) for a in ("push", "grasp")
    ]
    policy = PreAffordPolicy(*modules, PolicyConfig(n_points=512))
    scene, obj = make_scene("edge", 2), make_object("tablet", 2)
    obs = observe(scene, obj, place(scene, obj, seed=2), seed=5, config=CameraConfig(n_points=512))
    a = 1.1
    rz = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
    o = network_frame(obs)
    turned = replace(
        obs,
        points=((obs.points - o) @ rz.T + o).astype(np.float32),
        normals=(obs.normals @ rz.T).astype(np.float32),
    )
    idx = np.flatnonzero(obs.is_object)[:3]
    pushes = zip(
        policy.push_proposals_at(obs, idx), policy.push_proposals_at(turned, idx), strict=True
    )
    for p, q in pushes:
        assert q.point_index == p.point_index and q.score == pytest.approx(p.score, abs=1e-4)
        assert np.allclose(q.displacement, rz[:2, :2] @ np.asarray(p.displacement), atol=1e-4)
    grasps = zip(
        policy.grasp_proposals_at(obs, idx), policy.grasp_proposals_at(turned, idx), strict=True
    )
    for p, q in grasps:
        r_p = euler_to_matrix(torch.tensor(p.euler)).numpy()
        r_q = euler_to_matrix(torch.tensor(q.euler)).numpy()
        assert np.allclose(r_q, rz @ r_p, atol=1e-3)


def test_grasp_proposals_that_sweep_through_observed_points_score_zero():
    from preafford.geometry import make_object, make_scene
    from preafford.learning.networks import Module
    from preafford.policy import PolicyConfig
    from preafford.sim import observe, place
    from preafford.sim.camera import CameraConfig
    from preafford.sim.screen import grasp_hits

    torch.manual_seed(1)
    mods = [Module(ModuleConfig(action=a, backbone=TINY)) for a in ("push", "grasp")]
    scene, obj = make_scene("edge", 3), make_object("tablet", 3)
    obs = observe(scene, obj, place(scene, obj, seed=3), seed=1, config=CameraConfig(n_points=512))
    idx = np.flatnonzero(obs.is_object)[:8]
    on = PreAffordPolicy(*mods, PolicyConfig(n_points=512)).grasp_proposals_at(obs, idx)
    off = PreAffordPolicy(*mods, PolicyConfig(n_points=512, collision_check=False))
    raw = {(g.point_index, g.euler): g.score for g in off.grasp_proposals_at(obs, idx)}
    hits = [
        grasp_hits(obs.points, np.array([g.point_index]), np.array([[g.euler]]))[0, 0] for g in on
    ]
    # A flat tablet on the table: most random grasps put a finger into the table.
    assert sum(h > 0 for h in hits) > len(hits) // 2
    for g, h in zip(on, hits, strict=True):
        assert g.score == (0.0 if h > 0 else pytest.approx(raw[(g.point_index, g.euler)]))


def test_the_solid_check_zeroes_the_grasps_the_scene_check_flags():
    """PolicyConfig.solid_check: a proposal scores 0 exactly where grasp_hits with the
    scene (the dive, the height field) finds hits, on top of the plain check."""
    from preafford.sim.screen import grasp_hits

    policy, obs = _tablet_policy("wall", solid_check=True)
    plain = policy.with_config(solid_check=False)
    idx = np.flatnonzero(obs.is_object)[:8]
    raw = {
        (g.point_index, g.euler): g.score
        for g in plain.with_config(collision_check=False).grasp_proposals_at(obs, idx)
    }
    on, off = policy.grasp_proposals_at(obs, idx), plain.grasp_proposals_at(obs, idx)
    assert [(g.point_index, g.euler) for g in on] != [] and len(on) == len(off)
    hits = [
        grasp_hits(obs.points, [g.point_index], np.array([[g.euler]]), is_object=obs.is_object)
        for g in on
    ]
    for g, h in zip(on, hits, strict=True):
        assert g.score == (0.0 if h[0, 0] > 0 else pytest.approx(raw[(g.point_index, g.euler)]))
    # It only adds to the plain check's zeros, and here it adds some.
    zero_on = {(g.point_index, g.euler) for g in on if g.score == 0.0}
    zero_off = {(g.point_index, g.euler) for g in off if g.score == 0.0}
    assert zero_off < zero_on


def _tablet_policy(scene: str = "edge", **config):
    """A policy of untrained TINY modules and one observation of a tablet in ``scene``
    (at the edge by default)."""
    from preafford.geometry import make_object, make_scene
    from preafford.learning.networks import Module
    from preafford.policy import PolicyConfig
    from preafford.sim import observe, place
    from preafford.sim.camera import CameraConfig

    torch.manual_seed(1)
    mods = [Module(ModuleConfig(action=a, backbone=TINY)) for a in ("push", "grasp")]
    scene, obj = make_scene(scene, 3), make_object("tablet", 3)
    obs = observe(scene, obj, place(scene, obj, seed=3), seed=1, config=CameraConfig(n_points=512))
    return PreAffordPolicy(*mods, PolicyConfig(n_points=512, **config)), obs


def test_scoring_given_grasps_reproduces_the_proposals_scores():
    policy, obs = _tablet_policy()
    idx = np.flatnonzero(obs.is_object)[:8]
    props = policy.grasp_proposals_at(obs, idx)
    scores = policy.score_grasps(
        obs, [g.point_index for g in props], np.array([[g.euler] for g in props])
    )
    assert scores.shape == (len(props), 1)
    assert np.allclose(scores[:, 0], [g.score for g in props], atol=1e-4)
    assert (scores == 0).any()  # the collision check zeroes some, as for the proposals


def test_projected_grasp_proposals_score_the_grasp_that_is_executed():
    """The shipped P2's raw tensors are not rotations and C2 scores them unlike the grasps
    executed; with PolicyConfig.project_grasps a proposal's score is its grasp's."""
    from preafford.geometry import make_object, make_scene
    from preafford.sim import place

    base = PreAffordPolicy.load().with_config(collision_check=False)
    scene, obj = make_scene("edge", 3), make_object("tablet", 3)
    obs = base.observe(scene, obj, place(scene, obj, seed=3), seed=1)
    idx = np.flatnonzero(obs.is_object)[::97][:8]
    gap = {}
    for on in (False, True):
        policy = base.with_config(project_grasps=on)
        props = policy.grasp_proposals_at(obs, idx)
        euler = np.array([[g.euler] for g in props])
        again = policy.score_grasps(obs, [g.point_index for g in props], euler)[:, 0]
        gap[on] = float(np.abs(again - [g.score for g in props]).max())
    assert gap[True] < 1e-4
    assert gap[False] > 0.05


def test_the_grasp_choice_prefers_a_score_that_survives_tilts(monkeypatch):
    from preafford.learning.networks import euler_to_matrix, rotation_angle
    from preafford.policy import ScoredGrasp

    policy, obs = _tablet_policy(grasp_choice_candidates=3, grasp_choice_tilt=0.2)
    spike = ScoredGrasp(0, (0.0, 0.0, 0.0), (0.1, 0.2, 0.3), 0.9)
    broad = ScoredGrasp(1, (0.0, 0.0, 0.0), (3.0, -0.4, 1.0), 0.8)
    worse = ScoredGrasp(2, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.7)
    beyond = ScoredGrasp(3, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.6)  # not a candidate
    seen = {}

    def tilted_scores(obs_, points, euler):
        seen["points"], seen["euler"] = list(points), np.asarray(euler)
        return np.array([[0.1] * 6, [0.8] * 6, [0.5] * 6, [1.0] * 6])[: len(points)]

    monkeypatch.setattr(policy, "score_grasps", tilted_scores)
    assert policy.choose_grasp(obs, [spike, broad, worse, beyond]) is broad
    assert seen["points"] == [0, 1, 2]
    # Six tilts per candidate, each the candidate turned by the tilt about one of the
    # gripper's own axes (R R_axis: the same angle, and an axis fixed in the gripper).
    for g, tilts in zip((spike, broad, worse), seen["euler"], strict=True):
        base = euler_to_matrix(torch.tensor(g.euler, dtype=torch.float64))
        turned = euler_to_matrix(torch.tensor(tilts, dtype=torch.float64))
        assert np.allclose(rotation_angle(base.expand(6, 3, 3), turned).numpy(), 0.2)
        local = (base.T @ turned).numpy()  # the tilt in the gripper's frame
        kept = [int(np.argmax(np.abs(np.diag(r)) > 1 - 1e-9)) for r in local]
        assert sorted(kept) == [0, 0, 1, 1, 2, 2]
    # Equal robustness: the higher C2 wins; one candidate: the paper's best by C2.
    monkeypatch.setattr(policy, "score_grasps", lambda *a: np.full((3, 6), 0.5))
    assert policy.choose_grasp(obs, [spike, broad, worse]) is spike
    one = policy.with_config(grasp_choice_candidates=1)
    assert one.choose_grasp(obs, [worse, spike]) is worse


def test_the_grasp_choice_settings_are_checked():
    from preafford.policy import PolicyConfig

    for bad in (0.0, -0.1, float("nan"), 1.0):
        with pytest.raises(ValueError, match="grasp_choice_tilt must be an angle in radians"):
            PolicyConfig(grasp_choice_tilt=bad)
    with pytest.raises(ValueError, match="grasp_choice_candidates must be >= 1"):
        PolicyConfig(grasp_choice_candidates=0)


def test_on_policy_grasp_trials_execute_the_modules_best_proposals(
    grasp_run, tmp_path, monkeypatch
):
    from preafford.learning import collect as collect_mod
    from preafford.learning.collect import cached_object, cached_scene
    from preafford.learning.dataset import TrialStore, stats
    from preafford.sim import Grasp, ObjectState, grasp

    out, _ = grasp_run
    seen = []
    real = collect_mod.proposal_grasps

    def spy(model, obs, k):
        seen.append(real(model, obs, k))
        return seen[-1]

    monkeypatch.setattr(collect_mod, "proposal_grasps", spy)
    cfg = CollectConfig(kind="grasp", proposal_model=str(out / "module"), proposal_grasps=3, **DATA)
    collect(cfg, tmp_path / "on", 4, start=24, workers=1, progress=False)
    store = TrialStore(tmp_path / "on")
    assert len(store) == 4 and len(seen) == 4
    by_index = sorted(store.meta, key=lambda m: m["index"])
    for m, proposed in zip(by_index, seen, strict=True):
        samplers = [g["sampler"] for g in m["grasps"]]
        assert samplers[:3] == ["proposal"] * 3 and "proposal" not in samplers[3:]
        assert len(m["grasps"]) == cfg.grasps_per_state
        # The module's best proposals at distinct points, best first, as stored.
        assert [g["contact_index"] for g in m["grasps"][:3]] == [i for i, _, _ in proposed]
        assert [tuple(g["euler"]) for g in m["grasps"][:3]] == [g.euler for _, g, _ in proposed]
        scores = [g["score"] for g in m["grasps"][:3]]
        assert scores == sorted(scores, reverse=True) and all(0 <= s <= 1 for s in scores)
        assert len({g["contact_index"] for g in m["grasps"][:3]}) == 3
    # The labels are the simulator's outcomes of exactly those grasps.
    m = store.meta[0]
    a = store.arrays(0, ["state"])
    state = ObjectState(tuple(a["state"][:3]), tuple(a["state"][3:]))
    scene = cached_scene(m["scene"], m["scene_seed"])
    obj = cached_object(m["category"], m["shape"])
    g0 = m["grasps"][0]
    assert (
        grasp(scene, obj, state, Grasp(tuple(g0["contact"]), tuple(g0["euler"]))).success
        == (g0["success"])
    )
    assert stats([tmp_path / "on"])["by_sampler"]["proposal"]["actions"] == 12
    # A fine-tune starts from the given module's weights.
    init = str(out / "module")
    ft = train_grasp(
        [tmp_path / "on"], tmp_path / "ft", replace_steps(tiny("grasp", init=init)), False
    )
    assert ft["config"]["init"] == init
    with pytest.raises(ValueError, match="names no module|No such|not found|proposal model"):
        collect(
            CollectConfig(kind="grasp", proposal_model=str(tmp_path / "none"), **DATA),
            tmp_path / "bad",
            1,
            workers=1,
            progress=False,
        )
    with pytest.raises(ValueError, match="proposal_grasps"):
        CollectConfig(kind="grasp", proposal_model=init, proposal_grasps=9)
    with pytest.raises(ValueError, match="prior_pushes must be >= 0"):
        CollectConfig(kind="pregrasp", proposal_model=init, prior_pushes=-1)
    with pytest.raises(ValueError, match="explore_share must be in"):
        CollectConfig(kind="pregrasp", explore_share=1.5)


def test_on_policy_pregrasp_trials_execute_the_policys_screened_pushes(monkeypatch):
    from preafford.learning import collect as collect_mod
    from preafford.learning.collect import policy_push, run_trial
    from preafford.policy import DEFAULT_MODEL
    from preafford.sim.screen import push_hazard

    calls = []
    real = collect_mod.policy_push

    def spy(policy, obs, explore, rng):
        calls.append((explore, real(policy, obs, explore, rng), obs))
        return calls[-1][1]

    monkeypatch.setattr(collect_mod, "policy_push", spy)
    cfg = CollectConfig(
        kind="pregrasp",
        proposal_model=str(DEFAULT_MODEL),
        prior_pushes=2,
        **{**DATA, "n_points": 1024},  # the shipped backbone samples 512 points first
    )
    samplers = set()
    for i in range(5):
        calls.clear()
        m = run_trial(cfg, i).meta
        assert m["valid"], m["error"]
        assert 0 <= m["prior_pushes"] <= 2 and len(calls) >= m["prior_pushes"] + 1
        explore, chosen, obs = calls[-1]  # the recorded push's call
        samplers.add(m["sampler"])
        if chosen is None:  # the screen passed none: the mixture's push
            assert m["sampler"] == "mixture" and m["score"] is None
            continue
        assert m["sampler"] == ("explore" if explore else "policy")
        assert chosen.hazard == "" and m["score"] == pytest.approx(chosen.score)
        assert m["contact"] == list(chosen.contact)
        assert m["displacement"] == list(chosen.displacement)
        assert m["contact_index"] == chosen.point_index and obs.is_object[chosen.point_index]
    assert samplers & {"policy", "explore"}
    # Deterministic like every trial: the policy's proposals are seeded by the observation.
    assert run_trial(cfg, 3).meta == run_trial(cfg, 3).meta
    # Not exploring, the push is the best by C1 that the screen finds clear.
    policy = collect_mod._proposal_policy(str(DEFAULT_MODEL), True)
    explore, chosen, obs = next(c for c in calls if c[1] is not None)
    best = policy_push(policy, obs, False, np.random.default_rng(0))
    ranked = policy.choose_pushes(obs, policy.affordance_maps(obs))
    clear = [
        p for p in ranked if not push_hazard(obs.points, obs.is_object, p.contact, p.displacement)
    ]
    assert best.action == clear[0].action and best.score == max(p.score for p in clear)


def test_loop_state_grasp_trials_grasp_where_the_policys_closed_loop_stops(monkeypatch, tmp_path):
    from preafford.learning import collect as collect_mod
    from preafford.learning.collect import cached_object, cached_scene, run_trial
    from preafford.policy import DEFAULT_MODEL
    from preafford.sim import Grasp, ObjectState, grasp

    seen = []
    real = collect_mod.loop_grasps

    def spy(policy, obs, k):
        seen.append((real(policy, obs, k), obs))
        return seen[-1][0]

    monkeypatch.setattr(collect_mod, "loop_grasps", spy)
    cfg = CollectConfig(
        kind="grasp",
        loop_policy=str(DEFAULT_MODEL),
        loop_pushes=3,
        proposal_grasps=3,
        categories=("tablet", "keyboard", "bottle"),
        **{**DATA, "n_points": 1024},  # the shipped backbone samples 512 points first
    )
    policy = collect_mod._proposal_policy(str(DEFAULT_MODEL), True)
    theta = policy.config.theta_g
    stops = set()
    for i in range(7):
        seen.clear()
        trial = run_trial(cfg, i)
        m = trial.meta
        assert m["valid"], m["error"]
        assert 0 <= m["loop_pushes"] <= m["loop_budget"] <= 3
        assert len(m["loop_c2"]) == m["loop_pushes"] + 1 and m["pushed"] == (m["loop_pushes"] > 0)
        # Every plan before the last chose a push; the last one says why the loop stopped.
        assert all(c < theta for c in m["loop_c2"][:-1])
        stops.add(m["loop_stop"])
        if m["loop_stop"] == "graspable":
            assert m["loop_c2"][-1] >= theta
        elif m["loop_stop"] == "drawn":
            assert m["loop_pushes"] == m["loop_budget"] and m["loop_c2"][-1] < theta
        else:
            assert m["loop_stop"] in {"all_unsafe", "no_gain", "unsafe"}
        ((drawn, obs),) = seen
        samplers = [g["sampler"] for g in m["grasps"]]
        assert len(samplers) == cfg.grasps_per_state
        assert samplers[: len(drawn)] == ["choice"] + ["proposal"] * (len(drawn) - 1)
        assert "choice" not in samplers[len(drawn) :] and "proposal" not in samplers[len(drawn) :]
        # The first grasp is the one the closed loop would execute on this observation.
        props = policy.grasp_proposals(obs)
        chosen = policy.choose_grasp(obs, props)
        assert m["grasps"][0]["contact_index"] == chosen.point_index
        assert tuple(m["grasps"][0]["euler"]) == chosen.euler
        assert len({g["contact_index"] for g in m["grasps"][: len(drawn)]}) == len(drawn)
        # Its label is the simulator's outcome of that grasp from the stored state.
        a = trial.arrays["state"]
        state = ObjectState(tuple(a[:3]), tuple(a[3:]))
        g0 = m["grasps"][0]
        scene = cached_scene(m["scene"], m["scene_seed"])
        obj = cached_object(m["category"], m["shape"])
        assert (
            grasp(scene, obj, state, Grasp(tuple(g0["contact"]), tuple(g0["euler"]))).success
            == (g0["success"])
        )
    assert stops - {"drawn"}, "no trial reached a stop of the policy's own"
    assert run_trial(cfg, 2).meta == run_trial(cfg, 2).meta
    with pytest.raises(ValueError, match="loop_policy is for grasp trials"):
        CollectConfig(kind="pregrasp", loop_policy=str(DEFAULT_MODEL))
    with pytest.raises(ValueError, match="exclude each other"):
        CollectConfig(kind="grasp", loop_policy=str(DEFAULT_MODEL), proposal_model="x")
    with pytest.raises(ValueError, match="loop_pushes must be >= 0"):
        CollectConfig(kind="grasp", loop_policy=str(DEFAULT_MODEL), loop_pushes=-1)
    with pytest.raises(ValueError, match="proposal model"):
        bad = CollectConfig(kind="grasp", loop_policy=str(tmp_path / "none"), **DATA)
        collect(bad, tmp_path / "bad", 1, workers=1, progress=False)


def test_push_stats_count_pushes_by_sampler(tmp_path):
    from preafford.learning.dataset import stats

    collect(CollectConfig(kind="pregrasp", **DATA), tmp_path / "pre", 3, workers=1, progress=False)
    row = stats([tmp_path / "pre"])["by_sampler"]["mixture"]
    assert row["actions"] == 3 and 0 <= row["safe"] <= 3


def replace_steps(cfg: TrainConfig) -> TrainConfig:
    from dataclasses import replace

    return replace(cfg, critic_steps=0, proposal_steps=0, affordance_steps=0)


def test_a_fine_tune_keeps_the_initial_weights_and_refuses_another_layout(grasp_run, tmp_path):
    from preafford.learning.checkpoint import load_module

    out, _ = grasp_run
    start = load_module(out / "module", action="grasp")
    cfg = replace_steps(tiny("grasp", init=str(out / "module")))
    data = [p for p in json.loads((out / "metrics.json").read_text())["data"]]
    train_grasp(data, tmp_path / "ft", cfg, progress=False)
    after = load_module(tmp_path / "ft" / "module", action="grasp")
    for k, v in start.state_dict().items():
        assert torch.equal(v, after.state_dict()[k]), k
    other = TrainConfig(
        module=ModuleConfig(action="grasp", backbone=TINY, hidden=32),
        critic_steps=0,
        affordance_steps=0,
        init=str(out / "module"),
    )
    with pytest.raises(ValueError, match="start from a module of this layout"):
        train_grasp(data, tmp_path / "ft2", other, progress=False)


def test_a_grasp_only_policy_scores_grasps_and_refuses_pushes(grasp_run):
    from preafford.geometry import make_object, make_scene
    from preafford.learning.checkpoint import load_module
    from preafford.policy import PolicyConfig
    from preafford.sim import place

    out, _ = grasp_run
    policy = PreAffordPolicy(
        None, load_module(out / "module", action="grasp"), PolicyConfig(n_points=512)
    )
    scene, obj = make_scene("edge", 1), make_object("tablet", 1)
    obs = policy.observe(scene, obj, place(scene, obj, seed=1), seed=3)
    maps = policy.affordance_maps(obs)
    assert np.all(maps.pregrasp == 0) and maps.grasp[obs.is_object].max() > 0
    assert 0.0 <= policy.graspability(obs) <= 1.0
    with pytest.raises(ValueError, match="no pre-grasp module"):
        policy.push_proposals_at(obs, [int(np.flatnonzero(obs.is_object)[0])])


def test_value_critic_batches_draw_successes_at_the_target_share():
    from preafford.learning.train import balanced_draw

    has = np.zeros(1000, bool)
    has[:50] = True  # 5 % successful pushes, as relay labels give
    p = balanced_draw(has, 0.25, "value")
    assert p.sum() == pytest.approx(1.0)
    draws = np.random.default_rng(0).choice(1000, 20000, p=p)
    assert has[draws].mean() == pytest.approx(0.25, abs=0.01)
    assert len(np.unique(draws[~has[draws]])) > 900  # failures are all still drawn
    # The grasp critic is balanced by its BCE class weight; enough successes: uniform.
    assert balanced_draw(has, 0.25, "probability") is None
    assert balanced_draw(np.arange(100) < 40, 0.25, "value") is None
    assert balanced_draw(np.zeros(10, bool), 0.25, "value") is None


def test_pivot_trials_train_a_pivot_module_with_the_relay(grasp_run, tmp_path):
    """The wall pivot (an extension) is learned like the push: its trials store the
    observation before and after one pivot, the relay labels them, and a Module with the
    pivot action space trains on them; a push module refuses pivot data."""
    from preafford.learning.checkpoint import load_module
    from preafford.learning.collect import run_trial

    cfg = CollectConfig(kind="pivot", feature_share=0.5, **DATA)
    a, b = run_trial(cfg, 2), run_trial(cfg, 2)
    assert a.meta == b.meta and a.meta["valid"], a.meta.get("error")
    assert np.linalg.norm(a.meta["direction"]) == pytest.approx(1.0)
    assert a.arrays["before_points"].shape == (256, 3) and "state_after" in a.arrays
    # The pressed point lies on the line through the observed point, at most as high.
    seen = a.arrays["before_points"][a.meta["contact_index"]] + a.arrays["before_origin"]
    assert a.meta["contact"][:2] == pytest.approx(seen[:2].tolist(), abs=1e-3)
    assert a.meta["contact"][2] <= seen[2] + 1e-3
    collect(cfg, tmp_path / "piv", 8, workers=1, progress=False)
    metas = TrialStore(tmp_path / "piv").meta
    # Scripted contacts (the oracle's end-face point) always aim at the feature.
    assert {m["sampler"] for m in metas} == {"scripted", "mixture"}
    assert all(m["preset_direction"] for m in metas if m["sampler"] == "scripted")
    out, _ = grasp_run
    summary = train_pregrasp(
        [tmp_path / "piv"], out / "module", tmp_path / "run", tiny("pivot"), progress=False
    )
    labels = json.loads((tmp_path / "run" / "relay_labels.json").read_text())["labels"]
    assert len(labels) == 8 and "critic_l1" in summary["metrics"]
    module = load_module(tmp_path / "run" / "module", action="pivot")
    assert module.config.action == "pivot"
    with pytest.raises(ValueError, match="hold pivot trials, which a 'push' module"):
        train_pregrasp(
            [tmp_path / "piv"], out / "module", tmp_path / "run2", tiny("push"), progress=False
        )


def test_a_policy_with_a_pivot_module_pivots_when_c3_predicts_more_than_c1(
    grasp_run, tmp_path, monkeypatch
):
    from preafford.geometry import make_object, make_scene
    from preafford.learning.checkpoint import load_module
    from preafford.learning.networks import Module
    from preafford.policy import PolicyConfig
    from preafford.sim import Pivot, PivotOutcome, Push, place
    from preafford.sim.sampling import observed_pivot_point

    out, _ = grasp_run
    torch.manual_seed(0)
    piv = Module(ModuleConfig(action="pivot", backbone=TINY))
    policy = PreAffordPolicy(
        Module(ModuleConfig(action="push", backbone=TINY)),
        load_module(out / "module", action="grasp"),
        PolicyConfig(n_points=512, theta_g=1.0, max_steps=1, push_screen=False),
        pivot_module=piv,
    )
    scene, obj = make_scene("wall", 1), make_object("tablet", 1)
    state = place(scene, obj, seed=1, near="wall")
    obs = policy.observe(scene, obj, state, seed=3)
    maps = policy.affordance_maps(obs)
    assert maps.pivot.shape == (512,) and np.all(maps.pivot[~obs.is_object] == 0)
    # Off (the paper's push alone, the default): no pivot is proposed.
    assert policy.plan(obs).pivot_proposals == []
    assert policy.config.pivot_rule == "fallback"  # the default: see README, Evaluation
    on = policy.baseline(PIVOT_SETTING).with_config(pivot_rule="compete")
    assert on.config.pivot and not on.baseline("preafford").config.pivot
    monkeypatch.setattr(piv, "critic", lambda f, p, a: torch.full(a.shape[:-1], 10.0))
    plan = on.plan(obs)
    n = on.config.pregrasp_points * on.config.pregrasp_proposals
    assert len(plan.pivot_proposals) == n and isinstance(plan.action, Pivot)
    best = plan.pivot_proposals[0]
    assert plan.action == best.action
    assert best.contact == observed_pivot_point(obs.points, obs.is_object, best.point_index)
    assert np.linalg.norm(best.direction) == pytest.approx(1.0)
    run = on.run(scene, obj, state, seed=0)
    assert isinstance(run.steps[0].action, Pivot)
    assert isinstance(run.steps[0].outcome, PivotOutcome) and run.pregrasped
    # A push that C1 rates higher than every pivot is pushed instead.
    monkeypatch.setattr(piv, "critic", lambda f, p, a: torch.full(a.shape[:-1], -10.0))
    on._cache = None
    assert isinstance(on.plan(obs).action, Push)
    # "fallback": the pivot (C3 high again) is only considered when no push is clear.
    import preafford.policy as policy_module

    monkeypatch.setattr(piv, "critic", lambda f, p, a: torch.full(a.shape[:-1], 10.0))
    fallback = on.with_config(pivot_rule="fallback")
    plan = fallback.plan(obs)
    assert isinstance(plan.action, Push) and plan.pivot_proposals == []
    screened = fallback.with_config(push_screen=True)
    monkeypatch.setattr(policy_module, "push_hazard", lambda *a, **k: "falls")
    monkeypatch.setattr(policy_module, "pivot_hazard", lambda *a, **k: "")
    plan = screened.plan(obs)
    assert isinstance(plan.action, Pivot) and plan.reason == "pregrasp"
    assert plan.pivot_proposals[0].hazard == ""
    # Pivots are screened too: with none clear the object is grasped.
    monkeypatch.setattr(policy_module, "pivot_hazard", lambda *a, **k: "start_collides")
    plan = screened.plan(obs)
    assert plan.verdict == "grasp" and plan.reason == "all_unsafe"
    assert all(p.hazard == "start_collides" for p in plan.pivot_proposals)
    with pytest.raises(ValueError, match="pivot_rule must be one of"):
        PolicyConfig(pivot_rule="sometimes")
    # Saved and loaded with the policy directory.
    policy.save(tmp_path / "pol")
    back = PreAffordPolicy.load(tmp_path / "pol")
    assert back.pivot_module is not None and back.pivot_module.config.action == "pivot"
    with pytest.raises(ValueError, match="pivot module must have the pivot action space"):
        PreAffordPolicy(policy.pregrasp, policy.grasp_module, pivot_module=policy.pregrasp)


def test_a_verification_that_kills_its_process_counts_as_not_verified(datasets, monkeypatch):
    from pathlib import Path

    from preafford.learning import collect as collect_mod
    from preafford.learning.collect import _crashed
    from preafford.learning.train import verify_successes

    store = TrialStore([datasets / "pre"])
    labels = [{"index": m["index"], "success": True} for m in store.meta[:3]]

    def pool(job, positions, workers, fn):  # the first check crashed its process twice
        yield _crashed(positions[0])
        for p in positions[1:]:
            yield int(store.meta[p]["index"]), True

    monkeypatch.setattr(collect_mod, "_local_results", pool)
    relay = RelayConfig(verify_successes=True)
    verify_successes([datasets / "pre"], Path("unused"), labels, relay, 2, progress=False)
    assert [r["verified"] for r in labels] == [False, True, True]


def test_the_closed_loop_executes_at_most_max_push_step_of_the_chosen_push():
    from preafford.geometry import make_object, make_scene
    from preafford.policy import PolicyConfig
    from preafford.sim import Push, place

    for bad in (0.0, -0.05, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="max_push_step must be a length in metres > 0"):
            PolicyConfig(max_push_step=bad)
    # Never graspable, so it pushes; unscreened, so both plans rank the same pushes (the
    # screen judges the cut push, which may be clear where the whole one is not).
    shipped = PreAffordPolicy.load().with_config(theta_g=1.0, push_screen=False)
    scene, obj = make_scene("edge", 2), make_object("tablet", 2)
    obs = shipped.observe(scene, obj, place(scene, obj, seed=2), seed=5)
    whole = shipped.plan(obs)
    assert isinstance(whole.action, Push)
    full = float(np.hypot(*whole.action.displacement))
    step = full / 3
    stepped = shipped.with_config(max_push_step=step).plan(obs)
    # The same proposals, ranked by C1 on the whole push; each cut to the step.
    assert [p.score for p in stepped.push_proposals] == [p.score for p in whole.push_proposals]
    for p in stepped.push_proposals:
        assert float(np.hypot(*p.displacement)) <= step + 1e-9
    d0, d1 = np.array(whole.action.displacement), np.array(stepped.action.displacement)
    assert np.allclose(d1, d0 * step / full) and stepped.action.contact == whole.action.contact
    # One-push settings push whole.
    once = shipped.with_config(max_push_step=step).baseline("open_loop").plan(obs)
    assert np.allclose(once.action.displacement, d0)


def test_the_loop_plans_on_the_first_view_that_reaches_theta_g_else_the_best_one():
    from types import SimpleNamespace

    from preafford.policy import PolicyConfig

    with pytest.raises(ValueError, match="views must be >= 1"):
        PolicyConfig(views=0)
    # The grasp check (verify_views) is tested on its own below.
    policy = PreAffordPolicy.load().with_config(views=3, theta_g=0.5, verify_views=0)
    seeds: list[int] = []
    scores: list[float] = []
    policy.observe = lambda scene, obj, state, seed: seeds.append(seed) or seed
    policy.necessity_check = lambda obs: SimpleNamespace(c2_hat=scores.pop(0), obs=obs)
    policy.plan_checked = lambda check: check
    for c2, want, looked in (
        ([0.1, 0.4, 0.2], 0.4, 3),  # none reaches theta_g: the highest
        ([0.1, 0.7, 0.9], 0.7, 2),  # the first that reaches it; the third is not looked at
        ([0.6, 0.9, 0.9], 0.6, 1),
    ):
        seeds.clear()
        scores[:] = c2
        obs, plan = policy.observe_and_plan(None, None, None, 42)
        assert plan.c2_hat == want and plan.obs == obs
        assert len(seeds) == looked and seeds[0] == 42 and len(set(seeds)) == looked
    one = policy.with_config(views=1)  # one view, its seed unchanged
    seeds.clear()
    scores[:] = [0.1]
    one.observe = policy.observe
    one.necessity_check, one.plan_checked = policy.necessity_check, policy.plan_checked
    assert one.observe_and_plan(None, None, None, 42)[0] == 42 and seeds == [42]


def test_the_loop_plans_pushes_on_the_chosen_view_alone_as_plan_does_on_it():
    # observe_and_plan runs only the necessity check on every view; its plan must be the
    # one plan() makes on the view it chose, in every setting (the baselines plan apart).
    from preafford.geometry import make_object, make_scene
    from preafford.policy import derived_seed
    from preafford.sim import place

    shipped = PreAffordPolicy.load().with_config(views=3, verify_views=0)
    scene, obj = make_scene("edge", 2), make_object("tablet", 2)
    state = place(scene, obj, seed=2)  # lying flat in the open: no view reaches theta_g
    for setting in ("preafford", "no_pregrasp", "random_direction", "center_point"):
        policy = shipped.baseline(setting)
        seeds = (5, derived_seed(5, 1), derived_seed(5, 2))  # observe_and_plan's at seed 5
        views = [policy.observe(scene, obj, state, s) for s in seeds]
        plans = [policy.plan(v) for v in views]
        assert max(p.c2_hat for p in plans) < policy.config.theta_g, "pick a hard state"
        best = int(np.argmax([p.c2_hat for p in plans]))
        obs, plan = policy.observe_and_plan(scene, obj, state, 5)
        assert obs.seed == views[best].seed
        want = plans[best]
        assert (plan.verdict, plan.reason, plan.action) == (want.verdict, want.reason, want.action)
        assert plan.c2_hat == want.c2_hat and plan.best_grasp == want.best_grasp
        for got, exp in (
            (plan.push_proposals, want.push_proposals),
            (plan.grasp_proposals, want.grasp_proposals),
        ):
            # Equal field by field, NaN alike (the random direction has no C1 score).
            assert [repr(g) for g in got] == [repr(g) for g in exp]


def test_a_grasp_decision_is_checked_from_fresh_views_and_rejected_below_verify_score():
    from preafford.geometry import make_object, make_scene
    from preafford.policy import PolicyConfig
    from preafford.sim import place

    for bad, message in (
        ({"verify_views": -1}, "verify_views must be >= 0"),
        ({"verify_score": 1.5}, r"verify_score must be a C2 score in \[0, 1\]"),
    ):
        with pytest.raises(ValueError, match=message):
            PolicyConfig(**bad)
    scene, obj = make_scene("edge", 0), make_object("tablet", 0)
    state = place(scene, obj, seed=2)
    # theta_g 0: every view is "graspable", so only the check can make the loop push.
    base = PreAffordPolicy.load().with_config(views=1, theta_g=0.0, verify_views=2)
    obs, kept = base.with_config(verify_score=0.0).observe_and_plan(scene, obj, state, 9)
    assert kept.verdict == "grasp" and kept.reason == "graspable" and not kept.rejected
    assert len(kept.verification) == 2
    seen = [s for s in kept.verification if np.isfinite(s)]
    assert seen and all(0.0 <= s <= 1.0 for s in seen)
    # Deterministic: the same views score the same grasp the same.
    again = base.verify_grasp(scene, obj, state, obs, kept.best_grasp, 9)
    assert again == kept.verification
    mean = float(np.mean(seen))
    assert mean < 1.0, "pick a state whose grasp the fresh views doubt"
    strict = base.with_config(verify_score=min(1.0, mean + 1e-3))
    _, pushed = strict.observe_and_plan(scene, obj, state, 9)
    assert pushed.rejected and pushed.verification == kept.verification
    assert pushed.reason in ("pregrasp", "all_unsafe", "no_gain") and pushed.push_proposals
    # A setting that never pre-grasps is not checked; without verify_views nothing is.
    _, direct = strict.baseline("no_pregrasp").observe_and_plan(scene, obj, state, 9)
    assert direct.verification == [] and not direct.rejected
    _, plain = base.with_config(verify_views=0).observe_and_plan(scene, obj, state, 9)
    assert plain.verification == [] and plain.verdict == "grasp"


def test_graspability_auc_ranks_hard_states_by_whether_a_recorded_grasp_lifted(
    grasp_run, monkeypatch
):
    """graspability_auc_hard is the AUC of c2_hat over held-out hard-object states, the
    label whether any of the state's grasps lifted the object; easy states stay out."""
    import preafford.learning.train as train
    from preafford.learning.checkpoint import load_module

    rng = np.random.default_rng(0)

    def ex(hard: bool, lifted: bool) -> Example:
        xyz = rng.uniform(0, 0.3, (256, 3)).astype(np.float32)
        normals = np.tile(np.float32([0, 0, 1]), (256, 1))
        return Example(
            xyz, normals, np.arange(256) < 128, [0, 1], [[0.1, 0.2, 0.3]] * 2,
            [float(lifted), 0.0], [lifted, False], ("tablet", 4), hard,
        )  # fmt: skip

    states = [(h, ok) for h in (True, False) for ok in (True, False)] * 5
    val_ex = [ex(h, ok) for h, ok in states]
    # c2_hat that ranks the hard states perfectly and the easy ones backwards.
    scores = iter(np.float32([ok if h else not ok for h, ok in states]))

    def fake_c2(module, xyz, *args):
        return torch.tensor([next(scores) for _ in range(len(xyz))])

    monkeypatch.setattr(train, "graspability", fake_c2)
    module = load_module(grasp_run[0] / "module", action="grasp")
    val = train.ExampleSet(val_ex, module.config.backbone, progress=False)
    metrics = train.validate_module(module, val, val_ex, torch.device("cpu"))
    assert metrics["graspability_auc_hard"] == 1.0
    scores = iter(np.float32([not ok for h, ok in states]))
    metrics = train.validate_module(module, val, val_ex, torch.device("cpu"))
    assert metrics["graspability_auc_hard"] == 0.0
