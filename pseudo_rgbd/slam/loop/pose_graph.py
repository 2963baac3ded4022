"""Loop correction: essential graph (spanning tree + strong covisibility + loop edges) optimised in
GTSAM (BetweenFactorPose3, Huber, Levenberg-Marquardt), moving map points with their reference
keyframes, and map-segment merging.

Poses are T_wc 4x4 (camera-to-world); a GTSAM Pose3 is built from T_wc only inside this module.
An edge (i, j, T_ij) measures T_ij = inv(T_wi) @ T_wj, the pose of keyframe j in keyframe i's frame.
Scale is fixed (RGB-D / pseudo-RGB-D): SE(3), not Sim(3).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Mapping

import numpy as np

from ...geometry.transforms import inv_T

EDGE_KINDS = ("tree", "covis", "loop")


@dataclass
class PoseGraphEdge:
    """Relative-pose constraint T_ij = inv(T_wi) T_wj; weight multiplies its information."""

    i: int
    j: int
    T_ij: np.ndarray
    kind: str = "tree"
    weight: float = 1.0


@dataclass
class PoseGraphParams:
    """Noise of a between-edge: rotation sigma (rad) and translation sigma (map units) growing with
    the edge length; whitened errors beyond huber_k are down-weighted (Huber)."""

    sigma_rot: float = 0.02  # rad
    sigma_trans: float = 0.02  # map units (metres for sensor depth)
    sigma_trans_rel: float = 0.02  # + this fraction of the edge length
    huber_k: float = 3.0  # Huber threshold on the whitened error (in sigmas)
    max_iterations: int = 20  # LM iterations (ORB-SLAM2 OptimizeEssentialGraph: 20)
    min_covis: int = 100  # covisibility edges between keyframes sharing >= this many points (ORB-SLAM2: 100)
    fixed_sigma: float = 1e-6  # prior sigma pinning the fixed keyframes


@dataclass
class PoseGraphResult:
    poses: dict[int, np.ndarray]
    error_before: float
    error_after: float
    iterations: int


def essential_graph_edges(poses: Mapping[int, np.ndarray], parents: Mapping[int, int | None],
                          covis: Mapping[int, Mapping[int, int]], loop_edges: Iterable = (),
                          min_covis: int = 100) -> list[PoseGraphEdge]:
    """Edges of ORB-SLAM2's essential graph over the keyframes in ``poses``.

    Spanning tree (kf -> parent) and covisibility edges with >= min_covis shared points measure the
    current relative poses (pass the poses *before* correction); loop_edges are (i, j, T_ij) tuples
    (or PoseGraphEdge) with their own measurement. Each pair appears once."""
    edges: list[PoseGraphEdge] = []
    seen: set[tuple[int, int]] = set()

    def add(i, j, T, kind):
        key = (min(i, j), max(i, j))
        if i == j or key in seen or i not in poses or j not in poses:
            return
        seen.add(key)
        edges.append(PoseGraphEdge(i, j, T, kind))

    for e in loop_edges:
        i, j, T = (e.i, e.j, e.T_ij) if isinstance(e, PoseGraphEdge) else e
        add(int(i), int(j), np.asarray(T, np.float64), "loop")
    for k in sorted(poses):
        p = parents.get(k)
        if p is not None and p in poses:
            add(p, k, inv_T(poses[p]) @ poses[k], "tree")
    for k in sorted(poses):
        for n, w in sorted(covis.get(k, {}).items()):
            if w >= min_covis and n in poses:
                add(k, n, inv_T(poses[k]) @ poses[n], "covis")
    return edges


def _components(nodes: list[int], edges: list[PoseGraphEdge]) -> dict[int, int]:
    parent = {n: n for n in nodes}

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for e in edges:
        a, b = find(e.i), find(e.j)
        if a != b:
            parent[max(a, b)] = min(a, b)
    return {n: find(n) for n in nodes}


def optimize_pose_graph(poses: Mapping[int, np.ndarray], edges: list[PoseGraphEdge], fixed: Iterable[int] = (),
                        params: PoseGraphParams | None = None) -> PoseGraphResult:
    """Optimise keyframe poses (initial values ``poses``) under the edges; ``fixed`` keyframes are pinned.

    A connected component without a fixed keyframe gets its smallest id pinned (gauge). Keyframes
    that no edge touches are returned unchanged."""
    import gtsam

    p = params or PoseGraphParams()
    nodes = sorted({e.i for e in edges} | {e.j for e in edges})
    out = {k: np.asarray(T, np.float64).copy() for k, T in poses.items()}
    if not nodes:
        return PoseGraphResult(out, 0.0, 0.0, 0)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for k in nodes:
        values.insert(k, gtsam.Pose3(np.asarray(poses[k], np.float64)))
    huber = gtsam.noiseModel.mEstimator.Huber.Create(p.huber_k)
    for e in edges:
        st = p.sigma_trans + p.sigma_trans_rel * float(np.linalg.norm(e.T_ij[:3, 3]))
        sig = np.array([p.sigma_rot] * 3 + [st] * 3) / np.sqrt(max(e.weight, 1e-12))
        noise = gtsam.noiseModel.Robust.Create(huber, gtsam.noiseModel.Diagonal.Sigmas(sig))
        graph.add(gtsam.BetweenFactorPose3(e.i, e.j, gtsam.Pose3(np.asarray(e.T_ij, np.float64)), noise))
    node_set = set(nodes)
    pin = {k for k in fixed if k in node_set}
    comp = _components(nodes, edges)
    roots_fixed = {comp[k] for k in pin}
    for k in nodes:
        if comp[k] == k and k not in roots_fixed:
            pin.add(k)  # smallest id of an unpinned component
    prior = gtsam.noiseModel.Isotropic.Sigma(6, p.fixed_sigma)
    for k in sorted(pin):
        graph.add(gtsam.PriorFactorPose3(k, gtsam.Pose3(np.asarray(poses[k], np.float64)), prior))
    err0 = graph.error(values)
    lm = gtsam.LevenbergMarquardtParams()
    lm.setMaxIterations(p.max_iterations)
    opt = gtsam.LevenbergMarquardtOptimizer(graph, values, lm)
    res = opt.optimize()
    for k in nodes:
        out[k] = res.atPose3(k).matrix()
    return PoseGraphResult(out, float(err0), float(graph.error(res)), int(opt.iterations()))


def correct_points(points: np.ndarray, ref_kf: np.ndarray, old_poses: Mapping[int, np.ndarray],
                   new_poses: Mapping[int, np.ndarray]) -> np.ndarray:
    """Move world points (M,3) rigidly with their reference keyframes: X' = T_new[r] inv(T_old[r]) X.

    Points whose reference keyframe is missing from old_poses or new_poses are returned unchanged."""
    pts = np.asarray(points, np.float64)
    out = pts.copy()
    ref = np.asarray(ref_kf, np.int64)
    ids = np.array(sorted(set(old_poses) & set(new_poses)), np.int64)
    if len(ids) == 0 or len(pts) == 0:
        return out
    C = np.stack([np.asarray(new_poses[k]) @ inv_T(np.asarray(old_poses[k])) for k in ids.tolist()])
    pos = np.searchsorted(ids, ref)
    pos_c = np.minimum(pos, len(ids) - 1)
    has = ids[pos_c] == ref
    Cp = C[pos_c[has]]
    out[has] = np.einsum("nij,nj->ni", Cp[:, :3, :3], pts[has]) + Cp[:, :3, 3]
    return out


def propagate(poses: Mapping[int, np.ndarray], ids: Iterable[int], T_corr: np.ndarray) -> dict[int, np.ndarray]:
    """Apply a world-frame correction to some keyframes: T_wc' = T_corr @ T_wc (others unchanged)."""
    out = {k: np.asarray(T).copy() for k, T in poses.items()}
    for k in ids:
        if k in out:
            out[k] = T_corr @ out[k]
    return out


def loop_correction(T_wc_cur: np.ndarray, T_wc_cand: np.ndarray, T_cand_cur: np.ndarray) -> np.ndarray:
    """World-frame correction T_corr with T_corr @ T_wc_cur = T_wc_cand @ T_cand_cur (the corrected
    current pose). Apply it to the current keyframe's neighbourhood before the pose graph, or to a
    whole map segment when the loop joins two segments."""
    return T_wc_cand @ T_cand_cur @ inv_T(T_wc_cur)


def merge_segments(poses: Mapping[int, np.ndarray], segment_of: Mapping[int, int], seg_keep: int, seg_move: int,
                   T_corr: np.ndarray) -> tuple[dict[int, np.ndarray], dict[int, int]]:
    """Join map segment seg_move to seg_keep: its keyframes get T_corr @ T_wc and segment id seg_keep.

    Returns (new poses, new segment ids); move the points of seg_move with ``correct_points``."""
    move = [k for k, s in segment_of.items() if s == seg_move]
    new_poses = propagate(poses, move, T_corr)
    new_seg = {k: (seg_keep if s == seg_move else s) for k, s in segment_of.items()}
    return new_poses, new_seg
