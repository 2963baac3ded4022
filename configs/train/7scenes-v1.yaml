# Shipped model models/7scenes-v1: SC-Depth V1 trained from scratch on 7-Scenes redkitchen frames 0-799 only
# (frames 800-999 are the held-out depth evaluation set), the V1 baseline of models/7scenes (V2) and
# models/7scenes-v3, and the stage 1 of both. Sized for CPU training on a busy 2-core machine, in two stages
# (tools/train_shipped_models.sh 7scenes-v1): this config (70 minutes), then 85 more minutes from those weights
# with `train.init=models/7scenes-v1 train.out_dir=runs/7scenes-v1-cont train.max_minutes=85`. The measured
# speed and metrics are in models/7scenes-v1/model.json (training.init: stage 1) and its metrics logs (the
# folder was models/7scenes until session 15: the paths recorded in it are those of its training).
# Keys not listed here take the defaults of configs/train/default.yaml.
data:
  kind: sequence  # a 7-Scenes folder read by open_sequence (colour, depth in mm, poses)
  path: $DATA/7scenes-redkitchen  # $DATA = the shared data folder (PSEUDO_RGBD_DATA or ../shared/data)
  frames: "0:800"  # training frames: the project's split allows 0-799 only
  val_frames: "800:1000:10"  # monitoring only (the last checkpoint is shipped, no model selection on it)
  skip: 8  # k: 30 Hz handheld, median baseline 5.5 cm / 3.2 deg between t and t+8
  width: 160  # 640x480 -> 160x128 (CPU budget; K scaled anisotropically)
  height: 128  # multiple of 32
  static_threshold: 1.0  # drop snippets with (nearly) no image change
augment:
  enabled: true  # scale-crop, flip, colour jitter with K in step
model:
  num_layers: 18  # ResNet-18 encoders (no ImageNet weights: trained from scratch)
  width: 0.25  # channel multiplier: small enough for CPU training, model folder ~ few MB
  min_depth: 0.1  # sigmoid -> depth range in model units (thesis 0.1..100)
  max_depth: 100.0  # upper end of the depth range (model units)
optim:
  lr: 3.0e-4  # deviation from the thesis 1e-4: from-scratch training must converge within the time budget
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/7scenes-v1  # checkpoints + metrics.jsonl + previews (git-ignored)
  max_minutes: 70  # CPU time budget (training wall time, summed over resumes)
  ckpt_every: 100  # iterations between checkpoints
  val_every: 250  # iterations between validations
  log_every: 10  # iterations between train records in metrics.jsonl
  preview_every: 250  # iterations between depth previews
  num_threads: 1  # measured: 1 thread beats 2 when the 2 cores are shared with other jobs
val:
  max_snippets: 20  # 20 validation snippets (targets 810..980)
  max_depth: 10.0  # depth metrics cap (metres), as the 7-Scenes evaluation
