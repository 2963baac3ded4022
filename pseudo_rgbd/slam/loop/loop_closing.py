"""Loop closing on the SLAM map (ORB-SLAM2 LoopClosing, RGB-D: SE(3)), and the relocaliser the
tracker calls when it is lost. These two classes are the only ones here that touch the SLAM ``Map``
/ ``KeyFrame`` objects (attributes used: kf.id, desc, uv, depth, mp, T_wc, covis, parent, bad,
segment, camera; map.lock, map.update_lock, keyframes, points.{pos, desc, bad, first_kf, obs, visible, found},
kf_pose, update_connections); the work is done by the array-level modules of this package.

Per keyframe (``insert`` from local mapping, processed in the loop-closing thread):
BoW transform -> database candidates (not covisible, above the lowest covisible score) ->
consistency over consecutive keyframes -> 3D-3D verification -> correction: the current keyframe's
neighbourhood (or its whole map segment, when the loop joins two segments) is moved by the loop
transform, the essential graph is optimised with the candidate fixed, map points follow their
reference keyframes, duplicated points are fused. ``epoch`` increases with every correction so
that a local BA solved on an older snapshot can be discarded.

Jumps (``jump_check``): a new keyframe that shares no map point with its predecessor means tracking
jumped (relocalised into an older part of the map, which place recognition then never offers as a
loop candidate because it is covisible, or started a new segment). The two keyframes are verified
like a loop candidate and, when they match and their poses disagree, the predecessor's side is
corrected onto the new keyframe's exactly as a loop (event kind "join"; not counted in n_loops).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ...background import BackgroundWorker
from ...geometry.transforms import inv_T
from .config import LoopConfig
from .database import ConsistencyChecker, KeyframeDatabase
from .pose_graph import correct_points, essential_graph_edges, loop_correction, optimize_pose_graph
from .relocalization import RelocKeyframe, RelocResult, relocalize
from .verification import KeyframeFeatures, VerifyResult, verify_loop
from .vocabulary import BowVector, Vocabulary


@dataclass
class LoopEvent:
    """One closed loop: current / candidate keyframe, measured T_cand_cur, inliers, whether it joined
    two segments, pose-graph errors, wall time (s)."""

    kf_id: int
    cand_id: int
    T_cand_cur: np.ndarray
    n_inliers: int
    merged_segments: bool
    error_before: float
    error_after: float
    n_keyframes: int
    wall_s: float
    kind: str = "loop"  # "loop" (place recognition) or "join" (keyframe vs its predecessor after a jump)


def keyframe_features(kf, points, nodes: np.ndarray | None) -> KeyframeFeatures:
    """Camera-frame 3D points of a keyframe: its map points where it has good ones (BA-refined),
    else its keypoint depth. Call under the map lock."""
    K = kf.camera.K
    f = KeyframeFeatures.from_depth(kf.desc, kf.uv, kf.depth, K, nodes)
    mp = kf.mp
    has = mp >= 0
    has[has] = ~points.bad[mp[has]]
    if has.any():
        Xw = points.pos[mp[has]]
        T_cw = inv_T(kf.T_wc)
        f.Xc[has] = Xw @ T_cw[:3, :3].T + T_cw[:3, 3]
    return f


def covisible_within(covis: dict[int, dict[int, int]], kf_id: int, hops: int) -> set[int]:
    """Keyframes at most ``hops`` edges from kf_id in the covisibility graph (kf_id excluded)."""
    seen, front = {kf_id}, {kf_id}
    for _ in range(max(int(hops), 0)):
        front = {n for k in front for n in covis.get(k, {})} - seen
        seen |= front
    return seen - {kf_id}


class LoopCloser:
    """Keyframe database + loop detection / verification / correction, optionally in its own thread."""

    def __init__(self, vocab: Vocabulary, slam_map, cfg: LoopConfig | None = None, threaded: bool = True,
                 database: KeyframeDatabase | None = None):
        self.cfg = cfg or LoopConfig()
        self.vocab = vocab
        self.map = slam_map
        self.db = database or KeyframeDatabase()
        self.checker = ConsistencyChecker(self.cfg.consistency)
        self.verify_params = self.cfg.verify_params()
        self.graph_params = self.cfg.graph_params()
        self.bows: dict[int, tuple[BowVector, np.ndarray]] = {}
        self.loop_edges: list[tuple[int, int, np.ndarray]] = []  # (candidate, current, T_cand_cur)
        self.events: list[LoopEvent] = []
        self.epoch = 0
        self.last_loop_kf = -(10**9)
        # called as f(kf, epoch) in this thread after each place-recognition loop (System: global BA)
        self.after_correction = None
        self.time_s = 0.0
        self._worker = BackgroundWorker("loop-closing", self._process_items, threaded)

    # ------------------------------------------------------------------------------ interface
    @property
    def n_loops(self) -> int:
        """Loops closed by place recognition."""
        return sum(e.kind == "loop" for e in self.events)

    @property
    def n_joins(self) -> int:
        """Jumps of tracking closed against the previous keyframe (see the module docstring)."""
        return sum(e.kind == "join" for e in self.events)

    @property
    def idle(self) -> bool:
        return self._worker.idle

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the loop-closing thread, if any."""
        return self._worker.error

    def protected_keyframes(self) -> set[int]:
        """Keyframes carrying loop edges: keyframe culling should keep them (ORB-SLAM2 mbNotErase)."""
        return {i for i, _, _ in self.loop_edges} | {j for _, j, _ in self.loop_edges}

    def bow_of(self, kf) -> tuple[BowVector, np.ndarray]:
        """(BoW vector, direct-index node per keypoint) of a keyframe, cached."""
        r = self.bows.get(kf.id)
        if r is None:
            r = self.vocab.transform(kf.desc)
            self.bows[kf.id] = r
        return r

    def insert(self, kf) -> None:
        """Queue a new keyframe (call after local mapping has processed it); inline without a thread."""
        self._worker.put(kf)

    def erase(self, kf_id: int) -> None:
        """A keyframe was culled: drop it from the database."""
        with self.db.lock:
            self.db.erase(kf_id)

    def finish(self, timeout: float = 120.0) -> None:
        """Process the queued keyframes, then stop the thread."""
        self._worker.join(timeout)

    def abort(self) -> None:
        """Stop after the keyframe being processed (its correction and global BA finish first)."""
        self._worker.abort()

    def _process_items(self, kfs: list) -> None:
        for kf in kfs:
            self.process(kf)

    # ------------------------------------------------------------------------------ per keyframe
    def process(self, kf) -> LoopEvent | None:
        """Detect, verify and correct a loop for keyframe kf; always adds kf to the database."""
        t0 = time.perf_counter()
        try:
            return self._process(kf)
        finally:
            self.time_s += time.perf_counter() - t0

    def _process(self, kf) -> LoopEvent | None:
        cfg = self.cfg
        bow, nodes = self.bow_of(kf)
        with self.map.lock:
            if kf.bad:
                return None
            covis = {k.id: dict(k.covis) for k in self.map.keyframes.values() if not k.bad}
            n_kfs = len(covis)
            # same-segment keyframes created within min_loop_age keyframes are not places revisited
            kfs = self.map.keyframes
            recent = {k for k in range(max(kf.id - cfg.min_loop_age + 1, 0), kf.id)
                      if k in kfs and kfs[k].segment == kf.segment}
        if cfg.loop_closing and cfg.jump_check:
            ev = self._jump_check(kf, nodes)
            if ev is not None:
                with self.db.lock:
                    self.db.add(kf.id, bow)
                return ev
        with self.db.lock:
            skip = (not cfg.loop_closing or n_kfs < cfg.min_keyframes
                    or kf.id < self.last_loop_kf + cfg.min_gap_after_loop)
            if skip:
                self.db.add(kf.id, bow)
                return None
            min_score = self.db.min_covisible_score(bow, covisible_within(covis, kf.id, cfg.min_score_hops))
            cands = self.db.detect_loop_candidates(kf.id, bow, covis, min_score, cfg.covis_neighbors,
                                                   cfg.common_ratio, cfg.retain_ratio)
            cands = [c for c in cands if c.kf_id not in recent]
            self.db.add(kf.id, bow)
        accepted = self.checker.update([c.kf_id for c in cands], covis)
        if not accepted:
            return None
        score = {c.kf_id: c.score for c in cands}
        for cid in sorted(accepted, key=lambda c: -score.get(c, 0.0)):
            with self.map.lock:
                cand = self.map.keyframes.get(cid)
                if cand is None or cand.bad or kf.bad:
                    continue
                fc = keyframe_features(kf, self.map.points, nodes)
                fk = keyframe_features(cand, self.map.points, self.bow_of(cand)[1])
                size = (kf.camera.width, kf.camera.height)
                K = kf.camera.K
            res = verify_loop(fc, fk, K, size, self.verify_params)
            if res.ok and self._plausible(kf, cand, res):
                ev = self.correct(kf, cand, res)
                if ev is not None:
                    self.checker.reset()
                    if self.after_correction is not None:
                        self.after_correction(kf, self.epoch)
                    return ev
        return None

    def _plausible(self, kf, cand, res: VerifyResult) -> bool:
        """Within one map segment, the loop's correction (measured minus estimated position of kf in
        cand's frame) must stay below max_drift x the keyframe path between them: drift accumulates
        along the path, so a larger correction is an alias or a degenerate two-view geometry (measured
        on KITTI 07 with inline mapping: frames 73 and 123, 38 m apart, seen as 0.07 map units apart
        by the epipolar verification, a correction of 1.04 x the path). Other segments: no estimate."""
        if self.cfg.max_drift <= 0 or kf.segment != cand.segment:
            return True
        m = self.map
        with m.lock:
            ids = sorted(k for k, o in m.keyframes.items()
                         if cand.id <= k <= kf.id and not o.bad and o.segment == kf.segment)
            P = np.array([m.keyframes[k].T_wc[:3, 3] for k in ids])
            T_est = inv_T(cand.T_wc) @ kf.T_wc
        path = float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum()) if len(P) > 1 else 0.0
        return float(np.linalg.norm(res.T_cand_cur[:3, 3] - T_est[:3, 3])) <= self.cfg.max_drift * path

    def _jump_check(self, kf, nodes) -> LoopEvent | None:
        """Verify kf against its predecessor when they share no map point; correct the predecessor's
        side (its neighbourhood, or its whole segment) onto kf if the measured relative pose disagrees
        with the estimate by more than jump_min_deg / jump_min_rel x kf's median depth."""
        cfg = self.cfg
        m = self.map
        with m.lock:
            if kf.bad:
                return None
            before = [k for k, o in m.keyframes.items() if k < kf.id and not o.bad]
            if not before:
                return None
            prev = m.keyframes[max(before)]
            if prev.id in kf.covis or kf.id in prev.covis:
                return None
            fp = keyframe_features(prev, m.points, self.bow_of(prev)[1])
            fk = keyframe_features(kf, m.points, nodes)
            T_est = inv_T(kf.T_wc) @ prev.T_wc
            size = (kf.camera.width, kf.camera.height)
            K = kf.camera.K
        res = verify_loop(fp, fk, K, size, self.verify_params)
        if not res.ok:
            return None
        D = inv_T(T_est) @ res.T_cand_cur
        ang = np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0)))
        z = fk.Xc[np.isfinite(fk.Xc[:, 2]), 2]
        depth = float(np.median(z)) if len(z) else 1.0
        if ang < cfg.jump_min_deg and np.linalg.norm(D[:3, 3]) < cfg.jump_min_rel * depth:
            return None  # consistent already: nothing to correct
        last = self.last_loop_kf
        ev = self.correct(prev, kf, res, kind="join")
        self.last_loop_kf = last  # a join does not hold back place-recognition loops
        return ev

    # ------------------------------------------------------------------------------ correction
    def correct(self, kf, cand, res: VerifyResult, kind: str = "loop") -> LoopEvent | None:
        """Close the loop kf -> cand with T_cand_cur from verification (ORB-SLAM2 CorrectLoop, SE(3)).

        1. the current keyframe's neighbourhood M (its whole segment when the loop joins two
           segments) and the points it sees are moved by the loop transform;
        2. duplicated points are fused (the candidate's points stay);
        3. the essential graph + the new loop connections (M <-> the keyframes its fused points now
           link it to) are optimised with the candidate fixed;
        4. every point follows its reference keyframe from the pose it was consistent with.
        Returns None when kf or cand was culled meanwhile."""
        t0 = time.perf_counter()
        m = self.map
        pts = m.points
        with m.update_lock, m.lock:
            if kf.bad or cand.bad:
                return None
            all_ids = list(m.keyframes)
            good = {k: o for k, o in m.keyframes.items() if not o.bad}
            old = {k: o.T_wc.copy() for k, o in good.items()}
            T_corr = loop_correction(old[kf.id], old[cand.id], res.T_cand_cur)
            merged = kf.segment != cand.segment
            if merged:
                seg_new = kf.segment
                M = {k for k, o in good.items() if o.segment == seg_new}
                for k in M:
                    good[k].segment = cand.segment
            else:
                M = {kf.id} | {k for k in kf.covis if k in good}
            prev_links = {k: set(good[k].covis) for k in M}
            # 1. move M and the points it sees (or created); remember which keyframe each point follows
            pid = pts.good_ids()
            ref = pts.first_kf[pid].copy()
            in_M = np.isin(ref, np.fromiter(M, np.int64, len(M)))
            seen_by = np.full(len(pid), -1, np.int64)
            pos_of = {int(p): i for i, p in enumerate(pid.tolist())}
            for k in M:
                o = good[k]
                ids = o.mp[o.mp >= 0]
                rows = [pos_of[p] for p in ids.tolist() if p in pos_of]
                seen_by[rows] = k
            move = in_M | (seen_by >= 0)
            ref[~in_M & move] = seen_by[~in_M & move]
            P = pts.pos[pid[move]]
            pts.pos[pid[move]] = P @ T_corr[:3, :3].T + T_corr[:3, 3]
            init = {k: (T_corr @ T if k in M else T) for k, T in old.items()}
            for k in M:
                good[k].T_wc = init[k]
            # 2. fuse the loop's duplicated points into the candidate's
            touched = {kf.id, cand.id}
            if self.cfg.fuse_points:
                for i, j in zip(res.idx_cur.tolist(), res.idx_cand.tolist()):
                    pc, pk = int(kf.mp[i]), int(cand.mp[j])
                    if pk < 0 or pts.bad[pk]:
                        continue
                    if pc >= 0 and not pts.bad[pc]:
                        touched |= m.replace_point(pc, pk)
                    elif kf.id not in pts.obs[pk]:
                        kf.mp[i] = pk
                        pts.obs[pk][kf.id] = i
                for k in touched:
                    o = m.keyframes.get(k)
                    if o is not None and not o.bad:
                        m.update_connections(o)
            # 3. pose graph over the (merged) segment
            seg = cand.segment
            ids = [k for k, o in good.items() if o.segment == seg and not o.bad]
            parents = {k: good[k].parent for k in ids}
            covis = {k: dict(good[k].covis) for k in ids}
            self.loop_edges.append((cand.id, kf.id, res.T_cand_cur.copy()))
            loop_conn = []
            for k in M:
                for n in set(good[k].covis) - prev_links.get(k, set()) - M:
                    if n in init:
                        loop_conn.append((k, n, inv_T(init[k]) @ init[n]))
            edges = essential_graph_edges({k: old[k] for k in ids}, parents, covis,
                                          list(self.loop_edges) + loop_conn, self.graph_params.min_covis)
            pg = optimize_pose_graph({k: init[k] for k in ids}, edges, [cand.id], self.graph_params)
            # 4. points follow their reference keyframes (culled references through their parents)
            cons_all = {k: m.kf_pose(k) for k in all_ids}
            for k in ids:
                good[k].T_wc = pg.poses[k]
            new_all = {k: m.kf_pose(k) for k in all_ids}
            alive = ~pts.bad[pid]
            pts.pos[pid[alive]] = correct_points(pts.pos[pid[alive]], ref[alive], cons_all, new_all)
            self.epoch += 1
            self.last_loop_kf = kf.id
        ev = LoopEvent(kf.id, cand.id, res.T_cand_cur, res.n_inliers, merged, pg.error_before, pg.error_after,
                       len(ids), time.perf_counter() - t0, kind)
        self.events.append(ev)
        return ev


class Relocalizer:
    """Relocalisation of lost frames against the keyframe database of a LoopCloser (shared)."""

    def __init__(self, closer: LoopCloser, cfg: LoopConfig | None = None):
        self.closer = closer
        self.params = (cfg or closer.cfg).reloc_params()
        self.n_success = 0
        self.n_tries = 0

    def _kf_data(self, kf_id: int) -> RelocKeyframe | None:
        m = self.closer.map
        with m.lock:
            kf = m.keyframes.get(kf_id)
            if kf is None or kf.bad:
                return None
            pts = m.points
            Xw = np.full((len(kf.desc), 3), np.nan)
            has = kf.mp >= 0
            has[has] = ~pts.bad[kf.mp[has]]
            Xw[has] = pts.pos[kf.mp[has]]
            pids = np.where(has, kf.mp, -1)
            # local map points of the best covisibles for the guided search
            nb = [m.keyframes[k] for k in kf.best_covisibles(10) if not m.keyframes[k].bad]
            ids = pts.distinct_ids([o.mp for o in nb])
            ids = ids[~pts.bad[ids]]
            ids = ids[~np.isin(ids, kf.mp)]
            local_X, local_d = pts.pos[ids].copy(), pts.desc[ids].copy()
        return RelocKeyframe(kf_id, kf.desc, Xw, self.closer.bow_of(kf)[1], local_X, local_d, pids, ids)

    def relocalize(self, desc: np.ndarray, uv: np.ndarray, K: np.ndarray, image_size: tuple[int, int],
                   refine=None) -> RelocResult | None:
        """T_wc of a lost frame (RelocResult.T_wc) or None. refine: optional (T_cw, Xw, kp_idx) ->
        (T_cw, inlier mask) robust pose optimiser (e.g. the tracker's motion-only BA)."""
        self.n_tries += 1
        bow, nodes = self.closer.vocab.transform(desc)
        m = self.closer.map
        with m.lock:
            covis = {k.id: dict(k.covis) for k in m.keyframes.values() if not k.bad}
        r = relocalize(desc, uv, K, image_size, bow, self.closer.db, self._kf_data, covis, nodes, self.params,
                       refine)
        if r is not None:
            self.n_success += 1
        return r
