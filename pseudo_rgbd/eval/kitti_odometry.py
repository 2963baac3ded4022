"""KITTI odometry evaluation, the same algorithm as Huangying-Zhan/kitti-odom-eval (kitti_odometry.py).

Steps, per sequence (poses are T_wc of the left camera, frames keyed by their KITTI index):
1. Both trajectories are re-expressed relative to the first (smallest-index) estimated frame:
   est[k] <- inv(est[k0]) est[k], gt[k] <- inv(gt[k0]) gt[k] for every frame k the estimate has.
   As in kitti-odom-eval, ground-truth frames the estimate lacks are left as they are.
2. Optional alignment of the estimate on the xyz of its frames:
   'scale' (least-squares scale s = sum(x.y)/sum(x.x) of the positions), '6dof'/'7dof' (Umeyama
   SE(3)/Sim(3), translation scaled then the transform applied), 'scale_7dof' (Sim(3) Umeyama
   scale only).
3. Devkit segment errors: path distances along all ground-truth frames; for first frames 0, 10,
   20, ... and lengths 100..800 m, the segment ends at the first frame farther than the length;
   segments whose first or last frame the estimate lacks are skipped.  Per segment
   E = inv(inv(est_a) est_b) (inv(gt_a) gt_b); t_err = |t(E)| / length, r_err = angle(E) / length.
   Sequence t_err (%) and r_err (deg/100 m) are the means over all segments.
4. ATE: RMSE of the position differences over the estimated frames (after alignment).
5. RPE: mean over consecutive frames (k, k+1) of |t(E)| (m) and angle(E) (deg) with
   E = inv(inv(gt_k) gt_k+1) (inv(est_k) est_k+1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import TrajectoryError
from ..geometry.transforms import umeyama
from ..io.trajectory import Trajectory, read_kitti

SEGMENT_LENGTHS = (100, 200, 300, 400, 500, 600, 700, 800)  # metres (KITTI devkit)
STEP_SIZE = 10  # first frames every 10 frames (KITTI devkit)
FRAME_PERIOD = 0.1  # s, 10 Hz, only used for the per-segment speed
ALIGNMENTS = ("none", "scale", "scale_7dof", "6dof", "7dof")


@dataclass
class KittiResult:
    """Metrics of one sequence; units: t_err %, r_err deg/100 m, ate m, rpe_trans m, rpe_rot deg.

    segments: (M,5) rows [first_frame, r_err rad/m, t_err 1/1 (per metre), length m, speed m/s];
    gt / est: re-expressed ground truth and aligned estimate on the estimated frames (sorted), for plots.
    """

    t_err: float
    r_err: float
    ate: float
    rpe_trans: float
    rpe_rot: float
    scale: float
    num_frames: int
    segments: np.ndarray = field(repr=False)
    gt: Trajectory = field(repr=False)
    est: Trajectory = field(repr=False)
    gt_frames: int = 0  # frames of the ground-truth file (num_frames < gt_frames: a partial estimate)

    def to_dict(self) -> dict:
        """Metrics for JSON; t_err / r_err are None (null) without any complete segment, where the table
        (as kitti-odom-eval) shows 0."""
        none = len(self.segments) == 0
        return {
            "t_err": None if none else self.t_err, "r_err": None if none else self.r_err, "ate": self.ate,
            "rpe_trans": self.rpe_trans, "rpe_rot": self.rpe_rot,
            "scale": self.scale, "frames": self.num_frames, "gt_frames": self.gt_frames,
            "segments": int(len(self.segments)),
        }


def _frame_keys(traj: Trajectory, what: str) -> np.ndarray:
    keys = np.round(traj.stamps).astype(np.int64)
    if not np.array_equal(keys, traj.stamps):
        raise TrajectoryError(f"{what} trajectory: expected integer KITTI frame indices as stamps")
    if len(np.unique(keys)) != len(keys):
        raise TrajectoryError(f"{what} trajectory: expected each KITTI frame index once, found duplicates")
    return keys


def _rotation_error(E: np.ndarray) -> np.ndarray:
    """Devkit rotation angle (rad) of stacked 4x4 errors: arccos(clip((trace-1)/2))."""
    d = 0.5 * (E[:, 0, 0] + E[:, 1, 1] + E[:, 2, 2] - 1.0)
    return np.arccos(np.clip(d, -1.0, 1.0))


def _translation_error(E: np.ndarray) -> np.ndarray:
    return np.sqrt(E[:, 0, 3] ** 2 + E[:, 1, 3] ** 2 + E[:, 2, 3] ** 2)


def _relative(Pa: np.ndarray, Pb: np.ndarray) -> np.ndarray:
    return np.linalg.inv(Pa) @ Pb


def evaluate_kitti(gt: Trajectory, est: Trajectory, align: str = "7dof") -> KittiResult:
    """KITTI odometry metrics of an estimate against ground truth (both stamped by frame index)."""
    if align not in ALIGNMENTS:
        raise TrajectoryError(f"--align '{align}': expected one of {', '.join(ALIGNMENTS)}")
    gt_keys = _frame_keys(gt, "ground-truth")
    est_keys = _frame_keys(est, "estimated")
    if len(est_keys) < 2:
        raise TrajectoryError("estimated trajectory: expected at least 2 frames")
    gt_order = np.argsort(gt_keys, kind="stable")
    gt_keys_sorted = gt_keys[gt_order]
    pos_in_gt = np.searchsorted(gt_keys_sorted, est_keys)
    bad = (pos_in_gt >= len(gt_keys_sorted)) | (gt_keys_sorted[np.minimum(pos_in_gt, len(gt_keys) - 1)] != est_keys)
    if np.any(bad):
        k = int(est_keys[np.argmax(bad)])
        raise TrajectoryError(f"estimated trajectory: frame {k} has no ground truth (ground truth frames {gt_keys.min()}..{gt_keys.max()})")
    gt_idx_of_est = gt_order[pos_in_gt]  # index into gt arrays for each estimated frame (file order)

    # 1. re-express relative to the first estimated frame (smallest index)
    i0 = int(np.argmin(est_keys))
    est_P = np.linalg.inv(est.poses[i0]) @ est.poses
    gt_all = gt.poses.copy()
    gt_all[gt_idx_of_est] = np.linalg.inv(gt.poses[gt_idx_of_est[i0]]) @ gt.poses[gt_idx_of_est]
    gt_P = gt_all[gt_idx_of_est]

    # 2. alignment on the positions of the estimated frames
    scale = 1.0
    if align == "scale":
        x, y = est_P[:, :3, 3], gt_P[:, :3, 3]
        scale = float(np.sum(x * y) / np.sum(x**2))
        est_P[:, :3, 3] *= scale
    elif align in ("scale_7dof", "6dof", "7dof"):
        R, t, s = umeyama(est_P[:, :3, 3], gt_P[:, :3, 3], with_scale=align != "6dof")
        scale = float(s)
        est_P[:, :3, 3] *= s
        if align != "scale_7dof":
            A = np.eye(4)
            A[:3, :3], A[:3, 3] = R, t
            est_P = A @ est_P

    # 3. devkit segment errors
    segments = _sequence_errors(gt_all[gt_order], gt_keys_sorted, est_P, est_keys)
    if len(segments):
        t_err = float(np.mean(segments[:, 2]) * 100)
        r_err = float(np.mean(segments[:, 1]) / np.pi * 180 * 100)
    else:  # kitti-odom-eval reports 0 when no segment fits
        t_err = r_err = 0.0

    # 4. ATE
    diff = gt_P[:, :3, 3] - est_P[:, :3, 3]
    ate = float(np.sqrt(np.mean(np.sum(diff**2, axis=1))))

    # 5. RPE over consecutive frames (k, k+1), k in file order except the last line
    key_to_i = {int(k): i for i, k in enumerate(est_keys)}
    pairs = [(key_to_i[int(k)], key_to_i[int(k) + 1]) for k in est_keys[:-1] if int(k) + 1 in key_to_i]
    if pairs:
        a, b = np.array(pairs).T
        E = np.linalg.inv(_relative(gt_P[a], gt_P[b])) @ _relative(est_P[a], est_P[b])
        rpe_trans = float(np.mean(_translation_error(E)))
        rpe_rot = float(np.mean(_rotation_error(E)) * 180 / np.pi)
    else:
        rpe_trans = rpe_rot = float("nan")

    order = np.argsort(est_keys, kind="stable")
    return KittiResult(
        t_err=t_err, r_err=r_err, ate=ate, rpe_trans=rpe_trans, rpe_rot=rpe_rot, scale=scale,
        num_frames=len(est_keys), segments=segments, gt_frames=len(gt_all),
        gt=Trajectory(est_keys[order].astype(np.float64), gt_P[order]),
        est=Trajectory(est_keys[order].astype(np.float64), est_P[order]),
    )


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length (m) at each pose along the given (sorted) poses, 0 at the first."""
    d = poses[:-1, :3, 3] - poses[1:, :3, 3]
    step = np.sqrt(d[:, 0] ** 2 + d[:, 1] ** 2 + d[:, 2] ** 2)
    return np.concatenate([[0.0], np.cumsum(step)])


def _sequence_errors(gt_sorted: np.ndarray, gt_keys: np.ndarray, est_P: np.ndarray, est_keys: np.ndarray) -> np.ndarray:
    """Devkit segment errors, rows [first_frame, r_err/len, t_err/len, len, speed]."""
    dist = trajectory_distances(gt_sorted)
    est_index = {int(k): i for i, k in enumerate(est_keys)}
    firsts, lasts, lens = [], [], []
    for first in range(0, len(gt_sorted), STEP_SIZE):
        for length in SEGMENT_LENGTHS:
            last = int(np.searchsorted(dist, dist[first] + length, side="right"))  # first dist > d0 + L
            if last >= len(dist):
                continue
            kf, kl = int(gt_keys[first]), int(gt_keys[last])
            if kf not in est_index or kl not in est_index:
                continue
            firsts.append(first)
            lasts.append(last)
            lens.append(length)
    if not firsts:
        return np.zeros((0, 5))
    f, l, L = np.array(firsts), np.array(lasts), np.array(lens, dtype=np.float64)
    ef = np.array([est_index[int(gt_keys[i])] for i in f])
    el = np.array([est_index[int(gt_keys[i])] for i in l])
    delta_gt = _relative(gt_sorted[f], gt_sorted[l])
    delta_est = _relative(est_P[ef], est_P[el])
    E = np.linalg.inv(delta_est) @ delta_gt
    r = _rotation_error(E)
    t = _translation_error(E)
    speed = L / (FRAME_PERIOD * (gt_keys[l] - gt_keys[f] + 1.0))
    return np.stack([gt_keys[f].astype(np.float64), r / L, t / L, L, speed], axis=1)


def evaluate_kitti_dirs(gt_dir, est_dir, seqs: list[str] | None = None, align: str = "7dof") -> dict[str, KittiResult]:
    """Evaluate est_dir/SS.txt against gt_dir/SS.txt for each sequence name SS (default: all in est_dir with gt)."""
    gt_dir, est_dir = Path(gt_dir), Path(est_dir)
    for d, what in ((gt_dir, "--gt-dir"), (est_dir, "--est-dir")):
        if not d.is_dir():
            raise TrajectoryError(f"{what} {d}: expected a folder of KITTI pose files SS.txt")
    if not seqs:
        seqs = sorted(p.stem for p in est_dir.glob("*.txt") if (gt_dir / p.name).exists())
        if not seqs:
            raise TrajectoryError(f"--est-dir {est_dir}: expected pose files SS.txt matching files in {gt_dir}")
    out = {}
    for s in seqs:
        name = _seq_name(s)
        gt_file, est_file = gt_dir / f"{name}.txt", est_dir / f"{name}.txt"
        for p in (gt_file, est_file):
            if not p.exists():
                raise TrajectoryError(f"trajectory file {p}: not found (sequence {name})")
        out[name] = evaluate_kitti(read_kitti(gt_file), read_kitti(est_file), align=align)
    return out


def _seq_name(s: str) -> str:
    s = str(s)
    return f"{int(s):02d}" if s.isdigit() else s
