"""`pseudo-rgbd adapt`: self-supervised fine-tuning of a model on the very video to be mapped, then export."""

from __future__ import annotations

from pathlib import Path


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "adapt",
        help="fine-tune a model on your own video (self-supervised, time budget) and export it",
        description="Fine-tune the depth and pose networks of --init on INPUT (video file, image folder, or a "
                    "7-Scenes/TUM/KITTI folder) with the self-supervised SC-Depth loss within --minutes (reading the "
                    "frames and training; the export follows), then export the result to --out (depth.onnx, pose.onnx, model.json, weights.pt). The training "
                    "size, network and loss settings come from the --init model; resumes if interrupted.",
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
    p.add_argument("--device", default=None, help="auto | cpu | cuda | cuda:N")
    p.add_argument("overrides", nargs="*", default=[], metavar="KEY=VALUE", help="further dotted config overrides")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..learning.adapt import adapt

    res, meta = adapt(args.input, args.init, args.out, args.minutes, calib=args.calib, frames=args.frames,
                      skip=args.skip, lr=args.lr, work_dir=args.work_dir, device=args.device,
                      overrides=args.overrides)
    print(f"[adapt] {res.iteration} iterations ({res.stop_reason}), {res.samples_per_s:.2f} samples/s; "
          f"exported {Path(args.out)} ({meta['input_width']}x{meta['input_height']})")
    return 0

