#!/usr/bin/env bash
# README command 1: set everything up, then run the embedded demo (outputs in demo_out/).
set -euo pipefail
cd "$(dirname "$0")/.."
bash tools/setup.sh
.venv/bin/pseudo-rgbd demo --out "${1:-demo_out}"
