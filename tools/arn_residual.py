#!/usr/bin/env python
"""Residual rotation of training pairs after the trained SC-DepthV2 ARN, against the dataset's poses (thesis
Fig. 4.7).

Raw video pairs (data.kind sequence): for pairs (t, t+k) of the training frames, the ground-truth relative
rotation R_src<-tgt has angle `before`; the ARN predicts R (T_src<-tgt) and rotation_warp turns the source into a
virtual camera V with R_V<-tgt = R^T R_src<-tgt, whose angle is `after`.

Weakly rectified pairs (data.kind rectified, `pseudo-rgbd rectify` output; training snippet (b, a, b), target a):
`before` is the raw pair's R_ba = R_wb^T R_wa, `after_dp` the pre-processing's residual R_b R_ba R_a^T, and
`after` what is left once the ARN has also warped b (the whole V2 rectification: pre-processing + ARN).

`--pose MODEL` scores a model folder's PoseNet rotation (pose.onnx) on the same raw pairs instead.

    .venv/bin/python tools/arn_residual.py CKPT [--data SEQ] [--frames 0:800] [--step 4] [--json F]
    .venv/bin/python tools/arn_residual.py --pose models/7scenes-v1 [--data SEQ] ...
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
from pseudo_rgbd.geometry.transforms import rotation_angle  # noqa: E402
from pseudo_rgbd.io.sequences import open_sequence  # noqa: E402
from pseudo_rgbd.learning.data import resize_image, resolve_path, to_tensor  # noqa: E402
from pseudo_rgbd.learning.networks import normalize_image  # noqa: E402
from pseudo_rgbd.learning.v2_arn import ARNConfig, build_arn, rotvec_to_matrix  # noqa: E402
from pseudo_rgbd.learning.v2_rectify import gt_pair_rotations, load_rectified_pair, read_pairs  # noqa: E402


def _tensor(img: np.ndarray, w: int, h: int) -> torch.Tensor:
    """(1,3,h,w) normalised network input of an RGB uint8 image."""
    return normalize_image(to_tensor(resize_image(img, w, h) / 255.0)[None])


def arn_rotation(ckpt: dict):
    """R (3x3, T_src<-tgt) of the checkpoint's ARN for two RGB uint8 images, at the training size."""
    arn = build_arn(ARNConfig.from_dict(ckpt["config"].get("v2")))
    arn.load_state_dict(ckpt["arn"])
    arn.eval()
    w, h = int(ckpt["config"]["data"]["width"]), int(ckpt["config"]["data"]["height"])

    def rot(tgt: np.ndarray, src: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return rotvec_to_matrix(arn(_tensor(tgt, w, h), _tensor(src, w, h)).double()).numpy()[0]
    return rot


def raw_pairs(seq_path: str, frames: str, k: int, step: int):
    """(tgt, src, R_src<-tgt, None) for the pairs (t, t-k), (t, t+k) of every step-th target frame."""
    seq = list(open_sequence(seq_path, frames))
    for t in range(k, len(seq) - k, step):
        for s in (t - k, t + k):
            Tt, Ts = seq[t].pose_gt, seq[s].pose_gt
            if Tt is not None and Ts is not None:
                yield seq[t].image, seq[s].image, Ts[:3, :3].T @ Tt[:3, :3], None


def rectified_pairs(folder: str, seq_path: str):
    """(a', b', R_b'<-a', R_b<-a) of each weakly rectified pair, ground truth from the source sequence."""
    poses = {i: f.pose_gt for i, f in enumerate(open_sequence(seq_path, None))}
    for rec in read_pairs(folder):
        Ta, Tb = poses.get(rec.index_a), poses.get(rec.index_b)
        if Ta is None or Tb is None:
            continue
        R_ba, R_rect = gt_pair_rotations(rec, Ta, Tb)
        img_a, img_b, _ = load_rectified_pair(folder, rec)
        yield img_a, img_b, R_rect, R_ba


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path, nargs="?", help="a V2 training checkpoint (with 'arn' weights)")
    ap.add_argument("--pose", type=Path, default=None, help="instead of an ARN: a model folder, whose pose.onnx "
                    "rotation is scored on the raw pairs of --data (k = its training data.skip)")
    ap.add_argument("--data", default=None, help="source sequence with ground-truth poses (default: the "
                    "checkpoint's data.path, or for rectified pairs the source recorded in pairs.json)")
    ap.add_argument("--frames", default="0:800", help="raw pairs: frames they are drawn from (default 0:800)")
    ap.add_argument("--step", type=int, default=4, help="raw pairs: every step-th target frame (default 4)")
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    if a.pose is not None:
        from pseudo_rgbd.learning.onnx_model import OnnxModel

        model = OnnxModel(a.pose, num_threads=1)
        d = json.loads((a.pose / "model.json").read_text())["training"]["config"]["data"]
        source, iteration = str(a.pose), -1
        rotation = lambda tgt, src: model.predict_pose(tgt, src)[:3, :3]  # noqa: E731
        rectified = False
        if not a.data and d.get("kind") == "rectified":
            raise SystemExit(f"{a.pose}: trained on rectified pairs: pass --data SEQUENCE for the raw pairs")
    else:
        if a.ckpt is None or not a.ckpt.is_file():
            raise SystemExit(f"{a.ckpt}: no such checkpoint (expected a V2 run's last.ckpt, or pass --pose MODEL)")
        ck = torch.load(a.ckpt, map_location="cpu", weights_only=False)
        if "arn" not in ck:
            raise SystemExit(f"{a.ckpt}: no 'arn' weights (not a V2 checkpoint)")
        d, source, iteration = ck["config"]["data"], str(a.ckpt), int(ck.get("iteration", -1))
        rotation = arn_rotation(ck)
        rectified = d.get("kind") == "rectified"
    if rectified:
        folder = resolve_path(d["path"])
        src = a.data or json.loads((Path(folder) / "pairs.json").read_text()).get("source")
        if not src:
            raise SystemExit(f"{folder}/pairs.json: field 'source' is empty: pass --data SEQUENCE")
        pairs = rectified_pairs(folder, resolve_path(src))
    else:
        pairs = raw_pairs(a.data or resolve_path(d["path"]), a.frames, int(d["skip"]), a.step)
    before, dp, after = [], [], []
    for tgt, srcimg, R_gt, R_raw in pairs:
        R = rotation(tgt, srcimg)
        before.append(np.degrees(rotation_angle(R_gt if R_raw is None else R_raw)))
        dp.append(np.degrees(rotation_angle(R_gt)))
        after.append(np.degrees(rotation_angle(R.T @ R_gt)))
    b, p, af = np.array(before), np.array(dp), np.array(after)
    res = {"ckpt" if a.pose is None else "pose_model": source, "iteration": iteration, "data_kind": d.get("kind"),
           "pairs": len(b), "before_mean_deg": float(b.mean()), "after_mean_deg": float(af.mean()),
           "before_median_deg": float(np.median(b)), "after_median_deg": float(np.median(af)),
           "reduction_mean": float(1 - af.mean() / b.mean())}
    if rectified:  # the pre-processing's share, and what the ARN does on top of it
        res.update({"after_dp_mean_deg": float(p.mean()), "reduction_mean_dp": float(1 - p.mean() / b.mean()),
                    "arn_reduction_mean_on_dp": float(1 - af.mean() / p.mean())})
    print(json.dumps(res, indent=2))
    if a.json:
        a.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
