"""A tracked frame: ORB features, per-keypoint depth and virtual right coordinate, map-point matches."""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..geometry.transforms import inv_T
from .matcher import KeypointGrid
from .orb_extractor import Features


class Frame:
    """One frame at the tracking resolution.

    uv: undistorted keypoints (N,2) px; octave (N,); desc (N,32); depth_kp (N,) z-depth (0 = none);
    ur (N,): virtual right coordinate u - bf/z for close points (z <= th_depth), NaN otherwise (far or
    no depth: monocular; u - bf/z may be negative near the left edge, so no sign sentinel). mp (N,) matched map point id or -1; outlier (N,) from the last pose optimisation.
    T_wc: camera-to-world estimate or None.
    """

    def __init__(self, frame_id: int, index: int, timestamp: float, camera: Camera, feats: Features,
                 depth_map: np.ndarray | None, bf: float, th_depth_m: float, min_depth: float,
                 image: np.ndarray | None = None):
        self.id = frame_id
        self.index = index
        self.timestamp = timestamp
        self.camera = camera
        self.bf = bf
        self.uv = feats.uv_un
        self.octave = feats.octave
        self.angle = feats.angle
        self.desc = feats.desc
        n = len(feats)
        self.depth_map = depth_map
        self.image = image
        if depth_map is not None and n:
            h, w = depth_map.shape
            iu = np.clip(np.rint(feats.uv[:, 0]).astype(np.int64), 0, w - 1)
            iv = np.clip(np.rint(feats.uv[:, 1]).astype(np.int64), 0, h - 1)
            d = depth_map[iv, iu].astype(np.float64)
            d[~np.isfinite(d) | (d < min_depth)] = 0.0
        else:
            d = np.zeros(n)
        self.depth_kp = d
        self.close = (d > 0) & (d <= th_depth_m)
        self.ur = np.where(self.close, self.uv[:, 0] - bf / np.where(d > 0, d, 1.0), np.nan)
        self.mp = np.full(n, -1, np.int64)
        self.outlier = np.zeros(n, bool)
        self.T_wc: np.ndarray | None = None
        self._grid: KeypointGrid | None = None
        self.ref_kf: int | None = None
        self.tracked = False

    def __len__(self) -> int:
        return len(self.uv)

    @property
    def grid(self) -> KeypointGrid:
        if self._grid is None:
            self._grid = KeypointGrid(self.uv)
        return self._grid

    @property
    def T_cw(self) -> np.ndarray:
        return inv_T(self.T_wc)

    def unproject(self, idx: np.ndarray) -> np.ndarray:
        """World points (M,3) of keypoints idx with depth, using T_wc."""
        Xc = self.camera.backproject(self.uv[idx], self.depth_kp[idx])
        return Xc @ self.T_wc[:3, :3].T + self.T_wc[:3, 3]

    def colors(self, idx: np.ndarray) -> np.ndarray | None:
        if self.image is None:
            return None
        h, w = self.image.shape[:2]
        iu = np.clip(np.rint(self.uv[idx, 0]).astype(np.int64), 0, w - 1)
        iv = np.clip(np.rint(self.uv[idx, 1]).astype(np.int64), 0, h - 1)
        img = self.image if self.image.ndim == 3 else np.repeat(self.image[..., None], 3, -1)
        return img[iv, iu]

    def release_images(self) -> None:
        self.image = None
        self.depth_map = None
