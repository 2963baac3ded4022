#!/usr/bin/env python
"""Estimate the depth-to-colour baseline of an unregistered RGB-D rig (calibration keys depth_tx, depth_ty) from
the images alone: the translation whose registered depth puts its depth edges on the strongest colour edges.

    .venv/bin/python tools/calib_depth_baseline.py SEQUENCE --calib CAM.yaml [--frames 0:1000:50]
        [--range 0.06] [--step 0.01]

CAM.yaml must give the depth camera (depth_fx, depth_fy, depth_cx, depth_cy). Score of a translation t: the mean
colour gradient magnitude (Sobel) on the depth-edge pixels (3x3 max/min depth ratio > 1.1) of the depth registered
with depth_t = (tx, ty, 0), averaged over the frames. A coarse grid of +-range, then a 4x finer one around the
best. No ground truth is used. Prints the best translation, its score and the score of the same-centre
registration (t = 0).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))


def edge_score(camera, frames, t) -> float:
    """Mean colour gradient at the depth edges of the depth registered with baseline t (metres)."""
    import cv2

    cam = dataclasses.replace(camera, depth_t=(float(t[0]), float(t[1]), 0.0))
    k = np.ones((3, 3), np.uint8)
    scores = []
    for grad, raw in frames:
        reg = cam.register_depth(raw)
        reg = cv2.morphologyEx(reg, cv2.MORPH_CLOSE, k)  # close the pinholes of the splat
        hi, lo = cv2.dilate(reg, k), cv2.erode(reg, k)
        edge = (lo > 0) & (hi > 1.1 * lo)
        if edge.any():
            scores.append(float(grad[edge].mean()))
    return float(np.mean(scores)) if scores else 0.0


def load_frames(sequence: str, calib: str, frames: str):
    """(colour gradient magnitude, raw depth in the depth camera) per frame; the reader's own registration is
    bypassed by opening the sequence with a camera without depth_K."""
    import cv2

    from pseudo_rgbd.io.sequences import open_sequence

    seq = open_sequence(sequence, frames, calib=calib)
    cam = seq.camera
    if cam is None or cam.depth_K is None:
        sys.exit(f"{calib}: needs the depth camera's depth_fx, depth_fy, depth_cx, depth_cy")
    seq.camera = dataclasses.replace(cam, depth_K=None, depth_t=None)  # raw depth from the reader
    out = []
    for fd in seq:
        if fd.depth is None:
            continue
        g = cv2.cvtColor(fd.image, cv2.COLOR_RGB2GRAY).astype(np.float32)
        out.append((np.hypot(cv2.Sobel(g, cv2.CV_32F, 1, 0), cv2.Sobel(g, cv2.CV_32F, 0, 1)), fd.depth))
    if not out:
        sys.exit(f"{sequence}: no frame with depth in {frames}")
    return cam, out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("sequence")
    ap.add_argument("--calib", required=True)
    ap.add_argument("--frames", default="0:1000:50")
    ap.add_argument("--range", type=float, default=0.06, help="search +- this many metres in x and y")
    ap.add_argument("--step", type=float, default=0.01, help="coarse grid step (metres)")
    a = ap.parse_args()
    from tqdm import tqdm

    camera, frames = load_frames(a.sequence, a.calib, a.frames)
    coarse = np.arange(-a.range, a.range + 1e-9, a.step)
    best = (-1.0, 0.0, 0.0)
    for tx in tqdm(coarse, desc="coarse grid", unit="tx"):
        for ty in coarse:
            s = edge_score(camera, frames, (tx, ty))
            best = max(best, (s, tx, ty))
    fine = np.arange(-a.step, a.step + 1e-9, a.step / 4)
    _, tx0, ty0 = best
    for dx in tqdm(fine, desc="fine grid", unit="tx"):
        for dy in fine:
            s = edge_score(camera, frames, (tx0 + dx, ty0 + dy))
            best = max(best, (s, tx0 + dx, ty0 + dy))
    s0 = edge_score(camera, frames, (0.0, 0.0))
    print(f"{len(frames)} frames: best depth_tx {best[1]:+.4f} m, depth_ty {best[2]:+.4f} m, edge score {best[0]:.2f} "
          f"(same centre, t = 0: {s0:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
