"""Relocalisation after tracking is lost (ORB-SLAM2 Tracking::Relocalization): place-recognition
candidates -> BoW-guided matches to each candidate's map points -> PnP RANSAC (cv2.solvePnPRansac)
-> pose refinement -> guided search by projection -> refinement -> minimum inlier count.

Plain arrays in, T_wc out. The caller supplies each candidate keyframe's map data as a
``RelocKeyframe`` (``get_keyframe(kf_id)``), and may pass its own robust pose optimiser
(``refine``); by default OpenCV's Levenberg-Marquardt PnP refinement on the inliers is used.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import cv2
import numpy as np

from ...camera.camera import Camera
from ...features import match_bruteforce
from ...geometry.transforms import inv_T, make_T
from .database import Covisibility, KeyframeDatabase
from .verification import distinct_count, match_by_bow, match_by_projection
from .vocabulary import BowVector


@dataclass
class RelocParams:
    """Thresholds of relocalisation (ORB-SLAM2 values where it has them)."""

    max_candidates: int = 10  # place-recognition candidates tried, best first
    bow_ratio: float = 0.75  # SearchByBoW ratio (ORB-SLAM2 relocalisation: 0.75)
    bow_max_dist: int = 50  # TH_LOW
    bf_ratio: float = 0.8  # brute-force ratio when no direct index is given
    min_matches: int = 15  # matches to map points needed to try PnP (ORB-SLAM2: 15)
    pnp_iterations: int = 300  # PnP RANSAC iterations (ORB-SLAM2 PnPsolver: 300)
    pnp_reproj_px: float = 4.0  # RANSAC inlier threshold (px)
    pnp_confidence: float = 0.99
    min_pnp_inliers: int = 10  # ORB-SLAM2: 10
    inlier_px: float = 3.0  # reprojection threshold of the refined pose (px; ~ORB-SLAM2 chi2 5.991 at level 0-1)
    guided_radius: float = 10.0  # first guided search window (px; ORB-SLAM2: 10)
    guided_max_dist: int = 100  # TH_HIGH
    guided_radius_fine: float = 3.0  # second, narrower search (ORB-SLAM2: 3)
    guided_max_dist_fine: int = 64  # ORB-SLAM2: 64
    min_inliers: int = 50  # success (ORB-SLAM2: 50), counted at distinct keypoint positions
    distinct_cell: float = 3.0  # px: inliers at the same position (multi-level duplicates) count once


@dataclass
class RelocKeyframe:
    """Map data of a candidate keyframe. desc/nodes: its keypoints; Xw (N,3): world position of the
    map point of each keypoint (NaN = none); local_Xw/local_desc: extra map points (e.g. of its
    covisible keyframes) used by the guided search; optional ids are reported back per inlier."""

    kf_id: int
    desc: np.ndarray
    Xw: np.ndarray
    nodes: np.ndarray | None = None
    local_Xw: np.ndarray | None = None
    local_desc: np.ndarray | None = None
    point_ids: np.ndarray | None = None  # (N,) map point id per keypoint (-1 = none), passed to the result
    local_ids: np.ndarray | None = None  # (M,) map point ids of local_Xw


@dataclass
class RelocResult:
    """T_wc of the frame; kf_id: the keyframe it relocalised against; kp_idx/Xw: inlier matches
    (frame keypoint, world point) and point_ids their map point ids (-1 where not given);
    n_inliers: inliers at distinct keypoint positions."""

    T_wc: np.ndarray
    kf_id: int
    n_inliers: int
    kp_idx: np.ndarray
    Xw: np.ndarray
    point_ids: np.ndarray


RefineFn = Callable[[np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def _reproj_err(T_cw: np.ndarray, Xw: np.ndarray, uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    Xc = Xw @ T_cw[:3, :3].T + T_cw[:3, 3]
    uv_p, z = Camera.from_K(K).project(Xc, 1e-9, front=True)
    e = np.hypot(uv_p[:, 0] - uv[:, 0], uv_p[:, 1] - uv[:, 1])
    return np.where(z > 1e-9, e, np.inf)


def _T_from_rt(rvec, tvec) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(rvec, np.float64))
    return make_T(R, np.asarray(tvec, np.float64).reshape(3))


def pnp_ransac(Xw: np.ndarray, uv: np.ndarray, K: np.ndarray, params: RelocParams | None = None,
               seed: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
    """cv2.solvePnPRansac on (M,3) world points and (M,2) undistorted pixels -> (T_cw, inlier mask) or None."""
    p = params or RelocParams()
    if len(Xw) < 4:
        return None
    cv2.setRNGSeed(seed)
    ok, rvec, tvec, inl = cv2.solvePnPRansac(
        np.ascontiguousarray(Xw, np.float64), np.ascontiguousarray(uv, np.float64), np.asarray(K, np.float64),
        None, iterationsCount=p.pnp_iterations, reprojectionError=p.pnp_reproj_px, confidence=p.pnp_confidence,
        flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None:
        return None
    mask = np.zeros(len(Xw), bool)
    mask[inl.reshape(-1)] = True
    return _T_from_rt(rvec, tvec), mask


def refine_pose_lm(T_cw: np.ndarray, Xw: np.ndarray, uv: np.ndarray, K: np.ndarray, inlier_px: float,
                   rounds: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt reprojection refinement (cv2.solvePnPRefineLM) on the inliers, re-classifying
    inliers (error < inlier_px) between rounds. Returns (T_cw, inlier mask)."""
    inl = _reproj_err(T_cw, Xw, uv, K) < inlier_px
    for _ in range(rounds):
        if inl.sum() < 4:
            break
        rvec, _ = cv2.Rodrigues(T_cw[:3, :3])
        tvec = T_cw[:3, 3].copy()
        rvec, tvec = cv2.solvePnPRefineLM(np.ascontiguousarray(Xw[inl]), np.ascontiguousarray(uv[inl]),
                                          np.asarray(K, np.float64), None, rvec, tvec.reshape(3, 1))
        T_cw = _T_from_rt(rvec, tvec)
        new = _reproj_err(T_cw, Xw, uv, K) < inlier_px
        if np.array_equal(new, inl):
            break
        inl = new
    return T_cw, inl


def relocalize_against(desc: np.ndarray, uv: np.ndarray, K: np.ndarray, image_size: tuple[int, int],
                       kf: RelocKeyframe, nodes: np.ndarray | None = None, params: RelocParams | None = None,
                       refine: RefineFn | None = None) -> RelocResult | None:
    """Pose of a frame (descriptors (N,32), undistorted keypoints (N,2)) from one keyframe's map points."""
    p = params or RelocParams()
    has = np.flatnonzero(np.isfinite(kf.Xw[:, 0]))
    if len(has) < p.min_matches:
        return None
    if nodes is not None and kf.nodes is not None:
        ia, ib, _ = match_by_bow(desc, nodes, kf.desc[has], kf.nodes[has], p.bow_ratio, p.bow_max_dist)
    else:
        ia, ib, _ = match_bruteforce(desc, kf.desc[has], p.bf_ratio, 100)
    if len(ia) < p.min_matches:
        return None
    Xw_m = kf.Xw[has[ib]]
    kf_ids = kf.point_ids if kf.point_ids is not None else np.full(len(kf.Xw), -1, np.int64)
    ids_m = kf_ids[has[ib]]
    r = pnp_ransac(Xw_m, uv[ia], K, p)
    if r is None or r[1].sum() < p.min_pnp_inliers:
        return None
    T_cw = r[0]
    ia, Xw_m, ids_m = ia[r[1]], Xw_m[r[1]], ids_m[r[1]]  # refine on the RANSAC inliers (ORB-SLAM2 does too)

    def opt(T, kp, X):
        if refine is not None:
            return refine(T, X, kp)
        return refine_pose_lm(T, X, uv[kp], K, p.inlier_px)

    T_cw, inl = opt(T_cw, ia, Xw_m)
    kp, X, pid = ia[inl], Xw_m[inl], ids_m[inl]
    if len(kp) < p.min_pnp_inliers:
        return None
    # guided search with the keyframe's (and its neighbours') map points
    pool_X = kf.Xw[has]
    pool_d = kf.desc[has]
    pool_i = kf_ids[has]
    if kf.local_Xw is not None and len(kf.local_Xw):
        pool_X = np.concatenate([pool_X, kf.local_Xw])
        pool_d = np.concatenate([pool_d, kf.local_desc])
        loc_i = kf.local_ids if kf.local_ids is not None else np.full(len(kf.local_Xw), -1, np.int64)
        pool_i = np.concatenate([pool_i, loc_i])
    w, h = image_size
    for radius, max_dist in ((p.guided_radius, p.guided_max_dist), (p.guided_radius_fine, p.guided_max_dist_fine)):
        if distinct_count(uv[kp], p.distinct_cell) >= p.min_inliers:
            break
        free = np.ones(len(desc), bool)
        free[kp] = False
        ga, gb, _ = match_by_projection(T_cw, pool_X, pool_d, uv, desc, K, w, h, radius, max_dist, free)
        if len(ga) == 0:
            continue
        kp_all = np.r_[kp, ga]
        X_all = np.concatenate([X, pool_X[gb]])
        id_all = np.r_[pid, pool_i[gb]]
        T_new, inl = opt(T_cw, kp_all, X_all)
        if inl.sum() >= len(kp):
            T_cw, kp, X, pid = T_new, kp_all[inl], X_all[inl], id_all[inl]
    n_good = distinct_count(uv[kp], p.distinct_cell)
    if n_good < p.min_inliers:
        return None
    return RelocResult(inv_T(T_cw), kf.kf_id, n_good, kp, X, pid)


def relocalize(desc: np.ndarray, uv: np.ndarray, K: np.ndarray, image_size: tuple[int, int], bow: BowVector,
               database: KeyframeDatabase, get_keyframe: Callable[[int], RelocKeyframe | None],
               covis: Covisibility, nodes: np.ndarray | None = None, params: RelocParams | None = None,
               refine: RefineFn | None = None) -> RelocResult | None:
    """Relocalise a lost frame: T_wc (in RelocResult) or None.

    Candidates come from ``database.detect_relocalization_candidates`` (best score first); the first
    candidate giving >= min_inliers inliers wins."""
    p = params or RelocParams()
    with database.lock:
        cands = database.detect_relocalization_candidates(bow, covis)
    cands = sorted(cands, key=lambda c: -c.score)[: p.max_candidates]
    for c in cands:
        kf = get_keyframe(c.kf_id)
        if kf is None:
            continue
        r = relocalize_against(desc, uv, K, image_size, kf, nodes, p, refine)
        if r is not None:
            return r
    return None
