"""Build hook only: the metadata is in pyproject.toml.

A wheel (``pip install .``, ``pip wheel .``) carries the shipped models and configs as package data in
``pseudo_rgbd/_shipped/{models,configs}``, copied at build time from the repository's top-level ``models/`` and
``configs/`` (which stay where they are: a checkout and an editable install use them directly, see
pseudo_rgbd/paths.py). Copied: every file of ``configs/``; of each model folder ``models/NAME/`` the files
matching MODEL_PATTERNS (the ONNX graphs, model.json and the small metadata), not the torch checkpoints
(``weights.pt``, for ``train --init`` / ``adapt``) nor the training logs (``*.jsonl``); all of ``models/vocab/``
(the ORB vocabulary); ``models/*.md``. MANIFEST.in puts the same files into an sdist.
"""

from __future__ import annotations

import fnmatch
import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
SHIPPED = Path("pseudo_rgbd") / "_shipped"  # inside the build folder; never written into the source tree
MODEL_PATTERNS = ("*.onnx", "*.json", "*.yaml", "*.md")
WHOLE_MODEL_FOLDERS = ("vocab",)  # copied as they are


def shipped_files(root: Path = ROOT) -> list[tuple[Path, Path]]:
    """(source file, path relative to pseudo_rgbd/_shipped) of every file a wheel carries."""
    out: list[tuple[Path, Path]] = []
    configs = root / "configs"
    if configs.is_dir():
        out += [(p, p.relative_to(root)) for p in sorted(configs.rglob("*")) if p.is_file()]
    models = root / "models"
    if models.is_dir():
        for p in sorted(models.iterdir()):
            if p.is_file() and p.suffix == ".md":
                out.append((p, p.relative_to(root)))
            elif p.is_dir() and p.name in WHOLE_MODEL_FOLDERS:
                out += [(f, f.relative_to(root)) for f in sorted(p.rglob("*")) if f.is_file()]
            elif p.is_dir():
                out += [(f, f.relative_to(root)) for f in sorted(p.iterdir())
                        if f.is_file() and any(fnmatch.fnmatch(f.name, pat) for pat in MODEL_PATTERNS)]
    return [(src, rel) for src, rel in out if "__pycache__" not in rel.parts and not rel.name.endswith(".pyc")]


class BuildPyWithShipped(build_py):
    """build_py that also copies the shipped models and configs into the build folder (not in editable mode:
    an editable install reads the repository's models/ and configs/)."""

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        dest = Path(self.build_lib) / SHIPPED
        if dest.exists():
            shutil.rmtree(dest)  # a stale copy from an earlier build must not reach the wheel
        for src, rel in shipped_files():
            target = dest / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, target)

    def get_outputs(self, include_bytecode=1):
        outputs = list(super().get_outputs(include_bytecode))
        if not getattr(self, "editable_mode", False):
            outputs += [str(Path(self.build_lib) / SHIPPED / rel) for _, rel in shipped_files()]
        return outputs


setup(cmdclass={"build_py": BuildPyWithShipped})
