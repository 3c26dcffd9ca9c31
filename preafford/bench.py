"""Benchmarks printed as JSON by ``preafford bench ...``: median wall seconds of real work."""

from __future__ import annotations

import math
import os
import statistics
import time
from collections.abc import Callable

import numpy as np


def _median_time(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def bench_sim(repeats: int = 20, category: str = "tablet", scene_name: str = "edge") -> dict:
    """Median wall time of a push trial, a grasp trial, a scene build and an observation."""
    from preafford.geometry import make_object, make_scene
    from preafford.sim import Grasp, Push, grasp, observe, place, push
    from preafford.sim.sampling import sample_grasp, surface_samples
    from preafford.sim.world import World

    scene = make_scene(scene_name, seed=0)
    obj = make_object(category, seed=0)
    state = place(scene, obj, seed=0)
    c = np.asarray(state.position)
    top = c + np.array([0.0, 0.0, obj.extents[2] / 2])
    push_action = Push(tuple(top), (0.1, 0.0))
    rng = np.random.default_rng(0)
    pts, nrm = surface_samples(obj, state, 32, rng)
    grasps = [sample_grasp(p, n, rng) for p, n in zip(pts, nrm, strict=True)]
    top_down = Grasp(tuple(top), (math.pi, 0.0, 0.0))
    it = iter(range(10**9))

    def one_grasp() -> None:
        i = next(it)
        grasp(scene, obj, state, grasps[i % len(grasps)] if i % 2 else top_down)

    out = {
        "scene": scene_name,
        "category": category,
        "repeats": repeats,
        "build_s": _median_time(lambda: World(scene, obj, state), repeats),
        "push_s": _median_time(lambda: push(scene, obj, state, push_action), repeats),
        "grasp_s": _median_time(one_grasp, repeats),
        "observe_s": _median_time(lambda: observe(scene, obj, state, seed=0), repeats),
    }
    # A labelled trial: one primitive (push and grasp alike) plus the observation it needs.
    per_trial = (out["push_s"] + out["grasp_s"]) / 2 + out["observe_s"]
    out["trials_per_core_hour"] = round(3600.0 / per_trial)
    out["cores"] = os.cpu_count()
    return out


def bench_collect(trials: int = 40) -> dict:
    """End-to-end collection throughput on one core: trials, observations, storage."""
    import tempfile
    from pathlib import Path

    from preafford.learning.collect import CollectConfig, collect

    out: dict = {"trials": trials}
    for kind in ("grasp", "pregrasp"):
        with tempfile.TemporaryDirectory() as d:
            cfg = CollectConfig(kind=kind, shard_size=max(1, trials // 4))
            collect(cfg, Path(d) / "warm", 2, workers=1, progress=False)  # imports, caches
            report = collect(cfg, Path(d) / kind, trials, start=10_000, workers=1, progress=False)
        # A grasp trial executes grasps_per_state grasps from one observed state.
        per_trial = cfg.grasps_per_state if kind == "grasp" else 1
        out[f"{kind}_s_per_trial"] = report.seconds / trials
        out[f"{kind}_trials_per_core_hour"] = round(3600.0 * trials / report.seconds)
        out[f"{kind}_interactions_per_core_hour"] = round(
            3600.0 * trials * per_trial / report.seconds
        )
        out[f"{kind}_success_share" if kind == "grasp" else "pregrasp_safe_share"] = (
            report.successes / trials
        )
    return out


def _screen_times(policy, obs, repeats: int) -> tuple[float, float]:
    """Median seconds for the policy's screen of one of P1's proposals on ``obs``, without
    the turn check (preafford.sim.push_model) and with it (at the policy's margin, or the
    fall margin where the policy has it off)."""
    pushes = policy.choose_pushes(obs, policy.affordance_maps(obs))[:repeats]
    if not pushes:
        return math.nan, math.nan
    turn = policy.config.turn_fall_margin
    turn = policy.config.fall_margin if turn is None else turn
    times = []
    for screen in (
        policy.with_config(turn_fall_margin=None),
        policy.with_config(turn_fall_margin=turn),
    ):
        proposals = iter(pushes * 2)

        def one(screen=screen, proposals=proposals) -> None:
            q = next(proposals)
            screen.push_hazard(obs, q.contact, q.displacement)

        times.append(_median_time(one, max(1, len(pushes) - 1)))
    return times[0], times[1]


def bench_infer(model: str | None = None, repeats: int = 10, threads: int = 0) -> dict:
    """Seconds for the A1 + A2 heatmaps of one 4096-point observation (hierarchy and both
    backbones included), for a full plan() and for one closed-loop step's
    observe_and_plan() (rendering and planning up to PolicyConfig.views views); median
    over ``repeats`` observations (steps: seeds)."""
    import torch

    from preafford.geometry import make_object, make_scene
    from preafford.policy import PreAffordPolicy
    from preafford.sim import place

    if threads > 0:
        torch.set_num_threads(threads)
    policy = PreAffordPolicy.load(model)
    scene, obj = make_scene("edge", 0), make_object("tablet", 0)
    state = place(scene, obj, seed=0)
    observations = [policy.observe(scene, obj, state, seed=i) for i in range(repeats + 1)]
    it = iter(observations)

    def maps() -> None:
        policy.affordance_maps(next(it))

    heat = _median_time(maps, repeats)
    it = iter(observations)
    plan = _median_time(lambda: policy.plan(next(it)), repeats)
    seeds = iter(range(repeats + 1))
    step = _median_time(lambda: policy.observe_and_plan(scene, obj, state, next(seeds)), repeats)
    screen, turned = _screen_times(policy, observations[0], repeats)
    return {
        "heatmaps_s": heat,
        "plan_s": plan,
        "step_s": step,
        "screen_push_s": screen,
        "screen_push_turn_s": turned,
        "views": policy.config.views,
        "n_points": policy.config.n_points,
        "threads": torch.get_num_threads(),
        "model": model or "default",
    }
