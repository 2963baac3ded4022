"""evo-style APE/RPE: published evo numbers, association rules, alignments, CLI."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pseudo_rgbd.cli.main import main
from pseudo_rgbd.errors import TrajectoryError
from pseudo_rgbd.eval.ate import associate, ate, matching_time_indices, rpe
from pseudo_rgbd.geometry.transforms import make_T, so3_exp
from pseudo_rgbd.io.trajectory import Trajectory, read_trajectory


def test_evo_published_fr2_desk_se3(traj_dir):
    d = traj_dir / "evo-testdata"
    res = ate(read_trajectory(d / "fr2_desk_groundtruth.txt"), read_trajectory(d / "fr2_desk_ORB.txt"),
              align="se3", max_diff=0.01)
    assert round(res["rmse"], 6) == 0.008119  # published to 4 significant digits
    assert res["pairs"] == 2174  # evo 1.38.1 associates the same 2174 pairs
    assert res["scale"] == 1.0


def test_evo_published_kitti00_se3(traj_dir):
    d = traj_dir / "evo-testdata"
    res = ate(read_trajectory(d / "KITTI_00_gt.txt"), read_trajectory(d / "KITTI_00_ORB.txt"), align="se3")
    assert round(res["rmse"], 5) == 1.30345  # evo's stored result
    assert res["pairs"] == 4541  # KITTI: index to index, all poses


def _traj(n=300, seed=0, dt=0.033) -> Trajectory:
    rng = np.random.default_rng(seed)
    poses, T = [], np.eye(4)
    for _ in range(n):
        poses.append(T.copy())
        T = T @ make_T(so3_exp(rng.normal(scale=0.03, size=3)), rng.normal(scale=0.05, size=3) + [0, 0, 0.02])
    return Trajectory(100.0 + dt * np.arange(n), np.stack(poses))


def _transformed(t: Trajectory, W: np.ndarray, s: float = 1.0) -> Trajectory:
    poses = W @ t.poses
    poses[:, :3, 3] = (W[:3, :3] @ (s * t.positions).T).T + W[:3, 3]
    return Trajectory(t.stamps.copy(), poses)


def test_identity_rigid_and_scaled_estimates():
    ref = _traj()
    for align in ("none", "se3", "sim3", "scale"):
        r = ate(ref, ref, align=align)
        assert r["rmse"] < 1e-12 and r["max"] < 1e-12 and r["pairs"] == len(ref)
    W = make_T(so3_exp([0.4, -0.2, 1.1]), [3.0, -1.0, 2.0])
    rigid = _transformed(ref, W)
    assert ate(ref, rigid, "se3")["rmse"] < 1e-9
    assert ate(ref, rigid, "none")["rmse"] > 1.0
    doubled = _transformed(ref, W, s=2.0)
    r = ate(ref, doubled, "sim3")
    assert r["rmse"] < 1e-9 and r["scale"] == pytest.approx(0.5, rel=1e-9)
    np.testing.assert_allclose(r["est_aligned"].positions, ref.positions, atol=1e-9)
    assert ate(ref, doubled, "se3")["rmse"] > 0.1
    assert rpe(ref, doubled, "sim3")["trans"]["rmse"] < 1e-9
    assert rpe(ref, doubled, "se3")["rot"]["max"] < 1e-6  # rotations are unaffected by scale


def test_statistics_by_hand():
    # est = ref shifted by known offsets along x (no alignment): errors 0, 1, 2, 3, 4
    ref = Trajectory(np.arange(5.0), np.tile(np.eye(4), (5, 1, 1)))
    est = Trajectory(np.arange(5.0), np.tile(np.eye(4), (5, 1, 1)))
    est.poses[:, 0, 3] = [0, 1, 2, 3, 4]
    r = ate(ref, est, align="none")
    assert r["rmse"] == pytest.approx(np.sqrt(6.0))
    assert (r["mean"], r["median"], r["min"], r["max"], r["sse"]) == (2.0, 2.0, 0.0, 4.0, 30.0)
    assert r["std"] == pytest.approx(np.sqrt(2.0))
    # RPE: each consecutive step has 1 m translation error and no rotation
    p = rpe(ref, est)
    assert p["pairs"] == 4 and p["trans"]["mean"] == pytest.approx(1.0) and p["rot"]["max"] == 0.0


def test_association_like_evo():
    # stamps_2 sorted: nearest within max_diff; exact ties (binary fractions) go to the earlier stamp
    s1 = np.array([0.0, 0.375, 0.75, 2.0])
    s2 = np.array([0.0, 0.25, 0.5, 1.0, 3.0])
    i1, i2 = matching_time_indices(s1, s2, max_diff=0.25)
    assert list(i1) == [0, 1, 2] and list(i2) == [0, 1, 2]  # 2.0 is 1 s from its neighbours
    # unsorted second list: evo's linear search, ties go to the first in array order
    perm = np.array([4, 3, 2, 1, 0])
    j1, j2 = matching_time_indices(s1, s2[perm], max_diff=0.25)
    assert list(j1) == [0, 1, 2] and list(perm[j2]) == [0, 2, 3]
    # offset applies to the estimate; the shorter trajectory is matched into the longer one
    ref = _traj(50)
    est = ref.subset(np.arange(0, 50, 5))
    est.stamps += 0.5115  # half-way between reference stamps (0.033 s apart)
    with pytest.raises(TrajectoryError, match="no matching timestamps"):
        associate(ref, est, max_diff=0.01)
    ir, ie = associate(ref, est, max_diff=0.01, offset=-0.5115)
    assert list(ir) == list(range(0, 50, 5)) and list(ie) == list(range(10))
    # a long estimate against a short reference: each reference pose gets its nearest estimate
    ir, ie = associate(est, ref, max_diff=0.01, offset=0.5115)
    assert list(ir) == list(range(10)) and list(ie) == list(range(0, 50, 5))


def test_degenerate_alignment_is_an_error():
    ref = Trajectory(np.arange(4.0), np.tile(np.eye(4), (4, 1, 1)))
    with pytest.raises(TrajectoryError, match="cannot se3-align"):
        ate(ref, ref, align="se3")


@pytest.mark.parametrize("ref_name, est_name, align", [
    ("fr2_desk_groundtruth.txt", "fr2_desk_ORB.txt", "se3"),
    ("V102_groundtruth.csv", "V102.txt", "se3"),
    ("freiburg1_xyz-groundtruth.txt", "freiburg1_xyz-ORB_kf_mono.txt", "sim3"),
])
def test_against_installed_evo(traj_dir, ref_name, est_name, align):
    """Extra comparison with evo itself, only where it is installed (it is not a dependency)."""
    pytest.importorskip("evo")
    from evo.core import sync
    from evo.main_ape import ape as evo_ape
    from evo.core.metrics import PoseRelation
    from evo.tools import file_interface as fi

    d = traj_dir / "evo-testdata"
    read_ref = fi.read_euroc_csv_trajectory if ref_name.endswith(".csv") else fi.read_tum_trajectory_file
    R, E = sync.associate_trajectories(read_ref(str(d / ref_name)), fi.read_tum_trajectory_file(str(d / est_name)),
                                       max_diff=0.01)
    stats = evo_ape(R, E, PoseRelation.translation_part, align=True, correct_scale=align == "sim3").stats
    mine = ate(read_trajectory(d / ref_name), read_trajectory(d / est_name), align=align)
    assert mine["pairs"] == R.num_poses
    for k in ("rmse", "mean", "median", "std", "min", "max"):
        assert mine[k] == pytest.approx(stats[k], rel=1e-9)


def test_cli_tum_and_euroc(traj_dir, tmp_path, capsys):
    d = traj_dir / "evo-testdata"
    out = tmp_path / "ape.json"
    rc = main(["eval", "ate", "--ref", str(d / "fr2_desk_groundtruth.txt"), "--est", str(d / "fr2_desk_ORB.txt"),
               "--align", "se3", "--max-diff", "0.01", "--rpe", "--json", str(out), "--plot", str(tmp_path / "p.png")])
    assert rc == 0
    js = json.loads(out.read_text())
    assert round(js["rmse"], 6) == 0.008119 and js["pairs"] == 2174 and js["scale"] == 1.0
    assert {"mean", "median", "std", "min", "max", "rpe"} <= set(js)
    assert (tmp_path / "p.png").stat().st_size > 1000
    # EuRoC reference CSV + TUM estimate (evo's 'euroc' mode)
    out2 = tmp_path / "euroc.json"
    assert main(["eval", "ate", "--ref", str(d / "V102_groundtruth.csv"), "--est", str(d / "V102.txt"),
                 "--format", "euroc", "--json", str(out2)]) == 0
    js2 = json.loads(out2.read_text())
    # evo 1.38.1 (evo_ape euroc V102_groundtruth.csv V102.txt -a) gives 798 pairs, RMSE 0.0917271 m
    assert js2["pairs"] == 798 and js2["rmse"] == pytest.approx(0.09172711520685733, rel=1e-6)
    capsys.readouterr()
    # bad input: one-line error, exit code 1
    bad = tmp_path / "bad.txt"
    bad.write_text("1 2 3\n")
    assert main(["eval", "ate", "--ref", str(bad), "--est", str(d / "V102.txt")]) == 1
    assert "bad.txt" in capsys.readouterr().err
