"""Map points, stored column-wise (structure of arrays) so projection and matching are vectorised.

A map point id is its row; ids are never reused (a culled point is flagged ``bad``). Positions are
world coordinates (metres or model units). Access under the map lock.
"""

from __future__ import annotations

import numpy as np


class MapPoints:
    """All map points. pos (3,), desc (32,) uint8 (representative descriptor), normal: unit mean
    viewing direction, dmin/dmax: scale-invariance distance range, visible/found: tracking counters,
    first_kf: creating keyframe id, color: RGB uint8, obs: per point dict keyframe id -> keypoint index."""

    def __init__(self, capacity: int = 4096):
        self.n = 0
        self._alloc(capacity)
        self.obs: list[dict[int, int]] = []

    def _alloc(self, cap: int) -> None:
        def grow(name, shape, dtype, fill=0):
            new = np.full((cap,) + shape, fill, dtype=dtype)
            old = getattr(self, name, None)
            if old is not None:
                new[: self.n] = old[: self.n]
            setattr(self, name, new)

        grow("pos", (3,), np.float64)
        grow("desc", (32,), np.uint8)
        grow("normal", (3,), np.float64)
        grow("dmin", (), np.float64)
        grow("dmax", (), np.float64)
        grow("visible", (), np.int64)
        grow("found", (), np.int64)
        grow("bad", (), bool, True)
        grow("first_kf", (), np.int64, -1)
        grow("color", (3,), np.uint8)
        self.capacity = cap

    def add(self, pos: np.ndarray, desc: np.ndarray, normal: np.ndarray, dist: np.ndarray, level: np.ndarray,
            scale_factor: float, n_levels: int, first_kf: int, color: np.ndarray | None = None) -> np.ndarray:
        """Append points; dist (M,) = distance to the creating camera, level (M,) its keypoint octave."""
        m = len(pos)
        if self.n + m > self.capacity:
            self._alloc(max(2 * self.capacity, self.n + m))
        ids = np.arange(self.n, self.n + m)
        self.pos[ids] = pos
        self.desc[ids] = desc
        self.normal[ids] = normal
        dmax = dist * scale_factor ** level.astype(np.float64)
        self.dmax[ids] = dmax
        self.dmin[ids] = dmax / scale_factor ** (n_levels - 1)
        self.visible[ids] = 1
        self.found[ids] = 1
        self.bad[ids] = False
        self.first_kf[ids] = first_kf
        if color is not None:
            self.color[ids] = color
        self.obs.extend({} for _ in range(m))
        self.n += m
        return ids

    def distinct_ids(self, id_arrays) -> np.ndarray:
        """Sorted distinct point ids >= 0 in the given arrays (e.g. keyframes' ``mp``): np.unique of their
        concatenation, by a mask over the points instead of a sort."""
        mask = np.zeros(self.n, bool)
        for a in id_arrays:
            mask[a[a >= 0]] = True
        return np.flatnonzero(mask)

    def good_ids(self) -> np.ndarray:
        return np.flatnonzero(~self.bad[: self.n])

    def found_ratio(self, ids: np.ndarray) -> np.ndarray:
        return self.found[ids] / np.maximum(self.visible[ids], 1)

    def predict_level(self, ids: np.ndarray, dist: np.ndarray, scale_factor: float, n_levels: int) -> np.ndarray:
        """Pyramid level at which a point at distance dist should be detected (ORB-SLAM2 PredictScale)."""
        ratio = self.dmax[ids] / np.maximum(dist, 1e-12)
        lvl = np.ceil(np.log(np.maximum(ratio, 1e-12)) / np.log(scale_factor))
        return np.clip(lvl, 0, n_levels - 1).astype(np.int64)
