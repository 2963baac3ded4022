"""`pseudo-rgbd calibrate`: camera intrinsics and distortion from a chessboard video, image folder or live camera."""

from __future__ import annotations

import itertools
import re
import sys

from ..errors import ConfigError
from .parsers import add_command

LIVE_MAX_FRAMES = 900  # a live camera: frames read (30 s at 30 Hz) unless Ctrl-C stops earlier


def register(subparsers) -> None:
    p = add_command(subparsers, "calibrate", run,
                    "calibrate a camera from a chessboard video / image folder / live camera")
    p.add_argument("input", help="video file, image folder, or a live camera (0, /dev/video0) / stream URL")
    p.add_argument("--board", required=True, metavar="COLSxROWS",
                   help="inner corners of the chessboard, e.g. 9x6 for a board of 10 x 7 squares")
    p.add_argument("--square", type=float, required=True, metavar="M", help="square size in metres, e.g. 0.025")
    p.add_argument("--out", required=True, help="calibration YAML to write, e.g. cam.yaml")
    p.add_argument("--every", type=int, default=1, metavar="N", help="search every N-th frame (default 1)")
    p.add_argument("--max-views", type=int, default=30, help="views used for the calibration (default 30)")
    p.add_argument("--max-frames", type=int, default=None,
                   help=f"frames read (default: all of a file; {LIVE_MAX_FRAMES} of a live camera, or until Ctrl-C)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _board(spec: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)[xX](\d+)", spec.strip())
    if not m or min(int(m.group(1)), int(m.group(2))) < 2:
        raise ConfigError(f"--board {spec}: expected inner corners COLSxROWS, e.g. 9x6 (at least 2x2)")
    return int(m.group(1)), int(m.group(2))


def _frames(seq, limit: int | None):
    """(index, image) pairs; a Ctrl-C ends a live capture (the frames so far are used)."""
    it = ((fd.index, fd.image) for fd in seq)
    if limit is not None:
        it = itertools.islice(it, limit)
    try:
        yield from it
    except KeyboardInterrupt:
        print("\n[calibrate] stopped: calibrating with the frames so far", file=sys.stderr)


def run(args) -> int:
    """Find a printed chessboard in the frames, pick views that cover the image and the board poses, and calibrate
    (OpenCV: fx, fy, cx, cy, k1, k2, p1, p2). Writes the plain YAML that --calib reads, and prints the reprojection
    error. Film the board from many angles and distances, into the image corners too."""
    from ..camera.calibrate import calibrate, calibration_yaml
    from ..io.live import LiveSequence, is_live_source
    from ..io.sequences import open_sequence
    from ..io.trajectory import write_atomic

    board = _board(args.board)
    if not args.square > 0:
        raise ConfigError(f"--square {args.square}: expected the square size in metres (> 0)")
    if args.every < 1 or args.max_views < 6:
        raise ConfigError("--every must be >= 1 and --max-views >= 6")
    live = is_live_source(args.input)
    seq = LiveSequence(args.input, None) if live else open_sequence(args.input)
    limit = args.max_frames if args.max_frames is not None else (LIVE_MAX_FRAMES if live else None)
    cal = calibrate(_frames(seq, limit), board, args.square, args.max_views, args.every,
                    progress=not args.no_progress)
    write_atomic(args.out, calibration_yaml(cal, board, args.square))
    c = cal.camera
    worst = max(cal.view_errors) if cal.view_errors else 0.0
    print(f"board found in {cal.detected} of {cal.frames} frames; {len(cal.used)} views used")
    print(f"fx {c.fx:.2f}  fy {c.fy:.2f}  cx {c.cx:.2f}  cy {c.cy:.2f}  distortion "
          f"{' '.join(f'{x:.5f}' for x in c.dist)}")
    print(f"RMS reprojection error {cal.rms:.3f} px (worst view {worst:.3f} px)")
    print(f"wrote {args.out}")
    return 0
