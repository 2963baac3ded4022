# SC-Depth V1 on synthetic rooms with independently moving objects: the V1 side of the issue's moving-object
# comparison (V3 side: configs/train/synthetic-moving-v3.yaml, the same data, init and time budget; run both
# and score them with tools/compare_moving.sh). Both fine-tune models/synthetic (trained on the static rooms
# of seeds 1..4) on the same seeds with 4 moving boxes each; poses come from the generator as for
# models/synthetic (train.pose_source gt), so the moving boxes are the only violation of the static-scene
# assumption of the photometric and geometry losses. Keys not listed take configs/train/default.yaml.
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
  version: v1  # SC-Depth V1
  num_layers: 18  # as models/synthetic (its weights are the init)
  width: 0.25  # channel multiplier
  min_depth: 0.1  # sigmoid -> depth range in model units
  max_depth: 100.0  # upper end of the depth range
optim:
  lr: 2.0e-4  # fine-tuning rate (models/synthetic trained at 5e-4)
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/synthetic-moving-v1  # checkpoints + metrics.jsonl + previews (git-ignored)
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
