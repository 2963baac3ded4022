"""Files a SLAM run writes: trajectory.tum / .kitti, keyframes.tum, map_points.ply, run.json (schema:
docs/OUTPUTS.md), and while it runs the journal trajectory.partial.tum.

Every file is written whole or not at all (temporary file + rename). The journal gets each frame's online pose
(T_wc, map units) the moment it is tracked, one flushed TUM line per frame, so a run killed with SIGKILL leaves
every tracked frame on disk; the final trajectory.tum (poses after BA and loops) replaces it at the end.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from ..io.ply import write_ply
from ..io.trajectory import TUM_HEADER, Trajectory, tum_line, write_atomic, write_kitti, write_tum
from .system import TIMING_KEYS, SlamObserver, SlamResult

RUN_FORMAT = "pseudo-rgbd-run"
# 1: no format fields, stats.observer_errors; 2: format fields, errors; 3: map, stats.odometry_frames; 4: stats
# points_triangulated, frames_refined, refine_s; 5: preset, config {preset, slam, loop, dense, viz}; 6:
# stats.cv_predictions; 7: adapt.slam_pass, slam_pass_s, sparse_frames; 8: adapt.depth_unit_scale (docs/OUTPUTS.md)
RUN_FORMAT_VERSION = 8
JOURNAL_NAME = "trajectory.partial.tum"


class PoseJournal(SlamObserver):
    """Appends each frame's online pose to a TUM file (or a stream such as stdout), flushed per line."""

    name = "pose journal"

    def __init__(self, target: "str | Path | io.TextIOBase"):
        if isinstance(target, (str, Path)):
            self.path: Path | None = Path(target)
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "w", buffering=1)  # line buffered: one write per frame
            self._own = True
        else:
            self.path, self._f, self._own = None, target, False
        self._f.write(TUM_HEADER + "\n")
        self._f.flush()

    def on_frame(self, frame, T_wc, tracked_kps) -> None:
        self._f.write(tum_line(frame.timestamp, T_wc) + "\n")
        self._f.flush()

    def on_finish(self, result) -> None:
        self.close()

    def close(self) -> None:
        if self._own and not self._f.closed:
            self._f.close()


def run_summary(res: SlamResult, extra: dict | None = None) -> dict:
    """The run.json dictionary."""
    n = len(res.poses)
    d = {
        "format": RUN_FORMAT,
        "format_version": RUN_FORMAT_VERSION,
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
        "frames_without_pose": {"count": 0, "reason": None},
        "frames_without_depth": [int(i) for i in res.frames_without_depth],
        "pose_jumps": [int(i) for i in res.pose_jumps],
        "unreadable_frames": [],
        "dropped_frames": [],
        "latency_ms": res.latency_ms,
        "interrupted": bool(res.interrupted),
        "errors": list(res.errors),
        "stats": res.stats,
    }
    if extra:
        d.update(extra)
    return d


def write_outputs(res: SlamResult, out_dir: str | Path, extra: dict | None = None,
                  gt: Trajectory | None = None) -> dict:
    """Write every output of a run into out_dir (trajectory first, the journal removed after it); returns the
    run.json dict. One pose per processed frame (lost frames carry the pose the run continued from and are
    listed in run.json 'lost_frames'); input frames never reached (interrupted run) are listed in
    'frames_without_pose' by count."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    traj = Trajectory(res.stamps, res.poses)
    write_tum(out / "trajectory.tum", traj)
    (out / JOURNAL_NAME).unlink(missing_ok=True)
    write_kitti(out / "trajectory.kitti", traj)
    kf_stamps = np.array([k.timestamp for k in res.keyframes], dtype=np.float64)
    write_tum(out / "keyframes.tum", Trajectory(kf_stamps, res.kf_poses.reshape(-1, 4, 4)))
    write_ply(out / "map_points.ply", res.points, res.colors)
    if gt is not None and len(gt):
        write_tum(out / "groundtruth.tum", gt)
    return write_run_json(res, out, extra)


def write_run_json(res: SlamResult, out_dir: str | Path, extra: dict | None = None) -> dict:
    """Write (or rewrite, e.g. once the dense map and the viewer have finished) OUT/run.json; returns it."""
    summary = run_summary(res, extra)
    n_dropped = len(summary["dropped_frames"])
    if summary.get("live"):  # a camera or stream: every frame that arrived was processed or dropped
        summary["input_frames"] = len(res.poses) + n_dropped
    missing = res.n_input_frames - len(res.poses) - n_dropped
    if missing > 0:
        summary["frames_without_pose"] = {"count": int(missing), "reason": "run stopped before these frames"}
    write_atomic(Path(out_dir) / "run.json", json.dumps(summary, indent=2) + "\n")
    return summary


def timing_table(summary: dict) -> str:
    """Per-stage timing summary printed at the end of a run."""
    t = summary["timing_ms"]
    lines = [f"frames {summary['frames']}  tracked {summary['tracked']}  lost {len(summary['lost_frames'])}  "
             f"pose jumps {len(summary.get('pose_jumps') or [])}  keyframes {summary['keyframes']}  "
             f"map points {summary['map_points']}",
             f"wall {summary['wall_s']:.1f} s  ({summary['fps']:.1f} frames/s)",
             "mean ms per frame: " + "  ".join(f"{k} {t[k]:.1f}" for k in TIMING_KEYS)]
    lat = summary.get("latency_ms")
    if lat:
        lines.append(f"latency (frame read -> pose) median {lat['median']:.1f} ms, p95 {lat['p95']:.1f} ms; "
                     f"dropped frames {len(summary.get('dropped_frames') or [])}")
    base = t["depth"] + t["features"]
    if base > 0 and summary["frames"]:
        ovh = 1000.0 * summary["wall_s"] / summary["frames"] / base
        lines.append(f"pipeline overhead (wall / (depth + features)): {ovh:.2f}")
    return "\n".join(lines)
