"""Motion-only pose optimisation (numpy Gauss-Newton) and local BA (GTSAM) on exact synthetic data."""

import numpy as np

from pseudo_rgbd.geometry.transforms import inv_T, make_T, rotation_angle, so3_exp
from pseudo_rgbd.camera.camera import Camera, StereoCamera
from pseudo_rgbd.slam.optimizer import BAProblem, local_bundle_adjustment, optimize_pose

K = StereoCamera(Camera(500.0, 500.0, 320.0, 240.0, 640, 480), bf=40.0)


def project_stereo(K, Xc):
    """(u, v, uR) (N,3) of camera points (N,3)."""
    uv, ur, _ = K.project_stereo(Xc)
    return np.c_[uv, ur]


def _scene(rng, n=300):
    return rng.uniform([-2.0, -1.5, 2.0], [2.0, 1.5, 6.0], (n, 3))


def _observe(T_cw, Xw, mono_every=3):
    p = project_stereo(K, Xw @ T_cw[:3, :3].T + T_cw[:3, 3])
    ur = p[:, 2].copy()
    ur[::mono_every] = np.nan
    return p[:, :2].copy(), ur


def _pose_err(A, B):
    D = inv_T(A) @ B
    return np.linalg.norm(D[:3, 3]), rotation_angle(D[:3, :3])


def test_motion_only_recovers_perturbed_pose():
    rng = np.random.default_rng(0)
    Xw = _scene(rng)
    T = make_T(so3_exp([0.05, -0.02, 0.1]), [0.1, -0.05, 0.2])
    uv, ur = _observe(T, Xw)
    T0 = make_T(so3_exp([0.03, 0.02, -0.02]), [0.05, 0.05, -0.1]) @ T
    r = optimize_pose(K, T0, Xw, uv, ur, np.ones(len(Xw)))
    dt, dr = _pose_err(r.T_cw, T)
    assert dt < 1e-8 and dr < 1e-6
    assert r.n_inliers == len(Xw)


def test_motion_only_rejects_injected_outliers_by_chi2():
    rng = np.random.default_rng(1)
    Xw = _scene(rng, 400)
    T = make_T(so3_exp([-0.04, 0.03, 0.02]), [-0.1, 0.02, 0.15])
    uv, ur = _observe(T, Xw)
    uv += rng.normal(0, 0.5, uv.shape)  # pixel noise, sigma 0.5 px
    bad = rng.choice(len(Xw), 80, replace=False)
    uv[bad] += rng.uniform(15, 40, (80, 2)) * rng.choice([-1, 1], (80, 2))
    T0 = make_T(so3_exp([0.02, -0.01, 0.01]), [0.03, -0.02, 0.05]) @ T
    r = optimize_pose(K, T0, Xw, uv, ur, np.ones(len(Xw)))
    dt, dr = _pose_err(r.T_cw, T)
    assert dt < 0.01 and np.degrees(dr) < 0.1
    assert not r.inlier[bad].any()  # every injected outlier rejected
    good = np.setdiff1d(np.arange(len(Xw)), bad)
    assert r.inlier[good].mean() > 0.9  # chi^2 at 95% keeps most inliers


def test_local_ba_reduces_error_of_perturbed_keyframes_and_points():
    rng = np.random.default_rng(2)
    Xw = rng.uniform([-3, -2, 4], [3, 2, 8], (250, 3))
    n_kf = 6
    poses = np.stack([make_T(so3_exp([0, 0.03 * k, 0]), [0.15 * k, 0.02 * k, 0.05 * k]) for k in range(n_kf)])
    o_kf, o_pt, o_uv, o_ur = [], [], [], []
    for k in range(n_kf):
        T_cw = inv_T(poses[k])
        p = project_stereo(K, Xw @ T_cw[:3, :3].T + T_cw[:3, 3])
        for j in range(len(Xw)):
            o_kf.append(k); o_pt.append(j); o_uv.append(p[j, :2]); o_ur.append(p[j, 2] if j % 2 else np.nan)
    o_uv = np.array(o_uv) + rng.normal(0, 0.3, (len(o_uv), 2))
    noisy_poses = poses.copy()
    for k in range(2, n_kf):  # keyframes 0, 1 fixed (the outer window)
        noisy_poses[k] = noisy_poses[k] @ make_T(so3_exp(rng.normal(0, 0.01, 3)), rng.normal(0, 0.03, 3))
    noisy_pts = Xw + rng.normal(0, 0.05, Xw.shape)
    fixed = np.array([True, True] + [False] * (n_kf - 2))
    prob = BAProblem(K, noisy_poses, fixed, noisy_pts, np.array(o_kf), np.array(o_pt), o_uv, np.array(o_ur),
                     np.ones(len(o_kf)))
    res = local_bundle_adjustment(prob)
    before = [_pose_err(noisy_poses[k], poses[k])[0] for k in range(2, n_kf)]
    after = [_pose_err(res.poses[k], poses[k])[0] for k in range(2, n_kf)]
    assert max(after) < 0.2 * min(before)
    assert max(after) < 0.005
    assert np.allclose(res.poses[:2], poses[:2], atol=1e-6)  # fixed keyframes stay
    e_pts_before = np.linalg.norm(noisy_pts - Xw, axis=1).mean()
    e_pts_after = np.linalg.norm(res.points - Xw, axis=1).mean()
    assert e_pts_after < 0.5 * e_pts_before  # limited by the 0.3 px noise (depth from a 40 px*m baseline)
    assert res.error_after < res.error_before


def test_close_points_left_of_bf_over_d_keep_their_depth_term():
    """uR = u - bf/d < 0 for close points with u < bf/d (left image edge): they are still RGB-D
    observations. A sign sentinel (ur < 0 = monocular) silently dropped their depth, which let local
    BA slide keyframes along weakly constrained directions on exact-depth data."""
    from pseudo_rgbd.camera import Camera
    from pseudo_rgbd.slam.frame import Frame
    from pseudo_rgbd.slam.optimizer import is_stereo
    from pseudo_rgbd.slam.orb_extractor import Features

    cam = Camera(250.0, 250.0, 160.0, 120.0, 320, 240)
    uv = np.array([[10.0, 50.0], [200.0, 60.0], [30.0, 70.0]])
    depth = np.zeros((240, 320), np.float32)
    depth[50, 10], depth[60, 200] = 1.0, 2.0  # third keypoint: no depth -> monocular
    feats = Features(uv, uv.copy(), np.zeros(3, np.int64), np.zeros(3, np.float32), np.zeros((3, 32), np.uint8))
    f = Frame(0, 0, 0.0, cam, feats, depth, bf=120.0, th_depth_m=20.0, min_depth=0.05)
    assert np.allclose(f.ur[:2], [10.0 - 120.0, 200.0 - 60.0])
    assert is_stereo(f.ur).tolist() == [True, True, False]

    # local BA with every point left of bf/d: exact data must stay exact, perturbed depths come back
    Kl = StereoCamera(Camera(250.0, 250.0, 160.0, 120.0, 320, 240), bf=400.0)
    rng = np.random.default_rng(3)
    poses = np.stack([make_T(so3_exp([0.0, 0.02 * k, 0.0]), [0.05 * k, 0.0, 0.0]) for k in range(3)])
    Xw = rng.uniform([-1.2, -0.6, 1.5], [-0.4, 0.6, 2.5], (120, 3))  # u < 160 - ..., bf/d >= 160 px
    o_kf, o_pt, o_uv, o_ur = [], [], [], []
    for k in range(3):
        Tcw = inv_T(poses[k])
        p = project_stereo(Kl, Xw @ Tcw[:3, :3].T + Tcw[:3, 3])
        for j in range(len(Xw)):
            o_kf.append(k); o_pt.append(j); o_uv.append(p[j, :2]); o_ur.append(p[j, 2])
    o_ur = np.array(o_ur)
    assert (o_ur < 0).all() and is_stereo(o_ur).all()
    pts0 = Xw + rng.normal(0, 0.05, Xw.shape)
    poses0 = poses.copy()
    poses0[1:, :3, 3] += rng.normal(0, 0.03, (2, 3))
    prob = BAProblem(Kl, poses0, np.array([True, False, False]), pts0, np.array(o_kf), np.array(o_pt),
                     np.array(o_uv), o_ur, np.ones(len(o_kf)), iterations=10)
    r = local_bundle_adjustment(prob)
    assert np.abs(r.poses[:, :3, 3] - poses[:, :3, 3]).max() < 1e-4
    assert np.abs(r.points - Xw).max() < 1e-4
    assert not r.outlier.any()
