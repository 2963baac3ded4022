"""ORB features spread over the image: OpenCV ORB corners, kept per pyramid level by a grid round-robin.

ORB-SLAM2 spreads its FAST corners with a quadtree so that features are not clumped on textured
spots. Here OpenCV detects ``candidate_factor`` x more corners than wanted; per level, the corners
are bucketed into a grid of ``grid_cell`` pixels (at that level) and picked round-robin: the best of
every cell first, then the second best, ... until the level's share (ORB-SLAM2's geometric split
over the levels) is reached. Descriptors are computed only for the kept corners.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera


@dataclass
class Features:
    """Keypoints of one image. uv: raw (distorted) pixels (N,2) float64; uv_un: undistorted pixels (N,2);
    octave: pyramid level (N,) int; angle: degrees (N,) float32; desc: (N,32) uint8."""

    uv: np.ndarray
    uv_un: np.ndarray
    octave: np.ndarray
    angle: np.ndarray
    desc: np.ndarray

    def __len__(self) -> int:
        return len(self.uv)


class OrbExtractor:
    """ORB extraction with grid spreading. Thread-safe use: one extractor per thread."""

    def __init__(self, n_features: int = 1000, scale_factor: float = 1.2, n_levels: int = 8,
                 fast_threshold: int = 7, candidate_factor: float = 2.5, grid_cell: int = 32):
        self.n_features = int(n_features)
        self.scale_factor = float(scale_factor)
        self.n_levels = int(n_levels)
        self.grid_cell = int(grid_cell)
        self._orb = cv2.ORB_create(
            nfeatures=int(n_features * candidate_factor), scaleFactor=scale_factor, nlevels=n_levels,
            edgeThreshold=19, patchSize=31, fastThreshold=int(fast_threshold),
        )
        f = 1.0 / scale_factor
        share = n_features * (1 - f) / (1 - f**n_levels) * f ** np.arange(n_levels)
        self.level_quota = np.maximum(1, np.round(share)).astype(int)
        self.scales = scale_factor ** np.arange(n_levels)
        self.sigma2 = self.scales**2  # ORB-SLAM2 mvLevelSigma2
        self.inv_sigma2 = 1.0 / self.sigma2

    @staticmethod
    def from_config(cfg) -> "OrbExtractor":
        return OrbExtractor(cfg.n_features, cfg.scale_factor, cfg.n_levels, cfg.fast_threshold,
                            cfg.candidate_factor, cfg.grid_cell)

    def _spread(self, pts: np.ndarray, resp: np.ndarray, octv: np.ndarray) -> np.ndarray:
        """Indices of the kept candidates (grid round-robin per level)."""
        keep = []
        for lvl in range(self.n_levels):
            idx = np.flatnonzero(octv == lvl)
            if len(idx) == 0:
                continue
            q = self.level_quota[lvl]
            if len(idx) <= q:
                keep.append(idx)
                continue
            cs = self.grid_cell * self.scales[lvl]
            cx = np.floor(pts[idx, 0] / cs).astype(np.int64)
            cy = np.floor(pts[idx, 1] / cs).astype(np.int64)
            cell = cy * 100000 + cx
            order = np.lexsort((-resp[idx], cell))
            cs_sorted = cell[order]
            start = np.r_[0, np.flatnonzero(np.diff(cs_sorted)) + 1]
            rank = np.arange(len(order)) - np.repeat(start, np.diff(np.r_[start, len(order)]))
            pick = np.lexsort((-resp[idx][order], rank))[:q]
            keep.append(idx[order[pick]])
        return np.concatenate(keep) if keep else np.zeros(0, np.int64)

    def extract(self, gray: np.ndarray, camera: Camera | None = None) -> Features:
        """Features of a uint8 grayscale image; undistorted with ``camera`` when it has distortion."""
        kps = self._orb.detect(gray, None)
        if len(kps) == 0:
            return _empty()
        pts = cv2.KeyPoint_convert(kps).astype(np.float64)
        resp = np.fromiter((k.response for k in kps), np.float64, len(kps))
        octv = np.fromiter((k.octave for k in kps), np.int64, len(kps))
        sel = self._spread(pts, resp, octv)
        kps = [kps[i] for i in sel]
        kps, desc = self._orb.compute(gray, kps)
        if desc is None or len(kps) == 0:
            return _empty()
        uv = cv2.KeyPoint_convert(kps).astype(np.float64)
        octave = np.fromiter((k.octave for k in kps), np.int64, len(kps))
        angle = np.fromiter((k.angle for k in kps), np.float32, len(kps))
        uv_un = camera.undistort_points(uv) if camera is not None and camera.has_distortion else uv.copy()
        return Features(uv, uv_un, octave, angle, desc)


def _empty() -> Features:
    return Features(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, np.float32),
                    np.zeros((0, 32), np.uint8))
