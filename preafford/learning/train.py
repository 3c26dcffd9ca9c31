"""Relay training (paper section III-E): the grasp module first, then the pre-grasp module
labelled by it.

Grasp module (2), from grasp trials:
  stage "critic": the shared backbone, C2 (binary cross-entropy on grasp success,
  classes reweighted to the dataset's target success share) and P2 (the cVAE's geometric
  loss + KL on the successful trials of each batch) train together;
  stage "proposal": P2 alone on the frozen backbone, on batches of successful trials;
  stage "affordance": A2 on a frozen backbone, L1 to a_hat = the mean C2 score of
  n proposals of P2 at the point (eq. for A_i).

Relay: every pre-grasp trial is labelled with the grasp module's graspability c2_hat
(eq. 3) of the observation before and after its push; the reward is
``p * (c2_after - c2_before)`` with ``p = p_d * p_r * p_s`` (eq. 8):
  p_d = exp(-|dx_go| / a): dx_go the gripper-object relative displacement, a = 0.15 m;
  p_r = exp(-|dyaw| / b): the object's turn about the vertical, b = 1.0 rad. Tilting is
        what slots and slopes are for, so only the in-plane spin is penalised;
  p_s = 0 when the object fell off the table or the gripper hit the environment, else 1.
  An unsafe push's reward is RelayConfig.unsafe_reward (< 0, not in the paper) instead of
  eq. 8's 0: it ends the closed loop, so C1 must rank it below a push that does nothing.
A push is successful when it is safe and raises c2_hat by more than 0.4 (the paper's
"more than 40 %", read as an absolute rise of the score: the score before is ~0 for a
hard object, so a relative rise would be undefined).

Pre-grasp module (1), from the labelled pre-grasp trials: stage "critic" trains the
backbone, C1 (L1 to the reward) and P1 (cVAE on successful pushes); stage "affordance"
trains A1 like A2.

Augmentation: each batch is turned by a random angle about the vertical (points,
normals and actions together). The network frame is object-centred and world-aligned,
so a turn is a valid new scene; the PointNet++ hierarchy (FPS, ball query, 3-NN)
depends only on distances and is reused unchanged.

Validation is on held-out shapes (shape seeds with ``shape % 5 == 4`` never train).
Checkpoints (safetensors + JSON) are written every ``checkpoint_every`` steps with the
optimiser state; rerunning the same command resumes from the last one.
"""

from __future__ import annotations

import base64
import hashlib
import json
import math
import time
from collections.abc import Callable
from contextlib import contextmanager, nullcontext
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from preafford.config import LABEL_MAX_SLIP, check_max_slip, labelling_sim
from preafford.learning.checkpoint import checkpoint_paths, load_module, save_module
from preafford.learning.dataset import PREGRASP_ACTIONS, TrialStore, view_prefix
from preafford.learning.networks import (
    Module,
    ModuleConfig,
    canonical_turn,
    input_features,
    rotate_actions,
    rotz,
)
from preafford.learning.pointnet2 import Hierarchy, PointNet2Config, build_hierarchy, collate
from preafford.progress import tqdm
from preafford.sim.screen import grasp_hits, stranded

#: Shapes with shape % VAL_MODULO == VAL_REMAINDER are held out for validation.
VAL_MODULO = 5
VAL_REMAINDER = 4
#: Scale a (m) of the displacement penalty p_d (the official code's 0.15).
PENALTY_DISPLACEMENT_SCALE = 0.15
#: Scale b (rad) of the rotation penalty p_r.
PENALTY_ROTATION_SCALE = 1.0
#: The relay's labels in a pre-grasp run directory (resumable; see train_pregrasp).
RELAY_LABELS = "relay_labels.json"
#: Observations per relay batch, and how many trials the relay labels between writes of
#: the labels so far (an interrupt resumes there; a multiple of the batch).
RELAY_BATCH = 16
RELAY_SAVE_EVERY = 512
#: The verification writes the labels after this many checked pushes.
VERIFY_SAVE_EVERY = 64
#: Seeds of the verification's observations (offset from the trial index).
VERIFY_SEED = 7_000_000
#: A push is successful when the graspability rises by more than this.
PUSH_SUCCESS_RISE = 0.4
#: verify_top_up sizes its rounds by the pass rate so far, taken as at least this.
MIN_TOP_UP_PASS_RATE = 0.02
#: A successful validation action is covered when one of 20 proposals lies within this
#: geometric loss of it: 0.05 m for a push ((0.05 / 0.2)^2 in normalised units), 20
#: degrees for a grasp (chordal 4 (1 - cos 20 deg)) or a pivot's direction (2 (1 - cos)).
COVERAGE_DISTANCE = {
    "push": (0.05 / 0.2) ** 2,
    "grasp": 4 * (1 - math.cos(math.radians(20))),
    "pivot": 2 * (1 - math.cos(math.radians(20))),
}
#: Affordance training: object and environment points sampled per observation.
AFFORDANCE_OBJECT_POINTS = 48
AFFORDANCE_ENV_POINTS = 16


@dataclass(frozen=True)
class RelayConfig:
    """How the relay labels pushes: c2_hat (eq. 3) from the top n2 points by A2 with m2
    proposals of P2 each, and the reward of a push that ends the episode."""

    #: n2: the points with the highest A2 scores that are evaluated.
    top_points: int = 10
    #: m2: proposals per point.
    proposals: int = 10
    #: C1's target for an unsafe push (fell off, gripper hit the scene, blew up). Eq. 8
    #: gives it p_s = 0, the same 0 as a push that changes nothing; but an unsafe push
    #: ends the closed loop in failure while a useless one leaves another try, so C1 must
    #: rank it below. With 0, C1 preferred long pushes that reach the edge now and then and
    #: fall off more often (7 of 10 edge episodes ended with an unsafe push). Not in the
    #: paper; 0.0 restores eq. 8.
    unsafe_reward: float = -0.5
    #: Check every push the relay calls successful by executing the grasp module's best
    #: grasp (the one the closed loop would execute: necessity-check proposals after the
    #: collision check, on a fresh observation at ``verify_points``) on the stored state
    #: after the push; a push whose grasp fails is not a success, and its c2_after counts
    #: as 0. Not in the paper: c2_hat on 2,048-point training clouds rose by 0.4 for pushes
    #: that left the object ungraspable (against the wall, in a slot) far more often than
    #: for real ones. False: the paper's relay.
    verify_successes: bool = False
    #: Points of the verification's observation (the policy's inference resolution).
    verify_points: int = 4096
    #: Score 0 for every grasp proposal of c2_hat whose open gripper, swept along its
    #: approach, passes through observed points: the policy's own c2_hat
    #: (PolicyConfig.collision_check), so that C1 learns to raise the score the closed
    #: loop stops on. Without it c2_hat over-scores grasps with a finger in the table
    #: (on 400 training pushes it averaged 0.27 after the push against 0.07 with the
    #: check; Spearman 0.25 to the policy's c2_hat, 0.90 with the check). Measured and
    #: not adopted: relabelled so, the default data kept 161 verified successes of 341
    #: (against 270 of 1,256) and Ours fell from 37.3 / 26.7 % to 29.3 / 16.7 % (seed 0).
    #: False: the paper's eq. 3 as written.
    collision_check: bool = False
    #: With verify_successes: a safe push that was not verified (its c2_hat rose by 0.4 or
    #: less, so it never met the simulator) keeps no positive reward: C1 is taught only
    #: the gains a grasp confirmed and the losses, not the small rises of an over-confident
    #: c2_hat. Measured and not adopted: retrained so on the shipped data, C1's held-out
    #: AUC on successful pushes rose from 0.64 to 0.69, but Ours fell from 40.0 / 25.0 %
    #: to 29.3 / 21.7 % (seed 0; seed 1: 24.0 / 20.0 -> 22.7 / 10.0). False: eq. 8.
    verified_gain_only: bool = False
    #: The verification grasp's success rule (GraspConfig.max_slip, m; see
    #: CollectConfig.grasp_max_slip): the default is the rule the shipped model was
    #: trained with (config.LABEL_MAX_SLIP); None: the paper's lift and turn alone.
    verify_max_slip: float | None = LABEL_MAX_SLIP
    #: P1 (and C1's balanced batches) learn from at least this many pushes of the training
    #: shapes: when fewer pass the paper's bar (and the verification), the best-rewarded
    #: safe pushes with a positive reward top the set up (see top_up_successes; the
    #: validation shapes keep the paper's successes, so their metrics compare across runs).
    #: Not in the paper, whose P1 learns from successes alone: a from-nothing default run
    #: (2026-12-22) kept 110 verified successes of 16,000 pushes, its P1 covered 0.071 of
    #: the held-out successful pushes (the shipped model's, from 270: 0.415) and its policy
    #: grasped 22.0 / 20.8 % (shipped 62.0 / 58.3); re-trained with this floor (82
    #: training successes, 174 verified pushes added) P1 covered 0.429 and the policy
    #: grasped 48.7 / 34.2 % (README, Pipeline presets). A count, not a share: what a cVAE
    #: needs does not grow with the dataset. Replaces the earlier zero-success fallback
    #: (the best-rewarded 10 %). With verify_successes the top-up is verified too, best
    #: reward first, until the pushes it adds all passed (verify_top_up).
    min_proposal_pushes: int = 256
    #: A safe push after which the object is stuck (no probe push clear in the stored
    #: observation after it, preafford.sim.screen.stranded: pressed against a wall, sunk
    #: in a slot) gets ``unsafe_reward``, unless the verification's grasp lifted the
    #: object from there: the closed loop can neither push on from such a state nor, as
    #: a rule, grasp it, while c2_hat there is high (the shipped run's 14,778 safe pushes,
    #: 2026-12-24: 590 leave the object stuck; mean c2_after 0.20 stuck in the slot against
    #: 0.11, 0.14 against 0.10 at the wall), so eq. 8 rewarded the pushes that lead there.
    #: With the step limit of 20 it gave Ours 492 of 810 validation episodes against 473
    #: (README, Evaluation). Not in the paper; False: eq. 8 for every safe push.
    strand_check: bool = False

    def __post_init__(self) -> None:
        if self.top_points < 1 or self.proposals < 1:
            raise ValueError("RelayConfig.top_points and proposals must be >= 1")
        if self.min_proposal_pushes < 1:
            raise ValueError(
                f"RelayConfig.min_proposal_pushes must be >= 1 (P1 learns from those pushes), "
                f"got {self.min_proposal_pushes}"
            )
        check_max_slip(self.verify_max_slip, "RelayConfig.verify_max_slip")
        if self.verified_gain_only and not self.verify_successes:
            raise ValueError(
                "RelayConfig.verified_gain_only needs verify_successes=True: without the "
                "verification no gain is confirmed"
            )
        if not -1.0 <= self.unsafe_reward <= 0.0:
            raise ValueError(
                f"RelayConfig.unsafe_reward must lie in [-1, 0], got {self.unsafe_reward}"
            )


#: The c2_hat rule of the grasp module's validation (graspability_auc_hard): the relay's
#: defaults, n2 = 10 points x m2 = 10 proposals.
VALIDATION_C2 = RelayConfig()
#: The RelayConfig fields that change a relay label (its c2_hat, or the verification's
#: grasp rule; a labels file made with others is not resumed), and their value in files
#: written before they were stored.
C2_RULE_FIELDS = ("top_points", "proposals", "collision_check", "verify_max_slip")
LEGACY_C2_RULE = {"collision_check": False, "verify_max_slip": LABEL_MAX_SLIP}
#: Regression losses of a value critic (TrainConfig.value_loss).
VALUE_LOSSES = {
    "l1": lambda raw, y: (raw - y).abs().mean(),
    "mse": lambda raw, y: ((raw - y) ** 2).mean(),
}
#: The critic stage's weight average beside its checkpoint (torch tensors only).
AVERAGE_FILE = "weight_average.pt"
#: TrainConfig fields added after runs were written, at the value those runs used: a run
#: whose stored config lacks one resumes as if it had been set so.
TRAIN_ADDED_DEFAULTS = {"value_loss": "l1", "weight_average": 0.0}


@dataclass(frozen=True)
class TrainConfig:
    """One module's training run."""

    #: Module architecture (action space, backbone widths, heads).
    module: ModuleConfig = field(default_factory=ModuleConfig)
    #: Steps of the critic + proposal stage, of the proposal refinement on the frozen
    #: backbone (batches of successful trials only: in the first stage only ~1 in 4
    #: samples of a batch trains P), and of the affordance stage.
    critic_steps: int = 1500
    proposal_steps: int = 300
    affordance_steps: int = 400
    #: Observations per batch.
    batch_size: int = 16
    #: Adam learning rate and weight decay.
    lr: float = 1e-3
    weight_decay: float = 1e-5
    #: Weights of the critic and the proposal loss in the first stage, which trains the
    #: shared backbone. One of them 0 lets the backbone learn for the other head alone,
    #: as the paper's separate backbone of each network would (measured in the README's
    #: Deviations).
    critic_weight: float = 1.0
    proposal_weight: float = 1.0
    #: Turn each batch by a random angle about the vertical.
    rotate: bool = True
    #: Write a checkpoint every this many steps (and at the end of each stage).
    checkpoint_every: int = 200
    #: Validate every this many steps of the first stage.
    validate_every: int = 500
    #: Seed of initialisation, batch order, augmentation and cVAE noise.
    seed: int = 0
    #: "cpu" or "cuda" (the same code either way).
    device: str = "cpu"
    #: The success share training aims at (paper: 0.25, its datasets' 1:3): the grasp
    #: critic's class weight; for the pre-grasp module, the share of batch observations
    #: with a successful push (see ``balanced_draw``).
    target_success_share: float = 0.25
    #: Start from this module checkpoint's weights (a fine-tune, e.g. on on-policy data)
    #: instead of a fresh initialisation; its architecture must equal ``module``. Empty:
    #: train from scratch.
    init: str = ""
    #: The value (pre-grasp) critic's regression loss: "l1" (the paper's) or "mse". L1
    #: fits the conditional median of the reward, which is ~0 for every push whose
    #: chance of success is below one half (all of them, with relay labels), so C1 came
    #: out flat; the squared error fits the mean, the expected gain C1 is ranked by.
    value_loss: str = "l1"
    #: Decay of an exponential moving average of the weights over the critic + proposal
    #: stage (Polyak averaging; 0: off). Validation scores the averaged weights and the
    #: stage hands them on to the head stages, so the module does not carry the noise of
    #: its last batches (the grasp module's ``graspability_auc_hard`` swung by up to 0.13
    #: between checkpoints 500 steps apart). The decay ramps up as (1 + t) / (10 + t) at
    #: step t, so neither a fresh initialisation nor a fine-tune's ``init`` dominates.
    #: Off in every preset: measured, it did not narrow that spread (README, Measured and
    #: not adopted).
    weight_average: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.module, dict):
            object.__setattr__(self, "module", ModuleConfig.from_dict(self.module))
        for name in (
            "critic_steps",
            "affordance_steps",
            "batch_size",
            "checkpoint_every",
            "validate_every",
        ):
            if int(getattr(self, name)) < 0 or (name == "batch_size" and self.batch_size < 1):
                raise ValueError(f"TrainConfig.{name} must be a positive integer")
        weights = (self.critic_weight, self.proposal_weight)
        if not all(math.isfinite(w) and w >= 0 for w in weights) or not any(weights):
            raise ValueError(
                "TrainConfig.critic_weight and proposal_weight must be finite and >= 0, "
                f"and not both 0; got {weights}"
            )
        if not (self.lr > 0 and math.isfinite(self.lr)):
            raise ValueError("TrainConfig.lr must be a positive number, e.g. 1e-3")
        if self.device not in ("cpu", "cuda"):
            raise ValueError(f"TrainConfig.device must be 'cpu' or 'cuda', got {self.device!r}")
        if not 0.0 < self.target_success_share < 1.0:
            raise ValueError("TrainConfig.target_success_share must be in (0, 1)")
        if not 0.0 <= self.weight_average < 1.0:
            raise ValueError(
                "TrainConfig.weight_average must be in [0, 1) (0: off; e.g. 0.999), "
                f"got {self.weight_average}"
            )
        if self.value_loss not in VALUE_LOSSES:
            raise ValueError(
                f"TrainConfig.value_loss must be one of {', '.join(VALUE_LOSSES)}, "
                f"got {self.value_loss!r}"
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["module"] = self.module.to_dict()
        return d


# ---------------------------------------------------------------------------- data


@dataclass
class Example:
    """One observation with its K labelled actions (K = 1 for a push, the trial's grasps
    per state for a grasp): contact indices, network-side actions and labels."""

    xyz: np.ndarray  # (N, 3) float32, network frame
    normals: np.ndarray  # (N, 3) float32
    is_object: np.ndarray  # (N,) bool
    contacts: np.ndarray  # (K,) int64 point indices
    actions: np.ndarray  # (K, D) interface values (euler or displacement)
    labels: np.ndarray  # (K,) float32: success (grasp) or reward (push)
    successes: np.ndarray  # (K,) bool
    shape_key: tuple[str, int]
    #: A hard-to-grasp object (validation reports the critic on these separately).
    hard: bool = False

    def __post_init__(self) -> None:
        self.contacts = np.atleast_1d(np.asarray(self.contacts, np.int64))
        self.actions = np.asarray(self.actions, np.float32).reshape(len(self.contacts), -1)
        self.labels = np.atleast_1d(np.asarray(self.labels, np.float32))
        self.successes = np.atleast_1d(np.asarray(self.successes, bool))
        if not len(self.contacts) == len(self.labels) == len(self.successes):
            raise ValueError("Example: contacts, actions, labels and successes differ in length")


class ExampleSet:
    """Examples held in memory with their PointNet++ hierarchies (built once)."""

    def __init__(self, examples: list[Example], backbone: PointNet2Config, progress: bool) -> None:
        self.examples = examples
        #: Per example, the turn into the canonical frame (used when a module asks for it).
        self.turn = np.array([canonical_turn(e.xyz, e.is_object) for e in examples], np.float64)
        self.hierarchies: list[Hierarchy] = []
        for ex in tqdm(examples, desc="hierarchies", disable=not progress, unit="obs"):
            xyz = torch.from_numpy(ex.xyz)[None]
            self.hierarchies.append(build_hierarchy(xyz, backbone))

    def __len__(self) -> int:
        return len(self.examples)

    def batch(self, idx: np.ndarray, device: torch.device, angle: np.ndarray | None):
        exs = [self.examples[i] for i in idx]
        xyz = torch.from_numpy(np.stack([e.xyz for e in exs]))
        nrm = torch.from_numpy(np.stack([e.normals for e in exs]))
        if angle is not None:
            rz = rotz(torch.from_numpy(angle).float())
            xyz = xyz @ rz.transpose(1, 2)
            nrm = nrm @ rz.transpose(1, 2)
        obj = torch.from_numpy(np.stack([e.is_object for e in exs]))
        h = collate([self.hierarchies[i] for i in idx]).to(device)
        return (xyz.to(device), input_features(nrm, obj).to(device), h, obj.to(device))


def _turn_rows(space_name: str, actions: Tensor, angle: np.ndarray) -> Tensor:
    """(B, K, D) interface actions turned by the per-observation ``angle`` (B,)."""
    turn = torch.from_numpy(np.repeat(angle, actions.shape[1])).float().to(actions.device)
    flat = actions.reshape(-1, actions.shape[-1])
    return rotate_actions(space_name, flat, turn).reshape(actions.shape)


def is_validation(shape: int) -> bool:
    return shape % VAL_MODULO == VAL_REMAINDER


def load_grasp_examples(dirs: list[Path]) -> list[Example]:
    """One example per grasp trial with all its grasps (datasets from before
    ``grasps_per_state`` hold a single grasp in the trial's own fields), and one per
    further recorded view (CollectConfig.grasp_views) with the grasps seen in it."""
    store = TrialStore(dirs)
    if store.kind != "grasp":
        raise ValueError(f"{dirs}: expected grasp trials, got {store.kind}")
    out = []
    for i, m in enumerate(store.meta):
        grasps = m.get("grasps") or [m]
        views = [[g["contact_index"] for g in grasps]]
        views += [list(c) for c in zip(*(g.get("view_contacts", []) for g in grasps), strict=True)]
        for v, contacts in enumerate(views):
            seen = [j for j, c in enumerate(contacts) if v == 0 or c >= 0]
            if not seen:
                continue
            ok = [bool(grasps[j]["success"]) for j in seen]
            out.append(
                _example(
                    store,
                    i,
                    view_prefix(v),
                    [contacts[j] for j in seen],
                    [grasps[j]["euler"] for j in seen],
                    np.asarray(ok, np.float32),
                    ok,
                    m,
                )
            )
    return out


def _example(
    store: TrialStore, i: int, prefix: str, contacts, actions, labels, successes, meta: dict
) -> Example:
    """Trial ``i``'s observation (array keys with ``prefix``) with its labelled actions."""
    a = store.arrays(i, [f"{prefix}points", f"{prefix}normals", f"{prefix}is_object"])
    return Example(
        a[f"{prefix}points"].astype(np.float32),
        a[f"{prefix}normals"].astype(np.float32),
        a[f"{prefix}is_object"].astype(bool),
        contacts,
        actions,
        labels,
        successes,
        (meta["category"], int(meta["shape"])),
        bool(meta.get("hard", False)),
    )


def _rows(examples: list[Example], idx: np.ndarray):
    """The labelled actions of examples ``idx``, padded to the largest K:
    contacts (B, K), actions (B, K, D), labels (B, K), successes (B, K), valid (B, K)."""
    exs = [examples[i] for i in idx]
    k = max(len(e.contacts) for e in exs)
    d = exs[0].actions.shape[1]
    contacts = np.zeros((len(exs), k), np.int64)
    actions = np.zeros((len(exs), k, d), np.float32)
    labels = np.zeros((len(exs), k), np.float32)
    successes = np.zeros((len(exs), k), bool)
    valid = np.zeros((len(exs), k), bool)
    for j, e in enumerate(exs):
        n = len(e.contacts)
        contacts[j, :n], actions[j, :n], labels[j, :n] = e.contacts, e.actions, e.labels
        successes[j, :n], valid[j, :n] = e.successes, True
    return contacts, actions, labels, successes, valid


# ---------------------------------------------------------------------------- training


class _WeightAverage:
    """An exponential moving average of a module's weights (``TrainConfig.weight_average``):
    floating-point parameters and buffers are averaged, integer buffers (batch-norm step
    counts) follow the module."""

    def __init__(self, decay: float, values: dict[str, Tensor]) -> None:
        self.decay = decay
        self.values = {k: v.detach().clone() for k, v in values.items()}

    @torch.no_grad()
    def update(self, module: Module, step: int) -> None:
        """Fold in the weights after ``step`` (1-based) optimiser steps."""
        keep = min(self.decay, (1.0 + step) / (10.0 + step))
        for name, value in module.state_dict().items():
            avg = self.values[name]
            if avg.is_floating_point():
                avg.lerp_(value, 1.0 - keep)
            else:
                avg.copy_(value)

    @contextmanager
    def applied(self, module: Module):
        """The module holds the averaged weights inside the block, its own after it."""
        own = {k: v.detach().clone() for k, v in module.state_dict().items()}
        module.load_state_dict(self.values)
        try:
            yield module
        finally:
            module.load_state_dict(own)


class _Run:
    """Shared loop machinery: optimiser, checkpoints, resume."""

    def __init__(self, cfg: TrainConfig, out: Path, meta: dict, progress: bool) -> None:
        self.cfg = cfg
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.device = torch.device(cfg.device)
        if self.device.type == "cuda" and not torch.cuda.is_available():
            raise ValueError("--device cuda was asked for but no CUDA device is available")
        self.progress = progress
        self.meta = meta
        torch.manual_seed(cfg.seed)
        self.module = Module(cfg.module).to(self.device)
        self.state = {"stage": "critic", "step": 0, "history": []}
        #: The batch and sampling generators (bind_generators); saved with each checkpoint
        #: so that a resumed run draws what the uninterrupted one would have.
        self.generators: tuple[np.random.Generator, torch.Generator] | None = None
        self.saved_generators: dict | None = None
        if cfg.init and not (self.out / "train_state.json").exists():
            start = load_module(cfg.init, action=cfg.module.action, device=self.device)
            if start.config != cfg.module:
                raise ValueError(
                    f"TrainConfig.init {cfg.init} is a {start.config.to_dict()} module, not the "
                    f"{cfg.module.to_dict()} this run trains; start from a module of this layout"
                )
            self.module.load_state_dict(start.state_dict())
        resumed = self._resume()
        #: The critic stage's weight average (None when off or after that stage): a
        #: resumed run goes on with the one saved beside its checkpoint.
        self.average: _WeightAverage | None = None
        if cfg.weight_average and self.state["stage"] == "critic":
            saved = self.out / AVERAGE_FILE
            values = (
                torch.load(saved, weights_only=True, map_location=self.device)
                if resumed and saved.exists()
                else self.module.state_dict()
            )
            self.average = _WeightAverage(cfg.weight_average, values)

    @property
    def ckpt(self) -> Path:
        return self.out / "module"

    def _resume(self) -> bool:
        """Load the checkpoint's weights and state, if there is one (returns whether)."""
        state_file = self.out / "train_state.json"
        if not state_file.exists():
            return False
        state = json.loads(state_file.read_text())
        stored = {**TRAIN_ADDED_DEFAULTS, **state.get("config", {})}
        if stored != json.loads(json.dumps(self.cfg.to_dict())):
            raise ValueError(
                f"{self.out} holds a run with a different configuration; use a new --out"
            )
        trials = state.get("trials")
        if trials is not None and trials != self.meta.get("trials"):
            # The dataset grew (or shrank) since: a finished run would be returned stale.
            raise ValueError(
                f"{self.out} holds a run on {trials} trials, the data now has "
                f"{self.meta.get('trials')}; use a new --out"
            )
        labels = state.get("labels_sha256")
        if labels is not None and labels != self.meta.get("labels_sha256"):
            raise ValueError(
                f"{self.out} holds a run on other labels (another relay rule or "
                "verification); use a new --out"
            )
        loaded = load_module(self.ckpt, action=self.cfg.module.action, device=self.device)
        self.module.load_state_dict(loaded.state_dict())
        self.state = state["state"]
        self.saved_generators = state.get("generators")
        opt = self.out / "optimizer.pt"
        self.opt_state = torch.load(opt, weights_only=True) if opt.exists() else None
        return True

    def bind_generators(self) -> tuple[np.random.Generator, torch.Generator]:
        """The run's numpy (batches, affordance points) and torch (proposal noise)
        generators: seeded from the config, or where the checkpoint left them. A
        checkpoint written before they were saved resumes them seeded by its step."""
        step = self.state["step"]
        gen = np.random.default_rng([self.cfg.seed, step, 7])
        tgen = torch.Generator(device=self.device).manual_seed(self.cfg.seed + step)
        saved = self.saved_generators
        if saved is not None:
            gen.bit_generator.state = saved["numpy"]
            raw = base64.b64decode(saved["torch"])
            tgen.set_state(torch.frombuffer(bytearray(raw), dtype=torch.uint8))
        self.generators = (gen, tgen)
        return gen, tgen

    def save(self, optimizer: torch.optim.Optimizer | None) -> None:
        save_module(
            self.ckpt, self.module, self.cfg.module, {**self.meta, "train_state": self.state}
        )
        if optimizer is not None:
            torch.save(optimizer.state_dict(), self.out / "optimizer.pt")
        if self.average is not None:
            torch.save(self.average.values, self.out / AVERAGE_FILE)
        record = {
            "config": json.loads(json.dumps(self.cfg.to_dict())),
            "trials": self.meta.get("trials"),
            "labels_sha256": self.meta.get("labels_sha256"),
            "state": self.state,
        }
        if self.generators is not None:
            gen, tgen = self.generators
            raw = tgen.get_state().cpu().numpy().tobytes()
            record["generators"] = {
                "numpy": gen.bit_generator.state,
                "torch": base64.b64encode(raw).decode("ascii"),
            }
        tmp = self.out / "train_state.json.tmp"
        tmp.write_text(json.dumps(record, indent=1))
        tmp.replace(self.out / "train_state.json")

    def optimizer(self, params) -> torch.optim.Optimizer:
        opt = torch.optim.Adam(params, lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)
        saved = getattr(self, "opt_state", None)
        if saved is not None:
            try:
                opt.load_state_dict(saved)
            except ValueError:
                pass  # the other stage's optimiser: start afresh
            self.opt_state = None
        return opt


def _features_at(module: Module, xyz, feats, h, idx: Tensor) -> tuple[Tensor, Tensor]:
    """Point features and positions at ``idx`` (B, K) -> (B, K, F), (B, K, 3)."""
    f = module.features(xyz, feats, h)
    rows = torch.arange(xyz.shape[0], device=xyz.device)[:, None]
    return f[rows, idx], xyz[rows, idx]


def _affordance_targets(
    module: Module, fk: Tensor, pk: Tensor, on_object: Tensor, gen: torch.Generator
) -> Tensor:
    """a_hat: the mean critic score of n proposals, in [0, 1], and 0 off the object."""
    target = module.affordance_labels(fk, pk, generator=gen)
    if module.action_space.critic_output == "value":
        target = target.clamp(0.0, 1.0)
    return torch.where(on_object, target, torch.zeros_like(target))


def _head_stage(
    run: _Run, module: Module, head: str, steps: int, loss_fn, progress: bool, space_name: str
) -> None:
    """Train one head on the frozen backbone for ``steps`` (resumable) steps."""
    _freeze_all_but(module, head)
    opt = run.optimizer(module.head_parameters(head))
    bar = tqdm(
        total=steps, initial=run.state["step"], disable=not progress, desc=f"{space_name}: {head}"
    )
    while run.state["step"] < steps:
        loss = loss_fn()
        opt.zero_grad()
        loss.backward()
        opt.step()
        run.state["step"] += 1
        bar.update(1)
        bar.set_postfix(loss=f"{loss.item():.3f}", refresh=False)
        if run.state["step"] % run.cfg.checkpoint_every == 0:
            run.save(opt)
    bar.close()


def _freeze_all_but(module: Module, head: str) -> None:
    """Eval mode (frozen batch-norm statistics) with gradients for one head only."""
    module.eval()
    for p in module.parameters():
        p.requires_grad_(False)
    for p in module.head_parameters(head):
        p.requires_grad_(True)


def _sample_affordance_points(obj: Tensor, gen: np.random.Generator) -> Tensor:
    """(B, N) object flags -> (B, K) indices: object points first, then environment."""
    out = []
    for row in obj.cpu().numpy():
        o, e = np.flatnonzero(row), np.flatnonzero(~row)
        pick_o = gen.choice(o, AFFORDANCE_OBJECT_POINTS, replace=len(o) < AFFORDANCE_OBJECT_POINTS)
        pick_e = (
            gen.choice(e, AFFORDANCE_ENV_POINTS, replace=len(e) < AFFORDANCE_ENV_POINTS)
            if len(e)
            else pick_o[:AFFORDANCE_ENV_POINTS]
        )
        out.append(np.concatenate([pick_o, pick_e]))
    return torch.from_numpy(np.stack(out)).long()


def balanced_draw(has_success: np.ndarray, share: float, critic_output: str) -> np.ndarray | None:
    """Per-observation draw probabilities that give a value (pre-grasp) critic's batches
    ``share`` observations with a successful action; None: draw uniformly.

    The paper's datasets hold successes and failures 1:3; relay labels give far fewer
    successful pushes (~6 % here) and most rewards are ~0, so an L1 regression on them
    learns the median, 0, for every push. The grasp critic (BCE) is balanced by its
    class weight instead."""
    n_ok = int(has_success.sum())
    if critic_output != "value" or n_ok == 0 or n_ok == len(has_success):
        return None
    if n_ok / len(has_success) >= share:
        return None
    return np.where(has_success, share / n_ok, (1.0 - share) / (len(has_success) - n_ok))


def train_module(
    examples: list[Example],
    cfg: TrainConfig,
    out: Path,
    meta: dict | None = None,
    progress: bool = True,
    validate=None,
) -> dict:
    """Train one module (critic + proposal, then affordance); returns the final metrics."""
    space = cfg.module.action_space
    space_name = cfg.module.action
    train_ex = [e for e in examples if not is_validation(e.shape_key[1])]
    val_ex = [e for e in examples if is_validation(e.shape_key[1])]
    if not train_ex:
        raise ValueError("no training examples (all shapes are held out?)")
    run = _Run(
        cfg,
        out,
        {**(meta or {}), "train_examples": len(train_ex), "val_examples": len(val_ex)},
        progress,
    )
    module, dev = run.module, run.device
    if run.state["stage"] == "done":
        return run.state.get("final", {})
    data = ExampleSet(train_ex, cfg.module.backbone, progress)
    val = ExampleSet(val_ex, cfg.module.backbone, progress) if val_ex and validate else None
    gen, tgen = run.bind_generators()
    success = np.concatenate([e.successes for e in train_ex])
    pos_weight = None
    if space_name == "grasp" and 0 < success.mean() < 1:
        share = success.mean()
        # Reweight so positives count as if they were target_success_share of the data.
        w = (cfg.target_success_share / (1 - cfg.target_success_share)) * (1 - share) / share
        pos_weight = torch.tensor(float(w), device=dev)
    metrics: dict = {}

    has_success = np.array([e.successes.any() for e in train_ex])
    with_success = np.flatnonzero(has_success)
    draw = balanced_draw(has_success, cfg.target_success_share, space.critic_output)

    def batch(angle_on: bool, only_successes: bool = False):
        """B observations and their labelled actions: contact (B, K), act (B, K, D),
        label / ok / valid (B, K)."""
        if only_successes:
            idx = with_success[gen.integers(0, len(with_success), cfg.batch_size)]
        elif draw is not None:
            idx = gen.choice(len(data), cfg.batch_size, p=draw)
        else:
            idx = gen.integers(0, len(data), cfg.batch_size)
        if cfg.module.frame == "canonical":
            # The object's heading is factored out; only the axis' half turn is random.
            flip = math.pi * gen.integers(0, 2, cfg.batch_size) if cfg.rotate and angle_on else 0.0
            angle = data.turn[idx] + flip
        elif cfg.rotate and angle_on:
            angle = gen.uniform(-math.pi, math.pi, cfg.batch_size)
        else:
            angle = None
        xyz, feats, h, obj = data.batch(idx, dev, angle)
        contact, act, label, ok, valid = (torch.from_numpy(a).to(dev) for a in _rows(train_ex, idx))
        if angle is not None:
            act = _turn_rows(space_name, act, angle)
        return xyz, feats, h, obj, contact, act, label, ok & valid, valid

    if run.state["stage"] == "critic":
        module.train()
        opt = run.optimizer(module.parameters())
        bar = tqdm(
            total=cfg.critic_steps,
            initial=run.state["step"],
            disable=not progress,
            desc=f"{space_name}: critic+proposal",
        )
        while run.state["step"] < cfg.critic_steps:
            xyz, feats, h, obj, contact, act, y, ok, valid = batch(True)
            f_c, p_c = _features_at(module, xyz, feats, h, contact)
            f_c, p_c, net_act = f_c[valid], p_c[valid], space.encode(act[valid])
            y, ok = y[valid], ok[valid]
            raw = module.critic_raw(f_c, p_c, net_act[:, None, :])[:, 0]
            if space.critic_output == "probability":
                loss_c = torch.nn.functional.binary_cross_entropy_with_logits(
                    raw, y, pos_weight=pos_weight
                )
            else:
                loss_c = VALUE_LOSSES[cfg.value_loss](raw, y)
            loss_p = torch.zeros((), device=dev)
            if ok.any():
                loss_p = module.proposal_loss(f_c[ok], p_c[ok], net_act[ok], tgen)
            # A head weighted 0 is left out of the graph: no gradient, so Adam's weight
            # decay does not move it either.
            terms = ((cfg.critic_weight, loss_c), (cfg.proposal_weight, loss_p))
            loss = sum((w * term for w, term in terms if w), torch.zeros((), device=dev))
            opt.zero_grad()
            if loss.requires_grad:
                loss.backward()
                opt.step()
            run.state["step"] += 1
            if run.average is not None:
                run.average.update(module, run.state["step"])
            bar.update(1)
            bar.set_postfix(
                critic=f"{loss_c.item():.3f}", proposal=f"{loss_p.item():.3f}", refresh=False
            )
            step = run.state["step"]
            if val is not None and (step % cfg.validate_every == 0 or step == cfg.critic_steps):
                with run.average.applied(module) if run.average else nullcontext():
                    metrics = validate(module, val, val_ex, dev)
                run.state["history"].append({"step": step, **metrics})
                module.train()
            if step % cfg.checkpoint_every == 0 or step == cfg.critic_steps:
                run.save(opt)
        bar.close()
        if run.average is not None:  # the head stages build on the averaged weights
            module.load_state_dict(run.average.values)
            run.average = None
        run.state.update(stage="proposal", step=0)
        run.save(None)
        (run.out / AVERAGE_FILE).unlink(missing_ok=True)

    if run.state["stage"] == "proposal":

        def proposal_loss() -> Tensor:
            xyz, feats, h, _, contact, act, _, ok, _ = batch(True, only_successes=True)
            with torch.no_grad():
                f_c, p_c = _features_at(module, xyz, feats, h, contact)
            return module.proposal_loss(f_c[ok], p_c[ok], space.encode(act[ok]), tgen)

        steps = cfg.proposal_steps if len(with_success) else 0
        _head_stage(run, module, "proposal", steps, proposal_loss, progress, space_name)
        run.state.update(stage="affordance", step=0)
        run.save(None)

    if run.state["stage"] == "affordance":

        def affordance_loss() -> Tensor:
            xyz, feats, h, obj, *_ = batch(True)
            with torch.no_grad():
                f = module.features(xyz, feats, h)
                pick = _sample_affordance_points(obj, gen).to(dev)
                rows = torch.arange(xyz.shape[0], device=dev)[:, None]
                fk, pk = f[rows, pick], xyz[rows, pick]
                target = _affordance_targets(module, fk, pk, obj[rows, pick], tgen)
            return (module.affordance(fk, pk) - target).abs().mean()

        _head_stage(
            run, module, "affordance", cfg.affordance_steps, affordance_loss, progress, space_name
        )
        if val is not None:
            metrics = validate(module, val, val_ex, dev, affordance=True)
            run.state["history"].append({"step": "final", **metrics})
        run.state.update(stage="done", step=0, final=metrics)
        run.save(None)
    return run.state.get("final", metrics)


# ---------------------------------------------------------------------------- validation


def _auc(scores: np.ndarray, labels: np.ndarray) -> float | None:
    """Area under the ROC curve; None when one class is missing."""
    pos, neg = scores[labels], scores[~labels]
    if len(pos) == 0 or len(neg) == 0:
        return None
    ranks = np.argsort(np.argsort(np.concatenate([pos, neg]))) + 1
    return float((ranks[: len(pos)].sum() - len(pos) * (len(pos) + 1) / 2) / (len(pos) * len(neg)))


def _spearman(a: np.ndarray, b: np.ndarray) -> float | None:
    """Rank correlation (average ranks for ties); None when either side is constant."""
    from scipy.stats import spearmanr

    if len(a) < 2 or np.ptp(a) == 0 or np.ptp(b) == 0:
        return None
    return float(spearmanr(a, b).statistic)


@torch.no_grad()
def validate_module(
    module: Module,
    val: ExampleSet,
    val_ex: list[Example],
    dev: torch.device,
    affordance: bool = False,
    coverage_proposals: int = 20,
) -> dict:
    """Critic accuracy / AUC and c2_hat's state-level AUC on hard objects (grasp) or
    L1 and ranking (push), proposal coverage, affordance L1."""
    module.eval()
    space = module.action_space
    scores, labels, cover, aff, hard, good, c2_hat = [], [], [], [], [], [], []
    gen = torch.Generator(device=dev).manual_seed(0)
    # Its own noise, so that the other metrics draw as they did before c2_hat was added.
    c2_gen = torch.Generator(device=dev).manual_seed(1)
    for start in range(0, len(val), 16):
        idx = np.arange(start, min(len(val), start + 16))
        angle = val.turn[idx] if module.config.frame == "canonical" else None
        xyz, feats, h, obj = val.batch(idx, dev, angle)
        contact, act, label, ok, valid = (torch.from_numpy(a).to(dev) for a in _rows(val_ex, idx))
        if angle is not None:
            act = _turn_rows(space.name, act, angle)
        f = module.features(xyz, feats, h)
        if space.critic_output == "probability":
            c2 = graspability(module, xyz, feats, h, obj, VALIDATION_C2, c2_gen, f)
            c2_hat.append(c2.cpu().numpy())
        rows = torch.arange(len(idx), device=dev)
        f_c, p_c = f[rows[:, None], contact][valid], xyz[rows[:, None], contact][valid]
        act, ok = act[valid], ok[valid]
        scores.append(module.critic(f_c, p_c, space.encode(act)[:, None, :])[:, 0].cpu().numpy())
        labels.append(label[valid].cpu().numpy())
        good.append(ok.cpu().numpy())
        hard.append(np.repeat([val_ex[i].hard for i in idx], valid.sum(1).cpu().numpy()))
        if ok.any():
            props = module.propose(f_c[ok], p_c[ok], coverage_proposals, gen)
            target = space.encode(act[ok])[:, None, :].expand_as(props)
            d = space.geometric_loss(props, target).min(-1).values.cpu().numpy()
            cover.append(d)
        if affordance:
            pick = _sample_affordance_points(obj, np.random.default_rng(start)).to(dev)
            r = rows[:, None]
            fk, pk = f[r, pick], xyz[r, pick]
            target = _affordance_targets(module, fk, pk, obj[r, pick], gen)
            aff.append((module.affordance(fk, pk) - target).abs().mean().item())
    s, y = np.concatenate(scores), np.concatenate(labels)
    out: dict = {"val_examples": len(val)}
    if space.critic_output == "probability":
        yb = y > 0.5
        out["critic_accuracy"] = float(((s > 0.5) == yb).mean())
        out["critic_auc"] = _auc(s, yb)
        # Within hard objects: whether the critic tells the grasps of one kind of object
        # apart (the overall AUC is dominated by easy-vs-hard).
        hb = np.concatenate(hard)
        out["critic_auc_hard"] = _auc(s[hb], yb[hb])
        out["val_success_share"] = float(yb.mean())
        # Per state, not per grasp: whether c2_hat (eq. 3, the relay's and the necessity
        # check's score, through A2 and P2) ranks the hard-object states where a recorded
        # grasp lifted the object above those where none did. A critic can rank recorded
        # grasps well (critic_auc_hard 0.94) while c2_hat ranks states at chance (0.48):
        # then the relay starves (README, Pipeline presets).
        state_ok = np.array([e.successes.any() for e in val_ex])
        state_hard = np.array([e.hard for e in val_ex])
        c2 = np.concatenate(c2_hat)
        out["graspability_auc_hard"] = _auc(c2[state_hard], state_ok[state_hard])
    else:
        out["critic_l1"] = float(np.abs(s - y).mean())
        # Whether C1 ranks pushes as the relay did: the successful ones above the rest,
        # and the rewards in order (an L1 fit can be small while ranking nothing).
        out["critic_auc_success"] = _auc(s, np.concatenate(good).astype(bool))
        out["critic_spearman"] = _spearman(s, y)
    if cover:
        d = np.concatenate(cover)
        out["proposal_coverage"] = float((d < COVERAGE_DISTANCE[space.name]).mean())
        out["proposal_min_distance_median"] = float(np.median(d))
    if aff:
        out["affordance_l1"] = float(np.mean(aff))
    return out


# ---------------------------------------------------------------------------- relay


@torch.no_grad()
def graspability(
    module: Module,
    xyz: Tensor,
    feats: Tensor,
    h: Hierarchy,
    obj: Tensor,
    cfg: RelayConfig,
    gen: torch.Generator | None = None,
    features: Tensor | None = None,
) -> Tensor:
    """c2_hat (eq. 3) per cloud: mean C2 over the top n2 object points by A2 x m2
    proposals of P2. xyz (B, N, 3) ... -> (B,)."""
    f = module.features(xyz, feats, h) if features is None else features
    a = module.affordance(f, xyz)
    a = torch.where(obj, a, torch.full_like(a, -1.0))
    k = min(cfg.top_points, xyz.shape[1])
    top = a.topk(k, dim=1).indices  # (B, k)
    rows = torch.arange(xyz.shape[0], device=xyz.device)[:, None]
    fk, pk = f[rows, top].reshape(-1, f.shape[-1]), xyz[rows, top].reshape(-1, 3)
    props = module.propose(fk, pk, cfg.proposals, gen)
    c = module.critic(fk, pk, props)  # (B*k, m)
    if cfg.collision_check:
        # Decoded in the clouds' own frame (a turn about the vertical and a shift of the
        # world), which is all the sweep needs.
        euler = module.action_space.decode(props).view(len(xyz), k, cfg.proposals, -1)
        pts, idx, e = xyz.cpu().numpy(), top.cpu().numpy(), euler.cpu().numpy()
        free = ~np.stack([grasp_hits(pts[b], idx[b], e[b]) for b in range(len(xyz))])
        c = c * torch.from_numpy(free.reshape(c.shape)).to(c)
    return c.view(xyz.shape[0], -1).mean(-1)


def relay_labels(
    grasp_module: Module,
    dirs: list[Path],
    cfg: RelayConfig,
    device: str = "cpu",
    progress: bool = True,
    batch: int | None = None,
    skip: set[int] = frozenset(),
    on_rows: Callable[[list[dict]], None] | None = None,
    rows_every: int | None = None,
) -> list[dict]:
    """Label every pre-grasp trial with c2_hat before/after, the penalties and the reward.

    Trials whose index is in ``skip`` (already labelled) are left out; ``on_rows`` gets
    the rows labelled so far every ``rows_every`` trials, so that an interrupted relay
    can resume.
    """
    store = TrialStore(dirs)
    if store.kind not in PREGRASP_ACTIONS:
        raise ValueError(f"{dirs}: expected pre-grasp or pivot trials, got {store.kind}")
    batch = batch or RELAY_BATCH
    rows_every = rows_every or RELAY_SAVE_EVERY
    dev = torch.device(device)
    grasp_module = grasp_module.to(dev).eval()
    bb = grasp_module.config.backbone
    gen = torch.Generator(device=dev)
    rows: list[dict] = []
    keys = [
        "before_points",
        "before_normals",
        "before_is_object",
        "after_points",
        "after_normals",
        "after_is_object",
    ]
    todo = [i for i, m in enumerate(store.meta) if m["index"] not in skip]
    since_saved = 0
    for start in tqdm(range(0, len(todo), batch), desc="relay labels", disable=not progress):
        idx = todo[start : start + batch]
        # cVAE noise seeded by the batch's first trial: a resumed relay labels the
        # remaining batches exactly as an uninterrupted one.
        gen.manual_seed(int(store.meta[idx[0]]["index"]))
        arrs = [store.arrays(i, keys) for i in idx]
        scores = {"before": np.zeros(len(idx)), "after": np.zeros(len(idx))}
        for when in ("before", "after"):
            valid = [
                j
                for j, i in enumerate(idx)
                if when == "before" or store.meta[i].get("observed_after")
            ]
            if not valid:
                continue
            xyz = torch.from_numpy(
                np.stack([arrs[j][f"{when}_points"] for j in valid]).astype(np.float32)
            ).to(dev)
            nrm = torch.from_numpy(
                np.stack([arrs[j][f"{when}_normals"] for j in valid]).astype(np.float32)
            ).to(dev)
            obj = torch.from_numpy(np.stack([arrs[j][f"{when}_is_object"] for j in valid])).to(dev)
            if grasp_module.config.frame == "canonical":
                turn = [
                    canonical_turn(p, o)
                    for p, o in zip(xyz.cpu().numpy(), obj.cpu().numpy(), strict=True)
                ]
                rz = rotz(torch.tensor(turn, dtype=torch.float32)).to(dev)
                xyz, nrm = xyz @ rz.transpose(1, 2), nrm @ rz.transpose(1, 2)
            h = build_hierarchy(xyz, bb)
            c2 = graspability(grasp_module, xyz, input_features(nrm, obj), h, obj, cfg, gen)
            scores[when][valid] = c2.cpu().numpy()
        for j, i in enumerate(idx):
            m = store.meta[i]
            before, after = float(scores["before"][j]), float(scores["after"][j])
            p = push_penalty(m)
            rows.append(
                {
                    "index": m["index"],
                    "c2_before": before,
                    "c2_after": after,
                    "penalty": p,
                    "reward": push_reward(m, before, after, cfg),
                    "success": bool(p > 0 and after - before > PUSH_SUCCESS_RISE),
                }
            )
        since_saved += len(idx)
        if on_rows is not None and since_saved >= rows_every:
            on_rows(rows)
            since_saved = 0
    return rows


def push_penalty(meta: dict) -> float:
    """p = p_d * p_r * p_s of one pre-grasp trial (see the module docstring)."""
    if not meta.get("safe", False) or not meta.get("observed_after", False):
        return 0.0
    p_d = math.exp(-float(meta["gripper_object_displacement"]) / PENALTY_DISPLACEMENT_SCALE)
    p_r = math.exp(-abs(float(meta["yaw_change"])) / PENALTY_ROTATION_SCALE)
    return p_d * p_r


def push_reward(meta: dict, c2_before: float, c2_after: float, cfg: RelayConfig) -> float:
    """C1's target: p * (c2_after - c2_before) (eq. 8), or ``cfg.unsafe_reward`` for a
    push that was not safe."""
    if not meta.get("safe", False):
        return cfg.unsafe_reward
    return push_penalty(meta) * (c2_after - c2_before)


def label_outcome(meta: dict, row: dict, cfg: RelayConfig) -> tuple[float, bool]:
    """(reward, success) of one labelled trial; a success the verification refuted
    (``row["verified"] is False``) is no success and its c2_after counts as 0."""
    refuted = cfg.verify_successes and row.get("verified") is False
    after = 0.0 if refuted else float(row["c2_after"])
    success = bool(row["success"]) and not refuted
    reward = push_reward(meta, float(row["c2_before"]), after, cfg)
    if cfg.verified_gain_only and not success:
        reward = min(reward, 0.0)
    if cfg.strand_check and row.get("stranded") and row.get("verified") is not True:
        return cfg.unsafe_reward, False
    return reward, success


def mark_stranded(
    dirs: list[Path],
    labels: list[dict],
    progress: bool = True,
    on_rows: Callable[[list[dict]], None] | None = None,
) -> list[dict]:
    """Set ``stranded`` (RelayConfig.strand_check) on every row of a safe, observed push
    that lacks it, from the stored observation after the push; ``on_rows(labels)`` is
    called now and then so that an interrupted pass resumes. Returns ``labels`` (updated
    in place)."""
    store = TrialStore(dirs)
    position = {m["index"]: i for i, m in enumerate(store.meta)}
    observed = {m["index"] for m in store.meta if m.get("safe") and m.get("observed_after")}
    todo = [r for r in labels if "stranded" not in r and r["index"] in observed]
    keys = ["after_points", "after_is_object"]
    for n, row in enumerate(tqdm(todo, desc="strand check", disable=not progress), 1):
        a = store.arrays(position[row["index"]], keys)
        seen = np.asarray(a["after_is_object"], bool)
        # An object out of view after the push tells nothing about being stuck.
        row["stranded"] = bool(seen.any()) and stranded(a["after_points"], seen)
        if on_rows is not None and n % RELAY_SAVE_EVERY == 0:
            on_rows(labels)
    if on_rows is not None and todo:
        on_rows(labels)
    return labels


@dataclass(frozen=True)
class _VerifyJob:
    """What a verification worker needs (picklable)."""

    dirs: tuple[str, ...]
    grasp_model: str
    n_points: int
    max_slip: float | None


@lru_cache(maxsize=2)
def _verify_store(dirs: tuple[str, ...]) -> TrialStore:
    return TrialStore([Path(d) for d in dirs])


def verify_push(job: _VerifyJob, position: int) -> tuple[int, bool]:
    """(trial index, whether the grasp module's best grasp succeeds after the push)."""
    from preafford.learning.collect import cached_object, cached_scene, proposal_grasps
    from preafford.sim.camera import CameraConfig, observe
    from preafford.sim.primitives import grasp
    from preafford.sim.state import ObjectState

    store = _verify_store(job.dirs)
    m = store.meta[position]
    s = np.asarray(store.arrays(position, ["state_after"])["state_after"], np.float64)
    scene, obj = cached_scene(m["scene"], m["scene_seed"]), cached_object(m["category"], m["shape"])
    state = ObjectState(tuple(map(float, s[:3])), tuple(map(float, s[3:])))
    try:
        seed = VERIFY_SEED + int(m["index"])
        obs = observe(scene, obj, state, seed=seed, config=CameraConfig(n_points=job.n_points))
        best = proposal_grasps(job.grasp_model, obs, 1)
        sim = labelling_sim(job.max_slip)
        ok = bool(best) and grasp(scene, obj, state, best[0][1], sim).success
    except ValueError:  # no view of the object, a grasp off its surface: not graspable
        ok = False
    return int(m["index"]), ok


def verify_successes(
    dirs: list[Path],
    grasp_model: Path,
    labels: list[dict],
    cfg: RelayConfig,
    workers: int = 0,
    progress: bool = True,
    on_rows: Callable[[list[dict]], None] | None = None,
    rows: list[dict] | None = None,
) -> list[dict]:
    """Set ``verified`` on every successful row that lacks it (see
    RelayConfig.verify_successes), or on ``rows`` of ``labels``; ``on_rows(labels)`` is
    called now and then so that an interrupted verification resumes. Returns ``labels``
    (updated in place)."""
    import os

    from preafford.learning.collect import Trial, _local_results

    store = TrialStore(dirs)
    position = {m["index"]: i for i, m in enumerate(store.meta)}
    pool = [r for r in labels if r["success"]] if rows is None else rows
    todo = [r for r in pool if "verified" not in r]
    if not todo:
        return labels
    by_index = {r["index"]: r for r in todo}
    job = _VerifyJob(
        tuple(str(d) for d in dirs), str(grasp_model), cfg.verify_points, cfg.verify_max_slip
    )
    workers = workers or os.cpu_count() or 1
    results = _local_results(job, [position[r["index"]] for r in todo], workers, verify_push)
    bar = tqdm(total=len(todo), desc="verify pushes", disable=not progress)
    for n, result in enumerate(results, 1):
        if isinstance(result, Trial):  # the check killed its process twice: not verified
            index, ok = int(store.meta[result.meta["index"]]["index"]), False
        else:
            index, ok = result
        by_index[index]["verified"] = ok
        bar.update(1)
        if on_rows is not None and n % VERIFY_SAVE_EVERY == 0:
            on_rows(labels)
    bar.close()
    if on_rows is not None:
        on_rows(labels)
    return labels


def top_up_order(rewards, successes) -> np.ndarray:
    """Positions of the pushes a top-up may add, best first: no success and a positive
    reward (so neither unsafe nor refuted), ranked by the reward as training stores it
    (Example.labels, float32); ties go to the earlier push. verify_top_up and
    top_up_successes both rank by it, so the pushes verified are the pushes added."""
    r = np.asarray(rewards, np.float32)
    idx = np.flatnonzero(~np.asarray(successes, bool) & (r > 0))
    return idx[np.argsort(-r[idx], kind="stable")]


def verify_top_up(
    dirs: list[Path],
    grasp_model: Path,
    labels: list[dict],
    cfg: RelayConfig,
    workers: int = 0,
    progress: bool = True,
    on_rows: Callable[[list[dict]], None] | None = None,
) -> list[dict]:
    """Verify, best reward first, the safe pushes of the training shapes that
    top_up_successes would add (RelayConfig.min_proposal_pushes), until the ones it would
    add all passed: a refuted push's c2_after counts as 0, so it drops out and the next
    is checked. P1's top-up is then confirmed in the simulator, as its successes are.
    Each round checks as many as the pass rate so far says the missing ones need, so a
    few beyond them may be checked too: on a from-nothing default run's data
    (2026-12-22) 174 of 3,620 passed, in 9 rounds; checking only the missing ones took
    224. Returns ``labels`` (updated in place)."""
    meta = TrialStore(dirs).meta
    by_index = {r["index"]: r for r in labels}
    train = [(m, by_index[m["index"]]) for m in meta if not is_validation(int(m["shape"]))]
    checked = passed = 0
    while train:
        rewards, oks = zip(*(label_outcome(m, row, cfg) for m, row in train), strict=True)
        need = cfg.min_proposal_pushes - sum(oks)
        candidates = [train[n][1] for n in top_up_order(rewards, oks)]
        missing = sum("verified" not in r for r in candidates[: max(need, 0)])
        if not missing:
            return labels
        unchecked = [r for r in candidates if "verified" not in r]
        rate = max(passed / checked if checked else 1.0, MIN_TOP_UP_PASS_RATE)
        todo = unchecked[: math.ceil(missing / rate)]
        verify_successes(dirs, grasp_model, labels, cfg, workers, progress, on_rows, rows=todo)
        checked += len(todo)
        passed += sum(bool(r["verified"]) for r in todo)
    return labels


def load_pregrasp_examples(
    dirs: list[Path], labels: list[dict], cfg: RelayConfig = RelayConfig()
) -> list[Example]:
    """One example per pre-grasp trial; the reward is recomputed from the stored c2_hat
    values with ``cfg`` (so a stored label file serves any reward rule)."""
    store = TrialStore(dirs)
    _, key = PREGRASP_ACTIONS[store.kind]
    by_index = {r["index"]: r for r in labels}
    out = []
    for i, m in enumerate(store.meta):
        reward, success = label_outcome(m, by_index[m["index"]], cfg)
        out.append(
            _example(
                store,
                i,
                "before_",
                [m["contact_index"]],
                [m[key]],
                [reward],
                [success],
                m,
            )
        )
    return out


def train_grasp(dirs: list[Path], out: Path, cfg: TrainConfig, progress: bool = True) -> dict:
    """C2 + P2, then A2, on grasp trials; writes ``out/module`` and metrics."""
    t0 = time.perf_counter()
    examples = load_grasp_examples(dirs)
    ok = np.concatenate([e.successes for e in examples]) if examples else np.zeros(0, bool)
    share = float(ok.mean()) if len(ok) else 0.0
    meta = {
        "data": [str(d) for d in dirs],
        "trials": len(examples),
        "grasps": len(ok),
        "success_share": share,
    }
    metrics = train_module(examples, cfg, out, meta, progress, validate_module)
    return _finish(out, cfg, metrics, meta, t0)


def top_up_successes(examples: list[Example], minimum: int) -> str:
    """Mark the best-rewarded safe pushes (reward > 0, so neither unsafe nor refuted by
    the verification) of the training shapes as successes until those shapes hold
    ``minimum`` (RelayConfig.min_proposal_pushes), in place; ties go to the earlier
    trial. Returns the rule the successes followed, for the run's metrics."""
    train = [e for e in examples if not is_validation(e.shape_key[1])]
    have = sum(int(e.successes.sum()) for e in train)
    rule = f"safe and c2_hat rise > {PUSH_SUCCESS_RISE}"
    if have >= minimum:
        return rule
    slots = [(j, k) for j, e in enumerate(train) for k in range(len(e.labels))]
    labels = np.concatenate([e.labels for e in train]) if train else np.zeros(0, np.float32)
    oks = np.concatenate([e.successes for e in train]) if train else np.zeros(0, bool)
    chosen = top_up_order(labels, oks)
    chosen = chosen[: minimum - have]
    for n in chosen:
        j, k = slots[n]
        train[j].successes[k] = True
    if not len(chosen):
        return f"{rule} ({have} training pushes; none with a positive reward to add)"
    return (
        f"{rule} ({have} training pushes), topped up to {have + len(chosen)} with the "
        f"best-rewarded safe pushes (reward >= {labels[chosen[-1]]:.4f})"
    )


def train_pregrasp(
    dirs: list[Path],
    grasp_model: Path,
    out: Path,
    cfg: TrainConfig,
    relay: RelayConfig = RelayConfig(),
    progress: bool = True,
    workers: int = 0,
) -> dict:
    """Label the pre-grasp trials with the grasp module (and verify its successes when
    ``relay.verify_successes``, on ``workers`` processes), then train C1 + P1 and A1."""
    t0 = time.perf_counter()
    kind = TrialStore(dirs).kind
    if kind not in PREGRASP_ACTIONS or PREGRASP_ACTIONS[kind][0] != cfg.module.action:
        raise ValueError(
            f"{[str(d) for d in dirs]} hold {kind} trials, which a {cfg.module.action!r} module "
            f"cannot learn from (pushes: action 'push', pivots: action 'pivot')"
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    labels_file = out / RELAY_LABELS
    weights = hashlib.sha256(checkpoint_paths(grasp_model)[0].read_bytes()).hexdigest()
    rule = {k: getattr(relay, k) for k in C2_RULE_FIELDS}
    if labels_file.exists():
        stored = json.loads(labels_file.read_text())
        if isinstance(stored, dict) and stored.get("grasp_model_sha256") != weights:
            # Resuming would train C1 on another grasp module's judgement.
            raise ValueError(
                f"{labels_file} holds relay labels of another grasp module than {grasp_model}; "
                "use a new --out"
            )
        # Files from before the rule was stored were all labelled without the check.
        had = {**LEGACY_C2_RULE, **(stored.get("c2_rule", {}) if isinstance(stored, dict) else {})}
        changed = [k for k, v in rule.items() if had.get(k, v) != v]
        if changed:
            raise ValueError(
                f"{labels_file} holds relay labels made with another c2_hat or verification rule "
                f"({', '.join(f'{k}={had[k]}' for k in changed)}; now "
                f"{', '.join(f'{k}={rule[k]}' for k in changed)}); use a new --out"
            )
        labels = stored["labels"] if isinstance(stored, dict) else stored
    else:
        labels = []
    done = {r["index"] for r in labels}

    def write(rows: list[dict]) -> None:
        tmp = labels_file.with_suffix(".json.tmp")
        record = {"grasp_model_sha256": weights, "c2_rule": rule, "labels": rows}
        tmp.write_text(json.dumps(record))
        tmp.replace(labels_file)

    if any(m["index"] not in done for m in TrialStore(dirs).meta):
        # New trials (a fresh run, or a dataset extended since): label only those.
        grasp_module = load_module(grasp_model, action="grasp", device=cfg.device)
        rows = relay_labels(
            grasp_module,
            dirs,
            relay,
            cfg.device,
            progress,
            skip=done,
            on_rows=lambda new: write(labels + new),
        )
        labels = labels + rows
        write(labels)
    if relay.strand_check:
        mark_stranded(dirs, labels, progress, write)
    if relay.verify_successes:
        verify_successes(dirs, grasp_model, labels, relay, workers, progress, write)
        verify_top_up(dirs, grasp_model, labels, relay, workers, progress, write)
    examples = load_pregrasp_examples(dirs, labels, relay)
    push_rule = top_up_successes(examples, relay.min_proposal_pushes)
    meta = {
        "data": [str(d) for d in dirs],
        "trials": len(examples),
        "grasp_model": str(grasp_model),
        "push_success_share": float(np.mean([e.successes.any() for e in examples])),
        "push_success_rule": push_rule,
        "relay": asdict(relay),
        # What C1 and P1 learn from: a resumed run must have been trained on the same.
        "labels_sha256": hashlib.sha256(
            np.concatenate([np.r_[e.labels, e.successes] for e in examples]).tobytes()
        ).hexdigest(),
    }
    metrics = train_module(examples, cfg, out, meta, progress, validate_module)
    return _finish(out, cfg, metrics, meta, t0)


def _finish(out: Path, cfg: TrainConfig, metrics: dict, meta: dict, t0: float) -> dict:
    summary = {
        "metrics": metrics,
        **meta,
        "seconds": time.perf_counter() - t0,
        "config": cfg.to_dict(),
    }
    (Path(out) / "metrics.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary


__all__ = [
    "RelayConfig",
    "TrainConfig",
    "graspability",
    "mark_stranded",
    "push_penalty",
    "relay_labels",
    "top_up_order",
    "top_up_successes",
    "verify_top_up",
    "train_grasp",
    "train_pregrasp",
]
