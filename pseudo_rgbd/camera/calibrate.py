"""Camera calibration from a chessboard video or image folder (OpenCV): corners in every frame where the whole
board is found, views chosen for coverage of the image and of board poses, cv2.calibrateCamera, the reprojection
error per view. The result is the plain YAML that ``--calib`` reads.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import SequenceError
from .camera import Camera

MAX_VIEWS = 30  # views given to calibrateCamera (its cost grows with them; more add little)
MIN_VIEWS = 6  # fewer detections than this cannot constrain the intrinsics and distortion


@dataclass
class Calibration:
    """The camera, the RMS reprojection error (px) over the used views, per-view RMS errors, which frames were
    used (source indices) and how many frames showed the board."""

    camera: Camera
    rms: float
    view_errors: list[float] = field(default_factory=list)
    used: list[int] = field(default_factory=list)
    detected: int = 0
    frames: int = 0


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N,2) float32 of a chessboard with ``board`` = (columns, rows) inner corners, or
    None when the whole board is not visible."""
    import cv2

    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    ok, c = cv2.findChessboardCorners(gray, board, flags=flags)
    if not ok:
        return None
    c = cv2.cornerSubPix(gray, c, (5, 5), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 40, 1e-3))
    return c.reshape(-1, 2)


def _view_features(corners: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Where the board is (centre, normalised), how large, and how skewed (perspective): a view's descriptor."""
    w, h = size
    lo, hi = corners.min(0), corners.max(0)
    area = (hi - lo).prod() / (w * h)
    d = np.linalg.norm(corners[1:] - corners[:-1], axis=1)
    skew = np.std(d) / max(np.mean(d), 1e-9)
    return np.array([corners[:, 0].mean() / w, corners[:, 1].mean() / h, np.sqrt(area), 2.0 * skew])


def select_views(features: np.ndarray, n: int) -> list[int]:
    """Farthest-point selection of n views over their descriptors (spread over the image and board poses)."""
    if len(features) <= n:
        return list(range(len(features)))
    chosen = [int(np.argmax(features[:, 2]))]  # start with the largest board
    dist = np.linalg.norm(features - features[chosen[0]], axis=1)
    while len(chosen) < n:
        k = int(np.argmax(dist))
        chosen.append(k)
        dist = np.minimum(dist, np.linalg.norm(features - features[k], axis=1))
    return sorted(chosen)


def calibrate(frames, board: tuple[int, int], square: float, max_views: int = MAX_VIEWS, every: int = 1,
              progress: bool = True) -> Calibration:
    """Calibrate from an iterable of (source index, image (H,W,3) RGB or (H,W) gray uint8); every ``every``-th
    frame is searched for the board (``square``: its square size in metres). Raises SequenceError when the board
    is found in fewer than MIN_VIEWS frames."""
    import cv2

    obj = np.zeros((board[0] * board[1], 3), np.float32)
    obj[:, :2] = np.mgrid[0:board[0], 0:board[1]].T.reshape(-1, 2) * float(square)
    corners, idx, size, n = [], [], None, 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(unit="frame", desc="calibrate", dynamic_ncols=True)
    try:
        for k, (index, image) in enumerate(frames):
            n += 1
            if bar is not None:
                bar.update(1)
            if k % every:
                continue
            gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
            size = (gray.shape[1], gray.shape[0])
            c = find_corners(gray, board)
            if c is not None:
                corners.append(c)
                idx.append(int(index))
                if bar is not None:
                    bar.set_postfix(boards=len(corners))
    finally:
        if bar is not None:
            bar.close()
    if len(corners) < MIN_VIEWS:
        raise SequenceError(f"the {board[0]}x{board[1]} chessboard (inner corners) was found in {len(corners)} of "
                            f"{n} frames; calibration needs at least {MIN_VIEWS} (check --board: inner corners, "
                            "columns x rows)")
    feats = np.stack([_view_features(c, size) for c in corners])
    sel = select_views(feats, max_views)
    objp = [obj] * len(sel)
    imgp = [corners[i].reshape(-1, 1, 2) for i in sel]
    flags = cv2.CALIB_FIX_K3  # k1, k2, p1, p2: what ORB-SLAM and most pinhole cameras need; k3 over-fits
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(objp, imgp, size, None, None, flags=flags)
    errs = []
    for o, p, r, t in zip(objp, imgp, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, K, dist)
        errs.append(float(np.sqrt(np.mean(np.sum((proj - p) ** 2, axis=2)))))
    d = tuple(float(x) for x in np.asarray(dist).ravel()[:5])
    cam = Camera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), size[0], size[1], d)
    return Calibration(cam, float(rms), errs, [idx[i] for i in sel], len(corners), n)


def calibration_yaml(cal: Calibration, board: tuple[int, int], square: float) -> str:
    """The plain YAML ``--calib`` reads (fx, fy, cx, cy, width, height, distortion), with how it was made."""
    c = cal.camera
    return (f"# pseudo-rgbd calibrate: {board[0]}x{board[1]} inner corners, {square} m squares; {len(cal.used)} of "
            f"{cal.detected} views with the board ({cal.frames} frames); RMS reprojection error {cal.rms:.3f} px\n"
            f"fx: {c.fx!r}\nfy: {c.fy!r}\ncx: {c.cx!r}\ncy: {c.cy!r}\nwidth: {c.width}\nheight: {c.height}\n"
            f"distortion: [{', '.join(repr(x) for x in c.dist)}]  # k1 k2 p1 p2 k3 (OpenCV)\n")
