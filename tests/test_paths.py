"""Where models and configs are found: the checkout's models/ and configs/, else the copy an installed wheel
carries (pseudo_rgbd/_shipped, written by setup.py), $PSEUDO_RGBD_MODELS over both; and what setup.py packs."""

from __future__ import annotations

import runpy
from pathlib import Path

import setuptools

from pseudo_rgbd import paths

ROOT = Path(__file__).resolve().parent.parent


def _tree(base: Path, *files: str) -> Path:
    for f in files:
        (base / f).parent.mkdir(parents=True, exist_ok=True)
        (base / f).write_text("x")
    return base


def test_checkout_uses_its_own_folders_and_the_env_overrides_models_only(tmp_path):
    repo = _tree(tmp_path / "repo", "pyproject.toml", "models/a/depth.onnx", "configs/x.yaml", "pseudo_rgbd/paths.py")
    pkg = repo / "pseudo_rgbd"
    assert paths.resolve_dirs(pkg, environ={}) == (repo / "models", repo / "configs")
    mine = tmp_path / "my_models"
    models, configs = paths.resolve_dirs(pkg, environ={paths.MODELS_ENV: str(mine)})
    assert (models, configs) == (mine, repo / "configs")
    # this checkout itself (the tests run from it)
    assert paths.resolve_dirs(environ={}) == (ROOT / "models", ROOT / "configs")


def test_installed_package_falls_back_to_its_packaged_copy(tmp_path):
    # site-packages with a stray top-level models/ and configs/ of some other distribution: not a checkout
    site = _tree(tmp_path / "site-packages", "models/other/depth.onnx", "configs/other.yaml",
                 "pseudo_rgbd/_shipped/models/synthetic/depth.onnx", "pseudo_rgbd/_shipped/configs/loop.yaml")
    pkg = site / "pseudo_rgbd"
    assert not paths.is_checkout(site)
    models, configs = paths.resolve_dirs(pkg, environ={})
    assert (models, configs) == (pkg / "_shipped" / "models", pkg / "_shipped" / "configs")
    assert (models / "synthetic" / "depth.onnx").is_file()
    assert paths.resolve_dirs(pkg, environ={paths.MODELS_ENV: str(tmp_path)})[0] == tmp_path


def test_model_argument_resolves_names_in_the_models_folder(tmp_path, monkeypatch):
    models = _tree(tmp_path / "models_here", "synthetic/depth.onnx")
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert paths.resolve_model_dir("synthetic", models) == models / "synthetic"
    assert paths.resolve_model_dir("models/synthetic", models) == models / "synthetic"
    assert paths.resolve_model_dir("nosuch", models) == Path("nosuch")  # left as given: its error names it
    _tree(elsewhere, "synthetic/depth.onnx")  # an existing folder of that name wins over the models folder
    assert paths.resolve_model_dir("synthetic", models) == Path("synthetic")


def test_setup_packs_configs_models_and_vocabulary_but_no_checkpoints(monkeypatch):
    monkeypatch.setattr(setuptools, "setup", lambda **kw: None)  # load setup.py without building
    shipped = {str(rel) for _, rel in runpy.run_path(str(ROOT / "setup.py"))["shipped_files"](ROOT)}
    configs = {str(p.relative_to(ROOT)) for p in (ROOT / "configs").rglob("*") if p.is_file()}
    assert configs and configs <= shipped
    for model in (p for p in (ROOT / "models").iterdir() if (p / "depth.onnx").is_file()):
        assert {f"models/{model.name}/depth.onnx", f"models/{model.name}/model.json"} <= shipped
    assert {"models/vocab/orb_k10_L5.npz", "models/README.md"} <= shipped
    assert not [f for f in shipped if f.endswith((".pt", ".ckpt", ".jsonl"))]
