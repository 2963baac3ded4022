"""Global BA runs for seconds in the loop thread while tracking goes on: keyframes created after its
snapshot must follow their parent's correction, and points outside the snapshot their creating
keyframe's (ORB-SLAM2 RunGlobalBundleAdjustment), and a local BA solved on the map from before
must not be written over it. Measured without it on 7-Scenes: two single-frame
jumps of 0.14-0.17 map units (~0.4 m) where tracking switched to such keyframes, ATE 0.33 m."""

import numpy as np

import pseudo_rgbd.synth as synth

from pseudo_rgbd.geometry.transforms import inv_T, make_T, rotation_angle, so3_exp
from pseudo_rgbd.settings import load_settings
from pseudo_rgbd.slam.depth_source import SensorDepth
from pseudo_rgbd.slam.system import System


def test_keyframes_created_during_a_global_ba_follow_its_correction():
    seq = synth.generate("room", 100, 320, 240).select("0:100:2")
    # odometry keyframes off: with them, frames 70 and 80 (lost and relocalised without) become keyframes whose local
    # BAs move the snapshot's keyframes by about 3 cm before the "global BA" is applied, and a keyframe that follows
    # its parent's correction then rightly differs from G @ its pose by that much; this test needs a still window
    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False, odometry_keyframe=False)
    s = System(seq.camera, cfg, SensorDepth(cfg.depth_scale), loop_closing=True)
    frames = list(seq)
    for fd in frames[:25]:
        s.process(fd)
    m, lm = s.map, s.local_mapping
    with m.lock:
        kf = max(m.good_keyframes(), key=lambda k: k.id)
        window = sorted(k.id for k in m.good_keyframes() if k.segment == kf.segment)
        snap = lm._snapshot(kf, window, 10**6)
    for fd in frames[25:]:  # tracking and local mapping go on while the "global BA" would run
        s.process(fd)
    with m.lock:
        new = [k for k in m.good_keyframes() if k.id not in set(window)]
        assert len(new) >= 2
        T_before = {k.id: k.T_wc.copy() for k in new}
        pts_new = np.flatnonzero(np.isin(m.points.first_kf[: m.points.n], [k.id for k in new])
                                 & ~m.points.bad[: m.points.n])
        assert len(pts_new) > 50
        P_before = m.points.pos[pts_new].copy()
        local = lm._snapshot(new[-1])  # a local BA that started before the global one is applied
        n_gba = lm.n_global_ba
    # the BA's answer: the snapshot's map moved rigidly by G (the fixed keyframes' priors too)
    G = make_T(so3_exp([0.0, np.deg2rad(5.0), 0.0]), [0.3, -0.1, 0.2])
    prob = snap[0]
    prob.poses = G @ prob.poses
    prob.points = prob.points @ G[:3, :3].T + G[:3, 3]
    assert lm._solve_and_apply(snap, s.closer.epoch, propagate_segment=kf.segment)
    with m.lock:
        for k in new:
            D = inv_T(G @ T_before[k.id]) @ k.T_wc
            assert np.linalg.norm(D[:3, 3]) < 0.01 and np.degrees(rotation_angle(D[:3, :3])) < 0.2, k.id
        P = m.points.pos[pts_new]
        err = np.linalg.norm(P - (P_before @ G[:3, :3].T + G[:3, 3]), axis=1)
        assert np.median(err) < 0.01
        after = {k.id: k.T_wc.copy() for k in m.good_keyframes()}
    # ... and the stale local BA is dropped: its poses predate the correction
    assert lm.n_global_ba == n_gba + 1
    assert not lm._solve_and_apply(local, s.closer.epoch, n_global_ba=n_gba)
    with m.lock:
        for k in m.good_keyframes():
            np.testing.assert_array_equal(k.T_wc, after[k.id])
    s.finish()


class _ExactAsNet(SensorDepth):
    name = "net"  # the exact depth, treated as network depth (the final BA is for network depth only)


def _run_with_a_bent_keyframe(final_ba: bool):
    """A synthetic room (exact depth as network depth, inline, no loops) with one keyframe in the middle turned
    off its solved pose by 1 degree just before finish(): (that keyframe's pose after finish, its solved pose,
    the result). (A rotation: network depth is weighted weakly in BA, so on this slow path the 2D terms
    alone pin a keyframe's orientation, its position hardly.)"""
    seq = synth.generate("room", 60, 320, 240)
    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False, final_ba=final_ba)
    s = System(seq.camera, cfg, _ExactAsNet(cfg.depth_scale), loop_closing=False)
    assert s.cfg.final_ba == final_ba
    for fd in seq:
        s.process(fd)
    with s.map.lock:
        kfs = sorted(s.map.good_keyframes(), key=lambda k: k.id)
        assert len(kfs) >= 8 and all(k.segment == 0 for k in kfs)
        kf = kfs[len(kfs) // 2]
        solved = kf.T_wc.copy()
        kf.T_wc = kf.T_wc @ make_T(so3_exp([0.0, np.deg2rad(1.0), 0.0]), [0.0, 0.0, 0.0])
    res = s.finish()
    with s.map.lock:
        return kf.T_wc.copy(), solved, res


def _offset_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(rotation_angle(a[:3, :3].T @ b[:3, :3])))


def test_the_final_ba_refits_the_whole_map_at_the_end_of_a_run():
    after, solved, res = _run_with_a_bent_keyframe(final_ba=True)
    kept, solved_off, res_off = _run_with_a_bent_keyframe(final_ba=False)
    assert res.stats["global_ba_runs"] == res_off.stats["global_ba_runs"] + 1
    assert _offset_deg(kept, solved_off) > 0.99  # without it the keyframe stays where it was turned
    assert _offset_deg(after, solved) < 0.2  # the BA turns it back onto its observations
    seq = synth.generate("room", 2, 320, 240)
    assert not System(seq.camera, load_settings("indoor").slam, SensorDepth(), loop_closing=False).cfg.final_ba
