"""Where the shared real data, the shipped models and the configs live.

In a checkout (and an editable install of it) these are the repository's own ``models/`` and ``configs/`` beside
the package. An installed wheel carries a copy of them as package data, ``pseudo_rgbd/_shipped/{models,configs}``
(written by setup.py at build time; models without their torch checkpoints). ``$PSEUDO_RGBD_MODELS`` replaces the
models folder in both cases.
"""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parent
REPO_ROOT = PACKAGE_DIR.parent  # the checkout; in an installed wheel this is site-packages
SHIPPED = "_shipped"  # package-data folder of an installed wheel (setup.py)
MODELS_ENV = "PSEUDO_RGBD_MODELS"
PRESETS = ("indoor", "driving", "synthetic")  # the shipped settings presets, CONFIGS_DIR/presets/NAME.yaml


def is_checkout(repo_root: Path = REPO_ROOT) -> bool:
    """Whether repo_root is a source tree with its models/ and configs/ (not site-packages: pyproject.toml)."""
    return ((repo_root / "pyproject.toml").is_file() and (repo_root / "models").is_dir()
            and (repo_root / "configs").is_dir())


def shipped_base(package_dir: Path = PACKAGE_DIR) -> Path:
    """The folder holding models/ and configs/: the checkout beside package_dir, else the packaged copy in it."""
    package_dir = Path(package_dir)
    return package_dir.parent if is_checkout(package_dir.parent) else package_dir / SHIPPED


def resolve_dirs(package_dir: Path = PACKAGE_DIR, environ=None) -> tuple[Path, Path]:
    """(models folder, configs folder) of shipped_base(package_dir); $PSEUDO_RGBD_MODELS (in environ, default
    os.environ) overrides the models folder."""
    environ = os.environ if environ is None else environ
    base = shipped_base(package_dir)
    models = Path(environ[MODELS_ENV]).expanduser() if environ.get(MODELS_ENV) else base / "models"
    return models, base / "configs"


MODELS_DIR, CONFIGS_DIR = resolve_dirs()
# the ORB vocabulary: models/vocab of $PSEUDO_RGBD_MODELS when it has one, else the shipped one
VOCAB_DIR = MODELS_DIR / "vocab" if (MODELS_DIR / "vocab").is_dir() else shipped_base() / "models" / "vocab"


def model_source_hint() -> str:
    """How to point pseudo-rgbd at other models, for the errors of a missing model folder."""
    where = f" (${MODELS_ENV})" if os.environ.get(MODELS_ENV) else ""
    return (f"models folder {MODELS_DIR}{where}: pass --model FOLDER (or the NAME of one in it), or set "
            f"{MODELS_ENV} to a folder of models NAME/{{depth.onnx,model.json}}")


def resolve_model_dir(name_or_path: str | Path, models_dir: Path | None = None) -> Path:
    """A --model argument as a folder: an existing path as given, else a model name NAME or models/NAME (as the
    help texts write it) in models_dir (default MODELS_DIR) when it is there; otherwise the path as given (its
    error names it)."""
    models_dir = MODELS_DIR if models_dir is None else Path(models_dir)
    p = Path(name_or_path).expanduser()
    if p.exists() or p.is_absolute():
        return p
    parts = p.parts
    if len(parts) == 2 and parts[0] == "models":
        parts = parts[1:]
    if len(parts) == 1 and (models_dir / parts[0]).is_dir():
        return models_dir / parts[0]
    return p


def data_dir() -> Path:
    """Root of the real datasets: $PSEUDO_RGBD_DATA, else ../shared/data beside the repo."""
    env = os.environ.get("PSEUDO_RGBD_DATA")
    if env:
        return Path(env)
    return REPO_ROOT.parent / "shared" / "data"
