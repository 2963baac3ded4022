"""Writers of synthetic sequences: a TUM RGB-D folder and a video + calibration + ground truth.

TUM folder: rgb/<t>.png, depth/<t>.png (uint16, metres x depth_factor, 0 = no depth), rgb.txt,
depth.txt, groundtruth.txt (``t tx ty tz qx qy qz qw``), cam.yaml (plain YAML, with the
``depth_map_factor`` the TUM reader applies) and, with moving objects, masks/<t>.png (255 = moving).
depth_factor defaults to 5000 (TUM) for the room and 256 for the street (5000 would cap depth
at 13.1 m); depths beyond 65535/depth_factor are written as 0.
Video folder: video.mp4 (mp4v), cam.yaml, groundtruth.txt. Stamps are i / fps (6 decimals).
KITTI odometry layout (``write_kitti_layout``): ROOT/sequences/NN/image_0/%06d.png (grey), depth_0/%06d.png (the
exact depth, uint16 metres x 256 as the KITTI depth benchmark stores it, 0 beyond 255.99 m; for `--depth sensor`),
calib.txt (P0..P3: a stereo pair of KITTI_BASELINE m), times.txt, and ROOT/poses/NN.txt (T_wc relative to the first
frame), as `bench kitti` and the KITTI reader take them.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from tqdm import tqdm

from ..camera.calib import write_plain_yaml
from ..errors import SequenceError
from ..io.sequences import KITTI_DEPTH_FACTOR
from ..io.trajectory import Trajectory, write_tum
from ..io.video import even_size
from ..io.video import write_video as _write_frames

if TYPE_CHECKING:
    from . import SynthSequence

DEPTH_FACTOR = {"room": 5000.0, "street": 256.0}  # depth PNG units per metre, by scene kind


def _stamp(seq: "SynthSequence", i: int) -> float:
    return round(seq.timestamp(i), 6)


def _write_groundtruth(seq: "SynthSequence", path: Path) -> None:
    stamps = np.array([_stamp(seq, i) for i in seq.indices])
    write_tum(path, Trajectory(stamps, seq.gt_poses()))


FORMATS = ("tum", "video", "both")
KITTI_BASELINE = 0.54  # m, the KITTI stereo rig's (P1, P3 of calib.txt)


def _tum_frames(seq: "SynthSequence", out: Path | None, factor: float, progress: bool, what: str):
    """Yield the frames of ``seq``, writing each one's TUM files into ``out`` first (unless None)."""
    import cv2

    rgb_lines = ["# color images", f"# synthetic {seq.path}", "# timestamp filename"]
    depth_lines = ["# depth maps", f"# synthetic {seq.path}, depth PNG = metres x {factor:g}", "# timestamp filename"]
    if out is not None:
        for sub in ("rgb", "depth") + (("masks",) if seq.n_moving else ()):
            (out / sub).mkdir(parents=True, exist_ok=True)
    for f in tqdm(seq, total=len(seq), desc=f"synth {seq.kind} -> {what}", unit="frame", disable=not progress):
        if out is not None:
            name = f"{_stamp(seq, f.index):.6f}.png"
            if not cv2.imwrite(str(out / "rgb" / name), cv2.cvtColor(f.image, cv2.COLOR_RGB2BGR)):
                raise SequenceError(f"{out / 'rgb' / name}: cannot write the image")
            d = np.round(f.depth.astype(np.float64) * factor)
            d[(d > 65535) | ~np.isfinite(d)] = 0
            cv2.imwrite(str(out / "depth" / name), d.astype(np.uint16))
            if seq.n_moving:
                cv2.imwrite(str(out / "masks" / name), seq.moving_mask(f.index).astype(np.uint8) * 255)
            rgb_lines.append(f"{_stamp(seq, f.index):.6f} rgb/{name}")
            depth_lines.append(f"{_stamp(seq, f.index):.6f} depth/{name}")
        yield f
    if out is not None:
        (out / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
        (out / "depth.txt").write_text("\n".join(depth_lines) + "\n")


def write_sequence(seq: "SynthSequence", out_dir: str | Path, fmt: str = "tum", depth_factor: float | None = None,
                   progress: bool = True) -> Path:
    """Write the (selected frames of the) sequence as ``fmt``: 'tum', 'video' or 'both' (one render pass).

    'both' puts the TUM files and video.mp4 in the same folder (sharing cam.yaml and
    groundtruth.txt) and so needs an even frame size. Returns out_dir.
    """
    import cv2

    if fmt not in FORMATS:
        raise SequenceError(f"synthetic output format '{fmt}': expected one of {', '.join(FORMATS)}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cam = seq.camera
    tum, video = fmt in ("tum", "both"), fmt in ("video", "both")
    if tum and video and (cam.width % 2 or cam.height % 2):
        raise SequenceError(f"synthetic output format 'both': frame size {cam.width}x{cam.height} must be even "
                            "(the video would be padded and not match the TUM images); use an even --size")
    scene_kind = getattr(getattr(seq, "scene", None), "kind", seq.kind)  # 'handheld' films the room
    factor = float(depth_factor if depth_factor is not None else DEPTH_FACTOR.get(scene_kind, 5000.0))
    frames = _tum_frames(seq, out if tum else None, factor, progress, str(out))
    if video:
        path = out / "video.mp4"
        w, h = even_size(cam.width, cam.height, "pad")
        n = _write_frames(path, (f.image for f in frames), fps=seq.fps, even="pad")
        cap = cv2.VideoCapture(str(path))
        try:
            rw, rh = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
            rn = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        finally:
            cap.release()
        if (rw, rh) != (w, h) or rn != n:
            raise SequenceError(f"{path}: read back as {rw}x{rh} with {rn} frames, expected {w}x{h} with {n} frames")
        cam = replace(cam, width=w, height=h)
    else:
        for _ in frames:
            pass
    write_plain_yaml(replace(cam, depth_map_factor=factor) if tum else cam, out / "cam.yaml")
    _write_groundtruth(seq, out / "groundtruth.txt")
    return out


def write_tum_folder(seq: "SynthSequence", out_dir: str | Path, depth_factor: float | None = None,
                     progress: bool = True) -> Path:
    """Write the (selected frames of the) sequence as a TUM RGB-D folder; returns the folder."""
    return write_sequence(seq, out_dir, "tum", depth_factor, progress)


def write_video(seq: "SynthSequence", out_dir: str | Path, progress: bool = True) -> Path:
    """Write the (selected frames of the) sequence as out_dir/video.mp4 + cam.yaml + groundtruth.txt.

    Odd frame sizes are padded by one replicated column/row (right/bottom; cx, cy unchanged) and
    cam.yaml has the padded size. The written file is read back: its frame size and count must
    match. Returns the video path.
    """
    write_sequence(seq, out_dir, "video", progress=progress)
    return Path(out_dir) / "video.mp4"


def write_kitti_layout(seq: "SynthSequence", root: str | Path, name: str = "00", progress: bool = True) -> Path:
    """Write the (selected frames of the) sequence as KITTI odometry sequence ``name`` under root (module
    docstring); returns root/sequences/name."""
    import cv2

    from ..io.trajectory import write_kitti

    seq_dir = Path(root) / "sequences" / name
    (seq_dir / "image_0").mkdir(parents=True, exist_ok=True)
    (seq_dir / "depth_0").mkdir(exist_ok=True)
    c = seq.camera
    K = c.K
    rows = []
    for k, tx in enumerate((0.0, -c.fx * KITTI_BASELINE, 0.0, -c.fx * KITTI_BASELINE)):
        P = np.c_[K, [tx, 0.0, 0.0]]
        rows.append(f"P{k}: " + " ".join(f"{v:.12e}" for v in P.reshape(-1)))
    (seq_dir / "calib.txt").write_text("\n".join(rows) + "\n")
    stamps = []
    for k, f in enumerate(tqdm(seq, total=len(seq), desc=f"synth {seq.kind} -> {seq_dir}", unit="frame",
                               disable=not progress)):
        gray = cv2.cvtColor(f.image, cv2.COLOR_RGB2GRAY)
        if not cv2.imwrite(str(seq_dir / "image_0" / f"{k:06d}.png"), gray):
            raise SequenceError(f"{seq_dir / 'image_0'}: cannot write frame {k}")
        if f.depth is not None:
            d = np.where(np.isfinite(f.depth) & (f.depth > 0), f.depth, 0.0) * KITTI_DEPTH_FACTOR
            cv2.imwrite(str(seq_dir / "depth_0" / f"{k:06d}.png"), np.where(d < 65535, np.rint(d), 0).astype(np.uint16))
        stamps.append(_stamp(seq, f.index))
    (seq_dir / "times.txt").write_text("".join(f"{t:.6e}\n" for t in stamps))
    gt = seq.gt_poses()
    rel = np.linalg.inv(gt[0]) @ gt  # KITTI: poses of camera 0 in the first frame's coordinates
    write_kitti(Path(root) / "poses" / f"{name}.txt", Trajectory(np.arange(len(rel), dtype=np.float64), rel))
    return seq_dir

