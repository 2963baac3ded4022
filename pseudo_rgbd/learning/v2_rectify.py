"""SC-DepthV2 weak rectification pre-processing (thesis §4.4.1): rotation-free training pairs.

Pipeline per candidate pair (a, b):
  1. key frames every ``m`` frames of the (selected) sequence; each key frame a is paired with its next ``k``
     frames b = a + s, a + 2s, ..., a + k*s (s = ``pair_stride`` frames; 1 = the next k video frames);
  2. SIFT features (cv2.SIFT_create) matched with Lowe's ratio test (GMS filtering is skipped: it lives in
     opencv-contrib ``cv2.xfeatures2d.matchGMS``, absent from opencv-python-headless; used when present);
  3. five-point essential matrix in RANSAC (cv2.findEssentialMat) and cv2.recoverPose -> R_ba, the rotation
     of T_b<-a (X_b = R_ba X_a + t);
  4. r = log(R_ba); virtual cameras a' = exp(r/2) a and b' = exp(-r/2) b share one orientation
     (exp(-r/2) R_ba exp(-r/2)^T = I); images are warped with H_a = K exp(r/2) K^-1 and
     H_b = K exp(-r/2) K^-1 (eq. 4.5) onto the common plane;
  5. crop the largest axis-aligned rectangle inside both warped valid masks; the crop's K has
     cx - x0, cy - y0 (same for both images);
  6. drop pairs with too few matches/inliers, a too small crop or a distorted aspect ratio.
Images with lens distortion are undistorted first (same K).

Output folder: ``pairs/NNNNNN_a.png``, ``pairs/NNNNNN_b.png`` and ``pairs.json`` (K, size, source frame
indices, rectifying rotations, crop, match counts per pair; see ``write_pairs``/``read_pairs``).

``residual_rotation_deg(pairs, gt_poses)`` measures the ground-truth relative rotation of each pair before
(R_ba) and after (R_b R_ba R_a^T) rectification.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import ConfigError, SequenceError
from ..geometry.transforms import so3_exp, so3_log
from ..io.frame import to_gray

PAIRS_JSON = "pairs.json"
PAIRS_DIR = "pairs"


@dataclass
class RectifyConfig:
    """Weak-rectification settings (thesis §4.4; CLI ``pseudo-rgbd rectify``, configs/rectify/default.yaml)."""

    m: int = 10  # key frame every m frames (thesis: 10 at 30 Hz)
    k: int = 10  # pair each key frame with its next k partner frames (thesis: 10)
    pair_stride: int = 1  # partner frames are a+s, ..., a+k*s (1: next k video frames; m: next k key frames)
    sift_features: int = 2000  # SIFT keypoints per image (0 = unlimited)
    ratio: float = 0.8  # Lowe ratio test threshold on the 2 nearest SIFT descriptors
    use_gms: bool = True  # GMS filter after the ratio test where cv2.xfeatures2d.matchGMS exists
    estimator: str = "magsac"  # five-point RANSAC variant: magsac (cv2.USAC_MAGSAC, MAGSAC++) | ransac (cv2.RANSAC)
    ransac_threshold_px: float = 1.0  # RANSAC inlier threshold of the essential matrix (pixels)
    ransac_prob: float = 0.999  # RANSAC confidence
    min_matches: int = 60  # drop the pair if fewer ratio-test matches
    min_inliers: int = 40  # drop the pair if fewer essential-matrix (RANSAC) inliers
    max_rotation_deg: float = 30.0  # drop the pair if the estimated relative rotation is larger (failed estimate)
    min_crop_area: float = 0.5  # drop the pair if the common crop covers less than this fraction of the image
    max_aspect_change: float = 1.5  # drop if crop aspect / image aspect is outside [1/x, x]

    @classmethod
    def from_dict(cls, d: dict | None, source: str = "rectify config") -> "RectifyConfig":
        d = dict(d or {})
        names = {f.name: f for f in fields(cls)}
        cfg = cls()
        for key, val in d.items():
            if key not in names:
                raise ConfigError(f"{source}: unknown key '{key}' (known: {', '.join(names)})")
            cur = getattr(cfg, key)
            try:
                if isinstance(cur, bool):
                    if not isinstance(val, bool):
                        raise TypeError
                elif isinstance(cur, int):
                    if isinstance(val, bool) or not float(val).is_integer():
                        raise TypeError
                    val = int(val)
                elif isinstance(cur, float):
                    if isinstance(val, bool):
                        raise TypeError
                    val = float(val)
            except (TypeError, ValueError):
                raise ConfigError(f"{source}: key '{key}' = {val!r}: expected {type(cur).__name__}") from None
            setattr(cfg, key, val)
        cfg.validate(source)
        return cfg

    def validate(self, source: str = "rectify config") -> None:
        for name in ("m", "k", "pair_stride"):
            if getattr(self, name) < 1:
                raise ConfigError(f"{source}: key '{name}' = {getattr(self, name)}: expected an integer >= 1")
        if not (0 < self.ratio <= 1):
            raise ConfigError(f"{source}: key 'ratio' = {self.ratio}: expected 0 < ratio <= 1")
        if self.estimator not in ESTIMATORS:
            raise ConfigError(f"{source}: key 'estimator' = {self.estimator!r}: expected one of {ESTIMATORS}")
        if not (0 < self.min_crop_area <= 1):
            raise ConfigError(f"{source}: key 'min_crop_area' = {self.min_crop_area}: expected a fraction in (0, 1]")


@dataclass
class PairRecord:
    """One weakly rectified pair.  Rotations: R_a, R_b rotate cameras a, b into the common orientation
    (X_a' = R_a X_a); rotvec_ba = log of the estimated R_ba (T_b<-a); K = intrinsics of the cropped images."""

    pair_id: int
    index_a: int
    index_b: int
    rotvec_ba: list
    R_a: list
    R_b: list
    K: list
    width: int
    height: int
    crop: list  # [x0, y0, w, h] in the warped (full-size) image
    n_matches: int
    n_inliers: int
    file_a: str = ""
    file_b: str = ""

    @property
    def rotation_deg(self) -> float:
        return math.degrees(float(np.linalg.norm(self.rotvec_ba)))


@dataclass
class RectifyResult:
    """All kept pairs, candidate count and the number of dropped pairs per reason."""

    pairs: list
    candidates: int
    dropped: dict = field(default_factory=dict)
    gms_used: bool = False


# ----------------------------------------------------------------------------- two-view geometry
def gms_available() -> bool:
    """True when opencv-contrib's GMS matcher filter (cv2.xfeatures2d.matchGMS) is importable."""
    import cv2

    return hasattr(cv2, "xfeatures2d") and hasattr(cv2.xfeatures2d, "matchGMS")


def sift_features(img: np.ndarray, n_features: int = 2000):
    """(keypoints, descriptors) of an RGB or gray uint8 image."""
    import cv2

    sift = cv2.SIFT_create(nfeatures=int(n_features))
    return sift.detectAndCompute(to_gray(img), None)


def match_features(feat_a, feat_b, ratio: float = 0.8, use_gms: bool = True,
                   size_a: tuple[int, int] | None = None, size_b: tuple[int, int] | None = None):
    """Ratio-test SIFT matches (GMS-filtered when available) -> (pts_a (N,2), pts_b (N,2)) float64."""
    import cv2

    kp_a, des_a = feat_a
    kp_b, des_b = feat_b
    if des_a is None or des_b is None or len(kp_a) < 2 or len(kp_b) < 2:
        return np.zeros((0, 2)), np.zeros((0, 2))
    knn = cv2.BFMatcher(cv2.NORM_L2).knnMatch(des_a, des_b, k=2)
    good = [p[0] for p in knn if len(p) == 2 and p[0].distance < ratio * p[1].distance]
    if use_gms and gms_available() and size_a is not None and size_b is not None and good:
        good = list(cv2.xfeatures2d.matchGMS(size_a, size_b, kp_a, kp_b, good, withRotation=False,
                                             withScale=False, thresholdFactor=6.0))
    pa = np.array([kp_a[g.queryIdx].pt for g in good], dtype=np.float64).reshape(-1, 2)
    pb = np.array([kp_b[g.trainIdx].pt for g in good], dtype=np.float64).reshape(-1, 2)
    return pa, pb


ESTIMATORS = ("magsac", "ransac")


def estimate_relative_pose(pts_a: np.ndarray, pts_b: np.ndarray, K: np.ndarray, threshold_px: float = 1.0,
                           prob: float = 0.999, estimator: str = "magsac"):
    """Five-point essential matrix in a RANSAC framework + cheirality -> (R_ba, t_ba unit (3,), n_inliers) or None.

    X_b = R_ba X_a + t_ba (t up to scale), pixel coordinates with intrinsics K (no distortion); n_inliers =
    essential-matrix inliers.  estimator: ``magsac`` (cv2.USAC_MAGSAC, MAGSAC++ scoring with local
    optimisation) or ``ransac`` (cv2.RANSAC, plain); the other estimators are tried in turn if OpenCV's
    five-point solver asserts on a degenerate minimal sample (OpenCV 5 solvePoly).
    """
    import cv2

    if estimator not in ESTIMATORS:
        raise ConfigError(f"rectify config: key 'estimator' = {estimator!r}: expected one of {ESTIMATORS}")
    if len(pts_a) < 5:
        return None
    methods = {"magsac": cv2.USAC_MAGSAC, "ransac": cv2.RANSAC}
    order = [methods[estimator]] + [m for k, m in methods.items() if k != estimator] + [cv2.LMEDS]
    E = mask = None
    for method in order:
        try:
            E, mask = cv2.findEssentialMat(pts_a, pts_b, K, method=method, prob=prob, threshold=threshold_px)
        except cv2.error:
            E = mask = None
        if E is not None:
            break
    if E is None or mask is None:
        return None
    if E.shape != (3, 3):
        if E.shape[0] > 3 and E.shape[0] % 3 == 0 and E.shape[1] == 3:
            E = E[:3]  # several solutions: take the first
        else:
            return None
    n_inl = int(np.count_nonzero(mask))
    try:
        n, R, t, _ = cv2.recoverPose(E, pts_a, pts_b, K, mask=mask.copy())
    except cv2.error:
        return None
    if n <= 0:
        return None
    return np.asarray(R, np.float64), np.asarray(t, np.float64).reshape(3), n_inl


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """Closest rotation matrix (SVD) of a nearly orthonormal 3x3 matrix."""
    U, _, Vt = np.linalg.svd(np.asarray(R, np.float64))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_angle_deg(R: np.ndarray) -> float:
    """Rotation angle (degrees) of R projected onto SO(3), via atan2 (accurate for small angles).

    arccos((tr R - 1)/2) is not: ground-truth poses stored with ~1e-4 orthonormality error (7-Scenes) give
    ~1 degree of spurious angle between consecutive frames with it.
    """
    R = nearest_rotation(R)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return math.degrees(math.atan2(np.linalg.norm(v) / 2, (np.trace(R) - 1) / 2))


def rectifying_rotations(R_ba: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_a, R_b) = (exp(r/2), exp(-r/2)) with r = log(R_ba): rotated cameras share one orientation."""
    r = so3_log(R_ba)
    return so3_exp(r / 2), so3_exp(-r / 2)


def largest_rectangle(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Largest axis-aligned rectangle (x0, y0, w, h) of True pixels, assuming each row's True pixels form
    one interval inside which the rectangle must lie (exact for convex masks such as intersections of
    warped image rectangles; otherwise the longest run of each row is used).  (0,0,0,0) when empty."""
    m = np.asarray(mask, bool)
    H, W = m.shape
    lo = np.full(H, W, np.int64)
    hi = np.full(H, -1, np.int64)  # inclusive
    for y in np.nonzero(m.any(1))[0]:
        row = m[y]
        d = np.diff(np.concatenate([[0], row.astype(np.int8), [0]]))
        starts, ends = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
        j = int(np.argmax(ends - starts))
        lo[y], hi[y] = starts[j], ends[j] - 1
    best = (0, 0, 0, 0)
    best_area = 0
    for y0 in range(H):
        if hi[y0] < lo[y0]:
            continue
        L = np.maximum.accumulate(lo[y0:])
        R = np.minimum.accumulate(hi[y0:])
        widths = R - L + 1
        # rows after an empty row cannot be included: widths become <= 0 and stay so
        heights = np.arange(1, H - y0 + 1)
        area = np.where(widths > 0, widths * heights, 0)
        j = int(np.argmax(area))
        if area[j] > best_area:
            best_area = int(area[j])
            best = (int(L[j]), int(y0), int(widths[j]), int(j + 1))
    return best


def rectify_pair(img_a: np.ndarray, img_b: np.ndarray, K: np.ndarray, R_a: np.ndarray, R_b: np.ndarray):
    """Warp both images onto the common plane and crop their common valid rectangle.

    Returns (rect_a, rect_b, K_crop (3,3), crop (x0, y0, w, h)); rect_* are (h,w[,3]) uint8 crops.
    """
    import cv2

    h, w = img_a.shape[:2]
    Kinv = np.linalg.inv(K)
    H_a = K @ R_a @ Kinv
    H_b = K @ R_b @ Kinv
    warp_a = cv2.warpPerspective(img_a, H_a, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    warp_b = cv2.warpPerspective(img_b, H_b, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    ones = np.ones((h, w), np.float32)
    va = cv2.warpPerspective(ones, H_a, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    vb = cv2.warpPerspective(ones, H_b, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    valid = (va > 0.999) & (vb > 0.999)  # excludes pixels blended with the zero border
    x0, y0, cw, ch = largest_rectangle(valid)
    Kc = K.copy()
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    return warp_a[y0:y0 + ch, x0:x0 + cw], warp_b[y0:y0 + ch, x0:x0 + cw], Kc, (x0, y0, cw, ch)


# ----------------------------------------------------------------------------- sequences
def candidate_pairs(n: int, cfg: RectifyConfig) -> list[tuple[int, int]]:
    """Positions (p_a, p_b) in a sequence of n frames: key frames every m, each with its next k partners."""
    out = []
    for pa in range(0, n, cfg.m):
        for j in range(1, cfg.k + 1):
            pb = pa + j * cfg.pair_stride
            if pb < n:
                out.append((pa, pb))
    return out


def _undistorter(camera: Camera, size: tuple[int, int]):
    """(camera at the image size, function img -> undistorted img)."""
    import cv2

    cam = camera if (camera.width, camera.height) == size else camera.scaled(*size)
    if not cam.has_distortion:
        return cam, (lambda im: im)
    mx, my = cam.undistort_maps()
    return cam.undistorted(), (lambda im: cv2.remap(im, mx, my, cv2.INTER_LINEAR))


def weak_rectify_sequence(seq, cfg: RectifyConfig | None = None, out_dir: str | Path | None = None,
                          progress: bool = True) -> RectifyResult:
    """Weakly rectify the candidate pairs of a Sequence (``pseudo_rgbd.io.sequences.open_sequence``).

    Writes the kept pairs under ``out_dir`` (pairs/ + pairs.json) when given.  Needs ``seq.camera``.
    """
    import cv2
    from tqdm import tqdm

    cfg = cfg or RectifyConfig()
    cfg.validate()
    if seq.camera is None:
        raise SequenceError(f"{getattr(seq, 'path', 'sequence')}: no calibration; pass --calib FILE")
    n = len(seq)
    cands = candidate_pairs(n, cfg)
    use_gms = cfg.use_gms and gms_available()
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        (out / PAIRS_DIR).mkdir(parents=True, exist_ok=True)

    cache: dict[int, tuple] = {}  # position -> (index, undistorted rgb, features)
    state: dict = {}

    def load(p: int):
        if p not in cache:
            fr = seq[p]
            img = fr.image
            size = (img.shape[1], img.shape[0])
            if state.get("size") != size:
                state["size"] = size
                state["cam"], state["undist"] = _undistorter(seq.camera, size)
            img = state["undist"](img)
            cache[p] = (fr.index, img, sift_features(img, cfg.sift_features))
            for q in [q for q in cache if q < p - cfg.k * cfg.pair_stride - 1]:
                del cache[q]
        return cache[p]

    pairs: list[PairRecord] = []
    dropped: dict[str, int] = {}

    def drop(reason: str):
        dropped[reason] = dropped.get(reason, 0) + 1

    it = tqdm(cands, desc="rectify", unit="pair", disable=not progress)
    for pa, pb in it:
        try:
            ia, img_a, fa = load(pa)
            ib, img_b, fb = load(pb)
        except SequenceError:  # an unreadable frame inside the sequence (named by the reader's warning)
            drop("unreadable_frame")
            continue
        K = state["cam"].K
        h, w = img_a.shape[:2]
        pts_a, pts_b = match_features(fa, fb, cfg.ratio, use_gms, (w, h), (w, h))
        if len(pts_a) < cfg.min_matches:
            drop("few_matches")
            continue
        est = estimate_relative_pose(pts_a, pts_b, K, cfg.ransac_threshold_px, cfg.ransac_prob, cfg.estimator)
        if est is None or est[2] < cfg.min_inliers:
            drop("few_inliers")
            continue
        R_ba = est[0]
        if rotation_angle_deg(R_ba) > cfg.max_rotation_deg:
            drop("large_rotation")
            continue
        R_a, R_b = rectifying_rotations(R_ba)
        ra, rb, Kc, crop = rectify_pair(img_a, img_b, K, R_a, R_b)
        x0, y0, cw, ch = crop
        if cw * ch < cfg.min_crop_area * w * h:
            drop("small_crop")
            continue
        aspect = (cw / max(ch, 1)) / (w / h)
        if not (1 / cfg.max_aspect_change <= aspect <= cfg.max_aspect_change):
            drop("aspect")
            continue
        rec = PairRecord(len(pairs), int(ia), int(ib), so3_log(R_ba).tolist(), R_a.tolist(), R_b.tolist(),
                         Kc.tolist(), int(cw), int(ch), [int(x0), int(y0), int(cw), int(ch)],
                         int(len(pts_a)), int(est[2]))
        if out is not None:
            rec.file_a = f"{PAIRS_DIR}/{rec.pair_id:06d}_a.png"
            rec.file_b = f"{PAIRS_DIR}/{rec.pair_id:06d}_b.png"
            cv2.imwrite(str(out / rec.file_a), cv2.cvtColor(ra, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(out / rec.file_b), cv2.cvtColor(rb, cv2.COLOR_RGB2BGR))
        pairs.append(rec)
        if progress:
            it.set_postfix(kept=len(pairs))
    res = RectifyResult(pairs, len(cands), dropped, use_gms)
    if out is not None:
        write_pairs(out, res, cfg, source=str(getattr(seq, "path", "")))
    return res


def write_pairs(out_dir: str | Path, res: RectifyResult, cfg: RectifyConfig, source: str = "",
                extra: dict | None = None) -> Path:
    """Write ``pairs.json`` (format version 1) describing the rectified pairs of ``res``."""
    p = Path(out_dir) / PAIRS_JSON
    doc = {
        "format": "pseudo-rgbd weakly rectified pairs",
        "version": 1,
        "source": source,
        "config": asdict(cfg),
        "gms_used": res.gms_used,
        "candidates": res.candidates,
        "dropped": res.dropped,
        "conventions": "index_a/index_b: source frame indices; R_a, R_b: rotations applied to cameras a, b "
                       "(X' = R X); rotvec_ba: estimated log R_ba of T_b<-a; K: intrinsics of both cropped images",
        "pairs": [asdict(r) for r in res.pairs],
    }
    if extra:
        doc.update(extra)
    p.write_text(json.dumps(doc, indent=1))
    return p


def read_pairs(folder: str | Path) -> list[PairRecord]:
    """Pairs of a folder written by ``weak_rectify_sequence`` (file paths relative to the folder)."""
    p = Path(folder) / PAIRS_JSON
    if not p.is_file():
        raise SequenceError(f"{p}: not found (expected a folder written by 'pseudo-rgbd rectify')")
    try:
        doc = json.loads(p.read_text())
        return [PairRecord(**d) for d in doc["pairs"]]
    except (json.JSONDecodeError, KeyError, TypeError) as e:
        raise SequenceError(f"{p}: field 'pairs': expected a list of pair records ({e})") from None


def load_rectified_pair(folder: str | Path, rec: PairRecord) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb_a uint8 (h,w,3), rgb_b, K (3,3)) of one pair of a folder written by ``weak_rectify_sequence``."""
    import cv2

    out = []
    for name in (rec.file_a, rec.file_b):
        img = cv2.imread(str(Path(folder) / name), cv2.IMREAD_COLOR)
        if img is None:
            raise SequenceError(f"{Path(folder) / name}: unreadable rectified image (listed in {PAIRS_JSON})")
        out.append(cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
    return out[0], out[1], np.asarray(rec.K, np.float64)


# ----------------------------------------------------------------------------- evaluation
def _pose_lookup(gt_poses):
    if isinstance(gt_poses, dict):
        return lambda i: gt_poses.get(i)
    arr = np.asarray(gt_poses)
    return lambda i: arr[i] if 0 <= i < len(arr) else None


def gt_pair_rotations(pair, T_wa: np.ndarray, T_wb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R_ba, R_b'a'): the ground-truth relative rotation of a pair (T_wc poses of its frames a, b) before and
    after its rectifying rotations (R_b'a' = R_b R_ba R_a^T).  pair: a PairRecord or a dict with R_a, R_b."""
    d = pair if isinstance(pair, dict) else asdict(pair)
    R_ba = np.asarray(T_wb)[:3, :3].T @ np.asarray(T_wa)[:3, :3]
    return R_ba, np.asarray(d["R_b"]) @ R_ba @ np.asarray(d["R_a"]).T


def residual_rotation_deg(pairs, gt_poses) -> tuple[np.ndarray, np.ndarray]:
    """Ground-truth relative rotation angle (degrees) of each pair before and after rectification.

    pairs: PairRecords (or dicts with index_a, index_b, R_a, R_b); gt_poses: {source index: T_wc 4x4} or an
    array indexed by source frame index.  before = angle(R_ba), R_ba = R_wb^T R_wa; after =
    angle(R_b R_ba R_a^T) (``rotation_angle_deg``: ground truth projected onto SO(3)).  Pairs without a ground-truth pose (or non-finite) are skipped.
    """
    get = _pose_lookup(gt_poses)
    before, after = [], []
    for p in pairs:
        d = p if isinstance(p, dict) else asdict(p)
        Ta, Tb = get(int(d["index_a"])), get(int(d["index_b"]))
        if Ta is None or Tb is None or not (np.all(np.isfinite(Ta)) and np.all(np.isfinite(Tb))):
            continue
        R_ba, R_rect = gt_pair_rotations(d, Ta, Tb)
        before.append(rotation_angle_deg(R_ba))
        after.append(rotation_angle_deg(R_rect))
    return np.asarray(before), np.asarray(after)


def residual_summary(before: np.ndarray, after: np.ndarray) -> dict:
    """Mean/median before/after (deg) and the relative reduction of the mean and median."""
    if len(before) == 0:
        return {"pairs": 0}
    mb, ma = float(np.mean(before)), float(np.mean(after))
    db, da = float(np.median(before)), float(np.median(after))
    return {
        "pairs": int(len(before)),
        "before_mean_deg": mb, "after_mean_deg": ma,
        "before_median_deg": db, "after_median_deg": da,
        "reduction_mean": 1 - ma / mb if mb > 0 else 0.0,
        "reduction_median": 1 - da / db if db > 0 else 0.0,
    }
