"""Modules (A, P, C on a shared backbone), action spaces, and checkpoint I/O."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from preafford.learning.checkpoint import (
    CheckpointError,
    checkpoint_paths,
    load_checkpoint,
    load_module,
    save_module,
)
from preafford.learning.networks import (
    GRASP,
    PUSH,
    Module,
    ModuleConfig,
    euler_to_matrix,
    gather_features,
    input_features,
    matrix_to_euler,
    rotation_angle,
)
from preafford.learning.pointnet2 import PointNet2Config, build_hierarchy

#: A backbone small enough for 256-point clouds.
TINY = PointNet2Config(
    sa_points=(64, 16, 4),
    sa_radii=(0.15, 0.3, 0.8),
    sa_neighbours=(8, 8, 4),
    sa_mlps=((16, 32), (32, 64), (64, 64)),
    fp_mlps=((32,), (32,), (64,)),
)
N_POINTS = 256
SPACES = {"push": PUSH, "grasp": GRASP}


@pytest.fixture(autouse=True)
def one_thread():
    """These tensors are tiny: a second intra-op thread only adds contention (measured
    20x slower steps on 2 cores shared with other processes)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def scene_batch(batch: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    xyz = torch.rand(batch, N_POINTS, 3, generator=gen) * torch.tensor([0.8, 0.8, 0.3])
    normals = torch.nn.functional.normalize(torch.randn(batch, N_POINTS, 3, generator=gen), dim=-1)
    is_object = torch.rand(batch, N_POINTS, generator=gen) < 0.3
    return xyz, input_features(normals, is_object)


def random_actions(name: str, shape: tuple[int, ...], seed: int) -> torch.Tensor:
    """Interface-valued random actions, encoded to the network representation."""
    gen = torch.Generator().manual_seed(seed)
    if name == "push":
        return PUSH.encode((torch.rand(*shape, 2, generator=gen) - 0.5) * 0.6)
    euler = (torch.rand(*shape, 3, generator=gen) - 0.5) * torch.tensor([2, 1, 2]) * math.pi
    return GRASP.encode(euler)


# ---- heads -----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["push", "grasp"])
def test_every_head_has_the_documented_shape(name: str) -> None:
    torch.manual_seed(0)
    module = Module(ModuleConfig(action=name, backbone=TINY)).eval()
    dim = SPACES[name].dim
    xyz, feats = scene_batch(2, 0)
    f = module.features(xyz, feats, build_hierarchy(xyz, TINY))
    assert f.shape == (2, N_POINTS, 160)
    idx = torch.randint(0, N_POINTS, (2, 5))
    fk, pk = gather_features(f, idx), gather_features(xyz, idx)
    assert fk.shape == (2, 5, 160) and pk.shape == (2, 5, 3)
    aff = module.affordance(fk, pk)
    assert aff.shape == (2, 5) and ((aff >= 0) & (aff <= 1)).all()
    props = module.propose(fk[:, 0], pk[:, 0], 7, torch.Generator().manual_seed(1))
    assert props.shape == (2, 7, dim)
    assert SPACES[name].decode(props).shape == (2, 7, SPACES[name].interface_dim)
    scores = module.critic(fk[:, 0], pk[:, 0], props)
    raw = module.critic_raw(fk[:, 0], pk[:, 0], props)
    assert scores.shape == (2, 7)
    if SPACES[name].critic_output == "probability":
        torch.testing.assert_close(scores, torch.sigmoid(raw))
    else:
        torch.testing.assert_close(scores, raw)
    geo, kl = module.cvae_loss(fk[:, 0], pk[:, 0], random_actions(name, (2,), 2))
    assert geo.shape == (2,) and kl.shape == (2,) and (geo >= 0).all() and (kl >= 0).all()
    labels = module.affordance_labels(fk, pk, n=4, generator=torch.Generator().manual_seed(3))
    assert labels.shape == (2, 5)


def test_critic_output_kind_follows_the_action_space() -> None:
    assert GRASP.critic_output == "probability" and PUSH.critic_output == "value"


def test_affordance_labels_are_mean_critic_scores_of_proposals() -> None:
    torch.manual_seed(0)
    module = Module(ModuleConfig(action="grasp", backbone=TINY)).eval()
    fk, pk = torch.rand(1, 3, 160), torch.rand(1, 3, 3)
    labels = module.affordance_labels(fk, pk, n=5, generator=torch.Generator().manual_seed(9))
    props = module.propose(fk[0], pk[0], 5, torch.Generator().manual_seed(9))
    torch.testing.assert_close(labels[0], module.critic(fk[0], pk[0], props).mean(-1))


def test_wrong_shapes_are_reported() -> None:
    module = Module(ModuleConfig(action="push", backbone=TINY))
    with pytest.raises(ValueError, match="action must have 3 axes and last axis 2"):
        module.critic(torch.rand(2, 160), torch.rand(2, 3), torch.rand(2, 4, 6))


# ---- action spaces ---------------------------------------------------------------------


def test_euler_conversions_match_scipy_and_round_trip() -> None:
    rng = np.random.default_rng(0)
    euler = rng.uniform(-math.pi, math.pi, size=(64, 3))
    euler[:4, 1] = [math.pi / 2, -math.pi / 2, math.pi / 2 - 1e-9, 0.0]  # gimbal lock
    ref = Rotation.from_euler("xyz", euler).as_matrix()
    t = torch.from_numpy(euler)
    np.testing.assert_allclose(euler_to_matrix(t).numpy(), ref, atol=1e-12)
    back = GRASP.decode(GRASP.encode(t)).numpy()
    np.testing.assert_allclose(Rotation.from_euler("xyz", back).as_matrix(), ref, atol=1e-6)
    np.testing.assert_allclose(
        Rotation.from_euler("xyz", matrix_to_euler(torch.from_numpy(ref)).numpy()).as_matrix(),
        ref,
        atol=1e-6,
    )


def test_decode_orthonormalises_any_6d_vector() -> None:
    raw = torch.randn(32, 6, generator=torch.Generator().manual_seed(0))
    mats = GRASP.to_matrix(raw)
    eye = torch.eye(3).expand(32, 3, 3)
    torch.testing.assert_close(mats.transpose(-1, -2) @ mats, eye, atol=1e-5, rtol=0)
    torch.testing.assert_close(torch.linalg.det(mats), torch.ones(32), atol=1e-5, rtol=0)


def test_push_encode_decode_round_trip() -> None:
    d = torch.tensor([[0.2, -0.1], [0.0, 0.35]])
    torch.testing.assert_close(PUSH.decode(PUSH.encode(d)), d)
    torch.testing.assert_close(PUSH.encode(d), d / 0.2)


def test_grasp_loss_is_symmetric_under_a_half_turn_about_the_approach_axis() -> None:
    rng = np.random.default_rng(1)
    target = Rotation.from_euler("xyz", rng.uniform(-math.pi, math.pi, size=(16, 3)))
    flipped = target * Rotation.from_euler("z", math.pi)  # half turn about gripper +z
    t1 = GRASP.encode(torch.from_numpy(target.as_euler("xyz")))
    t2 = GRASP.encode(torch.from_numpy(flipped.as_euler("xyz")))
    pred = random_actions("grasp", (16,), 5).double()
    torch.testing.assert_close(GRASP.geometric_loss(pred, t1), GRASP.geometric_loss(pred, t2))
    # The plain distance does differ between the two targets (so the min is doing the work).
    assert (GRASP.distance(pred, t1) - GRASP.distance(pred, t2)).abs().max() > 0.1
    # Both targets are reached exactly by either one.
    torch.testing.assert_close(GRASP.geometric_loss(t2, t1), torch.zeros(16, dtype=t1.dtype))
    # The chordal distance is 4 (1 - cos angle).
    angle = rotation_angle(GRASP.to_matrix(pred), GRASP.to_matrix(t1))
    torch.testing.assert_close(GRASP.distance(pred, t1), 4 * (1 - torch.cos(angle)))


# ---- training ----------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["grasp", "push"])
def test_cvae_overfits_a_tiny_fixed_dataset(name: str) -> None:
    """32 (cloud, point, action) samples: the proposal loss drops by more than half."""
    torch.manual_seed(0)
    module = Module(ModuleConfig(action=name, backbone=TINY)).train()
    xyz, feats = scene_batch(4, 1)
    hierarchy = build_hierarchy(xyz, TINY)  # computed once, reused every step
    idx = torch.randint(0, N_POINTS, (4, 8), generator=torch.Generator().manual_seed(2))
    points = gather_features(xyz, idx).reshape(32, 3)
    actions = random_actions(name, (32,), 3)
    params = [*module.backbone.parameters(), *module.head_parameters("proposal")]
    opt = torch.optim.Adam(params, lr=3e-3)
    gen = torch.Generator().manual_seed(4)
    losses = []
    for _ in range(100):
        f = gather_features(module.features(xyz, feats, hierarchy), idx).reshape(32, -1)
        loss = module.proposal_loss(f, points, actions, generator=gen)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = np.mean(losses[:5]), np.mean(losses[-5:])
    assert last < 0.5 * first, (first, last)


def test_head_parameters_are_disjoint_from_the_backbone() -> None:
    module = Module(ModuleConfig(backbone=TINY))
    backbone = {id(p) for p in module.backbone.parameters()}
    heads = [
        {id(p) for p in module.head_parameters(h)} for h in ("affordance", "proposal", "critic")
    ]
    assert all(h and not (h & backbone) for h in heads)
    assert not (heads[0] & heads[1]) and not (heads[1] & heads[2]) and not (heads[0] & heads[2])
    n_all = sum(1 for _ in module.parameters())
    assert len(backbone) + sum(map(len, heads)) == n_all
    with pytest.raises(ValueError, match="unknown head"):
        module.head_parameters("actor")


def test_module_config_validation() -> None:
    with pytest.raises(ValueError, match="action must be one of"):
        ModuleConfig(action="pull")
    with pytest.raises(ValueError, match="kl_weight must be >= 0"):
        ModuleConfig(kl_weight=-1.0)
    with pytest.raises(ValueError, match="unknown \\['colour'\\]"):
        ModuleConfig.from_dict({**ModuleConfig().to_dict(), "colour": 1})
    cfg = ModuleConfig(action="push", backbone=PointNet2Config.paper())
    assert ModuleConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_a_symmetric_grasp_critic_scores_a_grasp_and_its_half_turn_alike() -> None:
    """A two-finger grasp and its half turn about the approach axis are one grasp: with
    ``symmetric_critic`` C scores both alike; without it (the official critic) it need not."""
    torch.manual_seed(0)
    euler = (torch.rand(5, 3) - 0.5) * 3.0
    half = Rotation.from_euler("xyz", euler.numpy()) * Rotation.from_euler("z", math.pi)
    turned = torch.from_numpy(half.as_euler("xyz")).float()
    feat, point = torch.randn(5, TINY.out_channels), torch.randn(5, 3)
    scores = {}
    for symmetric in (False, True):
        torch.manual_seed(1)
        module = Module(ModuleConfig(backbone=TINY, symmetric_critic=symmetric)).eval()
        space = module.action_space
        a, b = space.encode(euler)[:, None], space.encode(turned)[:, None]
        scores[symmetric] = (module.critic(feat, point, a), module.critic(feat, point, b))
    torch.testing.assert_close(*scores[True], atol=1e-6, rtol=0)
    assert (scores[False][0] - scores[False][1]).abs().max() > 1e-3
    # Checkpoints from before the field load as the official critic.
    legacy = ModuleConfig(symmetric_critic=True).to_dict()
    del legacy["symmetric_critic"]
    assert ModuleConfig.from_dict(legacy).symmetric_critic is False


def test_the_symmetric_critic_leaves_a_push_critic_as_it_is() -> None:
    torch.manual_seed(2)
    plain = Module(ModuleConfig(action="push", backbone=TINY)).eval()
    sym = Module(ModuleConfig(action="push", backbone=TINY, symmetric_critic=True)).eval()
    sym.load_state_dict(plain.state_dict())
    feat, point = torch.randn(4, TINY.out_channels), torch.randn(4, 3)
    act = torch.randn(4, 3, plain.action_space.dim)
    torch.testing.assert_close(sym.critic(feat, point, act), plain.critic(feat, point, act))


# ---- checkpoints -----------------------------------------------------------------------


def _outputs(module: Module) -> list[torch.Tensor]:
    xyz, feats = scene_batch(2, 7)
    f = module.features(xyz, feats, build_hierarchy(xyz, module.config.backbone))
    idx = torch.arange(6).expand(2, 6)
    fk, pk = gather_features(f, idx), gather_features(xyz, idx)
    props = module.propose(fk[:, 0], pk[:, 0], 4, torch.Generator().manual_seed(0))
    return [f, module.affordance(fk, pk), props, module.critic(fk[:, 0], pk[:, 0], props)]


def _trained_module(name: str) -> Module:
    """A module whose batch-norm statistics differ from the defaults."""
    torch.manual_seed(1)
    module = Module(ModuleConfig(action=name, backbone=TINY)).train()
    xyz, feats = scene_batch(2, 8)
    with torch.no_grad():
        module.features(xyz, feats, build_hierarchy(xyz, TINY))
    return module.eval()


def test_equal_modules_give_byte_identical_files(tmp_path) -> None:
    """Several saves (a map written in random order would differ in some of them)."""
    module = _trained_module("grasp")
    metas = [{"x": 1, "y": 2}, {"y": 2, "x": 1}] * 3
    saved = [
        save_module(tmp_path / f"{i}.safetensors", module, meta=m) for i, m in enumerate(metas)
    ]
    assert len({w.read_bytes() for w, _ in saved}) == 1
    assert len({c.read_text() for _, c in saved}) == 1


@pytest.mark.parametrize("form", ["folder", "file"])
def test_checkpoint_round_trip_gives_identical_outputs(tmp_path, form: str) -> None:
    module = _trained_module("grasp")
    path = tmp_path / ("ckpt" if form == "folder" else "grasp.safetensors")
    save_module(path, module, module.config, {"step": 12, "note": "test"})
    loaded = load_checkpoint(path, action="grasp")
    assert loaded.meta == {"step": 12, "note": "test"} and loaded.config == module.config
    assert not loaded.module.training
    with torch.no_grad():
        for a, b in zip(_outputs(module), _outputs(loaded.module), strict=True):
            assert torch.equal(a, b)


def test_missing_checkpoint(tmp_path) -> None:
    with pytest.raises(FileNotFoundError, match="missing .*weights.safetensors"):
        load_module(tmp_path / "nothing")
    module = _trained_module("push")
    weights, _ = save_module(tmp_path / "p.safetensors", module)
    weights.unlink()
    with pytest.raises(FileNotFoundError, match="p.safetensors"):
        load_module(tmp_path / "p.json")


def test_corrupt_weights_are_reported(tmp_path) -> None:
    module = _trained_module("push")
    weights, _ = save_module(tmp_path / "ckpt", module)
    data = weights.read_bytes()
    weights.write_bytes(data[: len(data) // 2])  # truncated
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_module(tmp_path / "ckpt")
    weights.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(CheckpointError, match="corrupt or truncated"):
        load_module(tmp_path / "ckpt")


def _rewrite_config(config_path, top: dict | None = None, **config_changes) -> None:
    """Edit a saved JSON config: ``top`` replaces top-level fields, the keywords
    replace (or add) ModuleConfig fields."""
    document = json.loads(config_path.read_text())
    document.update(top or {})
    document["config"].update(config_changes)
    config_path.write_text(json.dumps(document))


def test_config_that_does_not_match_the_weights(tmp_path) -> None:
    module = _trained_module("grasp")
    _, config_path = save_module(tmp_path / "ckpt", module)
    _rewrite_config(config_path, hidden=64)
    with pytest.raises(CheckpointError, match=r"affordance_head\.mlp\.0\.weight has shape"):
        load_module(tmp_path / "ckpt")
    backbone = dataclasses.replace(
        TINY,
        sa_points=(64, 16),
        sa_radii=(0.15, 0.3),
        sa_neighbours=(8, 8),
        sa_mlps=((16, 32), (32, 64)),
        fp_mlps=((32,), (32,)),
    )
    _rewrite_config(config_path, hidden=128, backbone=backbone.to_dict())
    with pytest.raises(CheckpointError, match=r"unexpected tensors: backbone\.fp\.2\."):
        load_module(tmp_path / "ckpt")
    _rewrite_config(config_path, backbone=TINY.to_dict(), latent_size=3)
    with pytest.raises(CheckpointError, match=r"unknown \['latent_size'\]"):
        load_module(tmp_path / "ckpt")


def test_weights_missing_tensors(tmp_path) -> None:
    from safetensors.torch import load_file, save_file

    module = _trained_module("grasp")
    weights, _ = save_module(tmp_path / "ckpt", module)
    tensors = load_file(str(weights))
    del tensors["critic_head.mlp.2.bias"]
    save_file(tensors, str(weights))
    with pytest.raises(CheckpointError, match=r"missing tensors: critic_head\.mlp\.2\.bias"):
        load_module(tmp_path / "ckpt")


def test_version_action_and_format_errors(tmp_path) -> None:
    module = _trained_module("push")
    _, config_path = save_module(tmp_path / "push.safetensors", module)
    with pytest.raises(CheckpointError, match="holds a 'push' module, but a 'grasp'"):
        load_module(tmp_path / "push.json", action="grasp")
    assert load_module(tmp_path / "push.json", action="push").action_space is PUSH
    _rewrite_config(config_path, top={"format_version": 99})
    with pytest.raises(CheckpointError, match="format version 99"):
        load_module(config_path)
    config_path.write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_module(config_path)
    config_path.write_text(json.dumps({"format": "something-else"}))
    with pytest.raises(CheckpointError, match="not a PreAfford module config"):
        load_module(config_path)


def test_weights_of_another_action_space_are_refused(tmp_path) -> None:
    grasp_w, _ = save_module(tmp_path / "grasp.safetensors", _trained_module("grasp"))
    push_w, _ = save_module(tmp_path / "push.safetensors", _trained_module("push"))
    push_w.write_bytes(grasp_w.read_bytes())  # push config, grasp weights
    with pytest.raises(CheckpointError, match="belong to a 'grasp' module"):
        load_module(tmp_path / "push.safetensors")


def test_checkpoint_paths_and_unserialisable_meta(tmp_path) -> None:
    assert checkpoint_paths(tmp_path / "a.json") == (
        tmp_path / "a.safetensors",
        tmp_path / "a.json",
    )
    with pytest.raises(ValueError, match="JSON-serialisable"):
        save_module(tmp_path / "x", _trained_module("push"), meta={"bad": object()})


def test_canonical_turn_aligns_the_principal_axis_and_is_equivariant():
    from preafford.learning.networks import canonical_turn

    rng = np.random.default_rng(0)
    # An asymmetric flat object (a wedge footprint) along x, plus environment points.
    x = rng.uniform(0.0, 1.0, 400) ** 2 * 0.3
    pts = np.stack([x, rng.uniform(-0.04, 0.04, 400), rng.uniform(0, 0.01, 400)], 1)
    env = rng.uniform(-0.5, 0.5, (200, 3))
    cloud = np.concatenate([pts, env])
    is_obj = np.arange(len(cloud)) < len(pts)
    base = canonical_turn(cloud, is_obj)
    for a in (0.3, 1.7, -2.5):
        c, s = np.cos(a), np.sin(a)
        turned = cloud @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T
        got = canonical_turn(turned, is_obj)
        assert np.isclose(np.angle(np.exp(1j * (got - (base - a)))), 0.0, atol=1e-6)
        # The turned cloud's object really lies along +x after the canonical turn.
        c2, s2 = np.cos(got), np.sin(got)
        back = turned[is_obj, :2] @ np.array([[c2, -s2], [s2, c2]]).T
        assert np.ptp(back[:, 0]) > 3 * np.ptp(back[:, 1])
    assert canonical_turn(cloud, np.zeros(len(cloud), bool)) == 0.0


def test_push_proposals_are_clipped_into_the_collected_length_range():
    """The cVAE's tail can decode pushes longer than the simulator accepts (0.5 m); the
    policy scores and executes them clipped into the range the trials used."""
    from preafford.learning.networks import GRASP, PUSH
    from preafford.sim.sampling import PUSH_LENGTH_RANGE

    net = PUSH.encode(torch.tensor([[0.6, 0.0], [0.0, -0.001], [0.1, 0.1]]))
    out = PUSH.decode(PUSH.clip(net))
    lengths = out.norm(dim=-1)
    lo, hi = PUSH_LENGTH_RANGE
    assert torch.all((lengths >= lo - 1e-6) & (lengths <= hi + 1e-6))
    assert torch.allclose(out[0], torch.tensor([hi, 0.0]))  # direction kept
    assert torch.allclose(out[1] / out[1].norm(), torch.tensor([0.0, -1.0]))
    assert torch.allclose(out[2], torch.tensor([0.1, 0.1]))  # inside: unchanged
    rot = torch.randn(5, 6)
    assert torch.equal(GRASP.clip(rot), rot)


def test_a_projected_grasp_tensor_is_the_executed_rotation_s_own():
    """A decoder output is any 6-D tensor (Gram-Schmidt reads a rotation into it);
    GraspSpace.project gives that rotation's own tensor, the one C2 was trained on, so C2
    of a projected proposal is C2 of the grasp executed: decoded to Euler angles and
    encoded again. Unprojected, it is not."""
    from preafford.learning.networks import GRASP, PIVOT, PUSH

    raw = 4.0 * torch.randn(5, 6, generator=torch.Generator().manual_seed(1))
    out = GRASP.project(raw)
    a, b = out[:, :3], out[:, 3:]
    assert torch.allclose(a.norm(dim=-1), torch.ones(5))
    assert torch.allclose(b.norm(dim=-1), torch.ones(5))
    assert (a * b).sum(-1).abs().max() < 1e-6
    assert torch.allclose(GRASP.to_matrix(out), GRASP.to_matrix(raw), atol=1e-6)  # same grasp
    assert torch.allclose(GRASP.project(out), out, atol=1e-6)
    assert torch.allclose(PUSH.project(raw[:, :2]), raw[:, :2])
    assert torch.allclose(PIVOT.project(raw[:, :2]).norm(dim=-1), torch.ones(5))
    torch.manual_seed(0)
    module = Module(ModuleConfig(action="grasp", backbone=TINY)).eval()
    last = [m for m in module.proposal_head.decoder.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(10.0)  # columns far from unit length, as a trained P2's are
        fk, pk = torch.rand(4, 160), torch.rand(4, 3)
        props = module.propose(fk, pk, 8, torch.Generator().manual_seed(2))
        executed = module.critic(fk, pk, GRASP.encode(GRASP.decode(props)))
        projected = module.critic(fk, pk, GRASP.project(props))
        torch.testing.assert_close(projected, executed, atol=1e-5, rtol=0)
        assert (module.critic(fk, pk, props) - executed).abs().max() > 1e-3


def test_push_module_proposes_and_labels_only_pushes_inside_the_collected_range():
    """A decoder whose outputs leave the range (a final layer scaled up 100x) still gives
    proposals of collected length, and the affordance labels (A1's targets) score those
    same clipped pushes, as the policy does."""
    from preafford.sim.sampling import PUSH_LENGTH_RANGE

    torch.manual_seed(0)
    module = Module(ModuleConfig(action="push", backbone=TINY)).eval()
    last = [m for m in module.proposal_head.decoder.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(100.0)
        last.bias.fill_(50.0)
    fk, pk = torch.rand(1, 4, 160), torch.rand(1, 4, 3)
    props = module.propose(fk[0], pk[0], 16, torch.Generator().manual_seed(2))
    lengths = PUSH.decode(props).norm(dim=-1)
    lo, hi = PUSH_LENGTH_RANGE
    assert torch.all((lengths >= lo - 1e-6) & (lengths <= hi + 1e-6))
    assert torch.isclose(lengths, torch.tensor(hi)).float().mean() > 0.9  # really clipped
    labels = module.affordance_labels(fk, pk, n=16, generator=torch.Generator().manual_seed(2))
    torch.testing.assert_close(labels[0], module.critic(fk[0], pk[0], props).mean(-1))


def test_pivot_space_keeps_directions_unit_and_turns_them_like_pushes():
    from preafford.learning.networks import PIVOT, rotate_actions

    raw = torch.tensor([[3.0, 4.0], [0.0, -0.5]])
    for v in (PIVOT.encode(raw), PIVOT.decode(raw), PIVOT.clip(raw)):
        assert torch.allclose(v.norm(dim=-1), torch.ones(2))
    assert torch.allclose(PIVOT.decode(raw)[0], torch.tensor([0.6, 0.8]))
    # 2 (1 - cos t): 0 for the same direction, 4 for the opposite one, 2 at a right angle.
    e = torch.tensor([[1.0, 0.0]])
    assert PIVOT.distance(e, e).item() == pytest.approx(0.0)
    assert PIVOT.distance(e, -e).item() == pytest.approx(4.0)
    assert PIVOT.distance(e, torch.tensor([[0.0, 2.0]])).item() == pytest.approx(2.0)
    turned = rotate_actions("pivot", e, torch.tensor([math.pi / 2]))
    assert torch.allclose(turned, torch.tensor([[0.0, 1.0]]), atol=1e-6)
    m = Module(ModuleConfig(action="pivot", backbone=TINY))
    assert m.action_space is PIVOT and m.action_space.critic_output == "value"
