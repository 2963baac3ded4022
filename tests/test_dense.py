"""TSDF map on analytically rendered depth (exact ground truth), consistency mask, async worker."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.dense import DenseConfig, DenseWorker, TSDFMap, consistency_mask
from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.eval.mesh import compare_meshes, fraction_within
from pseudo_rgbd.geometry.transforms import inv_T, make_T, so3_exp

import open3d as o3d

# a small camera keeps the tests fast; the geometry is the same at any resolution
CAM = Camera(262.5, 262.5, 159.5, 119.5, 320, 240)
Z0 = 2.013  # plane z = Z0 in world (off the voxel lattice, so extraction is not degenerate)
VOXEL = 0.02


def plane_depth(cam: Camera, T_wc: np.ndarray, z0: float = Z0) -> np.ndarray:
    """Exact z-depth (H,W) of the world plane z = z0 seen by a camera at T_wc."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1)
    rw = rays @ T_wc[:3, :3].T
    return ((z0 - T_wc[2, 3]) / rw[..., 2]).astype(np.float32)


def checker(cam: Camera) -> np.ndarray:
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    c = (((u // 16) + (v // 16)) % 2 * 150 + 50).astype(np.uint8)
    return np.stack([c, c // 2, 255 - c], -1)


def poses5() -> list[np.ndarray]:
    """Five camera poses looking roughly along +z at the plane, with translation and small rotations."""
    return [make_T(so3_exp([0.04 * k - 0.08, 0.03 * (k - 2), 0.02 * k]), [0.15 * k - 0.3, 0.05 * (k % 2), 0.1 * k])
            for k in range(5)]


def ref_plane(z0: float = Z0, half: float = 20.0):
    m = o3d.geometry.TriangleMesh()
    m.vertices = o3d.utility.Vector3dVector(np.array([[-half, -half, z0], [half, -half, z0], [half, half, z0],
                                                      [-half, half, z0]]))
    m.triangles = o3d.utility.Vector3iVector(np.array([[0, 1, 2], [0, 2, 3]]))
    return m


def cfg(**kw) -> DenseConfig:
    base = dict(voxel_size=VOXEL, sdf_trunc=0.08, depth_max=4.0, block_count=500)
    return DenseConfig(**{**base, **kw})


def fuse(c: DenseConfig, poses, depth_scale: float = 1.0) -> TSDFMap:
    t = TSDFMap(c, CAM)
    rgb = checker(CAM)
    for k, T in enumerate(poses):
        t.integrate(k, rgb, plane_depth(CAM, T) * depth_scale, T)
    return t


@pytest.fixture(scope="module")
def plane_map() -> TSDFMap:
    return fuse(cfg(), poses5())


def test_config_in_units_keeps_the_metric_map():
    # depth and poses in units of 0.25 m: the config in those units gives the metric mesh scaled by 4
    unit = 0.25
    c = cfg().in_units(unit)
    assert c.voxel_size == pytest.approx(VOXEL / unit) and c.depth_max == pytest.approx(4.0 / unit)
    poses = poses5()
    scaled = [make_T(T[:3, :3], T[:3, 3] / unit) for T in poses]
    t = TSDFMap(c, CAM)
    for k, T in enumerate(scaled):
        t.integrate(k, checker(CAM), plane_depth(CAM, T, Z0 / unit), T)
    mesh = t.extract_mesh()
    S = np.diag([unit, unit, unit, 1.0])  # units -> metres
    assert fraction_within(mesh, ref_plane(), dist=VOXEL, T_ref_est=S) > 0.99
    assert abs(len(mesh.vertices) - len(fuse(cfg(), poses).extract_mesh().vertices)) < 0.05 * len(mesh.vertices)
    with pytest.raises(ConfigError, match="metres_per_unit"):
        cfg().in_units(0.0)


def test_exact_depth_mesh_lies_on_plane(plane_map):
    mesh = plane_map.extract_mesh()
    v = np.asarray(mesh.vertices)
    assert len(v) > 1000 and len(mesh.triangles) > 1000
    assert fraction_within(mesh, ref_plane(), dist=VOXEL) > 0.99
    # colours come from the images (checkerboard: two distinct colours), not a default
    col = np.asarray(mesh.vertex_colors)
    assert col.shape == v.shape and col[:, 2].max() - col[:, 2].min() > 0.3
    # the mesh covers the union of the five views: compare with the plane patch each camera sees
    cmp = compare_meshes(mesh, ref_plane(half=0.5), dist=VOXEL)
    assert cmp.completeness > 0.95, cmp


def test_wrong_depth_scale_moves_surface_off_the_plane():
    mesh = fuse(cfg(), poses5(), depth_scale=1.08).extract_mesh()
    assert len(mesh.vertices) > 1000
    assert fraction_within(mesh, ref_plane(), dist=VOXEL) < 0.2


def test_points_and_save(plane_map, tmp_path):
    pts = np.asarray(plane_map.extract_points().points)
    assert len(pts) > 1000
    assert np.abs(pts[:, 2] - Z0).max() < VOXEL
    paths = plane_map.save(tmp_path)
    assert paths["mesh"].name == "mesh.ply" and paths["points"].name == "dense_points.ply"
    back = o3d.io.read_triangle_mesh(str(paths["mesh"]))
    assert len(back.vertices) == len(plane_map.extract_mesh().vertices)
    assert len(o3d.io.read_point_cloud(str(paths["points"])).points) == len(pts)


def test_update_poses_moves_mesh_by_one_metre():
    poses = poses5()
    t = fuse(cfg(), poses)
    m1 = t.extract_mesh()
    shift = make_T(np.eye(3), [1.0, 0.0, 0.0])
    moved = t.update_poses({k: shift @ T for k, T in enumerate(poses)})
    assert moved == 5 and not t.dirty
    m2 = t.extract_mesh()
    v1, v2 = np.asarray(m1.vertices), np.asarray(m2.vertices)
    assert abs(len(v2) - len(v1)) <= 0.01 * len(v1)
    np.testing.assert_allclose(v2.mean(0) - v1.mean(0), [1.0, 0.0, 0.0], atol=0.01)
    np.testing.assert_allclose(v2.min(0) - v1.min(0), [1.0, 0.0, 0.0], atol=VOXEL)
    # shifted back, the new mesh lies on the old one
    assert fraction_within(m2, m1, dist=VOXEL / 2, T_ref_est=inv_T(shift)) > 0.99
    # unchanged poses do not trigger a rebuild
    assert t.update_poses({k: shift @ T for k, T in enumerate(poses)}) == 0


def test_rebuild_from_stored_keyframes_reproduces_the_grid():
    t = fuse(cfg(store_compress=True), poses5())
    v1 = np.asarray(t.extract_mesh().vertices)
    t.rebuild()
    v2 = np.asarray(t.extract_mesh().vertices)
    assert len(v1) == len(v2)
    np.testing.assert_allclose(np.sort(v1, axis=0), np.sort(v2, axis=0), atol=1e-5)
    assert t.memory_bytes()["keyframes"] < 5 * CAM.width * CAM.height * 3  # compressed below raw colour


def test_depth_cap_and_block_cap():
    poses = poses5()
    t = fuse(cfg(depth_max=1.5), poses)  # the plane is ~2 m away: nothing is fused
    assert t.num_blocks == 0 and len(t.extract_mesh().vertices) == 0
    full = fuse(cfg(), poses).num_blocks
    capped = fuse(cfg(block_count=8, max_blocks=full // 3), poses)
    assert capped.num_blocks <= full // 3 and capped.blocks_refused > 0
    for k, T in enumerate(poses):  # more keyframes looking elsewhere add no blocks once the cap is reached
        T2 = make_T(np.eye(3), [3.0 + k, 0.0, 0.0]) @ T
        d = plane_depth(CAM, T2)
        if k % 2:  # small views touch few blocks, which would fit in the map's spare capacity
            d[:100] = 0
            d[:, :140] = 0
            d[120:] = 0
            d[:, 180:] = 0
        capped.integrate(10 + k, checker(CAM), d, T2)
    assert capped.num_blocks == full // 3
    # the allocation is bounded too: by max_blocks plus the blocks of one keyframe
    per_frame = max(fuse(cfg(), [T]).num_blocks for T in poses)
    assert capped.capacity <= full // 3 + per_frame
    assert len(capped.extract_mesh().vertices) > 0


def test_consistency_mask_drops_inconsistent_pixels():
    T_ref = make_T(np.eye(3), [0.0, 0.0, 0.0])
    T_cur = make_T(so3_exp([0.0, 0.05, 0.0]), [0.1, 0.0, 0.05])
    d_ref = plane_depth(CAM, T_ref)
    d_cur = plane_depth(CAM, T_cur)
    bad = np.zeros(d_cur.shape, bool)
    bad[80:140, 100:180] = True
    d_cur[bad] *= 1.3  # |d1-d2|/(d1+d2) ~ 0.13 there
    m = consistency_mask(d_cur, d_ref, inv_T(T_ref) @ T_cur, CAM, threshold=0.05)
    assert not m[bad].any()
    # pixels that see the reference view are kept; those outside it are kept as unverified
    assert m[~bad].mean() > 0.999
    m2 = consistency_mask(d_cur, d_ref, inv_T(T_ref) @ T_cur, CAM, threshold=0.05, keep_unverified=False)
    assert 0.5 < m2[~bad].mean() < 1.0  # the moved camera sees some pixels the reference does not
    # a consistent scale error of 1.3 on the whole image is also caught
    assert consistency_mask(d_cur * 0 + plane_depth(CAM, T_cur) * 1.3, d_ref, inv_T(T_ref) @ T_cur, CAM,
                            threshold=0.05, keep_unverified=False).sum() == 0


def test_tsdf_applies_consistency_mask():
    # the second camera moves forward: every pixel it sees is seen by the first one, so all are verified
    poses = [np.eye(4), make_T(np.eye(3), [0.0, 0.0, 0.1])]
    rgb = checker(CAM)
    counts = {}
    for thr in (None, 0.05):
        t = TSDFMap(cfg(consistency_threshold=thr), CAM)
        t.integrate(0, rgb, plane_depth(CAM, poses[0]), poses[0])
        d1 = plane_depth(CAM, poses[1])
        d1[:60] *= 1.4  # top quarter inconsistent with keyframe 0
        counts[thr] = t.integrate(1, rgb, d1, poses[1])
    assert counts[None] == CAM.width * CAM.height
    assert counts[0.05] == CAM.width * CAM.height - 60 * CAM.width


@pytest.mark.parametrize("mode", ["thread", "process"])
def test_worker_integrates_everything_queued(mode, tmp_path):
    poses = poses5()
    rgb = checker(CAM)
    shift = make_T(np.eye(3), [1.0, 0.0, 0.0])
    w = DenseWorker(cfg(queue_size=2), CAM, mode=mode)
    for k, T in enumerate(poses):
        w.add_keyframe(k, rgb, plane_depth(CAM, T), T)
    w.update_poses({k: shift @ T for k, T in enumerate(poses)})
    res = w.finish(tmp_path)
    assert res.stats["integrated"] == 5 and res.stats["keyframes"] == 5
    assert res.paths["mesh"].exists() and res.paths["points"].exists()
    stats = json.loads((tmp_path / "dense_stats.json").read_text())
    assert stats["integrated"] == 5 and stats["process_cpu_s"] > 0 and stats["worker_mode"] == mode
    if mode == "process":  # the child yields the CPU to tracking
        assert stats["nice"] >= min(19, os.nice(0) + 5)
    # the same as fusing in the caller at the shifted poses
    ref = fuse(cfg(), [shift @ T for T in poses]).extract_mesh()
    v, vr = np.asarray(res.mesh.vertices), np.asarray(ref.vertices)
    assert len(v) == len(vr)
    np.testing.assert_allclose(v.mean(0), vr.mean(0), atol=1e-4)
    with pytest.raises(RuntimeError):
        w.add_keyframe(9, rgb, plane_depth(CAM, poses[0]), poses[0])


def test_config_from_dict():
    c = DenseConfig.from_dict({"voxel_size": 0.2, "sdf_trunc": 0.6, "consistency_threshold": 0.05})
    assert (c.voxel_size, c.sdf_trunc, c.depth_max, c.consistency_threshold) == (0.2, 0.6, 4.0, 0.05)
    with pytest.raises(ConfigError, match="unknown key 'preset'"):  # the preset is the file's (configs/presets/)
        DenseConfig.from_dict({"preset": "driving"})
    assert DenseConfig.from_dict(None).voxel_size == 0.02
    with pytest.raises(ConfigError, match="voxel"):
        DenseConfig.from_dict({"voxel": 0.1})
    with pytest.raises(ConfigError, match="sdf_trunc"):
        DenseConfig.from_dict({"voxel_size": 0.1, "sdf_trunc": 0.05})
    with pytest.raises(ConfigError, match="max_blocks"):
        DenseConfig.from_dict({"max_blocks": "many"})
    with pytest.raises(ConfigError, match="worker_nice"):
        DenseConfig.from_dict({"worker_nice": 40})


def test_dead_worker_process_is_named_and_does_not_block_the_exit(tmp_path):
    """A dense child killed mid-run: the next keyframe raises naming the signal, and the interpreter exits at
    once although large keyframes are still queued for a pipe nobody reads (it hung in the queue's feeder)."""
    import subprocess
    import sys

    script = tmp_path / "dead.py"
    script.write_text(f"""
import os, signal, sys
import numpy as np
sys.path.insert(0, {str(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))!r})
from pseudo_rgbd.camera import Camera
from pseudo_rgbd.dense import DenseConfig, DenseWorker
if __name__ == "__main__":
    cam = Camera(262.5, 262.5, 159.5, 119.5, 320, 240)
    w = DenseWorker(DenseConfig(voxel_size=0.02, sdf_trunc=0.08, queue_size=2), cam, mode="process")
    os.kill(w._runner.pid, signal.SIGKILL)
    w._runner.join(10)
    rgb = np.zeros((240, 320, 3), np.uint8)
    depth = np.ones((240, 320), np.float32)
    try:
        for k in range(50):
            w.add_keyframe(k, rgb, depth, np.eye(4))
    except RuntimeError as e:
        print("ERROR", e)
    w.close()
""")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "ERROR dense worker died (signal 9)" in r.stdout
