"""`eval reprojection`: how well poses explain the images: epipolar error (any scale, no depth) and reprojection
through the sequence's depth (metric poses)."""

import json

import cv2
import numpy as np
import pytest

from pseudo_rgbd.cli.main import main
from pseudo_rgbd.errors import TrajectoryError
from pseudo_rgbd.eval.reprojection import (epipolar_errors, error_summary, match_pairs, poses_for_pairs,
                                          reprojection_errors)
from pseudo_rgbd.io.trajectory import Trajectory

import pseudo_rgbd.synth as synth


@pytest.fixture(scope="module")
def room():
    return synth.generate("room", 300, 320, 240).select("0:80")


class _NoDepth:
    """The frames of a sequence with their depth taken away."""

    path = "no-depth-seq"

    def __init__(self, seq):
        self.seq, self.camera = seq, seq.camera

    def __len__(self):
        return len(self.seq)

    def __getitem__(self, k):
        fd = self.seq[k]
        fd.depth = None
        return fd


def _rotation_noise(poses: dict, sigma_rad: float) -> dict:
    """The poses with Gaussian rotation noise (sigma_rad per axis, seed 0) on each."""
    rng = np.random.default_rng(0)
    out = {}
    for i, T in poses.items():
        T2 = T.copy()
        T2[:3, :3] = T[:3, :3] @ cv2.Rodrigues(rng.normal(0, sigma_rad, 3))[0]
        out[i] = T2
    return out


def _errors(seq, pairs, poses, errors=reprojection_errors):
    c = seq.camera
    return error_summary(errors(pairs, c.fx, c.fy, c.cx, c.cy, poses))


def test_exact_poses_reproject_within_a_pixel_and_perturbed_ones_do_not(room):
    pairs = match_pairs(room, gap=5, step=5, n_features=800)
    assert len(pairs) == 15 and all(p.j - p.i == 5 for p in pairs)
    gt = {i: T for i, T in zip(room.indices, room.gt_poses())}
    exact = _errors(room, pairs, gt)
    assert exact["n"] > 2000 and exact["median_px"] < 1.0
    noisy = _rotation_noise(gt, np.radians(0.3))
    assert _errors(room, pairs, noisy)["median_px"] > 2.5 * exact["median_px"]
    # a trajectory whose translations are 30 % too long no longer fits the metric depth
    stretched = {i: np.block([[T[:3, :3], 1.3 * T[:3, 3:]], [T[3:]]]) for i, T in gt.items()}
    assert _errors(room, pairs, stretched)["median_px"] > 1.5 * exact["median_px"]


def test_epipolar_error_needs_no_depth_and_ignores_the_scale(room):
    pairs = match_pairs(room, gap=5, step=5, n_features=800)
    gt = {i: T for i, T in zip(room.indices, room.gt_poses())}
    exact = _errors(room, pairs, gt, epipolar_errors)
    assert exact["n"] == sum(len(p.uv_i) for p in pairs) > 2000
    assert exact["median_px"] < 0.5
    noisy = _rotation_noise(gt, np.radians(0.3))
    assert _errors(room, pairs, noisy, epipolar_errors)["median_px"] > 2.5 * exact["median_px"]
    # a trajectory of another scale (a pseudo-RGBD run's) has the same epipolar geometry
    scaled = {i: np.block([[T[:3, :3], 4.2 * T[:3, 3:]], [T[3:]]]) for i, T in gt.items()}
    c = room.camera
    np.testing.assert_allclose(epipolar_errors(pairs, c.fx, c.fy, c.cx, c.cy, scaled),
                               epipolar_errors(pairs, c.fx, c.fy, c.cx, c.cy, gt), rtol=1e-6, atol=1e-9)
    # a wrong translation direction does not fit (the poses 20 cm off sideways, rotation exact)
    shifted = {i: T @ np.block([[np.eye(3), np.array([[0.2 * (-1) ** i], [0.0], [0.0]])], [T[3:]]])
               for i, T in gt.items()}
    assert _errors(room, pairs, shifted, epipolar_errors)["median_px"] > 3 * exact["median_px"]


def test_matches_without_depth_are_kept_for_the_epipolar_check_only(room):
    pairs = match_pairs(_NoDepth(room), gap=5, step=10, n_features=500, require_depth=False)
    assert pairs and all(len(p.uv_i) > 50 and np.isnan(p.depth_i).all() for p in pairs)
    gt = {i: T for i, T in zip(room.indices, room.gt_poses())}
    c = room.camera
    assert len(reprojection_errors(pairs, c.fx, c.fy, c.cx, c.cy, gt)) == 0
    assert np.median(epipolar_errors(pairs, c.fx, c.fy, c.cx, c.cy, gt)) < 0.5


def test_poses_are_associated_by_timestamp_and_missing_ones_are_left_out(room):
    pairs = match_pairs(room, gap=5, step=10, n_features=500)
    gt = room.gt_poses()
    stamps = np.array([room[k].timestamp for k in range(len(room))])
    keep = np.arange(len(room)) < 40  # the trajectory stops at frame 40
    poses = poses_for_pairs(pairs, Trajectory(stamps[keep] + 0.002, gt[keep]), max_diff=0.01)
    assert set(poses) == {i for p in pairs for i in (p.i, p.j) if i < 40}
    for i, T in poses.items():
        np.testing.assert_allclose(T, gt[list(room.indices).index(i)])
    n_all = len(reprojection_errors(pairs, 100, 100, 160, 120, {i: gt[k] for k, i in enumerate(room.indices)}))
    n_cut = len(reprojection_errors(pairs, 100, 100, 160, 120, poses))
    assert 0 < n_cut < n_all
    with pytest.raises(TrajectoryError, match="no match has a pose"):
        error_summary(reprojection_errors(pairs, 100, 100, 160, 120, {}))


def test_sequence_without_depth_is_a_clear_error(room, tmp_path):
    with pytest.raises(TrajectoryError, match="no-depth-seq: frame 0 has no depth"):
        match_pairs(_NoDepth(room))


def test_7scenes_estimate_explains_the_images_better_than_the_dataset_poses(sevenscenes_dir, tmp_path):
    """The finding behind the sensor ATE: on redkitchen the KinectFusion poses of the dataset reproject ORB
    matches (10 frames apart, through the registered Kinect depth) about twice as far from their matches as the
    sensor-depth SLAM's own trajectory does, so an ATE against them measures the reference's error too."""
    from pseudo_rgbd.paths import CONFIGS_DIR

    calib = CONFIGS_DIR / "calib" / "7scenes-color.yaml"
    out = tmp_path / "run"
    assert main(["run", str(sevenscenes_dir), "--frames", "0:300", "--depth", "sensor", "--calib", str(calib),
                 "--out", str(out), "--no-progress", "--no-dense", "--rerun", "off", "--no-loop"]) == 0
    js = tmp_path / "reproj.json"
    assert main(["eval", "reprojection", str(sevenscenes_dir), "--frames", "0:300", "--calib", str(calib), "--gt",
                 "--traj", str(out / "trajectory.tum"), "--json", str(js), "--no-progress"]) == 0
    r = json.loads(js.read_text())
    gt, est = r["ground truth"]["reprojection"], r[str(out / "trajectory.tum")]["reprojection"]
    assert gt["n"] == est["n"] > 5000
    assert est["median_px"] < 0.7 * gt["median_px"]
    assert est["median_px"] < 1.6
    # the same ordering without the depth, which the estimate was optimised with: the depth-free epipolar error
    gt, est = r["ground truth"]["epipolar"], r[str(out / "trajectory.tum")]["epipolar"]
    assert gt["n"] == est["n"] > 5000
    assert est["median_px"] < 0.7 * gt["median_px"]


def test_cli_errors_name_what_is_missing(tmp_path, capsys):
    out = tmp_path / "room"
    assert main(["synth", "room", "--out", str(out), "--frames", "12", "--format", "tum"]) == 0
    assert main(["eval", "reprojection", str(out)]) == 1
    assert "give at least one --traj FILE or --gt" in capsys.readouterr().err
    assert main(["eval", "reprojection", str(out), "--gt", "--gap", "0"]) == 1
    assert "--gap 0" in capsys.readouterr().err
    assert main(["eval", "reprojection", str(out), "--gt", "--gap", "20"]) == 1
    assert "fewer than gap + 1 = 21" in capsys.readouterr().err
    assert main(["eval", "reprojection", str(out), "--traj", str(tmp_path / "missing.tum")]) == 1
    assert "missing.tum" in capsys.readouterr().err
    assert main(["eval", "reprojection", str(out), "--gt", "--gap", "4", "--step", "4", "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "ground truth, reprojection: median" in printed and "ground truth, epipolar: median" in printed


def test_cli_checks_a_video_without_depth_by_the_epipolar_error(tmp_path, capsys):
    out = tmp_path / "room"
    assert main(["synth", "room", "--out", str(out), "--frames", "30", "--format", "video"]) == 0
    js = tmp_path / "r.json"
    assert main(["eval", "reprojection", str(out / "video.mp4"), "--calib", str(out / "cam.yaml"),
                 "--traj", str(out / "groundtruth.txt"), "--gap", "5", "--step", "5", "--json", str(js),
                 "--no-progress"]) == 0
    assert "no match has depth (the sequence has none): epipolar error only" in capsys.readouterr().out
    r = json.loads(js.read_text())[str(out / "groundtruth.txt")]
    assert set(r) == {"epipolar"} and r["epipolar"]["n"] > 300
    assert r["epipolar"]["median_px"] < 1.0


def test_partial_depth_scores_the_matches_that_have_it(room):
    """A first frame without depth (a TUM RGB image with no depth image near it) must not hide the depth of the
    others: the reprojection error uses the matches with depth, the epipolar error all of them."""
    class FirstWithoutDepth(_NoDepth):
        def __getitem__(self, k):
            return _NoDepth.__getitem__(self, k) if k == 0 else self.seq[k]

    pairs = match_pairs(FirstWithoutDepth(room), gap=5, step=5, n_features=500, require_depth=False)
    assert np.isnan(pairs[0].depth_i).all() and all(np.isfinite(p.depth_i).any() for p in pairs[1:])
    gt = {i: T for i, T in zip(room.indices, room.gt_poses())}
    c = room.camera
    n_with_depth = sum(int(np.isfinite(p.depth_i).sum()) for p in pairs)
    assert 0 < len(reprojection_errors(pairs, c.fx, c.fy, c.cx, c.cy, gt)) <= n_with_depth
    assert len(epipolar_errors(pairs, c.fx, c.fy, c.cx, c.cy, gt)) == sum(len(p.uv_i) for p in pairs)
