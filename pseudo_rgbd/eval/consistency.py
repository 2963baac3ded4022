"""Multi-view depth consistency (SC-Depth thesis, Table 3.5), scored with Open3D registration.

For each pair of frames (i, j = i + stride), both depth maps are back-projected to point clouds in
their camera frames; the cloud of frame j (source) is moved into camera i by the relative pose
T_ci_cj = inv(T_wc_i) T_wc_j and compared with the cloud of frame i (target) by
``o3d.pipelines.registration.evaluate_registration``: a source point is an inlier when a target
point lies within ``threshold`` (same unit as the depths).  Reported, averaged over the pairs:
fitness (inliers / source points), inlier RMSE, and number of inlier correspondences.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from ..camera import Camera
from ..geometry.transforms import inv_T

DEFAULT_THRESHOLD = 0.05  # inlier distance, in the unit of the depth maps (metres for metric depth)


def depth_to_points(depth: np.ndarray, camera: Camera, subsample: int = 1, min_depth: float = 1e-6,
                    max_depth: float | None = None) -> np.ndarray:
    """(M,3) camera-frame points of the valid pixels of a z-depth map, every `subsample`-th pixel.

    The camera is rescaled to the depth map size when they differ; invalid = 0, non-finite,
    below min_depth or above max_depth.
    """
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    cam = camera if (camera.width, camera.height) == (w, h) else camera.scaled(w, h)
    pts = cam.backproject_depth(depth)[::subsample, ::subsample].reshape(-1, 3)
    z = depth[::subsample, ::subsample].reshape(-1)
    ok = np.isfinite(z) & (z > min_depth)
    if max_depth is not None:
        ok &= z < max_depth
    return pts[ok]


def _cloud(points: np.ndarray) -> o3d.geometry.PointCloud:
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64))
    return pc


def pair_consistency(depth_i: np.ndarray, depth_j: np.ndarray, T_wc_i: np.ndarray, T_wc_j: np.ndarray,
                     camera: Camera, threshold: float = DEFAULT_THRESHOLD, subsample: int = 1,
                     max_depth: float | None = None) -> dict[str, float]:
    """Open3D registration score of frame j's cloud moved into camera i against frame i's cloud."""
    src = depth_to_points(depth_j, camera, subsample, max_depth=max_depth)
    tgt = depth_to_points(depth_i, camera, 1, max_depth=max_depth)  # dense target: inliers must not depend on spacing
    if len(src) == 0 or len(tgt) == 0:
        return {"fitness": 0.0, "inlier_rmse": 0.0, "correspondences": 0, "points": int(len(src))}
    T_ij = inv_T(np.asarray(T_wc_i, dtype=np.float64)) @ np.asarray(T_wc_j, dtype=np.float64)
    r = o3d.pipelines.registration.evaluate_registration(_cloud(src), _cloud(tgt), float(threshold), T_ij)
    return {
        "fitness": float(r.fitness),
        "inlier_rmse": float(r.inlier_rmse),
        "correspondences": int(np.asarray(r.correspondence_set).shape[0]),
        "points": int(len(src)),
    }


def depth_consistency(depths: list, poses: list, camera: Camera, threshold: float = DEFAULT_THRESHOLD,
                      stride: int = 1, subsample: int = 1, max_depth: float | None = None) -> dict:
    """Mean consistency over the pairs (i, i+stride) of a depth sequence with poses T_wc (4x4).

    depths: list of (H,W) z-depth maps (0 = invalid); camera: intrinsics of the maps (rescaled if
    the size differs); subsample: pixel step of the back-projected source clouds (targets are dense).
    Returns {"fitness", "inlier_rmse", "correspondences", "pairs", "per_pair": [dict, ...]}.
    """
    if len(depths) != len(poses):
        raise ValueError(f"depth_consistency: {len(depths)} depth maps but {len(poses)} poses")
    if stride < 1 or subsample < 1:
        raise ValueError("depth_consistency: stride and subsample must be >= 1")
    per_pair = []
    for i in range(len(depths) - stride):
        j = i + stride
        r = pair_consistency(depths[i], depths[j], poses[i], poses[j], camera, threshold, subsample, max_depth)
        r["i"], r["j"] = i, j
        per_pair.append(r)
    if not per_pair:
        raise ValueError(f"depth_consistency: need more than {stride} frames, got {len(depths)}")
    return {
        "fitness": float(np.mean([p["fitness"] for p in per_pair])),
        "inlier_rmse": float(np.mean([p["inlier_rmse"] for p in per_pair])),
        "correspondences": float(np.mean([p["correspondences"] for p in per_pair])),
        "pairs": len(per_pair),
        "per_pair": per_pair,
    }
