# Pseudo-RGBD SLAM settings for indoor sequences (TUM RGB-D, 7-Scenes, synthetic room, videos).
# Keys are the fields of pseudo_rgbd.slam.config.SlamConfig; units: pixels at the native resolution
# unless said, depth units = metres for sensor depth, model units for network depth.

# --- input / depth
tracking_width: 0          # resize frames to this width before tracking (0 = native)
init_from_gt: false        # start at the first ground-truth pose instead of the identity
# bf: virtual stereo baseline x fx (ORB-SLAM2 "Camera.bf"). Every observation with close depth d gets the
# extra residual uR = u - bf/d, i.e. an inverse-depth error scaled by bf: a larger bf trusts the (predicted)
# depth more against the 2D reprojection; a smaller bf makes tracking closer to monocular.
bf: 40.0
sensor_bf: 1200.0          # bf with --depth sensor: depth sigma d^2/bf per px (0.75 cm at 3 m); metric sensor depth
                           # pins local BA (synthetic room 300: ATE 0.57 m at 120 -> 0.024 m; 7-Scenes unchanged)
th_depth: 40.0             # close/far split: depth > th_depth*bf/fx is "far" (monocular observation only)
min_depth: 0.05            # depths below this are invalid
depth_min_valid: 0.01      # a frame with valid depth on less than this fraction of its pixels (NaN net output,
                           # missing depth file) is tracked in 2D only and listed in run.json frames_without_depth
depth_edge_radius: 0       # keypoint depth invalid when its (2r+1)^2 window spans a depth edge (0 = off)
depth_edge_ratio: 1.1      # ... i.e. max/min depth in that window above this ratio (or a hole in it)
depth_scale: 1.0           # multiplies the source depth and pose-net translation (1 = the network's scale)

# --- ORB features
n_features: 1000           # features per image (640x480)
scale_factor: 1.2          # pyramid scale between levels
n_levels: 8                # pyramid levels
fast_threshold: 7          # FAST threshold of the candidate corners
candidate_factor: 2.5      # detect this many times n_features, keep n_features spread over the grid
grid_cell: 32              # spreading grid cell (pixels at each level)

# --- motion model (thesis eq. 3.11)
motion_model: pose_net     # pose_net (falls back to constant_velocity without a pose network) | constant_velocity

# --- tracking
search_radius_last: 7.0    # window (px x scale^level) for matches projected from the last frame
search_radius_local: 3.0   # window factor for local-map points (x 2.5 or 4 by viewing angle, x scale^level)
match_th_high: 100         # max Hamming distance of a projection match
match_th_low: 50           # max Hamming distance when fusing points into keyframes
match_ratio: 0.8           # best/second-best ratio (same level) for local-map matches
match_ratio_last: 0.8      # the same for last-frame matches (1 = off)
orientation_check: true    # rotation-histogram consistency of last-frame matches
chi2_mono: 5.991           # chi^2 outlier threshold, 2 dof (95%)
chi2_stereo: 7.815         # chi^2 outlier threshold, 3 dof (95%)
pose_opt_rounds: 4         # motion-only BA: rounds of (optimise, re-classify outliers)
pose_opt_iters: 10         # Gauss-Newton iterations per round
min_matches_last: 20       # fewer last-frame matches: retry with a 2x window
min_inliers: 30            # fewer map-point inliers after the local map: frame is lost
view_cos_min: 0.5          # map points seen within 60 deg of their mean viewing direction
# reloc_depth_rescale: network depth only. Predicted depth drifts in scale with the view, and after a gap the
# map and the frame disagree (7-Scenes after 30 black frames: map/predicted depth 1.20-1.35 at the relocalisation
# inliers), so the depth residuals of tracking reject nearly every match. On: the relocalised frame's depth is
# scaled by that median ratio and later frames by the same gain (run.json stats depth_gain).
reloc_depth_rescale: true
# depth_weight: network depth only (sensor depth: off). Predicted depth is wrong where the scene is unlike the
# network's training, and tracking that believes it bends the pose (synthetic fast-rotation handheld, seed 5,
# models/7scenes: rotation error 0.63 deg/frame RMSE with the depth trusted as a sensor, 0.25 with this). On:
# each frame measures how far its depth disagrees with the map at its matches (robust spread of log(map / frame
# depth) with the median's offset, at least depth_noise_min) and each inverse-depth (uR) row gets the sigma that
# this disagreement causes, sqrt(1 + (bf/z * spread / level sigma)^2) level sigmas: depth that agrees with the map
# pins the pose as in ORB-SLAM2 RGB-D, depth that does not leaves tracking nearly monocular. An observation off by
# more than 3 spreads and depth_agree_tol keeps only its 2D term (the stereo chi^2 gate would drop it whole).
# Rescaling each frame's depth to the map instead (median ratio per frame) drifted in scale on KITTI 07
# (gain 0.46 after 160 frames, ATE 2.9 m) and is not done; relocalisation still rescales (reloc_depth_rescale).
depth_weight: true
depth_weight_min_points: 20 # matches with depth needed to judge a frame's depth
depth_agree_tol: 0.15      # relative depth error beyond which (and beyond 3 spreads) an observation is 2D only
# refine_frames: network depth only. At the end, every tracked frame (keyframes' frames too) is re-optimised
# (2D reprojection, motion-only) against the final positions of the map points it matched (a keyframe's frame:
# the points the keyframe sees then); fewer than min_inliers of them left: it keeps its pose relative to its
# keyframe. Tracking saw the points before later local BAs moved them, and a keyframe keeps the pose of the last
# BA that had it in its window, which later BAs leave inconsistent with its points: the trajectory spiked at every
# keyframe. --deterministic, one run each, ATE Sim(3) / rotation RPE per frame, off -> on: 7-Scenes 0-999 with a
# model that never saw it 0.058 m / 0.63 deg -> 0.043 / 0.27, models/7scenes 0.040 / 0.36 -> 0.035 / 0.26;
# synthetic handheld seed 0 0.027 / 0.22 -> 0.018 / 0.12, seed 5 0.023 / 0.24 -> 0.017 / 0.11. keyframes.tum
# keeps the BA poses. Sensor depth: off, its depth terms pin the tracked poses better than 2D alone (synthetic
# room, 300 frames: 0.0129 m / 0.06 deg without, 0.0281 / 0.56 with).
refine_frames: true
jump_factor: 3.0           # run.json pose_jumps: frames whose step from the previous one (final poses) exceeds this x
                           # the median step of the jump_window frames around it (and 0.5 x the run's median step)
jump_window: 15            # ... frames on each side
depth_noise_min: 0.01      # floor of the measured spread (log depth) in the uR weights
local_kf_neighbors: 10     # covisible neighbours added per local keyframe
max_local_keyframes: 40    # size of the local map of tracking (keyframes)

# --- keyframes
kf_ref_ratio: 0.9          # insert when tracked < ratio x points tracked by the reference keyframe
                           # (ORB-SLAM2: 0.9 mono, 0.75 RGB-D; 0.9 gave the lower 7-Scenes ATE here)
kf_weak_ratio: 0.0         # ... or when tracked < this x all the reference keyframe's points (0 = off, ORB-SLAM2; learned depth: few points are shared)
kf_close_tracked: 100      # ... or when fewer close points than this are tracked
kf_close_untracked: 70     # ... and more than this many close points could be added
kf_min_frames: 0           # min frames between keyframes (when local mapping is idle)
kf_busy_frames: 1000       # ... or this many while local mapping is busy (BA is not interruptible; 1000 = off, ORB-SLAM2)
kf_idle_frames: 0          # inline local mapping counts as busy this many frames after each keyframe, as its thread
                           # would be (run --deterministic: 12; 0 = always idle: keyframes may come every frame)
kf_max_frames: 30          # max frames between keyframes (ORB-SLAM2: fps)
kf_min_new_points: 100     # new points per keyframe: all close depths, at least this many closest

# --- local mapping
local_mapping: true        # run local mapping at all
local_mapping_thread: true # in its own thread (false: inline after each keyframe; deterministic)
ba_process: true           # solve local BA in a worker process (GTSAM holds the GIL)
ba_window: 10              # keyframes optimised by local BA (covisible window); observers outside are fixed
ba_iterations: 10          # Levenberg-Marquardt iterations (two passes of half)
ba_max_points: 3000        # max points in one local BA (most observed first)
global_ba_max_points: 20000 # max points of the BA over the whole map segment after a loop (loop.yaml global_ba)
global_ba_follow_points: 20 # a keyframe made during a global BA moves with the solved points it sees if this many, else with its parent
# ba_depth_sigma: local BA, network depth: sigma of the uR (depth) row = this x the level sigma. Predicted depth
# is not consistent between keyframes (models/7scenes-v1: per-keyframe scale spread p10-p90 5.8-7.8), and BA that
# trusts it like a sensor bends the keyframes and trades rotation for translation. 7-Scenes 1000 frames,
# models/7scenes-v1, ATE Sim(3): 1 (ORB-SLAM2) 0.209 / 0.262 m, 10 0.084-0.205 m (8 runs), 30 0.090-0.130 m,
# 100 0.061-0.075 m (5 runs; estimated/true rotation 0.84 against 0.75-0.78 at 10), 300 0.061-0.084 m. At 100 the
# depth mostly fixes the scale and BA is nearly monocular. configs/slam/kitti.yaml keeps 10 (forward motion:
# KITTI 07 at 100 measured 1.52 / 0.59 m against 0.49 / 0.53 m).
ba_depth_sigma: 100.0
sensor_ba_depth_sigma: 1.0 # the same with --depth sensor (metric depth: trusted as ORB-SLAM2 RGB-D)
# triangulation (ORB-SLAM2 CreateNewMapPoints): a keyframe's keypoints without a map point (far, or without
# depth: its close depths make points when it is created) are matched along the epipolar lines of its
# covisible keyframes and triangulated, so far structure and frames without usable depth still add points
# whose place does not depend on the network depth
triangulate_neighbors: 10  # covisible keyframes to triangulate with (ORB-SLAM2 RGB-D: 10; 0 = off)
triangulate_baseline_ratio: 0.01 # skip a neighbour nearer than this x its median scene depth (rotation: no parallax)
triangulate_min_parallax_deg: 1.0 # the two rays of a new point at least this far apart (ORB-SLAM2: cos 0.9998, 1.15 deg)
fuse_neighbors: 10         # covisible keyframes fused with a new keyframe (duplicates merged, 0 = off)
fuse_radius: 3.0           # fusion window factor (px x scale^level)
cull_found_ratio: 0.25     # cull a recent point found in < 25% of the frames where it was visible
cull_min_obs: 2            # ... or observed by fewer keyframes than this two keyframes after its creation
cull_kf_redundant: 0.9     # cull a keyframe when 90% of its close points are seen by >= 3 other keyframes
cull_kf: true              # enable keyframe culling
