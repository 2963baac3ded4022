#!/usr/bin/env bash
# SC-Depth V1 vs V3 on independently moving objects (issue: V2 ARN and V3 pseudo-depth, moving-object goal).
# 1. trains configs/train/synthetic-moving.yaml (V1) and synthetic-moving-v3.yaml (V3) side by side, one thread
#    each, the same init (models/synthetic), data and time budget; both resume from runs/synthetic-moving-v*/ and
#    stop at once when their budget is spent, so re-running only re-scores. TRAIN=0 skips this step.
# 2. renders an unseen room (seed 200, 4 moving boxes, 320x240, with masks/) and scores models/synthetic (the
#    init), V1 and V3 with `eval depth` on all pixels, on the moving-box pixels (--mask-dir) and outside them
#    (--outside); the median scale always comes from the whole image. JSON per model and region in $OUT.
#   tools/compare_moving.sh            (OUT=runs/compare-moving)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-runs/compare-moving}
export OMP_WAIT_POLICY=PASSIVE
mkdir -p "$OUT"
if [ "${TRAIN:-1}" = 1 ]; then
  $PY -m pseudo_rgbd train --config configs/train/synthetic-moving.yaml --export "$OUT/v1" > "$OUT/train_v1.log" 2>&1 &
  $PY -m pseudo_rgbd train --config configs/train/synthetic-moving-v3.yaml --export "$OUT/v3" > "$OUT/train_v3.log" 2>&1 &
  wait
fi
SEQ="$OUT/room-seed200-moving4"
[ -f "$SEQ/rgb.txt" ] || $PY -m pseudo_rgbd synth room --out "$SEQ" --frames 200 --seed 200 --moving 4 --format tum > /dev/null 2>&1
for m in init v1 v3; do
  model="$OUT/$m"; [ "$m" = init ] && model=models/synthetic
  for region in all moving static; do
    extra=(); [ "$region" = moving ] && extra=(--mask-dir "$SEQ/masks")
    [ "$region" = static ] && extra=(--mask-dir "$SEQ/masks" --outside)
    $PY -m pseudo_rgbd eval depth --model "$model" --data "$SEQ" --frames 0:200:2 --max-depth 10 "${extra[@]}" \
      --json "$OUT/eval_${m}_${region}.json" --threads 2 > /dev/null 2>&1
  done
done
$PY - "$OUT" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
print("iters: training iterations of the init model, fine-tuning iterations of V1 / V3")
print(f"{'model':6} {'iters':>5} | " + " | ".join(f"{r + ' AbsRel':>14} {'d1':>6}" for r in ("all", "moving", "static")))
for m in ("init", "v1", "v3"):
    log = Path("models/synthetic/metrics.jsonl") if m == "init" else out / m / "metrics.jsonl"
    its = [json.loads(l).get("iteration", 0) for l in log.read_text().splitlines()] if log.is_file() else [0]
    ev = {r: json.loads((out / f"eval_{m}_{r}.json").read_text()) for r in ("all", "moving", "static")}
    cells = [f"{e['abs_rel']:14.4f} {e['a1']:6.4f}" for e in ev.values()]
    print(f"{m:6} {max(its):5d} | " + " | ".join(cells) + f"   ({ev['moving']['n_images']} images with moving pixels)")
PY
