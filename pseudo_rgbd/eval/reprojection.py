"""How well a trajectory explains the images: errors of feature matches under its relative poses.

For frame pairs (i, i + gap) ORB features are matched (ratio test). Two referees, in pixels at the camera's
resolution, on the very same matches:

- reprojection (needs sensor depth and a metric trajectory): each match of frame i is lifted to 3D with the
  sequence's depth at its pixel, moved by the trajectory's relative pose T_cj_ci = T_wc[j]^-1 T_wc[i] and
  projected into frame j; the distance to its match.
- epipolar (needs neither): the Sampson distance of the match to the epipolar geometry E = [t]x R of that
  relative pose. It depends on the rotation and the direction of the translation only, so it referees
  trajectories of any scale (pseudo-RGBD or monocular runs) and cannot be bent by a wrong depth map.

Neither needs ground truth, so they can referee a reference trajectory itself (e.g. the KinectFusion poses of
7-Scenes) against an estimate. Poses are camera-to-world T_wc. Features are plain OpenCV ORB, not the SLAM's
extractor, so the check does not share the tracker's feature choices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera.camera import Camera
from ..errors import TrajectoryError
from ..io.frame import Sequence, to_gray
from ..io.trajectory import Trajectory
from .ate import matching_time_indices


@dataclass
class PairMatches:
    """Matches of one frame pair: source indices i, j and their timestamps (s); undistorted pixels (N,2) in each;
    depth (N,) metres at i (NaN where the sequence has none, or it is outside the matching's depth range)."""

    i: int
    j: int
    stamp_i: float
    stamp_j: float
    uv_i: np.ndarray
    uv_j: np.ndarray
    depth_i: np.ndarray


def match_pairs(seq: Sequence, gap: int = 10, step: int = 15, n_features: int = 1500, ratio: float = 0.7,
                min_depth: float = 0.1, max_depth: float = 10.0, progress: bool = False,
                require_depth: bool = True) -> list[PairMatches]:
    """ORB matches between selected frames k and k + gap (positions in the selection), every step-th k.

    Depth is read at the keypoint's raw pixel; pixels are then undistorted with the sequence's camera (when it
    has distortion). With require_depth, a frame without depth is an error and matches whose depth at frame i
    is missing or outside [min_depth, max_depth] metres are dropped; without it every match is kept (depth NaN
    where invalid), for the epipolar check alone.
    """
    import cv2

    if gap < 1 or step < 1:
        raise TrajectoryError(f"--gap {gap} / --step {step}: expected positive numbers of frames")
    if n_features < 8:
        raise TrajectoryError(f"--features {n_features}: expected at least 8 ORB features per image")
    cam = seq.camera
    if len(seq) <= gap:
        raise TrajectoryError(f"sequence {seq.path}: {len(seq)} frames, fewer than gap + 1 = {gap + 1}")
    from ..features import match_bruteforce

    orb = cv2.ORB_create(n_features)
    starts = range(0, len(seq) - gap, step)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="matching", unit="pair")
    out = []
    for k in starts:
        a, b = seq[k], seq[k + gap]
        if a.depth is None and require_depth:
            raise TrajectoryError(f"sequence {seq.path}: frame {a.index} has no depth; the reprojection check "
                                  "needs sensor depth")
        ka, da = orb.detectAndCompute(to_gray(a.image), None)
        kb, db = orb.detectAndCompute(to_gray(b.image), None)
        if da is None or db is None:
            continue
        ia, ib, _ = match_bruteforce(da, db, ratio=ratio, max_dist=256)  # ratio test only (256 bits: no cap)
        if len(ia) == 0:
            continue
        uv_i = np.array([ka[x].pt for x in ia], dtype=np.float64)
        uv_j = np.array([kb[x].pt for x in ib], dtype=np.float64)
        z = np.full(len(uv_i), np.nan)
        if a.depth is not None:
            h, w = a.depth.shape
            col = np.clip(np.rint(uv_i[:, 0]).astype(int), 0, w - 1)
            row = np.clip(np.rint(uv_i[:, 1]).astype(int), 0, h - 1)
            z = a.depth[row, col].astype(np.float64)
        in_range = (z >= min_depth) & (z <= max_depth)  # False for NaN
        z[~in_range] = np.nan
        keep = in_range if require_depth else np.ones(len(z), dtype=bool)
        if cam is not None:  # a no-op without distortion
            uv_i, uv_j = cam.undistort_points(uv_i), cam.undistort_points(uv_j)
        out.append(PairMatches(a.index, b.index, a.timestamp, b.timestamp, uv_i[keep], uv_j[keep], z[keep]))
    return out


def poses_for_pairs(pairs: list[PairMatches], traj: Trajectory, max_diff: float = 0.01) -> dict[int, np.ndarray]:
    """The trajectory's T_wc for the frames of the pairs, {source index: pose}, associated by timestamp (s)
    within max_diff (frames without a pose are left out)."""
    frames = sorted({(p.i, p.stamp_i) for p in pairs} | {(p.j, p.stamp_j) for p in pairs})
    if not frames or len(traj) == 0:
        return {}
    stamps = np.array([t for _, t in frames], dtype=np.float64)
    i_fr, i_traj = matching_time_indices(stamps, traj.stamps, max_diff)
    return {frames[a][0]: traj.poses[b] for a, b in zip(i_fr, i_traj)}


def reprojection_errors(pairs: list[PairMatches], fx: float, fy: float, cx: float, cy: float,
                        poses: dict[int, np.ndarray]) -> np.ndarray:
    """Reprojection errors (px) of the matches with depth of the pairs whose two frames have a pose (T_wc, metres)
    in ``poses``, with the pinhole intrinsics of the (undistorted) images."""
    cam = Camera(fx, fy, cx, cy, 0, 0)  # projection only: the size is not used
    errs = []
    for p in pairs:
        ok = np.isfinite(p.depth_i)
        if p.i not in poses or p.j not in poses or not ok.any():
            continue
        T = np.linalg.inv(poses[p.j]) @ poses[p.i]
        z, uv_i, uv_j = p.depth_i[ok], p.uv_i[ok], p.uv_j[ok]
        Y = cam.unproject(uv_i, z) @ T[:3, :3].T + T[:3, 3]
        front = Y[:, 2] > 1e-6
        uv, _ = cam.project(Y[front], 1e-6, front=True)  # z > 1e-6: divides by z
        errs.append(np.hypot(uv[:, 0] - uv_j[front, 0], uv[:, 1] - uv_j[front, 1]))
    return np.concatenate(errs) if errs else np.zeros(0)


def epipolar_errors(pairs: list[PairMatches], fx: float, fy: float, cx: float, cy: float,
                    poses: dict[int, np.ndarray]) -> np.ndarray:
    """Sampson distances (px) of all matches of the pairs whose two frames have a pose (T_wc, any scale) in
    ``poses`` to the epipolar geometry F = K^-T [t]x R K^-1 of the relative pose T_cj_ci, with the pinhole
    intrinsics of the (undistorted) images. Pairs without translation (no epipolar geometry; below 1e-9 of the
    poses' distance from the origin) are left out; pairs with little parallax constrain the rotation only."""
    K_inv = np.linalg.inv(Camera(fx, fy, cx, cy, 0, 0).K)
    errs = []
    for p in pairs:
        if p.i not in poses or p.j not in poses or len(p.uv_i) == 0:
            continue
        T = np.linalg.inv(poses[p.j]) @ poses[p.i]
        t = T[:3, 3]
        norm = np.linalg.norm(t)
        if norm <= 1e-9 * max(1e-3, np.linalg.norm(poses[p.i][:3, 3]), np.linalg.norm(poses[p.j][:3, 3])):
            continue
        tx, ty, tz = t / norm
        F = K_inv.T @ np.array([[0.0, -tz, ty], [tz, 0.0, -tx], [-ty, tx, 0.0]]) @ T[:3, :3] @ K_inv
        x_i = np.c_[p.uv_i, np.ones(len(p.uv_i))]
        x_j = np.c_[p.uv_j, np.ones(len(p.uv_j))]
        l_j = x_i @ F.T  # epipolar lines in image j
        l_i = x_j @ F  # ... and in image i
        num = np.sum(x_j * l_j, axis=1) ** 2
        den = l_j[:, 0] ** 2 + l_j[:, 1] ** 2 + l_i[:, 0] ** 2 + l_i[:, 1] ** 2
        errs.append(np.sqrt(num / np.maximum(den, 1e-300)))
    return np.concatenate(errs) if errs else np.zeros(0)


def error_summary(errors: np.ndarray, inlier_px: float = 30.0) -> dict[str, float]:
    """median, p75 and p90 of all errors (px); mean of those below inlier_px (wrong matches excluded); n."""
    if len(errors) == 0:
        raise TrajectoryError("reprojection check: no match has a pose at both frames (does the trajectory "
                              "cover the sequence's timestamps?)")
    inl = errors[errors < inlier_px]
    return {"median_px": float(np.median(errors)), "p75_px": float(np.percentile(errors, 75)),
            "p90_px": float(np.percentile(errors, 90)),
            "mean_inlier_px": float(inl.mean()) if len(inl) else float("nan"),
            "inlier_fraction": float(len(inl) / len(errors)), "n": int(len(errors))}
