"""ORB descriptor matching shared by the SLAM (tracking's projection search, triangulation, loop verification,
relocalisation) and the evaluators (eval/reprojection.py): row-wise Hamming distances, brute-force nearest
neighbours with Lowe's ratio test, one match per target."""

from __future__ import annotations

import cv2
import numpy as np


def hamming(desc_a: np.ndarray, desc_b: np.ndarray) -> np.ndarray:
    """Row-wise Hamming distances (M,) between ORB descriptors desc_a[k] and desc_b[k] ((M,32) uint8 each)."""
    x = np.ascontiguousarray(desc_a, np.uint8).view(np.uint64) ^ np.ascontiguousarray(desc_b, np.uint8).view(np.uint64)
    return np.bitwise_count(x).sum(axis=1, dtype=np.int64)


def unique_best(ia: np.ndarray, ib: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Keep one match per ib (the closest)."""
    o = np.lexsort((ia, d))
    _, first = np.unique(ib[o], return_index=True)
    s = np.sort(o[first])
    return ia[s], ib[s], d[s]


def match_bruteforce(desc_a: np.ndarray, desc_b: np.ndarray, ratio: float = 0.8, max_dist: int = 100
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest neighbour of each a in b (cv2.BFMatcher NORM_HAMMING), Lowe ratio test, one a per b.

    Returns (ia, ib, distance)."""
    z = np.zeros(0, np.int64)
    if len(desc_a) < 1 or len(desc_b) < 2:
        return z, z, z
    bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=False)
    knn = bf.knnMatch(np.ascontiguousarray(desc_a, np.uint8), np.ascontiguousarray(desc_b, np.uint8), k=2)
    rows = [(m[0].queryIdx, m[0].trainIdx, m[0].distance, m[1].distance) for m in knn if len(m) == 2]
    if not rows:
        return z, z, z
    r = np.asarray(rows, np.float64)
    ok = (r[:, 2] <= max_dist) & (r[:, 2] < ratio * r[:, 3])
    ia, ib, d = r[ok, 0].astype(np.int64), r[ok, 1].astype(np.int64), r[ok, 2].astype(np.int64)
    return unique_best(ia, ib, d)
