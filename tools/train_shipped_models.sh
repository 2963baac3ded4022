#!/usr/bin/env bash
# Train, export and evaluate the shipped models one after the other (one training at a time: the CPU is small).
#   tools/train_shipped_models.sh [NAME ...]      (default: 7scenes-v1 7scenes kitti synthetic; also 7scenes-v3;
#   7scenes (V2) and 7scenes-v3 reuse the stage 1 of a 7scenes-v1 step when there is one; 7scenes-v3 is taught by
#   models/7scenes (train 7scenes first), or TEACHER=model.onnx TEACHER_OUTPUT=inverse_depth|depth; general
#   starts from and is taught by models/7scenes too)
# Each step resumes: rerunning after an interruption (even kill -9) continues from runs/NAME/last.ckpt, and a
# finished run (time budget spent) only re-exports. Logs: runs/NAME/train.log, runs/NAME/metrics.jsonl.
# Outputs: models/NAME/{depth.onnx,pose.onnx,model.json,weights.pt,train_config.yaml,metrics.jsonl}
# and, for 7scenes-v1, models/7scenes-v1/eval_depth_800-1000-5.json (frames 800:1000:5, median scaled, cap 10 m;
# tools/compare_versions.sh writes it for all three 7-Scenes models).
# kitti starts from the models/7scenes-v1 weights (train.init in configs/train/kitti.yaml): train 7scenes-v1 first.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
export OMP_WAIT_POLICY=PASSIVE  # measured: spinning OpenMP threads are very slow on shared cores
# V1's stage 1 (4327 iterations of configs/train/7scenes-v1.yaml) in runs/7scenes-stage1, the start of the V2
# and V3 stage 2: kept by the 7scenes-v1 step, else trained here
v1_stage1() {
  if [ ! -f runs/7scenes-stage1/weights.pt ]; then
    echo "[$1] stage 1 (V1, 4327 iterations) -> runs/7scenes-stage1 ($(date -u +%H:%M:%S))"
    $PY -m pseudo_rgbd train --config configs/train/7scenes-v1.yaml train.out_dir=runs/7scenes-s1 \
      train.max_iterations=4327 train.max_minutes=0 --export runs/7scenes-stage1 >> "runs/$1/train.log" 2>&1
  fi
}
names=("$@")
[ ${#names[@]} -eq 0 ] && names=(7scenes-v1 7scenes kitti synthetic)
for name in "${names[@]}"; do
  mkdir -p "runs/$name"
  if [ "$name" = 7scenes ]; then
    # the default 7-Scenes model, V2 = V1's stage 1 (as 7scenes-v3) + a V2 stage 2 of V1's stage-2 budget (3327
    # iterations) whose ARN starts from the stage-1 PoseNet (v2.init_from_pose, at the PoseNet's input size)
    v1_stage1 "$name"
    echo "[$name] stage 2 from runs/7scenes-stage1 -> models/$name ($(date -u +%H:%M:%S))"
    $PY -m pseudo_rgbd train --config configs/train/7scenes-v2.yaml train.init=runs/7scenes-stage1 \
      train.out_dir=runs/7scenes-v2-s2 train.max_iterations=3327 train.max_minutes=0 v2.init_from_pose=true \
      v2.input_scale=1.0 --export "models/$name" >> "runs/$name/train.log" 2>&1
    $PY tools/arn_residual.py runs/7scenes-v2-s2/last.ckpt --json "models/$name/arn_residual_rotation.json"
    du -sh "models/$name"
    continue
  fi
  if [ "$name" = 7scenes-v3 ]; then
    # V3 = V1's stage 1 + a stage 2 with the V3 losses (ranking + the thesis' normal terms, the config) of V1's
    # stage-2 budget (3327 iterations)
    v1_stage1 "$name"
    # V3's stage 2 at lr 1e-4 (the thesis' rate): at V1's 3e-4 its validation AbsRel rose from 0.161 to 0.213
    # between iterations 1750 and 2000
    echo "[$name] stage 2 from runs/7scenes-stage1 -> models/$name ($(date -u +%H:%M:%S))"
    $PY -m pseudo_rgbd train --config "configs/train/$name.yaml" train.init=runs/7scenes-stage1 \
      train.out_dir="runs/$name-cont" train.max_minutes=0 train.max_iterations=3327 \
      v3.teacher="${TEACHER:-models/7scenes/depth.onnx}" v3.teacher_output="${TEACHER_OUTPUT:-depth}" \
      optim.lr=1.0e-4 --export "models/$name" >> "runs/$name/train.log" 2>&1
    du -sh "models/$name"
    continue
  fi
  # wait for a training of this run started elsewhere (e.g. by hand with nohup) to finish first
  if [ -f "runs/$name/pid" ] && kill -0 "$(cat "runs/$name/pid")" 2>/dev/null; then
    echo "[$name] waiting for running training pid $(cat "runs/$name/pid")"
    while kill -0 "$(cat "runs/$name/pid")" 2>/dev/null; do sleep 30; done
  fi
  echo "[$name] train + export -> models/$name ($(date -u +%H:%M:%S))"
  $PY -m pseudo_rgbd train --config "configs/train/$name.yaml" --export "models/$name" >> "runs/$name/train.log" 2>&1 &
  echo $! > "runs/$name/pid"
  wait "$(cat "runs/$name/pid")"
  if [ "$name" = 7scenes-v1 ]; then
    rm -rf runs/7scenes-stage1 && cp -r models/7scenes-v1 runs/7scenes-stage1  # the V2 and V3 stage 2 start here
    # stage 2 of the shipped model: 85 more minutes from the stage-1 weights (fresh Adam state); model.json
    # training.init / total_iterations and init_metrics.jsonl record stage 1
    mkdir -p runs/7scenes-v1-cont
    echo "[$name] stage 2 (train.init=models/$name) -> models/$name ($(date -u +%H:%M:%S))"
    $PY -m pseudo_rgbd train --config configs/train/7scenes-v1.yaml train.init=models/7scenes-v1 \
      train.out_dir=runs/7scenes-v1-cont train.max_minutes=85 --export models/7scenes-v1 >> runs/7scenes-v1-cont/train.log 2>&1
    echo "[$name] eval depth 800:1000:5"
    $PY -m pseudo_rgbd eval depth --model models/7scenes-v1 --data "${PSEUDO_RGBD_DATA:-../shared/data}/7scenes-redkitchen" \
      --frames 800:1000:5 --max-depth 10 --json models/7scenes-v1/eval_depth_800-1000-5.json --threads 1 \
      | tee "runs/$name/eval_depth.txt"
  fi
  if [ "$name" = general ]; then  # what it saw and what it never saw, in words beside the training config
    $PY - <<'PYEOF'
import json
p = "models/general/model.json"
m = json.load(open(p))
m["trained_on"] = ("7-Scenes redkitchen frames 0-799 (self-supervised, plus the depth models/7scenes predicts for "
                   "them); generated rooms (seeds 11-18), handheld fast-rotation paths (21-26) and streets (31-36) "
                   "with their exact depth")
m["never_saw"] = ("any KITTI frame; 7-Scenes frames 800-999; every generated seed below 10 (the benchmarks' room, "
                  "handheld and street rows and the demo); no sensor depth or pose of a real image")
open(p, "w").write(json.dumps(m, indent=2) + "\n")
PYEOF
  fi
  du -sh "models/$name"
done
echo "done ($(date -u +%H:%M:%S))"
