"""`eval mesh`: a constructed reference mesh, an estimate moved by a known similarity with its trajectory."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pseudo_rgbd.cli.main import main
from pseudo_rgbd.eval.mesh import MeshError, evaluate_mesh, load_mesh
from pseudo_rgbd.errors import TrajectoryError
from pseudo_rgbd.geometry.transforms import make_T, so3_exp
from pseudo_rgbd.io.trajectory import Trajectory, write_tum

import open3d as o3d

# x_ref = S x_est: the estimate lives in a frame rotated, shifted and scaled by 1/0.6 w.r.t. the reference
SCALE = 0.6
S_REF_EST = make_T(so3_exp([0.3, -0.5, 0.8]), [1.0, -2.0, 0.5])
S_REF_EST[:3, :3] *= 1.0 / SCALE


def room() -> o3d.geometry.TriangleMesh:
    """A 2 x 1.5 x 1 m box (the 'room'), finely subdivided (vertices every ~6 cm)."""
    m = o3d.geometry.TriangleMesh.create_box(2.0, 1.5, 1.0)
    return m.subdivide_midpoint(5)


def floater(n: int = 10) -> o3d.geometry.TriangleMesh:
    """A small n x n grid 0.5 m outside the room (every vertex is 0.5 m from the room's surface)."""
    g = np.linspace(0.0, 0.3, n)
    x, y = np.meshgrid(g, g)
    v = np.stack([x.ravel() + 0.5, y.ravel() + 0.5, np.full(n * n, 1.5)], 1)
    tris = []
    for i in range(n - 1):
        for j in range(n - 1):
            a = i * n + j
            tris += [[a, a + 1, a + n], [a + 1, a + n + 1, a + n]]
    m = o3d.geometry.TriangleMesh()
    m.vertices = o3d.utility.Vector3dVector(v)
    m.triangles = o3d.utility.Vector3iVector(np.array(tris))
    return m


def transformed(mesh, T: np.ndarray):
    m = o3d.geometry.TriangleMesh(mesh)
    v = np.asarray(m.vertices)
    m.vertices = o3d.utility.Vector3dVector(v @ T[:3, :3].T + T[:3, 3])
    return m


def gt_traj() -> Trajectory:
    """A camera circling the room (1.2 m radius) with some height change, 60 poses at 30 Hz."""
    a = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    poses = [make_T(so3_exp([0.0, float(t), 0.0]), [1.0 + 1.2 * np.cos(t), 0.75 + 0.2 * np.sin(3 * t), 0.5 + 1.2 * np.sin(t)])
             for t in a]
    return Trajectory(np.arange(60) / 30.0, np.stack(poses))


def est_traj(gt: Trajectory) -> Trajectory:
    """gt expressed in the estimate's frame: positions x_est = S^-1 x_ref (orientation irrelevant for ATE)."""
    Si = np.linalg.inv(S_REF_EST)
    P = gt.poses.copy()
    P[:, :3, 3] = gt.positions @ Si[:3, :3].T + Si[:3, 3]
    return Trajectory(gt.stamps.copy(), P)


@pytest.fixture(scope="module")
def meshes():
    ref = room()
    est_ref_frame = ref + floater()  # the room plus 100 vertices that are 0.5 m off
    est = transformed(est_ref_frame, np.linalg.inv(S_REF_EST))
    return ref, est, len(ref.vertices), len(est_ref_frame.vertices)


def test_sim3_alignment_recovers_known_transform(meshes):
    ref, est, n_room, n_all = meshes
    gt = gt_traj()
    ev = evaluate_mesh(ref, est, gt, est_traj(gt), align="sim3", dist=0.03, n_samples=20_000)
    np.testing.assert_allclose(ev.transform, S_REF_EST, atol=1e-6)
    assert ev.scale == pytest.approx(1.0 / SCALE, rel=1e-6)
    assert ev.ate_rmse < 1e-6 and ev.pairs == 60
    c = ev.comparison
    assert c.n_est_vertices == n_all
    assert c.accuracy == pytest.approx(n_room / n_all, abs=1e-9)  # only the floater's vertices are off
    assert c.completeness == pytest.approx(1.0)
    assert c.accuracy_median < 1e-5


def test_wrong_alignment_is_measured_as_wrong(meshes):
    ref, est, _, _ = meshes
    gt = gt_traj()
    se3 = evaluate_mesh(ref, est, gt, est_traj(gt), align="se3", dist=0.03, n_samples=20_000)
    assert se3.scale == 1.0 and se3.ate_rmse > 0.1
    assert se3.comparison.accuracy < 0.5
    raw = evaluate_mesh(ref, est, dist=0.03, n_samples=20_000)  # no trajectories: compared as they are
    assert raw.align == "none" and raw.comparison.accuracy < 0.2
    with pytest.raises(TrajectoryError):
        evaluate_mesh(ref, est, gt, None)


def test_completeness_of_a_partial_estimate():
    ref = room()
    v = np.asarray(ref.vertices)
    tris = np.asarray(ref.triangles)
    keep = (v[tris][:, :, 2] < 1e-9).all(1)  # the z = 0 face only: 2 x 1.5 of 2 * (3 + 2 + 1.5) m^2
    part = o3d.geometry.TriangleMesh(ref)
    part.triangles = o3d.utility.Vector3iVector(tris[keep])
    part.remove_unreferenced_vertices()
    c = evaluate_mesh(ref, part, dist=0.02, n_samples=40_000).comparison
    assert c.accuracy == pytest.approx(1.0)
    assert c.completeness == pytest.approx(3.0 / 13.0, abs=0.02)


def test_cli_writes_json(meshes, tmp_path):
    ref, est, n_room, n_all = meshes
    o3d.io.write_triangle_mesh(str(tmp_path / "ref.ply"), ref)
    o3d.io.write_triangle_mesh(str(tmp_path / "est.ply"), est)
    gt = gt_traj()
    write_tum(tmp_path / "gt.tum", gt)
    write_tum(tmp_path / "est.tum", est_traj(gt))
    out = tmp_path / "m.json"
    rc = main(["eval", "mesh", "--ref", str(tmp_path / "ref.ply"), "--est", str(tmp_path / "est.ply"),
               "--ref-traj", str(tmp_path / "gt.tum"), "--est-traj", str(tmp_path / "est.tum"),
               "--align", "sim3", "--dist", "0.03", "--samples", "20000", "--json", str(out)])
    assert rc == 0
    d = json.loads(out.read_text())
    assert d["align"] == "sim3" and d["accuracy"] == pytest.approx(n_room / n_all, abs=1e-6)
    assert d["scale"] == pytest.approx(1.0 / SCALE, rel=1e-5)
    # a missing mesh is a one-line user error
    assert main(["eval", "mesh", "--ref", str(tmp_path / "nope.ply"), "--est", str(tmp_path / "est.ply")]) == 1
    with pytest.raises(MeshError, match="nope.ply"):
        load_mesh(tmp_path / "nope.ply")
