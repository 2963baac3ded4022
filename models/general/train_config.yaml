data:  # Where the training snippets come from and how frames are prepared.
  kind: mix  # sequence (any open_sequence input) | sc_depth_pl (training/<scene>/*.jpg) | synthetic | rectified (pseudo-rgbd rectify output) | mix (the list data.sources)
  path: ''  # video file, image folder, 7-Scenes/TUM/KITTI folder or sc_depth_pl root; leading $DATA = shared data
  calib: null  # calibration file (--calib), needed for a plain video/image folder
  frames: null  # training frames START:STOP:STEP of the sequence (None = all)
  val_path: null  # validation sequence (None = same as path)
  val_frames: null  # validation frames of val_path (None = no validation snippets)
  skip: 1  # frame gap k: snippets are frames [t-k, t, t+k]
  width: 192  # training image width (pixels); frames are resized to it, K scaled
  height: 128  # training image height (pixels)
  static_threshold: 1.0  # drop a snippet if mean |I_t - I_ref| (0..255) of a ref is below this
  preload: true  # keep resized frames in memory (small sets, fast CPU); false = decode on demand
  synth_kind: room  # synthetic: scene kind for pseudo_rgbd.synth.generate
  synth_frames: 120  # synthetic: frames per generated sequence
  synth_seeds: [1, 2, 3]  # synthetic: training seeds (demo uses 0)
  synth_val_seed: 100  # synthetic: seed of the validation sequence
  synth_moving: 0  # synthetic: independently moving objects in every generated sequence
  synth_focal: []  # synthetic: fx / width of each seed in turn (cycled; [] = 0.78125)
  depth_supervision: false  # supervise the depth of training targets with the source's exact depth (synthetic data; scale-invariant log loss, weight train.depth_sup_weight; not SC-Depth)
  teacher_depth: ''  # exported model folder whose depth of each training target supervises it (self-distillation: keeps a fine-tuned model's depth of this real source where the teacher had it; same loss as depth_supervision; no labels), "" = none
  sparse_depth: ''  # .npz of label-free sparse depth targets from a SLAM pass over this sequence (learning/sparse_depth.py; run --adapt writes it): same loss as depth_supervision, "" = none
  sources: [{frames: '0:800', kind: sequence, path: $DATA/7scenes-redkitchen, skip: 8, teacher_depth: models/7scenes}, {depth_supervision: true, kind: synthetic, skip: 2, synth_focal: [0.55, 0.78125, 1.0, 1.2], synth_frames: 120, synth_kind: room, synth_seeds: [11, 12, 13, 14, 15, 16, 17, 18], synth_val_seed: 100}, {depth_supervision: true, kind: synthetic, skip: 4, synth_focal: [0.7, 1.0, 0.55], synth_frames: 100, synth_kind: handheld, synth_seeds: [21, 22, 23, 24, 25, 26], synth_val_seed: 101}, {depth_supervision: true, kind: synthetic, skip: 1, synth_focal: [0.6, 0.9, 1.2], synth_frames: 100, synth_kind: street, synth_seeds: [31, 32, 33, 34, 35, 36], synth_val_seed: 102}]  # mix: one mapping of data.* keys per source (kind, path, frames, synth_*, skip ...); width/height/static_threshold/preload are the mix's own
augment:  # Augmentations applied identically to the 3 frames of a snippet; K follows the image.
  enabled: true  # master switch (validation never augments)
  scale_max: 1.5  # random up-scale in [1, scale_max] then random crop back to the training size
  flip_prob: 0.5  # probability of a horizontal flip
  brightness: 0.2  # colour jitter: brightness factor drawn in [1-b, 1+b]
  contrast: 0.2  # colour jitter: contrast factor drawn in [1-c, 1+c]
  saturation: 0.2  # colour jitter: saturation factor drawn in [1-s, 1+s]
  grayscale_prob: 0.25  # probability of a grey snippet (luma in all 3 channels): monochrome cameras such as KITTI's image_0
model:  # Depth and pose network sizes and the depth range of the sigmoid output.
  version: v2  # v1 (SC-Depth) | v2 (+ Auto-Rectify Network, section v2) | v3 (+ pseudo-depth losses, section v3)
  num_layers: 18  # ResNet depth of both encoders (18 or 34/50 where supported)
  width: 0.25  # channel width multiplier of the encoders (1.0 = standard ResNet)
  min_depth: 0.1  # depth of sigmoid = 1 (model units)
  max_depth: 100.0  # depth of sigmoid = 0 (model units)
loss:  # SC-Depth V1 loss (thesis eq. 3.1) weights and switches.
  photo: 1.0  # alpha: photometric loss weight
  smooth: 0.1  # beta: edge-aware smoothness weight
  geometry: 0.5  # gamma: geometry consistency weight
  use_ssim: true  # photometric loss = 0.15 L1 + 0.85 (1-SSIM)/2
  use_mask: true  # self-discovered mask M_s = 1 - D_diff re-weights the photometric loss
  use_auto_mask: true  # auto-mask M_a drops pixels the identity warp explains better
  use_geometry: true  # add L_G to the total (off: reported only)
  per_pixel_min: false  # per-pixel minimum over the two references (monodepth2 style; not thesis V1)
  ssim_window: 3  # SSIM patch size (thesis 3x3)
  l1_weight: 0.15  # lambda of thesis eq. 3.2 (L1 share of the photometric loss)
  smooth_on: disparity  # smoothness on mean-normalised "disparity" or on "depth" (sc_depth_pl code)
optim:  # Adam optimiser.
  lr: 0.0001  # learning rate (thesis: 1e-4)
  beta1: 0.9  # Adam beta1
  beta2: 0.999  # Adam beta2
  weight_decay: 0.0  # L2 weight decay
  batch_size: 4  # snippets per iteration per process
  grad_clip: 0.0  # clip the global gradient norm to this (0 = off)
train:  # Loop length, budgets, logging, checkpointing, reproducibility.
  out_dir: runs/general-distill-b  # checkpoints, metrics.jsonl, previews/ go here
  init: models/7scenes  # start from these weights: a training checkpoint or a model folder with weights.pt
  max_iterations: 200000  # stop after this many optimiser iterations
  max_minutes: 60.0  # stop gracefully after this much training wall time, summed over resumes (0 = off)
  ckpt_every: 50  # write last.ckpt every N iterations (and always at the end)
  val_every: 250  # validate every N iterations (and at the end); 0 = only at the end
  log_every: 10  # append a train record to metrics.jsonl every N iterations
  preview_every: 250  # write a colourised depth PNG every N iterations (0 = off)
  seed: 0  # seeds torch/numpy/random, the data order and the augmentations
  num_threads: 1  # torch.set_num_threads (CPU)
  num_workers: 0  # DataLoader worker processes (0 = in the main process)
  device: auto  # auto (cuda if available else cpu) | cpu | cuda | cuda:N
  max_bad_steps: 20  # this many NaN/Inf losses or gradients in a row stop training with an error
  pose_source: net  # net (SC-Depth, self-supervised) | gt: warp with the data's exact poses and train the pose net on them (not SC-Depth; see learning/pose_supervision.py)
  pose_sup_weight: 1.0  # weight of the L1 pose loss when pose_source is gt
  depth_sup_weight: 1.0  # weight of the scale-invariant log depth loss on data.depth_supervision sources
  depth_sup_lambda: 1.0  # its variance share (Eigen et al. 2014): 1 = fully scale-invariant, 0 = plain log L2
val:  # Validation on held-out snippets: photometric loss, and depth metrics where GT depth exists.
  max_snippets: 10  # evenly sub-sample the validation snippets to at most this many
  min_depth: 0.1  # depth metrics: ignore GT below this (metres)
  max_depth: 10.0  # depth metrics: ignore GT above this and cap predictions at it (metres)
v2:  # ARN network and loss settings (config section ``v2``; thesis §4.5, weights §4.6.1).
  num_layers: 18  # ResNet depth of the ARN encoder
  width: 0.25  # ARN encoder width multiplier (1.0 = standard ResNet-18)
  out_scale: 0.01  # rotation output scale (as the PoseNet's x0.01)
  input_scale: 1.0  # the image pair is resized by this before the encoder (sc_depth_pl: 0.5)
  rt_weight: 0.5  # weight of L_RT (thesis 0.5)
  rc_weight: 0.1  # weight of L_RC (thesis 0.1)
  rt_margin: 0.05  # L_RT margin delta (sc_depth_pl 0.05 with elementwise; thesis 0.5 with norm)
  rt_reduction: elementwise  # elementwise (sc_depth_pl) | norm (thesis eq. 4.8, per-pair L1 norms)
  rc_mode: rot1  # rot1 (thesis: I_b' warped by Rot1, target Rot1) | random (known random rotation)
  rc_detach_target: true  # treat Rot1 as ground truth (no gradient through the target)
  rc_min_rot: 0.02  # rot1 mode: L_RC is the constant rc_min_rot while mean|Rot1| <= this (rad)
  rc_random_deg: 5.0  # random mode: per-axis rotation drawn uniformly in +-this (degrees)
  init_from_pose: true  # with train.init (weights without an ARN): start the ARN from that PoseNet
v3:  # SC-DepthV3 settings (config section ``v3``; thesis §5.3, weights eq. 5.13).
  teacher: ''  # pseudo-depth source: model.onnx | folder of .npy/16-bit .png | standin (tests/measurements)
  teacher_output: inverse_depth  # what the teacher outputs: depth | inverse_depth (MiDaS/DPT-like)
  standin_noise_length: 0.0  # teacher standin only: its noise varies over this many px at 640 wide (0 = per pixel)
  normal_weight: 0.1  # gamma: normal matching loss L_N (replaces the smoothness loss)
  rank_weight: 0.1  # delta: confident depth ranking loss L_CDR (DRR)
  ern_weight: 0.1  # epsilon: edge-aware relative normal loss L_ERN
  tau: 0.15  # ranking tolerance: pairs with 1/(1+tau) < p*_a/p*_b < 1+tau are ignored
  rank_normalize: mean  # L_CDR on depth / its image mean (scale-invariant) | zscore (standardised log depth) | none (raw, sc_depth_pl)
  rank_form: softplus  # L_CDR phi: softplus (eq. 5.9) | log_hinge (max(0, margin - l*(log d_a - log d_b)), bounded)
  rank_margin: 0.05  # log_hinge: log-depth margin at which an ordered pair stops contributing
  dynamic_ratio: 0.2  # lowest fraction of M_s treated as dynamic
  global_ratio: 0.1  # random global pairs per image, as a fraction of H*W
  ern_anchors: 1000  # edge anchors per image and edge map (image edges, pseudo-normal edges)
  ern_min_dist: 3  # edge-guided sampling: min distance (px) of the 4 points from the anchor
  ern_max_dist: 20  # edge-guided sampling: max distance (px, exclusive)
  edge_threshold: 0.1  # an edge is a Sobel magnitude >= this fraction of the image's maximum
