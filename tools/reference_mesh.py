#!/usr/bin/env python
"""Fuse a dataset's own depth + ground-truth poses into a reference mesh with the project's TSDFMap.

    .venv/bin/python tools/reference_mesh.py [SEQUENCE] --frames 0:1000:10 --out runs/reference_mesh

SEQUENCE defaults to the shared 7-Scenes redkitchen sample. Any sequence that
pseudo_rgbd.io.sequences.open_sequence reads and that has depth and ground-truth poses works
(7-Scenes, TUM RGB-D); ``--direct`` reads 7-Scenes files without it (frame-XXXXXX.color.jpg,
.depth.png in mm, .pose.txt T_wc; fx = fy = 585, cx = 320, cy = 240). 585 px is the 7-Scenes *depth* camera,
whose depth and poses the reference uses, so the geometry is right; the colour camera is not registered to
it (its focal length is ~525-530 px: epipolar fit with the GT poses), so the mesh colours are shifted by up
to ~35 px at the image borders. Writes mesh.ply,
dense_points.ply and reference_mesh.json (timings, counts) into --out.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml
from tqdm import tqdm

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.dense import DenseConfig, TSDFMap, save_geometry
from pseudo_rgbd.errors import PseudoRGBDError, SequenceError
from pseudo_rgbd.io.frame import FrameData, parse_frames
from pseudo_rgbd.paths import REPO_ROOT, data_dir


class _SevenScenesFiles:
    """Minimal 7-Scenes reader (used with --direct, or when open_sequence is not available)."""

    def __init__(self, path: Path):
        import cv2

        self._cv2 = cv2
        self.path = Path(path)
        self.files = sorted(self.path.glob("frame-*.color.jpg"))
        if not self.files:
            raise SequenceError(f"{self.path}: no frame-XXXXXX.color.jpg files (expected a 7-Scenes sequence)")
        self.camera = Camera(585.0, 585.0, 320.0, 240.0, 640, 480, depth_map_factor=1000.0)
        self.indices = range(len(self.files))

    def select(self, spec):
        self.indices = parse_frames(spec, len(self.files))
        return self

    def __len__(self):
        return len(self.indices)

    def __iter__(self):
        cv2 = self._cv2
        for i in self.indices:
            stem = str(self.files[i])[: -len(".color.jpg")]
            rgb = cv2.imread(stem + ".color.jpg", cv2.IMREAD_COLOR)[..., ::-1]
            d = cv2.imread(stem + ".depth.png", cv2.IMREAD_UNCHANGED)
            depth = d.astype(np.float32) / 1000.0
            depth[d == 65535] = 0.0  # 7-Scenes marks invalid depth with 65535
            yield FrameData(i, i / 30.0, np.ascontiguousarray(rgb), depth, np.loadtxt(stem + ".pose.txt"))


def open_input(path: Path, frames: str, calib: str | None, direct: bool):
    if not direct:
        try:
            from pseudo_rgbd.io.sequences import open_sequence
        except ImportError:
            open_sequence = None
        if open_sequence is not None:
            return open_sequence(str(path), frames=frames, calib=calib)
    return _SevenScenesFiles(path).select(frames)


def parse_overrides(items: list[str]) -> dict:
    out = {}
    for it in items:
        if "=" not in it:
            raise PseudoRGBDError(f"--set '{it}': expected KEY=VALUE")
        k, v = it.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def build(seq, cfg: DenseConfig, out: Path) -> dict:
    cam = seq.camera
    if cam is None:
        raise SequenceError("the sequence has no calibration; pass --calib")
    tsdf = TSDFMap(cfg, cam)
    t_read = t_fuse = c_fuse = 0.0
    n = 0
    it = iter(seq)
    bar = tqdm(total=len(seq), desc="fusing", unit="frame")
    while True:
        t0 = time.perf_counter()
        f = next(it, None)
        t_read += time.perf_counter() - t0
        if f is None:
            break
        if f.depth is None or f.pose_gt is None:
            raise SequenceError(f"frame {f.index}: needs depth and a ground-truth pose to build a reference mesh")
        if (f.image.shape[1], f.image.shape[0]) != (cam.width, cam.height):
            raise SequenceError(f"frame {f.index}: image {f.image.shape[1]}x{f.image.shape[0]} "
                                f"!= calibration {cam.width}x{cam.height}")
        t0, c0 = time.perf_counter(), time.process_time()
        tsdf.integrate(f.index, f.image, f.depth, f.pose_gt)
        t_fuse += time.perf_counter() - t0
        c_fuse += time.process_time() - c0
        n += 1
        bar.update(1)
    bar.close()
    if n == 0:
        raise SequenceError("no frames selected")
    t0 = time.perf_counter()
    mesh = tsdf.extract_mesh()
    pts = tsdf.extract_points()
    t_extract = time.perf_counter() - t0
    paths = save_geometry(out, mesh, pts)
    mem = tsdf.memory_bytes()
    stats = {
        "frames": n,
        "read_s": round(t_read, 3),
        "integrate_s": round(t_fuse, 3),
        "integrate_ms_per_frame": round(1e3 * t_fuse / n, 2),
        "integrate_cpu_ms_per_frame": round(1e3 * c_fuse / n, 2),  # process CPU time, all threads
        "extract_s": round(t_extract, 3),
        "vertices": len(mesh.vertices),
        "triangles": len(mesh.triangles),
        "points": len(pts.points),
        "blocks": tsdf.num_blocks,
        "block_mib": round(mem["blocks"] / 2**20, 1),
        "stored_keyframes_mib": round(mem["keyframes"] / 2**20, 1),
        "config": cfg.__dict__,
        "mesh": str(paths["mesh"]),
        "points_file": str(paths["points"]),
    }
    (out / "reference_mesh.json").write_text(json.dumps(stats, indent=2))
    return stats


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1], formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("sequence", nargs="?", default=None, help="sequence path (default: shared 7-Scenes redkitchen)")
    ap.add_argument("--frames", default="0:1000:10", help="START:STOP:STEP of the frames to fuse (default 0:1000:10)")
    ap.add_argument("--out", default=str(REPO_ROOT / "runs" / "reference_mesh"), help="output folder")
    ap.add_argument("--calib", default=None, help="calibration file (default: the sequence's own)")
    ap.add_argument("--preset", default="indoor", choices=["indoor", "driving"], help="DenseConfig defaults")
    ap.add_argument("--set", nargs="*", action="extend", default=[], metavar="KEY=VALUE", help="DenseConfig overrides, e.g. voxel_size=0.01")
    ap.add_argument("--direct", action="store_true", help="read 7-Scenes files directly, not via open_sequence")
    args = ap.parse_args(argv)
    try:
        path = Path(args.sequence) if args.sequence else data_dir() / "7scenes-redkitchen"
        cfg = DenseConfig.from_dict({"preset": args.preset, **parse_overrides(args.set)}, source="--set")
        seq = open_input(path, args.frames, args.calib, args.direct)
        stats = build(seq, cfg, Path(args.out))
    except PseudoRGBDError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    keys = ["frames", "read_s", "integrate_s", "integrate_ms_per_frame", "integrate_cpu_ms_per_frame", "extract_s", "vertices", "triangles",
            "blocks", "block_mib", "stored_keyframes_mib", "mesh"]
    print(" ".join(f"{k}={stats[k]}" for k in keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
