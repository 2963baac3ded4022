"""The map: keyframes, map points and the covisibility graph, guarded by a re-entrant lock (plus the
update lock that makes tracking a frame and bulk corrections mutually exclusive)."""

from __future__ import annotations

import threading

import numpy as np

from ..geometry.transforms import inv_T
from .config import SlamConfig
from .keyframe import KeyFrame
from .map_point import MapPoints



class Map:
    """Keyframes (id -> KeyFrame, culled ones kept with ``bad``) and map points. Take ``lock`` to read or write."""

    def __init__(self, covis_min_shared: int = SlamConfig.covis_min_shared):
        self.covis_min_shared = covis_min_shared  # keyframes sharing this many points are covisible
        self.lock = threading.RLock()
        # Held for a step that must see one consistent map: tracking one frame, and every bulk move of
        # poses and points (BA write-back, loop correction), so a frame is never tracked half before and
        # half after a correction. Take it before ``lock``, never while holding ``lock``.
        self.update_lock = threading.RLock()
        self.keyframes: dict[int, KeyFrame] = {}
        self.points = MapPoints()
        self._next_kf = 0

    def new_kf_id(self) -> int:
        k = self._next_kf
        self._next_kf += 1
        return k

    def good_keyframes(self) -> list[KeyFrame]:
        return [kf for kf in self.keyframes.values() if not kf.bad]

    def add_observation(self, kf: KeyFrame, idx: np.ndarray) -> None:
        """Record that keypoints idx of kf see their map points kf.mp[idx]."""
        obs = self.points.obs
        for i, p in zip(idx.tolist(), kf.mp[idx].tolist()):
            obs[p][kf.id] = i

    def erase_observation(self, kf: KeyFrame, i: int) -> None:
        p = int(kf.mp[i])
        if p >= 0:
            self.points.obs[p].pop(kf.id, None)
            kf.mp[i] = -1
            if len(self.points.obs[p]) == 0:
                self.points.bad[p] = True

    def cull_point(self, p: int) -> None:
        """Flag point p bad and detach it from its keyframes."""
        pts = self.points
        for k, i in pts.obs[p].items():
            kf = self.keyframes.get(k)
            if kf is not None and kf.mp[i] == p:
                kf.mp[i] = -1
        pts.obs[p] = {}
        pts.bad[p] = True

    def replace_point(self, q: int, p: int) -> set[int]:
        """Fuse duplicate q into p (local mapping's fusion, a loop's duplicated points): q's observations move to p,
        or are dropped where the keyframe already sees p; q becomes bad. Returns the keyframes touched (none when
        p is bad). Under the lock."""
        pts = self.points
        if q == p or pts.bad[p]:
            return set()
        touched = set()
        for k, i in list(pts.obs[q].items()):
            kf = self.keyframes.get(k)
            if kf is None or kf.mp[i] != q:
                continue
            touched.add(k)
            if k in pts.obs[p]:
                kf.mp[i] = -1
            else:
                kf.mp[i] = p
                pts.obs[p][k] = i
        pts.visible[p] += pts.visible[q]
        pts.found[p] += pts.found[q]
        pts.obs[q] = {}
        pts.bad[q] = True
        return touched

    def update_connections(self, kf: KeyFrame) -> None:
        """Recompute kf's covisibility weights from shared map points (and the reverse links)."""
        counts: dict[int, int] = {}
        obs = self.points.obs
        ids = kf.mp[kf.mp >= 0]
        for p in ids[~self.points.bad[ids]].tolist():
            for k in obs[p]:
                if k != kf.id:
                    counts[k] = counts.get(k, 0) + 1
        counts = {k: c for k, c in counts.items() if not self.keyframes[k].bad}
        if not counts:
            return
        strong = {k: c for k, c in counts.items() if c >= self.covis_min_shared}
        if not strong:
            k = max(counts, key=counts.get)
            strong = {k: counts[k]}
        for k in list(kf.covis):
            if k not in strong:
                self.keyframes[k].covis.pop(kf.id, None)
        kf.covis = strong
        for k, c in strong.items():
            self.keyframes[k].covis[kf.id] = c
        if kf.parent is None and kf.id > 0:
            older = {k: c for k, c in strong.items() if k < kf.id}
            if older:
                kf.parent = max(older, key=older.get)

    def cull_keyframe(self, kf: KeyFrame) -> None:
        """Flag kf bad: drop its observations and links; re-parent to its parent (or best covisible)."""
        if kf.id == 0 or kf.bad:
            return
        idx = np.flatnonzero(kf.mp >= 0)
        for i in idx.tolist():
            self.erase_observation(kf, i)
        for k in kf.covis:
            self.keyframes[k].covis.pop(kf.id, None)
        parent = kf.parent
        if parent is None or self.keyframes[parent].bad:
            cands = [k for k in kf.best_covisibles(5) if not self.keyframes[k].bad]
            parent = cands[0] if cands else None
        if parent is None:
            return  # nothing to attach to: keep it
        kf.parent = parent
        kf.T_parent_kf = inv_T(self.keyframes[parent].T_wc) @ kf.T_wc
        for other in self.keyframes.values():
            if other.parent == kf.id:
                other.parent = parent
        kf.covis = {}
        kf.bad = True

    def frame_pose(self, ref_kf: int, T_ref_c: np.ndarray) -> np.ndarray:
        """T_wc of a frame recorded relative to keyframe ref_kf (-1: before the map existed, T_ref_c is T_wc)."""
        return self.kf_pose(ref_kf) @ T_ref_c if ref_kf >= 0 else T_ref_c.copy()

    def kf_pose(self, kf_id: int) -> np.ndarray:
        """T_wc of a keyframe, following the parents of culled keyframes."""
        T = np.eye(4)
        kf = self.keyframes[kf_id]
        guard = 0
        while kf.bad and kf.T_parent_kf is not None and guard < 100000:
            T = kf.T_parent_kf @ T
            kf = self.keyframes[kf.parent]
            guard += 1
        return kf.T_wc @ T
