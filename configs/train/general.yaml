# models/general, the default model for inputs that are not a dataset with a model of its own (videos, image
# folders, TUM folders). SC-DepthV2 (self-supervised) fine-tuned from the models/7scenes weights on a mix of real
# and synthetic video. Not SC-Depth: two depth terms beside the photometric loss, the same scale-invariant log loss
# (learning/depth_supervision.py, lambda 1, weight 1): on the synthetic sources their exact depth
# (data.depth_supervision), on the real 7-Scenes frames the depth of the model it starts from (data.teacher_depth:
# self-distillation, no labels). Leave-KITTI-out: no KITTI frame is used, so its KITTI 07 row measures a scene it
# never saw (KITTI folders keep models/kitti). Held out as well: every synthetic seed below 10 (the benchmarks'
# room / handheld / street rows and the demo use seeds 0-3) and 7-Scenes frames 800-999. No real depth is used.
#   pseudo-rgbd train --config configs/train/general.yaml --export models/general   (resumes from train.out_dir)
# Camera robustness: the synthetic sources cycle through focal lengths 0.55-1.2 x width (fx 106-230 px at the
# training width) and the scale-crop augmentation goes to 1.5 x (default 1.15), so the network sees a wider
# range of focal lengths than one dataset has; a quarter of the snippets are grey.
# Shipped (3695 iterations, 60 min on 1 thread beside another training; docs/RESULTS.md, "A general default model"):
# 7-Scenes 800-999 AbsRel 0.1305 (models/7scenes 0.1249); the synthetic handheld (seed 0) 1.0-1.7 cm,
# 0.115-0.128 deg/frame in 3 runs (models/7scenes 1.4-1.7 cm, 0.143-0.170); KITTI 07 0-159 4.8-7.8 m, median
# 7.0, in 5 runs (models/7scenes 5.7-7.5 m, median 6.6: not better there).
# Before the teacher term every attempt made real-image depth worse than the weights it started from (7-Scenes
# AbsRel 0.209-0.345 after 850 iterations, from 0.125): the synthetic depth took the real images with it. With it
# and three frame gaps of 7-Scenes (about half of the snippets real) AbsRel stayed at 0.1250 but the handheld got
# worse (2.0-2.4 cm, 0.169-0.190 deg/frame); one gap (about a quarter real) is the recipe below.
# Keys not listed take configs/train/default.yaml.
data:
  kind: mix  # the sources below, every frame resized to width x height (K scaled)
  width: 192  # 3:2, between 4:3 indoor cameras and 16:9 video
  height: 128  # multiple of 32
  static_threshold: 1.0  # drop snippets with (nearly) no image change
  sources:  # one mapping of data.* keys per source (see pseudo_rgbd/learning/data.py, kind mix)
    # real handheld Kinect video, about a quarter of the snippets, each target also taught the depth models/7scenes
    # gives it (without that term the synthetic depth took the real images with it, see above)
    - {kind: sequence, path: $DATA/7scenes-redkitchen, frames: "0:800", skip: 8,
       teacher_depth: models/7scenes}  # 8 frames apart (as models/7scenes)
    - {kind: synthetic, synth_kind: room, synth_frames: 120, synth_seeds: [11, 12, 13, 14, 15, 16, 17, 18], skip: 2,
       synth_val_seed: 100, synth_focal: [0.55, 0.78125, 1.0, 1.2], depth_supervision: true}  # handheld room loops
    - {kind: synthetic, synth_kind: handheld, synth_frames: 100, synth_seeds: [21, 22, 23, 24, 25, 26], skip: 4,
       synth_val_seed: 101, synth_focal: [0.7, 1.0, 0.55], depth_supervision: true}  # fast pan / tilt / roll
    - {kind: synthetic, synth_kind: street, synth_frames: 100, synth_seeds: [31, 32, 33, 34, 35, 36], skip: 1,
       synth_val_seed: 102, synth_focal: [0.6, 0.9, 1.2], depth_supervision: true}  # driving, 1 m per frame
augment:
  enabled: true  # scale-crop, flip, colour jitter with K in step
  scale_max: 1.5  # wider than the default 1.15: up to 1.5 x the focal length of the source
  brightness: 0.2  # stronger colour jitter (default 0.1): other cameras, other exposure
  contrast: 0.2  # contrast factor in [0.8, 1.2]
  saturation: 0.2  # saturation factor in [0.8, 1.2]
  grayscale_prob: 0.25  # a quarter of the snippets grey: monochrome cameras (KITTI's image_0) are common
model:
  version: v2  # as models/7scenes: the Auto-Rectify Network removes the rotation of handheld pairs
  num_layers: 18  # ResNet-18 encoders (the models/7scenes architecture)
  width: 0.25  # channel multiplier of the depth/pose encoders
  min_depth: 0.1  # sigmoid -> depth range (model units)
  max_depth: 100.0  # upper end of the depth range
loss:
  use_auto_mask: true  # drops the purely rotational pixels left stationary after the ARN warp
v2:
  width: 0.25  # ARN encoder width multiplier (as the pose net)
  init_from_pose: true  # the init weights carry no ARN: start it as a copy of their PoseNet
  input_scale: 1.0  # the ARN sees the pair at the PoseNet's size (as models/7scenes' stage 2)
optim:
  lr: 1.0e-4  # fine-tuning (thesis 1e-4)
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/general-distill-b  # checkpoints + metrics.jsonl + previews (git-ignored)
  init: models/7scenes  # real-image features to start from (no ImageNet weights can be downloaded)
  max_minutes: 60  # CPU time budget (training wall time, summed over resumes)
  ckpt_every: 50  # iterations between checkpoints
  val_every: 250  # iterations between validations (synthetic seeds 100-102: exact depth)
  log_every: 10  # iterations between train records
  preview_every: 250  # iterations between depth previews
  num_threads: 1  # 1 thread on the shared 2-core machine
  depth_sup_weight: 1.0  # the depth loss (synthetic: exact depth; real: the init model's depth) beside the photometric one
  depth_sup_lambda: 1.0  # scale-free: the synthetic depth teaches shape, not metres (the init's units stay)
val:
  max_snippets: 10  # validation snippets per validation sequence
  max_depth: 10.0  # depth metrics cap (metres); the street's depth beyond it is ignored
