# Leave-7-Scenes-out model, for measuring only (not shipped): configs/train/general.yaml without any 7-Scenes
# frame and without the models/7scenes weights (it starts from models/synthetic, trained on rendered rooms only),
# so tools/cross_domain.py's 7-Scenes row measures a real indoor scene it never saw. Its real source is KITTI 07,
# kept by self-distillation from models/kitti (trained on those frames, no depth labels) as general.yaml keeps
# 7-Scenes 0-799; the synthetic rooms, handheld paths and streets are depth-supervised as in general.yaml.
#   pseudo-rgbd train --config configs/train/no7scenes.yaml --export runs/no7scenes-export   (resumes)
# Keys not listed take configs/train/default.yaml.
data:
  kind: mix  # the sources below, every frame resized to width x height (K scaled)
  width: 192  # 3:2, between 4:3 indoor cameras and 16:9 video
  height: 128  # multiple of 32
  static_threshold: 1.0  # drop snippets with (nearly) no image change
  sources:  # one mapping of data.* keys per source (see pseudo_rgbd/learning/data.py, kind mix)
    - {kind: sequence, path: $DATA/kitti-odometry/sequences/07, frames: "0:160", skip: 1,
       teacher_depth: models/kitti}  # real driving video, each target also taught the depth models/kitti gives it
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
  out_dir: runs/no7scenes  # checkpoints + metrics.jsonl + previews (git-ignored)
  init: models/synthetic  # rendered rooms only: no 7-Scenes frame reached these weights
  max_minutes: 60  # CPU time budget (training wall time, summed over resumes)
  ckpt_every: 50  # iterations between checkpoints
  val_every: 250  # iterations between validations (synthetic seeds 100-102: exact depth)
  log_every: 10  # iterations between train records
  preview_every: 250  # iterations between depth previews
  num_threads: 1  # 1 thread on the shared 2-core machine
  depth_sup_weight: 1.0  # the depth loss (synthetic: exact depth; KITTI: models/kitti's depth) beside the photometric one
  depth_sup_lambda: 1.0  # scale-free: the synthetic depth teaches shape, not metres (the init's units stay)
val:
  max_snippets: 10  # validation snippets per validation sequence
  max_depth: 10.0  # depth metrics cap (metres); the street's depth beyond it is ignored
