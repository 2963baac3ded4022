"""The shipped general model (models/general, the default for videos, image folders and TUM folders): it never
saw KITTI, 7-Scenes frames 800-999 or the generated seeds the benchmarks use (its own training config says so),
and its depth of real images stayed where the model it started from had it (7-Scenes 800:1000:5)."""

import json

import pytest

from pseudo_rgbd.eval.depth_model import evaluate_depth_model
from pseudo_rgbd.paths import MODELS_DIR

GENERAL = MODELS_DIR / "general"
KEEP_ABS_REL = 0.135  # models/7scenes 0.125 on these frames; the synthetic-depth attempts before fell to 0.21-0.35


def test_general_model_held_out_what_it_is_measured_on():
    meta = json.loads((GENERAL / "model.json").read_text())
    sources = meta["training"]["config"]["data"]["sources"]
    assert sources and not any("kitti" in str(s.get("path", "")).lower() for s in sources)
    real = [s for s in sources if s["kind"] != "synthetic"]
    assert real and all(s["frames"] == "0:800" and "7scenes" in s["path"] for s in real)
    for s in sources:
        if s["kind"] == "synthetic":
            assert min(s["synth_seeds"]) >= 10 and s["synth_val_seed"] >= 10, s
    assert "KITTI" in meta["never_saw"] and "800-999" in meta["never_saw"]


def test_general_model_keeps_real_image_depth(sevenscenes_dir):
    r = evaluate_depth_model(GENERAL, sevenscenes_dir, "800:1000:5", max_depth=10.0, num_threads=2, progress=False)
    assert r["n_images"] == 40 and r["abs_rel"] <= KEEP_ABS_REL, r
    committed = json.loads((GENERAL / "eval_depth_800-1000-5.json").read_text())
    assert r["abs_rel"] == pytest.approx(committed["abs_rel"], abs=1e-4)
