"""Depth-robust tracking on the fast-rotation handheld path: exact depth tracks it; the depth of a network that never
saw the scene (models/7scenes on the synthetic room) must not bend the rotation (SlamConfig.depth_weight); the uR
weights of the motion-only BA; frames re-optimised against the final map (SlamConfig.refine_frames)."""

from __future__ import annotations

import numpy as np

from pseudo_rgbd.camera.camera import Camera, StereoCamera
from pseudo_rgbd.geometry.transforms import inv_T, rotation_angle, so3_exp
from pseudo_rgbd.settings import load_settings
from pseudo_rgbd.learning.onnx_model import load_model
from pseudo_rgbd.paths import MODELS_DIR
from pseudo_rgbd.slam.depth_source import NetDepth, SensorDepth
from pseudo_rgbd.slam.optimizer import optimize_pose
from pseudo_rgbd.slam.system import System
from pseudo_rgbd.synth import generate


def _rotation_rpe_deg(P, G):
    """RMSE (deg) of the frame-to-frame rotation error."""
    e = [rotation_angle((inv_T(P[i]) @ P[i + 1])[:3, :3].T @ (inv_T(G[i]) @ G[i + 1])[:3, :3])
         for i in range(len(P) - 1)]
    return float(np.rad2deg(np.sqrt(np.mean(np.square(e)))))


def _run(seq, depth, **over):
    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False, ba_process=False,
                                                                   motion_model="constant_velocity", **over)
    return System(seq.camera, cfg, depth, loop_closing=False).run(seq, progress=False, prefetch=0)


def test_fast_rotation_handheld_with_exact_depth():
    seq = generate("handheld", 90, 320, 240, seed=1)
    gt = seq.gt_poses()
    true_step = np.rad2deg([rotation_angle(gt[i, :3, :3].T @ gt[i + 1, :3, :3]) for i in range(len(gt) - 1)])
    assert true_step.mean() > 1.4  # the scenario: fast pan / tilt / roll
    res = _run(seq, SensorDepth())
    assert res.tracked.all(), res.lost_frames
    assert _rotation_rpe_deg(res.poses, gt) < 0.2


def test_unseen_network_depth_does_not_bend_the_rotation():
    # measured (seeds 1 / 2): 0.575 / 0.547 deg per frame with the weights, 0.945 / 0.979 with the depth trusted.
    # The tracked poses, as tracking made them (refine_frames off): the final 2D re-optimisation against the map
    # takes part of the depth's pull out afterwards (seed 1 with it: 0.379 with the weights, 0.445 without).
    seq = generate("handheld", 60, 320, 240, seed=1)
    gt = seq.gt_poses()
    net = NetDepth(load_model(MODELS_DIR / "7scenes"))
    on = _run(seq, net, kf_min_frames=4, refine_frames=False)
    off = _run(seq, net, kf_min_frames=4, depth_weight=False, refine_frames=False)
    assert on.tracked.all() and off.tracked.all()
    rpe_on, rpe_off = _rotation_rpe_deg(on.poses, gt), _rotation_rpe_deg(off.poses, gt)
    assert rpe_on < 0.75 * rpe_off, (rpe_on, rpe_off)
    assert on.stats["depth_spread"]["n"] >= len(gt) and off.stats["depth_spread"] is None


def test_pose_optimisation_follows_the_ur_sigmas():
    rng = np.random.default_rng(0)
    K = StereoCamera(Camera(300.0, 300.0, 160.0, 120.0, 320, 240), 40.0)
    n = 200
    Xc = np.stack([rng.uniform(-2, 2, n), rng.uniform(-1.5, 1.5, n), rng.uniform(2, 6, n)], 1)
    T_cw = np.eye(4)
    T_cw[:3, :3] = so3_exp(np.array([0.02, -0.03, 0.01]))
    T_cw[:3, 3] = [0.05, -0.02, 0.03]
    Xw = (Xc - T_cw[:3, 3]) @ T_cw[:3, :3]  # world points seen at T_cw as Xc
    uv = np.stack([K.fx * Xc[:, 0] / Xc[:, 2] + K.cx, K.fy * Xc[:, 1] / Xc[:, 2] + K.cy], 1)
    ur_wrong = uv[:, 0] - K.bf / (Xc[:, 2] * 1.3)  # every depth 30 % too large
    inv_s2 = np.ones(n)

    def err(r):
        return np.linalg.norm(r.T_cw[:3, 3] - T_cw[:3, 3]), rotation_angle(r.T_cw[:3, :3].T @ T_cw[:3, :3])

    trusted = optimize_pose(K, np.eye(4), Xw, uv, ur_wrong, inv_s2, chi2_stereo=1e9)
    weak = optimize_pose(K, np.eye(4), Xw, uv, ur_wrong, inv_s2, chi2_stereo=1e9, ur_sigma=np.full(n, 1e3))
    plain = optimize_pose(K, np.eye(4), Xw, uv, ur_wrong, inv_s2, chi2_stereo=1e9, ur_sigma=np.ones(n))
    assert err(trusted)[0] > 0.01  # the wrong depth pulls the trusted pose
    assert err(weak)[0] < 1e-3 and err(weak)[1] < 1e-4  # weak depth rows: the 2D terms decide
    assert np.allclose(plain.T_cw, trusted.T_cw)  # sigma 1 is ORB-SLAM2's weighting


def test_frames_reoptimised_against_the_final_map_cut_the_rotation_error_of_unseen_depth():
    """refine_frames (network depth): every frame, keyframes' frames too, re-optimised on its 2D matches against
    the final points at the end; off with sensor depth, whose tracked poses are better than 2D alone.
    Measured (seed 1): 0.379 deg per frame with, 0.594 without."""
    seq = generate("handheld", 60, 320, 240, seed=1)
    gt = seq.gt_poses()
    net = NetDepth(load_model(MODELS_DIR / "7scenes"))
    on = _run(seq, net, kf_min_frames=4)
    off = _run(seq, net, kf_min_frames=4, refine_frames=False)
    assert on.tracked.all() and off.tracked.all()
    assert on.stats["frames_refined"] >= 0.9 * len(gt) and off.stats["frames_refined"] == 0
    rpe_on, rpe_off = _rotation_rpe_deg(on.poses, gt), _rotation_rpe_deg(off.poses, gt)
    assert rpe_on < 0.8 * rpe_off, (rpe_on, rpe_off)
    assert _run(seq, SensorDepth(), kf_min_frames=4).stats["frames_refined"] == 0
