#!/usr/bin/env python
"""Per-frame scale of a model's depth on KITTI 07 frames 0-159, measured two ways:

    .venv/bin/python tools/scale_diag.py [MODEL] [--gap 3] [--height 1.65]

- tri: median of (depth triangulated from ORB matches with the ground-truth poses of frames i and i+gap) /
  (network depth) at the matches, relative to its median over the sequence: how the network's scale wanders;
- ground: camera height above a RANSAC plane fitted to the network depth of the image's lower middle (the road),
  as the scale --height / height, relative to its median: whether a road prior could correct the wandering.
Prints both per frame (every 4th), their spreads (p90/p10), the spread of tri/ground (what would remain after a
road-prior correction) and their correlation (log).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pseudo_rgbd.io.sequences import open_sequence  # noqa: E402
from pseudo_rgbd.learning.onnx_model import load_model  # noqa: E402
from pseudo_rgbd.paths import data_dir  # noqa: E402


def ground_height(d: np.ndarray, K: np.ndarray, rng: np.random.Generator, tries: int = 200) -> float:
    """Distance (depth units) from the camera to a RANSAC plane through the lower middle of depth map d, whose
    normal is within ~25 degrees of the camera's y axis; refined by SVD on its inliers."""
    h, w = d.shape
    vv, uu = np.mgrid[int(h * 0.6):h:2, int(w * 0.2):int(w * 0.8):2]
    z, u, v = d[vv, uu].ravel(), uu.ravel(), vv.ravel()
    X = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)
    best, inl_best = 0, None
    for _ in range(tries):
        s = X[rng.choice(len(X), 3, replace=False)]
        n = np.cross(s[1] - s[0], s[2] - s[0])
        if np.linalg.norm(n) < 1e-9:
            continue
        n /= np.linalg.norm(n)
        if abs(n[1]) < 0.9:
            continue
        off = -n @ s[0]
        inl = np.abs(X @ n + off) < 0.1 * abs(off)
        if inl.sum() > best:
            best, inl_best = inl.sum(), inl
    Y = X[inl_best]
    c = Y.mean(0)
    n = np.linalg.svd(Y - c)[2][2]
    return float(abs(n @ c))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("model", nargs="?", default=str(ROOT / "models" / "kitti"))
    ap.add_argument("--gap", type=int, default=3, help="frames between the triangulating pair")
    ap.add_argument("--height", type=float, default=1.65, help="camera height above the road, metres")
    a = ap.parse_args()
    seq = open_sequence(str(data_dir() / "kitti-odometry" / "sequences" / "07"), "0:160")
    m = load_model(a.model, num_threads=1)
    K = seq.camera.K
    orb = cv2.ORB_create(2000)
    frames = [seq[i] for i in range(len(seq))]
    rng = np.random.default_rng(0)
    rows = []
    for i in range(0, len(frames) - a.gap, 4):
        fa, fb = frames[i], frames[i + a.gap]
        ga, gb = (cv2.cvtColor(f.image, cv2.COLOR_RGB2GRAY) for f in (fa, fb))
        ka, da = orb.detectAndCompute(ga, None)
        kb, db = orb.detectAndCompute(gb, None)
        mt = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(da, db)
        pa = np.float64([ka[x.queryIdx].pt for x in mt])
        pb = np.float64([kb[x.trainIdx].pt for x in mt])
        T_ba = np.linalg.inv(fb.pose_gt) @ fa.pose_gt
        X = cv2.triangulatePoints(K @ np.eye(3, 4), K @ T_ba[:3], pa.T, pb.T)
        X = (X[:3] / X[3]).T
        xb = K @ (T_ba[:3, :3] @ X.T + T_ba[:3, 3:])
        ok = (X[:, 2] > 1) & (X[:, 2] < 40) & (np.linalg.norm((xb[:2] / xb[2]).T - pb, axis=1) < 1.0)
        d = m.predict_depth(fa.image)
        if d.shape != ga.shape:
            d = cv2.resize(d, (ga.shape[1], ga.shape[0]))
        u = np.clip(pa[:, 0].round().astype(int), 0, d.shape[1] - 1)
        v = np.clip(pa[:, 1].round().astype(int), 0, d.shape[0] - 1)
        if ok.sum() > 20:
            rows.append((i, float(np.median(X[ok, 2] / d[v, u][ok])), a.height / ground_height(d, K, rng)))
    tri = np.array([r[1] for r in rows])
    gnd = np.array([r[2] for r in rows])
    for (i, t, g) in rows:
        print(f"{i:4d} tri {t / np.median(tri):.3f} ground {g / np.median(gnd):.3f}")
    spread = lambda x: float(np.percentile(x, 90) / np.percentile(x, 10))  # noqa: E731
    print(f"spread p90/p10: tri {spread(tri):.2f}, ground {spread(gnd):.2f}, tri/ground {spread(tri / gnd):.2f}; "
          f"correlation (log) {np.corrcoef(np.log(tri), np.log(gnd))[0, 1]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
