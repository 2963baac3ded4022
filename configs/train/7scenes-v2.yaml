# SC-DepthV2 on 7-Scenes redkitchen frames 0-799 = configs/train/7scenes-v1.yaml + the Auto-Rectify Network
# (thesis §4.5): model.version v2 and the section v2 (= pseudo_rgbd.learning.v2_arn.ARNConfig). The ARN is
# trained with the depth/pose nets, stored in last.ckpt ("arn") and not exported (training only).
#   pseudo-rgbd train --config configs/train/7scenes-v2.yaml --export models/mine     (V2 from scratch)
# Keys not listed take configs/train/default.yaml.
# Committed models/7scenes, the default 7-Scenes model (tools/train_shipped_models.sh 7scenes; models/7scenes-v2
# until session 15), the budget of models/7scenes-v1 in two stages as models/7scenes-v3: V1's stage 1
# (configs/train/7scenes-v1.yaml, 4327 iterations, runs/7scenes-stage1),
# then this config with `train.init=runs/7scenes-stage1 train.max_iterations=3327 train.max_minutes=0
# v2.init_from_pose=true v2.input_scale=1.0`: the ARN starts as a copy of the stage-1 PoseNet (encoder, decoder
# and its rotation outputs) and sees the pair at the PoseNet's size. Measured (session 14, frames 800:1000:5):
# AbsRel 0.125 / delta1 0.800 (V1 0.176 / 0.686); the ARN removes 58.6 % of the training pairs' rotation
# (tools/arn_residual.py; the model folder's arn_residual_rotation.json). A fresh ARN beside the trained
# PoseNet stayed near the identity (session 9: -3.6 %, AbsRel 0.179); our reading: the photometric loss cannot tell which
# of the two removes the rotation, and L_RT / L_RC teach nothing to an ARN that predicts none.
# Alternative to the ARN (thesis §4.4, "DP"): pre-rectify pairs with
#   pseudo-rgbd rectify $DATA/7scenes-redkitchen --frames 0:800 --out runs/rect7s
# and train V1 on them: pseudo-rgbd train --config configs/train/7scenes-v1.yaml data.kind=rectified \
#   data.path=runs/rect7s data.frames=none 'data.val_path=$DATA/7scenes-redkitchen' train.out_dir=runs/7scenes-dp
data:
  kind: sequence  # a 7-Scenes folder read by open_sequence
  path: $DATA/7scenes-redkitchen  # $DATA = the shared data folder
  frames: "0:800"  # training frames: the project's split allows 0-799 only
  val_frames: "800:1000:10"  # monitoring only
  skip: 8  # k: snippets [t-8, t, t+8]
  width: 160  # 640x480 -> 160x128
  height: 128  # multiple of 32
  static_threshold: 1.0  # drop snippets with (nearly) no image change
augment:
  enabled: true  # scale-crop, flip, colour jitter with K in step
model:
  version: v2  # v1 | v2 (ARN rectifies the references during training) | v3 (pseudo-depth losses)
  num_layers: 18  # ResNet-18 encoders (from scratch)
  width: 0.25  # channel multiplier of the depth/pose encoders
  min_depth: 0.1  # sigmoid -> depth range (model units)
  max_depth: 100.0  # upper end of the depth range
loss:
  photo: 1.0  # alpha (thesis eq. 4.1)
  smooth: 0.1  # beta
  geometry: 0.5  # gamma
  use_auto_mask: true  # removes the purely rotational pairs left stationary after the ARN warp (§4.5.2)
v2:
  num_layers: 18  # ARN encoder: ResNet-18 on the 6-channel image pair
  width: 0.25  # ARN encoder width multiplier (as the pose net here)
  out_scale: 0.01  # rotation output scale (as the PoseNet)
  input_scale: 0.5  # the pair is resized by this before the ARN (sc_depth_pl)
  rt_weight: 0.5  # weight of the rotation-triplet loss L_RT (thesis 0.5)
  rc_weight: 0.1  # weight of the rotation-consistency loss L_RC (thesis 0.1)
  rt_margin: 0.05  # L_RT margin (sc_depth_pl 0.05 with elementwise; the thesis states 0.5 with norm)
  rt_reduction: elementwise  # elementwise (sc_depth_pl) | norm (thesis eq. 4.8)
  rc_mode: rot1  # rot1 (thesis: target Rot1 on (I_b', I_b)) | random (known random rotation of I_b)
  rc_detach_target: true  # Rot1 is the ground truth of Rot3 (no gradient through it)
  rc_min_rot: 0.02  # L_RC is constant while mean|Rot1| <= this (rad), as sc_depth_pl
  rc_random_deg: 5.0  # random mode: per-axis rotation range (deg)
optim:
  lr: 3.0e-4  # as configs/train/7scenes-v1.yaml (from-scratch CPU budget)
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/7scenes-v2  # checkpoints + metrics.jsonl + previews (git-ignored)
  max_minutes: 70  # CPU time budget
  ckpt_every: 100  # iterations between checkpoints
  val_every: 250  # iterations between validations
  log_every: 10  # iterations between train records (also logs rot_before / rot_after)
  preview_every: 250  # iterations between depth previews
  num_threads: 1  # 1 thread on the shared 2-core machine
val:
  max_snippets: 20  # validation snippets
  max_depth: 10.0  # depth metrics cap (metres)
