# Preset 'synthetic': the demo's settings for models/synthetic on the generated room (`pseudo-rgbd demo`,
# tools/bench_loop.py's room cases). It starts from indoor.yaml; none of these is an indoor default (on 7-Scenes
# kf_weak_ratio costs accuracy and the threaded mode keeps tracking real-time).
base: indoor

slam:
  # its small network (128x96, AbsRel ~0.26) re-detects few of a keyframe's points, so ORB-SLAM2's keyframe rule
  # (points seen by >= 2 keyframes) fires late and the lap ends with too few keyframes to close its loop (3
  # threaded runs each: ATE 0.086-0.094 m with it, 0.126-0.187 m without)
  kf_weak_ratio: 0.3
  # local mapping and loop closing inline after each keyframe (at most one every 6 frames): the result no longer
  # depends on the machine's load and is the same on every run. Demo video, one run each: ATE 1.36 / 1.40 / 1.47 /
  # 1.60 % of the path with kf_min_frames 3 / 4 / 6 / 8 (loop closed with 6), 1.50 % with 0 (137 keyframes,
  # 340 s); threaded: 1.69 and 2.49 % (2 runs)
  local_mapping_thread: false
  kf_min_frames: 6
  # how far local BA trusts this network's depth: demo video, ATE 1.56 / 1.16 / 1.94 % of the path at 10 / 30 / 100
  ba_depth_sigma: 30.0
