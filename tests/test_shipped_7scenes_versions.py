"""The shipped 7-Scenes models on the held-out frames 800:1000:5 (median-scaled, cap 10 m): issue 7's goals
V3 AbsRel < V1's and V2 AbsRel not worse than V1's (+- 0.005), each model's committed
eval_depth_800-1000-5.json reproduced, the V2 model's ARN record showing a >= 30 % rotation reduction, and
issue 3's goal for models/7scenes (AbsRel <= 0.15, delta1 >= 0.80).
models/7scenes-v1 is V1, models/7scenes (the default 7-Scenes model) V2, models/7scenes-v3 V3."""

import json

import pytest

from pseudo_rgbd.eval.depth_model import evaluate_depth_model
from pseudo_rgbd.paths import MODELS_DIR

V2_TOLERANCE = 0.005  # issue 7: V2 AbsRel not worse than V1's (+- 0.005)
ARN_MIN_REDUCTION = 0.30  # issue 7 (thesis Fig. 4.7): residual rotation of the training pairs
GOAL_ABS_REL, GOAL_A1 = 0.15, 0.80  # issue 3: models/7scenes on the held-out frames


def test_v2_v3_against_v1_on_held_out_frames(sevenscenes_dir):
    held_out = {m: evaluate_depth_model(MODELS_DIR / m, sevenscenes_dir, "800:1000:5", max_depth=10.0,
                                        num_threads=2, progress=False)
                for m in ("7scenes-v1", "7scenes", "7scenes-v3")}
    v1, v2, v3 = (held_out[m]["abs_rel"] for m in ("7scenes-v1", "7scenes", "7scenes-v3"))
    assert all(held_out[m]["n_images"] == 40 for m in held_out)
    assert v3 < v1, (v3, v1)
    assert v2 <= v1 + V2_TOLERANCE, (v2, v1)
    default = held_out["7scenes"]  # what `pseudo-rgbd run` takes on a 7-Scenes folder
    assert default["abs_rel"] <= GOAL_ABS_REL and default["a1"] >= GOAL_A1, default
    for m, r in held_out.items():  # the committed numbers are what the models give
        committed = json.loads((MODELS_DIR / m / "eval_depth_800-1000-5.json").read_text())
        assert r["abs_rel"] == pytest.approx(committed["abs_rel"], abs=1e-4), m
        assert r["a1"] == pytest.approx(committed["a1"], abs=1e-4), m


def test_v2_arn_record():
    rec = json.loads((MODELS_DIR / "7scenes" / "arn_residual_rotation.json").read_text())
    meta = json.loads((MODELS_DIR / "7scenes" / "model.json").read_text())["training"]
    assert rec["iteration"] == meta["iterations"] and rec["pairs"] > 300  # the ARN of the exported stage
    assert rec["reduction_mean"] == pytest.approx(1 - rec["after_mean_deg"] / rec["before_mean_deg"])
    assert rec["reduction_mean"] >= ARN_MIN_REDUCTION, rec
