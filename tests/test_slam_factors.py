"""RGB-D residuals: GTSAM stereo / projection factors on hand-made cases, and the numpy residuals
used by the motion-only optimiser agree with them."""

import gtsam
import numpy as np

from pseudo_rgbd.geometry.transforms import make_T, so3_exp, inv_T
from pseudo_rgbd.camera.camera import Camera, StereoCamera
from pseudo_rgbd.slam.optimizer import projection_factor, residuals, stereo_factor

K = StereoCamera(Camera(500.0, 480.0, 320.0, 240.0, 640, 480), bf=40.0)


def _values(T_wc, X):
    v = gtsam.Values()
    v.insert(gtsam.symbol("x", 0), gtsam.Pose3(T_wc))
    v.insert(gtsam.symbol("l", 0), np.asarray(X, dtype=np.float64))
    return v


def test_stereo_factor_zero_at_known_pixel_and_disparity():
    # camera at the origin looking down +z; point at (0.4, -0.2, 2.0): u = 500*0.2+320 = 420, v = 480*-0.1+240 = 192
    X = np.array([0.4, -0.2, 2.0])
    u, v, ur = 420.0, 192.0, 420.0 - 40.0 / 2.0
    f = stereo_factor(K, (u, v), ur, 1.0, gtsam.symbol("x", 0), gtsam.symbol("l", 0))
    assert f.error(_values(np.eye(4), X)) < 1e-18
    # a wrong disparity (depth 2.5 m instead of 2) costs exactly the inverse-depth residual
    f2 = stereo_factor(K, (u, v), 420.0 - 40.0 / 2.5, 1.0, gtsam.symbol("x", 0), gtsam.symbol("l", 0))
    assert np.isclose(f2.error(_values(np.eye(4), X)), 0.5 * (40.0 / 2.0 - 40.0 / 2.5) ** 2)
    # moving the camera increases the error, more for a larger motion
    e = [f.error(_values(make_T(np.eye(3), [dx, 0, 0]), X)) for dx in (0.0, 0.01, 0.05)]
    assert e[0] < 1e-18 < e[1] < e[2]
    # the level noise divides the error by sigma^2 (sigma^2 = 1.2^(2*level))
    s2 = 1.2 ** (2 * 3)
    f3 = stereo_factor(K, (u, v), ur, np.sqrt(s2), gtsam.symbol("x", 0), gtsam.symbol("l", 0))
    T = make_T(np.eye(3), [0.01, 0, 0])
    assert np.isclose(f3.error(_values(T, X)), f.error(_values(T, X)) / s2)


def test_projection_factor_zero_at_known_pixel():
    X = np.array([0.4, -0.2, 2.0])
    f = projection_factor(K, (420.0, 192.0), 1.0, gtsam.symbol("x", 0), gtsam.symbol("l", 0))
    assert f.error(_values(np.eye(4), X)) < 1e-18
    R = so3_exp([0.0, 0.01, 0.0])
    assert f.error(_values(make_T(R, [0, 0, 0]), X)) > 1.0


def test_numpy_residuals_match_gtsam_factors():
    rng = np.random.default_rng(3)
    T_wc = make_T(so3_exp([0.1, -0.2, 0.05]), [0.3, -0.1, 0.2])
    Xw = rng.uniform([-1, -1, 2], [1, 1, 5], (20, 3))
    uv = rng.uniform([100, 100], [500, 400], (20, 2))
    ur = uv[:, 0] - rng.uniform(5, 20, 20)
    ur[::2] = -1.0  # monocular observations
    T_cw = inv_T(T_wc)
    e, _, st = residuals(K, T_cw[:3, :3], T_cw[:3, 3], Xw, uv, ur)
    for i in range(20):
        if st[i]:
            f = stereo_factor(K, uv[i], ur[i], 1.0, gtsam.symbol("x", 0), gtsam.symbol("l", 0))
        else:
            f = projection_factor(K, uv[i], 1.0, gtsam.symbol("x", 0), gtsam.symbol("l", 0))
        assert np.isclose(f.error(_values(T_wc, Xw[i])), 0.5 * (e[i] ** 2).sum(), rtol=1e-9)
