"""The shipped models/kitti on real data: `pseudo-rgbd run` on KITTI odometry 07 frames 0-159 tracks every
frame and stays within issue 4's accuracy goal (ATE Sim(3) <= 1.0 m). Inline local mapping, so the result
is the same on every run. The model it replaced (trained from scratch) predicted a constant depth and
lost 81 of the 160 frames."""

import json

from pseudo_rgbd.cli.main import main
from pseudo_rgbd.eval.ate import ate
from pseudo_rgbd.io.trajectory import read_tum
from pseudo_rgbd.paths import MODELS_DIR

ATE_GOAL_M = 1.0  # issue 4: KITTI 07 snippet, Sim(3)-aligned


def test_models_kitti_tracks_kitti07(kitti_dir, tmp_path):
    out = tmp_path / "k07"
    rc = main(["run", str(kitti_dir / "sequences" / "07"), "--frames", "0:160", "--model", str(MODELS_DIR / "kitti"),
               "--out", str(out), "--no-progress", "--no-dense", "--rerun", "off",
               "--set", "local_mapping_thread=false"])
    assert rc == 0
    info = json.loads((out / "run.json").read_text())
    assert info["frames"] == 160 and info["tracked"] == 160 and info["lost_frames"] == []
    r = ate(read_tum(out / "groundtruth.tum"), read_tum(out / "trajectory.tum"), align="sim3")
    assert r["pairs"] == 160
    assert r["rmse"] <= ATE_GOAL_M, r["rmse"]
