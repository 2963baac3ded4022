"""Pose-graph loop correction (GTSAM), map-point correction and map-segment merging."""

from __future__ import annotations

import numpy as np

from pseudo_rgbd.geometry.transforms import inv_T, make_T, rotation_angle, so3_exp
from pseudo_rgbd.slam.loop.pose_graph import (PoseGraphEdge, correct_points, essential_graph_edges, loop_correction,
                                              merge_segments, optimize_pose_graph)


def _square(n_side=10, side=4.0):
    """T_wc around a square (camera looking along the direction of travel; z forward, y down)."""
    poses = []
    R0 = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # camera z = world x, camera y = -world z
    for s in range(4):
        yaw = s * np.pi / 2
        Rz = so3_exp([0, 0, yaw])
        start = np.array([[0, 0], [side, 0], [side, side], [0, side]][s], float)
        d = Rz[:2, 0]
        for i in range(n_side):
            p = start + d * side * i / n_side
            poses.append(make_T(Rz @ R0, [p[0], p[1], 0.0]))
    return poses


def _drifted(true, seed=0):
    """Compose the true odometry with a yaw bias, a 2 % translation bias and noise."""
    rng = np.random.default_rng(seed)
    est = [true[0].copy()]
    odo = []
    for i in range(1, len(true)):
        rel = inv_T(true[i - 1]) @ true[i]
        bias = make_T(so3_exp(np.array([0.0, 0.012, 0.0]) + rng.normal(0, 0.002, 3)), rng.normal(0, 0.005, 3))
        rel_d = rel @ bias
        rel_d[:3, 3] *= 1.02
        odo.append(rel_d)
        est.append(est[-1] @ rel_d)
    return est, odo


def _end_error(poses, true):
    a = inv_T(poses[0]) @ poses[-1]
    b = inv_T(true[0]) @ true[-1]
    return float(np.linalg.norm(a[:3, 3] - b[:3, 3])), float(rotation_angle(a[:3, :3].T @ b[:3, :3]))


def test_pose_graph_closes_a_drifting_square_loop():
    true = _square()
    est, odo = _drifted(true)
    n = len(true)
    init = dict(enumerate(est))
    edges = [PoseGraphEdge(i, i + 1, odo[i], "tree") for i in range(n - 1)]
    e0_t, e0_r = _end_error(est, true)
    assert e0_t > 0.5  # the injected drift is visible
    # odometry only: nothing to correct, the drift stays
    r_odo = optimize_pose_graph(init, edges, fixed=[0])
    e1_t, e1_r = _end_error([r_odo.poses[i] for i in range(n)], true)
    assert abs(e1_t - e0_t) < 0.02 * e0_t
    # one loop edge last -> first with the true relative pose
    loop = PoseGraphEdge(0, n - 1, inv_T(true[0]) @ true[-1], "loop")
    r = optimize_pose_graph(init, edges + [loop], fixed=[0])
    e2_t, e2_r = _end_error([r.poses[i] for i in range(n)], true)
    assert e2_t < e0_t / 5 and e2_r < e0_r / 5
    assert r.error_after < r.error_before
    # the whole trajectory improves, not only the end
    ate0 = np.mean([np.linalg.norm(est[i][:3, 3] - true[i][:3, 3]) for i in range(n)])
    ate2 = np.mean([np.linalg.norm(r.poses[i][:3, 3] - true[i][:3, 3]) for i in range(n)])
    assert ate2 < ate0 / 2
    # the fixed keyframe stays
    assert np.allclose(r.poses[0], est[0], atol=1e-6)


def test_essential_graph_edges_tree_strong_covisibility_and_loops_once():
    poses = {k: make_T(np.eye(3), [k, 0, 0]) for k in range(5)}
    parents = {0: None, 1: 0, 2: 1, 3: 2, 4: 3}
    covis = {0: {1: 150, 2: 120, 4: 30}, 1: {0: 150, 2: 200}, 2: {0: 120, 1: 200, 3: 99}, 3: {2: 99, 4: 100},
             4: {3: 100, 0: 30}}
    loop = (0, 4, make_T(np.eye(3), [3.9, 0, 0]))
    edges = essential_graph_edges(poses, parents, covis, [loop], min_covis=100)
    pairs = {(min(e.i, e.j), max(e.i, e.j)): e for e in edges}
    assert len(pairs) == len(edges)
    assert set(pairs) == {(0, 1), (1, 2), (2, 3), (3, 4), (0, 2), (0, 4)}
    assert pairs[(0, 4)].kind == "loop" and np.allclose(pairs[(0, 4)].T_ij[:3, 3], [3.9, 0, 0])
    assert pairs[(0, 2)].kind == "covis" and np.allclose(pairs[(0, 2)].T_ij[:3, 3], [2, 0, 0])


def test_map_points_move_rigidly_with_their_keyframe():
    rng = np.random.default_rng(0)
    old = {k: make_T(so3_exp(rng.normal(0, 0.3, 3)), rng.normal(0, 2, 3)) for k in range(4)}
    new = dict(old)
    new[1] = make_T(so3_exp([0.2, -0.1, 0.4]), [1.0, 2.0, -0.5]) @ old[1]
    new[2] = make_T(so3_exp([0.0, 0.3, 0.0]), [0.0, -1.0, 0.2]) @ old[2]
    pts = rng.normal(0, 3, (60, 3))
    ref = np.repeat([0, 1, 2, 3, 7, 1], 10)  # 7: unknown keyframe -> unchanged
    out = correct_points(pts, ref, old, new)
    for k in (0, 1, 2, 3, 7):
        m = ref == k
        if k in (0, 3, 7):
            assert np.allclose(out[m], pts[m])
            continue
        # in the keyframe's camera frame the points are where they were
        Xc_old = pts[m] @ inv_T(old[k])[:3, :3].T + inv_T(old[k])[:3, 3]
        Xc_new = out[m] @ inv_T(new[k])[:3, :3].T + inv_T(new[k])[:3, 3]
        assert np.allclose(Xc_old, Xc_new, atol=1e-9)
        # rigid: pairwise distances kept
        d0 = np.linalg.norm(pts[m][:, None] - pts[m][None], axis=-1)
        d1 = np.linalg.norm(out[m][:, None] - out[m][None], axis=-1)
        assert np.allclose(d0, d1, atol=1e-9)


def test_a_loop_between_segments_moves_the_whole_new_segment():
    true = _square(n_side=6)
    n = len(true)
    # segment 0: keyframes 0..11 (true poses); segment 1 restarted after a loss with an arbitrary offset
    offset = make_T(so3_exp([0, 0, 0.7]), [5.0, -3.0, 0.0])
    poses = {k: (true[k] if k < 12 else offset @ true[k]) for k in range(n)}
    seg = {k: (0 if k < 12 else 1) for k in range(n)}
    # the loop: last keyframe (segment 1) sees keyframe 0 (segment 0), measured exactly
    T_cand_cur = inv_T(true[0]) @ true[n - 1]
    T_corr = loop_correction(poses[n - 1], poses[0], T_cand_cur)
    merged, seg2 = merge_segments(poses, seg, 0, 1, T_corr)
    assert set(seg2.values()) == {0}
    for k in range(n):
        assert np.allclose(merged[k], true[k], atol=1e-9)
    # relative poses inside the moved segment are unchanged
    assert np.allclose(inv_T(merged[12]) @ merged[20], inv_T(poses[12]) @ poses[20], atol=1e-9)
