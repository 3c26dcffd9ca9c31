"""Grasp decisions at stored states: a model-selection check closer to the closed loop.

Held-out critic AUC scores the grasps a dataset happened to label; the closed loop instead
asks two things of the grasp module at each state it reaches: is c2_hat >= theta_g (stop
pushing), and does the grasp it then chooses lift the object? This module replays those
two decisions for one or more policies at the stored states of a grasp dataset, most
usefully loop-state trials (``collect grasp --loop-policy``: the states a closed loop
stopped at), and executes each policy's chosen grasp in the simulator.

Per policy and object group (hard / easy): ``states``; ``lifts``, states where the chosen
grasp lifts; ``stops``, states with c2_hat >= the policy's theta_g; ``stop_lifts``, stops
whose grasp lifts; ``precision`` = stop_lifts / stops (a stop that fails ends an episode);
``recall`` = stop_lifts / lifts; ``mean_c2``; and ``sweep``, stops and stop_lifts per
theta_g of the evaluation's sweep. Every policy sees the same observation of a state.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import ProcessPoolExecutor
from functools import lru_cache
from pathlib import Path

import numpy as np

from preafford.evaluate import THETA_SWEEP
from preafford.learning.dataset import DatasetError, TrialStore
from preafford.learning.train import is_validation

#: Observation seeds of replayed states: offset from the trial index so that they differ
#: from the seeds the collection drew (a fresh view, as the loop would have).
OBSERVATION_SEED = 7000


@lru_cache(maxsize=8)
def _policy(model: str):
    from preafford.policy import PreAffordPolicy

    return PreAffordPolicy.load(model or None)


def _init_worker(threads: int) -> None:
    import torch

    torch.set_num_threads(threads)


def replay_state(job: tuple[str, int, list[str]]) -> dict:
    """Each policy's c2_hat and chosen grasp (executed) at trial ``index`` of ``data``."""
    from preafford.learning.collect import cached_object, cached_scene
    from preafford.sim import ObjectState, grasp, observe

    data, index, models = job
    store, row_of = _store(data)
    i = row_of[index]
    m = store.meta[i]
    a = store.arrays(i, ["state"])["state"]
    state = ObjectState(tuple(map(float, a[:3])), tuple(map(float, a[3:])))
    scene = cached_scene(m["scene"], m["scene_seed"])
    obj = cached_object(m["category"], m["shape"])
    row: dict = {"index": index, "hard": bool(obj.hard), "scene": m["scene"], "models": []}
    views = {}  # one observation per camera: policies of one resolution share it
    for model in models:
        policy = _policy(model)
        cam = policy.camera()
        if cam not in views:
            views[cam] = observe(scene, obj, state, seed=OBSERVATION_SEED + index, config=cam)
        obs = views[cam]
        props = policy.grasp_proposals(obs)
        c2 = float(np.mean([g.score for g in props])) if props else 0.0
        lifted = False
        if props:
            chosen = policy.choose_grasp(obs, props)
            lifted = bool(grasp(scene, obj, state, chosen.action).success)
        row["models"].append({"c2": c2, "lifted": lifted})
    return row


@lru_cache(maxsize=2)
def _store(data: str) -> tuple[TrialStore, dict[int, int]]:
    """The dataset, opened once per process, and the row of each trial index."""
    store = TrialStore(Path(data))
    return store, {m["index"]: i for i, m in enumerate(store.meta)}


def _group_summary(rows: list[dict], k: int, theta: float) -> dict:
    c2 = np.array([r["models"][k]["c2"] for r in rows], float)
    lifted = np.array([r["models"][k]["lifted"] for r in rows], bool)

    def at(t: float) -> dict:
        stop = c2 >= t
        return {"stops": int(stop.sum()), "stop_lifts": int((stop & lifted).sum())}

    own = at(theta)
    lifts = int(lifted.sum())
    return {
        "states": len(rows),
        "lifts": lifts,
        **own,
        "precision": own["stop_lifts"] / own["stops"] if own["stops"] else None,
        "recall": own["stop_lifts"] / lifts if lifts else None,
        "mean_c2": float(c2.mean()) if len(rows) else None,
        "sweep": {str(t): at(t) for t in THETA_SWEEP},
    }


def grasp_decisions(
    data: Path | str,
    models: list[str],
    held_out_only: bool = True,
    limit: int | None = None,
    workers: int = 0,
    progress: bool = True,
) -> dict:
    """Replay each policy's stop decision and grasp choice at the stored states of the
    grasp dataset ``data`` (see the module docstring); ``models`` are policy directories
    ("" for the shipped one). ``held_out_only``: only validation shapes (never trained
    on); ``limit``: at most this many states (the first by index)."""
    from preafford.policy import policy_config
    from preafford.progress import tqdm

    if not models:
        raise ValueError("give at least one policy directory (--model)")
    store, _ = _store(str(data))
    if store.kind != "grasp":
        raise DatasetError(f"{data} holds {store.kind} trials; grasp decisions need grasp trials")
    thetas = [policy_config(m or None).theta_g for m in models]  # fails early on a bad model
    indices = sorted(
        m["index"] for m in store.meta if not held_out_only or is_validation(int(m["shape"]))
    )[:limit]
    if not indices:
        raise DatasetError(f"{data} has no {'held-out ' if held_out_only else ''}states")
    jobs = [(str(data), i, list(models)) for i in indices]
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    bar = tqdm(total=len(jobs), disable=not progress, desc="grasp decisions", unit="state")
    rows: list[dict] = []
    pool = None
    try:
        if workers == 1:
            results = map(replay_state, jobs)
        else:
            pool = ProcessPoolExecutor(
                workers, mp_context=mp.get_context("spawn"), initializer=_init_worker, initargs=(1,)
            )
            results = pool.map(replay_state, jobs, chunksize=4)
        for r in results:
            rows.append(r)
            bar.update(1)
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    out: dict = {"data": str(data), "held_out_only": held_out_only, "models": {}}
    for k, (model, theta) in enumerate(zip(models, thetas, strict=True)):
        out["models"][model or "default"] = {
            "theta_g": theta,
            **{
                group: _group_summary([r for r in rows if r["hard"] == hard], k, theta)
                for group, hard in (("hard", True), ("easy", False))
            },
        }
    return out


def grasp_module_of(model: str):
    """The grasp module of a policy directory ("" for the shipped one) or a module
    directory (``RUN/module``, as training writes it)."""
    from preafford.learning.checkpoint import load_module
    from preafford.policy import POLICY_FILE

    if not model or (Path(model) / POLICY_FILE).exists():
        return _policy(model).grasp_module
    return load_module(Path(model), action="grasp")


def grasp_validation(
    data: list[Path | str], models: list[str], held_out_only: bool = True, progress: bool = True
) -> dict:
    """Training's validation metrics of each grasp module (``grasp_module_of``) on the same
    stored states of the grasp datasets ``data``: critic accuracy and AUC over the recorded
    grasps, ``graspability_auc_hard`` (how c2_hat ranks hard-object states where a
    recorded grasp lifted above those where none did) and proposal coverage. Two runs'
    own metrics are measured on their own held-out shapes; this puts their modules on one
    set, e.g. a held-out set neither trained on."""
    import torch

    from preafford.learning.train import ExampleSet, load_grasp_examples, validate_module

    if not models:
        raise ValueError("give at least one policy or module directory (--model)")
    modules = {m or "default": grasp_module_of(m) for m in models}  # fails early
    try:
        examples = load_grasp_examples([Path(d) for d in data])
    except ValueError as exc:  # a pre-grasp or pivot dataset
        raise DatasetError(str(exc)) from None
    if held_out_only:
        examples = [e for e in examples if is_validation(e.shape_key[1])]
    if not examples:
        raise DatasetError(f"{data} has no {'held-out ' if held_out_only else ''}states")
    sets: dict = {}  # one hierarchy per backbone layout
    report = {"states": len(examples), "hard_states": sum(e.hard for e in examples), "models": {}}
    for name, module in modules.items():
        key = repr(module.config.backbone)
        if key not in sets:
            sets[key] = ExampleSet(examples, module.config.backbone, progress)
        metrics = validate_module(module, sets[key], examples, torch.device("cpu"))
        report["models"][name] = {k: v for k, v in metrics.items() if k != "val_examples"}
    return report
