"""Geometric verification of a loop candidate: ORB matches -> 3D-3D RANSAC (SE(3), scale fixed, as
ORB-SLAM2 for RGB-D) -> guided search by projection -> refit on all inliers -> minimum inlier count.
When the 3D-3D RANSAC finds too few inliers (learned depth whose errors between two distant views
exceed its pixel / depth tolerance), an optional depth-free fallback classifies the matches by an
essential-matrix RANSAC and takes the pose from a two-view bundle adjustment where the depths
only set the scale.

Everything works on plain arrays (``KeyframeFeatures``): descriptors (N,32) uint8, undistorted
keypoints (N,2) px, camera-frame 3D points (N,3) (NaN where there is no depth), optional direct-index
node per keypoint (BoW-guided matching). Transforms are 4x4 with ``dst = T @ src``: the result
``T_cand_cur`` maps points of the current camera into the candidate camera, so the corrected pose
of the current keyframe is ``T_wc_cand @ T_cand_cur``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ...camera.camera import Camera, StereoCamera
from ...features import hamming, match_bruteforce, unique_best
from ...geometry.transforms import inv_T, make_T, umeyama


@dataclass
class KeyframeFeatures:
    """Features of one (key)frame. Xc: camera-frame points (metres / map units), NaN = none."""

    desc: np.ndarray
    uv: np.ndarray
    Xc: np.ndarray
    nodes: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.desc)

    @staticmethod
    def from_depth(desc: np.ndarray, uv: np.ndarray, depth: np.ndarray, K: np.ndarray,
                   nodes: np.ndarray | None = None, min_depth: float = 1e-6) -> "KeyframeFeatures":
        """Back-project keypoints with their z-depth (N,) (<= min_depth or non-finite = none)."""
        uv = np.asarray(uv, np.float64)
        z = np.asarray(depth, np.float64)
        ok = np.isfinite(z) & (z > min_depth)
        Xc = np.full((len(uv), 3), np.nan)
        Xc[ok] = Camera.from_K(K).unproject(uv[ok], z[ok])
        return KeyframeFeatures(np.ascontiguousarray(desc, np.uint8), uv, Xc, nodes)


def distinct_count(uv: np.ndarray, cell: float = 3.0) -> int:
    """Number of distinct keypoint positions (cells of ``cell`` px): the same corner detected at
    several pyramid levels counts once as evidence."""
    if len(uv) == 0:
        return 0
    return len(np.unique(np.floor(np.asarray(uv) / cell).astype(np.int64), axis=0))


# ------------------------------------------------------------------------------------------ matching

def match_by_bow(desc_a: np.ndarray, nodes_a: np.ndarray, desc_b: np.ndarray, nodes_b: np.ndarray,
                 ratio: float = 0.75, max_dist: int = 50) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ORB-SLAM2 SearchByBoW: candidates share a direct-index node; best < ratio x second best and
    best <= max_dist (TH_LOW); one a per b. Vectorised over all node pairs. Returns (ia, ib, distance)."""
    z = np.zeros(0, np.int64)
    if len(desc_a) == 0 or len(desc_b) == 0:
        return z, z, z
    ob = np.argsort(nodes_b, kind="stable")
    nb_sorted = nodes_b[ob]
    lo = np.searchsorted(nb_sorted, nodes_a, "left")
    hi = np.searchsorted(nb_sorted, nodes_a, "right")
    cnt = hi - lo
    ia = np.repeat(np.arange(len(desc_a)), cnt)
    if len(ia) == 0:
        return z, z, z
    off = np.arange(len(ia)) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    ib = ob[np.repeat(lo, cnt) + off]
    d = hamming(desc_a[ia], desc_b[ib])
    order = np.lexsort((d, ia))
    ia, ib, d = ia[order], ib[order], d[order]
    first = np.flatnonzero(np.r_[True, ia[1:] != ia[:-1]])
    nxt = first + 1
    has2 = np.zeros(len(first), bool)
    inb = nxt < len(ia)
    has2[inb] = ia[nxt[inb]] == ia[first[inb]]
    d2 = np.where(has2, d[np.minimum(nxt, len(d) - 1)], 1 << 20)
    bd = d[first]
    ok = (bd <= max_dist) & (bd < ratio * d2)
    return unique_best(ia[first][ok], ib[first][ok], bd[ok])


def match_by_projection(T_ab: np.ndarray, Xb: np.ndarray, desc_b: np.ndarray, uv_a: np.ndarray,
                        desc_a: np.ndarray, K: np.ndarray, width: float, height: float, radius: float = 10.0,
                        max_dist: int = 100, free_a: np.ndarray | None = None, za: np.ndarray | None = None,
                        depth_tol: float = 0.2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Guided search: points Xb (camera b frame, NaN = none) projected into a by T_ab; the closest
    descriptor among a's keypoints within ``radius`` px (and, when za (N_a,) depths are given, with a
    depth within depth_tol x the projected depth), distance <= max_dist; one-to-one. Returns (ia, ib, dist)."""
    z = np.zeros(0, np.int64)
    okb = np.isfinite(Xb[:, 0])
    jb = np.flatnonzero(okb)
    if len(jb) == 0 or len(uv_a) == 0:
        return z, z, z
    Xa = Xb[jb] @ T_ab[:3, :3].T + T_ab[:3, 3]
    front = Xa[:, 2] > 1e-6
    jb, Xa = jb[front], Xa[front]
    uv_p, _ = Camera.from_K(K).project(Xa, 1e-6, front=True)  # z > 1e-6: divides by z
    u, v = uv_p[:, 0], uv_p[:, 1]
    inside = (u >= 0) & (u < width) & (v >= 0) & (v < height)
    jb, u, v, zp = jb[inside], u[inside], v[inside], Xa[inside, 2]
    if len(jb) == 0:
        return z, z, z
    du = np.abs(u[:, None] - uv_a[None, :, 0])
    dv = np.abs(v[:, None] - uv_a[None, :, 1])
    near = (du <= radius) & (dv <= radius)
    if free_a is not None:
        near &= free_a[None, :]
    if za is not None:
        zz = za[None, :]
        near &= ~(np.isfinite(zz) & (zz > 0)) | (np.abs(zz - zp[:, None]) <= depth_tol * zp[:, None])
    qi, ka = np.nonzero(near)
    if len(qi) == 0:
        return z, z, z
    d = hamming(desc_b[jb[qi]], desc_a[ka])
    order = np.lexsort((d, qi))
    qi, ka, d = qi[order], ka[order], d[order]
    first = np.flatnonzero(np.r_[True, qi[1:] != qi[:-1]])
    ok = d[first] <= max_dist
    ib_, ia_, d_ = jb[qi[first][ok]], ka[first][ok], d[first][ok]
    # one b per a
    ib2, ia2, d2 = unique_best(ib_, ia_, d_)
    return ia2, ib2, d2


# ------------------------------------------------------------------------------------------ RANSAC
@dataclass
class RansacParams:
    """3D-3D RANSAC settings.

    With pixel observations (uv + K), a pair is an inlier when the transformed point reprojects
    within th_px in *both* images and its depth agrees within th_depth_rel (ORB-SLAM2's Sim3Solver
    tests the reprojection in both images): lateral errors are held to pixels while depth may be
    loose (network depth). Without pixels: |dst - T src| < th_abs + th_rel x range."""

    iterations: int = 500  # hypotheses (3-point minimal sets), evaluated in batches, stopped early at confidence
    th_px: float = 3.0  # reprojection threshold in both images (px; ORB-SLAM2 sqrt(9.21) at level 0)
    th_depth_rel: float = 0.1  # |z_pred - z_obs| <= this x z_obs (pixel mode)
    th_abs: float = 0.03  # 3D mode: absolute part of the tolerance (metres / map units)
    th_rel: float = 0.03  # 3D mode: relative part (fraction of the range)
    confidence: float = 0.999  # stop when P(an all-inlier sample was drawn) reaches this
    refine_rounds: int = 5  # least-squares refit on the inliers, until the inlier set is stable
    min_sample_area: float = 1e-4  # reject near-collinear minimal sets (triangle area, squared map units)
    seed: int = 0


@dataclass
class RigidFit:
    """dst ~= T @ src. inliers: (N,) bool; rmse (3D) over the inliers."""

    T: np.ndarray
    inliers: np.ndarray
    n_inliers: int
    rmse: float


def _kabsch_batch(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotations (H,3,3) and translations (H,3) with B ~= R A + t for point sets (H,m,3)."""
    ma, mb = A.mean(1), B.mean(1)
    H = np.einsum("hni,hnj->hij", B - mb[:, None], A - ma[:, None])
    U, _, Vt = np.linalg.svd(H)
    det = np.sign(np.linalg.det(U @ Vt))
    S = np.broadcast_to(np.eye(3), H.shape).copy()
    S[:, 2, 2] = det
    R = U @ S @ Vt
    t = mb - np.einsum("hij,hj->hi", R, ma)
    return R, t


class _Residual:
    """Normalised squared residuals r (<= 1: inlier) of hypotheses (R (H,3,3), t (H,3)) on all pairs."""

    def __init__(self, src, dst, p: RansacParams, uv_src=None, uv_dst=None, K=None):
        self.src, self.dst, self.p = src, dst, p
        self.pix = uv_src is not None and uv_dst is not None and K is not None and p.th_px > 0
        if self.pix:
            self.uv_src, self.uv_dst, self.cam = uv_src, uv_dst, Camera.from_K(K)
        else:
            rng_ = 0.5 * (np.linalg.norm(src, axis=1) + np.linalg.norm(dst, axis=1))
            self.tol2 = (p.th_abs + p.th_rel * rng_) ** 2

    def _proj_err2(self, X, uv):
        uv_p, z = self.cam.project(X, 1e-9, front=True)
        du = uv_p[..., 0] - uv[:, 0]
        dv = uv_p[..., 1] - uv[:, 1]
        return np.where(z > 1e-9, du * du + dv * dv, np.inf)

    def __call__(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        src, dst, p = self.src, self.dst, self.p
        fwd = np.einsum("hij,nj->hni", R, src) + t[:, None, :]  # src points in dst camera
        if not self.pix:
            return ((fwd - dst[None]) ** 2).sum(-1) / self.tol2[None]
        bwd = np.einsum("hji,hnj->hni", R, dst[None] - t[:, None, :])  # dst points in src camera
        th2 = p.th_px**2
        r = np.maximum(self._proj_err2(fwd, self.uv_dst), self._proj_err2(bwd, self.uv_src)) / th2
        tz = p.th_depth_rel * dst[:, 2]
        rz = ((fwd[..., 2] - dst[:, 2]) / tz) ** 2
        return np.maximum(r, rz)

    def one(self, R: np.ndarray, t: np.ndarray) -> np.ndarray:
        return self(R[None], t[None])[0]


def _refit(res: _Residual, R: np.ndarray, t: np.ndarray, rounds: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares (Umeyama, no scale) refits on the inliers while the inlier set grows / changes."""
    inl = res.one(R, t) <= 1.0
    for _ in range(rounds):
        if inl.sum() < 3:
            break
        R2, t2, _ = umeyama(res.src[inl], res.dst[inl], with_scale=False)
        inl2 = res.one(R2, t2) <= 1.0
        if inl2.sum() < inl.sum():
            break
        R, t = R2, t2
        if np.array_equal(inl2, inl):
            break
        inl = inl2
    return R, t, inl


def _fit_result(res: _Residual, R, t, inl) -> RigidFit:
    e2 = ((res.src[inl] @ R.T + t - res.dst[inl]) ** 2).sum(1)
    return RigidFit(make_T(R, t), inl, int(inl.sum()), float(np.sqrt(e2.mean())) if len(e2) else np.inf)


def ransac_rigid(src: np.ndarray, dst: np.ndarray, params: RansacParams | None = None,
                 uv_src: np.ndarray | None = None, uv_dst: np.ndarray | None = None,
                 K: np.ndarray | None = None) -> RigidFit | None:
    """Robust SE(3) (no scale) with dst ~= T src from (N,3) camera-frame correspondences: vectorised
    3-point Kabsch hypotheses scored by MSAC, then least-squares (Umeyama) refits on the inliers.

    With uv_src/uv_dst (N,2) pixels and K the inlier test is the reprojection in both images plus a
    relative depth check, else a 3D distance. None if N < 3 or no valid sample."""
    p = params or RansacParams()
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    n = len(src)
    if n < 3:
        return None
    res = _Residual(src, dst, p, uv_src, uv_dst, K)
    rng = np.random.default_rng(p.seed)
    best_cost, best = np.inf, None
    batch = 128
    done = 0
    while done < p.iterations:
        h = min(batch, p.iterations - done)
        idx = _sample3(rng, h, n)
        A, B = src[idx], dst[idx]
        area = np.linalg.norm(np.cross(A[:, 1] - A[:, 0], A[:, 2] - A[:, 0]), axis=1)
        good = area > p.min_sample_area
        if good.any():
            R, t = _kabsch_batch(A[good], B[good])
            cost = np.minimum(res(R, t), 1.0).sum(1)
            j = int(np.argmin(cost))
            if cost[j] < best_cost:
                best_cost, best = cost[j], (R[j], t[j])
        done += h
        if best is not None:
            w = float((res.one(*best) <= 1.0).mean())
            if w >= 1.0 or (w > 0 and done >= np.log(1 - p.confidence) / np.log(1 - w**3)):
                break
    if best is None:
        return None
    R, t, inl = _refit(res, best[0], best[1], p.refine_rounds)
    return _fit_result(res, R, t, inl)


def _sample3(rng: np.random.Generator, h: int, n: int) -> np.ndarray:
    """h triples of distinct indices in [0, n)."""
    a = rng.integers(0, n, h)
    b = rng.integers(0, n - 1, h)
    b = b + (b >= a)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    c = rng.integers(0, n - 2, h)
    c = c + (c >= lo)
    c = c + (c >= hi)
    return np.stack([a, b, c], 1)


# ------------------------------------------------------------------------------------------ loop check
@dataclass
class VerifyParams:
    """Loop verification thresholds (ORB-SLAM2 LoopClosing::ComputeSim3, RGB-D: scale fixed)."""

    matcher: str = "bruteforce"  # "bruteforce" (BFMatcher + ratio; more true loops on 7-Scenes) or "bow" (SearchByBoW)
    bow_ratio: float = 0.75  # SearchByBoW ratio for loop detection (ORB-SLAM2 0.75)
    bow_max_dist: int = 50  # TH_LOW
    bf_ratio: float = 0.8  # brute-force Lowe ratio
    bf_max_dist: int = 80  # brute-force matches farther than this Hamming distance are dropped
    min_matches: int = 20  # matches with 3D on both sides needed to try RANSAC (ORB-SLAM2: 20)
    min_ransac_inliers: int = 20  # RANSAC inliers before the guided search (Sim3Solver minInliers 20)
    guided_radius: float = 10.0  # px window of the guided search by projection (ORB-SLAM2 SearchByProjection 10)
    guided_max_dist: int = 100  # TH_HIGH
    min_inliers: int = 50  # inliers (distinct positions) after guided search and refit (ORB-SLAM2: 40; 50 rejects
    #                        most repeated-structure aliases on 7-Scenes, see tools/eval_place_recognition.py)
    distinct_cell: float = 3.0  # px: inliers at the same position (multi-level duplicates) count once
    refine: str = "pnp"  # final T: "pnp" = the current keypoints reprojected from the candidate's points
    #                      (robust Gauss-Newton; the current depth is not used), "twoview" = the two-view BA
    #                      of refine_two_view (pixels of both images, depth at epipolar_depth_sigma), "3d" = the
    #                      3D-3D refit only
    epipolar_fallback: bool = True  # after a failed 3D-3D RANSAC: essential-matrix inliers, two-view BA pose
    epipolar_th_px: float = 1.0  # essential-matrix RANSAC threshold (px, distance to the epipolar line)
    epipolar_depth_sigma: float = 0.15  # relative depth error assumed by the fallback's two-view BA
    ransac: RansacParams = field(default_factory=RansacParams)


@dataclass
class VerifyResult:
    """ok: passed. T_cand_cur: X_cand = T X_cur. idx_cur/idx_cand: inlier correspondences.
    n_matches: descriptor matches with 3D on both sides; n_ransac: RANSAC inliers; n_inliers: final
    inliers at distinct keypoint positions."""

    ok: bool
    T_cand_cur: np.ndarray | None
    n_matches: int
    n_ransac: int
    n_inliers: int
    idx_cur: np.ndarray
    idx_cand: np.ndarray
    rmse: float = float("nan")
    stage: str = ""


def match_features(a: KeyframeFeatures, b: KeyframeFeatures, params: VerifyParams
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Descriptor matches a -> b by the configured matcher (BoW-guided needs nodes on both)."""
    if params.matcher == "bow" and a.nodes is not None and b.nodes is not None:
        return match_by_bow(a.desc, a.nodes, b.desc, b.nodes, params.bow_ratio, params.bow_max_dist)
    return match_bruteforce(a.desc, b.desc, params.bf_ratio, params.bf_max_dist)


def refine_by_reprojection(T_cand_cur: np.ndarray, X_cand: np.ndarray, uv_cur: np.ndarray, K: np.ndarray,
                           chi2: float = 5.991, min_inliers: int = 10) -> np.ndarray:
    """T_cand_cur refined so that the candidate's camera-frame points X_cand (N,3) reproject onto the
    current keypoints uv_cur (N,2) px (motion-only BA, Huber + chi^2 rejection at 1 px sigma). The
    3D-3D fit weighs depth errors as much as lateral ones; with learned depth (errors ~10 %) the
    reprojection pins rotation and lateral translation much better. Returns the input when fewer than
    min_inliers survive."""
    from ..optimizer import optimize_pose

    intr = StereoCamera(Camera.from_K(K), 0.0)
    n = len(X_cand)
    r = optimize_pose(intr, inv_T(T_cand_cur), X_cand, uv_cur, np.full(n, np.nan), np.ones(n), chi2, chi2)
    if int(r.inlier.sum()) < min_inliers:
        return T_cand_cur
    return inv_T(r.T_cw)


def guided_search(cur: KeyframeFeatures, cand: KeyframeFeatures, ja: np.ndarray, jb: np.ndarray,
                  T_cand_cur: np.ndarray, K: np.ndarray, image_size: tuple[int, int], params: VerifyParams,
                  depth_test: bool) -> tuple[np.ndarray, np.ndarray]:
    """The pairs ja -> jb plus those of a guided search (ORB-SLAM2 SearchByProjection): the candidate's
    other points projected into the current frame by T_cand_cur, matched to the current keypoints not
    yet paired that have 3D (with depth_test, also within match_by_projection's depth tolerance).
    Returns (cur indices, cand indices)."""
    free_a = np.ones(len(cur), bool)
    free_a[ja] = False
    Xb = cand.Xc.copy()
    Xb[jb] = np.nan
    w, h = image_size
    ga, gb, _ = match_by_projection(inv_T(T_cand_cur), Xb, cand.desc, cur.uv, cur.desc, K, w, h,
                                    params.guided_radius, params.guided_max_dist, free_a,
                                    cur.Xc[:, 2] if depth_test else None)
    ok3 = np.isfinite(cur.Xc[ga, 0])
    return np.r_[ja, ga[ok3]], np.r_[jb, gb[ok3]]


def verify_loop(cur: KeyframeFeatures, cand: KeyframeFeatures, K: np.ndarray, image_size: tuple[int, int],
                params: VerifyParams | None = None) -> VerifyResult:
    """Is ``cand`` the same place as ``cur``? Estimates T_cand_cur from 3D-3D correspondences.

    K: 3x3 intrinsics of both (same camera); image_size: (width, height) for the guided search."""
    p = params or VerifyParams()
    z = np.zeros(0, np.int64)
    ia, ib, _ = match_features(cur, cand, p)
    has3d = np.isfinite(cur.Xc[ia, 0]) & np.isfinite(cand.Xc[ib, 0])
    ia, ib = ia[has3d], ib[has3d]
    if len(ia) < p.min_matches:
        return VerifyResult(False, None, len(ia), 0, 0, z, z, stage="matches")
    fit = ransac_rigid(cur.Xc[ia], cand.Xc[ib], p.ransac, cur.uv[ia], cand.uv[ib], K)
    if fit is None or fit.n_inliers < p.min_ransac_inliers:
        if p.epipolar_fallback:
            return verify_epipolar(cur, cand, ia, ib, K, image_size, p)
        return VerifyResult(False, None, len(ia), 0 if fit is None else fit.n_inliers, 0, z, z, stage="ransac")
    n_ransac = fit.n_inliers
    T = fit.T
    # guided search: candidate points projected into the current frame, keeping the RANSAC inliers
    all_a, all_b = guided_search(cur, cand, ia[fit.inliers], ib[fit.inliers], T, K, image_size, p, depth_test=True)
    res = _Residual(cur.Xc[all_a], cand.Xc[all_b], p.ransac, cur.uv[all_a], cand.uv[all_b], K)
    R, t, inl = _refit(res, T[:3, :3], T[:3, 3], p.ransac.refine_rounds)
    fit2 = _fit_result(res, R, t, inl)
    T, rmse = fit2.T, fit2.rmse
    n_inl = distinct_count(cur.uv[all_a[inl]], p.distinct_cell)
    ok = n_inl >= p.min_inliers
    if ok and p.refine == "pnp":
        T = refine_by_reprojection(T, cand.Xc[all_b[inl]], cur.uv[all_a[inl]], K)
    elif ok and p.refine == "twoview":
        ja, jb = all_a[inl], all_b[inl]
        T, _ = refine_two_view(T, cur.Xc[ja], cand.Xc[jb], cur.uv[ja], cand.uv[jb], K, p.epipolar_depth_sigma)
    return VerifyResult(ok, T, len(ia), n_ransac, n_inl, all_a[inl], all_b[inl], rmse, "ok" if ok else "inliers")


def refine_two_view(T_cand_cur: np.ndarray, X_cur: np.ndarray, X_cand: np.ndarray, uv_cur: np.ndarray,
                    uv_cand: np.ndarray, K: np.ndarray, depth_rel_sigma: float, iterations: int = 10
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Two-view bundle adjustment of matched keypoints: the candidate camera fixed at the origin, the
    current camera's pose and one point per pair free; each point observed in both images by the RGB-D
    residual (u, v, uR) with the uR row's sigma set so that depth counts with a relative error of
    depth_rel_sigma (at the median candidate depth; pixels at 1 px). With learned depth whose error
    between distant views exceeds 10 %, the pixels fix the rotation and translation direction and the
    depths only the scale. X_*: camera-frame points (N,3), uv_*: (N,2) px. Returns (T_cand_cur, inlier
    (N,) bool: neither observation is a chi^2 outlier after the robust pass)."""
    from ..optimizer import BAProblem, local_bundle_adjustment

    n = len(X_cand)
    bf = float(K[0, 0]) * 0.1  # virtual baseline: 0.1 depth units (only bf / depth sigma matters)
    z_med = float(np.median(X_cand[:, 2]))
    intr = StereoCamera(Camera.from_K(K), bf)
    uv = np.r_[uv_cand, uv_cur].astype(np.float64)
    ur = np.r_[uv_cand[:, 0] - bf / X_cand[:, 2], uv_cur[:, 0] - bf / X_cur[:, 2]]
    prob = BAProblem(intr, np.stack([np.eye(4), T_cand_cur]), np.array([True, False]), X_cand.astype(np.float64),
                     np.r_[np.zeros(n, np.int64), np.ones(n, np.int64)], np.r_[np.arange(n), np.arange(n)],
                     uv, ur, np.ones(2 * n), iterations=iterations,
                     depth_sigma=max(bf * depth_rel_sigma / max(z_med, 1e-9), 1e-3))
    res = local_bundle_adjustment(prob)
    return res.poses[1], ~(res.outlier[:n] | res.outlier[n:])


def verify_epipolar(cur: KeyframeFeatures, cand: KeyframeFeatures, ia: np.ndarray, ib: np.ndarray,
                    K: np.ndarray, image_size: tuple[int, int], params: VerifyParams) -> VerifyResult:
    """Depth-free classification, depth-weak pose for the matches ia -> ib (both with 3D), in the
    stages of the 3D-3D path: inliers of an essential-matrix RANSAC (cv2.findEssentialMat with cv2.RANSAC; OpenCV's
    USAC is 10x faster but made the loops of 7-Scenes with a model that never saw it worse: 6 runs each, see
    docs/RESULTS.md; epipolar_th_px) in front of both cameras, at least min_ransac_inliers distinct; T_cand_cur by PnP
    (SQPnP + robust reprojection refinement) of the candidate's points, then the two-view BA
    (refine_two_view); guided search by projection (no depth test: the depths disagree); the two-view
    BA again on all pairs; accepted with at least min_inliers distinct BA inliers. The essential
    matrix's own pose is not used: it is ill-conditioned in near-planar scenes (walls)."""
    p = params
    z = np.zeros(0, np.int64)

    def fail(stage: str, n_epi: int = 0) -> VerifyResult:
        return VerifyResult(False, None, len(ia), n_epi, 0, z, z, stage=stage)

    if len(ia) < max(p.min_ransac_inliers, 5):
        return fail("epipolar")
    uc, uk = np.ascontiguousarray(cur.uv[ia], np.float64), np.ascontiguousarray(cand.uv[ib], np.float64)
    try:  # the five-point solver raises on degenerate samples, e.g. identical pixels (no motion at all)
        E, mask = cv2.findEssentialMat(uc, uk, K, cv2.RANSAC, 0.999, p.epipolar_th_px)
    except cv2.error:
        return fail("epipolar")
    if E is None or E.shape[0] < 3:
        return fail("epipolar")
    _, _, _, mask = cv2.recoverPose(E[:3], uc, uk, K, mask=mask.copy())
    inl = mask.ravel() > 0
    n_epi = int(inl.sum())
    if distinct_count(uc[inl], p.distinct_cell) < p.min_ransac_inliers:
        return fail("epipolar", n_epi)
    ja, jb = ia[inl], ib[inl]
    ok_pnp, rvec, tvec = cv2.solvePnP(cand.Xc[jb], cur.uv[ja], K, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok_pnp:
        return fail("pnp", n_epi)
    T = refine_by_reprojection(inv_T(make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())), cand.Xc[jb], cur.uv[ja], K)
    T, good = refine_two_view(T, cur.Xc[ja], cand.Xc[jb], cur.uv[ja], cand.uv[jb], K, p.epipolar_depth_sigma)
    ja, jb = ja[good], jb[good]
    if distinct_count(cur.uv[ja], p.distinct_cell) < p.min_ransac_inliers:
        return fail("epipolar-ba", n_epi)
    ja, jb = guided_search(cur, cand, ja, jb, T, K, image_size, p, depth_test=False)
    T, good = refine_two_view(T, cur.Xc[ja], cand.Xc[jb], cur.uv[ja], cand.uv[jb], K, p.epipolar_depth_sigma)
    ja, jb = ja[good], jb[good]
    n_inl = distinct_count(cur.uv[ja], p.distinct_cell)
    if n_inl < p.min_inliers:
        return fail("epipolar-inliers", n_epi)
    e = cand.Xc[jb] - (cur.Xc[ja] @ T[:3, :3].T + T[:3, 3])
    rmse = float(np.sqrt((e**2).sum(1).mean()))
    return VerifyResult(True, T, len(ia), n_epi, n_inl, ja, jb, rmse, "ok-epipolar")
