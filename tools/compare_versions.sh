#!/usr/bin/env bash
# SC-Depth V1 / V2 / V3 on 7-Scenes redkitchen (issue: V2 ARN and V3 pseudo-depth): for each shipped model,
# models/7scenes-v1 (V1), models/7scenes (V2, the default) and models/7scenes-v3 (V3), `eval depth` on the
# held-out frames 800:1000:5 (median-scaled, cap 10 m) and
# `eval consistency` (one global scale), written to models/NAME/eval_depth_800-1000-5.json and
# eval_consistency_800-1000-5.json; then the validation AbsRel of each training log (frames 800:1000:10) at
# equal iterations, and the trained ARN's residual rotation against the dataset poses (tools/arn_residual.py).
#   tools/compare_versions.sh [ITERATION]     (default: the smallest total of the three models)
# 'iters' is each model's total; the log column counts total iterations over both stages of a two-stage
# model (its init_metrics.jsonl, then its metrics.jsonl shifted by training.init.iterations).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
IT=${1:-}
DATA=${PSEUDO_RGBD_DATA:-../shared/data}/7scenes-redkitchen
export OMP_WAIT_POLICY=PASSIVE
for m in 7scenes-v1 7scenes 7scenes-v3; do
  $PY -m pseudo_rgbd eval depth --model "models/$m" --data "$DATA" --frames 800:1000:5 --max-depth 10 \
    --json "models/$m/eval_depth_800-1000-5.json" --threads 1 > /dev/null 2>&1
  $PY -m pseudo_rgbd eval consistency --model "models/$m" --data "$DATA" --frames 800:1000:5 \
    --json "models/$m/eval_consistency_800-1000-5.json" --threads 1 > /dev/null 2>&1
done
$PY - "$IT" <<'PY'
import json, sys
from pathlib import Path


def val_curve(d: Path, meta: dict) -> list[tuple[int, float]]:
    """(total iteration, val AbsRel) of a model folder (meta: its model.json "training"): a two-stage model
    (train.init) has its stage-1 log in init_metrics.jsonl, and its own log counts from 0 after those."""
    logs = [(d / "init_metrics.jsonl", 0), (d / "metrics.jsonl", (meta.get("init") or {}).get("iterations", 0))]
    out = []
    for f, off in logs:
        if f.is_file():
            recs = [json.loads(l) for l in f.read_text().splitlines()]
            out += [(r["iteration"] + off, r["abs_rel"]) for r in recs if r.get("type") == "val" and "abs_rel" in r]
    return sorted(out)


models = ("7scenes-v1", "7scenes", "7scenes-v3")
metas = {m: json.loads((Path("models") / m / "model.json").read_text())["training"] for m in models}
curves = {m: val_curve(Path("models") / m, metas[m]) for m in models}
totals = {m: metas[m].get("total_iterations") or max(i for i, _ in curves[m]) for m in models}
it = int(sys.argv[1]) if sys.argv[1] else min(totals.values())
print(f"{'model':12} {'iters':>5} {'AbsRel':>7} {'d1':>6} {'scale_cv':>8} {'fitness':>7} | val AbsRel @<= {it} (log)")
for m in models:
    d = Path("models") / m
    e = json.loads((d / "eval_depth_800-1000-5.json").read_text())
    c = json.loads((d / "eval_consistency_800-1000-5.json").read_text())
    at = [(i, v) for i, v in curves[m] if i <= it]
    v = f"{at[-1][1]:.4f} (it {at[-1][0]})" if at else "n/a"
    print(f"{m:12} {totals[m]:5d} {e['abs_rel']:7.4f} {e['a1']:6.4f} {c['scale_cv']:8.4f} {c['fitness']:7.4f} | {v}")
PY
# the ARN of the committed V2 model's last stage: its run folder (train.out_dir of models/7scenes), if still here
V2RUN=$($PY -c "import yaml; print(yaml.safe_load(open('models/7scenes/train_config.yaml'))['train']['out_dir'])")
if [ -f "$V2RUN/last.ckpt" ]; then
  $PY tools/arn_residual.py "$V2RUN/last.ckpt" --json models/7scenes/arn_residual_rotation.json
fi
