# Shipped model models/kitti: SC-Depth V1, self-supervised on the 160 frames of KITTI odometry sequence 07
# that the shared data holds (left grayscale camera, 10 Hz), starting from the models/7scenes-v1 weights (in the
# place of the ImageNet encoder sc_depth_pl starts from; none can be downloaded). From scratch the depth
# collapsed to a constant (~0.22 everywhere, smoothness loss 0 by iteration 100, photometric loss flat at
# 0.21 over 696 iterations). No GT depth exists, so validation is photometric only.
# Keys not listed here take the defaults of configs/train/default.yaml.
data:
  kind: sequence  # a KITTI odometry sequence folder (image_0/, calib.txt, times.txt)
  path: $DATA/kitti-odometry/sequences/07  # $DATA = the shared data folder
  frames: "0:160"  # all 160 frames present
  val_frames: "0:160:16"  # photometric monitoring only (the same frames; no held-out set exists)
  skip: 1  # 10 Hz driving, ~0.57 m between frames
  width: 416  # 1226x370 -> 416x128 (thesis/sc_depth_pl KITTI size)
  height: 128  # multiple of 32
  static_threshold: 1.0  # drop snippets while the car stands still (none expected in 0-159)
augment:
  enabled: true  # scale-crop, flip, colour jitter with K in step
model:
  num_layers: 18  # ResNet-18 encoders, from scratch
  width: 0.25  # channel multiplier for CPU training
  min_depth: 0.1  # sigmoid -> depth range in model units (thesis 0.1..100)
  max_depth: 100.0  # upper end of the depth range (model units)
optim:
  lr: 3.0e-4  # deviation from the thesis 1e-4 for the short from-scratch budget
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/kitti  # checkpoints + metrics.jsonl + previews (git-ignored)
  init: models/7scenes-v1  # start from the indoor model's weights (real-image features; see the header)
  max_minutes: 95  # CPU time budget (training wall time, summed over resumes)
  ckpt_every: 50  # iterations between checkpoints
  val_every: 50  # iterations between validations
  log_every: 10  # iterations between train records
  preview_every: 100  # iterations between depth previews
  num_threads: 1  # measured: 1 thread beats 2 on the shared 2-core machine
val:
  max_snippets: 10  # validation snippets
  max_depth: 80.0  # KITTI depth cap (metres) should GT depth be supplied
