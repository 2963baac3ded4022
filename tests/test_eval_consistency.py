"""`eval consistency`: one global scale for all predictions exposes per-image scale changes (synthetic room)."""

from __future__ import annotations

import numpy as np
import pytest

from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.eval.depth_model import evaluate_consistency
from pseudo_rgbd.flat_config import parse_key_values
from pseudo_rgbd.synth import generate, write_tum_folder


class _FakeModel:
    """'Predicts' the exact depth (looked up by image content) times a per-image factor."""

    def __init__(self, seq, factors):
        self.lut = {fr.image.tobytes(): (fr.depth, f) for fr, f in zip(seq, factors)}

    def predict_depth(self, image):
        d, f = self.lut[np.ascontiguousarray(image).tobytes()]
        return (d * f).astype(np.float32)


@pytest.fixture(scope="module")
def room_dir(tmp_path_factory):
    seq = generate("room", 300, width=160, height=120, seed=3)
    seq = seq.select("0:12")  # the first 12 frames of a 300-frame lap (small motion between frames)
    out = write_tum_folder(seq, tmp_path_factory.mktemp("room") / "tum", depth_factor=5000.0, progress=False)
    from pseudo_rgbd.io.sequences import open_sequence

    return out, list(open_sequence(out))


def test_consistent_scale_beats_per_image_scales(room_dir):
    path, frames = room_dir
    n = len(frames)
    # 160x120: a pixel spans ~4 cm at 5 m, hence a 0.15 m inlier radius (7-Scenes at 160x128: 0.05 m)
    const = evaluate_consistency(None, path, threshold=0.15, model=_FakeModel(frames, [0.3] * n), progress=False)
    rng = np.random.default_rng(0)
    jitter = evaluate_consistency(None, path, threshold=0.15, progress=False,
                                  model=_FakeModel(frames, 0.3 * rng.uniform(0.7, 1.3, n)))
    assert const["global_scale"] == pytest.approx(1 / 0.3, rel=1e-3)
    assert const["scale_cv"] < 1e-3 and jitter["scale_cv"] > 0.1
    assert const["fitness"] > 0.9 and const["inlier_rmse"] < 0.05
    assert jitter["fitness"] < const["fitness"] - 0.2


def test_parse_key_values():
    assert parse_key_values(["a=3", "b=0.5", "c=true", "d=pose_net"]) == {"a": 3, "b": 0.5, "c": True, "d": "pose_net"}
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        parse_key_values(["oops"])


def test_eval_consistency_cli_is_registered():
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "pseudo_rgbd.cli.main", "eval", "consistency", "--help"],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "scale_cv" in r.stdout
