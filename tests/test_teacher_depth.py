"""Self-distillation targets (`data.teacher_depth`): a teacher model's depth of each training target becomes its
depth-supervision map, so a fine-tuned general model keeps the depth its real sources had."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.learning.config import load_config
from pseudo_rgbd.learning.data import _sequence_sets, load_frames, resize_depth_like
from pseudo_rgbd.learning.onnx_model import load_model

TEACHER = Path(__file__).resolve().parents[1] / "models" / "synthetic"


def test_training_targets_take_the_teachers_depth():
    seq = synth.generate("room", 6, 96, 64)
    model = load_model(TEACHER)
    store = load_frames(seq, range(6), 64, 32, sup_indices=[2, 3], distill=model)
    want = resize_depth_like(model.predict_depth(seq._load(2).image), 64, 32)
    got = store.sup_depth(2)
    assert got.shape == (32, 64) and np.all(got > 0)
    np.testing.assert_allclose(got, want, rtol=1e-5)
    # the teacher's depth, not the exact depth the generated frame also has
    exact = resize_depth_like(seq._load(2).depth, 64, 32)
    assert np.median(np.abs(np.log(got / exact))) > 1e-3
    assert store.sup_depth(4) is None


def test_teacher_depth_with_another_depth_source_is_refused():
    seq = synth.generate("room", 6, 96, 64)
    cfg = load_config(None, [f"data.teacher_depth={TEACHER}", "data.depth_supervision=true", "data.width=64",
                             "data.height=32"])
    with pytest.raises(ConfigError, match="teacher_depth"):
        _sequence_sets(seq, "0:6", None, cfg)
