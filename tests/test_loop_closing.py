"""LoopCloser on the SLAM map: a drifting circular run through a synthetic room is detected,
verified, corrected (pose graph + map points) and its duplicated points are fused."""

from __future__ import annotations

import numpy as np
import pytest

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.geometry.transforms import inv_T, make_T, so3_exp
from pseudo_rgbd.slam.frame import Frame
from pseudo_rgbd.slam.keyframe import KeyFrame
from pseudo_rgbd.slam.loop.config import LoopConfig
from pseudo_rgbd.slam.loop.loop_closing import LoopCloser, Relocalizer
from pseudo_rgbd.slam.loop.verification import VerifyResult
from pseudo_rgbd.slam.loop.vocabulary import train_vocabulary
from pseudo_rgbd.slam.map import Map
from pseudo_rgbd.slam.orb_extractor import Features

CAM = Camera(500.0, 500.0, 320.0, 240.0, 640, 480)


def _room(rng, n=3000):
    """Points on the four walls of an 8 x 8 m room (z up), 0..2.5 m high, with descriptors."""
    s = rng.uniform(-4, 4, n)
    h = rng.uniform(-0.5, 2.0, n)
    wall = rng.integers(0, 4, n)
    X = np.where(wall[:, None] == 0, np.c_[np.full(n, 4.0), s, h],
                 np.where(wall[:, None] == 1, np.c_[np.full(n, -4.0), s, h],
                          np.where(wall[:, None] == 2, np.c_[s, np.full(n, 4.0), h], np.c_[s, np.full(n, -4.0), h])))
    return X, rng.integers(0, 256, (n, 32), dtype=np.uint8)


def _pose(i, n_lap):
    """Camera on a 1 m circle looking outwards, turning 360 deg per n_lap keyframes."""
    a = 2 * np.pi * i / n_lap
    f = np.array([np.cos(a), np.sin(a), 0.0])
    down = np.array([0, 0, -1.0])
    R = np.stack([np.cross(down, f), down, f], 1)
    return make_T(R, [np.cos(a), np.sin(a), 0.5])


def _observe(Xw, desc, T_wc, rng, depth_noise=0.005):
    T_cw = inv_T(T_wc)
    Xc = Xw @ T_cw[:3, :3].T + T_cw[:3, 3]
    z = Xc[:, 2]
    ok = z > 0.5
    uv = np.c_[CAM.fx * Xc[:, 0] / np.where(ok, z, 1) + CAM.cx, CAM.fy * Xc[:, 1] / np.where(ok, z, 1) + CAM.cy]
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480)
    idx = np.flatnonzero(ok)
    idx = idx[rng.permutation(len(idx))[:600]]
    bits = np.unpackbits(desc[idx], axis=1)
    flip = rng.random(bits.shape) < 0.02
    d = np.packbits(bits ^ flip, axis=1)
    return idx, uv[idx] + rng.normal(0, 0.5, (len(idx), 2)), z[idx] * (1 + rng.normal(0, depth_noise, len(idx))), d


@pytest.mark.parametrize("lost_at,hops,depth_noise,fallback", [
    (None, 1, 0.005, True), (18, 1, 0.005, True), (None, 2, 0.005, True), (None, 1, 0.15, True),
    (None, 1, 0.15, False)])
def test_loop_closer_detects_verifies_and_corrects_a_drifting_loop(lost_at, hops, depth_noise, fallback):
    """lost_at: tracking is lost there and a new map segment starts at a wrong pose (0.5 m, 20 deg
    off); the loop must then join the segments. hops: min_score_hops (ORB-SLAM2: 1; shipped: 2, which
    detects this loop two keyframes earlier, 40 deg short of the lap, where the pose graph removes
    less of the biased drift: the map error drops 1.6x instead of 3x). depth_noise: relative depth
    error per observation; at 15 % (learned depth) the loop is closed only through the epipolar
    fallback of the verification."""
    rng = np.random.default_rng(0)
    Xw, desc = _room(rng)
    n_lap, n_kf = 36, 46
    vocab = train_vocabulary(np.concatenate([desc, desc ^ 1, desc ^ 2]), np.arange(3 * len(desc)) // 300,
                             k=10, levels=3, seed=0)
    m = Map()
    closer = LoopCloser(vocab, m, LoopConfig(min_score_hops=hops, epipolar_fallback=fallback), threaded=False)
    drift = make_T(so3_exp([0, np.deg2rad(0.6), 0]), [0.01, 0.0, 0.01])  # per keyframe: yaw + translation bias
    T_est = _pose(0, n_lap)
    created_at: dict[int, tuple[int, int]] = {}  # world point -> (map point id, keyframe that created it)
    world_of: dict[int, int] = {}  # map point id -> world point

    def point_errors():
        pid = m.points.good_ids()
        return pid, np.linalg.norm(m.points.pos[pid] - Xw[[world_of[p] for p in pid.tolist()]], axis=1)

    true_poses = []
    segment = 0
    for i in range(n_kf):
        T_true = _pose(i, n_lap)
        if i > 0:
            T_est = T_est @ inv_T(_pose(i - 1, n_lap)) @ T_true @ drift
        if i == lost_at:  # new segment from the current depth at a wrong pose, nothing shared with the old map
            segment = 1
            T_est = make_T(so3_exp([0, 0, np.deg2rad(20)]), [0.5, -0.3, 0.0]) @ T_est
            created_at = {}
        true_poses.append(T_true)
        idx, uv, z, d = _observe(Xw, desc, T_true, rng, depth_noise)
        feats = Features(uv, uv, np.zeros(len(idx), np.int64), np.zeros(len(idx), np.float32), d)
        f = Frame(i, i, i / 10, CAM, feats, None, 40.0, 40.0, 0.05)
        f.depth_kp = z
        f.T_wc = T_est.copy()
        with m.lock:
            kf = KeyFrame(m.new_kf_id(), f)
            kf.depth = z
            kf.segment = segment
            mp = np.full(len(idx), -1, np.int64)
            new = []
            for j, p in enumerate(idx.tolist()):
                c = created_at.get(p)
                if c is not None and i - c[1] <= 6:  # tracking keeps points of recent keyframes only
                    mp[j] = c[0]
                else:
                    new.append(j)
            new = np.array(new, np.int64)
            Xc = CAM.unproject(uv[new], z[new])
            pos = Xc @ T_est[:3, :3].T + T_est[:3, 3]
            ids = m.points.add(pos, d[new], np.tile([0, 0, 1.0], (len(new), 1)), z[new], np.zeros(len(new), np.int64),
                               1.2, 8, kf.id)
            mp[new] = ids
            for j, pid in zip(new.tolist(), ids.tolist()):
                created_at[int(idx[j])] = (pid, i)
                world_of[pid] = int(idx[j])
            kf.mp = mp
            m.keyframes[kf.id] = kf
            m.add_observation(kf, np.arange(len(idx)))
            m.update_connections(kf)
        n_bad = int(m.points.bad[: m.points.n].sum())
        n_loops = closer.n_loops
        pid0, err0 = point_errors()
        closer.process(kf)
        if closer.n_loops > n_loops and n_loops == 0:
            fused = int(m.points.bad[: m.points.n].sum()) - n_bad
            pid1, err1 = point_errors()
            point_err_before = np.median(err0[np.isin(pid0, pid1)])
            point_err_after = np.median(err1)
        with m.lock:  # tracking goes on from the (corrected) keyframe pose, in its (merged) segment
            T_est = m.keyframes[kf.id].T_wc.copy()
            segment = m.keyframes[kf.id].segment
    if not fallback:
        assert closer.n_loops == 0  # the 3D-3D RANSAC alone rejects the noisy-depth revisit
        return
    assert closer.n_loops >= 1
    ev = closer.events[0]
    assert ev.kf_id - ev.cand_id >= n_lap - 8  # the revisit of the start, not a neighbour
    assert ev.n_inliers >= 40 and ev.merged_segments == (lost_at is not None)
    # the corrected map: the last keyframes are close to the truth again (keyframe 0 is shared)
    with m.lock:
        err_after = np.linalg.norm(m.keyframes[ev.kf_id].T_wc[:3, 3] - true_poses[ev.kf_id][:3, 3])
    T_drift = _pose(0, n_lap)
    for i in range(1, ev.kf_id + 1):
        T_drift = T_drift @ inv_T(_pose(i - 1, n_lap)) @ _pose(i, n_lap) @ drift
        if i == lost_at:
            T_drift = make_T(so3_exp([0, 0, np.deg2rad(20)]), [0.5, -0.3, 0.0]) @ T_drift
    err_before = np.linalg.norm(T_drift[:3, 3] - true_poses[ev.kf_id][:3, 3])
    assert err_before > 0.3
    assert err_after < err_before / 5, (err_after, err_before)
    # duplicated points of the revisited place were fused into the old ones
    assert fused >= 40
    assert closer.epoch == closer.n_loops
    # map points moved with their keyframes: the map as a whole is much closer to the truth
    # (two segments: the seam where tracking was lost keeps its error until another loop links it;
    # with 15 % depth noise each point keeps its own error of ~0.3 m, the floor of this median)
    gain = 3.0 if lost_at is None and hops == 1 else 1.5
    assert point_err_after < point_err_before / (gain if depth_noise < 0.05 else 2.0)
    if lost_at is not None:
        with m.lock:
            assert {k.segment for k in m.keyframes.values()} == {0}
            # the new segment was moved as a whole: its first keyframe is near the truth again
            assert np.linalg.norm(m.keyframes[lost_at].T_wc[:3, 3] - true_poses[lost_at][:3, 3]) < 0.3
    # relocalisation of a lost frame against the corrected map, where the loop was closed
    reloc = Relocalizer(closer)
    T_lost = _pose(ev.kf_id - 0.5, n_lap)
    idx, uv, z, d = _observe(Xw, desc, T_lost, rng)
    r = reloc.relocalize(d, uv, CAM.K, (640, 480))
    assert r is not None and r.n_inliers >= 50
    # the inliers come with their map point ids, for tracking to go on from
    assert (r.point_ids >= 0).all() and np.allclose(m.points.pos[r.point_ids], r.Xw)
    # within the accuracy of the pose-graph-corrected map (no global BA here)
    assert np.linalg.norm(r.T_wc[:3, 3] - T_lost[:3, 3]) < max(0.35, 2 * point_err_after)


def test_loop_config_rejects_unknown_keys_and_values():
    from pseudo_rgbd.errors import ConfigError

    with pytest.raises(ConfigError, match="unknown key"):
        LoopConfig.from_dict({"min_inliers_typo": 3})
    with pytest.raises(ConfigError, match="matcher"):
        LoopConfig.from_dict({"matcher": "flann"})
    assert LoopConfig.from_dict({"min_inliers": 60}).verify_params().min_inliers == 60


@pytest.mark.parametrize("jump_check", [True, False])
def test_jump_into_the_old_map_is_joined(jump_check):
    """Tracking relocalises into the first lap's map (old points, no point shared with the previous,
    drifted keyframe): place recognition never offers that place (it is covisible now); the jump
    check verifies the new keyframe against its predecessor and moves the drifted side onto it."""
    rng = np.random.default_rng(1)
    Xw, desc = _room(rng)
    n_lap = 36
    jump = n_lap + 2  # keyframe that relocalised at the place of keyframe 2
    vocab = train_vocabulary(np.concatenate([desc, desc ^ 1, desc ^ 2]), np.arange(3 * len(desc)) // 300,
                             k=10, levels=3, seed=0)
    m = Map()
    cfg = LoopConfig(consistency=1000, jump_check=jump_check)  # place recognition never fires here
    closer = LoopCloser(vocab, m, cfg, threaded=False)
    drift = make_T(so3_exp([0, np.deg2rad(0.6), 0]), [0.01, 0.0, 0.01])
    T_est = _pose(0, n_lap)
    recent: dict[int, tuple[int, int]] = {}  # world point -> (map point id, keyframe that created it)
    first_lap: dict[int, tuple[int, int]] = {}  # the same, first creation only
    est: dict[int, np.ndarray] = {}
    for i in range(jump + 1):
        T_true = _pose(i, n_lap)
        if i > 0:
            T_est = T_est @ inv_T(_pose(i - 1, n_lap)) @ T_true @ drift
        if i == jump:  # relocalised: the old map's pose of this place, tracking its old points
            T_est = est[2] @ inv_T(_pose(2, n_lap)) @ T_true
        idx, uv, z, d = _observe(Xw, desc, T_true, rng)
        feats = Features(uv, uv, np.zeros(len(idx), np.int64), np.zeros(len(idx), np.float32), d)
        f = Frame(i, i, i / 10, CAM, feats, None, 40.0, 40.0, 0.05)
        f.depth_kp = z
        f.T_wc = T_est.copy()
        with m.lock:
            kf = KeyFrame(m.new_kf_id(), f)
            kf.depth = z
            mp = np.full(len(idx), -1, np.int64)
            new = []
            for j, p in enumerate(idx.tolist()):
                c = first_lap.get(p) if i == jump else recent.get(p)
                # tracking keeps the last keyframe's points (the old map: keyframe 2's after the jump)
                if c is not None and (c[1] == 2 if i == jump else i - c[1] <= 1):
                    mp[j] = c[0]
                else:
                    new.append(j)
            new = np.array(new, np.int64)
            pos = CAM.unproject(uv[new], z[new]) @ T_est[:3, :3].T + T_est[:3, 3]
            ids = m.points.add(pos, d[new], np.tile([0, 0, 1.0], (len(new), 1)), z[new], np.zeros(len(new), np.int64),
                               1.2, 8, kf.id)
            mp[new] = ids
            for j, pid in zip(new.tolist(), ids.tolist()):
                recent[int(idx[j])] = (pid, i)
                first_lap.setdefault(int(idx[j]), (pid, i))
            kf.mp = mp
            m.keyframes[kf.id] = kf
            m.add_observation(kf, np.arange(len(idx)))
            m.update_connections(kf)
        if i == jump:
            assert jump - 1 not in kf.covis and 2 in kf.covis  # shares nothing with its predecessor
            with m.lock:
                rel_before = inv_T(m.keyframes[jump].T_wc) @ m.keyframes[jump - 1].T_wc
        closer.process(kf)
        if i < jump:
            assert not closer.events  # continuous tracking: no join
        with m.lock:
            T_est = m.keyframes[kf.id].T_wc.copy()
            est[i] = T_est
    rel_true = inv_T(_pose(jump, n_lap)) @ _pose(jump - 1, n_lap)
    with m.lock:
        rel_after = inv_T(m.keyframes[jump].T_wc) @ m.keyframes[jump - 1].T_wc
    err_before = np.linalg.norm(rel_before[:3, 3] - rel_true[:3, 3])
    err_after = np.linalg.norm(rel_after[:3, 3] - rel_true[:3, 3])
    assert err_before > 0.3  # the drift of one lap
    assert closer.n_loops == 0
    if not jump_check:
        assert closer.n_joins == 0 and err_after == pytest.approx(err_before)
        return
    assert closer.n_joins == 1
    ev = closer.events[0]
    assert ev.kind == "join" and (ev.kf_id, ev.cand_id) == (jump - 1, jump) and ev.n_inliers >= 50
    assert err_after < 0.05 * err_before + 0.01


def test_a_loop_correcting_more_than_the_drift_budget_is_rejected():
    """Perceptual aliasing / degenerate geometry: a verified 'loop' that would move the current keyframe
    by more than max_drift x the keyframe path since the candidate is not corrected (KITTI 07, inline
    mapping: frames 38 m apart measured 0.07 map units apart). Another map segment has no estimate."""
    rng = np.random.default_rng(3)
    vocab = train_vocabulary(rng.integers(0, 256, (600, 32), dtype=np.uint8), np.arange(600) // 60, k=10,
                             levels=2, seed=0)
    m = Map()
    closer = LoopCloser(vocab, m, LoopConfig(max_drift=0.5), threaded=False)
    kfs = []
    for i in range(11):  # straight line, 0.1 m per keyframe: 1 m of path from keyframe 0 to 10
        feats = Features(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, np.float32),
                         np.zeros((0, 32), np.uint8))
        f = Frame(i, i, i / 10, CAM, feats, None, 40.0, 40.0, 0.05)
        f.T_wc = make_T(np.eye(3), [0.0, 0.0, 0.1 * i])
        kf = KeyFrame(m.new_kf_id(), f)
        m.keyframes[kf.id] = kf
        kfs.append(kf)
    cand, cur = kfs[0], kfs[10]
    z = np.zeros(0, np.int64)

    def result(t):
        return VerifyResult(True, make_T(np.eye(3), t), 100, 100, 100, z, z)

    assert closer._plausible(cur, cand, result([0.0, 0.0, 1.0]))  # agrees with the estimate
    assert closer._plausible(cur, cand, result([0.0, 0.1, 0.7]))  # 0.32 m of drift over 1 m: accepted
    assert not closer._plausible(cur, cand, result([0.0, 0.0, 0.05]))  # "the same place": 0.95 m, rejected
    cur.segment = 1  # a loop between segments is how a lost map is rejoined: any correction
    assert closer._plausible(cur, cand, result([0.0, 0.0, 0.05]))
    cur.segment = 0
    assert LoopCloser(vocab, m, LoopConfig(max_drift=0.0), threaded=False)._plausible(cur, cand, result([0, 0, 0.05]))
