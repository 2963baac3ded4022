"""`pseudo-rgbd adapt`: self-supervised fine-tuning of a model on the very video to be mapped, then export."""

from __future__ import annotations

import math
from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "adapt",
        help="fine-tune a model on your own video (self-supervised, time budget) and export it",
        description="Fine-tune the depth and pose networks of --init on INPUT (video file, image folder, or a "
                    "7-Scenes/TUM/KITTI folder) with the self-supervised SC-Depth loss, and the depths of a first "
                    "SLAM pass's map points (--sparse-depth), within --minutes (the pass, reading the frames and "
                    "training; the export follows), then export the result to --out (depth.onnx, pose.onnx, "
                    "model.json, weights.pt). The training size, network and loss settings come from the --init "
                    "model; resumes if interrupted.",
    )
    p.add_argument("input", help="video file, image folder or dataset folder to adapt to")
    p.add_argument("--calib", default=None, help="calibration of INPUT (plain YAML / ORB-SLAM2 / Kalibr ...)")
    p.add_argument("--init", required=True, help="model folder with weights.pt (e.g. models/7scenes) or a checkpoint")
    p.add_argument("--minutes", type=float, required=True,
                   help="time budget in minutes (> 0): reading the frames and training, 20 s kept for the export")
    p.add_argument("--out", required=True, help="output model folder (e.g. models/mykitchen)")
    p.add_argument("--frames", default=None, help="frames START:STOP:STEP of INPUT to train on (default all)")
    p.add_argument("--skip", type=int, default=None, help="frame gap k of the snippets (default: the init model's)")
    p.add_argument("--lr", type=float, default=None, help="learning rate (default 1e-4)")
    p.add_argument("--work-dir", default=None, help="checkpoint/log folder (default runs/adapt-<out name>)")
    p.add_argument("--sparse-depth", default="auto", metavar="auto|none|NPZ",
                   help="sparse depth targets learnt beside the photometric loss: auto (default) maps INPUT with "
                        "--init first (a SLAM pass within 40%% of the budget, as run --adapt) and learns the depths of "
                        "the map's multi-view points; none: the photometric loss only (SC-Depth); or an .npz a pass "
                        "wrote (adapt_work-*/slam_pass/sparse_depth.npz)")
    p.add_argument("--device", default=None, help="auto | cpu | cuda | cuda:N")
    p.add_argument("overrides", nargs="*", default=[], metavar="KEY=VALUE", help="further dotted config overrides")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..learning.adapt import adapt, default_work_dir, init_config

    init_config(args.init).with_overrides(list(args.overrides))  # a wrong key fails before the SLAM pass

    minutes, sparse = args.minutes, None
    if args.sparse_depth == "auto" and (Path(args.init) / "depth.onnx").is_file() and 0 < minutes < math.inf:
        from .slam_pass import SHARE, sparse_targets

        flags = [x for flag, v in (("--calib", args.calib), ("--frames", args.frames)) if v for x in (flag, v)]
        work = Path(args.work_dir or default_work_dir(args.out)) / "slam_pass"
        sparse, seconds, _ = sparse_targets(args.input, Path(args.init), work, SHARE * minutes * 60.0, flags)
        minutes = max(minutes - seconds / 60.0, 1e-3)
    elif args.sparse_depth not in ("auto", "none"):
        sparse = args.sparse_depth
    res, meta = adapt(args.input, args.init, args.out, minutes, calib=args.calib, frames=args.frames,
                      skip=args.skip, lr=args.lr, work_dir=args.work_dir, device=args.device,
                      overrides=args.overrides, sparse_depth=sparse)
    print(f"[adapt] {res.iteration} iterations ({res.stop_reason}), {res.samples_per_s:.2f} samples/s; "
          f"exported {Path(args.out)} ({meta['input_width']}x{meta['input_height']}, depth units x "
          f"{meta.get('depth_unit_scale', 1.0):.4g}: those of --init)")
    return 0

