"""Shared fixtures. Tests that need ../shared/data fail in CI when it is missing and skip elsewhere."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pseudo_rgbd.paths import data_dir


def _require(sub: str) -> Path:
    p = data_dir() / sub
    if not p.exists():
        msg = f"real data not found at {p} (set PSEUDO_RGBD_DATA to the shared data folder)"
        if os.environ.get("CI"):
            pytest.fail(msg)
        pytest.skip(msg)
    return p


@pytest.fixture
def data_root() -> Path:
    return _require("")


@pytest.fixture
def sevenscenes_dir() -> Path:
    return _require("7scenes-redkitchen")


@pytest.fixture
def kitti_dir() -> Path:
    return _require("kitti-odometry")


@pytest.fixture
def traj_dir() -> Path:
    return _require("trajectories")
