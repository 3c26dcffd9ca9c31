"""The paper's evaluation protocol (section IV): Table II and Table III.

Table II: every setting (W/o pre-grasping, Random-direction Push, Center-point Push, Ours
w/o closed loop, Ours) on the hard-to-grasp train categories and the unseen test
categories, in all five scenes. Table III: in the multi scene, the rate of performing a
pre-grasp and the success rate on graspable (easy) and ungraspable (hard) objects,
train and test, over a theta_g sweep; Table II runs at the policy's own theta_g.

A trial is a pure function of (setting, category, scene, k, seed): scene variation,
shape, placement and camera views are all seeded, and the same trial index gives the
same start for every setting (paired comparison). Shapes are drawn from seeds >= 100,
which no collection ever uses (collections draw 0 .. shapes_per_category - 1 < 100): the train
categories are seen, their evaluated shapes are not. The object is placed near one of
the scene's features (random for multi) at 0.02-0.20 m. The metric is the grasp success
after pre-grasping: the final grasp of the episode lifts the object (GraspOutcome).

Results are appended to ``OUT/trials.jsonl`` as they finish, so an interrupted
evaluation resumes where it stopped; tables are computed from that file.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from preafford.geometry import EVAL_SHAPE_OFFSET, SCENES, SPLITS
from preafford.policy import STOP_REASONS
from preafford.sim.primitives import GRASP_CAUSES

SETTING_LABELS = {
    "no_pregrasp": "W/o pre-grasping",
    "random_direction": "Random-direction Push",
    "center_point": "Center-point Push",
    "open_loop": "Ours w/o closed-loop",
    "preafford": "Ours",
    # Not in the paper: its two baselines inside the closed loop, next to "Ours".
    "random_direction_loop": "Random-direction Push, closed loop",
    "center_point_loop": "Center-point Push, closed loop",
    # Not in the paper: "Ours" with the wall pivot module (run when the model has one).
    "preafford_pivot": "Ours + wall pivot (extension)",
}
#: Distance range (m) of the object from the chosen feature.
EVAL_DISTANCE = (0.02, 0.20)
THETA_SWEEP = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
#: How an episode ended (``trials.jsonl`` "ended", counted per cell): the grasp lifted the
#: object; a push was unsafe (the object fell, the gripper pressed the scene, the push
#: started in collision, the simulation blew up; the episode stops there); or the final
#: grasp failed, by ``GraspOutcome.cause``; "error": the episode raised.
ENDINGS = (
    "success",
    "fell_off",
    "push_collision",
    "push_start_collides",
    "push_blew_up",
    *(f"grasp_{c}" for c in GRASP_CAUSES),
    "error",
)
#: Why the episode's loop stopped pushing (``trials.jsonl`` "stop", counted per cell as
#: "stopped"): preafford.policy.STOP_REASONS, or "error".
STOPS = (*STOP_REASONS, "error")
Z95 = 1.959963984540054


def wilson(success: int, trials: int, z: float = Z95) -> list[float]:
    """Wilson score interval of a binomial rate."""
    if trials == 0:
        return [0.0, 1.0]
    p = success / trials
    denom = 1 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return [max(0.0, centre - half), min(1.0, centre + half)]


@dataclass(frozen=True)
class TrialSpec:
    """One evaluation episode."""

    table: str  # "table2", "table3" or "sweep"
    setting: str
    split: str  # "train" / "test" (or "custom" for --object-dir categories)
    hardness: str  # "hard" / "easy"
    category: str
    scene: str
    k: int
    #: Table II runs at the policy's own theta_g (its policy.json), Table III sweeps it.
    theta_g: float = 0.8
    object_file: str = ""

    @property
    def key(self) -> str:
        return json.dumps(asdict(self), sort_keys=True)


def table2_specs(
    k: int,
    scenes: Iterable[str] = SCENES,
    settings: Iterable[str] = SETTING_LABELS,
    categories: dict[str, list[str]] | None = None,
    theta_g: float = 0.8,
) -> list[TrialSpec]:
    cats = categories or {"train": SPLITS["hard"]["train"], "test": SPLITS["hard"]["test"]}
    return [
        TrialSpec("table2", s, split, "hard", c, sc, i, theta_g=theta_g)
        for s in settings
        for split, names in cats.items()
        for c in names
        for sc in scenes
        for i in range(k)
    ]


def table3_specs(k: int, thetas: Iterable[float] = THETA_SWEEP) -> list[TrialSpec]:
    out = []
    for theta in thetas:
        for hardness in ("easy", "hard"):
            for split in ("train", "test"):
                for c in SPLITS[hardness][split]:
                    for i in range(k):
                        out.append(
                            TrialSpec(
                                "table3",
                                "preafford",
                                split,
                                hardness,
                                c,
                                "multi",
                                i,
                                theta_g=float(theta),
                            )
                        )
    return out


# ---------------------------------------------------------------------------- running

_POLICY = None


def _init_worker(model: str | None, threads: int) -> None:
    global _POLICY
    import torch

    from preafford.policy import PreAffordPolicy

    torch.set_num_threads(threads)
    _POLICY = PreAffordPolicy.load(model or None)


def _object_for(spec: TrialSpec, seed: int):
    from preafford.geometry import make_object
    from preafford.geometry.meshes import load_object

    if spec.object_file:
        return load_object(spec.object_file, spec.category, hard=spec.hardness == "hard")
    return make_object(spec.category, EVAL_SHAPE_OFFSET + spec.k + 1000 * seed)


def ending(run) -> str:
    """How a :class:`preafford.policy.Run` ended, as one of ENDINGS."""
    if run.final is None:
        flags = run.steps[-1].outcome.flags
        for name, flag in (
            ("fell_off", flags.fell_off),
            ("push_collision", flags.gripper_collision),
            ("push_start_collides", flags.start_in_collision),
        ):
            if flag:
                return name
        return "push_blew_up"
    if run.final.success:
        return "success"
    return f"grasp_{run.final.cause}"


def _episode(spec: TrialSpec, seed: int):
    """(scene, object, initial state, Run) of one episode with the worker's policy: a pure
    function of (spec, seed) at one torch thread."""
    from preafford.geometry import make_scene
    from preafford.sim.primitives import place_near_random_feature

    rng = np.random.default_rng([seed, spec.k, sum(map(ord, spec.category + spec.scene))])
    scene = make_scene(spec.scene, int(rng.integers(0, 10_000)))
    obj = _object_for(spec, seed)
    _, state = place_near_random_feature(scene, obj, rng, EVAL_DISTANCE)
    policy = _POLICY.baseline(spec.setting).with_config(theta_g=spec.theta_g)
    run = policy.run(scene, obj, state, seed=int(rng.integers(0, 2**31 - 1)))
    return scene, obj, state, run


def _result(spec: TrialSpec, run) -> dict:
    """The ``trials.jsonl`` line of an episode."""
    kinds = [type(s.action).__name__ for s in run.steps]
    # c2_hat of every observation planned on (the first is the necessity check's).
    c2 = [s.c2_before for s in run.steps]
    return {
        "key": spec.key,
        "success": run.success,
        "pregrasped": run.pregrasped,
        "pushes": kinds.count("Push"),
        "pivots": kinds.count("Pivot"),
        "c2_first": c2[0] if c2 else None,
        "c2": [round(float(v), 4) for v in c2],
        "ended": ending(run),
        "stop": run.stop,
        "error": "",
    }


def run_trial(spec: TrialSpec, seed: int) -> dict:
    """One episode with the worker's policy; never raises (errors are recorded)."""
    try:
        return _result(spec, _episode(spec, seed)[3])
    except Exception as exc:  # noqa: BLE001 - counted as a failed, flagged trial
        return {
            "key": spec.key,
            "success": False,
            "pregrasped": False,
            "pushes": 0,
            "pivots": 0,
            "c2_first": None,
            "c2": [],
            "ended": "error",
            "stop": "error",
            "error": f"{type(exc).__name__}: {exc}"[:300],
        }


# ---------------------------------------------------------------------------- one episode


def episode_spec(
    setting: str,
    category: str,
    scene: str,
    k: int,
    theta_g: float | None = None,
    model: str | None = None,
) -> TrialSpec:
    """The spec of one episode of a built-in category as ``evaluate`` runs it: Table II's
    at the model's own theta_g, or Table III's at ``theta_g``."""
    from preafford.policy import policy_config

    if setting not in SETTING_LABELS:
        raise ValueError(f"unknown setting {setting!r}: choose from {', '.join(SETTING_LABELS)}")
    if scene not in SCENES:
        raise ValueError(f"unknown scene {scene!r}: choose from {', '.join(SCENES)}")
    found = [
        (split, hardness)
        for hardness, splits in SPLITS.items()
        for split, names in splits.items()
        if category in names
    ]
    if not found:
        known = sorted(c for splits in SPLITS.values() for names in splits.values() for c in names)
        raise ValueError(f"unknown category {category!r}: choose from {', '.join(known)}")
    if isinstance(k, bool) or not isinstance(k, int) or k < 0:
        raise ValueError(f"k (the episode's index in its cell) must be an integer >= 0, got {k!r}")
    split, hardness = found[0]
    if theta_g is None:
        theta = policy_config(model).theta_g
        return TrialSpec("table2", setting, split, hardness, category, scene, k, theta_g=theta)
    if not 0.0 <= theta_g <= 1.0:
        raise ValueError(f"theta_g must be in [0, 1], got {theta_g}")
    return TrialSpec("table3", setting, split, hardness, category, scene, k, theta_g=theta_g)


def _trial_lines(out: Path) -> tuple[Path, Path, list[str]]:
    header, log = out / "evaluation.json", out / "trials.jsonl"
    if not header.is_file() or not log.is_file():
        raise FileNotFoundError(f"{out} holds no evaluation (evaluation.json, trials.jsonl)")
    return header, log, log.read_text().splitlines()


def stored_trials(out: Path) -> list[dict]:
    """One row per line of OUT/trials.jsonl (``line``, 1-based, and the episode's fields
    and ending), to choose an episode to re-run; unreadable lines are left out."""
    rows = []
    for i, text in enumerate(_trial_lines(Path(out))[2], 1):
        try:
            r = json.loads(text)
            key = json.loads(r["key"])
        except (json.JSONDecodeError, KeyError, TypeError):
            continue  # a line cut by a crash
        rows.append(
            {
                "line": i,
                **{f: key.get(f) for f in ("setting", "split", "category", "scene", "k")},
                "theta_g": key.get("theta_g"),
                "pushes": r.get("pushes"),
                "ended": r.get("ended"),
                "stop": r.get("stop"),
            }
        )
    return rows


def stored_trial(out: Path, line: int) -> tuple[TrialSpec, int, str | None, dict]:
    """(spec, seed, model, stored result) of line ``line`` (1-based) of OUT/trials.jsonl."""
    header, log, lines = _trial_lines(Path(out))
    if not 1 <= line <= len(lines):
        raise ValueError(f"{log} has {len(lines)} episodes; choose a line in 1..{len(lines)}")
    try:
        meta = json.loads(header.read_text())
        result = json.loads(lines[line - 1])
        spec = TrialSpec(**json.loads(result["key"]))
        seed = int(meta["seed"])
    except (json.JSONDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{log} line {line} is not an evaluation episode: {exc}") from None
    model = meta.get("model")
    return spec, seed, None if model in (None, "default") else model, result


def run_episode(
    spec: TrialSpec,
    seed: int,
    model: str | None = None,
    record: Path | str | None = None,
    recordings_dir: Path | str = Path("recordings"),
) -> tuple[dict, Path]:
    """Re-run one evaluation episode exactly as ``evaluate``'s workers do (one torch
    thread) and record it as a session (``record``, or a new file in ``recordings_dir``):
    the ``trials.jsonl`` line it gives and the recording's path. The recording opens in
    the explorer (``--recording``) and replays with ``preafford replay``."""
    from preafford.record import record_run

    _init_worker(model, 1)
    scene, obj, state, run = _episode(spec, seed)
    result = _result(spec, run)
    meta = {"spec": asdict(spec), "seed": seed, "model": model or "default"}
    path = record_run(
        record,
        scene=scene,
        obj=obj,
        initial_state=state,
        run=run,
        heatmaps=lambda obs: _POLICY.affordance_maps(obs).heatmaps(),
        meta={"episode": {**meta, "ended": result["ended"], "stop": result["stop"]}},
        recordings_dir=recordings_dir,
    )
    return result, path


def _run_one(args: tuple[TrialSpec, int]) -> dict:
    return run_trial(*args)


def run_specs(
    specs: list[TrialSpec],
    out: Path,
    model: str | None,
    seed: int,
    workers: int,
    progress: bool = True,
) -> list[dict]:
    """Run the specs not yet in OUT/trials.jsonl; return every result for them."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    from preafford.progress import tqdm

    out.mkdir(parents=True, exist_ok=True)
    log = out / "trials.jsonl"
    done: dict[str, dict] = {}
    if log.exists():
        for line in log.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a crash
            done[r["key"]] = r
    header = out / "evaluation.json"
    meta = {"seed": seed, "model": model or "default"}
    if header.exists() and json.loads(header.read_text()) != meta:
        raise ValueError(f"{out} holds an evaluation with another seed or model; use a new --out")
    header.write_text(json.dumps(meta))
    todo = [s for s in dict.fromkeys(specs) if s.key not in done]
    workers = max(1, workers or os.cpu_count() or 1)
    bar = tqdm(total=len(todo), disable=not progress, desc="evaluate", unit="episode")
    with open(log, "a") as f:
        if workers == 1:
            _init_worker(model, 1)
            results = (run_trial(s, seed) for s in todo)
            pool = None
        else:
            pool = ProcessPoolExecutor(
                workers,
                mp_context=mp.get_context("spawn"),
                initializer=_init_worker,
                initargs=(model, 1),
            )
            results = pool.map(_run_one, [(s, seed) for s in todo], chunksize=2)
        wins = 0
        try:
            for n, r in enumerate(results, 1):
                f.write(json.dumps(r) + "\n")
                f.flush()
                done[r["key"]] = r
                wins += r["success"]
                bar.update(1)
                bar.set_postfix(success=f"{wins / n:.2f}", refresh=False)
        finally:
            bar.close()
            if pool is not None:
                pool.shutdown(cancel_futures=True)
    return [done[s.key] for s in specs]


# ---------------------------------------------------------------------------- tables


def _counts(results: list[dict], key: str, names: tuple[str, ...]) -> dict[str, int]:
    """Counts per value of ``key`` ("ended": ENDINGS, "stop": STOPS); results from before
    the field count as "unknown"."""
    counts = dict.fromkeys(names, 0)
    for r in results:
        e = r.get(key, "error" if r.get("error") else "unknown")
        counts[e] = counts.get(e, 0) + 1
    return counts


def _cell(results: list[dict]) -> dict:
    n = len(results)
    s = sum(bool(r["success"]) for r in results)
    return {
        "success": s,
        "trials": n,
        "rate": s / n if n else 0.0,
        "ci95": wilson(s, n),
        "errors": sum(bool(r.get("error")) for r in results),
        "ended": _counts(results, "ended", ENDINGS),
        "stopped": _counts(results, "stop", STOPS),
    }


def _by_setting_split(specs: list[TrialSpec], results: list[dict], field: str) -> dict:
    """{setting: {split: {spec.<field>: [results]}}}, in the order the specs come."""
    out: dict = {}
    for spec, r in zip(specs, results, strict=True):
        out.setdefault(spec.setting, {}).setdefault(spec.split, {}).setdefault(
            getattr(spec, field), []
        ).append(r)
    return out


def table2(specs: list[TrialSpec], results: list[dict]) -> dict:
    """{setting: {split: {scene | "avg": cell}}}; avg pools every trial of the split."""
    table: dict = {}
    for setting, splits in _by_setting_split(specs, results, "scene").items():
        table[setting] = {}
        for split, scenes in splits.items():
            row = {sc: _cell(rs) for sc, rs in scenes.items()}
            row["avg"] = _cell([r for rs in scenes.values() for r in rs])
            table[setting][split] = row
    return table


def categories_table(specs: list[TrialSpec], results: list[dict]) -> dict:
    """{setting: {split: {category: cell}}}: Table II per object category, all scenes
    pooled (which categories a setting fails on; with --object-dir, the user's own)."""
    return {
        setting: {
            split: {cat: _cell(rs) for cat, rs in cats.items()} for split, cats in splits.items()
        }
        for setting, splits in _by_setting_split(specs, results, "category").items()
    }


def table3(specs: list[TrialSpec], results: list[dict]) -> dict:
    """{theta_g: {split: {"G"|"U": {"pregrasp_rate", "success_rate", ...}}}}."""
    groups: dict = {}
    for spec, r in zip(specs, results, strict=True):
        g = "U" if spec.hardness == "hard" else "G"
        groups.setdefault(f"{spec.theta_g:g}", {}).setdefault(spec.split, {}).setdefault(
            g, []
        ).append(r)
    table: dict = {}
    for theta, splits in groups.items():
        table[theta] = {}
        for split, gs in splits.items():
            table[theta][split] = {}
            for g, rs in gs.items():
                n = len(rs)
                pre = sum(bool(r["pregrasped"]) for r in rs)
                cell = _cell(rs)
                table[theta][split][g] = {
                    "trials": n,
                    "pregrasped": pre,
                    "pregrasp_rate": pre / n if n else 0.0,
                    "pregrasp_ci95": wilson(pre, n),
                    "success": cell["success"],
                    "success_rate": cell["rate"],
                    "success_ci95": cell["ci95"],
                }
    return table


def best_theta(t3: dict, split: str = "train", reference: float = 0.8) -> float:
    """The swept theta_g with the most successes on ``split``'s easy and hard objects
    pooled (ties: the one nearest ``reference``, the paper's 0.8). Choose on the train
    categories: the test categories stay unseen by the choice."""
    if not t3:
        raise ValueError("no Table III results to choose theta_g from")

    def successes(theta: str) -> int:
        return sum(c["success"] for c in t3[theta].get(split, {}).values())

    return float(min(t3, key=lambda t: (-successes(t), abs(float(t) - reference))))


PAPER_TABLE2 = {
    "no_pregrasp": ([2.3, 3.8, 4.3, 3.4, 4.0, 3.6], [6.1, 2.3, 2.9, 5.7, 6.0, 4.6]),
    "random_direction": ([21.6, 10.3, 6.4, 16.8, 18.1, 14.6], [24.9, 17.2, 12.1, 18.4, 23.0, 19.1]),
    "center_point": ([32.5, 23.7, 40.5, 39.2, 39.0, 35.0], [25.1, 17.4, 28.0, 30.2, 21.5, 24.4]),
    "open_loop": ([67.2, 41.5, 58.3, 76.9, 63.6, 61.5], [56.4, 37.3, 62.6, 75.8, 55.4, 57.5]),
    "preafford": ([81.4, 43.4, 73.1, 83.5, 74.1, 71.1], [83.7, 47.6, 80.5, 83.0, 74.6, 73.9]),
}


def markdown_table2(t2: dict, scenes: Iterable[str] = SCENES) -> str:
    """Success % per setting (rows) and split x scene (columns): the paper's train and test
    halves, then any other split the table holds (``custom``: --object-dir categories
    that are in neither of the paper's splits)."""
    cols = [*scenes, "avg"]
    others = sorted({sp for row in t2.values() for sp in row} - {"train", "test"})
    splits = ["train", "test", *others]
    head = "| Setting | " + " | ".join(f"{sp} {c}" for sp in splits for c in cols) + " |"
    lines = [head, "|" + "---|" * (1 + len(splits) * len(cols))]
    for setting, label in SETTING_LABELS.items():
        if setting not in t2:
            continue
        cells = []
        for split in splits:
            row = t2[setting].get(split, {})
            cells += [f"{100 * row[c]['rate']:.1f}" if c in row else "-" for c in cols]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_table3(t3: dict) -> str:
    lines = [
        "| theta_g | metric | train G | train U | test G | test U |",
        "|---|---|---|---|---|---|",
    ]
    for theta in sorted(t3, key=float):
        for metric, key in (
            ("pre-grasping rate", "pregrasp_rate"),
            ("success rate", "success_rate"),
        ):
            cells = [
                f"{100 * t3[theta].get(sp, {}).get(g, {}).get(key, float('nan')):.1f}"
                for sp in ("train", "test")
                for g in ("G", "U")
            ]
            lines.append(f"| {theta} | {metric} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_categories(tc: dict) -> str:
    """Successes / episodes per setting (rows) and category (columns, split by split)."""
    cols: list[tuple[str, str]] = []
    for splits in tc.values():
        for split, cats in splits.items():
            cols += [(split, c) for c in cats if (split, c) not in cols]
    lines = [
        "| Setting | " + " | ".join(f"{sp} {c}" for sp, c in cols) + " |",
        "|---|" + "---|" * len(cols),
    ]
    for setting, label in SETTING_LABELS.items():
        if setting not in tc:
            continue
        cells = []
        for sp, c in cols:
            cell = tc[setting].get(sp, {}).get(c)
            cells.append(f"{cell['success']}/{cell['trials']}" if cell else "-")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def markdown_endings(t2: dict, key: str = "ended") -> str:
    """How the episodes of each setting ended (``key`` "ended") or why their loop stopped
    pushing ("stopped"), pooled over scenes (counts; train / test)."""
    names = ENDINGS if key == "ended" else STOPS
    used = [e for e in names if any(t2[st][sp]["avg"][key].get(e, 0) for st in t2 for sp in t2[st])]
    lines = [
        "| Setting | " + " | ".join(used) + " |",
        "|---|" + "---|" * len(used),
    ]
    for setting, label in SETTING_LABELS.items():
        if setting not in t2:
            continue
        cells = []
        for e in used:
            parts = [
                str(t2[setting][sp]["avg"][key].get(e, 0))
                for sp in ("train", "test")
                if sp in t2[setting]
            ]
            cells.append(" / ".join(parts))
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def object_dir_categories(root: Path) -> list[tuple[str, str, str, str]]:
    """(split, hardness, category, file) for every mesh under ROOT/<category>/."""
    out = []
    exts = {".obj", ".stl", ".ply", ".glb", ".gltf", ".off"}
    for cat_dir in sorted(p for p in Path(root).iterdir() if p.is_dir()):
        cat = cat_dir.name
        hardness = "easy" if any(cat in SPLITS["easy"][s] for s in SPLITS["easy"]) else "hard"
        split = next((s for s in ("train", "test") if cat in SPLITS[hardness][s]), "custom")
        for f in sorted(cat_dir.rglob("*")):
            if f.suffix.lower() in exts:
                out.append((split, hardness, cat, str(f)))
    if not out:
        raise ValueError(f"{root}: no meshes found (expected ROOT/<category>/<mesh files>)")
    return out


def check_object_files(entries: Iterable[tuple[str, str, str, str]]) -> None:
    """Load every mesh of :func:`object_dir_categories` once, as the episodes will (which
    also fills the convex decomposition cache they read), and refuse the evaluation with
    every unreadable file named, before any episode runs."""
    from preafford.geometry.meshes import load_object

    bad = []
    for _, hardness, category, path in entries:
        try:
            load_object(path, category, hard=hardness == "hard")
        except (ValueError, OSError) as exc:
            bad.append(f"  {exc}" if path in str(exc) else f"  {path}: {exc}")
    if bad:
        raise ValueError(
            f"{len(bad)} mesh file(s) under --object-dir cannot be evaluated (fix or remove "
            "them):\n" + "\n".join(bad)
        )


def default_settings(model: str | None = None) -> list[str]:
    """Every setting of SETTING_LABELS; the pivot one only when the model has a pivot
    module."""
    from preafford.policy import PIVOT_SETTING, has_pivot_module

    has_pivot = has_pivot_module(model)
    return [s for s in SETTING_LABELS if has_pivot or s != PIVOT_SETTING]


def evaluate(
    out: Path,
    model: str | None = None,
    k: int = 10,
    workers: int = 0,
    seed: int = 0,
    scenes: Iterable[str] = SCENES,
    settings: Iterable[str] | None = None,
    table3_k: int | None = None,
    thetas: Iterable[float] = THETA_SWEEP,
    object_dir: Path | None = None,
    progress: bool = True,
) -> dict:
    """Run Table II (and Table III unless table3_k == 0); write the JSON tables (and
    Table II per category, ``categories.json``) into OUT.
    ``settings`` None: :func:`default_settings` of the model."""
    if settings is None:
        settings = default_settings(model)
    scenes, settings = list(scenes), list(settings)
    bad = [s for s in settings if s not in SETTING_LABELS]
    if bad:
        raise ValueError(f"unknown settings {bad}: choose from {', '.join(SETTING_LABELS)}")
    bad = [s for s in scenes if s not in SCENES]
    if bad:
        raise ValueError(f"unknown scenes {bad}: choose from {', '.join(SCENES)}")
    from preafford.policy import policy_config

    theta = policy_config(model).theta_g  # Table II runs at the model's own theta_g
    if object_dir is not None:
        entries = object_dir_categories(object_dir)
        check_object_files(entries)
        specs = [
            TrialSpec("table2", s, split, hard, cat, sc, i, theta_g=theta, object_file=f)
            for (split, hard, cat, f) in entries
            for s in settings
            for sc in scenes
            for i in range(k)
        ]
    else:
        specs = table2_specs(k, scenes, settings, theta_g=theta)
    t3_specs = (
        []
        if table3_k == 0 or object_dir is not None
        else table3_specs(table3_k or max(1, k // 2), thetas)
    )
    results = run_specs(specs + t3_specs, Path(out), model, seed, workers, progress)
    t2 = table2(specs, results[: len(specs)])
    out = Path(out)
    (out / "table2.json").write_text(json.dumps(t2, indent=2))
    tc = categories_table(specs, results[: len(specs)])
    (out / "categories.json").write_text(json.dumps(tc, indent=2))
    report = {
        "table2": t2,
        "categories": tc,
        "markdown2": markdown_table2(t2, scenes),
        "markdown_categories": markdown_categories(tc),
        "markdown_endings": markdown_endings(t2),
        "markdown_stops": markdown_endings(t2, "stopped"),
    }
    if t3_specs:
        t3 = table3(t3_specs, results[len(specs) :])
        (out / "table3.json").write_text(json.dumps(t3, indent=2))
        report.update(
            table3=t3, markdown3=markdown_table3(t3), best_theta_train=best_theta(t3), theta_g=theta
        )
    return report
