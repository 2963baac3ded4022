#!/usr/bin/env python
"""Residual rotation of training pairs after the trained SC-DepthV2 ARN, against the dataset's poses (thesis
Fig. 4.7): for pairs (t, t+k) of the training frames, the ground-truth relative rotation R_src<-tgt has angle
`before`; the ARN predicts R (T_src<-tgt) and rotation_warp turns the source into a virtual camera V with
R_V<-tgt = R^T R_src<-tgt, whose angle is `after`.

    .venv/bin/python tools/arn_residual.py runs/7scenes-v2-s2/last.ckpt [--frames 0:800] [--step 4] [--json F]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pseudo_rgbd.geometry.transforms import rotation_angle  # noqa: E402
from pseudo_rgbd.io.sequences import open_sequence  # noqa: E402
from pseudo_rgbd.learning.networks import normalize_image  # noqa: E402
from pseudo_rgbd.learning.v2_arn import ARNConfig, build_arn, rotvec_to_matrix  # noqa: E402
from pseudo_rgbd.paths import data_dir  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path, help="a V2 training checkpoint (with 'arn' weights)")
    ap.add_argument("--data", default=None, help="sequence (default: the checkpoint's data.path)")
    ap.add_argument("--frames", default="0:800", help="frames the pairs are drawn from (default 0:800)")
    ap.add_argument("--step", type=int, default=4, help="every step-th target frame (default 4)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    ck = torch.load(a.ckpt, map_location="cpu", weights_only=False)
    if "arn" not in ck:
        raise SystemExit(f"{a.ckpt}: no 'arn' weights (not a V2 checkpoint)")
    cfg = ck["config"]
    arn = build_arn(ARNConfig.from_dict(cfg.get("v2")))
    arn.load_state_dict(ck["arn"])
    arn.eval()
    data = a.data or str(cfg["data"]["path"]).replace("$DATA", str(data_dir()))
    w, h, k = int(cfg["data"]["width"]), int(cfg["data"]["height"]), int(cfg["data"]["skip"])
    seq = open_sequence(data, a.frames)
    frames = list(seq)
    imgs = [torch.from_numpy(cv2.resize(f.image, (w, h), interpolation=cv2.INTER_AREA)).permute(2, 0, 1).float()
            / 255.0 for f in frames]
    before, after = [], []
    with torch.no_grad():
        for t in range(k, len(frames) - k, a.step):
            for s in (t - k, t + k):
                Tt, Ts = frames[t].pose_gt, frames[s].pose_gt
                if Tt is None or Ts is None:
                    continue
                R_gt = Ts[:3, :3].T @ Tt[:3, :3]  # R_src<-tgt
                rot = arn(normalize_image(imgs[t][None]), normalize_image(imgs[s][None]))
                R = rotvec_to_matrix(rot.double()).numpy()[0]
                before.append(np.degrees(rotation_angle(R_gt)))
                after.append(np.degrees(rotation_angle(R.T @ R_gt)))
    b, af = np.array(before), np.array(after)
    res = {"ckpt": str(a.ckpt), "iteration": int(ck.get("iteration", -1)), "pairs": len(b),
           "before_mean_deg": float(b.mean()), "after_mean_deg": float(af.mean()),
           "before_median_deg": float(np.median(b)), "after_median_deg": float(np.median(af)),
           "reduction_mean": float(1 - af.mean() / b.mean())}
    print(json.dumps(res, indent=2))
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
