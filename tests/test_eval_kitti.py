"""KITTI odometry evaluation: kitti-odom-eval's published output, devkit semantics, alignments, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pseudo_rgbd.cli.main import main
from pseudo_rgbd.errors import TrajectoryError
from pseudo_rgbd.eval.kitti_odometry import evaluate_kitti, evaluate_kitti_dirs
from pseudo_rgbd.geometry.transforms import make_T, so3_exp
from pseudo_rgbd.io.trajectory import Trajectory, read_kitti, write_kitti

# kitti-odom-eval's reference output on its example0 (data README), --align 7dof
PUBLISHED = {
    "09": {"t_err": 2.884112511407129, "r_err": 0.24905618674615418, "ate": 8.38661922878607},
    "10": {"t_err": 3.297839536933298, "r_err": 0.3045899519453301, "ate": 6.630158107185018},
}


def test_reproduces_kitti_odom_eval_example0(data_root):
    res = evaluate_kitti_dirs(data_root / "kitti-odometry" / "poses",
                              data_root / "trajectories" / "kitti-odom-eval-example0", ["09", "10"], "7dof")
    for seq, ref in PUBLISHED.items():
        for k, v in ref.items():
            assert getattr(res[seq], k) == pytest.approx(v, rel=1e-6), (seq, k)


# Values from kitti-odom-eval's own loop code run on these published trajectories (evaluated
# separately with a line-by-line transcription of its eval(); it reproduces PUBLISHED to 1e-12).
KOE_OUTPUT = {
    ("dfvo-stereo-kitti", "09", "7dof"): (2.5275350772661893, 0.28770722198663845, 10.729499518772638,
                                          0.05423468934767247, 0.03698807262496486),
    ("orbslam2-stereo-kitti", "05", "6dof"): (0.3981435206388183, 0.16250023910044645, 0.7951535800158623,
                                              0.013074203465958025, 0.0411827568886833),
    ("orbslam2-stereo-kitti", "04", "none"): (0.4674984721615031, 0.11213442936384584, 0.8125651762880188,
                                              0.016611177822623, 0.030732617029862415),
}


@pytest.mark.parametrize("name, seq, align", list(KOE_OUTPUT))
def test_matches_kitti_odom_eval_on_published_trajectories(data_root, name, seq, align):
    r = evaluate_kitti(read_kitti(data_root / "kitti-odometry" / "poses" / f"{seq}.txt"),
                       read_kitti(data_root / "trajectories" / name / f"{seq}.txt"), align)
    got = (r.t_err, r.r_err, r.ate, r.rpe_trans, r.rpe_rot)
    np.testing.assert_allclose(got, KOE_OUTPUT[(name, seq, align)], rtol=1e-6)


def _straight_line(n=250, step=1.0) -> Trajectory:
    """Camera driving along +z, one `step` metre per frame, 10 Hz frame indices."""
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n) * step
    return Trajectory(np.arange(n, dtype=float), poses)


def test_devkit_segment_definition_by_hand():
    # gt: 249 m straight; est: 1 % too long steps, no alignment.  A segment of length L starting
    # at f ends at the first frame farther than L: f+L+1 (distance L+1), so its error is 0.01 (L+1)
    # and t_err = 1.01 % (L=100, first frames 0..140: 15 segments) or 1.005 % (L=200, 0..40: 5).
    gt = _straight_line()
    est = Trajectory(gt.stamps, gt.poses.copy())
    est.poses[:, 2, 3] *= 1.01
    r = evaluate_kitti(gt, est, align="none")
    assert len(r.segments) == 20
    assert sorted(set(r.segments[:, 3])) == [100, 200]
    assert r.t_err == pytest.approx((15 * 1.01 + 5 * 1.005) / 20, rel=1e-12)
    assert r.r_err == 0.0
    assert r.rpe_trans == pytest.approx(0.01, rel=1e-9) and r.rpe_rot == 0.0
    # ATE: est frame k is 0.01 k metres ahead
    assert r.ate == pytest.approx(0.01 * np.sqrt(np.mean(np.arange(250.0) ** 2)), rel=1e-12)
    # the same with 'scale' alignment removes the error entirely
    assert evaluate_kitti(gt, est, align="scale").t_err == pytest.approx(0.0, abs=1e-9)


def _curvy(n=400, seed=1) -> Trajectory:
    """A smooth 3-D drive (about 1.2 m per frame) with turning rotations."""
    rng = np.random.default_rng(seed)
    poses, T = [], np.eye(4)
    for k in range(n):
        poses.append(T.copy())
        yaw = 0.02 * np.sin(k / 30.0) + rng.normal(scale=1e-3)
        T = T @ make_T(so3_exp([0.0, yaw, 0.002 * np.cos(k / 50)]), [0.05, 0.01, 1.2])
    return Trajectory(np.arange(n, dtype=float), np.stack(poses))


def test_identity_gives_zero_error_and_scale_two_only_7dof_removes_it():
    gt = _curvy()
    for align in ("none", "scale", "6dof", "7dof"):
        r = evaluate_kitti(gt, gt, align=align)
        assert max(r.t_err, r.r_err, r.ate, r.rpe_trans, r.rpe_rot) < 1e-6, align
    # estimate twice as large, expressed in another world frame (re-expression removes that)
    W = make_T(so3_exp([0.3, -1.0, 0.2]), [5.0, -2.0, 7.0])
    est = Trajectory(gt.stamps, W @ gt.poses)
    est.poses[:, :3, 3] = (W[:3, :3] @ (2.0 * gt.positions).T).T + W[:3, 3]
    r7 = evaluate_kitti(gt, est, align="7dof")
    assert r7.scale == pytest.approx(0.5, rel=1e-9)
    assert max(r7.t_err, r7.r_err, r7.ate, r7.rpe_trans, r7.rpe_rot) < 1e-6
    assert evaluate_kitti(gt, est, align="scale").ate < 1e-6
    r6 = evaluate_kitti(gt, est, align="6dof")
    assert r6.scale == 1.0 and r6.ate > 10.0 and r6.t_err > 50.0
    assert r6.r_err < 1e-6  # rotations are unaffected by the scale


def test_indexed_estimate_with_missing_frames(tmp_path):
    gt = _curvy()
    keep = np.array([k for k in range(400) if k >= 5 and not (100 <= k < 120)])
    est = gt.subset(keep)
    write_kitti(tmp_path / "est.txt", est, indexed=True)
    est_read = read_kitti(tmp_path / "est.txt")
    r = evaluate_kitti(gt, est_read, align="7dof")
    assert r.num_frames == len(keep)
    assert max(r.t_err, r.ate, r.rpe_trans) < 1e-6
    full = evaluate_kitti(gt, gt, align="7dof")
    # segments starting at frames 0 (missing) or at/ending in 100..119 are skipped
    assert 0 < len(r.segments) < len(full.segments)
    assert not np.isin(r.segments[:, 0], np.arange(100, 120)).any() and 0 not in r.segments[:, 0]


def test_bad_inputs():
    gt = _curvy(50)
    est = Trajectory(np.array([0.0, 1.0, 60.0]), gt.poses[:3])
    with pytest.raises(TrajectoryError, match="frame 60 has no ground truth"):
        evaluate_kitti(gt, est)
    with pytest.raises(TrajectoryError, match="--align"):
        evaluate_kitti(gt, gt, align="sim3")


def test_cli_json_and_plot(data_root, tmp_path, capsys):
    out = tmp_path / "res.json"
    rc = main(["eval", "kitti", "--gt-dir", str(data_root / "kitti-odometry" / "poses"),
               "--est-dir", str(data_root / "trajectories" / "kitti-odom-eval-example0"),
               "--seqs", "09", "10", "--align", "7dof", "--json", str(out), "--plot", str(tmp_path / "plots")])
    assert rc == 0
    seqs = json.loads(out.read_text())["sequences"]
    assert set(seqs) == {"09", "10"}
    for seq, ref in PUBLISHED.items():
        for k, v in ref.items():
            assert seqs[seq][k] == pytest.approx(v, rel=1e-6)
        assert {"rpe_trans", "rpe_rot"} <= set(seqs[seq])
    import cv2

    img = cv2.imread(str(tmp_path / "plots" / "sequence_09.png"))
    assert img is not None and img.shape[2] == 3
    # both curves are drawn: black ground truth and red estimate pixels
    assert np.any(np.all(img == 0, axis=2))
    assert np.any((img[:, :, 2] > 180) & (img[:, :, 0] < 90))
    printed = capsys.readouterr().out
    assert "2.884" in printed and "3.298" in printed


def test_cli_missing_file_is_one_line_error(tmp_path, capsys):
    (tmp_path / "gt").mkdir()
    (tmp_path / "est").mkdir()
    rc = main(["eval", "kitti", "--gt-dir", str(tmp_path / "gt"), "--est-dir", str(tmp_path / "est"), "--seqs", "3"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "03.txt" in err and "not found" in err


def test_eval_registers_the_depth_model_subcommands():
    """`eval depth` and `eval consistency` are command-line code of cli/cmd_eval (their evaluation: eval/)."""
    import argparse

    from pseudo_rgbd.cli import cmd_eval

    parser = argparse.ArgumentParser()
    cmd_eval.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["eval", "depth", "--model", "m", "--data", "d", "--crop", "eigen"])
    assert args.func is cmd_eval._run_depth and args.crop == "eigen" and args.max_depth == 10.0
    args = parser.parse_args(["eval", "consistency", "--model", "m", "--data", "d"])
    assert args.func is cmd_eval._run_consistency and args.threshold == 0.05
    with pytest.raises(SystemExit):
        parser.parse_args(["eval", "depth", "--data", "d"])  # --model is required
