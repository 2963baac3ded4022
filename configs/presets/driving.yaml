# Preset 'driving': dashcam / vehicle video (KITTI sequences get it by default; a driving video needs
# --preset driving unless it is wider than 2.5:1). It starts from indoor.yaml and changes what follows; every key,
# its default, range and meaning is in docs/CONFIG.md.
base: indoor

slam:
  # bf with --depth sensor: a depth sigma of d^2/bf per px, LiDAR-class (2.5 cm at 10 m, 10 cm at 20 m); with
  # th_depth below, every point closer than ~195 m at KITTI's fx (430 m on the 416-wide streets) counts as close.
  # Depth from a stereo rig is noisier: set it to the rig's baseline x fx (KITTI: 0.54 m x 718.856 px = 387.57,
  # ORB-SLAM2 KITTI00-02.yaml). Generated street seed 6 (2000 frames, 416x128, exact depth; the benchmark's seed 5
  # held out), t_err / r_err: 387.57 0.854 % / 0.400, 1500 0.424 / 0.231 and 0.480 / 0.233, 4000 0.422 / 0.250
  # (RPE 0.011 m against 0.021); 1500 with the split kept at ~42 m (th_depth 9.1) 0.703 / 0.333.
  # Network depth keeps bf 40: the metric rig value makes a few % of predicted depth error cost tens of px
  # (KITTI 07 0-159 with models/kitti: ATE 0.632 m at 387.57, 0.451 / 0.473 m at 40, 0.512 / 0.546 m at 20)
  sensor_bf: 4000.0
  th_depth: 35.0              # close/far split: depth > th_depth*bf/fx is far (network depth: bf 40, ~2 units on KITTI)
  min_depth: 0.1              # depths below this are invalid
  n_features: 2000            # features per image (KITTI 1241x376; ORB-SLAM2 KITTI: 2000)
  # depth_weight off: forward motion needs the depth for its scale, and weighting it down drifted: KITTI 07 0-159
  # with models/kitti, ATE Sim(3) 0.4885-0.6483 m over six runs with it (median 0.637), 0.4915-0.5375 m over five
  # without (KITTI 07 is the only driving sequence here, so this choice is not held out).
  depth_weight: false
  kf_max_frames: 10           # a keyframe at least every 10 frames (ORB-SLAM2: fps, 10 on KITTI)
  # local BA trusts the network depth more than indoors: KITTI 07 frames 0-159, models/kitti, measured 0.49 /
  # 0.53 m at 10, 1.52 / 0.59 m at 100 (indoor.yaml's)
  ba_depth_sigma: 10.0

dense:                        # the street: 15 cm voxels, depth 1-30 m
  voxel_size: 0.15
  sdf_trunc: 0.6
  depth_min: 1.0
  depth_max: 30.0
