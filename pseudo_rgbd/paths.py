"""Where the shared real data and the shipped models live."""

from __future__ import annotations

import os
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
MODELS_DIR = REPO_ROOT / "models"
CONFIGS_DIR = REPO_ROOT / "configs"


def data_dir() -> Path:
    """Root of the real datasets: $PSEUDO_RGBD_DATA, else ../shared/data beside the repo."""
    env = os.environ.get("PSEUDO_RGBD_DATA")
    if env:
        return Path(env)
    return REPO_ROOT.parent / "shared" / "data"
