#!/usr/bin/env bash
# Set up pseudo-rgbd on a fresh machine: Debian libusb (open3d needs it), a .venv with the
# CPU build of torch 2.13.0 and the package with its test and train extras. Idempotent and quick when done.
set -euo pipefail
cd "$(dirname "$0")/.."

if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then
  echo "[setup] installing Debian package libusb-1.0-0 (needed to import open3d)"
  SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
  $SUDO apt-get update -q >/dev/null
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q libusb-1.0-0 >/dev/null
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || { echo "[setup] creating .venv"; "$PY" -m venv .venv; }

stamp=.venv/.pseudo-rgbd-installed
want=$(sha1sum pyproject.toml | cut -d' ' -f1)
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[setup] installing torch==2.13.0 (CPU) and the package (this takes a few minutes once)"
  .venv/bin/pip install -q torch==2.13.0
  .venv/bin/pip install -q -e '.[test,train]'
  echo "$want" > "$stamp"
fi
.venv/bin/python -c "import torch, open3d, gtsam, onnxruntime, cv2, rerun" \
  || { echo "[setup] import check failed" >&2; exit 1; }
echo "[setup] ready: .venv/bin/pseudo-rgbd --help"
