"""Loop-closing / relocalisation settings: one flat dataclass, the ``loop`` section of a preset
(configs/presets/*.yaml, pseudo_rgbd/settings.py). Defaults come from the parameter dataclasses of the modules, so they live once."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path


from ...errors import ConfigError
from ...flat_config import fill_flat_dataclass
from ...paths import VOCAB_DIR
from .pose_graph import PoseGraphParams
from .relocalization import RelocParams
from .verification import RansacParams, VerifyParams

DEFAULT_VOCABULARY = VOCAB_DIR / "orb_k10_L5.npz"
_V, _R, _G, _L = VerifyParams, RansacParams, PoseGraphParams, RelocParams


@dataclass
class LoopConfig:
    """Thresholds of place recognition, loop verification / correction and relocalisation."""

    # --- place recognition
    loop_closing: bool = True  # detect and correct loops (run --no-loop turns it off; relocalisation stays on)
    vocabulary: str = ""  # .npz vocabulary; "" = the shipped models/vocab/orb_k10_L5.npz
    min_keyframes: int = 10  # no loop detection before the map has this many keyframes (ORB-SLAM2: 10)
    min_gap_after_loop: int = 10  # keyframes between two loop closures (ORB-SLAM2: 10)
    consistency: int = 2  # candidate consistent with groups of this many previous keyframes (ORB-SLAM2: 3)
    min_loop_age: int = 10  # candidates of the same map segment are at least this many keyframes older (0 = off)
    min_score_hops: int = 2  # lowest score over keyframes up to this many covisibility hops away (ORB-SLAM2: 1)
    covis_neighbors: int = 10  # best covisibles accumulated per candidate (ORB-SLAM2: 10)
    max_drift: float = 0.5  # a same-segment loop corrects kf by at most this x the keyframe path since cand (0 = off)
    common_ratio: float = 0.8  # candidates share > this x the most shared words (ORB-SLAM2: 0.8)
    retain_ratio: float = 0.75  # groups kept above this x the best accumulated score (ORB-SLAM2: 0.75)
    jump_check: bool = False  # verify a keyframe sharing no point with its predecessor (tracking jumped) and join them
    jump_min_deg: float = 1.0  # ... correct only when the measured relative pose differs by more than this rotation
    jump_min_rel: float = 0.05  # ... or this fraction of the keyframe's median depth in translation
    # --- verification
    matcher: str = _V.matcher
    bow_ratio: float = _V.bow_ratio
    bow_max_dist: int = _V.bow_max_dist
    bf_ratio: float = _V.bf_ratio
    bf_max_dist: int = _V.bf_max_dist
    min_matches: int = _V.min_matches
    min_ransac_inliers: int = _V.min_ransac_inliers
    guided_radius: float = _V.guided_radius
    guided_max_dist: int = _V.guided_max_dist
    min_inliers: int = _V.min_inliers
    verify_refine: str = _V.refine
    epipolar_fallback: bool = _V.epipolar_fallback
    epipolar_th_px: float = _V.epipolar_th_px
    epipolar_depth_sigma: float = _V.epipolar_depth_sigma
    ransac_iterations: int = _R.iterations
    ransac_th_px: float = _R.th_px
    ransac_th_depth_rel: float = _R.th_depth_rel
    # --- correction
    pg_sigma_rot: float = _G.sigma_rot
    pg_sigma_trans: float = _G.sigma_trans
    pg_sigma_trans_rel: float = _G.sigma_trans_rel
    pg_huber_k: float = _G.huber_k
    pg_iterations: int = _G.max_iterations
    pg_min_covis: int = _G.min_covis
    global_ba: bool = True  # after a correction, BA over the whole map segment in the loop thread (ORB-SLAM2)
    fuse_points: bool = True  # merge the loop's duplicated map points (candidate's points win)
    # --- relocalisation
    reloc_max_candidates: int = _L.max_candidates
    reloc_min_matches: int = _L.min_matches
    reloc_pnp_iterations: int = _L.pnp_iterations
    reloc_pnp_reproj_px: float = _L.pnp_reproj_px
    reloc_inlier_px: float = _L.inlier_px
    reloc_min_inliers: int = _L.min_inliers
    reloc_max_frames: int = 10  # lost frames with keypoints tried by relocalisation before a new map segment starts
    segment_min_points: int = 100  # a new map segment starts only on a frame with this many keypoints with depth

    # ------------------------------------------------------------------------------ module params
    def verify_params(self) -> VerifyParams:
        return VerifyParams(
            matcher=self.matcher, bow_ratio=self.bow_ratio, bow_max_dist=self.bow_max_dist, bf_ratio=self.bf_ratio,
            bf_max_dist=self.bf_max_dist, min_matches=self.min_matches, min_ransac_inliers=self.min_ransac_inliers,
            guided_radius=self.guided_radius, guided_max_dist=self.guided_max_dist, min_inliers=self.min_inliers,
            refine=self.verify_refine, epipolar_fallback=self.epipolar_fallback,
            epipolar_th_px=self.epipolar_th_px, epipolar_depth_sigma=self.epipolar_depth_sigma,
            ransac=RansacParams(iterations=self.ransac_iterations, th_px=self.ransac_th_px,
                                th_depth_rel=self.ransac_th_depth_rel))

    def graph_params(self) -> PoseGraphParams:
        return PoseGraphParams(sigma_rot=self.pg_sigma_rot, sigma_trans=self.pg_sigma_trans,
                               sigma_trans_rel=self.pg_sigma_trans_rel, huber_k=self.pg_huber_k,
                               max_iterations=self.pg_iterations, min_covis=self.pg_min_covis)

    def reloc_params(self) -> RelocParams:
        return dataclasses.replace(RelocParams(), max_candidates=self.reloc_max_candidates,
                                   min_matches=self.reloc_min_matches, pnp_iterations=self.reloc_pnp_iterations,
                                   pnp_reproj_px=self.reloc_pnp_reproj_px, inlier_px=self.reloc_inlier_px,
                                   min_inliers=self.reloc_min_inliers)

    def vocabulary_path(self) -> Path:
        return Path(self.vocabulary) if self.vocabulary else DEFAULT_VOCABULARY

    # ------------------------------------------------------------------------------ files
    @staticmethod
    def from_dict(d: dict, source: str = "config") -> "LoopConfig":
        cfg = fill_flat_dataclass(LoopConfig, d, source)
        if cfg.matcher not in ("bow", "bruteforce"):
            raise ConfigError(f"{source}: key 'matcher': expected bow or bruteforce, got {cfg.matcher!r}")
        if cfg.verify_refine not in ("pnp", "twoview", "3d"):
            raise ConfigError(f"{source}: key 'verify_refine': expected pnp, twoview or 3d, got {cfg.verify_refine!r}")
        return cfg
