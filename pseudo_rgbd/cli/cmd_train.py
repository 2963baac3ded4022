"""`pseudo-rgbd train`: self-supervised SC-Depth training from a YAML config plus key=value overrides."""

from __future__ import annotations

import sys


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "train",
        help="train SC-Depth depth + pose networks (self-supervised) from a config",
        description="Train SC-Depth from a YAML config (configs/train/*.yaml) with optional dotted overrides "
                    "such as optim.lr=2e-4 data.frames=0:800. model.version picks V1, V2 (Auto-Rectify Network, "
                    "configs/train/7scenes-v2.yaml) or V3 (pseudo-depth losses, configs/train/7scenes-v3.yaml, "
                    "needs --teacher). Writes last.ckpt (atomic, resumable), config.yaml, "
                    "metrics.jsonl and previews/ into train.out_dir, and resumes from last.ckpt there "
                    "automatically. Multi-GPU / multi-node: launch with torchrun "
                    "(torchrun --nproc_per_node N -m pseudo_rgbd train ...).",
    )
    p.add_argument("--config", "-c", default=None, help="YAML config (default: the built-in defaults)")
    p.add_argument("overrides", nargs="*", default=[], metavar="KEY=VALUE",
                   help="dotted config overrides, e.g. optim.lr=2e-4")
    p.add_argument("--out", default=None, help="output folder (same as train.out_dir=...)")
    p.add_argument("--resume", default="auto", metavar="CKPT",
                   help="checkpoint to resume from (default: OUT/last.ckpt if it exists)")
    p.add_argument("--fresh", action="store_true", help="ignore an existing OUT/last.ckpt and start from scratch")
    p.add_argument("--init", default=None, help="initial weights: training checkpoint or model folder with weights.pt")
    p.add_argument("--device", default=None, help="auto | cpu | cuda | cuda:N (default: train.device)")
    p.add_argument("--teacher", default=None, metavar="PATH",
                   help="V3 pseudo-depth teacher (same as v3.teacher=PATH): an ONNX monocular depth model (e.g. "
                        "LeReS/MiDaS exported to ONNX; set v3.teacher_output=depth|inverse_depth), a folder of "
                        "per-frame maps (.npy / 16-bit .png, frame number in the name), or 'standin' (a fake "
                        "teacher from the sequence's sensor depth: for tests and measurements only)")
    p.add_argument("--export", default=None, metavar="MODEL_DIR",
                   help="after training, export the checkpoint to this model folder (ONNX + model.json + weights.pt)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config as YAML and exit")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..learning.config import commented_yaml, load_config
    from ..learning.train import export_trained, train
    from ..synth import generate

    overrides = list(args.overrides)
    if args.out:
        overrides.append(f"train.out_dir={args.out}")
    if args.teacher:
        overrides.append(f"v3.teacher={args.teacher}")
    cfg = load_config(args.config, overrides)
    if args.print_config:
        sys.stdout.write(commented_yaml(cfg))
        return 0
    if cfg.model.version == "v3" and cfg.v3.teacher == "standin":
        print("[train] v3 teacher 'standin': pseudo depth faked from the sensor depth (tests/measurements only; "
              "bring a real teacher, e.g. LeReS exported to ONNX, with --teacher model.onnx)", file=sys.stderr)
    resume = False if args.fresh else args.resume
    res = train(cfg, resume=resume, device=args.device, init=args.init, generate=generate)
    if res.checkpoint is None:  # not rank 0
        return 0
    print(f"[train] stopped at iteration {res.iteration} ({res.stop_reason}); {res.samples_per_s:.2f} samples/s; "
          f"{res.skipped_steps} skipped steps; checkpoint {res.checkpoint}")
    if args.export:
        meta = export_trained(res.checkpoint, args.export)
        print(f"[train] exported {args.export} ({meta['input_width']}x{meta['input_height']})")
    return 0
