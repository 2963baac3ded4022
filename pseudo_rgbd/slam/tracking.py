"""Tracking (ORB-SLAM2 Tracking for RGB-D): predicted pose -> matches from the last frame ->
motion-only BA -> local-map projection -> motion-only BA -> quality test -> keyframe decision.

All per-point work is vectorised; the map lock is held only while gathering snapshots and updating
counters / inserting keyframes, never during matching or optimisation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera.camera import StereoCamera
from ..geometry.transforms import inv_T
from .config import SlamConfig
from .frame import Frame
from .keyframe import KeyFrame
from .map import Map
from .matcher import MatchQuery, search_by_projection
from .optimizer import optimize_pose


@dataclass
class TrackResult:
    """Outcome for one frame: tracked flag, inliers (map points), whether a keyframe was inserted,
    whether a new map segment started on it (reinitialised) or it was relocalised after a tracking loss."""

    tracked: bool
    n_inliers: int
    n_matches_last: int
    new_keyframe: KeyFrame | None
    reinitialised: bool
    relocalized: bool = False
    odometry: bool = False  # tracked on the last frame's map and depth points where the local map had too few


class Tracker:
    """Tracks frames against the map; creates keyframes (and their new points) in this thread."""

    def __init__(self, cfg: SlamConfig, K: StereoCamera, width: int, height: int, slam_map: Map, local_mapping=None,
                 relocalizer=None, reloc_max_frames: int = 10, segment_min_points: int = 0):
        self.cfg = cfg
        self.K = K
        self.w, self.h = width, height
        self.map = slam_map
        self.local_mapping = local_mapping
        self.scales = cfg.scale_factor ** np.arange(cfg.n_levels)
        self.inv_sigma2 = 1.0 / self.scales**2
        self.last: Frame | None = None
        self.ref_kf: KeyFrame | None = None
        self.last_kf_frame = -(10**9)
        self.segment = 0  # map segment new keyframes go into (follows ref_kf.segment after loops / relocalisation)
        self.n_segments = 1
        self._max_segment = 0
        self.relocalizer = relocalizer  # loop.Relocalizer or None (then a new segment starts when lost)
        self.reloc_max_frames = reloc_max_frames
        self.segment_min_points = segment_min_points  # keypoints with depth a new segment needs (else stay lost)
        self.lost = False  # tracking failed; only relocalisation is tried until it succeeds or times out
        self.n_lost = 0  # failed relocalisation attempts since the loss (frames with keypoints with depth)
        self.n_relocalized = 0  # successful relocalisations (pose + local map tracked)
        self.n_alt_predictions = 0  # frames tracked from the second prediction (track's T_wc_alt)
        self.local_kfs: list[KeyFrame] = []
        self.n_frames_lost_since_kf = 0
        # network depth x this = map units; changed by relocalisation when cfg.reloc_depth_rescale (System
        # applies it to each new frame's depth and pose-net translation)
        self.depth_gain = 1.0
        self.depth_spreads: list[float] = []  # each judged frame's depth disagreement with the map (_check_depth)
        self.localize = False  # track against the map without adding to it: no keyframes, no new segments
        self._n_all_inliers, self._all_inliers_T_cw = 0, np.eye(4)  # of the last local-map optimisation
        self.session = 0  # session number given to new keyframes (earlier sessions come from a loaded map)

    # ----------------------------------------------------------------------------------------- helpers
    def _project(self, T_cw: np.ndarray, Xw: np.ndarray):
        Xc = Xw @ T_cw[:3, :3].T + T_cw[:3, 3]
        uv, ur, z = self.K.project_stereo(Xc, 1e-9, front=True)
        u, v = uv[:, 0], uv[:, 1]
        inside = (z > 1e-9) & (u >= 0) & (u <= self.w - 1) & (v >= 0) & (v <= self.h - 1)
        return uv, ur, z, inside

    def _optimize(self, f: Frame, Xw: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Motion-only BA of f over keypoints sel with world points Xw[sel]; returns (T_cw, inlier mask over sel).
        The inverse-depth (uR) term is used only where f.depth_ok, with the sigmas f.ur_sigma."""
        ur = np.where(f.depth_ok[sel], f.ur[sel], np.nan)
        r = optimize_pose(self.K, f.T_cw, Xw[sel], f.uv[sel], ur, self.inv_sigma2[f.octave[sel]],
                          self.cfg.chi2_mono, self.cfg.chi2_stereo, self.cfg.pose_opt_rounds, self.cfg.pose_opt_iters,
                          ur_sigma=None if f.ur_sigma is None else f.ur_sigma[sel])
        return r.T_cw, r.inlier

    @staticmethod
    def _map_and_frame_depth(f: Frame, T_wc: np.ndarray, idx: np.ndarray, Xw: np.ndarray):
        """(z of the world points Xw in camera f at T_wc, f's depth at keypoints idx, both valid) per match."""
        T_cw = inv_T(T_wc)
        z = Xw @ T_cw[2, :3] + T_cw[2, 3]
        d = f.depth_kp[idx]
        return z, d, (d > 0) & (z > 0)

    def _depth_log_ratios(self, f: Frame, T_wc: np.ndarray, idx: np.ndarray, Xw: np.ndarray) -> np.ndarray:
        """log(z of map point / f's depth) at keypoints idx matched to world points Xw, with f at T_wc (NaN where
        either is missing): 0 where the frame's depth agrees with the map."""
        z, d, ok = self._map_and_frame_depth(f, T_wc, idx, Xw)
        return np.where(ok, np.log(np.where(ok, z, 1.0) / np.where(ok, d, 1.0)), np.nan)

    def _check_depth(self, f: Frame, Xw_match: np.ndarray, sel: np.ndarray) -> None:
        """Depth reliability at the current pose (cfg.depth_weight, network depth), from the disagreement of
        log(map / frame depth) over the matches (the robust spread 1.4826 x MAD combined with the median's offset
        from 0, at least depth_noise_min): the inverse-depth (uR) row of each observation gets
        the sigma that a relative depth error of that spread causes, sqrt(1 + (bf/z x spread / level sigma)^2)
        level sigmas (f.ur_sigma), and an observation whose depth is off by more than 3 spreads (and more than
        depth_agree_tol) keeps only its 2D term (f.depth_ok). Fewer than depth_weight_min_points matches with
        depth: unchanged (ORB-SLAM2). The spread is appended to self.depth_spreads (run.json stats)."""
        cfg = self.cfg
        lr = self._depth_log_ratios(f, f.T_wc, sel, Xw_match[sel])
        has = np.isfinite(lr)
        f.depth_ok[:] = True
        f.ur_sigma = None
        if has.sum() < cfg.depth_weight_min_points:
            return
        x = lr[has]
        med = float(np.median(x))
        # disagreement about agreement (0), not about the median: a depth scale off the map is unreliable too
        spread = max(float(np.hypot(1.4826 * np.median(np.abs(x - med)), med)), cfg.depth_noise_min)
        self.depth_spreads.append(spread)
        bad = has & (np.abs(np.where(has, lr, 0.0)) > max(cfg.depth_outlier_spreads * spread,
                                                           np.log1p(cfg.depth_agree_tol)))
        f.depth_ok[sel[bad]] = False
        z = np.where(f.depth_kp > 0, f.depth_kp, 1.0)
        level_sigma = self.scales[f.octave]
        f.ur_sigma = np.sqrt(1.0 + (self.K.bf / z * spread / level_sigma) ** 2)

    def _refine(self, f: Frame):
        """Robust pose refinement for relocalisation: motion-only BA on (T_cw, Xw, keypoint indices), on
        the 2D reprojection only. The frame's predicted depth may disagree with map points made from
        other viewpoints by more than the stereo chi^2 gate allows (measured on 7-Scenes after a
        30-frame freeze: 2-7 of ~23 PnP inliers survived with the depth term, all without it); the
        depth term comes back in the local-map tracking that follows."""
        cfg = self.cfg

        def refine(T_cw: np.ndarray, Xw: np.ndarray, kp: np.ndarray):
            mono = np.full(len(kp), np.nan)  # NaN uR = monocular observation
            r = optimize_pose(self.K, T_cw, Xw, f.uv[kp], mono, self.inv_sigma2[f.octave[kp]], cfg.chi2_mono,
                              cfg.chi2_stereo, cfg.pose_opt_rounds, cfg.pose_opt_iters)
            return r.T_cw, r.inlier

        return refine

    def _relocalize(self, f: Frame) -> int:
        """Try to relocalise f against the keyframe database, then track the local map; returns the
        local-map inliers (0 on failure). On success f.T_wc, f.mp and ref_kf are set."""
        if self.relocalizer is None or len(f) == 0:
            return 0
        cam = f.camera
        r = self.relocalizer.relocalize(f.desc, f.uv, cam.K, (self.w, self.h), refine=self._refine(f))
        if r is None:
            return 0
        with self.map.lock:
            kf = self.map.keyframes.get(r.kf_id)
            if kf is None or kf.bad:
                return 0
            self.ref_kf = kf
        T_keep = f.T_wc.copy()
        f.T_wc = r.T_wc.copy()
        gain = self._map_depth_ratio(f, r.T_wc, r.kp_idx, r.Xw) if self.cfg.reloc_depth_rescale else 1.0
        if gain != 1.0:
            f.rescale_depth(gain)
        f.mp[:] = -1
        Xw_match = np.full((len(f), 3), np.nan)
        f.mp[r.kp_idx] = r.point_ids
        Xw_match[r.kp_idx] = r.Xw
        n_inl = self._track_local_map(f, Xw_match)
        if n_inl < self.cfg.min_inliers:
            f.T_wc = T_keep
            f.mp[:] = -1
            if gain != 1.0:
                f.rescale_depth(1.0 / gain)
            return 0
        self.depth_gain *= gain
        self._last_Xw = Xw_match
        return n_inl

    @staticmethod
    def _map_depth_ratio(f: Frame, T_wc: np.ndarray, kp_idx: np.ndarray, Xw: np.ndarray, min_points: int = 10) -> float:
        """Median of (z of the map point in camera f) / (f's depth) over the keypoints kp_idx matched to world
        points Xw at pose T_wc: the factor that brings f's depth to the map's scale (1 with < min_points)."""
        z, d, ok = Tracker._map_and_frame_depth(f, T_wc, kp_idx, Xw)
        return float(np.median(z[ok] / d[ok])) if ok.sum() >= min_points else 1.0

    # ----------------------------------------------------------------------------------------- init
    def initialise(self, f: Frame, T_wc: np.ndarray) -> KeyFrame:
        """Start a (new) map segment from the frame's depth at pose T_wc (no baseline needed)."""
        f.T_wc = T_wc.copy()
        f.mp[:] = -1
        with self.map.lock:
            kf = self._create_keyframe(f, init=True)
        self.last_kf_frame = f.id
        return kf

    # ----------------------------------------------------------------------------------------- track
    def track(self, f: Frame, T_wc_pred: np.ndarray, T_wc_alt: np.ndarray | None = None) -> TrackResult:
        """Track f from the predicted pose T_wc_pred; T_wc_alt: a second prediction (constant velocity beside the
        pose network), tried when the first loses the frame (cfg.motion_check_cv "lost") or on every frame, the
        pose that keeps more of the last frame's matches winning ("always")."""
        cfg = self.cfg
        if self.ref_kf is None:
            if np.count_nonzero(f.depth_kp > 0) < self.segment_min_points:
                # no map yet and too little depth to start one (a frame without depth, a black frame): wait for
                # the next frame, as ORB-SLAM2's RGB-D initialisation does
                f.T_wc = T_wc_pred.copy()
                f.tracked = False
                return TrackResult(False, 0, 0, None, False)
            kf = self.initialise(f, T_wc_pred)
            f.tracked = True
            self.last = f
            return TrackResult(True, int((f.mp >= 0).sum()), 0, kf, False)

        f.T_wc = T_wc_pred.copy()
        if self.lost:
            return self._track_lost(f, T_wc_pred)
        # 1) the last frame's matches (its map points and temporary points from its depth); with "always", from the
        # prediction whose optimised pose keeps more of them
        Xw_match, n_last, n_inl_last = self._track_last_frame(f, T_wc_pred)
        retry = T_wc_alt is not None and cfg.motion_check_cv == "lost"
        if T_wc_alt is not None and cfg.motion_check_cv == "always":
            keep = f.T_wc.copy(), f.mp.copy()
            Xw_alt, n_alt, n_inl_alt = self._track_last_frame(f, T_wc_alt)
            if n_inl_alt > n_inl_last:
                Xw_match, n_last = Xw_alt, n_alt
                self.n_alt_predictions += 1
            else:
                f.T_wc, f.mp = keep
        # 2) local map
        n_inl = self._track_local_map(f, Xw_match)
        tracked = n_inl >= cfg.min_inliers
        if not tracked and retry:  # "lost": the second prediction before the frame counts as lost
            Xw_alt, n_alt, _ = self._track_last_frame(f, T_wc_alt)
            n_alt_inl = self._track_local_map(f, Xw_alt)
            Xw_match, n_last, n_inl = Xw_alt, n_alt, n_alt_inl  # f's matches are now the second prediction's
            if n_alt_inl >= cfg.min_inliers:
                tracked = True
                self.n_alt_predictions += 1
        odometry = False
        if (not tracked and (self.localize or cfg.odometry_keyframe)
                and self._n_all_inliers >= cfg.min_inliers):
            # the local map has too few points here but the last frame's map and depth points hold the pose: track
            # by them (visual odometry). Localisation mode (ORB-SLAM2's mbVO): go on past the saved map and try to
            # relocalise into it; mapping: the frame becomes a keyframe (below), whose depth refills the map where
            # the network depth was poor, instead of losing reloc_max_frames frames and starting a new segment
            tracked = odometry = True
            f.T_wc = inv_T(self._all_inliers_T_cw)
            if self.localize:
                n_reloc = self._relocalize_odometry(f, Xw_match)
                if n_reloc:
                    odometry, n_inl, Xw_match = False, n_reloc, self._last_Xw
        f.tracked = tracked
        new_kf = None
        reinit = False
        if tracked:
            self._adopt_segment()
            if not self.localize and (odometry or self._need_keyframe(f, n_inl)):
                with self.map.lock:
                    new_kf = self._create_keyframe(f)
                self.last_kf_frame = f.id
        else:
            # lost: relocalise (this frame and the next reloc_max_frames), then start a new segment
            self.last = f
            self._last_Xw = Xw_match
            f.T_wc = T_wc_pred.copy()
            f.mp[:] = -1
            self.lost = True
            self.n_lost = 0
            return self._track_lost(f, T_wc_pred)
        self.last = f
        self._last_Xw = Xw_match
        return TrackResult(tracked, n_inl, n_last, new_kf, reinit, odometry=odometry)

    def _track_last_frame(self, f: Frame, T_wc_pred: np.ndarray) -> tuple[np.ndarray, int, int]:
        """f's matches (any earlier ones dropped) to the last frame from T_wc_pred (the window widened x2 when fewer
        than min_matches_last are found) and its pose optimised on them (kept with last_min_inliers inliers, the
        outliers unmatched). Returns (world point per keypoint, NaN where unmatched; matches; inliers)."""
        cfg = self.cfg
        f.T_wc = T_wc_pred.copy()
        f.mp[:] = -1
        Xw_match = np.full((len(f), 3), np.nan)
        n_last = self._match_last_frame(f, Xw_match, cfg.search_radius_last)
        if n_last < cfg.min_matches_last:
            f.mp[:] = -1
            Xw_match[:] = np.nan
            n_last = self._match_last_frame(f, Xw_match, 2 * cfg.search_radius_last)
        n_inl = 0
        if n_last >= cfg.last_min_optimize:
            sel = np.flatnonzero(np.isfinite(Xw_match[:, 0]))
            if cfg.depth_weight:
                self._check_depth(f, Xw_match, sel)
            T_cw, inl = self._optimize(f, Xw_match, sel)
            if inl.sum() >= cfg.last_min_inliers:
                n_inl = int(inl.sum())
                f.T_wc = inv_T(T_cw)
                out = sel[~inl]
                f.mp[out] = -1
                Xw_match[out] = np.nan
        return Xw_match, n_last, n_inl

    def _relocalize_odometry(self, f: Frame, Xw_match: np.ndarray) -> int:
        """A frame tracked by odometry in localisation mode: relocalise it against the saved map too (ORB-SLAM2
        does with mbVO: the odometry's local map is only around the last reference keyframe, so the map's other
        places are found again by place recognition). Returns the local-map inliers (0: the frame keeps its odometry
        pose and matches)."""
        T_vo, mp_vo = f.T_wc.copy(), f.mp.copy()
        n = self._relocalize(f)
        if n > 0:
            self.n_relocalized += 1
            return n
        f.T_wc, f.mp = T_vo, mp_vo
        self._last_Xw = Xw_match
        return 0

    def _adopt_segment(self) -> None:
        """Keyframes go into the segment of the map being tracked (changes after a loop merged two
        segments or after relocalising into another one)."""
        ref = self.ref_kf
        if ref is not None and not ref.bad:
            self.segment = ref.segment

    def _track_lost(self, f: Frame, T_wc_pred: np.ndarray) -> TrackResult:
        """A frame while tracking is lost: relocalisation only. Frames with segment_min_points keypoints
        with depth count as attempts (a black frame neither counts nor starts a segment); after
        reloc_max_frames failed attempts a new map segment (fresh id) starts at the predicted pose so the
        run goes on (never in localisation mode: it keeps trying, the frames are lost)."""
        n_inl = self._relocalize(f)
        if n_inl > 0:
            self.n_relocalized += 1
            self.lost = False
            self.n_lost = 0
            f.tracked = True
            self._adopt_segment()
            self.last = f
            return TrackResult(True, n_inl, 0, None, False, relocalized=True)
        f.tracked = False
        usable = np.count_nonzero(f.depth_kp > 0) >= self.segment_min_points
        self.n_lost += int(usable)  # a black or blank frame is no relocalisation attempt
        if usable and not self.localize and (self.relocalizer is None or self.n_lost > self.reloc_max_frames):
            self._max_segment = max([self._max_segment, self.segment]
                                    + [k.segment for k in list(self.map.keyframes.values())])
            self.segment = self._max_segment + 1
            self._max_segment = self.segment
            self.n_segments += 1
            self.lost = False
            self.n_lost = 0
            new_kf = self.initialise(f, T_wc_pred)
            self.last = f
            return TrackResult(False, 0, 0, new_kf, True)
        self.last = f
        return TrackResult(False, 0, 0, None, False)

    def _match_last_frame(self, f: Frame, Xw_match: np.ndarray, radius: float) -> int:
        last = self.last
        pts = self.map.points
        with self.map.lock:
            has_mp = (last.mp >= 0) & ~last.outlier
            has_mp[has_mp] = ~pts.bad[last.mp[has_mp]]
            Xw = np.full((len(last), 3), np.nan)
            Xw[has_mp] = pts.pos[last.mp[has_mp]]
        # temporary points from the last frame's close depth (ORB-SLAM2 UpdateLastFrame)
        tmp = ~has_mp & last.close
        if tmp.any():
            Xw[tmp] = last.unproject(np.flatnonzero(tmp))
        qidx = np.flatnonzero(has_mp | tmp)
        if len(qidx) == 0:
            return 0
        uv, ur, z, inside = self._project(f.T_cw, Xw[qidx])
        qidx, uv, ur = qidx[inside], uv[inside], ur[inside]
        lvl = last.octave[qidx]
        q = MatchQuery(uv, ur, last.desc[qidx], radius * self.scales[lvl], lvl - 1, lvl + 1, last.angle[qidx])
        free = f.mp < 0
        qi, ki, _ = search_by_projection(q, f.grid, f.octave, f.desc, f.ur, free, self.cfg.match_th_high,
                                         self.cfg.match_ratio_last if self.cfg.match_ratio_last < 1 else None, f.angle, self.cfg.orientation_check)
        src = qidx[qi]
        f.mp[ki] = np.where(has_mp[src], last.mp[src], -1)
        Xw_match[ki] = Xw[src]
        return len(ki)

    def _update_local_keyframes(self, f: Frame) -> None:
        """Local keyframes: those seeing the frame's map points, plus their best covisibles (ORB-SLAM2)."""
        kfs = self.map.keyframes
        counts: dict[int, int] = {}
        obs = self.map.points.obs
        ids = f.mp[f.mp >= 0]
        for p in ids.tolist():
            for k in obs[p]:
                counts[k] = counts.get(k, 0) + 1
        counts = {k: c for k, c in counts.items() if not kfs[k].bad}
        if not counts:
            if self.ref_kf is not None and not self.ref_kf.bad:
                counts = {self.ref_kf.id: 1}
            else:
                self.local_kfs = []
                return
        order = sorted(counts, key=lambda k: -counts[k])
        sel: list[int] = list(order[: self.cfg.max_local_keyframes])
        seen = set(sel)
        for k in list(sel):
            if len(sel) >= self.cfg.max_local_keyframes:
                break
            for n in kfs[k].best_covisibles(self.cfg.local_kf_neighbors):
                if n not in seen and not kfs[n].bad:
                    seen.add(n)
                    sel.append(n)
                    break
        self.local_kfs = [kfs[k] for k in sel]
        self.ref_kf = kfs[order[0]]

    def _track_local_map(self, f: Frame, Xw_match: np.ndarray) -> int:
        cfg = self.cfg
        pts = self.map.points
        with self.map.lock:
            self._update_local_keyframes(f)
            if self.local_kfs:
                cand = pts.distinct_ids([kf.mp for kf in self.local_kfs])
                cand = cand[~pts.bad[cand]]
            else:
                cand = np.zeros(0, np.int64)
            matched = np.zeros(pts.n, bool)
            matched[f.mp[f.mp >= 0]] = True
            cand = cand[~matched[cand]]
            P = pts.pos[cand]
            D = pts.desc[cand]
            N = pts.normal[cand]
            dmin, dmax = pts.dmin[cand], pts.dmax[cand]
        if len(cand):
            T_cw = f.T_cw
            uv, ur, z, inside = self._project(T_cw, P)
            Ow = f.T_wc[:3, 3]
            PO = P - Ow
            dist = np.linalg.norm(PO, axis=1)
            ok = inside & (dist >= 0.8 * dmin) & (dist <= 1.2 * dmax)
            vcos = (PO * N).sum(1) / np.maximum(dist, 1e-12)
            ok &= vcos >= cfg.view_cos_min
            vis = cand[ok]
            with self.map.lock:
                pts.visible[vis] += 1
            uv, ur, vcos, dist = uv[ok], ur[ok], vcos[ok], dist[ok]
            lvl = np.clip(np.ceil(np.log(np.maximum(dmax[ok] / np.maximum(dist, 1e-12), 1e-12))
                                  / np.log(cfg.scale_factor)), 0, cfg.n_levels - 1).astype(np.int64)
            rad = cfg.search_radius_local * np.where(vcos > 0.998, 2.5, 4.0) * self.scales[lvl]
            q = MatchQuery(uv, ur, D[ok], rad, lvl - 1, lvl)
            free = f.mp < 0
            qi, ki, _ = search_by_projection(q, f.grid, f.octave, f.desc, f.ur, free, cfg.match_th_high,
                                             cfg.match_ratio)
            f.mp[ki] = vis[qi]
            Xw_match[ki] = P[ok][qi]
        sel = np.flatnonzero(np.isfinite(Xw_match[:, 0]))
        self._n_all_inliers = 0
        if len(sel) < 3:
            return 0
        if cfg.depth_weight:
            self._check_depth(f, Xw_match, sel)
        T_cw, inl = self._optimize(f, Xw_match, sel)
        # inliers among map points and the last frame's depth points, and the pose they give (localisation mode)
        self._n_all_inliers, self._all_inliers_T_cw = int(inl.sum()), T_cw
        f.outlier[:] = False
        f.outlier[sel[~inl]] = True
        n_map_inl = int(((f.mp[sel] >= 0) & inl).sum())
        if n_map_inl >= cfg.min_inliers:
            f.T_wc = inv_T(T_cw)
        good = sel[inl & (f.mp[sel] >= 0)]
        with self.map.lock:
            pts.found[f.mp[good]] += 1
        # outliers leave the frame
        out = sel[~inl]
        f.mp[out] = -1
        Xw_match[out] = np.nan
        f.outlier[:] = False
        return n_map_inl

    # ----------------------------------------------------------------------------------------- keyframes
    def _need_keyframe(self, f: Frame, n_inl: int) -> bool:
        cfg = self.cfg
        lm = self.local_mapping
        gap = f.id - self.last_kf_frame
        idle = lm is None or lm.idle
        if lm is not None and not lm.threaded and cfg.kf_idle_frames > 0:
            idle = gap >= cfg.kf_idle_frames  # inline (deterministic): busy as a thread would be, by frame count
        queue = 0 if lm is None else lm.queue_len
        n_kfs = len(self.map.keyframes)
        # ORB-SLAM2 counts an RGB-D observation twice: nMinObs 3 (2 early) = 2 (1) keyframes
        min_obs = 2 if n_kfs > 2 else 1
        with self.map.lock:
            ref = self.ref_kf
            n_ref = ref.tracked_points(self.map.points, min_obs) if ref is not None else 0
            # weak tracking: few of the reference keyframe's points (any observation count) are still tracked;
            # with learned depth most new points are seen by one keyframe only, so n_ref alone stays low
            weak = (cfg.kf_weak_ratio > 0 and ref is not None
                    and n_inl < cfg.kf_weak_ratio * ref.tracked_points(self.map.points, 1))
        tracked_close = int((f.close & (f.mp >= 0)).sum())
        untracked_close = int((f.close & (f.mp < 0)).sum())
        need_close = tracked_close < cfg.kf_close_tracked and untracked_close > cfg.kf_close_untracked
        ratio = cfg.kf_ref_ratio if n_kfs >= 2 else cfg.kf_ref_ratio_init
        c1a = gap >= cfg.kf_max_frames
        c1b = gap >= cfg.kf_min_frames and (idle or gap >= cfg.kf_busy_frames)
        c1c = n_inl < cfg.kf_lost_ratio * n_ref or need_close or weak
        c2 = (n_inl < n_ref * ratio or need_close or weak) and n_inl > cfg.kf_min_inliers
        if not ((c1a or c1b or c1c) and c2):
            return False
        return idle or queue < cfg.kf_max_queue

    def _create_keyframe(self, f: Frame, init: bool = False) -> KeyFrame:
        """Insert f as keyframe (caller holds the lock): observations of its matches + new points from depth."""
        cfg = self.cfg
        m = self.map
        pts = m.points
        valid = f.mp >= 0
        valid[valid] = ~pts.bad[f.mp[valid]]
        f.mp[~valid] = -1
        kf = KeyFrame(m.new_kf_id(), f)
        kf.segment = self.segment
        kf.session = self.session
        # new points: close depths without a map point; at least kf_min_new_points closest ones
        free = (kf.mp < 0) & (f.depth_kp > 0)
        if init:
            new = np.flatnonzero(free)
        else:
            new = np.flatnonzero(free & f.close)
            if len(new) < cfg.kf_min_new_points:
                far = np.flatnonzero(free & ~f.close)
                far = far[np.argsort(f.depth_kp[far])][: cfg.kf_min_new_points - len(new)]
                new = np.concatenate([new, far])
        if len(new):
            Xw = f.unproject(new)
            d = Xw - kf.center
            dist = np.linalg.norm(d, axis=1)
            ids = pts.add(Xw, f.desc[new], d / np.maximum(dist, 1e-12)[:, None], dist, f.octave[new],
                          cfg.scale_factor, cfg.n_levels, kf.id, f.colors(new))
            kf.mp[new] = ids
            f.mp[new] = ids
        m.keyframes[kf.id] = kf
        m.add_observation(kf, np.flatnonzero(kf.mp >= 0))
        m.update_connections(kf)
        self.ref_kf = kf
        if self.local_mapping is not None:
            self.local_mapping.insert(kf)
        return kf
