"""Optimisation: motion-only pose optimisation (vectorised numpy Gauss-Newton) and local bundle
adjustment (GTSAM, Levenberg-Marquardt).

Residuals (ORB-SLAM2 RGB-D, thesis eq. 3.10): an observation with close depth d is a virtual stereo
measurement (u, v, uR = u - bf/d); its third row is an inverse-depth (disparity) residual scaled by
bf, so bf sets how strongly the (predicted) depth is trusted against the 2D reprojection: a
1/d error of e costs bf*e pixels. Observations without (close) depth are monocular (u, v).
Information of a level-l keypoint: 1/sigma^2 with sigma^2 = scale_factor^(2l).
The camera is a camera.StereoCamera (pinhole of the undistorted tracking image + the SLAM's bf).
GTSAM: GenericStereoFactor3D + Cal3_S2Stereo (baseline b = bf/fx) and GenericProjectionFactorCal3_S2
(gtsam_calibrations), Huber-robustified; poses are gtsam.Pose3 camera-to-world (GTSAM's convention),
points world.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera.camera import StereoCamera, safe_depth
from ..geometry.transforms import so3_exp


def is_stereo(ur: np.ndarray) -> np.ndarray:
    """Observations with a virtual right coordinate (finite ur; NaN = monocular). uR = u - bf/d is
    negative for close points near the left edge (u < bf/d), so the sign cannot mark monocular ones."""
    return np.isfinite(ur)


def residuals(K: StereoCamera, R_cw: np.ndarray, t_cw: np.ndarray, Xw: np.ndarray, uv: np.ndarray,
              ur: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Residuals obs - proj (N,3) (third row 0 for monocular), camera points (N,3), stereo mask (N,)."""
    Xc = Xw @ R_cw.T + t_cw
    p_uv, p_ur, _ = K.project_stereo(Xc)
    st = is_stereo(ur)
    e = np.empty((len(Xc), 3))
    e[:, :2] = uv - p_uv
    e[:, 2] = np.where(st, ur - p_ur, 0.0)
    return e, Xc, st


@dataclass
class PoseResult:
    T_cw: np.ndarray
    inlier: np.ndarray  # (N,) bool
    n_inliers: int


class _PoseGN:
    """The fixed part of one motion-only BA: observations (3, n) rows u, v, uR, their weights and chi^2
    thresholds, and the Jacobian / residual buffers every Gauss-Newton iteration fills in place."""

    def __init__(self, K: StereoCamera, Xw: np.ndarray, uv: np.ndarray, ur: np.ndarray, inv_sigma2: np.ndarray,
                 chi2_mono: float, chi2_stereo: float, ur_sigma: np.ndarray | None):
        n = len(Xw)
        self.K, self.inv_sigma2 = K, inv_sigma2
        st = is_stereo(ur)
        self.stf = st.astype(np.float64)
        self.scale_ur = ur_sigma is not None
        # uR row scale
        self.rw = self.stf if ur_sigma is None else self.stf / np.maximum(np.asarray(ur_sigma, np.float64), 1e-9)
        self.th = np.where(st, chi2_stereo, chi2_mono)
        self.delta = np.sqrt(self.th)
        self.obs = np.stack([uv[:, 0], uv[:, 1], np.where(st, ur, 0.0)])  # (3, n) rows u, v, uR
        self.Xw = np.ascontiguousarray(Xw, dtype=np.float64)
        self.J = np.zeros((3, n, 6))  # d(u, v, uR)/d(dt, dw), filled in place (no per-iteration allocations)
        self.J2 = self.J.reshape(-1, 6)  # the same memory as (3n, 6) rows
        self.Jw = np.empty((3, n, 6))  # J weighted by the rows' information
        self.Jw2 = self.Jw.reshape(-1, 6)
        self.e = np.empty((3, n))

    def project(self, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera points (3, n), inverse depth (n,); writes the residuals obs - proj into e."""
        Xc = R @ self.Xw.T + t[:, None]
        iz = 1.0 / safe_depth(Xc[2], 1e-9)
        u, v = self.K.pixels(Xc[0], Xc[1], iz)
        obs, e = self.obs, self.e
        np.subtract(obs[0], u, out=e[0])
        np.subtract(obs[1], v, out=e[1])
        np.multiply(obs[2] - (u - self.K.bf * iz), self.rw, out=e[2])
        return Xc, iz

    def chi2(self) -> np.ndarray:
        """chi^2 (n,) of the residuals in e."""
        return np.einsum("ij,ij->j", self.e, self.e) * self.inv_sigma2

    def _fill_jacobian(self, Xc: np.ndarray, iz: np.ndarray) -> None:
        """J at camera points Xc (3, n), left perturbation Xc' = Exp(dw) Xc + dt."""
        fx, fy, bf = self.K.fx, self.K.fy, self.K.bf
        xz, yz = Xc[0] * iz, Xc[1] * iz
        a, b_ = fx * iz, fy * iz
        Ju, Jv, Jr = self.J[0], self.J[1], self.J[2]
        Ju[:, 0] = a
        Ju[:, 2] = -a * xz
        Ju[:, 3] = -fx * xz * yz
        Ju[:, 4] = fx * (1 + xz * xz)
        Ju[:, 5] = -fx * yz
        Jv[:, 1] = b_
        Jv[:, 2] = -b_ * yz
        Jv[:, 3] = -fy * (1 + yz * yz)
        Jv[:, 4] = fy * xz * yz
        Jv[:, 5] = fy * xz
        # uR = u - bf/z: d(-bf/z)/dXc = (0, 0, bf/z^2)
        c = bf * iz * iz
        Jr[:, 0] = Ju[:, 0]  # Ju[:, 1], Jv[:, 0], Jr[:, 1] stay 0 from the allocation
        Jr[:, 2] = Ju[:, 2] + c
        Jr[:, 3] = Ju[:, 3] + c * Xc[1]
        Jr[:, 4] = Ju[:, 4] - c * Xc[0]
        Jr[:, 5] = Ju[:, 5]
        if self.scale_ur:
            Jr *= self.rw[:, None]

    def step(self, Xc: np.ndarray, iz: np.ndarray, ok: np.ndarray, robust: bool) -> np.ndarray | None:
        """The Gauss-Newton step (dt, dw) (6,) over the observations ok at the projection (Xc, iz) whose
        residuals are in e (Huber-weighted when robust); None when the normal equations are singular."""
        w = np.where(ok, self.inv_sigma2, 0.0)
        if robust:
            s = np.sqrt(np.maximum(self.chi2(), 1e-18))
            w = np.where(s > self.delta, w * self.delta / s, w)
        self._fill_jacobian(Xc, iz)
        J, Jw = self.J, self.Jw
        np.multiply(J[0], w[:, None], out=Jw[0])
        np.multiply(J[1], w[:, None], out=Jw[1])
        np.multiply(J[2], (w * self.stf)[:, None], out=Jw[2])
        H = self.Jw2.T @ self.J2
        g = self.Jw2.T @ self.e.reshape(-1)
        H[np.diag_indices(6)] += 1e-9 + 1e-6 * np.diag(H)
        try:
            return np.linalg.solve(H, g)
        except np.linalg.LinAlgError:
            return None


def _gauss_newton(gn: _PoseGN, R: np.ndarray, t: np.ndarray, inlier: np.ndarray, robust: bool, iters: int,
                  at_pose: tuple[np.ndarray, np.ndarray] | None) -> tuple[np.ndarray, np.ndarray]:
    """Up to iters Gauss-Newton steps T <- Exp(dt, dw) T on the inliers in front of the camera; at_pose: the
    projection (with e) at R, t when already made. Returns (R, t)."""
    for _ in range(iters):
        Xc, iz = at_pose if at_pose is not None else gn.project(R, t)
        at_pose = None
        ok = inlier & (Xc[2] > 1e-6)
        if np.count_nonzero(ok) < 3:
            break
        dx = gn.step(Xc, iz, ok, robust)
        if dx is None:
            break
        dR = so3_exp(dx[3:])
        R = dR @ R
        t = dR @ t + dx[:3]
        if np.abs(dx).max() < 1e-6:
            break
    return R, t


def optimize_pose(K: StereoCamera, T_cw0: np.ndarray, Xw: np.ndarray, uv: np.ndarray, ur: np.ndarray,
                  inv_sigma2: np.ndarray, chi2_mono: float = 5.991, chi2_stereo: float = 7.815,
                  rounds: int = 4, iters: int = 10, ur_sigma: np.ndarray | None = None) -> PoseResult:
    """Motion-only BA with the points fixed (ORB-SLAM2 Optimizer::PoseOptimization), vectorised.

    Each round: Gauss-Newton (Huber kernel with delta^2 = chi2 threshold, dropped in the last two
    rounds) on the current inliers, then every observation is re-classified by its chi^2 against
    the 95% threshold of its dof (2 mono, 3 stereo). Left perturbation T <- Exp(dt, dw) T.
    ur_sigma (n,): the uR row's sigma as a multiple of the level sigma (>= 1: the depth is trusted less;
    None = 1, as ORB-SLAM2).
    """
    R = T_cw0[:3, :3].copy()
    t = T_cw0[:3, 3].copy()
    n = len(Xw)
    if n < 3:
        return PoseResult(T_cw0.copy(), np.zeros(n, bool), 0)
    gn = _PoseGN(K, Xw, uv, ur, inv_sigma2, chi2_mono, chi2_stereo, ur_sigma)
    inlier = np.ones(n, bool)
    at_pose = None  # (Xc, iz) with e, at the current R, t (the classification's projection, reused)
    for rnd in range(rounds):
        R, t = _gauss_newton(gn, R, t, inlier, rnd < 2, iters, at_pose)
        at_pose = gn.project(R, t)
        inlier = (gn.chi2() <= gn.th) & (at_pose[0][2] > 0)
        if np.count_nonzero(inlier) < 10:
            break
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return PoseResult(T, inlier, int(inlier.sum()))


# ----------------------------------------------------------------------------- local BA (GTSAM)


@dataclass
class BAProblem:
    """A local BA snapshot (picklable). poses: (K,4,4) T_wc; fixed (K,) bool; points (P,3) world;
    observations: obs_kf (O,) row in poses, obs_pt (O,) row in points, obs_uv (O,2), obs_ur (O,)
    (NaN = monocular), obs_inv_sigma2 (O,)."""

    K: StereoCamera
    poses: np.ndarray
    fixed: np.ndarray
    points: np.ndarray
    obs_kf: np.ndarray
    obs_pt: np.ndarray
    obs_uv: np.ndarray
    obs_ur: np.ndarray
    obs_inv_sigma2: np.ndarray
    chi2_mono: float = 5.991
    chi2_stereo: float = 7.815
    iterations: int = 10
    depth_sigma: float = 1.0  # sigma of the uR row = depth_sigma x the level sigma (> 1: trust depth less)


@dataclass
class BAResult:
    poses: np.ndarray  # (K,4,4) T_wc
    points: np.ndarray  # (P,3)
    outlier: np.ndarray  # (O,) bool: chi^2 over threshold or behind the camera after the optimisation
    error_before: float
    error_after: float


def _stereo_noise(gtsam, sigma: float, delta: float, depth_sigma: float = 1.0):
    """Huber noise of a (uL, uR, v) observation; the uR row's sigma is depth_sigma x sigma."""
    base = (gtsam.noiseModel.Isotropic.Sigma(3, sigma) if depth_sigma == 1.0 else
            gtsam.noiseModel.Diagonal.Sigmas(np.array([sigma, depth_sigma * sigma, sigma])))
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(delta), base)


def _mono_noise(gtsam, sigma: float, delta: float):
    base = gtsam.noiseModel.Isotropic.Sigma(2, sigma)
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(delta), base)


def gtsam_calibrations(K: StereoCamera):
    """The camera in GTSAM (its one conversion): (Cal3_S2Stereo with baseline b = bf/fx, Cal3_S2), no skew."""
    import gtsam

    return (gtsam.Cal3_S2Stereo(K.fx, K.fy, 0.0, K.cx, K.cy, K.bf / K.fx),
            gtsam.Cal3_S2(K.fx, K.fy, 0.0, K.cx, K.cy))


def stereo_factor(K: StereoCamera, uv, ur: float, level_sigma: float, pose_key: int, point_key: int,
                  delta: float | None = None):
    """GenericStereoFactor3D of one RGB-D observation (u, v, uR) (Huber when delta is given)."""
    import gtsam

    cal = gtsam_calibrations(K)[0]
    noise = (_stereo_noise(gtsam, level_sigma, delta) if delta else gtsam.noiseModel.Isotropic.Sigma(3, level_sigma))
    return gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(float(uv[0]), float(ur), float(uv[1])), noise,
                                       pose_key, point_key, cal)


def projection_factor(K: StereoCamera, uv, level_sigma: float, pose_key: int, point_key: int,
                      delta: float | None = None):
    """GenericProjectionFactorCal3_S2 of one monocular observation (u, v)."""
    import gtsam

    cal = gtsam_calibrations(K)[1]
    noise = (_mono_noise(gtsam, level_sigma, delta) if delta else gtsam.noiseModel.Isotropic.Sigma(2, level_sigma))
    return gtsam.GenericProjectionFactorCal3_S2(np.asarray(uv, dtype=np.float64).reshape(2), noise, pose_key,
                                                point_key, cal)


def _obs_chi2(p: BAProblem, poses: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    T_cw = np.linalg.inv(poses)
    R = T_cw[p.obs_kf, :3, :3]
    t = T_cw[p.obs_kf, :3, 3]
    Xc = np.einsum("nij,nj->ni", R, points[p.obs_pt]) + t
    uv, ur, z = p.K.project_stereo(Xc, 1e-9)
    st = is_stereo(p.obs_ur)
    e2 = (p.obs_uv[:, 0] - uv[:, 0]) ** 2 + (p.obs_uv[:, 1] - uv[:, 1]) ** 2
    e2 = e2 + np.where(st, (p.obs_ur - ur) ** 2, 0.0) / p.depth_sigma**2
    return e2 * p.obs_inv_sigma2, z


_XK = ord("x") << 56  # gtsam.symbol("x", 0)
_LK = ord("l") << 56  # gtsam.symbol("l", 0)


def local_bundle_adjustment(p: BAProblem) -> BAResult:
    """Levenberg-Marquardt over the free keyframe poses and all points of the problem (fixed poses held
    by tight priors). Two passes as ORB-SLAM2: robust pass, drop chi^2 outliers, refine pass."""
    import gtsam

    X = lambda k: _XK + k  # noqa: E731  (== gtsam.symbol("x", k))
    L = lambda j: _LK + j  # noqa: E731  (== gtsam.symbol("l", j))
    cal_s, cal_m = gtsam_calibrations(p.K)
    sig = 1.0 / np.sqrt(p.obs_inv_sigma2)
    d_s, d_m = float(np.sqrt(p.chi2_stereo)), float(np.sqrt(p.chi2_mono))
    levels = np.unique(np.round(sig, 6))
    noise_s = {s: _stereo_noise(gtsam, float(s), d_s, p.depth_sigma) for s in levels}
    noise_m = {s: _mono_noise(gtsam, float(s), d_m) for s in levels}
    fixed_noise = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
    chi2_0, _ = _obs_chi2(p, p.poses, p.points)
    th = np.where(is_stereo(p.obs_ur), p.chi2_stereo, p.chi2_mono)

    def build(active: np.ndarray):
        g = gtsam.NonlinearFactorGraph()
        kf, pt = (p.obs_kf + _XK).tolist(), (p.obs_pt + _LK).tolist()
        u, v, ur = p.obs_uv[:, 0].tolist(), p.obs_uv[:, 1].tolist(), p.obs_ur.tolist()
        sr = np.round(sig, 6).tolist()
        st = is_stereo(p.obs_ur).tolist()
        for o in np.flatnonzero(active).tolist():
            if st[o]:
                g.add(gtsam.GenericStereoFactor3D(gtsam.StereoPoint2(u[o], ur[o], v[o]), noise_s[sr[o]],
                                                  kf[o], pt[o], cal_s))
            else:
                g.add(gtsam.GenericProjectionFactorCal3_S2(np.array([u[o], v[o]]), noise_m[sr[o]],
                                                           kf[o], pt[o], cal_m))
        for k in np.flatnonzero(p.fixed).tolist():
            g.add(gtsam.PriorFactorPose3(X(k), gtsam.Pose3(p.poses[k]), fixed_noise))
        return g

    vals = gtsam.Values()
    for k in range(len(p.poses)):
        vals.insert(X(k), gtsam.Pose3(p.poses[k]))
    for j in range(len(p.points)):
        vals.insert(L(j), p.points[j])
    # points without any observation would make the system singular: the caller sends only observed ones
    prm = gtsam.LevenbergMarquardtParams()
    prm.setMaxIterations(max(1, p.iterations // 2))
    prm.setRelativeErrorTol(1e-4)
    active = np.ones(len(p.obs_kf), bool)
    g = build(active)
    res = gtsam.LevenbergMarquardtOptimizer(g, vals, prm).optimize()
    poses = np.stack([res.atPose3(X(k)).matrix() for k in range(len(p.poses))])
    points = np.stack([res.atPoint3(L(j)) for j in range(len(p.points))]) if len(p.points) else p.points
    chi2, z = _obs_chi2(p, poses, points)
    active = (chi2 <= th) & (z > 0)
    # a point left without observations keeps its position (its row is unconstrained otherwise)
    seen = np.zeros(len(p.points), bool)
    seen[p.obs_pt[active]] = True
    if active.sum() > 0 and p.iterations > 1:
        g2 = build(active)
        vals2 = gtsam.Values()
        for k in range(len(p.poses)):
            vals2.insert(X(k), gtsam.Pose3(poses[k]))
        keep_pts = np.flatnonzero(seen)
        for j in keep_pts.tolist():
            vals2.insert(L(j), points[j])
        res2 = gtsam.LevenbergMarquardtOptimizer(g2, vals2, prm).optimize()
        poses = np.stack([res2.atPose3(X(k)).matrix() for k in range(len(p.poses))])
        points = points.copy()
        for j in keep_pts.tolist():
            points[j] = res2.atPoint3(L(j))
    chi2, z = _obs_chi2(p, poses, points)
    outlier = (chi2 > th) | (z <= 0)
    return BAResult(poses, points, outlier, float(np.minimum(chi2_0, th).sum()), float(np.minimum(chi2, th).sum()))
