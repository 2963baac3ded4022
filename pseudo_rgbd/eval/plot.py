"""Top-view trajectory plots drawn with OpenCV (PNG), e.g. ground truth vs estimate in the x-z plane."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from ..errors import ConfigError

# BGR colours of the curves, in order: ground truth black, estimate red, then others
COLORS = [(0, 0, 0), (40, 40, 220), (200, 120, 20), (40, 160, 40), (160, 40, 160)]


def _nice_step(span: float, target_ticks: int = 6) -> float:
    """A 1/2/5 x 10^k grid step giving about target_ticks ticks over span."""
    if span <= 0:
        return 1.0
    raw = span / target_ticks
    k = 10 ** np.floor(np.log10(raw))
    for m in (1, 2, 5, 10):
        if raw <= m * k:
            return float(m * k)
    return float(10 * k)


def render_top_view(curves: list[tuple[str, np.ndarray]], title: str = "", size: int = 800,
                    axes: tuple[str, str] = ("x", "z")) -> np.ndarray:
    """Image (size x size, BGR uint8) of 2-D curves [(label, (N,2) points in metres)] with equal axes.

    The first axis goes right, the second up; a metric grid, axis labels, legend and title are drawn.
    """
    img = np.full((size, size, 3), 255, np.uint8)
    pts_all = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for _, p in curves]
    pts_all = [p[np.all(np.isfinite(p), axis=1)] for p in pts_all]
    stacked = np.concatenate([p for p in pts_all if len(p)] or [np.zeros((1, 2))])
    lo, hi = stacked.min(0), stacked.max(0)
    span = float(max(hi[0] - lo[0], hi[1] - lo[1], 1e-6))
    centre = (lo + hi) / 2
    margin_l, margin_r, margin_t, margin_b = 70, 20, 50, 50
    plot_px = size - max(margin_l + margin_r, margin_t + margin_b)
    scale = plot_px / (span * 1.05)
    ox = margin_l + plot_px / 2
    oy = margin_t + plot_px / 2

    def to_px(p: np.ndarray) -> np.ndarray:
        u = ox + (p[:, 0] - centre[0]) * scale
        v = oy - (p[:, 1] - centre[1]) * scale
        return np.stack([u, v], 1)

    # grid and tick labels
    step = _nice_step(span)
    half = plot_px / 2 / scale
    font = cv2.FONT_HERSHEY_SIMPLEX
    for axis in (0, 1):
        start = np.ceil((centre[axis] - half) / step) * step
        for val in np.arange(start, centre[axis] + half + 1e-9, step):
            val = float(np.round(val / step) * step) + 0.0  # no -0 or 1e-17 labels
            if axis == 0:
                u = int(round(ox + (val - centre[0]) * scale))
                cv2.line(img, (u, margin_t), (u, margin_t + plot_px), (225, 225, 225), 1)
                cv2.putText(img, f"{val:g}", (u - 15, margin_t + plot_px + 18), font, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
            else:
                v = int(round(oy - (val - centre[1]) * scale))
                cv2.line(img, (margin_l, v), (margin_l + plot_px, v), (225, 225, 225), 1)
                cv2.putText(img, f"{val:g}", (5, v + 4), font, 0.4, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.rectangle(img, (margin_l, margin_t), (margin_l + plot_px, margin_t + plot_px), (120, 120, 120), 1)
    cv2.putText(img, f"{axes[0]} (m)", (margin_l + plot_px // 2 - 20, size - 12), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{axes[1]} (m)", (5, margin_t - 10), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)

    # curves, start marker, legend
    # the legend's text ends at the plot's right edge, however long the longest label
    text_w = max([cv2.getTextSize(label, font, 0.5, 1)[0][0] for label, _ in curves] or [0])
    x0 = margin_l + plot_px - 10 - text_w - 38
    for k, ((label, _), p) in enumerate(zip(curves, pts_all)):
        color = COLORS[k % len(COLORS)]
        if len(p):
            px = np.round(to_px(p) * 16).astype(np.int32)  # 4 fractional bits
            cv2.polylines(img, [px.reshape(-1, 1, 2)], False, color, 2, cv2.LINE_AA, shift=4)
            cv2.circle(img, tuple(int(c) for c in np.round(to_px(p[:1])[0])), 5, color, -1, cv2.LINE_AA)
        ly = margin_t + 20 + 20 * k
        cv2.line(img, (x0, ly - 4), (x0 + 30, ly - 4), color, 2, cv2.LINE_AA)
        cv2.putText(img, label, (x0 + 38, ly), font, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    if title:
        cv2.putText(img, title, (margin_l, 30), font, 0.6, (0, 0, 0), 1, cv2.LINE_AA)
    return img


IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


def check_image_path(path, flag: str = "--plot") -> Path:
    """The path of a plot to write, as a Path; ConfigError unless it ends in an image suffix OpenCV writes."""
    path = Path(path)
    if path.suffix.lower() not in IMAGE_SUFFIXES:
        raise ConfigError(f"{flag} {path}: expected an image file name ending in {', '.join(IMAGE_SUFFIXES)}")
    return path


def save_top_view(path, curves: list[tuple[str, np.ndarray]], title: str = "", size: int = 800,
                  axes: tuple[str, str] = ("x", "z")) -> Path:
    """Render `curves` (see render_top_view) and write the PNG; returns the path."""
    path = check_image_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img = render_top_view(curves, title, size, axes)
    if not cv2.imwrite(str(path), img):
        raise OSError(f"cannot write plot {path}")
    return path


def plot_trajectories(path, gt_positions: np.ndarray, est_positions: np.ndarray, title: str = "",
                      plane: str = "xz", labels: tuple[str, str] = ("Ground truth", "Estimate"),
                      extra: list[tuple[str, np.ndarray]] = ()) -> Path:
    """PNG top view of ground-truth vs estimated camera centres (N,3), metres; extra: more (label, (M,3)) curves.

    plane: two of 'xyz' (first axis right, second up), e.g. 'xz' (KITTI/camera convention top view),
    or 'auto' (the two axes along which the ground truth extends most, in xyz order).
    """
    gt = np.asarray(gt_positions, dtype=np.float64).reshape(-1, 3)
    est = np.asarray(est_positions, dtype=np.float64).reshape(-1, 3)
    if plane == "auto":
        ext = np.ptp(gt, axis=0) if len(gt) else np.ones(3)
        plane = "".join("xyz"[a] for a in sorted(np.argsort(-ext)[:2]))
    if len(plane) != 2 or any(c not in "xyz" for c in plane) or plane[0] == plane[1]:
        raise ValueError(f"plot plane '{plane}': expected two different axes of 'xyz' or 'auto'")
    a, b = ("xyz".index(plane[0]), "xyz".index(plane[1]))
    curves = [(labels[0], gt), (labels[1], est)] + [(n, np.asarray(p, np.float64).reshape(-1, 3)) for n, p in extra]
    return save_top_view(path, [(n, p[:, [a, b]]) for n, p in curves], title=title, axes=(plane[0], plane[1]))
