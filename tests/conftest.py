"""Shared test fixtures and constants."""

import os

import torch

from preafford.learning.pointnet2 import PointNet2Config

# Under pytest-xdist every core runs a worker process (pyproject.toml's addopts); torch's
# own threads would then oversubscribe the cores.
if os.environ.get("PYTEST_XDIST_WORKER"):
    torch.set_num_threads(1)

#: A PointNet++ small enough for 256-512 point clouds and sub-second training steps.
TINY_BACKBONE = PointNet2Config(
    sa_points=(64, 16),
    sa_radii=(0.1, 0.3),
    sa_neighbours=(16, 16),
    sa_mlps=((16, 16, 32), (32, 32, 64)),
    fp_mlps=((32,), (32,)),
    out_channels=160,
)
