"""Keyframes: a tracked frame kept in the map, with its features, depth-derived right coordinates,
map-point associations and covisibility links."""

from __future__ import annotations

import numpy as np

from ..geometry.transforms import inv_T
from .frame import Frame


class KeyFrame:
    """A keyframe. T_wc: camera-to-world (updated by local BA). mp: (N,) map point id per keypoint or -1.
    covis: keyframe id -> number of shared map points (>= threshold). parent: spanning-tree parent id;
    T_parent_kf: set when the keyframe is culled, so poses relative to it can be resolved."""

    def __init__(self, kf_id: int, frame: Frame):
        self.id = kf_id
        self.frame_id = frame.id
        self.index = frame.index
        self.timestamp = frame.timestamp
        self.camera = frame.camera
        self.uv = frame.uv
        self.octave = frame.octave
        self.angle = frame.angle
        self.desc = frame.desc
        self.depth = frame.depth_kp
        self.ur = frame.ur
        self.mp = frame.mp.copy()
        self.T_wc = frame.T_wc.copy()
        self.covis: dict[int, int] = {}
        self.parent: int | None = None
        self.T_parent_kf: np.ndarray | None = None
        self.bad = False
        self.segment = 0  # map segment (a new one starts after tracking is lost)
        self.session = 0  # the run that made it (a map loaded with --load-map holds earlier sessions)
        # images for observers (dense / viz); dropped once they have seen the keyframe
        self.image = frame.image
        self.depth_map = frame.depth_map

    @classmethod
    def restore(cls, **fields) -> "KeyFrame":
        """A keyframe from saved fields (slam.map_io): every attribute set by __init__ except the images."""
        kf = cls.__new__(cls)
        kf.covis, kf.parent, kf.T_parent_kf, kf.bad, kf.segment, kf.session = {}, None, None, False, 0, 0
        kf.image = kf.depth_map = None
        kf.id = fields.pop("kf_id")
        for k, v in fields.items():
            setattr(kf, k, v)
        return kf

    @property
    def T_cw(self) -> np.ndarray:
        return inv_T(self.T_wc)

    @property
    def center(self) -> np.ndarray:
        return self.T_wc[:3, 3]

    def best_covisibles(self, n: int) -> list[int]:
        return [k for k, _ in sorted(self.covis.items(), key=lambda kv: -kv[1])[:n]]

    def tracked_points(self, mps, min_obs: int) -> int:
        """Number of good map points of this keyframe observed by at least min_obs keyframes."""
        ids = self.mp[self.mp >= 0]
        ids = ids[~mps.bad[ids]]
        if min_obs <= 1:
            return len(ids)
        return int(sum(1 for i in ids if len(mps.obs[i]) >= min_obs))
