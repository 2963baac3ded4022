"""Absolute and relative pose errors (APE/ATE and RPE) as evo computes them.

- Association (evo ``sync.associate_trajectories``, nearest-time method): the trajectory with
  fewer poses is matched into the other one; for each of its stamps the nearest stamp of the other
  (after the optional offset, applied to the estimate) is taken if within max_diff.  A pose of the
  longer trajectory may be matched twice, as in evo.
- Alignment (evo ``PosePath3D.align``): Umeyama on the positions, estimate -> reference:
  'se3' (evo -a), 'sim3' (evo -as), 'scale' (evo -s, scale only), 'none'.
- APE: translation part, ``|p_est - p_ref|`` per pair (metres); statistics rmse, mean, median,
  std, min, max, sse.
- RPE: consecutive associated pairs (delta 1 frame), E = inv(inv(Q_i) Q_i+1) (inv(P_i) P_i+1)
  with Q = reference, P = estimate; translation |t(E)| (m) and rotation angle(E) (deg).
KITTI trajectories carry frame indices as stamps, so they associate index to index.
"""

from __future__ import annotations

import numpy as np

from ..errors import TrajectoryError
from ..geometry.transforms import inv_T, umeyama
from ..io.trajectory import Trajectory

ALIGNMENTS = ("se3", "sim3", "scale", "none")
STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max", "sse")


def matching_time_indices(stamps_1: np.ndarray, stamps_2: np.ndarray, max_diff: float = 0.01,
                          offset_2: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i1, i2) pairing each stamp of stamps_1 with the nearest of stamps_2 + offset_2 within max_diff.

    Ties go to the earlier stamp of stamps_2 (as np.argmin / evo's binary search).
    """
    s1 = np.asarray(stamps_1, dtype=np.float64)
    s2 = np.asarray(stamps_2, dtype=np.float64) + offset_2
    if len(s1) == 0 or len(s2) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    if np.all(np.diff(s2) >= 0):
        # sorted: nearest of the two neighbours of the insertion point
        j = np.minimum(np.searchsorted(s2, s1, side="right"), len(s2) - 1)
        diff_ub = s2[j] - s1
        diff_lb = np.where(j > 0, s1 - s2[np.maximum(j - 1, 0)], np.inf)
        take_ub = (diff_ub <= max_diff) & (diff_ub < diff_lb)
        take_lb = ~take_ub & (diff_lb <= max_diff) & (diff_lb <= diff_ub)
        in_range = (s1 >= s2[0] - max_diff) & (s1 <= s2[-1] + max_diff)
        ok = (take_ub | take_lb) & in_range
        best = np.where(take_ub, j, j - 1)
        i1 = np.nonzero(ok)[0]
        return i1, best[ok].astype(np.int64)
    # unsorted: linear search
    i1, i2 = [], []
    for i, s in enumerate(s1):
        d = np.abs(s2 - s)
        k = int(np.argmin(d))
        if d[k] <= max_diff:
            i1.append(i)
            i2.append(k)
    return np.array(i1, dtype=np.int64), np.array(i2, dtype=np.int64)


def associate(ref: Trajectory, est: Trajectory, max_diff: float = 0.01,
              offset: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i_ref, i_est) of associated poses, evo style (shorter trajectory matched into the longer).

    offset (s) is added to the estimate's stamps.
    """
    est_longer = len(est) > len(ref)
    if est_longer:
        i_ref, i_est = matching_time_indices(ref.stamps, est.stamps, max_diff, offset)
    else:
        i_est, i_ref = matching_time_indices(est.stamps, ref.stamps, max_diff, -offset)
    if len(i_ref) == 0:
        raise TrajectoryError(
            f"no matching timestamps between reference ({len(ref)} poses, {_span(ref)}) and estimate "
            f"({len(est)} poses, {_span(est)}) within max. difference {max_diff} s (offset {offset} s)"
        )
    return i_ref, i_est


def _span(t: Trajectory) -> str:
    return f"stamps {t.stamps.min():.6f}..{t.stamps.max():.6f}" if len(t) else "empty"


def align_trajectory(est: Trajectory, ref: Trajectory, align: str = "se3") -> tuple[Trajectory, np.ndarray, float]:
    """Align est onto ref (same length, paired) with Umeyama on positions.

    Returns (aligned estimate, 4x4 similarity S (x_ref ~= S x_est, scale inside the 3x3 block), scale).
    """
    if align not in ALIGNMENTS:
        raise TrajectoryError(f"--align '{align}': expected one of {', '.join(ALIGNMENTS)}")
    S = np.eye(4)
    if align == "none":
        return Trajectory(est.stamps.copy(), est.poses.copy()), S, 1.0
    x, y = est.positions, ref.positions
    if len(x) < 2 or _degenerate(x) or _degenerate(y):
        raise TrajectoryError(
            f"cannot {align}-align {len(x)} associated poses: expected positions spanning at least a line"
        )
    R, t, s = umeyama(x, y, with_scale=align in ("sim3", "scale"))
    if align == "scale":
        R, t = np.eye(3), np.zeros(3)
    S[:3, :3], S[:3, 3] = s * R, t
    return apply_similarity(est, R, t, s), S, float(s)


def apply_similarity(est: Trajectory, R: np.ndarray, t: np.ndarray, s: float) -> Trajectory:
    """est moved by the similarity x -> s R x + t (positions scaled, then rotated and shifted; rotations rotated)."""
    poses = est.poses.copy()
    poses[:, :3, 3] *= s
    A = np.eye(4)
    A[:3, :3], A[:3, 3] = R, t
    return Trajectory(est.stamps.copy(), A @ poses)


def _degenerate(p: np.ndarray) -> bool:
    """True when the covariance of the points has rank < 2 (evo: Umeyama not possible)."""
    c = p - p.mean(0)
    sv = np.linalg.svd(c.T @ c / len(p), compute_uv=False)
    return np.count_nonzero(sv > np.finfo(np.float64).eps * max(1.0, sv[0])) < 2


def error_statistics(errors: np.ndarray) -> dict[str, float]:
    """evo's statistics of an error vector: rmse, mean, median, std, min, max, sse."""
    e = np.asarray(errors, dtype=np.float64)
    return {
        "rmse": float(np.sqrt(np.mean(e**2))),
        "mean": float(np.mean(e)),
        "median": float(np.median(e)),
        "std": float(np.std(e)),
        "min": float(np.min(e)),
        "max": float(np.max(e)),
        "sse": float(np.sum(e**2)),
    }


def check_association(pairs: int, n_ref: int, n_est: int, max_diff: float) -> None:
    """TrajectoryError when fewer than 3 poses, or under 10 % of the shorter trajectory, associate by timestamp:
    the two files do not share a clock (e.g. one is in KITTI format, whose poses carry no timestamps)."""
    if pairs < max(3, 0.1 * min(n_ref, n_est)):
        raise TrajectoryError(
            f"only {pairs} of {n_ref} reference / {n_est} estimated poses associate by timestamp (within "
            f"{max_diff} s): expected both to use the same timestamps. A KITTI-format file has none (its poses "
            "count 0, 1, 2, ...): compare it with a KITTI-format reference (or with eval kitti), or use the TUM "
            "file of the same run")


def ate(ref: Trajectory, est: Trajectory, align: str = "se3", max_diff: float = 0.01,
        offset: float = 0.0, transform: np.ndarray | None = None) -> dict:
    """Absolute trajectory error (evo APE, translation part) of est against ref, metres.

    transform: a 4x4 similarity (x_ref ~= S x_est, another trajectory's "transform", e.g. the run that built a map)
    applied instead of aligning est itself (align is then not used).

    Returns {"rmse","mean","median","std","min","max","sse","pairs","scale"} plus, for plots and
    further use: "errors" (pairs,) m, "ref" and "est_aligned" (associated Trajectory pair),
    "transform" (4x4 similarity applied to the estimate).
    """
    if align not in ALIGNMENTS:
        raise TrajectoryError(f"--align '{align}': expected one of {', '.join(ALIGNMENTS)}")
    i_ref, i_est = associate(ref, est, max_diff, offset)
    check_association(len(i_ref), len(ref), len(est), max_diff)
    ref_m, est_m = ref.subset(i_ref), est.subset(i_est)
    if transform is None:
        est_a, S, s = align_trajectory(est_m, ref_m, align)
    else:
        S = np.asarray(transform, dtype=np.float64)
        s = float(np.cbrt(np.linalg.det(S[:3, :3])))
        est_a = apply_similarity(est_m, S[:3, :3] / s, S[:3, 3], s)
    err = np.linalg.norm(est_a.positions - ref_m.positions, axis=1)
    out = error_statistics(err)
    out.update(pairs=int(len(err)), scale=s, errors=err, ref=ref_m, est_aligned=est_a, transform=S)
    return out


def rotation_angle_stack(R: np.ndarray) -> np.ndarray:
    """Rotation angles (rad) of stacked 3x3 rotations, accurate also for small angles (atan2 form)."""
    v = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin2 = np.linalg.norm(v, axis=1)  # 2 sin(angle)
    cos2 = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2] - 1.0  # 2 cos(angle)
    return np.arctan2(sin2, cos2)


def relative_errors(ref: Trajectory, est: Trajectory, delta: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Per-pair RPE of paired trajectories (i, i+delta): translation (m) and rotation (deg) arrays."""
    n = len(ref)
    if n != len(est):
        raise TrajectoryError(f"RPE needs paired trajectories, got {n} and {len(est)} poses")
    a = np.arange(0, n - delta)
    b = a + delta
    if len(a) == 0:
        raise TrajectoryError(f"RPE needs at least {delta + 1} associated poses, got {n}")
    Q, P = ref.poses, est.poses
    E = inv_T(inv_T(Q[a]) @ Q[b]) @ (inv_T(P[a]) @ P[b])  # rigid inverses (R^T), as evo
    trans = np.linalg.norm(E[:, :3, 3], axis=1)
    rot = np.degrees(rotation_angle_stack(E[:, :3, :3]))
    return trans, rot


def rpe(ref: Trajectory, est: Trajectory, align: str = "none", max_diff: float = 0.01,
        offset: float = 0.0, delta: int = 1) -> dict:
    """Relative pose error over consecutive associated poses (evo RPE, delta in frames).

    Returns {"trans": stats (m), "rot": stats (deg), "pairs", "scale"}; alignment only matters
    for the translation when it changes the scale.
    """
    i_ref, i_est = associate(ref, est, max_diff, offset)
    ref_m, est_m = ref.subset(i_ref), est.subset(i_est)
    est_a, _, s = align_trajectory(est_m, ref_m, align)
    trans, rot = relative_errors(ref_m, est_a, delta)
    return {"trans": error_statistics(trans), "rot": error_statistics(rot), "pairs": int(len(trans)), "scale": s}


def summary(result: dict) -> dict:
    """JSON-ready scalars of an ate() result."""
    return {k: result[k] for k in (*STAT_KEYS, "pairs", "scale")}
