"""Local mapping (ORB-SLAM2 LocalMapping): per new keyframe, update the points' viewing data and the
covisibility graph, cull recent map points, triangulate new points with its covisible keyframes, run local
BA over the covisible window, cull redundant keyframes.

It runs in its own thread. GTSAM holds Python's GIL while it optimises, so by default the local BA
itself is solved in a worker process (``ba_process``): the thread snapshots the window under the map
lock, waits for the process (the GIL is free meanwhile, tracking goes on), then writes the result
back under the lock. When several keyframes are queued, they are all processed and one BA runs.
"""

from __future__ import annotations

import time

import numpy as np

from ..background import BackgroundWorker
from ..camera.camera import StereoCamera
from ..features import hamming, unique_best
from ..geometry.transforms import inv_T, make_T, umeyama
from ..geometry.triangulation import epipolar_distances, fundamental, triangulate
from .config import SlamConfig
from .frame import image_colors
from .keyframe import KeyFrame
from .loop.pose_graph import correct_points
from .map import Map
from .matcher import KeypointGrid, MatchQuery, search_by_projection
from .optimizer import BAProblem, BAResult, local_bundle_adjustment


class LocalMapping:
    """Keyframe queue + worker. Use insert(kf); idle / queue_len for the keyframe decision; finish()."""

    def __init__(self, cfg: SlamConfig, slam_map: Map, K: StereoCamera, threaded: bool | None = None,
                 ba_process=None):
        self.cfg = cfg
        self.map = slam_map
        self.K = K
        self.threaded = cfg.local_mapping_thread if threaded is None else threaded
        self.inv_sigma2 = 1.0 / (cfg.scale_factor ** (2 * np.arange(cfg.n_levels)))
        self.ba_process = ba_process  # the BA worker process (System owns it and sets None once closed), or None: solved here
        self._recent: list[int] = []  # recently created map points under test
        self.ba_time_s = 0.0
        self.global_ba_s = 0.0
        self.n_ba = 0
        self.n_global_ba = 0
        self.n_kf_culled = 0
        self.n_pt_culled = 0
        self.n_triangulated = 0
        self.closer = None  # loop closer (LoopCloser): gets processed keyframes, is told about culled ones
        # queued keyframes are processed together, with one BA
        self._worker = BackgroundWorker("local-mapping", self._process_batch, self.threaded and cfg.local_mapping,
                                   batch=True)

    # ---------------------------------------------------------------------------------- interface
    @property
    def idle(self) -> bool:
        return self._worker.idle

    @property
    def queue_len(self) -> int:
        return self._worker.queue_len

    @property
    def error(self) -> BaseException | None:
        """The exception that stopped the local-mapping thread, if any."""
        return self._worker.error

    def insert(self, kf: KeyFrame) -> None:
        if not self.cfg.local_mapping:
            if self.closer is not None:
                self.closer.insert(kf)
            return
        self._worker.put(kf)

    def finish(self, timeout: float = 120.0) -> None:
        """Process what is queued, then stop the thread (the BA process stays for the global BA)."""
        self._worker.join(timeout)

    def abort(self) -> None:
        """Stop after the keyframes being processed (Ctrl-C): the queue is dropped."""
        self._worker.abort()

    # ---------------------------------------------------------------------------------- worker

    def _process_batch(self, kfs: list[KeyFrame]) -> None:
        for kf in kfs:
            with self.map.lock:
                self._process_keyframe(kf)
                self._cull_points(kf)
                if self.cfg.triangulate_neighbors > 0 and not kf.bad:
                    self._create_new_points(kf)
                if self.cfg.fuse_neighbors > 0 and not kf.bad:
                    self._search_in_neighbors(kf)
        last = kfs[-1]
        if not last.bad:
            t0 = time.perf_counter()
            self._local_ba(last)
            self.ba_time_s += time.perf_counter() - t0
            if self.cfg.cull_kf:
                with self.map.lock:
                    self._cull_keyframes(last)
        if self.closer is not None:
            for kf in kfs:
                if not kf.bad:
                    self.closer.insert(kf)

    def _process_keyframe(self, kf: KeyFrame) -> None:
        """Update normals of the keyframe's points (running mean of viewing directions) and its links."""
        pts = self.map.points
        idx = np.flatnonzero(kf.mp >= 0)
        ids = kf.mp[idx]
        good = ~pts.bad[ids]
        idx, ids = idx[good], ids[good]
        old = pts.first_kf[ids] != kf.id
        idx, ids = idx[old], ids[old]
        if len(ids):
            d = pts.pos[ids] - kf.center
            dn = d / np.maximum(np.linalg.norm(d, axis=1), 1e-12)[:, None]
            nobs = np.array([len(pts.obs[p]) for p in ids.tolist()], dtype=np.float64)
            nrm = pts.normal[ids] * np.maximum(nobs - 1, 1)[:, None] + dn
            pts.normal[ids] = nrm / np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)[:, None]
        new = kf.mp[(kf.mp >= 0)]
        self._recent.extend(new[pts.first_kf[new] == kf.id].tolist())
        self.map.update_connections(kf)

    def _cull_points(self, kf: KeyFrame) -> None:
        """ORB-SLAM2 MapPointCulling over the recently created points."""
        cfg = self.cfg
        pts = self.map.points
        if not self._recent:
            return
        r = np.asarray(self._recent, dtype=np.int64)
        r = r[~pts.bad[r]]
        if len(r) == 0:
            self._recent = []
            return
        age = kf.id - pts.first_kf[r]
        nobs = np.array([len(pts.obs[p]) for p in r.tolist()])
        bad = (pts.found_ratio(r) < cfg.cull_found_ratio) | ((age >= cfg.cull_test_kfs - 1) & (nobs < cfg.cull_min_obs))
        for p in r[bad].tolist():
            self.map.cull_point(p)
        self.n_pt_culled += int(bad.sum())
        keep = ~bad & (age < cfg.cull_test_kfs)
        self._recent = r[keep].tolist()

    def _create_new_points(self, kf: KeyFrame) -> int:
        """ORB-SLAM2 CreateNewMapPoints: match kf's keypoints without a map point (far or without depth: its
        close depths made points when it was created) to those of its best covisible keyframes along the
        epipolar lines, and triangulate the pairs with enough parallax that reproject within chi^2 in both
        views at consistent scales. A neighbour too close for its scene (baseline / median depth below
        triangulate_baseline_ratio) is skipped: rotation gives no depth. Returns the number of new points."""
        cfg = self.cfg
        m = self.map
        K = kf.camera.K
        n_new = 0
        for k2 in kf.best_covisibles(cfg.triangulate_neighbors):
            kf2 = m.keyframes[k2]
            if kf2.bad:
                continue
            med = self._median_depth(kf2)
            if not med > 0 or np.linalg.norm(kf.center - kf2.center) < cfg.triangulate_baseline_ratio * med:
                continue
            f1, f2 = self._free_keypoints(kf), self._free_keypoints(kf2)
            if len(f1) == 0:
                break
            if len(f2) == 0:
                continue
            i1, i2 = self._epipolar_matches(kf, kf2, f1, f2, K)
            if len(i1):
                n_new += self._add_triangulated(kf, kf2, i1, i2, K)
        self.n_triangulated += n_new
        return n_new

    def _free_keypoints(self, kf: KeyFrame) -> np.ndarray:
        """Indices of kf's keypoints without a good map point."""
        mp = kf.mp
        free = mp < 0
        has = ~free
        free[has] = self.map.points.bad[mp[has]]
        return np.flatnonzero(free)

    def _median_depth(self, kf: KeyFrame) -> float:
        """Median z (map units) of kf's good map points in its camera (ORB-SLAM2 ComputeSceneMedianDepth)."""
        pts = self.map.points
        ids = kf.mp[kf.mp >= 0]
        ids = ids[~pts.bad[ids]]
        if len(ids) == 0:
            return 0.0
        T_cw = kf.T_cw
        return float(np.median(pts.pos[ids] @ T_cw[2, :3] + T_cw[2, 3]))

    def _epipolar_matches(self, kf1: KeyFrame, kf2: KeyFrame, f1: np.ndarray, f2: np.ndarray, K: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
        """ORB-SLAM2 SearchForTriangulation without BoW: for each free keypoint f1 of kf1, the closest
        descriptor (<= match_th_low) among the free keypoints f2 of kf2 within the chi2_epipolar band of
        its epipolar line and away from the epipole; one match per keypoint of kf2. Returns (i1, i2)."""
        cfg = self.cfg
        E = epipolar_distances(fundamental(kf1.T_wc, kf2.T_wc, K), kf1.uv[f1], kf2.uv[f2])
        ok = E * E < cfg.chi2_epipolar / self.inv_sigma2[kf2.octave[f2]][None, :]
        # keypoints near the epipole (the projection of kf1's centre) would be triangulated along their own ray
        c1 = kf2.T_cw[:3, :3] @ kf1.center + kf2.T_cw[:3, 3]
        if c1[2] > 1e-9:
            e = K[:2, :2] @ (c1[:2] / c1[2]) + K[:2, 2]
            # ORB-SLAM2: squared distance below 100 x the level's scale (10 px at level 0)
            dx = kf2.uv[f2] - e
            near = (dx * dx).sum(1) < 100.0 * cfg.scale_factor ** kf2.octave[f2]
            ok[:, near] = False
        a, b = np.nonzero(ok)
        d = hamming(kf1.desc[f1[a]], kf2.desc[f2[b]])
        keep = d <= cfg.match_th_low
        a, b, d = a[keep], b[keep], d[keep]
        if len(a) == 0:
            return a, a
        o = np.lexsort((b, d, a))  # per keypoint of kf1 its closest candidate first
        a, b, d = a[o], b[o], d[o]
        first = np.r_[True, a[1:] != a[:-1]]
        ia, ib, _ = unique_best(f1[a[first]], f2[b[first]], d[first])
        return ia, ib

    def _add_triangulated(self, kf1: KeyFrame, kf2: KeyFrame, i1: np.ndarray, i2: np.ndarray, K: np.ndarray
                          ) -> int:
        """Triangulate matches (i1 in kf1, i2 in kf2); keep points in front of both with parallax above
        triangulate_min_parallax_deg, reprojection within chi2_mono in both and distance ratio consistent with
        the pyramid levels (ORB-SLAM2); add them as map points seen by both keyframes."""
        cfg = self.cfg
        pts = self.map.points
        X = triangulate(kf1.T_wc, kf2.T_wc, K, kf1.uv[i1], kf2.uv[i2])
        ok = np.isfinite(X).all(1)
        r1, r2 = X - kf1.center, X - kf2.center
        d1, d2 = np.linalg.norm(r1, axis=1), np.linalg.norm(r2, axis=1)
        cos_par = (r1 * r2).sum(1) / np.maximum(d1 * d2, 1e-300)
        ok &= cos_par < np.cos(np.radians(cfg.triangulate_min_parallax_deg))
        for kf_, idx in ((kf1, i1), (kf2, i2)):
            T = kf_.T_cw
            Xc = X @ T[:3, :3].T + T[:3, 3]
            uv, z = self.K.project(Xc, 1e-12, front=True)
            du = uv[:, 0] - kf_.uv[idx, 0]
            dv = uv[:, 1] - kf_.uv[idx, 1]
            ok &= (z > 0) & ((du * du + dv * dv) * self.inv_sigma2[kf_.octave[idx]] < cfg.chi2_mono)
        ratio_factor = cfg.triangulate_scale_ratio * cfg.scale_factor
        ratio_dist = d1 / np.maximum(d2, 1e-300)
        ratio_oct = cfg.scale_factor ** (kf1.octave[i1] - kf2.octave[i2]).astype(np.float64)
        ok &= (ratio_dist * ratio_factor >= ratio_oct) & (ratio_dist <= ratio_oct * ratio_factor)
        if not ok.any():
            return 0
        i1, i2, X, r1, d1, r2, d2 = i1[ok], i2[ok], X[ok], r1[ok], d1[ok], r2[ok], d2[ok]
        nrm = r1 / d1[:, None] + r2 / d2[:, None]
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)[:, None]
        color = None if kf1.image is None else image_colors(kf1.image, kf1.uv[i1])
        ids = pts.add(X, kf1.desc[i1], nrm, d1, kf1.octave[i1], cfg.scale_factor, cfg.n_levels, kf1.id, color)
        kf1.mp[i1] = ids
        kf2.mp[i2] = ids
        for p, a, b in zip(ids.tolist(), i1.tolist(), i2.tolist()):
            pts.obs[p][kf1.id] = a
            pts.obs[p][kf2.id] = b
        self._recent.extend(ids.tolist())
        return len(ids)

    def _fuse(self, kf: KeyFrame, ids: np.ndarray) -> int:
        """Project map points ids into kf; matched keypoints get the point (free) or are fused with it
        (ORB-SLAM2 ORBmatcher::Fuse). Returns the number of new associations."""
        cfg = self.cfg
        m = self.map
        pts = m.points
        ids = ids[~pts.bad[ids]]
        ids = ids[~np.isin(ids, kf.mp)]
        if len(ids) == 0:
            return 0
        T_cw = kf.T_cw
        P = pts.pos[ids]
        Xc = P @ T_cw[:3, :3].T + T_cw[:3, 3]
        uv, ur, z = self.K.project_stereo(Xc, 1e-9, front=True)
        u, v = uv[:, 0], uv[:, 1]
        w, h = kf.camera.width, kf.camera.height
        PO = P - kf.center
        dist = np.linalg.norm(PO, axis=1)
        ok = (z > 1e-9) & (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1)
        ok &= (dist >= 0.8 * pts.dmin[ids]) & (dist <= 1.2 * pts.dmax[ids])
        ok &= (PO * pts.normal[ids]).sum(1) >= cfg.view_cos_min * dist
        if not ok.any():
            return 0
        ids, uv, ur, dist = ids[ok], uv[ok], ur[ok], dist[ok]
        lvl = pts.predict_level(ids, dist, cfg.scale_factor, cfg.n_levels)
        scales = cfg.scale_factor ** lvl.astype(np.float64)
        q = MatchQuery(uv, ur, pts.desc[ids], cfg.fuse_radius * scales,
                       lvl - 1, lvl + 1)
        if getattr(kf, "_grid", None) is None:
            kf._grid = KeypointGrid(kf.uv, octave=kf.octave)
        qi, ki, _ = search_by_projection(q, kf._grid, kf.octave, kf.desc, kf.ur, np.ones(len(kf.uv), bool),
                                         cfg.match_th_low, None)
        n_new = 0
        for p, i in zip(ids[qi].tolist(), ki.tolist()):
            if pts.bad[p] or kf.id in pts.obs[p]:
                continue
            cur = int(kf.mp[i])
            if cur >= 0 and not pts.bad[cur]:
                if len(pts.obs[cur]) > len(pts.obs[p]):
                    m.replace_point(p, cur)
                else:
                    m.replace_point(cur, p)
            else:
                kf.mp[i] = p
                pts.obs[p][kf.id] = i
                n_new += 1
        return n_new

    def _search_in_neighbors(self, kf: KeyFrame) -> None:
        """Fuse kf's points with its covisible keyframes' points, both ways (ORB-SLAM2 SearchInNeighbors)."""
        m = self.map
        nbrs = [m.keyframes[k] for k in kf.best_covisibles(self.cfg.fuse_neighbors) if not m.keyframes[k].bad]
        if not nbrs:
            return
        self._fuse(kf, m.points.distinct_ids([n.mp for n in nbrs]))
        own = kf.mp[kf.mp >= 0]
        for n in nbrs:
            self._fuse(n, own)
        m.update_connections(kf)

    def _snapshot(self, kf: KeyFrame, window: list[int] | None = None, max_points: int | None = None
                  ) -> tuple[BAProblem, list[int], np.ndarray, list[tuple[int, int]]] | None:
        """BA problem over kf and its best covisibles (or the keyframes ``window``); keyframes outside
        that see its points are fixed, and so is keyframe 0. Call under the map lock."""
        cfg = self.cfg
        m = self.map
        pts = m.points
        if window is None:
            local = [kf.id] + [k for k in kf.best_covisibles(cfg.ba_window - 1) if not m.keyframes[k].bad]
        else:
            local = [k for k in window if not m.keyframes[k].bad]
        max_points = cfg.ba_max_points if max_points is None else max_points
        if len(local) < 2 and kf.id == 0:
            return None
        ids = pts.distinct_ids([m.keyframes[k].mp for k in local])
        ids = ids[~pts.bad[ids]]
        if len(ids) == 0:
            return None
        if len(ids) > max_points:
            nobs = np.array([len(pts.obs[p]) for p in ids.tolist()])
            ids = ids[np.argsort(-nobs, kind="stable")[: max_points]]
        local_set = set(local)
        kf_rows: dict[int, int] = {k: i for i, k in enumerate(local)}
        fixed_kfs: list[int] = []
        o_kf, o_pt, o_idx = [], [], []
        for j, p in enumerate(ids.tolist()):
            for k, i in pts.obs[p].items():
                if k not in kf_rows:
                    if m.keyframes[k].bad:
                        continue
                    kf_rows[k] = len(kf_rows)
                    fixed_kfs.append(k)
                o_kf.append(kf_rows[k]); o_pt.append(j); o_idx.append(i)
        if not o_kf:
            return None
        order = list(kf_rows)
        kfs = [m.keyframes[k] for k in order]
        o_kf = np.asarray(o_kf); o_pt = np.asarray(o_pt); o_idx = np.asarray(o_idx)
        uv = np.empty((len(o_kf), 2)); ur = np.empty(len(o_kf)); lvl = np.empty(len(o_kf), np.int64)
        for r, k in enumerate(kfs):
            s = o_kf == r
            uv[s] = k.uv[o_idx[s]]; ur[s] = k.ur[o_idx[s]]; lvl[s] = k.octave[o_idx[s]]
        # points need a stereo observation or two observations to be determined
        n_o = np.bincount(o_pt, minlength=len(ids))
        n_s = np.bincount(o_pt, weights=np.isfinite(ur).astype(float), minlength=len(ids))
        ok_pt = (n_s >= 1) | (n_o >= 2)
        keep = ok_pt[o_pt]
        remap = -np.ones(len(ids), np.int64)
        remap[ok_pt] = np.arange(ok_pt.sum())
        fixed = np.array([k not in local_set for k in order])
        # the first keyframe of the map is held fixed (gauge)
        for r, k in enumerate(order):
            if k == 0:
                fixed[r] = True
        if fixed.sum() == 0:
            # no outer keyframe: fix the oldest local one (gauge freedom)
            fixed[int(np.argmin(order))] = True
        prob = BAProblem(
            K=self.K, poses=np.stack([k.T_wc for k in kfs]), fixed=fixed, points=pts.pos[ids[ok_pt]].copy(),
            obs_kf=o_kf[keep], obs_pt=remap[o_pt[keep]], obs_uv=uv[keep], obs_ur=ur[keep],
            obs_inv_sigma2=self.inv_sigma2[lvl[keep]], chi2_mono=cfg.chi2_mono, chi2_stereo=cfg.chi2_stereo,
            iterations=cfg.ba_iterations, depth_sigma=cfg.ba_depth_sigma,
        )
        obs_keys = list(zip(np.asarray(order)[o_kf[keep]].tolist(), o_idx[keep].tolist()))
        return prob, order, ids[ok_pt], obs_keys

    def _local_ba(self, kf: KeyFrame) -> None:
        with self.map.lock:
            snap = self._snapshot(kf)
            epoch = self.closer.epoch if self.closer is not None else 0
            n_gba = self.n_global_ba
        if snap is not None:
            self._solve_and_apply(snap, epoch, n_global_ba=n_gba)

    def global_ba(self, kf: KeyFrame, epoch: int) -> bool:
        """BA over every keyframe of kf's map segment (ORB-SLAM2 runs it after a loop correction: the
        pose graph only spreads the loop error, BA re-fits the map to its observations). Keyframe 0
        (or the keyframes of other segments seeing the points) hold the gauge; up to
        global_ba_max_points points. Blocking (call from the loop-closing thread); applied only if no
        other loop was corrected meanwhile (``epoch``). Returns whether it was applied."""
        with self.map.lock:
            if kf.bad:
                return False
            window = sorted(k for k, o in self.map.keyframes.items() if not o.bad and o.segment == kf.segment)
            snap = self._snapshot(kf, window, self.cfg.global_ba_max_points)
        if snap is None:
            return False
        t0 = time.perf_counter()
        ok = self._solve_and_apply(snap, epoch, propagate_segment=kf.segment)
        self.global_ba_s += time.perf_counter() - t0
        return ok

    def _solve_and_apply(self, snap, epoch: int, propagate_segment: int | None = None,
                         n_global_ba: int | None = None) -> bool:
        """Solve a BA snapshot (in the worker process when there is one) and write poses, points and
        outlier observations back, unless a loop correction happened since ``epoch`` or (a local BA,
        ``n_global_ba`` = the count at its snapshot) a global BA was applied meanwhile: either moved the
        map under it, and its stale poses would tear its window away from the rest.

        propagate_segment (global BA, which runs for seconds while tracking goes on): the keyframes of
        that segment created after the snapshot and the points outside it are moved along
        (_propagate_correction, as ORB-SLAM2 RunGlobalBundleAdjustment); left behind, they are a jump
        in the trajectory where tracking switches to them."""
        prob, order, pt_ids, obs_keys = snap
        pool = self.ba_process
        if pool is not None:
            res: BAResult = pool.solve(prob)
        else:
            res = local_bundle_adjustment(prob)
        self.n_ba += 1
        m = self.map
        pts = m.points
        with m.update_lock, m.lock:
            if self.closer is not None and self.closer.epoch != epoch:
                return False  # a loop was corrected meanwhile: this BA would undo it
            if n_global_ba is not None and n_global_ba != self.n_global_ba:
                return False  # a global BA moved the map meanwhile
            is_global = propagate_segment is not None
            if is_global:  # the state the correction is measured from
                before, P_before = {k: m.kf_pose(k) for k in m.keyframes}, pts.pos[pt_ids].copy()
            for r, k in enumerate(order):
                if not prob.fixed[r] and not m.keyframes[k].bad:
                    m.keyframes[k].T_wc = res.poses[r]
            alive = ~pts.bad[pt_ids]
            pts.pos[pt_ids[alive]] = res.points[alive]
            if is_global:
                self._propagate_correction(before, set(order), pt_ids, P_before, propagate_segment)
                self.n_global_ba += 1
            for o in np.flatnonzero(res.outlier).tolist():
                k, i = obs_keys[o]
                kfo = m.keyframes[k]
                p = pt_ids[prob.obs_pt[o]]
                if kfo.mp[i] == p:
                    m.erase_observation(kfo, i)
        return True

    def _propagate_correction(self, before: dict[int, np.ndarray], solved: set[int], pt_ids: np.ndarray,
                              P_before: np.ndarray, segment: int) -> None:
        """After a BA wrote the poses of ``solved`` and the points pt_ids (``before``: every keyframe's
        pose just before, P_before: those points' positions): each other keyframe of the segment
        (created after the snapshot) moves by the rigid correction of the solved points it sees
        (Umeyama, before -> after; at least cfg.global_ba_follow_points of them), so that it stays
        consistent with the points tracking matches next, else by its spanning-tree parent's
        correction (ORB-SLAM2); in id order, so a parent is placed before its children. The good
        points outside pt_ids then move with their creating keyframe. Call under the map lock."""
        m = self.map
        pts = m.points
        row = {int(p): r for r, p in enumerate(pt_ids.tolist())}
        corr: dict[int, np.ndarray] = {}
        for k in sorted(m.keyframes):
            o = m.keyframes[k]
            if k in solved or o.bad or o.segment != segment:
                continue
            seen = [row[p] for p in o.mp[o.mp >= 0].tolist() if p in row and not pts.bad[p]]
            if len(seen) >= self.cfg.global_ba_follow_points:
                R, t, _ = umeyama(P_before[seen], pts.pos[pt_ids[seen]], with_scale=False)
                C = make_T(R, t)
            elif o.parent is not None and o.parent in m.keyframes:
                p = o.parent
                C = corr[p] if p in corr else m.kf_pose(p) @ inv_T(before[p])
            else:
                continue
            corr[k] = C
            o.T_wc = C @ before[k]
        pid = pts.good_ids()
        pid = pid[~np.isin(pid, pt_ids)]
        if len(pid):
            after = {k: m.kf_pose(k) for k in m.keyframes}
            pts.pos[pid] = correct_points(pts.pos[pid], pts.first_kf[pid], before, after)

    def _cull_keyframes(self, kf: KeyFrame) -> None:
        """ORB-SLAM2 KeyFrameCulling: a covisible keyframe whose close points are >= cull_kf_redundant
        seen by >= cull_kf_observers other keyframes at the same or finer scale is redundant."""
        th_obs = self.cfg.cull_kf_observers
        m = self.map
        pts = m.points
        protected = self.closer.protected_keyframes() if self.closer is not None else set()
        for k in kf.best_covisibles(self.cfg.ba_window):
            other = m.keyframes[k]
            if other.bad or other.id == 0 or k == kf.id or k in protected:
                continue
            idx = np.flatnonzero((other.mp >= 0) & np.isfinite(other.ur))
            if len(idx) == 0:
                continue
            n_red = 0
            n_all = 0
            for i, p in zip(idx.tolist(), other.mp[idx].tolist()):
                if pts.bad[p]:
                    continue
                n_all += 1
                o = pts.obs[p]
                if len(o) <= th_obs:
                    continue
                lvl = other.octave[i]
                n = 0
                for kk, ii in o.items():
                    if kk != k and m.keyframes[kk].octave[ii] <= lvl + 1:
                        n += 1
                        if n >= th_obs:
                            break
                if n >= th_obs:
                    n_red += 1
            if n_all and n_red > self.cfg.cull_kf_redundant * n_all:
                m.cull_keyframe(other)
                self.n_kf_culled += 1
                if self.closer is not None and other.bad:
                    self.closer.erase(other.id)
