"""Tracking a short synthetic room sequence with exact depth: every frame tracked, small ATE."""

import numpy as np

from pseudo_rgbd.geometry.transforms import umeyama
from pseudo_rgbd.settings import load_settings
from pseudo_rgbd.slam.depth_source import SensorDepth
from pseudo_rgbd.slam.system import System

import pseudo_rgbd.synth as synth


def _ate(P, G):
    R, t, _ = umeyama(P, G, with_scale=False)
    return float(np.sqrt((np.linalg.norm(P @ R.T + t - G, axis=1) ** 2).mean()))


def test_tracks_synthetic_room_with_exact_depth():
    # first 60 frames of the 300-frame handheld loop (1.4 deg and 2.5 cm per frame), 320x240
    seq = synth.generate("room", 300, 320, 240).select("0:60")
    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False, ba_process=False)
    system = System(seq.camera, cfg, SensorDepth())
    res = system.run(seq, progress=False)
    gt = seq.gt_poses()
    assert len(res.poses) == 60
    assert res.tracked.all(), f"lost frames {res.lost_frames}"
    assert len(res.keyframes) >= 2 and res.stats["ba_runs"] >= 1
    path = np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()
    ate = _ate(res.poses[:, :3, 3], gt[:, :3, 3])
    assert ate < 0.01 * path, (ate, path)  # < 1% of the path length (~1.5 m)
    assert ate < 0.01
    # map points lie on the rendered surfaces: reproject into frame 0 and compare with its exact depth
    T0 = gt[0] @ np.linalg.inv(res.poses[0])  # estimate world -> gt world (estimate starts at identity)
    Xg = res.points @ T0[:3, :3].T + T0[:3, 3]
    Tc = np.linalg.inv(gt[0])
    Xc = Xg @ Tc[:3, :3].T + Tc[:3, 3]
    uv, z = seq.camera.project(Xc)
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= 319) & (uv[:, 1] >= 0) & (uv[:, 1] <= 239)
    D = seq[0].depth
    dz = np.abs(D[np.rint(uv[ok, 1]).astype(int), np.rint(uv[ok, 0]).astype(int)] - z[ok])
    assert ok.sum() > 200 and np.median(dz) < 0.02


def test_global_ba_refits_every_keyframe_of_the_segment():
    """After a loop, global_ba re-fits the whole map segment to its observations: keyframe poses
    scrambled by 5 cm / 1 deg (except keyframe 0, the gauge) come back to the tracked solution."""
    from pseudo_rgbd.geometry.transforms import make_T, so3_exp

    seq = synth.generate("room", 300, 320, 240).select("0:40")
    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False, ba_process=False)
    system = System(seq.camera, cfg, SensorDepth())
    system.run(seq, progress=False)
    m = system.map
    kfs = sorted(m.good_keyframes(), key=lambda k: k.id)
    assert len(kfs) >= 4
    ref = {k.id: k.T_wc.copy() for k in kfs}
    rng = np.random.default_rng(0)
    for k in kfs[1:]:
        k.T_wc = make_T(so3_exp(rng.normal(0, np.deg2rad(1.0), 3)), rng.normal(0, 0.05, 3)) @ k.T_wc
    before = max(np.linalg.norm(k.T_wc[:3, 3] - ref[k.id][:3, 3]) for k in kfs)
    assert system.local_mapping.global_ba(kfs[-1], system.closer.epoch)
    after = max(np.linalg.norm(k.T_wc[:3, 3] - ref[k.id][:3, 3]) for k in kfs)
    assert before > 0.05 and after < 0.01, (before, after)
    assert system.local_mapping.n_global_ba == 1
    # a loop corrected meanwhile (epoch changed): the result is discarded
    assert not system.local_mapping.global_ba(kfs[-1], system.closer.epoch - 1)


def test_distinct_ids_equal_np_unique_of_the_valid_ids():
    from pseudo_rgbd.slam.map_point import MapPoints

    rng = np.random.default_rng(3)
    pts = MapPoints(16)
    pts.add(rng.normal(size=(500, 3)), np.zeros((500, 32), np.uint8), np.tile([0.0, 0, 1], (500, 1)), np.ones(500),
            np.zeros(500, np.int64), 1.2, 8, 0)
    arrays = [rng.integers(-1, 500, 300) for _ in range(7)]
    ref = np.unique(np.concatenate(arrays))
    got = pts.distinct_ids(arrays)
    assert np.array_equal(got, ref[ref >= 0]) and got.dtype == np.int64
    assert len(pts.distinct_ids([])) == 0


def test_a_wrong_pose_network_is_checked_against_constant_velocity():
    """A pose network that predicts 6 deg of yaw too much on every frame (a network on video unlike its training).
    motion_check_cv "never": its frames are lost (and relocalised); "lost": a frame it loses is tracked again from
    constant velocity instead, "always": every frame is tracked from whichever keeps more matches. Both keep
    exact-depth accuracy and are never lost; stats.cv_predictions counts the frames tracked from constant velocity."""
    from pseudo_rgbd.geometry.transforms import make_T, so3_exp
    from pseudo_rgbd.slam.motion_model import MotionModel

    class WrongPoseNet:
        has_pose = True

        def predict_pose(self, cur, prev):
            return make_T(so3_exp(np.array([0.0, np.deg2rad(6.0), 0.0])), np.array([0.05, 0.0, 0.0]))

    seq = synth.generate("room", 300, 320, 240).select("0:40")
    gt = seq.gt_poses()
    base = load_settings("indoor").slam.replace(local_mapping_thread=False, ba_process=False)
    out = {}
    for check in ("never", "lost", "always"):
        system = System(seq.camera, base.replace(motion_check_cv=check), SensorDepth(),
                        motion=MotionModel("pose_net", model=WrongPoseNet()))
        res = system.run(seq, progress=False)
        out[check] = (res.stats["cv_predictions"], int(res.tracked.sum()), res.relocalizations,
                      _ate(res.poses[:, :3, 3], gt[:, :3, 3]))
    assert out["never"][0] == 0 and out["never"][2] > 0, out  # lost and relocalised (2 times here)
    assert out["always"][0] >= 35, out  # every frame after the first two (no velocity yet)
    assert 1 <= out["lost"][0] < out["always"][0], out  # only where the network's prediction lost the frame
    for check in ("lost", "always"):
        assert out[check][1] == 40 and out[check][2] == 0 and out[check][3] < 0.01, out
