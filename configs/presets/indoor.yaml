# Preset 'indoor': handheld indoor video (TUM RGB-D, 7-Scenes, videos and image folders, the Python API's default).
# Sections: slam (SlamConfig), loop (LoopConfig), dense (DenseConfig), viz (VizConfig); a preset names only the
# keys it sets differently from the defaults: every key, its default, range and meaning is in docs/CONFIG.md.
#   run INPUT --preset indoor --set slam.KEY=VALUE loop.KEY=VALUE dense.KEY=VALUE viz.KEY=VALUE

slam:
  # bf with --depth sensor: depth sigma d^2/bf per px (0.75 cm at 3 m); metric sensor depth pins local BA
  # (synthetic room 300: ATE 0.57 m at 120 -> 0.024 m; 7-Scenes unchanged). The default 0 would use bf (40).
  sensor_bf: 1200.0
  match_ratio_last: 0.8       # best / second-best ratio for last-frame matches as well (ORB-SLAM2: 1, off)
  # local BA, network depth: sigma of the uR (depth) row = this x the level sigma. Predicted depth is not
  # consistent between keyframes (models/7scenes-v1: per-keyframe scale spread p10-p90 5.8-7.8), and BA that
  # trusts it like a sensor bends the keyframes and trades rotation for translation. 7-Scenes 1000 frames,
  # models/7scenes-v1, ATE Sim(3): 1 (ORB-SLAM2) 0.209 / 0.262 m, 10 0.084-0.205 m (8 runs), 30 0.090-0.130 m,
  # 100 0.061-0.075 m (5 runs), 300 0.061-0.084 m. At 100 the depth mostly fixes the scale and BA is nearly
  # monocular (driving.yaml keeps 10).
  ba_depth_sigma: 100.0
  cull_min_obs: 2             # cull a recent point observed by fewer keyframes than this (ORB-SLAM2 RGB-D: 3
                              # observations, a keyframe's RGB-D observation counting twice)

loop: {}                      # the LoopConfig defaults (ORB-SLAM2's values where it has one)

dense: {}                     # 2 cm voxels, depth 0.1-4 m (the DenseConfig defaults)

viz: {}                       # Rerun: half-size images, depth every frame (the VizConfig defaults)
