# Loop closing, relocalisation and place recognition (pseudo_rgbd/slam/loop/config.py: LoopConfig).
# Values are the defaults; ORB-SLAM2's value is given where it has one.

# --- place recognition
loop_closing: true          # detect and close loops at all
vocabulary: ""              # ORB vocabulary .npz; "" = the shipped models/vocab/orb_k10_L5.npz
min_keyframes: 10           # no loop detection before the map has this many keyframes (ORB-SLAM2: 10)
min_gap_after_loop: 10      # keyframes between two loop closures (ORB-SLAM2: 10)
consistency: 2              # a candidate must be consistent with the candidates of this many previous keyframes (ORB-SLAM2: 3; 2 closes short revisits, verification rejects false ones)
min_loop_age: 10            # a candidate of the same map segment is at least this many keyframes older than the current one (tracking jumps are no loops)
min_score_hops: 2           # candidates must beat the lowest score of the keyframes up to this many covisibility hops away (ORB-SLAM2: 1; sparser graph here)
covis_neighbors: 10         # best covisible keyframes whose scores are accumulated per candidate (ORB-SLAM2: 10)
max_drift: 0.5              # reject a loop whose correction exceeds this x the keyframe path between its keyframes (0 = off)
common_ratio: 0.8           # candidates share more than this x the most shared words (ORB-SLAM2: 0.8)
retain_ratio: 0.75          # candidate groups kept above this x the best accumulated score (ORB-SLAM2: 0.75)
jump_check: false           # a new keyframe sharing no map point with its predecessor (tracking jumped: relocalised
                            # into an older part of the map, or a new segment) is verified against it and, if they
                            # match, the predecessor's side is corrected onto it like a loop ("join", not ORB-SLAM2)
jump_min_deg: 1.0           # ... correct only when the measured relative pose differs by more than this (deg)
jump_min_rel: 0.05          # ... or by this fraction of the keyframe's median depth in translation

# --- verification (3D-3D, SE(3), scale fixed)
matcher: bruteforce         # bruteforce (cv2.BFMatcher + ratio test) or bow (matches within a vocabulary node, SearchByBoW)
bow_ratio: 0.75             # best / second-best ratio of BoW matching (ORB-SLAM2: 0.75)
bow_max_dist: 50            # Hamming distance accepted by BoW matching (ORB-SLAM2 TH_LOW: 50)
bf_ratio: 0.8               # best / second-best ratio of brute-force matching
bf_max_dist: 80             # Hamming distance accepted by brute-force matching
min_matches: 20             # matches with depth on both sides needed to try RANSAC (ORB-SLAM2: 20)
min_ransac_inliers: 20      # RANSAC inliers needed before the guided search (ORB-SLAM2 Sim3Solver: 20)
guided_radius: 10.0         # window (px) of the guided search by projection (ORB-SLAM2: 10)
guided_max_dist: 100        # Hamming distance accepted by the guided search (ORB-SLAM2 TH_HIGH: 100)
min_inliers: 50             # final inliers (distinct keypoint positions) to accept a loop (ORB-SLAM2: 40)
verify_refine: pnp          # final loop transform: pnp (current keypoints reprojected from the candidate's points; learned depth is noisy), twoview (two-view BA, pixels of both images) or 3d (3D-3D refit)
ransac_iterations: 500      # 3-point hypotheses at most (stops earlier at 99.9 % confidence)
ransac_th_px: 3.0           # inlier: reprojection error below this in both images (px; ORB-SLAM2 sqrt(9.21))
ransac_th_depth_rel: 0.1    # inlier: predicted depth within this fraction of the measured depth
epipolar_fallback: true     # after a failed 3D-3D RANSAC: inliers by essential-matrix RANSAC (depth-free), pose by a two-view BA
epipolar_th_px: 1.0         # essential-matrix RANSAC: distance to the epipolar line (px)
epipolar_depth_sigma: 0.15  # relative depth error assumed by its two-view BA (pixels at 1 px fix the rest)

# --- correction (pose graph in GTSAM: BetweenFactorPose3 + Huber, Levenberg-Marquardt)
pg_sigma_rot: 0.02          # rotation sigma of a pose-graph edge (rad)
pg_sigma_trans: 0.02        # translation sigma of an edge (map units) ...
pg_sigma_trans_rel: 0.02    # ... plus this fraction of the edge length
pg_huber_k: 3.0             # Huber threshold on the whitened edge error (sigmas)
pg_iterations: 20           # Levenberg-Marquardt iterations (ORB-SLAM2 essential graph: 20)
pg_min_covis: 100           # covisibility edges between keyframes sharing at least this many points (ORB-SLAM2: 100)
global_ba: true             # after a loop correction, bundle-adjust the whole map segment in the loop thread (ORB-SLAM2 global BA)
fuse_points: true           # merge the loop's duplicated map points into the old ones

# --- relocalisation (PnP RANSAC against candidate keyframes' map points)
reloc_max_candidates: 10    # place-recognition candidates tried, best first
reloc_min_matches: 15       # matches to map points needed to try PnP (ORB-SLAM2: 15)
reloc_pnp_iterations: 300   # PnP RANSAC iterations (ORB-SLAM2: 300)
reloc_pnp_reproj_px: 4.0    # PnP RANSAC inlier threshold (px)
reloc_inlier_px: 3.0        # inlier threshold of the refined pose (px)
reloc_min_inliers: 50       # inliers (distinct keypoint positions) to accept the pose (ORB-SLAM2: 50)
reloc_max_frames: 10        # lost frames with keypoints (segment_min_points) tried by relocalisation before a new map segment starts (ORB-SLAM2: never)
segment_min_points: 100     # ... and only on a frame with this many keypoints with depth (a black or blank frame
                            # stays lost; ORB-SLAM2's RGB-D initialisation asks 500 keypoints)
