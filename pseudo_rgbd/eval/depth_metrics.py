"""Single-image depth metrics (Eigen et al. 2014, as in SfMLearner / monodepth2 / SC-Depth).

Per image: the prediction is resized to the ground-truth size (cv2 bilinear); valid pixels are
min_depth < gt < max_depth inside the optional crop; with median scaling the prediction is
multiplied by median(gt)/median(pred) over the valid pixels; then it is clipped to
[min_depth, max_depth] and compared:
  abs_rel = mean(|gt-pred|/gt), sq_rel = mean((gt-pred)^2/gt), rmse = sqrt(mean((gt-pred)^2)),
  rmse_log = sqrt(mean((ln gt - ln pred)^2)), log10 = mean(|log10 gt - log10 pred|),
  a_k = fraction of max(gt/pred, pred/gt) < 1.25^k.
With a ``region`` mask (e.g. the moving-object pixels of a synthetic frame) the median scale still comes
from all valid pixels of the image, and only the metrics are restricted to valid & region: an object whose
depth is wrong relative to the rest of the scene cannot be rescaled away.
Depths in metres.  Usual caps: KITTI 80 m (min 1e-3), indoor (NYU / 7-Scenes) 10 m (min 1e-3).
Crops (fractions of the image): 'garg' (Garg et al. 2016, rows 0.4081-0.9919, cols 0.0359-0.9641),
'eigen' (Eigen et al. 2014, rows 0.3324-0.9135, cols 0.0359-0.9641), 'nyu' (Eigen NYU crop
rows 45:471, cols 41:601 of 640x480, scaled to other sizes and truncated).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

METRIC_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3")
CROPS = (None, "garg", "eigen", "nyu")


def crop_mask(shape: tuple[int, int], crop: str | None) -> np.ndarray:
    """Boolean (H,W) mask of the evaluation crop (all True for crop=None)."""
    h, w = shape
    mask = np.zeros((h, w), dtype=bool)
    if crop is None:
        mask[:] = True
    elif crop == "garg":
        r0, r1 = int(0.40810811 * h), int(0.99189189 * h)
        c0, c1 = int(0.03594771 * w), int(0.96405229 * w)
        mask[r0:r1, c0:c1] = True
    elif crop == "eigen":
        r0, r1 = int(0.3324324 * h), int(0.91351351 * h)
        c0, c1 = int(0.0359477 * w), int(0.96405229 * w)
        mask[r0:r1, c0:c1] = True
    elif crop == "nyu":
        r0, r1 = int(45 / 480 * h), int(471 / 480 * h)
        c0, c1 = int(41 / 640 * w), int(601 / 640 * w)
        mask[r0:r1, c0:c1] = True
    else:
        raise ValueError(f"depth crop '{crop}': expected one of None, 'garg', 'eigen', 'nyu'")
    return mask


def depth_errors(gt: np.ndarray, pred: np.ndarray) -> dict[str, float]:
    """The eight metrics of paired 1-D arrays of valid depths (metres, all > 0)."""
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    thresh = np.maximum(gt / pred, pred / gt)
    d = gt - pred
    return {
        "abs_rel": float(np.mean(np.abs(d) / gt)),
        "sq_rel": float(np.mean(d**2 / gt)),
        "rmse": float(np.sqrt(np.mean(d**2))),
        "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
        "log10": float(np.mean(np.abs(np.log10(gt) - np.log10(pred)))),
        "a1": float(np.mean(thresh < 1.25)),
        "a2": float(np.mean(thresh < 1.25**2)),
        "a3": float(np.mean(thresh < 1.25**3)),
    }


def compute_depth_metrics(gt: np.ndarray, pred: np.ndarray, min_depth: float = 1e-3, max_depth: float = 80.0,
                          median_scaling: bool = True, crop: str | None = None,
                          region: np.ndarray | None = None) -> dict[str, float]:
    """Metrics of one predicted depth map (any size, resized) against a ground-truth map (H,W), metres.

    region: optional (H,W) bool mask; the scale uses every valid pixel, the metrics only valid & region.
    Returns the eight metrics plus 'scale' (median ratio applied, 1.0 without median scaling) and
    'n_valid' (pixels compared).  Raises ValueError if the ground truth has no valid pixel (in the region).
    """
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float32)
    if gt.ndim != 2 or pred.ndim != 2:
        raise ValueError(f"depth maps must be 2-D, got gt {gt.shape} and pred {pred.shape}")
    h, w = gt.shape
    if pred.shape != (h, w):
        pred = cv2.resize(pred, (w, h), interpolation=cv2.INTER_LINEAR)
    pred = pred.astype(np.float64)
    mask = (gt > min_depth) & (gt < max_depth) & crop_mask((h, w), crop)
    if not np.any(mask):
        raise ValueError("ground-truth depth has no valid pixel in range and crop")
    scale = float(np.median(gt[mask]) / np.median(pred[mask])) if median_scaling else 1.0
    if region is not None:
        region = np.asarray(region, dtype=bool)
        if region.shape != (h, w):
            raise ValueError(f"region mask is {region.shape}, expected the ground-truth size {(h, w)}")
        mask = mask & region
        if not np.any(mask):
            raise ValueError("ground-truth depth has no valid pixel in the region")
    g = gt[mask]
    p = np.clip(pred[mask] * scale, min_depth, max_depth)
    out = depth_errors(g, p)
    out["scale"] = scale
    out["n_valid"] = int(mask.sum())
    return out


@dataclass
class DepthMetricsAccumulator:
    """Averages per-image metrics over a set of images (each image weighs the same).

    update(gt, pred) computes and adds one image (skipping images without valid ground truth);
    add(metrics) adds an already computed dict.  result() -> mean metrics + n_images (+ scale_mean,
    scale_std of the median ratios).
    """

    min_depth: float = 1e-3
    max_depth: float = 80.0
    median_scaling: bool = True
    crop: str | None = None
    _rows: list = field(default_factory=list, repr=False)
    _scales: list = field(default_factory=list, repr=False)
    n_skipped: int = 0

    def update(self, gt: np.ndarray, pred: np.ndarray, region: np.ndarray | None = None) -> dict[str, float] | None:
        try:
            m = compute_depth_metrics(gt, pred, self.min_depth, self.max_depth, self.median_scaling, self.crop, region)
        except ValueError:
            self.n_skipped += 1
            return None
        self.add(m)
        return m

    def add(self, metrics: dict[str, float]) -> None:
        self._rows.append([metrics[k] for k in METRIC_KEYS])
        self._scales.append(metrics.get("scale", 1.0))

    @property
    def n_images(self) -> int:
        return len(self._rows)

    def result(self) -> dict[str, float]:
        if not self._rows:
            raise ValueError("no image with valid ground truth was evaluated")
        mean = np.mean(np.array(self._rows), axis=0)
        out = {k: float(v) for k, v in zip(METRIC_KEYS, mean)}
        out["n_images"] = self.n_images
        out["scale_mean"] = float(np.mean(self._scales))
        out["scale_std"] = float(np.std(self._scales))
        return out
