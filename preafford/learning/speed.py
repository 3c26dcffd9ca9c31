"""Speed of the learning code on CPU (a benchmark, not a test).

``python -m preafford.learning.speed [--threads 2] [--repeats 5]`` prints JSON with, for the
small and the paper backbone configs:

* ``hierarchy_s``: :func:`build_hierarchy` for one 4096-point cloud;
* ``backbone_affordance_s``: one backbone pass + the affordance head on all 4096 points
  (one heatmap), inference mode;
* ``two_heatmaps_s``: the A1 + A2 heatmaps of one observation: one shared Hierarchy and
  one backbone + A pass for each of the two modules (project target: <= 0.15 s);
* ``train_step_s``: one training step at batch 16 x 2048 points (Hierarchies precomputed,
  as a dataset would): backbone, critic BCE + proposal cVAE loss on 8 contact points per
  cloud, backward, Adam;
* ``hierarchy_batch16_s``: building those 16 Hierarchies (the dataset's one-off cost).

Medians of ``repeats`` runs after a warm-up. The load average is printed too: the cores
may be shared, and a loaded machine makes intra-op threads much slower.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time
from collections.abc import Callable

import torch

from preafford.learning.networks import Module, ModuleConfig, gather_features
from preafford.learning.pointnet2 import PointNet2Config, build_hierarchy

#: Points of one observation (the camera's default) and of a training sample.
INFERENCE_POINTS = 4096
TRAIN_POINTS = 2048
TRAIN_BATCH = 16
#: Contact points per cloud in a training step.
TRAIN_CONTACTS = 8
#: Extent (m) of the random benchmark clouds: about the camera's crop region.
CLOUD_EXTENT = (0.8, 0.8, 0.3)
DEFAULT_THREADS = 2
DEFAULT_REPEATS = 5


def _median_time(fn: Callable[[], object], repeats: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _cloud(batch: int, n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(seed)
    xyz = torch.rand(batch, n, 3, generator=gen) * torch.tensor(CLOUD_EXTENT)
    feats = torch.rand(batch, n, 4, generator=gen)
    return xyz, feats


def bench_config(backbone: PointNet2Config, repeats: int = DEFAULT_REPEATS) -> dict:
    """Timings (s) of one backbone config; see the module docstring."""
    grasp = Module(ModuleConfig(action="grasp", backbone=backbone)).eval()
    push = Module(ModuleConfig(action="push", backbone=backbone)).eval()
    xyz, feats = _cloud(1, INFERENCE_POINTS, 0)
    hierarchy = build_hierarchy(xyz, backbone)

    def heatmap(module: Module, h=hierarchy) -> torch.Tensor:
        return module.affordance(module.features(xyz, feats, h), xyz)

    def two_heatmaps() -> None:
        h = build_hierarchy(xyz, backbone)
        heatmap(push, h)
        heatmap(grasp, h)

    out: dict = {"parameters_per_backbone": sum(p.numel() for p in grasp.backbone.parameters())}
    out["hierarchy_s"] = _median_time(lambda: build_hierarchy(xyz, backbone), repeats)
    with torch.inference_mode():
        out["backbone_affordance_s"] = _median_time(lambda: heatmap(grasp), repeats)
        out["two_heatmaps_s"] = _median_time(two_heatmaps, repeats)

    txyz, tfeats = _cloud(TRAIN_BATCH, TRAIN_POINTS, 1)
    out["hierarchy_batch16_s"] = _median_time(
        lambda: build_hierarchy(txyz, backbone), max(1, repeats // 2), warmup=0
    )
    th = build_hierarchy(txyz, backbone)
    gen = torch.Generator().manual_seed(2)
    idx = torch.randint(0, TRAIN_POINTS, (TRAIN_BATCH, TRAIN_CONTACTS), generator=gen)
    points = gather_features(txyz, idx).reshape(-1, 3)
    actions = torch.randn(points.shape[0], grasp.action_space.dim, generator=gen)
    labels = (torch.rand(points.shape[0], 1, generator=gen) > 0.5).float()
    trainee = Module(ModuleConfig(action="grasp", backbone=backbone)).train()
    opt = torch.optim.Adam(trainee.parameters(), lr=1e-3)

    def train_step() -> None:
        f = gather_features(trainee.features(txyz, tfeats, th), idx).reshape(points.shape[0], -1)
        logits = trainee.critic_raw(f, points, actions.unsqueeze(1))
        critic = torch.nn.functional.binary_cross_entropy_with_logits(logits, labels)
        loss = critic + trainee.proposal_loss(f, points, actions)
        opt.zero_grad()
        loss.backward()
        opt.step()

    out["train_step_s"] = _median_time(train_step, repeats)
    return {k: round(v, 4) if isinstance(v, float) else v for k, v in out.items()}


def bench_learning(threads: int = DEFAULT_THREADS, repeats: int = DEFAULT_REPEATS) -> dict:
    """Timings of the small and the paper configs with ``threads`` intra-op threads."""
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        result = {
            "threads": threads,
            "repeats": repeats,
            "load_average_1min_before": round(os.getloadavg()[0], 2),
            "cpu_count": os.cpu_count(),
            "small": bench_config(PointNet2Config.small(), repeats),
            "paper": bench_config(PointNet2Config.paper(), repeats),
            "load_average_1min_after": round(os.getloadavg()[0], 2),
        }
    finally:
        torch.set_num_threads(before)
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=DEFAULT_THREADS)
    parser.add_argument("--repeats", type=int, default=DEFAULT_REPEATS)
    args = parser.parse_args()
    print(json.dumps(bench_learning(args.threads, args.repeats), indent=2))


if __name__ == "__main__":
    main()
