"""Trajectory IO: TUM, KITTI (plain + indexed), EuRoC CSV; round trips, conventions, errors."""

from __future__ import annotations

import numpy as np
import pytest

from pseudo_rgbd.errors import TrajectoryError
from pseudo_rgbd.geometry.transforms import make_T, so3_exp
from pseudo_rgbd.io.trajectory import (
    Trajectory, detect_format, read_euroc, read_kitti, read_trajectory, read_tum,
    write_euroc, write_kitti, write_trajectory, write_tum,
)


def _random_traj(n=20, seed=0, stamps=None) -> Trajectory:
    rng = np.random.default_rng(seed)
    poses = np.stack([make_T(so3_exp(rng.normal(size=3)), rng.normal(scale=10, size=3)) for _ in range(n)])
    if stamps is None:
        stamps = 1311868164.363181 + np.cumsum(rng.uniform(0.01, 0.05, n))
    return Trajectory(stamps, poses)


def test_tum_round_trip_is_exact_up_to_quaternion_rounding(tmp_path):
    t = _random_traj()
    write_tum(tmp_path / "a.txt", t)
    r = read_tum(tmp_path / "a.txt")
    assert np.array_equal(r.stamps, t.stamps)  # shortest round-trip repr
    assert np.array_equal(r.positions, t.positions)
    np.testing.assert_allclose(r.poses, t.poses, atol=1e-12)


def test_kitti_round_trip_plain_and_indexed(tmp_path):
    t = _random_traj(stamps=np.arange(20.0))
    write_kitti(tmp_path / "p.txt", t)
    r = read_kitti(tmp_path / "p.txt")
    assert np.array_equal(r.stamps, np.arange(20.0))
    assert np.array_equal(r.poses, t.poses)
    # indexed with missing frames keeps its indices
    sub = t.subset(np.array([3, 4, 7, 19]))
    write_kitti(tmp_path / "i.txt", sub, indexed=True)
    first = (tmp_path / "i.txt").read_text().splitlines()[0].split()
    assert first[0] == "3" and len(first) == 13
    r = read_trajectory(tmp_path / "i.txt")
    assert np.array_equal(r.stamps, [3, 4, 7, 19])
    assert np.array_equal(r.poses, sub.poses)


def test_euroc_round_trip_and_ns_to_seconds(tmp_path):
    t = _random_traj(n=3, stamps=np.array([1403715524.907143168, 1403715524.912143104, 1403715525.0]))
    write_euroc(tmp_path / "g.csv", t)
    r = read_euroc(tmp_path / "g.csv")
    np.testing.assert_allclose(r.stamps, t.stamps, rtol=0, atol=1e-6)
    assert np.array_equal(r.positions, t.positions)
    np.testing.assert_allclose(r.poses, t.poses, atol=1e-12)
    write_trajectory(tmp_path / "g2.csv", t, "euroc")
    assert detect_format(tmp_path / "g2.csv") == "euroc"


def test_quaternion_conventions_tum_xyzw_euroc_wxyz(tmp_path):
    c = np.sqrt(0.5)
    (tmp_path / "a.txt").write_text(f"# comment\n\n1.5 1 2 3 0 0 {c} {c}\n")  # 90 deg about z
    (tmp_path / "b.csv").write_text(f"#timestamp [ns],x,y,z,qw,qx,qy,qz\n1500000000,1,2,3,{c},0,0,{c},9,9\n")
    ta, tb = read_tum(tmp_path / "a.txt"), read_euroc(tmp_path / "b.csv")
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    for t in (ta, tb):
        assert t.stamps[0] == 1.5
        np.testing.assert_allclose(t.poses[0, :3, :3], Rz, atol=1e-15)
        assert np.array_equal(t.poses[0, :3, 3], [1, 2, 3])


def test_real_files(traj_dir, kitti_dir):
    gt = read_kitti(kitti_dir / "poses" / "09.txt")
    assert len(gt) == 1591 and gt.stamps[-1] == 1590
    np.testing.assert_allclose(gt.poses[0], np.eye(4), atol=1e-9)
    ex = read_trajectory(traj_dir / "kitti-odom-eval-example0" / "10.txt")
    assert ex.stamps[0] == 4 and ex.stamps[-1] == 1200 and len(ex) == 1197
    fr1 = read_trajectory(traj_dir / "evo-testdata" / "freiburg1_xyz-rgbdslam.txt")  # has a '#' header
    assert len(fr1) == 788 and fr1.stamps[0] == 1305031102.160407
    eu = read_trajectory(traj_dir / "evo-testdata" / "V102_groundtruth.csv")
    assert len(eu) == 16702
    assert eu.stamps[0] == 1403715524907143168 / 1e9
    np.testing.assert_allclose(eu.positions[0], [0.515356, 1.996773, 0.971104])


@pytest.mark.parametrize("text, fmt, needle", [
    ("1 2 3 4 5 6 7 8\n1 2 3\n", "tum", "line 2"),
    ("# c\n1 2 3 4 5 6 7 8\n1 2 3 x 5 6 7 8\n", "tum", "line 3"),
    ("1 0 0 0 0 0 0 0 0 0 0 0\n", "tum", "line 1"),
    ("1 2 3 4 0 0 0 0\n", "tum", "line 1: expected a non-zero quaternion"),
    ("1 0 0 0 0 1 0 0 0 0 1 0\n1 2 0 0 0 0 1 0 0 0 0 1 0\n", "kitti", "line 2"),
    ("1.5 1 0 0 0 0 1 0 0 0 0 1 0\n", "kitti", "integer frame index"),
    ("1 0 0 0 0 1 0 0 0 0 1\n", "kitti", "line 1"),
    ("#h\n100,1,2,3,1,0,0\n", "euroc", "line 2"),
    ("# only comments\n", "tum", "no data lines"),
])
def test_bad_lines_name_file_and_line(tmp_path, text, fmt, needle):
    p = tmp_path / f"bad_{fmt}.txt"
    p.write_text(text)
    with pytest.raises(TrajectoryError) as e:
        read_trajectory(p, fmt)
    assert str(p) in str(e.value) and needle in str(e.value)


def test_missing_file_and_detection(tmp_path):
    with pytest.raises(TrajectoryError, match="not found"):
        read_trajectory(tmp_path / "nope.txt")
    (tmp_path / "t.txt").write_text("0 0 0 0 0 0 0 1\n")
    (tmp_path / "k.txt").write_text("1 0 0 0 0 1 0 0 0 0 1 0\n")
    (tmp_path / "x.txt").write_text("1 2 3\n")
    assert detect_format(tmp_path / "t.txt") == "tum"
    assert detect_format(tmp_path / "k.txt") == "kitti"
    with pytest.raises(TrajectoryError, match="line 1"):
        detect_format(tmp_path / "x.txt")


def test_indexed_write_needs_integer_stamps(tmp_path):
    t = _random_traj(n=3)
    with pytest.raises(TrajectoryError, match="integer"):
        write_kitti(tmp_path / "x.txt", t, indexed=True)
