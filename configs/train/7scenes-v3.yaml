# SC-DepthV3 on 7-Scenes redkitchen frames 0-799 = configs/train/7scenes-v1.yaml + pseudo-depth losses
# (thesis ch. 5): model.version v3 and the section v3 (= pseudo_rgbd.learning.v3_losses.V3Config), with
# auto-mask and per-pixel minimum (below). Keys not listed take configs/train/default.yaml.
# Shipped models/7scenes-v3: two stages of the same budget as models/7scenes-v1 (tools/train_shipped_models.sh
# 7scenes-v1 7scenes 7scenes-v3): V1's stage 1 (configs/train/7scenes-v1.yaml, 4327 iterations, kept as
# runs/7scenes-stage1), then this config with `train.init=runs/7scenes-stage1 train.max_iterations=3327
# optim.lr=1.0e-4 v3.teacher=models/7scenes/depth.onnx v3.teacher_output=depth` (V1's stage-2 iterations; lr 1e-4,
# the thesis' rate: at 3e-4 the stage-2 validation AbsRel rose from 0.161 to 0.213 after 1750 iterations). Its
# teacher is this project's V2 model, self-supervised on the same frames 0-799: no 7-Scenes depth enters it.
# On 800:1000:5: AbsRel 0.130 / d1 0.782 (V1 0.176, the teacher 0.125). Without the LSR normal terms
# (normal_weight 0, ern_weight 0) the same stage gave 0.149 / 0.741, and 0.152 / 0.771 with twice the iterations;
# the earlier stand-in-taught V3, which saw the Kinect depth through its teacher, had 0.135.
# Without train.init it trains V3 from scratch at the lr below.
# Deviations from eq. 5.13:
# - V1's smoothness stays on (loss.smooth 0.1; the thesis has 0 with L_N, §5.3.4). With the stand-in teacher the
#   full thesis V3 (normal 0.1, ern 0.1, smooth 0, softplus ranking) reached AbsRel 0.184 against V1's 0.180: the
#   stand-in's per-pixel noise put its plane normals ~70 deg off; a real teacher's normals are smooth.
# - L_CDR as a bounded hinge on log depth (rank_form log_hinge, rank_margin 0.3): with eq. 5.9's softplus the
#   ranking loss kept stretching the depth range after ~2000 iterations (validation AbsRel 0.149 at 1750,
#   then 0.379 held-out while the depth grew 2.3x); the hinge stops pushing pairs already ordered by 0.3 in
#   log depth (margins 0.05 / 0.15 were worse at equal iterations, 0.6 collapsed after 1000; stand-in teacher).
# The teacher: a model folder's depth.onnx (v3.teacher_output=depth), or one you bring:
#   pseudo-rgbd train --config configs/train/7scenes-v3.yaml --teacher path/to/depth_model.onnx
# (MiDaS/DPT/LeReS-like, input NCHW RGB in [0,1]; v3.teacher_output=depth for LeReS-style depth outputs) or
# --teacher FOLDER of per-frame maps (.npy / 16-bit .png, frame number in the name). Its map of every training
# target is computed once at start-up. `--teacher standin` fakes a teacher from the Kinect depth: for tests
# and measurements only (it carries the sensor's ordinal depth of the training frames).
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
  enabled: true  # scale-crop, flip, colour jitter: the pseudo depth must get the same crop/flip as the image
model:
  version: v3  # v1 | v2 | v3
  num_layers: 18  # ResNet-18 encoders (from scratch)
  width: 0.25  # channel multiplier
  min_depth: 0.1  # sigmoid -> depth range (model units)
  max_depth: 100.0  # upper end of the depth range
loss:
  photo: 1.0  # alpha (eq. 5.13)
  geometry: 0.5  # beta
  smooth: 0.1  # V1's smoothness kept: the LSR terms are off (header); the thesis has 0 with L_N (§5.3.4)
  use_auto_mask: true  # auto-mask (§5.3.1)
  per_pixel_min: true  # per-pixel minimum reprojection over the references (§5.3.1)
v3:
  teacher: ""  # REQUIRED: model.onnx | folder of maps | standin (tests/measurements only)
  teacher_output: inverse_depth  # what the teacher outputs: depth (LeReS) | inverse_depth (MiDaS/DPT)
  normal_weight: 0.1  # gamma: normal matching loss L_N (eq. 5.11; the thesis' 0.1)
  rank_weight: 0.1  # delta: confident depth ranking loss L_CDR (eq. 5.10)
  ern_weight: 0.1  # epsilon: edge-aware relative normal loss L_ERN (eq. 5.12; the thesis' 0.1)
  tau: 0.15  # ranking tolerance (pairs with ratio within 1 +- tau dropped)
  rank_normalize: mean  # depth / image mean in L_CDR: on raw depth the net grew its scale 15x (see v3_losses)
  rank_form: log_hinge  # bounded L_CDR (header); softplus = eq. 5.9
  rank_margin: 0.3  # log-depth margin of the hinge
  dynamic_ratio: 0.2  # lowest 20% of M_s are dynamic
  global_ratio: 0.1  # random global pairs per image (fraction of H*W)
  ern_anchors: 1000  # edge anchors per image and edge map
  ern_min_dist: 3  # edge-guided sampling distance range (px) ...
  ern_max_dist: 20  # ... exclusive upper end
  edge_threshold: 0.1  # Sobel magnitude >= this fraction of the image maximum is an edge
optim:
  lr: 3.0e-4  # as configs/train/7scenes-v1.yaml
  batch_size: 4  # snippets per iteration
train:
  out_dir: runs/7scenes-v3  # checkpoints + metrics.jsonl + previews (git-ignored)
  max_minutes: 70  # CPU time budget
  ckpt_every: 100  # iterations between checkpoints
  val_every: 250  # iterations between validations
  log_every: 10  # iterations between train records
  preview_every: 250  # iterations between depth previews
  num_threads: 1  # 1 thread on the shared 2-core machine
val:
  max_snippets: 20  # validation snippets
  max_depth: 10.0  # depth metrics cap (metres)
