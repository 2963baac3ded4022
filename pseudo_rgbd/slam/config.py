"""SLAM settings: one flat dataclass, the ``slam`` section of a preset (configs/presets/*.yaml,
pseudo_rgbd/settings.py; every key in docs/CONFIG.md)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from ..errors import ConfigError
from ..flat_config import fill_flat_dataclass


@dataclass
class SlamConfig:
    """Thresholds of the Pseudo-RGBD SLAM. Units: pixels at the tracking resolution, metres (or model units)."""

    # --- input / depth
    tracking_width: int = 0  # resize images to this width before tracking (0 = native); height keeps aspect
    init_from_gt: bool = False  # start at the first ground-truth pose (evaluation convenience; else identity)
    bf: float = 40.0  # virtual stereo baseline x fx (pixels*metres) at the native resolution; uR = u - bf/d
    sensor_bf: float = 0.0  # bf used with sensor depth (0 = bf): metric sensor depth may be trusted more
    th_depth: float = 40.0  # close/far split: points deeper than th_depth*bf/fx are far (monocular)
    min_depth: float = 0.05  # depths below this are invalid
    depth_min_valid: float = 0.01  # a frame with less valid depth than this fraction of its pixels has no depth
    depth_scale: float = 1.0  # multiplies the source depth (net units -> map units); 1 = the network's scale
    depth_edge_radius: int = 0  # keypoint depth invalid when its (2r+1)^2 window spans a depth edge (0 = off)
    depth_edge_ratio: float = 1.1  # ... i.e. max/min depth in the window above this ratio (or a hole in it)
    # --- ORB features
    n_features: int = 1000  # ORB keypoints per frame (ORB-SLAM2 nFeatures)
    scale_factor: float = 1.2  # scale between pyramid levels (ORB-SLAM2 scaleFactor)
    n_levels: int = 8  # pyramid levels (ORB-SLAM2 nLevels)
    fast_threshold: int = 7  # FAST threshold of the candidate detection (ORB-SLAM2 minThFAST)
    candidate_factor: float = 2.5  # detect candidate_factor*n_features corners, keep n_features spread over the grid
    grid_cell: int = 32  # cell size (pixels at each level) of the spreading grid
    # --- motion model
    motion_model: str = "pose_net"  # "pose_net" (thesis eq. 3.11) or "constant_velocity"; pose_net falls back to CV
    motion_check_cv: str = "lost"  # pose_net: "never"; "lost": a frame its prediction loses is tracked again from constant velocity before it counts as lost; "always": both on every frame, the pose with more last-frame inliers wins
    # --- tracking
    search_radius_last: float = 7.0  # window (px, x scale^level) for matches from the last frame (ORB-SLAM2 th=7)
    search_radius_local: float = 3.0  # window factor for local-map projection (ORB-SLAM2 RGB-D th=3)
    match_th_high: int = 100  # Hamming distance accepted for a match (ORB-SLAM2 TH_HIGH)
    match_th_low: int = 50  # Hamming distance for frame-to-frame matches (ORB-SLAM2 TH_LOW)
    match_ratio: float = 0.8  # best/second-best ratio when both lie on the same level (local map)
    match_ratio_last: float = 1.0  # same for frame-to-frame matches (1 = off, as ORB-SLAM2)
    orientation_check: bool = True  # keep only matches in the 3 dominant rotation bins (frame-to-frame)
    chi2_mono: float = 5.991  # chi^2 (2 dof, 95%) outlier threshold of a monocular observation
    chi2_stereo: float = 7.815  # chi^2 (3 dof, 95%) outlier threshold of an RGB-D (u, v, uR) observation
    pose_opt_rounds: int = 4  # rounds of (optimise, classify outliers)
    pose_opt_iters: int = 10  # Gauss-Newton iterations per round
    min_matches_last: int = 20  # fewer matches from the last frame: widen the window x2 and retry
    last_min_optimize: int = 3  # the pose is optimised on the last frame's matches when at least this many
    last_min_inliers: int = 10  # ... and kept when at least this many of them are inliers (ORB-SLAM2: 10)
    min_inliers: int = 30  # tracking-quality test: fewer inliers after the local map = lost
    odometry_keyframe: bool = True  # a frame the local map loses whose last-frame matches (map + depth points) keep min_inliers inliers is tracked by them and made a keyframe (false: lost, relocalise, then a new segment)
    view_cos_min: float = 0.5  # map point seen at most 60 deg off its mean viewing direction
    reloc_depth_rescale: bool = True  # network depth: a relocalised frame's depth is scaled to the map (median ratio at its inliers), and later frames by the same gain (off for sensor depth)
    depth_weight: bool = True  # network depth: weight each uR row by the frame's measured depth disagreement with the map (off for sensor depth)
    depth_weight_min_points: int = 20  # ... matches with depth needed to judge a frame's depth
    refine_frames: bool = True  # network depth: at the end, each frame is re-optimised (2D) against the final positions of the points it matched (off for sensor depth)
    jump_factor: float = 3.0  # a frame's step above this x its neighbourhood's median step is listed as a jump
    jump_window: int = 15  # ... the neighbourhood: this many frames on each side
    depth_agree_tol: float = 0.15  # an observation's depth off its map point by more than this (and depth_outlier_spreads) is 2D only
    depth_outlier_spreads: float = 3.0  # ... and by more than this many of the frame's measured depth spreads
    depth_noise_min: float = 0.01  # floor of the measured depth spread (log) that weights the uR rows
    local_kf_neighbors: int = 10  # covisible neighbours added per local keyframe
    max_local_keyframes: int = 40  # keyframes forming the local map of tracking
    # --- keyframes
    kf_ref_ratio: float = 0.9  # new keyframe when tracked points < ratio x points of the reference keyframe
    kf_ref_ratio_init: float = 0.4  # ... the same ratio while the map has fewer than 2 keyframes (ORB-SLAM2: 0.4)
    kf_lost_ratio: float = 0.25  # ... a keyframe at once (any gap) when tracked < this x the reference's (ORB-SLAM2: 0.25)
    kf_min_inliers: int = 15  # no keyframe from a frame with this many inliers or fewer (ORB-SLAM2: 15)
    kf_max_queue: int = 3  # local mapping busy: a keyframe only while fewer than this many wait for it (ORB-SLAM2: 3)
    covis_min_shared: int = 15  # keyframes sharing at least this many points are covisible (else the best one; ORB-SLAM2: 15)
    kf_weak_ratio: float = 0.0  # ... or when tracked < this x all the reference keyframe's points (0 = off, ORB-SLAM2)
    kf_close_tracked: int = 100  # ... or when fewer than this many close points are tracked
    kf_close_untracked: int = 70  # ... and more than this many close points are not
    kf_min_frames: int = 0  # frames between keyframes at least (when local mapping is idle)
    kf_busy_frames: int = 1000  # ... or at least this many while local mapping is busy (its BA cannot be interrupted)
    kf_idle_frames: int = 0  # inline local mapping: it counts as busy this many frames after a keyframe (0 = idle)
    kf_max_frames: int = 30  # a keyframe at least every this many frames (ORB-SLAM2: fps)
    kf_min_new_points: int = 100  # a keyframe creates points from all close depths, at least this many closest
    # --- local mapping
    local_mapping: bool = True  # run local mapping (BA, culling) at all
    local_mapping_thread: bool = True  # in a background thread (False: inline, deterministic; tests)
    ba_process: bool = True  # solve local BA in a worker process (GTSAM holds the GIL; a process never blocks tracking)
    ba_window: int = 10  # covisible keyframes optimised by local BA (the rest that see the points are fixed)
    ba_iterations: int = 10  # Levenberg-Marquardt iterations of local BA
    global_ba_max_points: int = 20000  # cap on the points of the BA over a whole map segment after a loop
    final_ba: bool = True  # network depth: at the end of a run (not --localize), one BA over every keyframe of the current map segment (off for sensor depth)
    global_ba_follow_points: int = 20  # a keyframe made during a global BA follows the solved points it sees (>= this)
    ba_max_points: int = 3000  # cap on the points in one local BA (the most observed kept)
    ba_depth_sigma: float = 1.0  # local BA, network depth: sigma of the uR (depth) row = this x the level sigma (>1: trust less)
    sensor_ba_depth_sigma: float = 1.0  # the same for sensor depth (--depth sensor)
    triangulate_neighbors: int = 10  # covisible keyframes a new keyframe triangulates new points with (0 = off)
    triangulate_baseline_ratio: float = 0.01  # ... skipping those nearer than this x their median scene depth
    triangulate_min_parallax_deg: float = 1.0  # angle between the two rays of a triangulated point at least
    triangulate_scale_ratio: float = 1.5  # its distance ratio in the two views within this x scale_factor of their level ratio (ORB-SLAM2: 1.5)
    chi2_epipolar: float = 3.84  # chi^2 (1 dof, 95%) gate of a two-view match's distance to its epipolar line
    fuse_neighbors: int = 10  # covisible keyframes whose points are fused with a new keyframe's (0 = off)
    fuse_radius: float = 3.0  # window factor (px x scale^level) of the fusion search (ORB-SLAM2 th=3)
    cull_found_ratio: float = 0.25  # map point culled when found/visible < this
    cull_min_obs: int = 3  # ... or observed by fewer keyframes than this (cull_test_kfs - 1 keyframes after its creation)
    cull_test_kfs: int = 3  # a new map point is tested this many keyframes after its creation, then kept (ORB-SLAM2: 3)
    cull_kf_redundant: float = 0.9  # keyframe culled when this share of its points is seen by >= cull_kf_observers other keyframes
    cull_kf_observers: int = 3  # ... at the same or a finer scale (ORB-SLAM2: 3)
    cull_kf: bool = True  # enable keyframe culling

    @staticmethod
    def from_dict(d: dict, source: str = "config") -> "SlamConfig":
        cfg = fill_flat_dataclass(SlamConfig, d, source)
        for key, (ok, expected) in _VALID.items():
            if not ok(getattr(cfg, key)):
                raise ConfigError(f"{source}: key '{key}' = {getattr(cfg, key)!r}: expected {expected}")
        return cfg

    def replace(self, **kw) -> "SlamConfig":
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

# run --deterministic: inline local mapping and loop closing (the same trajectory bit for bit on every run) counting
# as busy this many frames after each keyframe (kf_idle_frames, when the config leaves it 0). Measured on 7-Scenes
# 0-999 (models/7scenes, quiet): 12 -> 61 keyframes, 26.1-26.2 frames/s, ATE 0.0592 m; 8 -> 100 keyframes, 10.0-13.5
# frames/s, 0.0529 m; threaded (the default) 60-68 keyframes, 23.3-28.9 frames/s, 0.046-0.066 m.
DETERMINISTIC_IDLE_FRAMES = 12


def deterministic(cfg: "SlamConfig") -> "SlamConfig":
    """The config of run --deterministic: local mapping inline, busy by frame count."""
    return cfg.replace(local_mapping_thread=False, kf_idle_frames=cfg.kf_idle_frames or DETERMINISTIC_IDLE_FRAMES)


def _at_least(lo):
    return lambda x: x >= lo


def _one_of(*values):
    return lambda x: x in values


def _above(lo):
    return lambda x: x > lo


def _within(lo, hi):
    return lambda x: lo <= x <= hi


# value ranges of SlamConfig keys (others: any value of their type); checked by SlamConfig.from_dict
_VALID = {
    "motion_model": (_one_of("pose_net", "constant_velocity"), "pose_net or constant_velocity"),
    "motion_check_cv": (_one_of("never", "lost", "always"), "never, lost or always"),
    "tracking_width": (lambda x: x == 0 or x >= 64, "0 (native) or a width of at least 64 pixels"),
    "bf": (_above(0), "a positive baseline x fx"), "sensor_bf": (_at_least(0), "0 (= bf) or a positive baseline x fx"),
    "th_depth": (_above(0), "a positive factor"), "min_depth": (_at_least(0), "a depth >= 0"),
    "depth_min_valid": (_within(0, 1), "a fraction in [0, 1]"),
    "kf_idle_frames": (_at_least(0), "0 or a number of frames"),
    "depth_scale": (_above(0), "a positive factor"), "depth_edge_radius": (_at_least(0), "a radius >= 0 pixels"),
    "depth_edge_ratio": (_above(1), "a ratio above 1"),
    "n_features": (_at_least(1), "at least 1 feature"), "scale_factor": (_above(1), "a pyramid scale above 1"),
    "n_levels": (_at_least(1), "at least 1 pyramid level"), "fast_threshold": (_at_least(1), "a threshold >= 1"),
    "candidate_factor": (_at_least(1), "a factor >= 1"), "grid_cell": (_at_least(4), "a cell of at least 4 pixels"),
    "search_radius_last": (_above(0), "a positive window"), "search_radius_local": (_above(0), "a positive factor"),
    "match_th_high": (_within(0, 256), "a Hamming distance in 0..256"),
    "match_th_low": (_within(0, 256), "a Hamming distance in 0..256"),
    "match_ratio": (_within(0.01, 1), "a ratio in [0.01, 1]"),
    "match_ratio_last": (_within(0.01, 1), "a ratio in [0.01, 1]"),
    "chi2_mono": (_above(0), "a positive chi^2 threshold"), "chi2_stereo": (_above(0), "a positive chi^2 threshold"),
    "pose_opt_rounds": (_at_least(1), "at least 1 round"), "pose_opt_iters": (_at_least(1), "at least 1 iteration"),
    "min_matches_last": (_at_least(0), "a count >= 0"), "min_inliers": (_at_least(0), "a count >= 0"),
    "view_cos_min": (_within(-1, 1), "a cosine in [-1, 1]"),
    "depth_weight_min_points": (_at_least(3), "at least 3 matches"), "depth_agree_tol": (_above(0), "a positive ratio"),
    "jump_factor": (_above(1), "a factor above 1"), "jump_window": (_at_least(1), "at least 1 frame"),
    "depth_noise_min": (_above(0), "a positive spread"),
    "local_kf_neighbors": (_at_least(0), "a count >= 0"), "max_local_keyframes": (_at_least(1), "at least 1 keyframe"),
    "kf_ref_ratio": (_within(0, 1), "a ratio in [0, 1]"), "kf_weak_ratio": (_within(0, 1), "a ratio in [0, 1]"),
    "kf_min_frames": (_at_least(0), "a count >= 0"), "kf_max_frames": (_at_least(1), "at least 1 frame"),
    "ba_window": (_at_least(1), "at least 1 keyframe"), "ba_iterations": (_at_least(1), "at least 1 iteration"),
    "ba_max_points": (_at_least(1), "at least 1 point"), "global_ba_max_points": (_at_least(1), "at least 1 point"),
    "ba_depth_sigma": (_above(0), "a positive factor"), "sensor_ba_depth_sigma": (_above(0), "a positive factor"),
    "triangulate_neighbors": (_at_least(0), "a count >= 0"),
    "triangulate_baseline_ratio": (_at_least(0), "a ratio >= 0"),
    "triangulate_min_parallax_deg": (_within(0, 90), "an angle in [0, 90] degrees"),
    "fuse_neighbors": (_at_least(0), "a count >= 0"), "fuse_radius": (_above(0), "a positive factor"),
    "cull_found_ratio": (_within(0, 1), "a ratio in [0, 1]"), "cull_kf_redundant": (_within(0, 1), "a ratio in [0, 1]"),
    "last_min_optimize": (_at_least(3), "at least 3 matches"), "last_min_inliers": (_at_least(0), "a count >= 0"),
    "depth_outlier_spreads": (_above(0), "a positive number of spreads"),
    "kf_ref_ratio_init": (_within(0, 1), "a ratio in [0, 1]"), "kf_lost_ratio": (_within(0, 1), "a ratio in [0, 1]"),
    "kf_min_inliers": (_at_least(0), "a count >= 0"), "kf_max_queue": (_at_least(1), "at least 1 keyframe"),
    "covis_min_shared": (_at_least(1), "at least 1 shared point"),
    "triangulate_scale_ratio": (_at_least(1), "a factor >= 1"), "chi2_epipolar": (_above(0), "a positive chi^2 threshold"),
    "cull_test_kfs": (_at_least(1), "at least 1 keyframe"), "cull_kf_observers": (_at_least(1), "at least 1 keyframe"),
}
