#!/usr/bin/env python
"""Time TSDFMap.integrate per keyframe: 7-Scenes 640x480 (sensor depth, voxel 0.02 m) and a driving-like
1226x370 analytic scene (road + building walls, voxel 0.15 m); also the Python-thread stall caused by
fusing in a 'thread' vs a 'process' DenseWorker (Open3D holds the GIL while it integrates).

    .venv/bin/python tools/bench_dense.py [--frames 0:1000:10] [--kitti-frames 40]
"""

from __future__ import annotations

import argparse
import os
import threading
import time

import numpy as np

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.dense import DenseConfig, DenseWorker, TSDFMap
from pseudo_rgbd.geometry.transforms import make_T
from pseudo_rgbd.paths import data_dir
from pseudo_rgbd.settings import load_settings

KITTI_CAM = Camera(707.0912, 707.0912, 601.8873, 183.1104, 1226, 370)  # KITTI 07 P0


def sevenscenes_frames(spec: str):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from reference_mesh import open_input  # the same reader as the reference mesh

    seq = open_input(data_dir() / "7scenes-redkitchen", spec, None, direct=False)
    return seq.camera, [(f.index, f.image, f.depth, f.pose_gt) for f in seq]


def driving_depth(cam: Camera, T_wc: np.ndarray) -> np.ndarray:
    """z-depth of a straight street: road y = +1.65 m (camera height), walls x = -6 / +7 m; RDF world."""
    u, v = np.meshgrid(np.arange(cam.width, dtype=np.float64), np.arange(cam.height, dtype=np.float64))
    r = np.stack([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, np.ones_like(u)], -1) @ T_wc[:3, :3].T
    o = T_wc[:3, 3]
    best = np.full(u.shape, np.inf)
    for axis, val in ((1, 1.65), (0, -6.0), (0, 7.0)):
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (val - o[axis]) / r[..., axis]
        best = np.where((s > 0) & (s < best), s, best)
    best[~np.isfinite(best)] = 0.0
    return best.astype(np.float32)


def driving_frames(n: int):
    rng = np.random.default_rng(0)
    out = []
    for k in range(n):
        T = make_T(np.eye(3), [0.0, 0.0, 1.0 * k])  # 1 m per keyframe along +z
        rgb = rng.integers(60, 200, (KITTI_CAM.height, KITTI_CAM.width, 3), dtype=np.uint8)
        out.append((k, rgb, driving_depth(KITTI_CAM, T), T))
    return KITTI_CAM, out


def time_integrate(cfg: DenseConfig, cam: Camera, frames) -> dict:
    t = TSDFMap(cfg, cam)
    wall, cpu, parts = [], [], []
    for kf_id, rgb, depth, T in frames:
        t0, c0 = time.perf_counter(), time.process_time()
        t.integrate(kf_id, rgb, depth, T)
        wall.append(1e3 * (time.perf_counter() - t0))
        cpu.append(1e3 * (time.process_time() - c0))
        parts.append(t.last_timing)
    t0 = time.perf_counter()
    mesh = t.extract_mesh()
    ext = time.perf_counter() - t0
    t0 = time.perf_counter()
    t.rebuild()
    reb = time.perf_counter() - t0
    med = {k: float(np.median([p[k] for p in parts])) for k in parts[0]}
    return {"n": len(frames), "ms_median": float(np.median(wall)), "ms_mean": float(np.mean(wall)),
            "cpu_ms_median": float(np.median(cpu)), **med,
            "extract_s": ext, "rebuild_s": reb, "vertices": len(mesh.vertices), "blocks": t.num_blocks}


def gil_stall(cfg: DenseConfig, cam: Camera, frames, mode: str) -> dict:
    """Longest gap seen by a Python loop (the 'tracking thread') while a worker fuses the frames."""
    gaps, stop = [], threading.Event()

    def spin():
        last = time.perf_counter()
        while not stop.is_set():
            now = time.perf_counter()
            gaps.append(now - last)
            last = now
            time.sleep(0.001)

    w = DenseWorker(cfg, cam, mode=mode)
    time.sleep(2.0 if mode == "process" else 0.0)  # let the child import open3d
    th = threading.Thread(target=spin)
    th.start()
    time.sleep(0.2)
    t0 = time.perf_counter()
    for kf_id, rgb, depth, T in frames:
        w.add_keyframe(kf_id, rgb, depth, T)
    t_put = time.perf_counter() - t0
    w.finish()
    stop.set()
    th.join()
    g = 1e3 * np.array(gaps)
    return {"mode": mode, "put_total_ms": 1e3 * t_put, "max_gap_ms": float(g.max()), "p99_gap_ms": float(np.percentile(g, 99))}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--frames", default="0:1000:10", help="7-Scenes frames (START:STOP:STEP)")
    ap.add_argument("--kitti-frames", type=int, default=40, help="number of synthetic driving keyframes")
    ap.add_argument("--no-gil", action="store_true", help="skip the worker stall measurement")
    a = ap.parse_args()
    print(f"cpus={os.cpu_count()} loadavg={open('/proc/loadavg').read().split()[:3]}")
    cam7, f7 = sevenscenes_frames(a.frames)
    print("7scenes 640x480 voxel 0.02:", time_integrate(DenseConfig(), cam7, f7))
    camk, fk = driving_frames(a.kitti_frames)
    print("driving 1226x370 voxel 0.15:", time_integrate(load_settings("driving").dense, camk, fk))
    if not a.no_gil:
        for mode in ("thread", "process"):
            print("worker stall, 7scenes:", gil_stall(DenseConfig(), cam7, f7[:30], mode))


if __name__ == "__main__":
    main()
