"""Loop verification: 3D-3D RANSAC (SE(3)), matching, the full verify_loop on synthetic views."""

from __future__ import annotations

import numpy as np

from pseudo_rgbd.geometry.transforms import inv_T, make_T, rotation_angle, so3_exp
from pseudo_rgbd.features import match_bruteforce
from pseudo_rgbd.slam.loop.verification import (KeyframeFeatures, RansacParams, VerifyParams, match_by_bow,
                                                ransac_rigid, verify_loop)

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
SIZE = (640, 480)


def _pose_err(T, T_ref):
    dt = float(np.linalg.norm(T[:3, 3] - T_ref[:3, 3]))
    return dt, float(np.rad2deg(rotation_angle(T[:3, :3].T @ T_ref[:3, :3])))


def _project(Xc):
    return np.c_[K[0, 0] * Xc[:, 0] / Xc[:, 2] + K[0, 2], K[1, 1] * Xc[:, 1] / Xc[:, 2] + K[1, 2]]


def test_ransac_recovers_a_known_se3_with_half_outliers():
    rng = np.random.default_rng(0)
    n = 200
    src = rng.uniform([-2, -1.5, 1.0], [2, 1.5, 5.0], (n, 3))
    T = make_T(so3_exp([0.1, -0.3, 0.05]), [0.4, -0.1, 0.3])
    dst = src @ T[:3, :3].T + T[:3, 3] + rng.normal(0, 0.003, (n, 3))
    out = rng.permutation(n)[: n // 2]
    dst[out] = rng.uniform([-2, -1.5, 1.0], [2, 1.5, 5.0], (len(out), 3))
    fit = ransac_rigid(src, dst, RansacParams(seed=1))
    et, er = _pose_err(fit.T, T)
    assert et < 0.01 and er < 0.3
    truth = np.ones(n, bool)
    truth[out] = False
    assert (fit.inliers & truth).sum() >= 0.95 * truth.sum()
    assert (fit.inliers & ~truth).sum() <= 3
    # pixel mode (reprojection in both images + depth), same data seen by two cameras
    uv_src, uv_dst = _project(src), _project(dst)
    ok = (dst[:, 2] > 0.2)
    fit2 = ransac_rigid(src[ok], dst[ok], RansacParams(seed=2), uv_src[ok], uv_dst[ok], K)
    et2, er2 = _pose_err(fit2.T, T)
    assert et2 < 0.01 and er2 < 0.3
    assert (fit2.inliers & ~truth[ok]).sum() <= 3


def test_ransac_gives_few_inliers_on_pure_outliers():
    rng = np.random.default_rng(3)
    src = rng.uniform([-2, -1.5, 1.0], [2, 1.5, 5.0], (100, 3))
    dst = rng.uniform([-2, -1.5, 1.0], [2, 1.5, 5.0], (100, 3))
    fit = ransac_rigid(src, dst, RansacParams(seed=0), _project(src), _project(dst), K)
    assert fit is None or fit.n_inliers < 10


def _scene(seed=0, n_pts=600):
    rng = np.random.default_rng(seed)
    # points on the walls of a 6 x 6 x 3 m room, seen from near its centre
    Xw = np.concatenate([
        np.c_[rng.uniform(-3, 3, n_pts // 3), rng.uniform(-1.5, 1.5, n_pts // 3), np.full(n_pts // 3, 3.0)],
        np.c_[np.full(n_pts // 3, 3.0), rng.uniform(-1.5, 1.5, n_pts // 3), rng.uniform(-3, 3, n_pts // 3)],
        np.c_[np.full(n_pts - 2 * (n_pts // 3), -3.0), rng.uniform(-1.5, 1.5, n_pts - 2 * (n_pts // 3)),
              rng.uniform(-3, 3, n_pts - 2 * (n_pts // 3))],
    ])
    desc = rng.integers(0, 256, (len(Xw), 32), dtype=np.uint8)
    return Xw, desc


def _view(Xw, desc, T_wc, rng, noise_px=0.5, depth_noise=0.01, bit_flips=8, n_clutter=150):
    """Features of a camera at T_wc: visible points (noisy pixels, depth, descriptors) + clutter."""
    T_cw = inv_T(T_wc)
    Xc = Xw @ T_cw[:3, :3].T + T_cw[:3, 3]
    vis = Xc[:, 2] > 0.3
    uv = _project(np.where(vis[:, None], Xc, 1.0))
    vis &= (uv[:, 0] >= 0) & (uv[:, 0] < SIZE[0]) & (uv[:, 1] >= 0) & (uv[:, 1] < SIZE[1])
    idx = np.flatnonzero(vis)
    uv = uv[idx] + rng.normal(0, noise_px, (len(idx), 2))
    z = Xc[idx, 2] * (1 + rng.normal(0, depth_noise, len(idx)))
    bits = np.unpackbits(desc[idx], axis=1)
    for r in range(len(idx)):
        bits[r, rng.choice(256, bit_flips, replace=False)] ^= 1
    d = np.packbits(bits, axis=1)
    # clutter keypoints with random descriptors and depths
    uv_c = rng.uniform([0, 0], SIZE, (n_clutter, 2))
    z_c = rng.uniform(1, 4, n_clutter)
    d_c = rng.integers(0, 256, (n_clutter, 32), dtype=np.uint8)
    f = KeyframeFeatures.from_depth(np.concatenate([d, d_c]), np.concatenate([uv, uv_c]), np.r_[z, z_c], K)
    return f, idx


def test_verify_loop_recovers_the_relative_pose_and_rejects_another_place():
    rng = np.random.default_rng(1)
    Xw, desc = _scene(0)
    T_wa = make_T(so3_exp([0.0, 0.2, 0.0]), [0.1, 0.0, -0.2])
    T_wb = make_T(so3_exp([0.05, 0.45, -0.03]), [0.5, 0.1, 0.1])  # the same place, 0.5 m / ~15 deg away
    fa, _ = _view(Xw, desc, T_wa, rng)
    fb, _ = _view(Xw, desc, T_wb, rng)
    r = verify_loop(fa, fb, K, SIZE, VerifyParams(matcher="bruteforce"))
    assert r.ok, r
    et, er = _pose_err(r.T_cand_cur, inv_T(T_wb) @ T_wa)
    assert et < 0.03 and er < 1.0
    assert r.n_inliers >= 100
    # another place: different points, random descriptors -> rejected
    Xw2, desc2 = _scene(5)
    fc, _ = _view(Xw2, desc2, T_wb, rng)
    r2 = verify_loop(fa, fc, K, SIZE, VerifyParams(matcher="bruteforce"))
    assert not r2.ok
    # the same descriptors on a different geometry (repeated texture): matches exist, geometry rejects
    perm = rng.permutation(len(Xw))
    fd, _ = _view(Xw[perm], desc, T_wb, rng)
    r3 = verify_loop(fa, fd, K, SIZE, VerifyParams(matcher="bruteforce"))
    assert r3.n_matches >= 20 and not r3.ok


def test_bow_matching_only_pairs_features_of_the_same_node():
    rng = np.random.default_rng(4)
    da = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    db = da.copy()
    db[:, 0] ^= 1  # distance 1 to its twin
    na = rng.integers(0, 10, 300)
    nb = na.copy()
    nb[:50] = (nb[:50] + 1) % 10  # 50 twins fall into another node
    ia, ib, d = match_by_bow(da, na, db, nb)
    assert (na[ia] == nb[ib]).all()
    assert len(ia) == 250 and (ia == ib).all() and (d == 1).all()
    ja, jb, _ = match_bruteforce(da, db)
    assert len(ja) == 300 and (ja == jb).all()


def test_reprojection_refinement_beats_the_3d_fit_with_noisy_depth():
    """Learned depth errs by several per cent: the 3D-3D refit inherits that error, the reprojection
    refinement (verify_refine: pnp) pins the pose with the pixels, the two-view BA (twoview) with the
    pixels of both images. Same views, all settings."""
    errs = {"3d": [], "pnp": [], "twoview": []}
    for seed in range(4):
        Xw, desc = _scene(seed)
        T_wa = make_T(so3_exp([0.0, 0.2, 0.0]), [0.1, 0.0, -0.2])
        T_wb = make_T(so3_exp([0.05, 0.45, -0.03]), [0.5, 0.1, 0.1])
        rng = np.random.default_rng(10 + seed)
        fa, _ = _view(Xw, desc, T_wa, rng, depth_noise=0.03)
        fb, _ = _view(Xw, desc, T_wb, rng, depth_noise=0.03)
        for mode in errs:
            r = verify_loop(fa, fb, K, SIZE, VerifyParams(matcher="bruteforce", refine=mode))
            assert r.ok, (mode, r.stage, r.n_inliers)
            errs[mode].append(_pose_err(r.T_cand_cur, inv_T(T_wb) @ T_wa))
    e3, ep, e2 = np.array(errs["3d"]), np.array(errs["pnp"]), np.array(errs["twoview"])
    print("translation error 3d %.4f pnp %.4f twoview %.4f m; rotation 3d %.3f pnp %.3f twoview %.3f deg"
          % (e3[:, 0].mean(), ep[:, 0].mean(), e2[:, 0].mean(), e3[:, 1].mean(), ep[:, 1].mean(), e2[:, 1].mean()))
    assert ep[:, 0].mean() < 0.5 * e3[:, 0].mean(), (ep, e3)
    assert ep[:, 1].mean() < e3[:, 1].mean(), (ep, e3)
    # the two-view BA also uses the candidate's pixels (the 3D points are free, depth only weakly held)
    assert e2[:, 0].mean() < ep[:, 0].mean() and e2[:, 1].mean() < ep[:, 1].mean(), (e2, ep)


def test_epipolar_fallback_accepts_a_true_loop_whose_depth_is_too_noisy_for_the_3d_fit():
    """Learned depth of two views 0.5 m apart can disagree by 10-40 % (measured on the synthetic room
    with models/synthetic): the 3D-3D RANSAC finds no consistent set; the depth-free fallback
    (essential-matrix inliers, PnP pose) accepts the true place with a usable pose and still rejects
    another place and the same texture on another geometry."""
    rng = np.random.default_rng(7)
    Xw, desc = _scene(2)
    T_wa = make_T(so3_exp([0.0, 0.2, 0.0]), [0.1, 0.0, -0.2])
    T_wb = make_T(so3_exp([0.05, 0.45, -0.03]), [0.5, 0.1, 0.1])
    fa, idx_a = _view(Xw, desc, T_wa, rng, depth_noise=0.15)
    fb, idx_b = _view(Xw, desc, T_wb, rng, depth_noise=0.15)
    off = verify_loop(fa, fb, K, SIZE, VerifyParams(matcher="bruteforce", epipolar_fallback=False))
    assert not off.ok and off.stage == "ransac", off.stage
    r = verify_loop(fa, fb, K, SIZE, VerifyParams(matcher="bruteforce", epipolar_fallback=True))
    assert r.ok and r.stage == "ok-epipolar", (r.stage, r.n_ransac, r.n_inliers)
    assert r.n_inliers >= 0.8 * r.n_matches
    et, er = _pose_err(r.T_cand_cur, inv_T(T_wb) @ T_wa)
    print(f"fallback pose error {et:.3f} m {er:.2f} deg")
    assert et < 0.03 and er < 0.5
    # the inlier correspondences are true ones (the same scene point on both sides; clutter follows)
    real = (r.idx_cur < len(idx_a)) & (r.idx_cand < len(idx_b))
    assert real.all()
    assert (idx_a[r.idx_cur] == idx_b[r.idx_cand]).all()
    Xw2, desc2 = _scene(5)
    fc, _ = _view(Xw2, desc2, T_wb, rng, depth_noise=0.15)
    assert not verify_loop(fa, fc, K, SIZE, VerifyParams(matcher="bruteforce")).ok
    perm = rng.permutation(len(Xw))
    fd, _ = _view(Xw[perm], desc, T_wb, rng, depth_noise=0.15)
    r3 = verify_loop(fa, fd, K, SIZE, VerifyParams(matcher="bruteforce"))
    assert r3.n_matches >= 20 and not r3.ok


def test_a_candidate_seen_from_exactly_the_same_pixels_is_judged_without_an_exception():
    """Rendered frames of a camera that did not move give identical pixels; the five-point solver of the
    depth-free fallback raises on them (cv2 solvePoly), which used to stop loop closing."""
    rng = np.random.default_rng(3)
    Xw, desc = _scene(4)
    T = make_T(so3_exp([0.0, 0.3, 0.0]), [0.2, 0.0, 0.1])
    fa, _ = _view(Xw, desc, T, rng, noise_px=0.0, depth_noise=0.2)
    fb, _ = _view(Xw, desc, T, rng, noise_px=0.0, depth_noise=0.2)
    fb.uv[: len(fa.uv)] = fa.uv[: len(fb.uv)]
    r = verify_loop(fa, fb, K, SIZE, VerifyParams(matcher="bruteforce", epipolar_fallback=True))
    # no motion: no epipolar geometry to verify the place by, so the candidate is turned down there
    assert not r.ok and r.stage == "epipolar", r.stage
