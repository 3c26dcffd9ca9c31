"""One command from nothing to a policy: collect grasp trials, train the grasp module,
collect on-policy grasp trials with it and fine-tune it on both (an addition to the paper,
see ``CollectConfig.proposal_model``), collect pre-grasp trials, label them with it
(relay), train the pre-grasp module (optionally collect on-policy pushes with the policy so
far and fine-tune it on all pushes, ``PipelineConfig.onpolicy_pushes``), and assemble the
policy directory that :meth:`PreAffordPolicy.load` reads.

Every stage is resumable: collection continues where its shards stop, training from
its last checkpoint, and a finished stage is skipped. Presets:

- ``small``: sized to finish in under an hour on a 2-core CPU machine (quick
  reproduction of the shipped model's recipe at a smaller scale);
- ``default``: the recipe of the shipped model (well under two hours here);
- ``paper``: the paper's data sizes (40,000 interactions per dataset) and the paper-sized
  PointNet++, for a GPU machine (``--device cuda``).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from preafford.config import LABEL_MAX_SLIP
from preafford.geometry import EVAL_SHAPE_OFFSET
from preafford.learning.collect import CollectConfig, collect
from preafford.learning.networks import ModuleConfig
from preafford.learning.pointnet2 import PointNet2Config
from preafford.learning.train import (
    RELAY_LABELS,
    RelayConfig,
    TrainConfig,
    train_grasp,
    train_pregrasp,
)
from preafford.policy import PolicyConfig


@dataclass(frozen=True)
class PipelineConfig:
    """Sizes of every stage."""

    name: str
    #: Grasp trials: observed states, each with CollectConfig.grasps_per_state grasps.
    grasp_trials: int
    #: Pre-grasp trials: one push each.
    pregrasp_trials: int
    grasp_train: TrainConfig
    pregrasp_train: TrainConfig
    #: On-policy grasp trials (states drawn as the first grasp trials, of which
    #: CollectConfig.proposal_grasps grasps are the first grasp module's best proposals),
    #: then a fine-tune of that module on both datasets; 0 skips both (the paper's recipe).
    onpolicy_trials: int = 0
    #: Rounds of on-policy collection + fine-tune, each with the previous round's module
    #: (DAgger-like: every round labels the grasps the current critic ranks highest).
    onpolicy_rounds: int = 1
    #: Steps of each fine-tune: critic + proposal, proposal refinement, affordance.
    onpolicy_steps: tuple[int, int, int] = (1500, 300, 400)
    #: Learning rate of the fine-tune.
    onpolicy_lr: float = 5e-4
    #: Training seeds of the grasp stages (first training, on-policy rounds, fine-tunes;
    #: candidate k trains with ``grasp_train.seed + k`` on the same first-stage data): with
    #: more than one, the run keeps the candidate whose c2_hat ranks the held-out
    #: hard-object states of all candidates' grasp data best (``graspability_auc_hard``,
    #: preafford.learning.decisions.grasp_validation). Two training seeds on the same data
    #: gave 0.760 and 0.877, and Ours followed (README, Pipeline presets). 1 in every preset.
    grasp_seeds: int = 1
    #: Points stored per observation (training resolution).
    n_points: int = 2048
    #: CollectConfig.shapes_per_category of every collection: shape seeds 0..N-1 of each
    #: category are drawn from, those with ``shape % 5 == 4`` held out for validation.
    shapes_per_category: int = 10
    #: CollectConfig.grasp_views of every grasp stage (views recorded per grasped state,
    #: each an example with the same grasps' labels; 1: the paper's one).
    grasp_views: int = 1
    #: CollectConfig.pivot_share of the grasp trials (standing states from the wall pivot,
    #: an extension; 0: the paper's pushes only).
    grasp_pivot_share: float = 0.0
    #: Extra pre-grasp trials whose pushes are mostly aimed at a feature with a length
    #: fitted to it (CollectConfig.fitted_share), collected after the paper's mixture and
    #: trained on together with it; 0 skips them (the paper's recipe, and every preset:
    #: 8,000 of them added to the default preset lowered Ours, see README).
    fitted_trials: int = 0
    #: On-policy pre-grasp trials (not in the paper): pushes chosen by the first trained
    #: policy (CollectConfig.proposal_model), labelled by the relay like the others, then
    #: a fine-tune of the pre-grasp module on all pre-grasp data; 0 skips both.
    onpolicy_pushes: int = 0
    #: Steps of that fine-tune: critic + proposal, proposal refinement, affordance.
    onpolicy_push_steps: tuple[int, int, int] = (1500, 300, 300)
    #: Loop-state grasp trials (not in the paper; CollectConfig.loop_policy): states where
    #: the trained policy's closed loop stops, each grasped as a grasp trial (the loop's
    #: own grasp first), then a fine-tune of the grasp module on all grasp data; the
    #: policy keeps the pre-grasp module trained on the first grasp module's relay labels.
    #: 0 skips both.
    loop_grasp_trials: int = 0
    #: Pushes the loop makes at most before a loop-state grasp trial (CollectConfig.loop_pushes).
    loop_pushes: int = 6
    #: Steps of that fine-tune: critic + proposal, proposal refinement, affordance.
    loop_grasp_steps: tuple[int, int, int] = (1500, 300, 400)
    #: Wall pivot trials (an extension, not in the paper): collected, labelled by the relay
    #: with the final grasp module and learned as the pivot module (the policy's pivot/,
    #: used by the "preafford_pivot" setting); 0: the paper's push alone.
    pivot_trials: int = 0
    #: Steps of the pivot module's training (critic + proposal, refinement, affordance);
    #: its layout is the pre-grasp module's with the pivot action space.
    pivot_steps: tuple[int, int, int] = (1500, 300, 300)
    #: CollectConfig.feature_share of the pivot trials (directions preset to the feature).
    pivot_feature_share: float = 0.5
    #: CollectConfig.feature_share and fitted_share of those extra trials.
    fitted_feature_share: float = 0.6
    fitted_share: float = 0.7
    relay: RelayConfig = field(default_factory=RelayConfig)
    #: The success rule of every grasp that labels data (CollectConfig.grasp_max_slip of
    #: each collection; the relay's verify_max_slip must match): the CPU presets keep the
    #: shipped model's (config.LABEL_MAX_SLIP), the paper preset the paper's (None).
    label_max_slip: float | None = LABEL_MAX_SLIP
    #: The inference settings written with the policy (its policy.json): what
    #: PreAffordPolicy.load() plans with. PolicyConfig's defaults are the paper's.
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.onpolicy_trials < 0 or min(self.onpolicy_steps) < 0:
            raise ValueError("PipelineConfig.onpolicy_trials and onpolicy_steps must be >= 0")
        if self.loop_grasp_trials < 0 or min(self.loop_grasp_steps) < 0 or self.loop_pushes < 0:
            raise ValueError(
                "PipelineConfig.loop_grasp_trials, loop_pushes and loop_grasp_steps must be >= 0"
            )
        if self.pivot_trials < 0 or min(self.pivot_steps) < 0:
            raise ValueError("PipelineConfig.pivot_trials and pivot_steps must be >= 0")
        if not 0.0 <= self.pivot_feature_share <= 1.0:
            raise ValueError("PipelineConfig.pivot_feature_share must be in [0, 1]")
        if self.onpolicy_pushes < 0 or min(self.onpolicy_push_steps) < 0:
            raise ValueError("PipelineConfig.onpolicy_pushes and onpolicy_push_steps must be >= 0")
        if self.fitted_trials < 0:
            raise ValueError("PipelineConfig.fitted_trials must be >= 0 (0 skips them)")
        for name in ("fitted_feature_share", "fitted_share"):
            # Checked here, not hours later when the stage builds its CollectConfig.
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"PipelineConfig.{name} must be in [0, 1]")
        if not 5 <= self.shapes_per_category <= EVAL_SHAPE_OFFSET:
            raise ValueError(
                f"PipelineConfig.shapes_per_category must be in [5, {EVAL_SHAPE_OFFSET}] (every "
                "fifth shape is held out for validation, and evaluation draws its shapes from "
                f"seed {EVAL_SHAPE_OFFSET} on), got {self.shapes_per_category}"
            )
        if self.grasp_seeds < 1:
            raise ValueError(
                f"PipelineConfig.grasp_seeds must be >= 1 (1: one training seed), got "
                f"{self.grasp_seeds}"
            )
        if self.grasp_views < 1:
            raise ValueError("PipelineConfig.grasp_views must be >= 1 (1: one view per state)")
        if self.onpolicy_rounds < 1:
            raise ValueError("PipelineConfig.onpolicy_rounds must be >= 1 (0 trials skip them)")
        if self.relay.verify_max_slip != self.label_max_slip:
            raise ValueError(
                f"PipelineConfig.relay.verify_max_slip ({self.relay.verify_max_slip}) must equal "
                f"label_max_slip ({self.label_max_slip}): the relay verifies pushes by the rule "
                "the grasp module learned"
            )

    def to_dict(self) -> dict:
        d = asdict(self)
        d["grasp_train"] = self.grasp_train.to_dict()
        d["pregrasp_train"] = self.pregrasp_train.to_dict()
        return d

    @property
    def rounds(self) -> int:
        """On-policy rounds actually run (none without on-policy trials)."""
        return self.onpolicy_rounds if self.onpolicy_trials else 0

    def pivot_train(self) -> TrainConfig:
        """The pivot module's TrainConfig: the pre-grasp module's with the pivot action."""
        critic, proposal, affordance = self.pivot_steps
        return replace(
            self.pregrasp_train,
            module=replace(self.pregrasp_train.module, action="pivot"),
            critic_steps=critic,
            proposal_steps=proposal,
            affordance_steps=affordance,
        )

    def onpolicy_train(self, init: Path, module: str = "grasp") -> TrainConfig:
        """A fine-tune's TrainConfig: that module's (grasp, pregrasp, or grasp_loop: the
        grasp module on loop states), started from ``init``, with its on-policy steps."""
        base, steps = {
            "grasp": (self.grasp_train, self.onpolicy_steps),
            "pregrasp": (self.pregrasp_train, self.onpolicy_push_steps),
            "grasp_loop": (self.grasp_train, self.loop_grasp_steps),
        }[module]
        critic, proposal, affordance = steps
        return replace(
            base,
            init=str(init),
            critic_steps=critic,
            proposal_steps=proposal,
            affordance_steps=affordance,
            lr=self.onpolicy_lr,
        )


#: Module layout of the CPU presets (see README "Deviations"): the small backbone, a
#: three-layer critic and the canonical network frame.
CPU_CRITIC_LAYERS = 3
CPU_HIDDEN = 256
CPU_FRAME = "canonical"
#: The pre-grasp critic's loss in the CPU presets (see TrainConfig.value_loss).
CPU_VALUE_LOSS = "mse"
#: The CPU presets' relay: unsafe pushes ranked below useless ones, successes verified,
#: pushes that leave the object stuck rewarded as unsafe (RelayConfig.strand_check).
CPU_RELAY = RelayConfig(verify_successes=True, strand_check=True)
#: The CPU presets' inference settings, those of the shipped policy.json, each chosen by
#: evaluation on validation seeds with the shipped weights (README, Evaluation): theta_g
#: 0.5 by the Table III sweep (the paper's 0.8 sends most easy objects into a push), three
#: camera views per closed-loop step, the grasp check from two fresh views and the
#: collision check through the dive against the scene as a height field (solid_check),
#: the second fall check on the quasi-static push model at 0.03 m (turn_fall_margin) and
#: the narrow push where only it is clear (narrow_pushes). The step limit and the grasp
#: choice are PolicyConfig's defaults, chosen the same way.
CPU_POLICY = PolicyConfig(
    theta_g=0.5,
    views=3,
    verify_views=2,
    solid_check=True,
    turn_fall_margin=0.03,
    narrow_pushes=True,
)
#: The paper's heads: one hidden layer of 128, the world-aligned frame, the L1 critic
#: (the grasp critic is a BCE classifier either way).
PAPER_HEADS = (1, 128, "world", "l1")


def train_config(
    action: str,
    critic: int,
    affordance: int,
    backbone: PointNet2Config,
    batch: int = 16,
    critic_layers: int = CPU_CRITIC_LAYERS,
    hidden: int = CPU_HIDDEN,
    frame: str = CPU_FRAME,
    value_loss: str = "l1",
) -> TrainConfig:
    """One module's TrainConfig with the given heads (the CPU presets' by default)."""
    return TrainConfig(
        module=ModuleConfig(
            action=action,
            backbone=backbone,
            critic_layers=critic_layers,
            hidden=hidden,
            frame=frame,
            symmetric_critic=True,
        ),
        critic_steps=critic,
        affordance_steps=affordance,
        batch_size=batch,
        value_loss=value_loss,
    )


PRESETS: dict[str, PipelineConfig] = {
    "small": PipelineConfig(
        name="small",
        grasp_trials=2000,
        pregrasp_trials=2000,
        grasp_train=train_config("grasp", 1500, 200, PointNet2Config.small()),
        pregrasp_train=train_config(
            "push", 800, 200, PointNet2Config.small(), value_loss=CPU_VALUE_LOSS
        ),
        relay=CPU_RELAY,
        policy=CPU_POLICY,
        onpolicy_trials=800,
        onpolicy_steps=(600, 150, 200),
    ),
    "default": PipelineConfig(
        name="default",
        grasp_trials=4000,
        pregrasp_trials=16000,
        grasp_train=train_config("grasp", 4000, 400, PointNet2Config.small()),
        pregrasp_train=train_config(
            "push", 3000, 600, PointNet2Config.small(), value_loss=CPU_VALUE_LOSS
        ),
        relay=CPU_RELAY,
        policy=CPU_POLICY,
        onpolicy_trials=2000,
        onpolicy_steps=(1500, 300, 400),
    ),
    "paper": PipelineConfig(
        name="paper",
        grasp_trials=5000,  # x 8 grasps per state: the paper's 40,000 grasp interactions
        pregrasp_trials=40000,
        n_points=8192,
        grasp_train=train_config("grasp", 30000, 5000, PointNet2Config.paper(), 32, *PAPER_HEADS),
        pregrasp_train=train_config("push", 30000, 5000, PointNet2Config.paper(), 32, *PAPER_HEADS),
        relay=RelayConfig(top_points=20, proposals=20, unsafe_reward=0.0, verify_max_slip=None),
        label_max_slip=None,
    ),
}


def preset(name: str, device: str = "cpu", seed: int = 0) -> PipelineConfig:
    if name not in PRESETS:
        raise ValueError(f"unknown pipeline config {name!r}: choose one of {', '.join(PRESETS)}")
    p = PRESETS[name]
    return replace(
        p,
        seed=seed,
        grasp_train=replace(p.grasp_train, device=device, seed=seed),
        pregrasp_train=replace(p.pregrasp_train, device=device, seed=seed),
    )


def _snapshot_policy(
    dest: Path, pre_run: Path, grasp_run: Path, cfg: PipelineConfig, stage: str
) -> None:
    """Save the policy of two runs' modules (with the pipeline's inference settings) at
    ``dest``, the policy an on-policy stage collects with; an existing one is kept, so a
    resumed stage sees the same policy."""
    from preafford.learning.checkpoint import load_module
    from preafford.policy import POLICY_FILE, PreAffordPolicy

    if not (dest / POLICY_FILE).exists():
        PreAffordPolicy(
            load_module(pre_run / "module", action="push"),
            load_module(grasp_run / "module", action="grasp"),
            cfg.policy,
        ).save(dest, meta={"pipeline": cfg.name, "stage": stage})


#: Where a run with several grasp training seeds records its choice (read on resume).
GRASP_SEEDS_FILE = "grasp_seeds.json"


def _choose_grasp_seed(
    chains: list[tuple[Path, list[Path], dict]], out: Path, progress: bool
) -> dict:
    """The candidate (index) whose last grasp module ranks the held-out hard-object states
    of every candidate's grasp data best by c2_hat (``graspability_auc_hard``; ties and
    undefined scores go to the lower index), with every candidate's score. Stored in
    ``out/GRASP_SEEDS_FILE`` and reused while the candidates are the same."""
    from preafford.learning import decisions

    modules = [str(run / "module") for run, _, _ in chains]
    record = out / GRASP_SEEDS_FILE
    if record.exists():
        stored = json.loads(record.read_text())
        if stored.get("modules") == modules:
            return stored
    data = list(dict.fromkeys(d for _, ds, _ in chains for d in ds))  # first stage once
    report = decisions.grasp_validation(data, modules, progress=progress)
    scores = [report["models"][m]["graspability_auc_hard"] for m in modules]
    # None (a class missing among the hard states) or NaN ranks last.
    rank = [s if s is not None and math.isfinite(s) else -math.inf for s in scores]
    choice = {
        "chosen": max(range(len(modules)), key=lambda k: (rank[k], -k)),
        "modules": modules,
        "graspability_auc_hard": scores,
        "states": report["states"],
        "hard_states": report["hard_states"],
    }
    record.write_text(json.dumps(choice, indent=2))
    return choice


def run_pipeline(cfg: PipelineConfig, out: Path, workers: int = 0, progress: bool = True) -> dict:
    """Run (or resume) every stage into ``out``; returns the summary written to
    ``out/pipeline.json``. The policy lands in ``out/policy``."""
    from preafford.learning.checkpoint import load_module
    from preafford.policy import PreAffordPolicy

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    timings: dict[str, float] = {}

    def stage(name: str, fn, *args, **kwargs):
        t = time.perf_counter()
        result = fn(*args, **kwargs)
        timings[name] = round(time.perf_counter() - t, 1)
        return result

    # What every collection of the run shares (each kind adds its own fields).
    run_wide = dict(
        seed=cfg.seed,
        n_points=cfg.n_points,
        grasp_max_slip=cfg.label_max_slip,
        shapes_per_category=cfg.shapes_per_category,
    )
    gcfg = CollectConfig(
        kind="grasp",
        pivot_share=cfg.grasp_pivot_share,
        grasp_views=cfg.grasp_views,
        **run_wide,
    )
    pcfg = CollectConfig(kind="pregrasp", **run_wide)
    stage(
        "collect_grasp",
        lambda: collect(
            gcfg, out / "data" / "grasp", cfg.grasp_trials, workers=workers, progress=progress
        ),
    )

    def grasp_chain(k: int) -> tuple[Path, list[Path], dict]:
        """Candidate ``k`` of the grasp stages (see PipelineConfig.grasp_seeds): its last
        run directory, its grasp datasets and its last training summary. Candidate 0 is
        the one-seed run's, in the same directories."""
        suffix = f"_seed{k}" if k else ""
        train_seed = cfg.grasp_train.seed + k
        run = out / f"grasp{suffix}"
        data = [out / "data" / "grasp"]
        summary = stage(
            f"train_grasp{suffix}",
            train_grasp,
            list(data),
            run,
            replace(cfg.grasp_train, seed=train_seed),
            progress,
        )
        for r in range(1, cfg.rounds + 1):
            name = ("grasp_onpolicy" if r == 1 else f"grasp_onpolicy{r}") + suffix
            prev = run
            data.append(out / "data" / name)
            stage(
                f"collect_{name}",
                collect,
                replace(gcfg, proposal_model=str(prev / "module")),
                out / "data" / name,
                cfg.onpolicy_trials,
                # new states, not an earlier dataset's again (each candidate's the same)
                start=cfg.grasp_trials + (r - 1) * cfg.onpolicy_trials,
                workers=workers,
                progress=progress,
            )
            run = out / name
            summary = stage(
                f"train_{name}",
                train_grasp,
                list(data),
                run,
                replace(cfg.onpolicy_train(prev / "module"), seed=train_seed),
                progress,
            )
        return run, data, summary

    chains = [grasp_chain(k) for k in range(cfg.grasp_seeds)]
    seed_choice = (
        stage("choose_grasp_seed", _choose_grasp_seed, chains, out, progress)
        if len(chains) > 1
        else {}
    )
    grasp_run, grasp_data, grasp_summary = chains[seed_choice.get("chosen", 0)]
    stage(
        "collect_pregrasp",
        lambda: collect(
            pcfg, out / "data" / "pregrasp", cfg.pregrasp_trials, workers=workers, progress=progress
        ),
    )
    pregrasp_data = [out / "data" / "pregrasp"]
    if cfg.fitted_trials:
        fcfg = replace(pcfg, feature_share=cfg.fitted_feature_share, fitted_share=cfg.fitted_share)
        pregrasp_data.append(out / "data" / "pregrasp_fitted")
        stage(
            "collect_pregrasp_fitted",
            collect,
            fcfg,
            pregrasp_data[-1],
            cfg.fitted_trials,
            start=cfg.pregrasp_trials,  # new placements, not the first dataset's again
            workers=workers,
            progress=progress,
        )
    pre_summary = stage(
        "train_pregrasp",
        lambda: train_pregrasp(
            pregrasp_data,
            grasp_run / "module",
            out / "pregrasp",
            cfg.pregrasp_train,
            cfg.relay,
            progress,
            workers,
        ),
    )
    pre_run = out / "pregrasp"
    if cfg.onpolicy_pushes:
        first = out / "policy_first"  # the policy whose pushes are collected
        _snapshot_policy(first, pre_run, grasp_run, cfg, "before on-policy pushes")
        pregrasp_data.append(out / "data" / "pregrasp_onpolicy")
        stage(
            "collect_pregrasp_onpolicy",
            collect,
            replace(pcfg, proposal_model=str(first)),
            pregrasp_data[-1],
            cfg.onpolicy_pushes,
            start=cfg.pregrasp_trials + cfg.fitted_trials,  # new placements
            workers=workers,
            progress=progress,
        )
        run = out / "pregrasp_onpolicy"
        run.mkdir(parents=True, exist_ok=True)
        if not (run / RELAY_LABELS).exists():
            # Same grasp module and c2_hat rule: the relay then labels only the new pushes.
            shutil.copyfile(pre_run / RELAY_LABELS, run / RELAY_LABELS)
        pre_summary = stage(
            "train_pregrasp_onpolicy",
            train_pregrasp,
            list(pregrasp_data),
            grasp_run / "module",
            run,
            cfg.onpolicy_train(pre_run / "module", "pregrasp"),
            cfg.relay,
            progress,
            workers,
        )
        pre_run = run
    if cfg.loop_grasp_trials:
        looper = out / "policy_loop"  # the policy whose loop states are grasped
        _snapshot_policy(looper, pre_run, grasp_run, cfg, "before loop-state grasps")
        grasp_data.append(out / "data" / "grasp_loop")
        stage(
            "collect_grasp_loop",
            collect,
            replace(gcfg, loop_policy=str(looper), loop_pushes=cfg.loop_pushes),
            grasp_data[-1],
            cfg.loop_grasp_trials,
            # new states, not an earlier dataset's again
            start=cfg.grasp_trials + cfg.rounds * cfg.onpolicy_trials,
            workers=workers,
            progress=progress,
        )
        prev, grasp_run = grasp_run, out / "grasp_loop"
        grasp_summary = stage(
            "train_grasp_loop",
            train_grasp,
            list(grasp_data),
            grasp_run,
            cfg.onpolicy_train(prev / "module", "grasp_loop"),
            progress,
        )
    pivot_module, pivot_summary = None, {}
    if cfg.pivot_trials:
        vcfg = CollectConfig(kind="pivot", feature_share=cfg.pivot_feature_share, **run_wide)
        stage(
            "collect_pivot",
            collect,
            vcfg,
            out / "data" / "pivot",
            cfg.pivot_trials,
            workers=workers,
            progress=progress,
        )
        pivot_summary = stage(
            "train_pivot",
            train_pregrasp,
            [out / "data" / "pivot"],
            grasp_run / "module",
            out / "pivot",
            cfg.pivot_train(),
            cfg.relay,
            progress,
            workers,
        )
        pivot_module = load_module(out / "pivot" / "module", action="pivot")
    policy = PreAffordPolicy(
        load_module(pre_run / "module", action="push"),
        load_module(grasp_run / "module", action="grasp"),
        cfg.policy,
        pivot_module=pivot_module,
    )
    summary = {
        "config": cfg.to_dict(),
        "seconds": round(time.perf_counter() - t0, 1),
        "stage_seconds": timings,
        "data": {
            "grasp_trials": cfg.grasp_trials,
            "onpolicy_grasp_trials": cfg.onpolicy_trials,
            "onpolicy_rounds": cfg.rounds,
            "pregrasp_trials": cfg.pregrasp_trials,
            "fitted_pregrasp_trials": cfg.fitted_trials,
            "onpolicy_pregrasp_trials": cfg.onpolicy_pushes,
            "loop_grasp_trials": cfg.loop_grasp_trials,
            "pivot_trials": cfg.pivot_trials,
            "grasp_success_share": grasp_summary.get("success_share"),
            "push_success_share": pre_summary.get("push_success_share"),
        },
        **({"grasp_seeds": seed_choice} if seed_choice else {}),
        "validation": {
            "grasp": grasp_summary.get("metrics"),
            "pregrasp": pre_summary.get("metrics"),
            **({"pivot": pivot_summary.get("metrics")} if pivot_summary else {}),
        },
    }
    policy.save(
        out / "policy",
        meta={
            "pipeline": cfg.name,
            "seed": cfg.seed,
            "data": summary["data"],
            "validation": summary["validation"],
            **({"grasp_seeds": seed_choice} if seed_choice else {}),
            "relay": asdict(cfg.relay),
        },
    )
    (out / "pipeline.json").write_text(json.dumps(summary, indent=2, default=float))
    return summary
