"""`pseudo-rgbd synth`: render a synthetic sequence with exact ground truth to a TUM folder and/or a video."""

from __future__ import annotations

import argparse
import time

from ..errors import ConfigError


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--size '{text}': expected WIDTHxHEIGHT, e.g. 320x240") from None
    if w < 8 or h < 8:
        raise argparse.ArgumentTypeError(f"--size '{text}': expected at least 8x8")
    return w, h


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "synth",
        help="render a synthetic sequence (room / handheld / street) with exact depth and poses",
        description="Render a deterministic synthetic sequence with exact ground truth: 'room' (indoor, handheld "
                    "closed loop, 30 fps), 'handheld' (the room, fast pan/tilt/roll from one spot, ~1.7 deg per frame) or "
                    "'street' (driving, 1 m/frame at 10 fps). Writes a TUM RGB-D folder "
                    "(rgb/, depth/, rgb.txt, depth.txt, groundtruth.txt, cam.yaml, masks/ with --moving) and/or "
                    "video.mp4 + cam.yaml + groundtruth.txt, or (--format kitti) a KITTI odometry layout "
                    "OUT/sequences/NN/{image_0,calib.txt,times.txt} + OUT/poses/NN.txt for `bench kitti`.",
    )
    p.add_argument("kind", choices=["room", "handheld", "street"], help="scene type")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frames", type=int, default=300, help="number of frames (default 300)")
    p.add_argument("--size", type=_size, default=(320, 240), help="WIDTHxHEIGHT (default 320x240)")
    p.add_argument("--seed", type=int, default=0, help="random seed of scene and path (default 0)")
    p.add_argument("--moving", type=int, default=0, help="number of independently moving objects (default 0)")
    p.add_argument("--format", choices=["tum", "video", "both", "kitti"], default="both",
                   help="tum folder, video.mp4, both in the same folder (default), or a KITTI odometry layout")
    p.add_argument("--seq", default="00", metavar="NN", help="--format kitti: the sequence number (default 00)")
    p.add_argument("--fx", type=float, default=None, help="focal length in pixels (default 0.78125 x width)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..synth import generate, write_sequence
    from ..synth.writer import write_kitti_layout

    if args.frames < 1:
        raise ConfigError(f"--frames {args.frames}: expected a positive number of frames")
    if args.moving < 0:
        raise ConfigError(f"--moving {args.moving}: expected >= 0")
    w, h = args.size
    t0 = time.time()
    seq = generate(args.kind, args.frames, width=w, height=h, seed=args.seed, moving_objects=args.moving, fx=args.fx)
    if args.format == "kitti":
        if not args.seq.isdigit():
            raise ConfigError(f"--seq {args.seq}: expected a sequence number such as 00")
        out = write_kitti_layout(seq, args.out, f"{int(args.seq):02d}")
    else:
        out = write_sequence(seq, args.out, args.format)
    print(f"wrote {len(seq)} {args.kind} frames ({w}x{h}, {args.format}) to {out} in {time.time() - t0:.1f} s")
    return 0
