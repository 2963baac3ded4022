"""`pseudo-rgbd export`: training checkpoint (or a sc_depth_pl Lightning checkpoint) -> ONNX model folder.

  pseudo-rgbd export runs/exp/last.ckpt --out models/NAME [--size WxH]
  pseudo-rgbd export --from-sc-depth-pl epoch=99.ckpt --out models/NAME [--size 832x256]
Writes depth.onnx, pose.onnx, model.json, weights.pt; verifies onnxruntime against torch (1e-4).
"""

from __future__ import annotations

import re
from pathlib import Path

from ..errors import ModelError


def parse_size(text: str | None) -> tuple[int, int] | None:
    """'WxH' -> (w, h); None stays None; ModelError otherwise."""
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m:
        raise ModelError(f"--size '{text}': expected WIDTHxHEIGHT, e.g. 256x192")
    return int(m.group(1)), int(m.group(2))


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export", help="export a checkpoint to an ONNX model folder (depth.onnx, pose.onnx, model.json)",
        description="Export trained depth/pose networks to models/NAME/ (ONNX opset 17, normalisation and "
        "sigmoid->depth inside the graphs) plus model.json and weights.pt. CKPT is a `pseudo-rgbd train` "
        "checkpoint, or with --from-sc-depth-pl a JiawangBian/sc_depth_pl Lightning checkpoint.",
    )
    p.add_argument("ckpt", nargs="?", type=Path,
                   help="training checkpoint (e.g. runs/NAME/last.ckpt), or a model folder (re-export its weights.pt)")
    p.add_argument("--from-sc-depth-pl", type=Path, default=None, metavar="CKPT",
                   help="import a sc_depth_pl (SC-Depth V1/V2/V3) Lightning checkpoint instead")
    p.add_argument("--out", required=True, type=Path, help="model folder to write (e.g. models/NAME)")
    p.add_argument("--size", default=None, metavar="WxH",
                   help="network input size, multiples of 32 (default: the training size; "
                   "sc_depth_pl: by dataset, kitti 832x256, nyu 320x256, ddad 640x384)")
    p.add_argument("--any-size", action="store_true",
                   help="graphs of any multiple-of-32 size: each camera then runs at the size of about --size's "
                        "pixel count nearest its aspect ratio (default: fixed at --size, other aspects are squashed)")
    p.add_argument("--no-verify", action="store_true", help="skip the onnxruntime-vs-torch check")
    p.set_defaults(func=run)


def run(args) -> int:
    size = parse_size(args.size)
    if (args.ckpt is None) == (args.from_sc_depth_pl is None):
        raise ModelError("export: give exactly one of CKPT or --from-sc-depth-pl CKPT")
    if args.from_sc_depth_pl is not None:
        from ..learning.sc_depth_pl_import import export_sc_depth_pl

        meta = export_sc_depth_pl(args.from_sc_depth_pl, args.out, size, verify=not args.no_verify,
                                  any_size=args.any_size)
    else:
        from ..learning.export import export_checkpoint

        meta = export_checkpoint(args.ckpt, args.out, size, verify=not args.no_verify, any_size=args.any_size)
    arch = meta["architecture"]
    d = arch["depth"]
    p = arch.get("pose")
    print(f"wrote {args.out}/ (depth.onnx{', pose.onnx' if p else ''}, model.json, weights.pt): "
          f"input {meta['input_width']}x{meta['input_height']}{' (any size)' if meta.get('any_size') else ''}, DepthNet ResNet-{d['num_layers']} width {d['width']:g}"
          + (f", PoseNet ResNet-{p['num_layers']} width {p['width']:g}" if p else ", no pose net")
          + f", depth range [{meta['min_depth']:.4g}, {meta['max_depth']:.4g}]")
    ex = meta.get("export", {})
    if "max_abs_diff_depth" in ex:
        print(f"onnxruntime vs torch: depth {ex['max_abs_diff_depth']:.2e}"
              + (f", pose {ex['max_abs_diff_pose']:.2e}" if "max_abs_diff_pose" in ex else ""))
    return 0
