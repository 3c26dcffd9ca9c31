"""The ``preafford`` command line: one entry point, subcommands per job."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    help="PreAfford: affordance-based pre-grasping in SAPIEN 3, and its explorer.",
    no_args_is_help=True,
    add_completion=False,
)
bench_app = typer.Typer(help="Benchmarks; each prints one JSON object.", no_args_is_help=True)
app.add_typer(bench_app, name="bench")
data_app = typer.Typer(help="Inspect and merge collected datasets.", no_args_is_help=True)
app.add_typer(data_app, name="data")


@app.command()
def info() -> None:
    """List the scenes and object categories with the train/test split."""
    from preafford.geometry import CATEGORIES, SCENES, SPLITS, make_object
    from preafford.geometry import categories as _  # noqa: F401 - registers generators

    typer.echo("scenes: " + ", ".join(SCENES))
    for kind, split in SPLITS.items():
        for part, names in split.items():
            typer.echo(f"{kind}/{part}: " + ", ".join(names))
    typer.echo("")
    for name in sorted(CATEGORIES):
        o = make_object(name, 0)
        ext = " x ".join(f"{v:.3f}" for v in o.extents)
        typer.echo(f"  {name:<11} hard={o.hard!s:<5} seed 0: {ext} m, {o.mass:.3f} kg")


@app.command()
def demo(
    scene: Annotated[str, typer.Option(help="Scene: edge, wall, slope, slot or multi.")] = "edge",
    category: Annotated[str, typer.Option("--object", help="Object category.")] = "tablet",
    seed: Annotated[int, typer.Option(help="Seed of the scene, shape and placement.")] = 0,
) -> None:
    """Simulate one scripted pre-grasp: place, push towards the nearest feature, grasp.

    Prints the grasp result before and after the push as JSON.
    """
    from preafford.sim.demo import scripted_pregrasp

    typer.echo(json.dumps(scripted_pregrasp(scene, category, seed), indent=2))


@bench_app.command("sim")
def bench_sim_cmd(
    repeats: Annotated[int, typer.Option(help="Timed repeats per measurement.")] = 20,
    category: Annotated[str, typer.Option(help="Object category.")] = "tablet",
    scene: Annotated[str, typer.Option(help="Scene name.")] = "edge",
) -> None:
    """Median seconds of a push, a grasp, a scene build and a 4096-point observation."""
    from preafford.bench import bench_sim

    typer.echo(json.dumps(bench_sim(repeats=repeats, category=category, scene_name=scene)))


@app.command()
def collect(
    kind: Annotated[str, typer.Argument(help="grasp, pregrasp or pivot (the wall pivot)")],
    out: Annotated[Path, typer.Option(help="Dataset directory (created, or resumed).")],
    trials: Annotated[int, typer.Option(help="Number of trials (indices start..start+N-1).")],
    scenes: Annotated[str, typer.Option(help="Comma-separated training scenes.")] = "",
    categories: Annotated[str, typer.Option(help="Comma-separated train categories.")] = "",
    workers: Annotated[int, typer.Option(help="Processes (0 = all cores).")] = 0,
    seed: Annotated[int, typer.Option(help="Base seed; trial i draws from (seed, i).")] = 0,
    start: Annotated[int, typer.Option(help="First trial index (split work across machines).")] = 0,
    points: Annotated[int, typer.Option(help="Points stored per observation.")] = 2048,
    backend: Annotated[str, typer.Option(help="local (process pool) or ray.")] = "local",
    address: Annotated[str, typer.Option(help="Ray cluster address (with --backend ray).")] = "",
    proposal_model: Annotated[
        str,
        typer.Option(
            help="On-policy data: grasp trials, a grasp module whose best proposals are "
            "executed; pre-grasp trials, a policy directory whose screened pushes are."
        ),
    ] = "",
    proposal_grasps: Annotated[
        int, typer.Option(help="Grasps per state from --proposal-model's proposals.")
    ] = 4,
    feature_share: Annotated[
        float,
        typer.Option(help="Pre-grasp and pivot trials: share of actions aimed at the feature."),
    ] = 0.3,
    prior_pushes: Annotated[
        int, typer.Option(help="Pre-grasp, with --proposal-model: at most this many pushes first.")
    ] = 1,
    explore_share: Annotated[
        float,
        typer.Option(help="Pre-grasp, with --proposal-model: share of random clear proposals."),
    ] = 0.5,
    loop_policy: Annotated[
        str,
        typer.Option(
            help="Grasp trials at the states a policy's closed loop stops at (a policy "
            "directory); its grasps are --proposal-grasps of each state's grasps."
        ),
    ] = "",
    loop_pushes: Annotated[
        int, typer.Option(help="With --loop-policy: at most this many of its pushes first.")
    ] = 6,
    grasp_views: Annotated[
        int, typer.Option(help="Grasp trials: camera views recorded of each grasped state.")
    ] = 1,
    shapes_per_category: Annotated[
        int, typer.Option(help="Shape seeds 0..N-1 of each category are drawn from.")
    ] = 10,
    paper_success: Annotated[
        bool,
        typer.Option(
            help="Label grasps by the paper's lift and turn alone (default: also the "
            "shipped model's 2 cm origin-shift check, CollectConfig.grasp_max_slip)."
        ),
    ] = False,
) -> None:
    """Collect grasp or pre-grasp trials into sharded, resumable storage."""
    from preafford.learning.collect import CollectConfig
    from preafford.learning.collect import collect as run

    kw = {}
    if scenes:
        kw["scenes"] = tuple(s.strip() for s in scenes.split(",") if s.strip())
    if categories:
        kw["categories"] = tuple(c.strip() for c in categories.split(",") if c.strip())
    try:
        if proposal_model:
            kw.update(
                proposal_model=proposal_model,
                proposal_grasps=proposal_grasps,
                prior_pushes=prior_pushes,
                explore_share=explore_share,
            )
        if loop_policy:
            kw.update(
                loop_policy=loop_policy, loop_pushes=loop_pushes, proposal_grasps=proposal_grasps
            )
        cfg = CollectConfig(
            kind=kind,
            seed=seed,
            n_points=points,
            feature_share=feature_share,
            grasp_views=grasp_views,
            shapes_per_category=shapes_per_category,
            **kw,
            **({"grasp_max_slip": None} if paper_success else {}),
        )
        report = run(
            cfg, out, trials, start=start, workers=workers, backend=backend, address=address or None
        )
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(json.dumps(report.to_dict()))
    if report.interrupted:
        typer.echo(
            "interrupted: completed shards are kept; rerun the same command to resume", err=True
        )
        raise typer.Exit(130)


train_app = typer.Typer(help="Relay training of the two modules.", no_args_is_help=True)


def _set_threads(threads: int) -> None:
    """Fewer torch threads than cores are faster when other processes share the cores."""
    if threads > 0:
        import torch

        torch.set_num_threads(threads)


app.add_typer(train_app, name="train")


def _train_config(
    action: str,
    steps: int,
    affordance_steps: int,
    batch: int,
    lr: float,
    seed: int,
    device: str,
    backbone: str,
    weight_average: float = 0.0,
):
    """The pipeline presets' module layout: the CPU heads with the small backbone, the
    paper's heads with the paper backbone."""
    from dataclasses import replace

    from preafford.learning.pipeline import PAPER_HEADS, train_config
    from preafford.learning.pointnet2 import PointNet2Config

    if backbone not in ("small", "paper"):
        typer.echo(f"error: --backbone must be small or paper, got {backbone!r}", err=True)
        raise typer.Exit(2)
    if backbone == "small":
        cfg = train_config(action, steps, affordance_steps, PointNet2Config.small(), batch)
    else:
        cfg = train_config(
            action, steps, affordance_steps, PointNet2Config.paper(), batch, *PAPER_HEADS
        )
    try:
        return replace(cfg, lr=lr, seed=seed, device=device, weight_average=weight_average)
    except ValueError as exc:  # TrainConfig's checks name the field to change
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None


#: Options shared by both training commands.
_Out = Annotated[Path, typer.Option(help="Run directory (resumed if it exists).")]
_AffordanceSteps = Annotated[int, typer.Option(help="Affordance steps.")]
_Batch = Annotated[int, typer.Option(help="Observations per batch.")]
_Lr = Annotated[float, typer.Option(help="Adam learning rate.")]
_Seed = Annotated[int, typer.Option(help="Seed.")]
_Device = Annotated[str, typer.Option(help="cpu or cuda.")]
_Backbone = Annotated[str, typer.Option(help="PointNet++ size: small or paper.")]
_WeightAverageOpt = Annotated[
    float,
    typer.Option(
        help="Decay of a moving average of the weights over the critic stage (0: off, e.g. 0.999)."
    ),
]


def _report_training(run) -> None:
    """Run a training call; print its metrics, or a one-line error and exit 2."""
    try:
        summary = run()
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(json.dumps(summary["metrics"], default=float))


@train_app.command("grasp")
def train_grasp_cmd(
    data: Annotated[list[Path], typer.Option(help="Grasp dataset directories.")],
    out: _Out,
    steps: Annotated[int, typer.Option(help="Critic + proposal steps.")] = 2000,
    affordance_steps: _AffordanceSteps = 400,
    batch: _Batch = 16,
    lr: _Lr = 1e-3,
    seed: _Seed = 0,
    device: _Device = "cpu",
    backbone: _Backbone = "small",
    weight_average: _WeightAverageOpt = 0.0,
    init: Annotated[
        str, typer.Option(help="Fine-tune: start from this grasp module's weights.")
    ] = "",
) -> None:
    """Train the grasp module (C2 and P2, then A2) on grasp trials."""
    from dataclasses import replace

    from preafford.learning.train import train_grasp

    cfg = _train_config(
        "grasp", steps, affordance_steps, batch, lr, seed, device, backbone, weight_average
    )
    _report_training(lambda: train_grasp(data, out, replace(cfg, init=init)))


@train_app.command("pregrasp")
def train_pregrasp_cmd(
    data: Annotated[list[Path], typer.Option(help="Pre-grasp dataset directories.")],
    grasp_model: Annotated[Path, typer.Option(help="The trained grasp module (run/module).")],
    out: _Out,
    steps: Annotated[int, typer.Option(help="Critic + proposal steps.")] = 3000,
    affordance_steps: _AffordanceSteps = 600,
    batch: _Batch = 16,
    lr: _Lr = 1e-3,
    seed: _Seed = 0,
    device: _Device = "cpu",
    backbone: _Backbone = "small",
    weight_average: _WeightAverageOpt = 0.0,
    value_loss: Annotated[str, typer.Option(help="C1's loss: mse or l1 (the paper's).")] = "mse",
    unsafe_reward: Annotated[
        float, typer.Option(help="C1's target for an unsafe push (0: the paper's eq. 8).")
    ] = -0.5,
    verify: Annotated[
        bool, typer.Option(help="Execute the grasp after every relay success to confirm it.")
    ] = True,
    collision_check: Annotated[
        bool,
        typer.Option(help="Relay c2_hat scores colliding grasps 0, as the policy's does."),
    ] = False,
    verified_gain_only: Annotated[
        bool, typer.Option(help="Only verified pushes keep a positive C1 target (needs --verify).")
    ] = False,
    strand_check: Annotated[
        bool,
        typer.Option(
            help="A push after which no probe push is clear (object stuck) gets the unsafe "
            "reward, unless the verification's grasp lifted the object from there."
        ),
    ] = True,
    paper_success: Annotated[
        bool,
        typer.Option(
            help="Verify by the paper's grasp success (lift and turn) alone, as grasps "
            "collected with --paper-success are labelled."
        ),
    ] = False,
    min_proposal_pushes: Annotated[
        int,
        typer.Option(
            help="P1 learns from at least this many training pushes: the best-rewarded safe "
            "ones top up the successes."
        ),
    ] = 256,
    workers: Annotated[int, typer.Option(help="Verification processes (0 = all cores).")] = 0,
    init: Annotated[
        str, typer.Option(help="Fine-tune: start from this pre-grasp module's weights.")
    ] = "",
) -> None:
    """Label pre-grasp trials with the grasp module (relay), then train C1, P1 and A1.
    Pivot trials (``collect pivot``) train the wall pivot module (C3, P3, A3) instead."""
    from dataclasses import replace

    from preafford.learning.dataset import PREGRASP_ACTIONS, TrialStore
    from preafford.learning.train import RelayConfig, train_pregrasp

    try:
        kind = TrialStore(data).kind
    except (OSError, ValueError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    action = PREGRASP_ACTIONS.get(kind, ("push",))[0]  # other kinds: train_pregrasp refuses
    cfg = _train_config(
        action, steps, affordance_steps, batch, lr, seed, device, backbone, weight_average
    )
    _report_training(
        lambda: train_pregrasp(
            data,
            grasp_model,
            out,
            replace(cfg, value_loss=value_loss, init=init),
            RelayConfig(
                unsafe_reward=unsafe_reward,
                verify_successes=verify,
                collision_check=collision_check,
                verified_gain_only=verified_gain_only,
                min_proposal_pushes=min_proposal_pushes,
                strand_check=strand_check,
                **({"verify_max_slip": None} if paper_success else {}),
            ),
            workers=workers,
        )
    )


@app.command()
def pipeline(
    config: Annotated[str, typer.Option(help="small, default or paper.")] = "small",
    out: Annotated[Path, typer.Option(help="Working directory (resumed).")] = Path("runs/small"),
    workers: Annotated[int, typer.Option(help="Collection processes (0 = all cores).")] = 0,
    seed: Annotated[int, typer.Option(help="Seed of every stage.")] = 0,
    device: Annotated[str, typer.Option(help="cpu or cuda (training).")] = "cpu",
    install: Annotated[
        bool, typer.Option(help="Copy the policy over the shipped default.")
    ] = False,
    threads: Annotated[int, typer.Option(help="Torch threads (0 = torch's default).")] = 0,
    pivot_trials: Annotated[
        int,
        typer.Option(help="Also collect this many wall pivot trials and learn the pivot module."),
    ] = 0,
    grasp_views: Annotated[
        int,
        typer.Option(help="Camera views recorded of each grasped state (0: the preset's)."),
    ] = 0,
    shapes_per_category: Annotated[
        int,
        typer.Option(help="Shapes drawn per category, a fifth held out (0: the preset's)."),
    ] = 0,
    grasp_seeds: Annotated[
        int,
        typer.Option(
            help="Train the grasp stages with this many seeds and keep the module whose "
            "c2_hat ranks the held-out hard states best (0: the preset's, 1)."
        ),
    ] = 0,
    paper_success: Annotated[
        bool,
        typer.Option(
            help="Label grasps and verify the relay by the paper's lift and turn alone "
            "(the CPU presets also use the shipped model's 2 cm origin-shift check)."
        ),
    ] = False,
    weight_average: Annotated[
        float | None,
        typer.Option(
            help="Every module's critic stage keeps a moving average of its weights with "
            "this decay (0: off; default: the preset's, off)."
        ),
    ] = None,
) -> None:
    """Collect, train both modules with relay, and write a policy to OUT/policy."""
    import shutil
    from dataclasses import replace

    _set_threads(threads)
    from preafford.learning.pipeline import preset, run_pipeline
    from preafford.policy import DEFAULT_MODEL

    try:
        cfg = preset(config, device=device, seed=seed)
        if pivot_trials:  # the wall pivot extension on top of the preset (0 in every one)
            cfg = replace(cfg, pivot_trials=pivot_trials)
        if grasp_views:  # several views per grasped state (1 in every preset)
            cfg = replace(cfg, grasp_views=grasp_views)
        if shapes_per_category:  # more (or fewer) procedural shapes (10 in every preset)
            cfg = replace(cfg, shapes_per_category=shapes_per_category)
        if grasp_seeds:  # several training seeds of the grasp stages (1 in every preset)
            cfg = replace(cfg, grasp_seeds=grasp_seeds)
        if weight_average is not None:  # both modules' trainings and their fine-tunes
            cfg = replace(
                cfg,
                grasp_train=replace(cfg.grasp_train, weight_average=weight_average),
                pregrasp_train=replace(cfg.pregrasp_train, weight_average=weight_average),
            )
        if paper_success:  # the paper's grasp success labels every stage (paper preset's)
            cfg = replace(cfg, label_max_slip=None, relay=replace(cfg.relay, verify_max_slip=None))
        summary = run_pipeline(cfg, out, workers=workers)
    except ValueError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    if install:
        if DEFAULT_MODEL.exists():
            shutil.rmtree(DEFAULT_MODEL)
        shutil.copytree(out / "policy", DEFAULT_MODEL)
    typer.echo(json.dumps({k: summary[k] for k in ("seconds", "stage_seconds", "data")}))


@app.command()
def evaluate(
    model: Annotated[str, typer.Option(help="Policy directory (default: the shipped one).")] = "",
    trials_per_pair: Annotated[int, typer.Option(help="K episodes per category x scene.")] = 10,
    table3_trials: Annotated[int, typer.Option(help="K for Table III (0: skip it).")] = -1,
    workers: Annotated[int, typer.Option(help="Processes (0 = all cores).")] = 0,
    seed: Annotated[int, typer.Option(help="Seed of every episode.")] = 0,
    out: Annotated[Path, typer.Option(help="Results directory (resumed).")] = Path("runs/eval"),
    scenes: Annotated[str, typer.Option(help="Comma-separated scenes.")] = "",
    settings: Annotated[str, typer.Option(help="Comma-separated settings.")] = "",
    object_dir: Annotated[
        Path | None, typer.Option(help="Evaluate meshes from ROOT/<category>/ instead.")
    ] = None,
) -> None:
    """The paper's Table II (and Table III with a theta_g sweep); prints Markdown."""
    from preafford.evaluate import evaluate as run
    from preafford.geometry import SCENES

    try:
        report = run(
            out,
            model or None,
            trials_per_pair,
            workers,
            seed,
            scenes=[s for s in scenes.split(",") if s] or SCENES,
            settings=[s for s in settings.split(",") if s] or None,
            table3_k=None if table3_trials < 0 else table3_trials,
            object_dir=object_dir,
        )
    except (ValueError, FileNotFoundError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo("Table II: grasp success after pre-grasping (%)\n")
    typer.echo(report["markdown2"])
    typer.echo("\nSuccesses per object category (all scenes)\n")
    typer.echo(report["markdown_categories"])
    typer.echo("\nHow the episodes ended (train / test, all scenes)\n")
    typer.echo(report["markdown_endings"])
    typer.echo("\nWhy the loop stopped pushing (train / test, all scenes)\n")
    typer.echo(report["markdown_stops"])
    if "markdown3" in report:
        typer.echo("\nTable III: pre-grasping and success rates in multi (%)\n")
        typer.echo(report["markdown3"])
        typer.echo(
            f"\ntheta_g with the most successes on the train categories (G + U): "
            f"{report['best_theta_train']:g}; Table II ran at the model's {report['theta_g']:g}"
        )
    typer.echo(
        f"\nwritten: {out / 'table2.json'}, {out / 'categories.json'}"
        + (f", {out / 'table3.json'}" if "table3" in report else "")
    )


@data_app.command("stats")
def data_stats(dirs: Annotated[list[Path], typer.Argument(help="Dataset directories.")]) -> None:
    """Counts per category, scene and outcome, and the success share (JSON)."""
    from preafford.learning.dataset import DatasetError, stats

    try:
        typer.echo(json.dumps(stats(dirs), indent=2))
    except DatasetError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None


@data_app.command("merge")
def data_merge(
    sources: Annotated[list[Path], typer.Argument(help="Dataset directories to merge.")],
    out: Annotated[Path, typer.Option(help="Destination dataset directory.")],
) -> None:
    """Merge datasets collected with the same configuration (e.g. on several machines)."""
    from preafford.learning.dataset import DatasetError, merge

    try:
        n = merge(sources, out)
    except DatasetError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(json.dumps({"copied_shards": n, "out": str(out)}))


@data_app.command("decisions")
def data_decisions(
    data: Annotated[Path, typer.Argument(help="A grasp dataset (e.g. loop-state trials).")],
    model: Annotated[
        list[str], typer.Option(help="Policy directory; repeat to compare (default: shipped).")
    ] = None,
    all_shapes: Annotated[
        bool, typer.Option("--all-shapes", help="Every state, not only held-out shapes.")
    ] = False,
    limit: Annotated[int, typer.Option(help="At most this many states (0: all).")] = 0,
    workers: Annotated[int, typer.Option(help="Processes (0 = all cores).")] = 0,
) -> None:
    """Each policy's stop decision (c2_hat >= theta_g) and chosen grasp, executed, at the
    stored states: precision and recall of its stops per hard / easy objects (JSON)."""
    from preafford.learning.decisions import grasp_decisions

    try:
        report = grasp_decisions(data, list(model or [""]), not all_shapes, limit or None, workers)
    except (ValueError, OSError) as exc:  # a bad dataset or checkpoint
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(json.dumps(report, indent=2))


@data_app.command("validate")
def data_validate(
    data: Annotated[list[Path], typer.Argument(help="Grasp dataset directories.")],
    model: Annotated[
        list[str],
        typer.Option(help="Policy or grasp module directory; repeat (default: shipped)"),
    ] = None,
    all_shapes: Annotated[
        bool, typer.Option("--all-shapes", help="Every state, not only held-out shapes.")
    ] = False,
) -> None:
    """Each grasp module's validation metrics (critic accuracy / AUC, c2_hat's AUC over
    hard-object states, proposal coverage) on the same stored states (JSON)."""
    from preafford.learning.decisions import grasp_validation

    try:
        report = grasp_validation(data, list(model or [""]), not all_shapes)
    except (ValueError, OSError) as exc:  # a bad dataset or checkpoint
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(json.dumps(report, indent=2))


@bench_app.command("infer")
def bench_infer_cmd(
    model: Annotated[str, typer.Option(help="Policy directory (default: the shipped one).")] = "",
    repeats: Annotated[int, typer.Option(help="Observations timed.")] = 10,
    threads: Annotated[int, typer.Option(help="Torch threads (0 = default).")] = 0,
) -> None:
    """Heatmap (A1 + A2), full plan() and loop-step seconds for 4096-point observations."""
    from preafford.bench import bench_infer

    typer.echo(json.dumps(bench_infer(model or None, repeats, threads)))


@bench_app.command("collect")
def bench_collect_cmd(
    trials: Annotated[int, typer.Option(help="Trials of each kind.")] = 40,
) -> None:
    """Labelled interactions per core-hour, end to end (observation and storage included)."""
    from preafford.bench import bench_collect

    typer.echo(json.dumps(bench_collect(trials)))


@app.command()
def episode(
    setting: Annotated[str, typer.Option(help="Evaluation setting, e.g. preafford.")] = "preafford",
    category: Annotated[str, typer.Option("--object", help="Object category.")] = "tablet",
    scene: Annotated[str, typer.Option(help="edge, wall, slope, slot or multi.")] = "edge",
    k: Annotated[int, typer.Option(help="The episode's index in its cell (0 .. K-1).")] = 0,
    seed: Annotated[int, typer.Option(help="The evaluation's --seed.")] = 0,
    theta_g: Annotated[
        float | None, typer.Option(help="Table III's theta_g (default: the model's own).")
    ] = None,
    model: Annotated[str, typer.Option(help="Policy directory (default: the shipped one).")] = "",
    from_eval: Annotated[
        Path | None,
        typer.Option(help="An evaluate --out directory: take the episode of --line from it."),
    ] = None,
    line: Annotated[
        int, typer.Option(help="With --from-eval: the line of trials.jsonl (0: list them).")
    ] = 0,
    record: Annotated[
        Path | None, typer.Option(help="The recording (.rrd; default: a new file in recordings/).")
    ] = None,
) -> None:
    """Re-run one evaluation episode as `evaluate` runs it and record it to Rerun.

    Prints the steps and how the episode ended (with --from-eval, also whether that matches
    the stored result; without --line, the numbered episodes stored there, to choose from).
    Open the recording with `preafford explore --recording FILE`.
    Exit code 2 (one line) for an unknown setting, category or scene, or an unreadable
    evaluation directory.
    """
    from preafford.evaluate import episode_spec, run_episode, stored_trial, stored_trials
    from preafford.record import format_summary, format_table, read_session

    stored = None
    try:
        if from_eval is not None and line == 0:
            typer.echo(format_table(stored_trials(from_eval)))
            return
        if from_eval is not None:
            spec, seed, stored_model, stored = stored_trial(from_eval, line)
            model = model or stored_model or ""
        else:
            spec = episode_spec(setting, category, scene, k, theta_g, model or None)
        result, path = run_episode(spec, seed, model or None, record)
    except (ValueError, FileNotFoundError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(format_summary(read_session(path)))
    typer.echo(
        f"\n{spec.setting} / {spec.category} / {spec.scene} / k {spec.k} / seed {seed} "
        f"(theta_g {spec.theta_g:g}): ended {result['ended']}, stopped pushing: {result['stop']}"
    )
    if stored is not None:
        same = all(stored.get(f) == result[f] for f in ("ended", "stop", "c2"))
        typer.echo(
            f"stored in {from_eval}: ended {stored.get('ended')}, stopped {stored.get('stop')}"
            + (" (the same episode)" if same else " (this run differs from it)")
        )
    typer.echo(f"recording: {path}")


@app.command()
def replay(
    file: Annotated[Path, typer.Argument(help="A session recording (.rrd).")],
    tolerance: Annotated[
        float, typer.Option(help="Largest allowed position (m) / rotation (rad) deviation.")
    ] = 1e-4,
    summary: Annotated[
        bool, typer.Option("--summary", help="Print the logged steps; do not simulate.")
    ] = False,
) -> None:
    """Re-execute a recorded session in SAPIEN and print the deviation per step.

    Exit code 1 when a step deviates beyond the tolerance, 2 when the file is not a
    readable session recording. With --summary, print the step table read from the file.
    """
    from preafford.record import RecordingError, format_summary, read_session
    from preafford.record import replay as replay_session

    try:
        if summary:
            typer.echo(format_summary(read_session(file)))
            return
        report = replay_session(file, tolerance=tolerance)
    except RecordingError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    typer.echo(report.format())
    if not report.ok:
        raise typer.Exit(1)


@app.command()
def explore(
    scene: Annotated[str, typer.Option(help="Scene: edge, wall, slope, slot or multi.")] = "edge",
    category: Annotated[str, typer.Option("--object", help="Object category.")] = "tablet",
    seed: Annotated[int, typer.Option(help="Seed of the scene, the shape and the placement.")] = 0,
    object_file: Annotated[
        Path | None, typer.Option("--object-file", help="A mesh file to explore instead.")
    ] = None,
    model: Annotated[
        Path | None, typer.Option(help="Policy directory (default: the shipped model).")
    ] = None,
    host: Annotated[str, typer.Option(help="Address to listen on (loopback only by default).")] = (
        "127.0.0.1"
    ),
    port: Annotated[int, typer.Option(help="Port (the next free one if it is busy).")] = 8080,
    recording: Annotated[
        Path | None, typer.Option(help="A session .rrd to browse and resume from.")
    ] = None,
    recordings_dir: Annotated[
        Path, typer.Option(help="Where sessions are recorded (.rrd).")
    ] = Path("recordings"),
) -> None:
    """Serve the explorer web UI (viser): heatmaps, click-and-drag pushes, grasps, Auto, Undo.

    Every step is recorded to one .rrd per session. Exit code 2 (one line) when the model
    or the recording cannot be read.
    """
    from explorer.serve import ExploreOptions, serve

    options = ExploreOptions(
        scene=scene,
        category=category,
        seed=seed,
        object_file=object_file,
        model=model,
        host=host,
        port=port,
        recording=recording,
        recordings_dir=recordings_dir,
    )
    try:
        serve(options, echo=typer.echo)
    except ValueError as exc:  # RecordingError is a ValueError
        typer.echo(f"error: {' '.join(str(exc).split())}", err=True)
        raise typer.Exit(2) from None


@bench_app.command("explore")
def bench_explore_cmd(
    model: Annotated[
        Path | None, typer.Option(help="Policy directory (default: the shipped model).")
    ] = None,
    repeats: Annotated[int, typer.Option(help="Timed repeats per measurement.")] = 5,
    scene: Annotated[str, typer.Option(help="Scene name.")] = "edge",
    category: Annotated[str, typer.Option("--object", help="Object category.")] = "tablet",
) -> None:
    """Explorer latencies: click -> proposals drawn, Push -> animation -> new heatmaps."""
    from explorer.bench import bench_explore

    try:
        result = bench_explore(model, repeats=repeats, scene=scene, category=category)
    except ValueError as exc:
        typer.echo(f"error: {' '.join(str(exc).split())}", err=True)
        raise typer.Exit(2) from None
    typer.echo(json.dumps(result))


def main() -> None:
    app()


if __name__ == "__main__":
    main()
