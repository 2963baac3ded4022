"""Two-view triangulation: the geometry (fundamental matrix, epipolar distances, DLT), local mapping's new
points from parallax (ORB-SLAM2 CreateNewMapPoints) and the final re-optimisation of frames against the map."""

from __future__ import annotations

import numpy as np

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.camera.camera import StereoCamera
from pseudo_rgbd.geometry.transforms import inv_T, make_T, rotation_angle, so3_exp
from pseudo_rgbd.geometry.triangulation import epipolar_distances, fundamental, triangulate
from pseudo_rgbd.slam.config import SlamConfig
from pseudo_rgbd.slam.keyframe import KeyFrame
from pseudo_rgbd.slam.local_mapping import LocalMapping
from pseudo_rgbd.slam.map import Map
from pseudo_rgbd.slam.system import FrameRecord, refine_frame_poses

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
INTR = StereoCamera(Camera(500.0, 500.0, 320.0, 240.0, 640, 480), 40.0)
W, H = 640, 480


def _project(T_wc, X):
    T = inv_T(T_wc)
    Xc = X @ T[:3, :3].T + T[:3, 3]
    return np.c_[500 * Xc[:, 0] / Xc[:, 2] + 320, 500 * Xc[:, 1] / Xc[:, 2] + 240], Xc[:, 2]


def _scene(n=400, seed=0):
    rng = np.random.default_rng(seed)
    X = np.c_[rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(3, 6, n)]
    desc = rng.integers(0, 256, (n, 32), dtype=np.uint8)
    return X, desc


def test_the_fundamental_matrix_and_dlt_recover_exact_two_view_geometry():
    X, _ = _scene()
    T1 = make_T(so3_exp([0.02, -0.05, 0.01]), [0.0, 0.0, 0.0])
    T2 = make_T(so3_exp([-0.03, 0.1, 0.02]), [0.4, 0.05, -0.1])
    uv1, _ = _project(T1, X)
    uv2, _ = _project(T2, X)
    D = epipolar_distances(fundamental(T1, T2, K), uv1, uv2)
    assert np.abs(np.diag(D)).max() < 1e-6  # true correspondences lie on their epipolar lines
    assert np.median(D[~np.eye(len(X), dtype=bool)]) > 5.0  # others do not
    P = triangulate(T1, T2, K, uv1, uv2)
    assert np.abs(P - X).max() < 1e-6
    # 1 px of noise moves a point 5 m away seen over a 0.4 m baseline by centimetres, not metres
    Pn = triangulate(T1, T2, K, uv1 + 0.7, uv2 - 0.7)
    assert np.median(np.linalg.norm(Pn - X, axis=1)) < 0.2


def _keyframe(kf_id, T_wc, X, desc, rng, noise_px=0.3):
    """A keyframe seeing the points X (no depth, no map points yet), plus its pixels' order shuffled."""
    uv, z = _project(T_wc, X)
    vis = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H)
    idx = rng.permutation(np.flatnonzero(vis))
    n = len(idx)
    return KeyFrame.restore(
        kf_id=kf_id, frame_id=kf_id, index=kf_id, timestamp=float(kf_id), camera=Camera(500, 500, 320, 240, W, H),
        uv=uv[idx] + rng.normal(0, noise_px, (n, 2)), octave=np.zeros(n, np.int64), angle=np.zeros(n),
        desc=desc[idx], depth=np.zeros(n), ur=np.full(n, np.nan), mp=np.full(n, -1, np.int64), T_wc=T_wc.copy(),
    ), idx


def _two_keyframe_map(T2, seed=1):
    X, desc = _scene(seed=seed)
    rng = np.random.default_rng(seed)
    T1 = np.eye(4)
    kf1, i1 = _keyframe(0, T1, X, desc, rng)
    kf2, i2 = _keyframe(1, T2, X, desc, rng)
    return _covisible(kf1, kf2, i1, i2, X, desc), kf1, kf2, X, i1, i2


def _covisible(kf1, kf2, i1, i2, X, desc):
    """A map of the two keyframes sharing 20 map points: covisible, with a scene depth."""
    m = Map()
    shared = np.intersect1d(i1, i2)[:20]
    ids = m.points.add(X[shared], desc[shared], np.tile([0.0, 0, 1], (len(shared), 1)), X[shared, 2],
                       np.zeros(len(shared), np.int64), 1.2, 8, 0)
    for kf, idx in ((kf1, i1), (kf2, i2)):
        pos = {int(p): j for j, p in enumerate(idx)}
        for pid, s in zip(ids.tolist(), shared.tolist()):
            kf.mp[pos[s]] = pid
        m.keyframes[kf.id] = kf
        m.add_observation(kf, np.flatnonzero(kf.mp >= 0))
    m.update_connections(kf2)
    return m


def test_local_mapping_triangulates_the_keypoints_without_depth_where_there_is_parallax():
    cfg = SlamConfig(ba_process=False, local_mapping_thread=False)
    T2 = make_T(so3_exp([0.0, 0.05, 0.0]), [0.5, 0.0, 0.0])
    m, kf1, kf2, X, i1, i2 = _two_keyframe_map(T2)
    lm = LocalMapping(cfg, m, INTR, threaded=False)
    n_before = m.points.n
    n = lm._create_new_points(kf2)
    assert n >= 0.6 * (len(np.intersect1d(i1, i2)) - 20), n
    new = np.arange(n_before, m.points.n)
    assert len(new) == n == lm.n_triangulated
    # every new point is seen by both keyframes, at the scene point both keypoints came from
    for p in new.tolist():
        obs = m.points.obs[p]
        assert set(obs) == {0, 1}
        assert i1[obs[0]] == i2[obs[1]], "matched a keypoint to another scene point"
        assert np.linalg.norm(m.points.pos[p] - X[i1[obs[0]]]) < 0.05 * X[i1[obs[0]], 2]
        assert kf1.mp[obs[0]] == p and kf2.mp[obs[1]] == p
    # a second call finds nothing left to triangulate
    assert lm._create_new_points(kf2) == 0


def test_a_rotation_without_translation_makes_no_points():
    cfg = SlamConfig(ba_process=False, local_mapping_thread=False)
    T2 = make_T(so3_exp([0.0, 0.15, 0.0]), [0.0, 0.0, 0.0])
    m, kf1, kf2, *_ = _two_keyframe_map(T2)
    lm = LocalMapping(cfg, m, INTR, threaded=False)
    assert lm._create_new_points(kf2) == 0
    # the same rotation with a baseline does, unless triangulation is turned off
    T2 = make_T(so3_exp([0.0, 0.15, 0.0]), [0.5, 0.0, 0.0])
    m, kf1, kf2, *_ = _two_keyframe_map(T2)
    off = LocalMapping(cfg.replace(triangulate_neighbors=0), m, INTR, threaded=False)
    off._process_batch([kf2])
    assert off.n_triangulated == 0
    assert LocalMapping(cfg, m, INTR, threaded=False)._create_new_points(kf2) > 50


def test_frames_are_reoptimised_against_the_points_where_local_ba_moved_them():
    """A frame tracked against points that BA then moved (here: the whole map shifted 10 cm and turned 2 deg,
    its keyframe left where it was) follows the points; one whose points were culled keeps its pose."""
    X, desc = _scene(300, seed=4)
    m = Map()
    rng = np.random.default_rng(4)
    kf, kf_idx = _keyframe(0, np.eye(4), X, desc, rng, noise_px=0.0)
    m.keyframes[0] = kf
    ids = m.points.add(X, desc, np.tile([0.0, 0, 1], (len(X), 1)), X[:, 2], np.zeros(len(X), np.int64), 1.2, 8, 0)
    T_f = make_T(so3_exp([0.01, 0.03, 0.0]), [0.2, 0.0, 0.05])  # the frame, relative to the keyframe at identity
    uv, _ = _project(T_f, X)
    rec = FrameRecord(5, 5.0, 0, T_f.copy(), True, len(X))
    rec.matches = (ids.copy(), uv.astype(np.float32), np.zeros(len(X), np.int8))
    lost = FrameRecord(6, 6.0, 0, T_f.copy(), True, len(X))
    lost.matches = (ids[:10].copy(), uv[:10].astype(np.float32), np.zeros(10, np.int8))
    kf_rec = FrameRecord(0, 0.0, 0, np.eye(4), True, len(X), keyframe=True)  # the keyframe's own frame
    kf.mp[:] = -1  # ... which sees no points
    C = make_T(so3_exp([0.0, np.radians(2.0), 0.0]), [0.1, 0.0, 0.0])  # the correction BA applied to the points
    m.points.pos[ids] = X @ C[:3, :3].T + C[:3, 3]
    m.points.bad[ids[:10]] = True
    cfg = SlamConfig()
    assert refine_frame_poses([kf_rec, rec, lost], m, INTR, cfg) == 1
    want = C @ T_f
    assert np.abs(rec.T_ref_c[:3, 3] - want[:3, 3]).max() < 2e-3
    assert np.degrees(rotation_angle(rec.T_ref_c[:3, :3].T @ want[:3, :3])) < 0.05
    assert np.allclose(lost.T_ref_c, T_f) and np.allclose(kf_rec.T_ref_c, np.eye(4))
    # the keyframe's own frame follows the points it sees now; the keyframe (the map) keeps its BA pose
    kf.mp[: len(kf.mp) // 2] = ids[kf_idx[: len(kf.mp) // 2]]
    n = refine_frame_poses([kf_rec], m, INTR, cfg)
    assert n == 1 and np.allclose(kf.T_wc, np.eye(4))
    assert np.abs(kf_rec.T_ref_c[:3, 3] - C[:3, 3]).max() < 2e-3
    assert np.degrees(rotation_angle(kf_rec.T_ref_c[:3, :3].T @ C[:3, :3])) < 0.05


def test_forward_motion_triangulates_up_to_ten_pixels_from_the_epipole():
    # driving: the epipole is the focus of expansion, in the image; ORB-SLAM2 skips keypoints whose squared
    # distance to it is below 100 x the level's scale (10 px at level 0), not 100 px
    cfg = SlamConfig(ba_process=False, local_mapping_thread=False)
    X, desc = _scene(n=1500, seed=3)
    X = X[(np.abs(X[:, 0]) < 1.2) & (np.abs(X[:, 1]) < 1.0)]
    desc = desc[: len(X)]
    rng = np.random.default_rng(3)
    T2 = make_T(np.eye(3), [0.0, 0.0, 0.8])  # straight ahead
    kf1, i1 = _keyframe(0, np.eye(4), X, desc, rng, noise_px=0.05)
    kf2, i2 = _keyframe(1, T2, X, desc, rng, noise_px=0.05)
    m = _covisible(kf1, kf2, i1, i2, X, desc)
    lm = LocalMapping(cfg, m, INTR, threaded=False)
    n_before = m.points.n
    assert lm._create_new_points(kf2) > 0
    r = []  # each new point's keypoint in kf1 (the neighbour): its distance to the epipole (320, 240)
    for p in range(n_before, m.points.n):
        obs = m.points.obs[p]
        assert i1[obs[0]] == i2[obs[1]]
        assert np.linalg.norm(m.points.pos[p] - X[i1[obs[0]]]) < 0.05 * X[i1[obs[0]], 2]
        r.append(np.hypot(*(kf1.uv[obs[0]] - [320.0, 240.0])))
    r = np.array(r)
    assert r.min() >= 10.0
    assert (r < 100.0).sum() >= 5, np.sort(r)[:10]
