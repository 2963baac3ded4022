# Shipped model models/synthetic (used by the demo): trained from scratch on rendered 'room' sequences of
# pseudo_rgbd.synth with seeds 1..4 (the demo renders seed 0, so it never sees its test scene); seed 100 is
# the validation sequence, with exact GT depth. NOT purely self-supervised: train.pose_source is gt, i.e. the
# views are warped with the generator's exact poses and the pose net is trained on them, while depth is learned
# by the V1 photometric + geometry losses. Measured: self-supervised (pose_source net) from scratch collapsed
# to a constant depth within 600 iterations on this CPU budget (val AbsRel 0.315 = constant prediction).
# Keys not listed here take the defaults of configs/train/default.yaml.
data:
  kind: synthetic  # frames come from pseudo_rgbd.synth.generate, rendered directly at the training size
  synth_kind: room  # indoor handheld loop, 30 fps, ~3 cm per frame
  synth_frames: 200  # frames per sequence (one ~6 m loop)
  synth_seeds: [1, 2, 3, 4]  # training scenes/paths (demo uses seed 0)
  synth_val_seed: 100  # validation scene/path
  skip: 2  # k: ~6 cm baseline
  width: 128  # 4:3 like the demo's 320x240 video
  height: 96  # multiple of 32
  static_threshold: 1.0  # drop snippets with (nearly) no image change
augment:
  enabled: true  # scale-crop, flip, colour jitter with K in step
model:
  num_layers: 18  # ResNet-18 encoders, from scratch
  width: 0.25  # channel multiplier for CPU training
  min_depth: 0.1  # sigmoid -> depth range in model units (thesis 0.1..100)
  max_depth: 100.0  # upper end of the depth range (model units)
optim:
  lr: 5.0e-4  # deviation from the thesis 1e-4 for the short from-scratch budget
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/synthetic  # checkpoints + metrics.jsonl + previews (git-ignored)
  max_minutes: 35  # CPU time budget (training wall time, summed over resumes)
  pose_source: gt  # exact generator poses warp the views and supervise the pose net (see header)
  ckpt_every: 50  # iterations between checkpoints
  val_every: 100  # iterations between validations
  log_every: 10  # iterations between train records
  preview_every: 100  # iterations between depth previews
  num_threads: 1  # measured: 1 thread beats 2 on the shared 2-core machine
val:
  max_snippets: 20  # validation snippets of the seed-100 sequence
  max_depth: 10.0  # depth metrics cap (metres)
