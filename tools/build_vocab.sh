#!/usr/bin/env bash
# Rebuild the shipped ORB vocabulary models/vocab/orb_k10_L5.npz (k=10, L=5, seed 0; ~600k descriptors).
# Training data: 7-Scenes redkitchen frames 0-799 (every 4th; the training split), KITTI 07 frames 0-159
# (every 2nd) and the synthetic room / street sequences (every 2nd of 300 frames at 640x480).
# Mixing indoor, outdoor and synthetic data gave the best recall on data it was not trained on
# (see tools/eval_place_recognition.py and the loop-closing report).
set -euo pipefail
cd "$(dirname "$0")/.."
DATA="${PSEUDO_RGBD_DATA:-$(cd .. && pwd)/shared/data}"
exec .venv/bin/pseudo-rgbd vocab build \
  "$DATA/7scenes-redkitchen@0:800:4" \
  "$DATA/kitti-odometry/sequences/07@0:160:2" \
  "synth:room:300:640x480@0:300:2" "synth:street:300:640x480@0:300:2" \
  --k 10 --levels 5 --features 1000 --seed 0 --out "${1:-models/vocab/orb_k10_L5.npz}"
