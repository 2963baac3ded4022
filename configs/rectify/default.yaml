# SC-DepthV2 weak rectification (thesis §4.4.1), `pseudo-rgbd rectify INPUT --out DIR --config this.yaml`.
# Keys are those of pseudo_rgbd.learning.v2_rectify.RectifyConfig.
rectify:
  m: 10                    # key frame every m frames (thesis: 10 at 30 Hz)
  k: 10                    # each key frame is paired with its next k partner frames (thesis: 10)
  pair_stride: 1           # partners are a+s, ..., a+k*s (1: the next k video frames; m: the next k key frames)
  sift_features: 2000      # SIFT keypoints per image (0 = unlimited)
  ratio: 0.8               # Lowe ratio test on the two nearest SIFT descriptors
  use_gms: true            # GMS match filter where opencv-contrib provides cv2.xfeatures2d.matchGMS (else skipped)
  estimator: magsac        # five-point essential matrix in RANSAC: magsac (cv2.USAC_MAGSAC) | ransac (cv2.RANSAC)
  ransac_threshold_px: 1.0 # inlier threshold of the essential matrix (pixels)
  ransac_prob: 0.999       # RANSAC confidence
  min_matches: 60          # drop a pair with fewer ratio-test matches
  min_inliers: 40          # drop a pair with fewer essential-matrix inliers
  max_rotation_deg: 30.0   # drop a pair whose estimated relative rotation is larger (a failed estimate)
  min_crop_area: 0.5       # drop a pair whose common crop covers less than this fraction of the image
  max_aspect_change: 1.5   # drop a pair whose crop aspect ratio differs from the image's by more than this factor
