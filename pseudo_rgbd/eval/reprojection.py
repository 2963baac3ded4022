"""How well a trajectory explains the images: reprojection error of feature matches through sensor depth.

For frame pairs (i, i + gap) ORB features are matched (ratio test), each match of frame i is lifted to 3D
with the sequence's depth at its pixel, moved by the trajectory's relative pose T_cj_ci = T_wc[j]^-1 T_wc[i]
and projected into frame j. The distance to its match (px, at the camera's resolution) measures how
consistent the poses are with the images and the depth. It needs no ground truth, so it can referee a
reference trajectory itself (e.g. the KinectFusion poses of 7-Scenes) against an estimate, on the very same
matches. Poses are camera-to-world T_wc in metres, so the trajectory must be metric (a sensor-depth run or a
ground truth). Features are plain OpenCV ORB, not the SLAM's extractor, so the check does not share
the tracker's feature choices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import TrajectoryError
from ..io.frame import Sequence, to_gray
from ..io.trajectory import Trajectory
from .ate import matching_time_indices


@dataclass
class PairMatches:
    """Matches of one frame pair: source indices i, j and their timestamps (s); undistorted pixels (N,2) in each;
    depth (N,) metres at i."""

    i: int
    j: int
    stamp_i: float
    stamp_j: float
    uv_i: np.ndarray
    uv_j: np.ndarray
    depth_i: np.ndarray


def match_pairs(seq: Sequence, gap: int = 10, step: int = 15, n_features: int = 1500, ratio: float = 0.7,
                min_depth: float = 0.1, max_depth: float = 10.0, progress: bool = False) -> list[PairMatches]:
    """ORB matches between selected frames k and k + gap (positions in the selection), every step-th k.

    Depth is read at the keypoint's raw pixel; pixels are then undistorted with the sequence's camera (when it
    has distortion). Matches whose depth at frame i is missing or outside [min_depth, max_depth] metres are
    dropped.
    """
    import cv2

    if gap < 1 or step < 1:
        raise TrajectoryError(f"--gap {gap} / --step {step}: expected positive numbers of frames")
    cam = seq.camera
    if len(seq) <= gap:
        raise TrajectoryError(f"sequence {seq.path}: {len(seq)} frames, fewer than gap + 1 = {gap + 1}")
    from ..slam.loop.verification import match_bruteforce

    orb = cv2.ORB_create(n_features)
    starts = range(0, len(seq) - gap, step)
    if progress:
        from tqdm import tqdm

        starts = tqdm(starts, desc="matching", unit="pair")
    out = []
    for k in starts:
        a, b = seq[k], seq[k + gap]
        if a.depth is None:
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
        h, w = a.depth.shape
        col = np.clip(np.rint(uv_i[:, 0]).astype(int), 0, w - 1)
        row = np.clip(np.rint(uv_i[:, 1]).astype(int), 0, h - 1)
        z = a.depth[row, col].astype(np.float64)
        ok = (z >= min_depth) & (z <= max_depth)
        if cam is not None:  # a no-op without distortion
            uv_i, uv_j = cam.undistort_points(uv_i), cam.undistort_points(uv_j)
        out.append(PairMatches(a.index, b.index, a.timestamp, b.timestamp, uv_i[ok], uv_j[ok], z[ok]))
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
    """Reprojection errors (px) of all matches of the pairs whose two frames have a pose (T_wc, metres) in
    ``poses``, with the pinhole intrinsics of the (undistorted) images."""
    errs = []
    for p in pairs:
        if p.i not in poses or p.j not in poses or len(p.depth_i) == 0:
            continue
        T = np.linalg.inv(poses[p.j]) @ poses[p.i]
        z = p.depth_i
        X = np.stack([(p.uv_i[:, 0] - cx) / fx * z, (p.uv_i[:, 1] - cy) / fy * z, z], axis=1)
        Y = X @ T[:3, :3].T + T[:3, 3]
        front = Y[:, 2] > 1e-6
        Y = Y[front]
        u = fx * Y[:, 0] / Y[:, 2] + cx
        v = fy * Y[:, 1] / Y[:, 2] + cy
        errs.append(np.hypot(u - p.uv_j[front, 0], v - p.uv_j[front, 1]))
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
