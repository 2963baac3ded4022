# SC-DepthV3 on synthetic rooms with independently moving objects: the V3 side of the moving-object comparison,
# identical to configs/train/synthetic-moving.yaml (same data, init models/synthetic, 20 min) except for the
# V3 losses (thesis ch. 5: model.version v3, loss.smooth 0, auto-mask and per-pixel minimum, section v3).
# Teacher: `standin`, a distorted copy of the generator's exact depth (pseudo_rgbd.learning.teacher: random
# monotonic scale-and-shift in inverse depth, blur, noise) standing in for a single-image network such as
# LeReS, which, like it, sees a moving box as a static one. Keys not listed take configs/train/default.yaml.
data:
  kind: synthetic  # frames from pseudo_rgbd.synth.generate at the training size
  synth_kind: room  # indoor handheld loop, 30 fps
  synth_frames: 200  # frames per sequence
  synth_seeds: [1, 2, 3, 4]  # training scenes (the comparison scores seed 100)
  synth_val_seed: 100  # validation scene, also the evaluation scene of tools/compare_moving.sh
  synth_moving: 4  # independently moving boxes per sequence
  skip: 2  # k: ~6 cm baseline
  width: 128  # as models/synthetic
  height: 96  # multiple of 32
  static_threshold: 1.0  # drop snippets with (nearly) no image change
augment:
  enabled: true  # scale-crop, flip, colour jitter with K in step
model:
  version: v3  # SC-DepthV3 (pseudo-depth losses, section v3)
  num_layers: 18  # as models/synthetic (its weights are the init)
  width: 0.25  # channel multiplier
  min_depth: 0.1  # sigmoid -> depth range in model units
  max_depth: 100.0  # upper end of the depth range
loss:
  photo: 1.0  # alpha (eq. 5.13)
  geometry: 0.5  # beta
  smooth: 0.0  # the normal matching loss L_N replaces the smoothness loss (5.3.4)
  use_auto_mask: true  # auto-mask (5.3.1)
  per_pixel_min: true  # per-pixel minimum reprojection over the references (5.3.1)
v3:
  rank_normalize: none  # raw depth in L_CDR, as when tools/compare_moving.sh was measured (session 4)
  teacher: standin  # stand-in teacher from the exact depth (see the header)
optim:
  lr: 2.0e-4  # fine-tuning rate (models/synthetic trained at 5e-4)
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/synthetic-moving-v3  # checkpoints + metrics.jsonl + previews (git-ignored)
  init: models/synthetic  # start from the shipped static-room model
  max_minutes: 20  # CPU budget, equal for V1 and V3
  pose_source: gt  # exact generator poses, as models/synthetic
  ckpt_every: 50  # iterations between checkpoints
  val_every: 100  # iterations between validations
  log_every: 10  # iterations between train records
  preview_every: 200  # iterations between depth previews
  num_threads: 1  # the two runs of the comparison share the 2-core machine
val:
  max_snippets: 20  # validation snippets of the seed-100 sequence
  max_depth: 10.0  # depth metrics cap (metres)
