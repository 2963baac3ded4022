"""Files a SLAM run writes: trajectory.tum / .kitti, keyframes.tum, map_points.ply, run.json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..io.trajectory import Trajectory, write_kitti, write_tum
from .system import TIMING_KEYS, SlamResult


def write_ply(path: str | Path, xyz: np.ndarray, rgb: np.ndarray | None = None) -> None:
    """ASCII PLY of points (N,3) with optional uint8 colours (N,3)."""
    path = Path(path)
    n = len(xyz)
    header = ["ply", "format ascii 1.0", f"element vertex {n}", "property float x", "property float y",
              "property float z"]
    if rgb is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    with open(path, "w") as f:
        f.write("\n".join(header) + "\n")
        if n:
            if rgb is not None:
                data = np.concatenate([xyz.astype(np.float64), rgb.astype(np.float64)], 1)
                np.savetxt(f, data, fmt="%.6f %.6f %.6f %d %d %d")
            else:
                np.savetxt(f, xyz, fmt="%.6f %.6f %.6f")


def run_summary(res: SlamResult, extra: dict | None = None) -> dict:
    """The run.json dictionary."""
    n = len(res.poses)
    d = {
        "frames": int(n),
        "tracked": int(res.tracked.sum()) if n else 0,
        "lost_frames": [int(i) for i in res.lost_frames],
        "keyframes": int(len(res.keyframes)),
        "map_points": int(len(res.points)),
        "loops": int(res.loops),
        "relocalizations": int(res.relocalizations),
        "wall_s": round(float(res.wall_s), 3),
        "fps": round(float(n / res.wall_s), 3) if res.wall_s > 0 else 0.0,
        "timing_ms": {k: round(float(res.timing_ms.get(k, 0.0)), 3) for k in TIMING_KEYS},
        "input_frames": int(res.n_input_frames),
        "frames_without_pose": [],
        "interrupted": bool(res.interrupted),
        "stats": res.stats,
    }
    if extra:
        d.update(extra)
    return d


def write_outputs(res: SlamResult, out_dir: str | Path, extra: dict | None = None,
                  gt: Trajectory | None = None) -> dict:
    """Write every output of a run into out_dir; returns the run.json dict. One pose per processed frame
    (lost frames carry the pose the run continued from and are listed in run.json 'lost_frames');
    input frames never reached (interrupted run) are listed in 'frames_without_pose' by count."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    traj = Trajectory(res.stamps, res.poses)
    write_tum(out / "trajectory.tum", traj)
    write_kitti(out / "trajectory.kitti", traj)
    kf_stamps = np.array([k.timestamp for k in res.keyframes], dtype=np.float64)
    write_tum(out / "keyframes.tum", Trajectory(kf_stamps, res.kf_poses.reshape(-1, 4, 4)))
    write_ply(out / "map_points.ply", res.points, res.colors)
    if gt is not None and len(gt):
        write_tum(out / "groundtruth.tum", gt)
    summary = run_summary(res, extra)
    missing = res.n_input_frames - len(res.poses)
    if missing > 0:
        summary["frames_without_pose"] = {"count": int(missing), "reason": "run stopped before these frames"}
    (out / "run.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def timing_table(summary: dict) -> str:
    """Per-stage timing summary printed at the end of a run."""
    t = summary["timing_ms"]
    lines = [f"frames {summary['frames']}  tracked {summary['tracked']}  lost {len(summary['lost_frames'])}  "
             f"keyframes {summary['keyframes']}  map points {summary['map_points']}",
             f"wall {summary['wall_s']:.1f} s  ({summary['fps']:.1f} frames/s)",
             "mean ms per frame: " + "  ".join(f"{k} {t[k]:.1f}" for k in TIMING_KEYS)]
    base = t["depth"] + t["features"]
    if base > 0 and summary["frames"]:
        ovh = 1000.0 * summary["wall_s"] / summary["frames"] / base
        lines.append(f"pipeline overhead (wall / (depth + features)): {ovh:.2f}")
    return "\n".join(lines)
