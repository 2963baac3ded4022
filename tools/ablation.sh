#!/usr/bin/env bash
# Ablation of the SC-Depth V1 losses (thesis Table 3.2) on 7-Scenes redkitchen with an equal budget:
# the full V1 loss, without L_G (loss.use_geometry=false: D_diff and M_s are still computed), without M_s
# (loss.use_mask=false) and without M_a (loss.use_auto_mask=false); each trained from scratch on frames
# 0-799 for ITERS iterations (default 800, same seed and data order), then scored on frames 800:1000:5:
# `eval depth` (median-scaled AbsRel, d1) and `eval consistency` (one global scale: scale_cv, fitness).
#   tools/ablation.sh [ITERS]        -> runs/ablation/NAME/{last.ckpt,model/,depth.json,consistency.json}
#   INIT=runs/7scenes-stage1 LR=1e-4 OUT=runs/ablation-s2 tools/ablation.sh 1000
#                                    (each variant fine-tuned from the same trained weights instead; LR: optim.lr)
#   NAMES="full no_lg" tools/ablation.sh ...   (a subset, e.g. two halves in parallel: one thread each)
# Rerunning resumes each training from its last checkpoint; the table is printed at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
ITERS=${1:-800}
DATA=${PSEUDO_RGBD_DATA:-../shared/data}/7scenes-redkitchen
OUT=${OUT:-runs/ablation}
EXTRA="${INIT:+train.init=$INIT} ${LR:+optim.lr=$LR}"
export OMP_WAIT_POLICY=PASSIVE
declare -A SET=([full]="" [no_lg]="loss.use_geometry=false" [no_ms]="loss.use_mask=false" [no_ma]="loss.use_auto_mask=false")
for name in ${NAMES:-full no_lg no_ms no_ma}; do
  out=$OUT/$name
  mkdir -p "$out"
  echo "[$name] train $ITERS iterations ($(date -u +%H:%M:%S))"
  # shellcheck disable=SC2086
  $PY -m pseudo_rgbd train --config configs/train/7scenes-v1.yaml train.out_dir=$out train.max_minutes=0 \
    train.max_iterations="$ITERS" train.preview_every=0 ${SET[$name]} $EXTRA --export "$out/model" >> "$out/train.log" 2>&1
  $PY -m pseudo_rgbd eval depth --model "$out/model" --data "$DATA" --frames 800:1000:5 --max-depth 10 \
    --json "$out/depth.json" --threads 1 > /dev/null
  $PY -c "from pseudo_rgbd.eval.depth_model import evaluate_consistency as e; \
e('$out/model', '$DATA', '800:1000:5', num_threads=1, json='$out/consistency.json', progress=False)"
done
$PY - "$OUT" <<'PY'
import json
import sys
from pathlib import Path
print(f"{'variant':8} {'AbsRel':>7} {'d1':>6} {'scale_cv':>8} {'fitness':>7} {'rmse_m':>7} {'train_s':>7}")
for n in ("full", "no_lg", "no_ms", "no_ma"):
    d = Path(sys.argv[1]) / n
    if not (d / "consistency.json").is_file():
        continue  # not run (NAMES) or not finished
    m, c = json.loads((d / "depth.json").read_text()), json.loads((d / "consistency.json").read_text())
    ends = [json.loads(l) for l in (d / "metrics.jsonl").read_text().splitlines() if '"end"' in l]
    print(f"{n:8} {m['abs_rel']:7.4f} {m['a1']:6.4f} {c['scale_cv']:8.4f} {c['fitness']:7.4f} "
          f"{c['inlier_rmse']:7.4f} {ends[-1]['elapsed_s'] if ends else float('nan'):7.0f}")
PY
