# A driving model for generated streets, to measure pseudo-RGBD on a generated street it never saw (the bench
# issue's street row: `bench kitti` on `synth street --seed 5`). SC-Depth V1 fine-tuned from models/kitti on
# generated streets of seeds 31-42 (100 frames each), with their exact depth as extra supervision
# (data.depth_supervision; scale-invariant, so the network keeps models/kitti's depth units and the driving
# preset's thresholds stay valid). Held out: every street seed below 30 (the benchmarks, tests and development
# runs use seeds 2-11) and the validation seed 102. No real depth is used. Not shipped (a measuring model).
#   pseudo-rgbd train --config configs/train/street.yaml --export runs/street-export   (resumes from train.out_dir)
# Keys not listed take configs/train/default.yaml.
data:
  kind: synthetic  # frames from pseudo_rgbd.synth.generate at the training size
  synth_kind: street  # driving, 1 m per frame at 10 fps
  synth_frames: 100  # frames per generated sequence
  synth_seeds: [31, 32, 33, 34, 35, 36, 37, 38, 39, 40, 41, 42]  # training streets
  synth_val_seed: 102  # validation street (exact depth: AbsRel in metrics.jsonl)
  skip: 1  # 1 m between frames, as KITTI's ~0.6-1 m
  width: 416  # as models/kitti and the bench streets (416x128)
  height: 128  # multiple of 32
  static_threshold: 1.0  # drop snippets with (nearly) no image change
  depth_supervision: true  # the generator's exact depth supervises every target frame
model:
  version: v1  # SC-Depth V1, as models/kitti (its weights are the init)
  num_layers: 18  # ResNet-18 encoders
  width: 0.25  # channel multiplier, as models/kitti
  min_depth: 0.1  # sigmoid -> depth range (model units)
  max_depth: 100.0  # upper end of the depth range
optim:
  lr: 1.0e-4  # fine-tuning (thesis 1e-4)
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/street  # checkpoints + metrics.jsonl + previews (git-ignored)
  init: models/kitti  # real driving features and models/kitti's depth units
  max_minutes: 50  # CPU time budget (training wall time, summed over resumes)
  ckpt_every: 50  # iterations between checkpoints
  val_every: 100  # iterations between validations
  log_every: 10  # iterations between train records
  preview_every: 0  # no previews
  num_threads: 1  # the shared 2-core machine: the SLAM measurements run beside it
  depth_sup_weight: 1.0  # the depth loss beside the photometric one
  depth_sup_lambda: 1.0  # scale-free: the exact depth teaches shape, not metres (the init's units stay)
val:
  max_snippets: 20  # validation snippets of seed 102
  max_depth: 80.0  # depth metrics cap (metres)
