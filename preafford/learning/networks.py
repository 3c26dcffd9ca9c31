"""The paper's networks: one :class:`Module` (affordance A, proposal cVAE P, critic C).

A module is parameterised by an :class:`ActionSpace`, so the pre-grasp module
(``Module(ModuleConfig(action="push"))``, the paper's A1 / P1 / C1) and the grasp module
(``Module(ModuleConfig(action="grasp"))``, A2 / P2 / C2) are one class.

Action spaces (interface values <-> network tensors)
----------------------------------------------------
* :data:`PUSH`: interface ``(dx, dy)``, the horizontal push displacement in metres (eq. 1);
  network side ``(dx, dy) / PUSH_DISPLACEMENT_SCALE`` (0.2 m, the mean push length of the
  data collection), so typical values are of order 1. Geometric loss: squared L2 distance
  in that normalised space. The critic C1 regresses a real-valued reward (eq. 8), so its
  output is the raw value (``critic_output == "value"``).
* :data:`GRASP`: interface ``(alpha, beta, gamma)``, extrinsic xyz Euler angles in radians
  (scipy's ``Rotation.from_euler("xyz", ...)``: ``R = Rz(gamma) Ry(beta) Rx(alpha)``);
  network side the continuous 6-D representation of Zhou et al. (2019): the first two
  columns of R, ``(R[:, 0], R[:, 1])``. Euler angles are discontinuous (wrap-around and
  gimbal lock); the 6-D representation is not. Decoding runs Gram-Schmidt on the two
  columns, completes the frame with their cross product, and converts to Euler angles.
  Geometric loss: the squared chordal distance ``|R_pred - R_target|_F^2 = 4 (1 - cos t)``
  between full rotation matrices (t: the geodesic angle between them). It is a smooth,
  monotone function of t with no arccos singularity at t = 0. The critic C2 predicts a
  grasp success probability (``critic_output == "probability"``: sigmoid of a logit).

* :data:`PIVOT` (the wall pivot, an extension, not in the paper): interface ``(ux, uy)``,
  the horizontal direction the end face is pushed and lifted over; network side the same
  unit vector. Decoding and clipping normalise; geometric loss the squared distance of
  the unit vectors, ``2 (1 - cos t)``. Its critic regresses the same reward as C1.

Grasp symmetry: a two-finger grasp is the same grasp after a half turn about its approach
axis (gripper +z, DESIGN.md), ``R' = R Rz(pi)``, which negates both 6-D columns. A
plain regression loss would be asked to hit one of two equivalent targets and learn their
mean; :meth:`ActionSpace.geometric_loss` therefore takes the minimum over the
equivalent targets (:meth:`ActionSpace.symmetric_targets`).

Network structure (paper section III-C)
---------------------------------------
* One PointNet++ backbone per module gives 160-d per-point features ``f_o``.
  **Deviation**: the paper gives each of A, P, C its own backbone; we share one per
  module (3x fewer backbone passes at inference and in training, and one Hierarchy per
  observation serves both modules). Each head still has its own point / action encoders.
  Because the backbone is shared, the paper's training order (C and P first, then A on
  labels from C and P) must not let A's loss move the backbone under C and P: train A's
  head on a frozen backbone (``module.backbone.requires_grad_(False)`` and
  ``module.head_parameters("affordance")``). The cost in accuracy is to be measured.
* A: MLP on (f_o, f_p) -> sigmoid, in [0, 1] (eq. for A_i).
* P: a cVAE with a 32-d latent. Encoder (f_o, f_p, f_M) -> (mu, logvar); decoder
  (f_o, f_p, z) -> action (network representation). Proposals decode z ~ N(0, I).
* C: MLP on (f_o, f_p, f_M) -> one output: a logit turned into a probability, or a value.
* f_p: 32-d encoding of the contact point xyz (network frame); f_M: 32-d encoding of the
  action in its network representation. Hidden MLP width 128: the official critic is
  224 -> 128 -> 1 (160 + 32 + 32 = 224).

Shapes: B batch (clouds), N points per cloud, K query points per cloud, M actions per
query point, F = backbone ``out_channels`` (160), D = ``action_space.dim``.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, field, fields

import numpy as np
import torch
from torch import Tensor, nn

from preafford.learning.pointnet2 import (
    Backbone,
    Hierarchy,
    PointNet2Config,
    build_hierarchy,
    index_points,
)
from preafford.sim.sampling import PUSH_LENGTH_RANGE

#: Push displacements are divided by this (m) on the network side: the mean push length
#: of the data collection (preafford.sim.sampling.PUSH_LENGTH_MEAN).
PUSH_DISPLACEMENT_SCALE = 0.2
#: Critic output kinds.
CRITIC_OUTPUTS = ("probability", "value")
#: Negative slope of the heads' LeakyReLUs (as in Where2Act's heads).
LEAKY_SLOPE = 0.01
#: Gram-Schmidt guards against a zero-length column with this floor on its norm.
GRAM_SCHMIDT_EPS = 1e-8
#: |cos(beta)| below this is treated as gimbal lock when converting to Euler angles.
GIMBAL_EPS = 1e-6
#: Input feature layout of the backbone: normal xyz (3) + is_object flag (1).
NORMAL_CHANNELS = 3
OBJECT_FLAG_CHANNELS = 1
INPUT_CHANNELS = NORMAL_CHANNELS + OBJECT_FLAG_CHANNELS


# --------------------------------------------------------------------------------------
# Rotations (torch, batched over leading axes)
# --------------------------------------------------------------------------------------


def euler_to_matrix(euler: Tensor) -> Tensor:
    """(..., 3) extrinsic xyz Euler angles (rad) -> (..., 3, 3); scipy's "xyz" convention."""
    a, b, c = euler.unbind(-1)
    ca, sa, cb, sb, cc, sc = a.cos(), a.sin(), b.cos(), b.sin(), c.cos(), c.sin()
    rows = (
        (cb * cc, sa * sb * cc - ca * sc, ca * sb * cc + sa * sc),
        (cb * sc, sa * sb * sc + ca * cc, ca * sb * sc - sa * cc),
        (-sb, sa * cb, ca * cb),
    )
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def matrix_to_euler(matrix: Tensor) -> Tensor:
    """(..., 3, 3) rotation -> (..., 3) extrinsic xyz Euler angles (rad), beta in
    [-pi/2, pi/2]. At gimbal lock gamma is set to 0 (any split of the angle is valid)."""
    r = matrix
    cos_b = torch.sqrt(r[..., 0, 0] ** 2 + r[..., 1, 0] ** 2)
    beta = torch.atan2(-r[..., 2, 0], cos_b)
    locked = cos_b < GIMBAL_EPS
    alpha = torch.where(
        locked,
        torch.atan2(-r[..., 1, 2], r[..., 1, 1]),
        torch.atan2(r[..., 2, 1], r[..., 2, 2]),
    )
    gamma = torch.where(locked, torch.zeros_like(beta), torch.atan2(r[..., 1, 0], r[..., 0, 0]))
    return torch.stack([alpha, beta, gamma], -1)


def rotation_6d_to_matrix(sixd: Tensor) -> Tensor:
    """(..., 6) = (first column, second column) -> (..., 3, 3) by Gram-Schmidt."""
    a, b = sixd[..., :3], sixd[..., 3:]
    x = a / a.norm(dim=-1, keepdim=True).clamp_min(GRAM_SCHMIDT_EPS)
    b = b - (x * b).sum(-1, keepdim=True) * x
    y = b / b.norm(dim=-1, keepdim=True).clamp_min(GRAM_SCHMIDT_EPS)
    z = torch.cross(x, y, dim=-1)
    return torch.stack([x, y, z], -1)


def matrix_to_rotation_6d(matrix: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 6): the first two columns, concatenated."""
    return torch.cat([matrix[..., :, 0], matrix[..., :, 1]], -1)


def rotation_angle(r1: Tensor, r2: Tensor) -> Tensor:
    """Geodesic angle (rad, in [0, pi]) between (..., 3, 3) rotations (for metrics)."""
    cos = ((r1.transpose(-1, -2) @ r2).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.arccos(cos.clamp(-1.0, 1.0))


# --------------------------------------------------------------------------------------
# Action spaces
# --------------------------------------------------------------------------------------


class ActionSpace(ABC):
    """How one module's actions look on the interface and inside the networks."""

    #: Registry name ("push", "grasp", "pivot"), stored in checkpoints.
    name: str
    #: Size of an interface action (push: 2, grasp: 3 Euler angles).
    interface_dim: int
    #: Size of the network representation D.
    dim: int
    #: "probability" (sigmoid of the critic's logit) or "value" (raw regression output).
    critic_output: str

    @abstractmethod
    def encode(self, values: Tensor) -> Tensor:
        """(..., interface_dim) interface values -> (..., dim) network tensors."""

    @abstractmethod
    def decode(self, net: Tensor) -> Tensor:
        """(..., dim) network tensors (any, e.g. a decoder output) -> (..., interface_dim)."""

    def symmetric_targets(self, target: Tensor) -> Tensor:
        """(..., dim) -> (..., S, dim): the S network tensors that mean the same action
        (S = 1 unless a space overrides this: no symmetry)."""
        return target.unsqueeze(-2)

    @abstractmethod
    def distance(self, pred: Tensor, target: Tensor) -> Tensor:
        """(..., dim), (..., dim) -> (...): the geometric loss to one target."""

    def clip(self, net: Tensor) -> Tensor:
        """(..., dim) network tensors -> the same, inside the range actions were
        collected in (a proposal decoded from the cVAE's tail can leave it)."""
        return net

    def project(self, net: Tensor) -> Tensor:
        """(..., dim) network tensors -> the network tensor of the action each decodes to:
        what the critic scores when it scores the executed action."""
        return self.encode(self.decode(net))

    def geometric_loss(self, pred: Tensor, target: Tensor) -> Tensor:
        """(..., dim), (..., dim) -> (...): min of :meth:`distance` over the targets
        equivalent to ``target`` (the grasp's half-turn symmetry)."""
        targets = self.symmetric_targets(target)
        return self.distance(pred.unsqueeze(-2), targets).amin(-1)


@dataclass(frozen=True)
class PushSpace(ActionSpace):
    """Pre-grasp pushes: horizontal displacement (dx, dy) in metres."""

    name: str = "push"
    interface_dim: int = 2
    dim: int = 2
    critic_output: str = "value"
    #: Metres per network unit.
    scale: float = PUSH_DISPLACEMENT_SCALE
    #: Push lengths (m) the trials were collected with; proposals are clipped into it.
    length_range: tuple[float, float] = PUSH_LENGTH_RANGE

    def encode(self, values: Tensor) -> Tensor:
        return values / self.scale

    def clip(self, net: Tensor) -> Tensor:
        """Scale each displacement so its length lies in ``length_range``."""
        lo, hi = (v / self.scale for v in self.length_range)
        length = net.norm(dim=-1, keepdim=True)
        return net * (length.clamp(lo, hi) / length.clamp_min(1e-9))

    def decode(self, net: Tensor) -> Tensor:
        return net * self.scale

    def distance(self, pred: Tensor, target: Tensor) -> Tensor:
        """Squared L2 distance in normalised units ((m / scale)^2)."""
        return (pred - target).square().sum(-1)


@dataclass(frozen=True)
class GraspSpace(ActionSpace):
    """Grasp orientations: extrinsic xyz Euler angles <-> 6-D rotation representation."""

    name: str = "grasp"
    interface_dim: int = 3
    dim: int = 6
    critic_output: str = "probability"

    def encode(self, values: Tensor) -> Tensor:
        return matrix_to_rotation_6d(euler_to_matrix(values))

    def decode(self, net: Tensor) -> Tensor:
        return matrix_to_euler(self.to_matrix(net))

    def to_matrix(self, net: Tensor) -> Tensor:
        """(..., 6) -> (..., 3, 3) rotation matrix (Gram-Schmidt)."""
        return rotation_6d_to_matrix(net)

    def project(self, net: Tensor) -> Tensor:
        """Onto the rotations: the 6-D tensor (two unit, orthogonal columns) of the rotation
        Gram-Schmidt reads in ``net``. The cVAE's decoder is trained through Gram-Schmidt,
        so the length and skew of its two columns are free (the shipped model's proposals:
        column lengths 0.2-16), while C2 was trained on encoded rotations only. Direct,
        not through Euler angles, which lose precision near gimbal lock."""
        return matrix_to_rotation_6d(self.to_matrix(net))

    def symmetric_targets(self, target: Tensor) -> Tensor:
        """The target and its half turn about the approach axis z: R Rz(pi) = (-x, -y, z)."""
        return torch.stack([target, -target], -2)

    def distance(self, pred: Tensor, target: Tensor) -> Tensor:
        """Squared chordal distance |R_pred - R_target|_F^2 = 4 (1 - cos angle), in [0, 8]."""
        return (self.to_matrix(pred) - self.to_matrix(target)).square().sum((-1, -2))


@dataclass(frozen=True)
class PivotSpace(ActionSpace):
    """Wall pivots (an extension, not in the paper): the unit horizontal direction."""

    name: str = "pivot"
    interface_dim: int = 2
    dim: int = 2
    critic_output: str = "value"

    def encode(self, values: Tensor) -> Tensor:
        return self.clip(values)

    def clip(self, net: Tensor) -> Tensor:
        """Unit length (a direction has no magnitude)."""
        return net / net.norm(dim=-1, keepdim=True).clamp_min(1e-9)

    def decode(self, net: Tensor) -> Tensor:
        return self.clip(net)

    def distance(self, pred: Tensor, target: Tensor) -> Tensor:
        """Squared distance of the unit vectors, 2 (1 - cos angle), in [0, 4]."""
        return (self.clip(pred) - self.clip(target)).square().sum(-1)


PUSH = PushSpace()
GRASP = GraspSpace()
PIVOT = PivotSpace()
#: Action spaces by name.
ACTION_SPACES: dict[str, ActionSpace] = {PUSH.name: PUSH, GRASP.name: GRASP, PIVOT.name: PIVOT}
#: Action spaces whose interface actions are horizontal vectors (turned as such).
PLANAR_SPACES = ("push", "pivot")


def action_space(name: str) -> ActionSpace:
    """The registered action space called ``name``."""
    if name not in ACTION_SPACES:
        raise ValueError(f"unknown action space {name!r}; choose one of {sorted(ACTION_SPACES)}")
    return ACTION_SPACES[name]


# --------------------------------------------------------------------------------------
# Configuration
# --------------------------------------------------------------------------------------


#: ModuleConfig fields newer than the first checkpoints; a checkpoint without them gets
#: the default (which reproduces the old architecture).
ADDED_FIELDS = ("critic_layers", "frame", "symmetric_critic")
#: Network frames: "world" (object-centred, world-aligned) or "canonical" (also turned
#: about the vertical so the object's principal horizontal axis is x).
FRAMES = ("world", "canonical")


@dataclass(frozen=True)
class ModuleConfig:
    """One module (A, P, C on a shared backbone) for one action space."""

    #: Action space name: "push" (pre-grasp module 1), "grasp" (grasp module 2) or
    #: "pivot" (the wall pivot module, an extension).
    action: str = "grasp"
    #: The shared PointNet++ backbone (its in_channels must match the input features).
    backbone: PointNet2Config = field(default_factory=PointNet2Config.small)
    #: Width of the contact point encoding f_p (paper: 32).
    point_encoding: int = 32
    #: Width of the action encoding f_M (paper: 32).
    action_encoding: int = 32
    #: cVAE latent size (paper: 32).
    latent: int = 32
    #: Hidden width of every head MLP (official critic: 224 -> 128 -> 1).
    hidden: int = 128
    #: Hidden layers of the critic MLP (official: 1). The critic has to combine the
    #: action with the geometry around the point (which end of a flat object overhangs,
    #: and which way the gripper comes in); with one layer it only learned which objects
    #: are graspable at all.
    critic_layers: int = 1
    #: The frame the networks see (FRAMES). "canonical" turns every cloud about the
    #: vertical so that the principal horizontal axis of its object points is x (see
    #: :func:`canonical_turn`); actions are turned with it and back. The networks then
    #: need not learn the object's heading, only the remaining half-turn ambiguity.
    frame: str = "world"
    #: Weight of the KL term in the proposal loss (official code: ~0.03).
    kl_weight: float = 0.03
    #: n_i: proposals sampled per point for an affordance label (official code: 20).
    affordance_proposals: int = 20
    #: Score an action as the mean of C's raw outputs over its equivalent network tensors
    #: (ActionSpace.symmetric_targets: a grasp and its half turn about the approach axis),
    #: so that C gives one physical grasp one score, as the proposal loss already treats
    #: it. Without it C learns a grasp in the one encoding its data holds, while P, whose
    #: geometric loss takes the nearer of the two, may settle on the other: a from-nothing
    #: default run's P2 did, on held-out hard objects C scored the recorded successes 0.61
    #: and P2's proposals next to them 0.01 (0.48 half-turned), so c2_hat could not tell
    #: graspable states (README, Pipeline presets). No effect on a space without symmetry
    #: (push, pivot). False: the official architecture (and checkpoints without the field).
    symmetric_critic: bool = False

    def __post_init__(self) -> None:
        name = type(self).__name__
        if isinstance(self.backbone, dict):
            object.__setattr__(self, "backbone", PointNet2Config.from_dict(self.backbone))
        if self.action not in ACTION_SPACES:
            raise ValueError(
                f"{name}.action must be one of {sorted(ACTION_SPACES)}, got {self.action!r}"
            )
        if self.frame not in FRAMES:
            raise ValueError(f"{name}.frame must be one of {FRAMES}, got {self.frame!r}")
        if not isinstance(self.backbone, PointNet2Config):
            raise ValueError(f"{name}.backbone must be a PointNet2Config, got {self.backbone!r}")
        for width in ("point_encoding", "action_encoding", "latent", "hidden", "critic_layers"):
            value = getattr(self, width)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"{name}.{width} must be a positive int, got {value!r}")
        if not (math.isfinite(self.kl_weight) and self.kl_weight >= 0):
            raise ValueError(f"{name}.kl_weight must be >= 0 (e.g. 0.03), got {self.kl_weight}")
        if not (isinstance(self.affordance_proposals, int) and self.affordance_proposals >= 1):
            raise ValueError(
                f"{name}.affordance_proposals must be a positive int (e.g. 20), "
                f"got {self.affordance_proposals!r}"
            )

    @property
    def action_space(self) -> ActionSpace:
        return action_space(self.action)

    def to_dict(self) -> dict:
        """Plain JSON-ready dict, the backbone nested."""
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> ModuleConfig:
        """Inverse of :meth:`to_dict`; unknown keys, or missing keys other than the ones
        added after the first release (``ADDED_FIELDS``, given their defaults), raise
        ``ValueError``."""
        if not isinstance(data, dict):
            raise ValueError(f"ModuleConfig must be read from a dict, got {type(data).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - names)
        missing = sorted(names - set(data) - set(ADDED_FIELDS))
        if unknown or missing:
            raise ValueError(
                f"ModuleConfig fields do not match: unknown {unknown}, missing {missing}; "
                f"expected exactly {sorted(names)}"
            )
        return cls(**{**data, "backbone": PointNet2Config.from_dict(data["backbone"])})


# --------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------


def input_features(normals: Tensor, is_object: Tensor) -> Tensor:
    """The backbone's per-point input features: (B, N, 3) normals and (B, N) object
    flags -> (B, N, 4) = (normal, is_object as 0/1)."""
    return torch.cat([normals, is_object.to(normals.dtype).unsqueeze(-1)], -1)


def canonical_turn(points: np.ndarray, is_object: np.ndarray) -> float:
    """The angle (rad) about the vertical that turns the principal horizontal axis of the
    object points onto +x (0 when there are fewer than 3 object points).

    The axis' sign is the one along which the points' third moment is positive, so a
    cloud turned by a is turned back by the returned angle minus a (equivariance) unless
    the object is symmetric along its axis; training turns by a random half turn too."""
    xy = np.asarray(points, np.float64)[np.asarray(is_object, bool), :2]
    if len(xy) < 3:
        return 0.0
    xy = xy - xy.mean(0)
    w, v = np.linalg.eigh(xy.T @ xy)
    axis = v[:, int(np.argmax(w))]
    if np.sum((xy @ axis) ** 3) < 0:
        axis = -axis
    return float(-math.atan2(axis[1], axis[0]))


def rotz(angle: Tensor) -> Tensor:
    """(...,) angles -> (..., 3, 3) rotations about the vertical."""
    c, s = torch.cos(angle), torch.sin(angle)
    z, o = torch.zeros_like(c), torch.ones_like(c)
    return torch.stack(
        [torch.stack([c, -s, z], -1), torch.stack([s, c, z], -1), torch.stack([z, z, o], -1)], -2
    )


def axis_tilts(angle: float) -> Tensor:
    """(6, 3, 3): rotations by +-``angle`` (rad) about the x, y and z axes, in that order."""
    c, s = math.cos(angle), math.sin(angle)
    out = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            i, j = [a for a in range(3) if a != axis]
            r = torch.eye(3)
            r[i, i], r[j, j] = c, c
            r[i, j], r[j, i] = -sign * s, sign * s
            out.append(r)
    return torch.stack(out)


def rotate_actions(space_name: str, actions: Tensor, angle: Tensor) -> Tensor:
    """Turn interface actions by ``angle`` about the vertical: displacements and pivot
    directions rotate, grasp orientations are pre-multiplied by Rz(angle)."""
    if space_name in PLANAR_SPACES:
        rz = rotz(angle)[:, :2, :2]
        return (rz @ actions.unsqueeze(-1)).squeeze(-1)
    return matrix_to_euler(rotz(angle) @ euler_to_matrix(actions))


def gather_features(features: Tensor, idx: Tensor) -> Tensor:
    """Per-point rows at indices: features (B, N, C), idx (B, K) -> (B, K, C).

    Works for coordinates too (features = xyz)."""
    return index_points(features, idx)


def _mlp(widths: Sequence[int]) -> nn.Sequential:
    """Linear layers with LeakyReLU between them (none after the last)."""
    layers: list[nn.Module] = []
    for i, (a, b) in enumerate(zip(widths, widths[1:], strict=False)):
        layers.append(nn.Linear(a, b))
        if i < len(widths) - 2:
            layers.append(nn.LeakyReLU(LEAKY_SLOPE))
    return nn.Sequential(*layers)


def _encoder(in_dim: int, width: int) -> nn.Sequential:
    """A small encoder: Linear -> LeakyReLU -> Linear -> LeakyReLU, ``in_dim`` -> ``width``."""
    return nn.Sequential(
        nn.Linear(in_dim, width),
        nn.LeakyReLU(LEAKY_SLOPE),
        nn.Linear(width, width),
        nn.LeakyReLU(LEAKY_SLOPE),
    )


def _check_last(name: str, t: Tensor, dims: int, last: int) -> None:
    if t.dim() != dims or t.shape[-1] != last:
        raise ValueError(f"{name} must have {dims} axes and last axis {last}, got {tuple(t.shape)}")


# --------------------------------------------------------------------------------------
# Heads
# --------------------------------------------------------------------------------------


class AffordanceNet(nn.Module):
    """A: (f_o, f_p) -> logit of the affordance score."""

    def __init__(self, feat: int, cfg: ModuleConfig) -> None:
        super().__init__()
        self.point_encoder = _encoder(3, cfg.point_encoding)
        self.mlp = _mlp((feat + cfg.point_encoding, cfg.hidden, 1))

    def forward(self, feat: Tensor, point: Tensor) -> Tensor:
        return self.mlp(torch.cat([feat, self.point_encoder(point)], -1)).squeeze(-1)


class ProposalCVAE(nn.Module):
    """P: encoder (f_o, f_p, f_M) -> (mu, logvar); decoder (f_o, f_p, z) -> action."""

    def __init__(self, feat: int, dim: int, cfg: ModuleConfig) -> None:
        super().__init__()
        self.latent = cfg.latent
        self.point_encoder = _encoder(3, cfg.point_encoding)
        self.action_encoder = _encoder(dim, cfg.action_encoding)
        self.encoder = _mlp(
            (feat + cfg.point_encoding + cfg.action_encoding, cfg.hidden, 2 * cfg.latent)
        )
        self.decoder = _mlp((feat + cfg.point_encoding + cfg.latent, cfg.hidden, cfg.hidden, dim))

    def encode(self, feat: Tensor, point: Tensor, action: Tensor) -> tuple[Tensor, Tensor]:
        h = torch.cat([feat, self.point_encoder(point), self.action_encoder(action)], -1)
        mu, logvar = self.encoder(h).chunk(2, dim=-1)
        return mu, logvar

    def decode(self, feat: Tensor, point: Tensor, z: Tensor) -> Tensor:
        return self.decoder(torch.cat([feat, self.point_encoder(point), z], -1))


class CriticNet(nn.Module):
    """C: (f_o, f_p, f_M) -> one raw output (a logit or a value)."""

    def __init__(self, feat: int, dim: int, cfg: ModuleConfig) -> None:
        super().__init__()
        self.point_encoder = _encoder(3, cfg.point_encoding)
        self.action_encoder = _encoder(dim, cfg.action_encoding)
        hidden = (cfg.hidden,) * cfg.critic_layers
        self.mlp = _mlp((feat + cfg.point_encoding + cfg.action_encoding, *hidden, 1))

    def forward(self, feat: Tensor, point: Tensor, action: Tensor) -> Tensor:
        h = torch.cat([feat, self.point_encoder(point), self.action_encoder(action)], -1)
        return self.mlp(h).squeeze(-1)


HEADS = ("affordance", "proposal", "critic")


class Module(nn.Module):
    """One PreAfford module: shared backbone + affordance, proposal and critic heads."""

    def __init__(self, config: ModuleConfig | None = None) -> None:
        super().__init__()
        self.config = ModuleConfig() if config is None else config
        self.action_space = self.config.action_space
        feat, dim = self.config.backbone.out_channels, self.action_space.dim
        self.backbone = Backbone(self.config.backbone)
        self.affordance_head = AffordanceNet(feat, self.config)
        self.proposal_head = ProposalCVAE(feat, dim, self.config)
        self.critic_head = CriticNet(feat, dim, self.config)

    # ---- features -----------------------------------------------------------------

    @property
    def feature_dim(self) -> int:
        return self.config.backbone.out_channels

    def build_hierarchy(self, xyz: Tensor) -> Hierarchy:
        """The Hierarchy of (B, N, 3) clouds for this module's backbone. The other module
        can reuse it when ``config.backbone.geometry`` is equal (the defaults are)."""
        return build_hierarchy(xyz, self.config.backbone)

    def forward(self, xyz: Tensor, feats: Tensor | None, hierarchy: Hierarchy) -> Tensor:
        """Same as :meth:`features`."""
        return self.backbone(xyz, feats, hierarchy)

    def features(self, xyz: Tensor, feats: Tensor | None, hierarchy: Hierarchy) -> Tensor:
        """xyz (B, N, 3), feats (B, N, in_channels) (see :func:`input_features`),
        hierarchy from ``build_hierarchy(xyz, config.backbone)`` -> f_o (B, N, F)."""
        return self(xyz, feats, hierarchy)

    # ---- heads --------------------------------------------------------------------

    def affordance_logits(self, feat_at_points: Tensor, points: Tensor) -> Tensor:
        """feat_at_points (B, K, F), points (B, K, 3) -> logits (B, K)."""
        _check_last("feat_at_points", feat_at_points, 3, self.feature_dim)
        _check_last("points", points, 3, 3)
        return self.affordance_head(feat_at_points, points)

    def affordance(self, feat_at_points: Tensor, points: Tensor) -> Tensor:
        """feat_at_points (B, K, F), points (B, K, 3) -> affordance scores (B, K) in [0, 1]."""
        return torch.sigmoid(self.affordance_logits(feat_at_points, points))

    def propose(
        self, feat_at_point: Tensor, point: Tensor, n: int, generator: torch.Generator | None = None
    ) -> Tensor:
        """n proposals per query point from z ~ N(0, I), clipped into the action space's
        collected range (so the policy, the affordance labels and the coverage metric all
        score the same actions).

        feat_at_point (B, F), point (B, 3) -> (B, n, D) actions in the network
        representation (feed them to :meth:`critic`; ``action_space.decode`` gives
        interface values). ``generator`` must live on the tensors' device."""
        _check_last("feat_at_point", feat_at_point, 2, self.feature_dim)
        _check_last("point", point, 2, 3)
        batch = feat_at_point.shape[0]
        z = torch.randn(
            batch,
            n,
            self.config.latent,
            generator=generator,
            device=feat_at_point.device,
            dtype=feat_at_point.dtype,
        )
        feat = feat_at_point.unsqueeze(1).expand(batch, n, -1)
        pts = point.unsqueeze(1).expand(batch, n, -1)
        return self.action_space.clip(self.proposal_head.decode(feat, pts, z))

    def critic_raw(self, feat_at_point: Tensor, point: Tensor, action: Tensor) -> Tensor:
        """feat_at_point (B, F), point (B, 3), action (B, M, D) -> (B, M) raw outputs
        (logits for a "probability" critic: use them with BCE-with-logits)."""
        _check_last("feat_at_point", feat_at_point, 2, self.feature_dim)
        _check_last("point", point, 2, 3)
        _check_last("action", action, 3, self.action_space.dim)
        if self.config.symmetric_critic:
            # (B, M, S, D); S = 1 for a space without symmetry, whose scores stay as they are.
            targets = self.action_space.symmetric_targets(action)
            raw = self._critic_rows(feat_at_point, point, targets.flatten(1, 2))
            return raw.view(*targets.shape[:3]).mean(-1)
        return self._critic_rows(feat_at_point, point, action)

    def _critic_rows(self, feat_at_point: Tensor, point: Tensor, action: Tensor) -> Tensor:
        batch, m = action.shape[:2]
        feat = feat_at_point.unsqueeze(1).expand(batch, m, -1)
        pts = point.unsqueeze(1).expand(batch, m, -1)
        return self.critic_head(feat, pts, action)

    def critic(self, feat_at_point: Tensor, point: Tensor, action: Tensor) -> Tensor:
        """(B, F), (B, 3), (B, M, D) -> (B, M): a success probability in [0, 1] for the
        grasp module, a real-valued reward for the push module."""
        raw = self.critic_raw(feat_at_point, point, action)
        return torch.sigmoid(raw) if self.action_space.critic_output == "probability" else raw

    def cvae_loss(
        self,
        feat_at_point: Tensor,
        point: Tensor,
        action: Tensor,
        generator: torch.Generator | None = None,
    ) -> tuple[Tensor, Tensor]:
        """Per-sample proposal losses for ground-truth actions of successful trials.

        feat_at_point (B, F), point (B, 3), action (B, D) network representation ->
        (geo (B,), kl (B,)): the geometric loss of the reconstruction (reparameterised
        z) and D_KL(N(mu, sigma) || N(0, I)). Total: ``geo + config.kl_weight * kl``."""
        _check_last("feat_at_point", feat_at_point, 2, self.feature_dim)
        _check_last("point", point, 2, 3)
        _check_last("action", action, 2, self.action_space.dim)
        mu, logvar = self.proposal_head.encode(feat_at_point, point, action)
        eps = torch.randn(mu.shape, generator=generator, device=mu.device, dtype=mu.dtype)
        z = mu + eps * torch.exp(0.5 * logvar)
        recon = self.proposal_head.decode(feat_at_point, point, z)
        geo = self.action_space.geometric_loss(recon, action)
        kl = -0.5 * (1 + logvar - mu.square() - logvar.exp()).sum(-1)
        return geo, kl

    def proposal_loss(
        self,
        feat_at_point: Tensor,
        point: Tensor,
        action: Tensor,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """Scalar mean of ``geo + kl_weight * kl`` (the paper's L_P)."""
        geo, kl = self.cvae_loss(feat_at_point, point, action, generator)
        return (geo + self.config.kl_weight * kl).mean()

    @torch.no_grad()
    def affordance_labels(
        self,
        feat_at_points: Tensor,
        points: Tensor,
        n: int | None = None,
        generator: torch.Generator | None = None,
    ) -> Tensor:
        """The paper's a_hat: mean critic score over n proposals per point.

        feat_at_points (B, K, F), points (B, K, 3) -> (B, K); n defaults to
        ``config.affordance_proposals``."""
        n = self.config.affordance_proposals if n is None else n
        batch, k, feat = feat_at_points.shape
        flat_feat, flat_pts = feat_at_points.reshape(batch * k, feat), points.reshape(batch * k, 3)
        actions = self.propose(flat_feat, flat_pts, n, generator)
        return self.critic(flat_feat, flat_pts, actions).mean(-1).view(batch, k)

    # ---- parameter groups ---------------------------------------------------------

    def head_parameters(self, head: str) -> Iterator[nn.Parameter]:
        """Parameters of one head ("affordance", "proposal", "critic"), backbone excluded."""
        heads = {
            "affordance": self.affordance_head,
            "proposal": self.proposal_head,
            "critic": self.critic_head,
        }
        if head not in heads:
            raise ValueError(f"unknown head {head!r}; choose one of {HEADS}")
        return heads[head].parameters()
