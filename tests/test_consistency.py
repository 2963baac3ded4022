"""Depth consistency (Open3D evaluate_registration) on exactly consistent synthetic planes."""

from __future__ import annotations

import numpy as np
import pytest

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.eval.consistency import depth_consistency, depth_to_points, pair_consistency
from pseudo_rgbd.geometry.transforms import make_T, so3_exp

CAM = Camera(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
PLANE_Z = 5.0  # world plane Z = 5 m, facing the first camera


def plane_depth(T_wc: np.ndarray, cam: Camera = CAM) -> np.ndarray:
    """Exact z-depth of the world plane Z = PLANE_Z seen from camera pose T_wc."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=float), np.arange(cam.height, dtype=float))
    rays = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1)  # z = 1
    dz = rays @ T_wc[2, :3]  # world-Z component of each ray per unit camera depth
    return ((PLANE_Z - T_wc[2, 3]) / dz).astype(np.float64)


def test_grid_aligned_shift_is_exactly_consistent():
    # moving sideways by one pixel footprint (5 m / 50 px = 0.1 m) maps frame-2 pixel u onto
    # frame-1 pixel u+1: every point but the last column has an exact partner
    T1, T2 = np.eye(4), make_T(np.eye(3), [0.1, 0.0, 0.0])
    d1, d2 = plane_depth(T1), plane_depth(T2)
    assert np.allclose(d1, 5.0) and np.allclose(d2, 5.0)
    r = pair_consistency(d1, d2, T1, T2, CAM, threshold=0.05)
    assert r["fitness"] == pytest.approx(63 / 64, abs=1e-12)
    assert r["inlier_rmse"] < 1e-9
    assert r["correspondences"] == 63 * 48 and r["points"] == 64 * 48
    # the same pair with frame 2's depth 1.5x too large: its cloud lies 2.5 m behind the plane
    bad = pair_consistency(d1, 1.5 * d2, T1, T2, CAM, threshold=0.05)
    assert bad["fitness"] == 0.0 and bad["correspondences"] == 0


def test_general_motion_sequence_and_scaled_frame():
    poses = [np.eye(4),
             make_T(so3_exp([0.0, np.radians(1.0), 0.0]), [0.05, 0.0, 0.4]),
             make_T(so3_exp([np.radians(0.5), np.radians(1.5), 0.0]), [0.08, 0.02, 0.8])]
    depths = [plane_depth(T) for T in poses]
    # forward motion: later views see a subset of the earlier plane patch -> all inliers; grid
    # points are at most half a pixel footprint (0.05 m at 5 m) diagonally = 0.071 m from a partner
    r = depth_consistency(depths, poses, CAM, threshold=0.08)
    assert r["pairs"] == 2
    assert r["fitness"] > 0.99
    assert 0 < r["inlier_rmse"] < 0.05
    # a middle depth scaled by 1.5 breaks both pairs
    scaled = [depths[0], 1.5 * depths[1], depths[2]]
    s = depth_consistency(scaled, poses, CAM, threshold=0.08)
    assert s["fitness"] < 0.05 and s["correspondences"] < 0.05 * r["correspondences"]
    # stride 2 compares frames 0 and 2 only
    assert depth_consistency(depths, poses, CAM, threshold=0.08, stride=2)["pairs"] == 1


def test_subsample_invalid_pixels_and_camera_rescaling():
    d = np.full((48, 64), 5.0)
    d[:, :10] = 0.0  # invalid
    d[0, 20] = np.nan
    pts = depth_to_points(d, CAM, subsample=2)
    assert len(pts) == 24 * 27 - 1
    # a half-resolution depth map uses the camera rescaled to its size
    half = np.full((24, 32), 5.0)
    p = depth_to_points(half, CAM)
    assert p[:, 0].min() == pytest.approx(-CAM.scaled(32, 24).cx / CAM.scaled(32, 24).fx * 5.0)
    with pytest.raises(ValueError):
        depth_consistency([d], [np.eye(4)], CAM)
