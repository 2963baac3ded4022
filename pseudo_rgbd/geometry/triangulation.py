"""Two-view geometry in numpy: the fundamental matrix between two posed pinhole views, point-to-epipolar-line
distances, and linear (DLT) triangulation of many correspondences at once. Poses are camera-to-world T_wc
(4x4), points world coordinates, keypoints pixels of the undistorted image."""

from __future__ import annotations

import numpy as np

from .transforms import inv_T


def skew(v: np.ndarray) -> np.ndarray:
    """3x3 cross-product matrix of a 3-vector: skew(a) @ b = a x b."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental(T_wc1: np.ndarray, T_wc2: np.ndarray, K: np.ndarray) -> np.ndarray:
    """F21 (3x3) of two views with the same intrinsics K: x2^T F21 x1 = 0 for pixels x1 (view 1) and x2
    (view 2) of one world point; F21 @ x1 is x1's epipolar line in view 2."""
    T21 = inv_T(T_wc2) @ T_wc1  # view 1 -> view 2
    Kinv = np.linalg.inv(K)
    return Kinv.T @ skew(T21[:3, 3]) @ T21[:3, :3] @ Kinv


def epipolar_distances(F21: np.ndarray, uv1: np.ndarray, uv2: np.ndarray) -> np.ndarray:
    """(N1, N2) distance (px) of each keypoint uv2 (N2,2) of view 2 to the epipolar line of each uv1 (N1,2)."""
    lines = np.c_[uv1, np.ones(len(uv1))] @ F21.T  # (N1, 3): a u + b v + c = 0 in view 2
    num = lines[:, :1] * uv2[None, :, 0] + lines[:, 1:2] * uv2[None, :, 1] + lines[:, 2:]
    return np.abs(num) / np.maximum(np.hypot(lines[:, 0], lines[:, 1]), 1e-12)[:, None]


def triangulate(T_wc1: np.ndarray, T_wc2: np.ndarray, K: np.ndarray, uv1: np.ndarray, uv2: np.ndarray
                ) -> np.ndarray:
    """World points (M,3) from correspondences uv1, uv2 (M,2) by linear triangulation (the smallest singular
    vector of the 4x4 DLT system per point, ORB-SLAM2 Triangulate); rows whose solution is at infinity are NaN."""
    Kinv = np.linalg.inv(K)
    x1 = np.c_[uv1, np.ones(len(uv1))] @ Kinv.T
    x2 = np.c_[uv2, np.ones(len(uv2))] @ Kinv.T
    P1, P2 = inv_T(T_wc1)[:3], inv_T(T_wc2)[:3]
    A = np.stack([x1[:, :1] * P1[2] - P1[0], x1[:, 1:2] * P1[2] - P1[1],
                  x2[:, :1] * P2[2] - P2[0], x2[:, 1:2] * P2[2] - P2[1]], axis=1)  # (M, 4, 4)
    _, _, Vt = np.linalg.svd(A)
    X = Vt[:, -1]
    w = X[:, 3:]
    with np.errstate(divide="ignore", invalid="ignore"):
        P = X[:, :3] / w
    P[np.abs(w[:, 0]) < 1e-12] = np.nan
    return P
