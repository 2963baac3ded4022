#!/usr/bin/env bash
# The installable package, end to end: build an sdist and from it a wheel of the checkout (in a temporary copy,
# so that no build/ or dist/ is left in the repository), install the wheel WITHOUT torch into a fresh venv (pip
# takes the other dependencies from the package registry; its cache makes a second run fast), then from an
# unrelated folder run `pseudo-rgbd demo` and `pseudo-rgbd run` with the shipped models and check their outputs.
# Exits non-zero with a one-line reason on any failure; removes its temporary folders. CI runs it after the tests.
#   bash tools/check_wheel.sh            (PYTHON=python3.X to pick the interpreter of the fresh venv)
#   DEMO_FRAMES=300 bash tools/check_wheel.sh   (the demo's full lap; default 150 frames to keep CI short)
#   CHECK_WHEEL_KEEP=1 bash tools/check_wheel.sh  (keep the temporary folder, e.g. to read its logs)
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$PWD
PY=${PYTHON:-python3}
BUILD_PY=$ROOT/.venv/bin/python            # setuptools for the sdist: the dev venv's, else $PY's
[ -x "$BUILD_PY" ] || BUILD_PY=$PY
DEMO_FRAMES=${DEMO_FRAMES:-150}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-2}
unset PYTHONPATH PSEUDO_RGBD_MODELS        # nothing may reach the checkout or other models

TMP=$(mktemp -d "${TMPDIR:-/tmp}/check_wheel.XXXXXX")
if [ -n "${CHECK_WHEEL_KEEP:-}" ]; then echo "[check_wheel] keeping $TMP"; else trap 'rm -rf "$TMP"' EXIT; fi
fail() { echo "[check_wheel] FAIL: $*" >&2; exit 1; }
T_ALL=$(date +%s.%N)
T0=$T_ALL
step() {  # step NAME: print the time since the previous step
  local now; now=$(date +%s.%N)
  awk -v a="$T0" -v b="$now" -v s="$1" 'BEGIN { printf "[check_wheel] %-48s %6.1f s\n", s, b - a }'
  T0=$now
}

# 1. the checkout's files (tracked + untracked, minus what .gitignore ignores) -> an sdist -> a wheel
SRC=$TMP/src DIST=$TMP/dist
mkdir -p "$SRC" "$DIST"
if git -C "$ROOT" rev-parse --is-inside-work-tree >/dev/null 2>&1; then
  git -C "$ROOT" ls-files -z --cached --others --exclude-standard \
    | (cd "$ROOT" && xargs -0 sh -c 'for f; do [ -f "$f" ] && printf "%s\0" "$f"; done' _) \
    | tar -C "$ROOT" --null -T - -cf - | tar -C "$SRC" -xf -
else
  tar -C "$ROOT" --exclude=./.git --exclude=./.venv --exclude=./build --exclude=./dist --exclude='*.egg-info' \
    --exclude=__pycache__ -cf - . | tar -C "$SRC" -xf -
fi
(cd "$SRC" && "$BUILD_PY" -c "from setuptools import build_meta as b; b.build_sdist('$DIST')" >"$TMP/sdist.log" 2>&1) \
  || { tail -20 "$TMP/sdist.log" >&2; fail "building the sdist (log above)"; }
SDIST=$(ls "$DIST"/*.tar.gz)
step "sdist $(basename "$SDIST")"
"$BUILD_PY" -m pip wheel -q --no-deps -w "$DIST" "$SDIST" >"$TMP/wheel.log" 2>&1 \
  || { tail -20 "$TMP/wheel.log" >&2; fail "building the wheel from the sdist (log above)"; }
WHEEL=$(ls "$DIST"/*.whl)
step "wheel $(basename "$WHEEL") ($(du -m "$WHEEL" | cut -f1) MB)"

# the wheel carries every config, the models' ONNX graphs and metadata and the vocabulary, and no checkpoint
"$BUILD_PY" - "$WHEEL" "$SRC" <<'EOF' || fail "wheel contents (above)"
import sys, zipfile
from pathlib import Path
wheel, src = sys.argv[1], Path(sys.argv[2])
names = set(zipfile.ZipFile(wheel).namelist())
pre = "pseudo_rgbd/_shipped/"
want = {pre + str(p.relative_to(src)) for p in (src / "configs").rglob("*") if p.is_file()}
want |= {pre + f"models/{m.name}/{f}" for m in (src / "models").iterdir() if (m / "depth.onnx").is_file()
         for f in ("depth.onnx", "model.json")}
want |= {pre + "models/vocab/orb_k10_L5.npz", pre + "models/README.md", "pseudo_rgbd/cli/main.py"}
missing = sorted(want - names)
banned = sorted(n for n in names if n.endswith((".pt", ".ckpt", ".jsonl")))
if missing or banned:
    print(f"missing from the wheel: {missing[:10]}; must not be in it: {banned[:10]}", file=sys.stderr)
    sys.exit(1)
print(f"[check_wheel] wheel holds {len(names)} files, {sum(n.startswith(pre) for n in names)} shipped data files")
EOF

# 2. a fresh venv with the wheel, without torch
V=$TMP/venv
"$PY" -m venv "$V"
"$V/bin/python" -m pip install -q --disable-pip-version-check "$WHEEL" >"$TMP/install.log" 2>&1 \
  || { tail -20 "$TMP/install.log" >&2; fail "pip install of the wheel into a fresh venv (log above)"; }
step "fresh venv + pip install (no torch)"
if "$V/bin/python" -c "import torch" >/dev/null 2>&1; then fail "torch is importable in the fresh venv"; fi
WORK=$TMP/elsewhere
mkdir -p "$WORK"
cd "$WORK"   # an unrelated folder: no models/ or configs/ around
"$V/bin/python" - "$V" <<'EOF' || fail "the installed package does not use its packaged models and configs"
import sys
from pathlib import Path
import pseudo_rgbd
from pseudo_rgbd import paths
venv = Path(sys.argv[1]).resolve()
for p in (Path(pseudo_rgbd.__file__), paths.MODELS_DIR, paths.CONFIGS_DIR, paths.VOCAB_DIR):
    assert venv in p.resolve().parents, f"{p} is not inside the fresh venv {venv}"
assert (paths.MODELS_DIR / "synthetic" / "depth.onnx").is_file(), f"no synthetic/depth.onnx in {paths.MODELS_DIR}"
assert list(paths.CONFIGS_DIR.rglob("*.yaml")), f"no configs in {paths.CONFIGS_DIR}"
assert not list(paths.MODELS_DIR.rglob("*.pt")), "a torch checkpoint was installed"
EOF

# 3. the demo (the synthetic room with its loop, models/synthetic)
PRGBD=$V/bin/pseudo-rgbd
"$PRGBD" demo --out "$WORK/demo" --frames "$DEMO_FRAMES" >"$TMP/demo.log" 2>&1 \
  || { tail -20 "$TMP/demo.log" >&2; fail "pseudo-rgbd demo (log above)"; }
for f in trajectory.tum run.json mesh.ply report.md trajectory.png demo.json recording.rrd; do
  [ -s "$WORK/demo/$f" ] || fail "pseudo-rgbd demo wrote no $f"
done
step "pseudo-rgbd demo --frames $DEMO_FRAMES"

# 4. run on the first 60 frames (2 s) of a synthetic room (TUM folder; the room's lap is 300 frames at 30 fps,
#    fewer frames would make it faster than a handheld camera): the default model (models/general), then --model NAME
"$PRGBD" synth room --out "$WORK/seq" --frames 300 --size 320x240 --format tum >"$TMP/synth.log" 2>&1 \
  || { tail -20 "$TMP/synth.log" >&2; fail "pseudo-rgbd synth (log above)"; }
step "pseudo-rgbd synth room (300 frames, TUM)"
"$PRGBD" run "$WORK/seq" --frames 0:60 --out "$WORK/run" --no-progress --rerun off >"$TMP/run.log" 2>&1 \
  || { tail -20 "$TMP/run.log" >&2; fail "pseudo-rgbd run with the default model (log above)"; }
step "pseudo-rgbd run --frames 0:60 (default model)"
"$PRGBD" run "$WORK/seq" --frames 0:60 --out "$WORK/run_synthetic" --model synthetic --no-progress --rerun off \
  --no-dense >"$TMP/run2.log" 2>&1 || { tail -20 "$TMP/run2.log" >&2; fail "pseudo-rgbd run --model synthetic (log above)"; }
step "pseudo-rgbd run --frames 0:60 --model synthetic"

"$V/bin/python" - "$WORK" "$V" "$DEMO_FRAMES" <<'EOF' || fail "tracking results (above)"
import json, sys
from pathlib import Path
work, venv, demo_frames = Path(sys.argv[1]), Path(sys.argv[2]).resolve(), int(sys.argv[3])
for name, frames_wanted, model in (("demo", demo_frames, "synthetic"), ("run", 60, "general"),
                                   ("run_synthetic", 60, "synthetic")):
    run = json.loads((work / name / "run.json").read_text())
    frames, tracked, used = run.get("frames"), run.get("tracked"), Path(run.get("model") or "")
    print(f"[check_wheel] {name}: {tracked}/{frames} frames tracked, {run.get('loops')} loops, model {used}")
    assert frames == frames_wanted, f"{name}: {frames} frames in run.json, expected {frames_wanted}"
    assert tracked >= 0.9 * frames, f"{name}: only {tracked} of {frames} frames tracked"
    assert used.name == model and venv in used.resolve().parents, f"{name}: model {used}, expected the shipped {model}"
EOF

# 5. what needs torch says which extra to install; a missing models folder says how to fix it
SYNTHETIC=$("$V/bin/python" -c 'from pseudo_rgbd.paths import MODELS_DIR; print(MODELS_DIR / "synthetic")')
set +e
out=$("$PRGBD" export "$SYNTHETIC" --out "$WORK/export" 2>&1); rc=$?
set -e
[ "$rc" -eq 1 ] && grep -q "pseudo-rgbd\[train\]" <<<"$out" && ! grep -q Traceback <<<"$out" \
  || fail "export without torch: expected exit 1 and the [train] extra named, got $rc: $out"
mkdir -p "$WORK/no_models"
set +e
out=$(PSEUDO_RGBD_MODELS=$WORK/no_models "$PRGBD" run "$WORK/seq" --out "$WORK/run3" --no-progress --rerun off 2>&1); rc=$?
set -e
[ "$rc" -eq 1 ] && grep -q "PSEUDO_RGBD_MODELS" <<<"$out" && ! grep -q Traceback <<<"$out" \
  || fail "run with an empty \$PSEUDO_RGBD_MODELS: expected exit 1 and a hint, got $rc: $out"
step "no-torch and missing-model messages"
awk -v a="$T_ALL" -v b="$(date +%s.%N)" 'BEGIN { printf "[check_wheel] OK in %.0f s\n", b - a }'
