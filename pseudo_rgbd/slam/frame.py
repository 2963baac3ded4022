"""A tracked frame: ORB features, per-keypoint depth and virtual right coordinate, map-point matches."""

from __future__ import annotations

import numpy as np

import cv2

from ..camera import Camera
from ..geometry.transforms import inv_T
from .matcher import KeypointGrid
from .orb_extractor import Features


def edge_masked_depth(depth: np.ndarray, radius: int, max_ratio: float) -> np.ndarray:
    """Depth (H,W) with 0 wherever the (2*radius+1)^2 neighbourhood spans max/min > max_ratio (or touches a
    hole): a keypoint there (corners sit on depth edges) would take the depth of the wrong surface.
    radius 0 or max_ratio <= 1 returns the depth unchanged."""
    if radius <= 0 or max_ratio <= 1.0:
        return depth
    d = np.where(np.isfinite(depth) & (depth > 0), depth, 0).astype(np.float32)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * radius + 1, 2 * radius + 1))
    hi = cv2.dilate(d, k)
    lo = cv2.erode(d, k)
    return np.where(hi <= max_ratio * lo, d, 0).astype(np.float32)


def image_colors(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """RGB uint8 (M,3) of image (H,W[,3]) at the nearest pixels of uv (M,2); grey images are repeated."""
    h, w = image.shape[:2]
    iu = np.clip(np.rint(uv[:, 0]).astype(np.int64), 0, w - 1)
    iv = np.clip(np.rint(uv[:, 1]).astype(np.int64), 0, h - 1)
    img = image if image.ndim == 3 else np.repeat(image[..., None], 3, -1)
    return img[iv, iu]


class Frame:
    """One frame at the tracking resolution.

    uv: undistorted keypoints (N,2) px; octave (N,); desc (N,32); depth_kp (N,) z-depth (0 = none);
    ur (N,): virtual right coordinate u - bf/z for close points (z <= th_depth), NaN otherwise (far or
    no depth: monocular; u - bf/z may be negative near the left edge, so no sign sentinel). mp (N,) matched map point id or -1; outlier (N,) from the last pose optimisation.
    T_wc: camera-to-world estimate or None. kp_depth_map: the depth sampled at keypoints (default depth_map;
    System passes edge_masked_depth of it), depth_map itself is kept whole for dense fusion.
    """

    def __init__(self, frame_id: int, index: int, timestamp: float, camera: Camera, feats: Features,
                 depth_map: np.ndarray | None, bf: float, th_depth_m: float, min_depth: float,
                 image: np.ndarray | None = None, kp_depth_map: np.ndarray | None = None):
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
        kd = depth_map if kp_depth_map is None else kp_depth_map
        if kd is not None and n:
            h, w = kd.shape
            iu = np.clip(np.rint(feats.uv[:, 0]).astype(np.int64), 0, w - 1)
            iv = np.clip(np.rint(feats.uv[:, 1]).astype(np.int64), 0, h - 1)
            d = kd[iv, iu].astype(np.float64)
            d[~np.isfinite(d) | (d < min_depth)] = 0.0
        else:
            d = np.zeros(n)
        self.th_depth_m = th_depth_m
        self._set_depth(d)
        self.mp = np.full(n, -1, np.int64)
        self.outlier = np.zeros(n, bool)
        self.depth_ok = np.ones(n, bool)  # the keypoint's depth may enter the frame's pose (Tracker._check_depth)
        self.ur_sigma: np.ndarray | None = None  # (N,) sigma of the uR row in level sigmas (None = 1)
        self.T_wc: np.ndarray | None = None
        self._grid: KeypointGrid | None = None
        self.ref_kf: int | None = None
        self.tracked = False

    def _set_depth(self, d: np.ndarray) -> None:
        """Keypoint depths (N,) and what follows from them: close flags and virtual right coordinates."""
        self.depth_kp = d
        self.close = (d > 0) & (d <= self.th_depth_m)
        self.ur = np.where(self.close, self.uv[:, 0] - self.bf / np.where(d > 0, d, 1.0), np.nan)

    def rescale_depth(self, s: float) -> None:
        """Multiply the frame's depth (keypoints and the whole map) by s, e.g. to the map's scale after a
        relocalisation; close flags and uR follow."""
        self._set_depth(self.depth_kp * s)
        if self.depth_map is not None:
            self.depth_map = self.depth_map * np.float32(s)

    def __len__(self) -> int:
        return len(self.uv)

    @property
    def grid(self) -> KeypointGrid:
        if self._grid is None:
            self._grid = KeypointGrid(self.uv, octave=self.octave)
        return self._grid

    @property
    def T_cw(self) -> np.ndarray:
        return inv_T(self.T_wc)

    def unproject(self, idx: np.ndarray) -> np.ndarray:
        """World points (M,3) of keypoints idx with depth, using T_wc."""
        Xc = self.camera.unproject(self.uv[idx], self.depth_kp[idx])
        return Xc @ self.T_wc[:3, :3].T + self.T_wc[:3, 3]

    def colors(self, idx: np.ndarray) -> np.ndarray | None:
        return None if self.image is None else image_colors(self.image, self.uv[idx])
