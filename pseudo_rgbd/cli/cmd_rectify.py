"""`pseudo-rgbd rectify`: SC-DepthV2 weak-rectification pre-processing (thesis §4.4) of a sequence."""

from __future__ import annotations

import json
from pathlib import Path

from ..flat_config import read_yaml_mapping

DEFAULT_CONFIG = "configs/rectify/default.yaml"


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "rectify",
        help="weakly rectify training pairs (SC-DepthV2 pre-processing)",
        description=(
            "Key frames every M frames, each paired with its next K frames; SIFT + ratio test, five-point "
            "essential matrix in RANSAC, both images rotated by half the relative rotation onto a common "
            "plane and cropped to their common valid rectangle. Writes OUT/pairs/NNNNNN_{a,b}.png and "
            "OUT/pairs.json (K per pair, source frame indices). With ground-truth poses (7-Scenes, TUM, "
            "KITTI) it reports the residual relative rotation before/after rectification."
        ),
    )
    p.add_argument("input", help="video file, image folder, or a TUM / KITTI / 7-Scenes sequence folder")
    p.add_argument("--calib", default=None, help="calibration file (needed for a plain video or image folder)")
    p.add_argument("--frames", default=None, help="frames START:STOP:STEP of the input (e.g. 0:800)")
    p.add_argument("--out", required=True, help="output folder (pairs/ and pairs.json; required)")
    p.add_argument("--config", default=None,
                   help=f"YAML of rectification settings (keys of RectifyConfig; see {DEFAULT_CONFIG})")
    p.add_argument("--m", type=int, default=None, help="key frame every M frames (default 10)")
    p.add_argument("--k", type=int, default=None, help="partners per key frame (default 10)")
    p.add_argument("--pair-stride", type=int, default=None,
                   help="partners are a+S, ..., a+K*S (default 1: the next K frames; M: the next K key frames)")
    p.add_argument("--estimator", choices=["magsac", "ransac"], default=None,
                   help="five-point RANSAC variant (default magsac)")
    p.add_argument("--no-write", action="store_true", help="only estimate and report; write pairs.json only")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _load_cfg(args):
    from ..learning.v2_rectify import RectifyConfig

    d = {}
    if args.config:
        d = read_yaml_mapping(args.config, "rectify config")
        d = d.get("rectify", d)
    for key, val in (("m", args.m), ("k", args.k), ("pair_stride", args.pair_stride), ("estimator", args.estimator)):
        if val is not None:
            d[key] = val
    return RectifyConfig.from_dict(d, source=str(args.config or "command line"))


def run(args) -> int:
    from ..io.sequences import open_sequence
    from ..learning.v2_rectify import (RectifyResult, residual_rotation_deg, residual_summary,
                                       weak_rectify_sequence, write_pairs)

    cfg = _load_cfg(args)
    seq = open_sequence(args.input, frames=args.frames, calib=args.calib)
    out = Path(args.out)
    res: RectifyResult = weak_rectify_sequence(seq, cfg, None if args.no_write else out, progress=not args.quiet)
    summary = {"candidates": res.candidates, "kept": len(res.pairs), "dropped": res.dropped,
               "gms": "used" if res.gms_used else "not available (opencv-contrib cv2.xfeatures2d.matchGMS absent)"}
    gt = seq.gt_poses()
    if gt is not None:
        poses = {int(i): T for i, T in zip(seq.indices, gt)}
        before, after = residual_rotation_deg(res.pairs, poses)
        summary["residual_rotation"] = residual_summary(before, after)
    out.mkdir(parents=True, exist_ok=True)
    write_pairs(out, res, cfg, source=str(args.input), extra={"summary": summary})
    print(f"rectify: {len(res.pairs)} of {res.candidates} candidate pairs kept -> {out / 'pairs.json'}")
    print(f"  dropped: {res.dropped or 'none'}; GMS filter: {summary['gms']}")
    rr = summary.get("residual_rotation")
    if rr and rr.get("pairs"):
        print(f"  residual rotation vs ground truth over {rr['pairs']} kept pairs (deg): "
              f"mean {rr['before_mean_deg']:.3f} -> {rr['after_mean_deg']:.3f} "
              f"({100 * rr['reduction_mean']:.1f}% less), median {rr['before_median_deg']:.3f} -> "
              f"{rr['after_median_deg']:.3f} ({100 * rr['reduction_median']:.1f}% less)")
    elif gt is None:
        print("  (no ground-truth poses: residual rotation not measured)")
    if args.quiet:
        print(json.dumps(summary))
    return 0
