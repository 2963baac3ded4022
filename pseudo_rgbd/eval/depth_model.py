"""Depth models scored over a sequence: Eigen depth metrics against sensor depth, and scale consistency.

  evaluate_depth_model(model_dir, data_path, ...)   the metrics of `pseudo-rgbd eval depth`
  evaluate_consistency(model_dir, data_path, ...)   the scale consistency of `pseudo-rgbd eval consistency`
Each frame with ground-truth depth is predicted (OnnxModel.predict_depth, at the image size), median-scaled
per image (unless median_scaling=False) and scored with pseudo_rgbd.eval.depth_metrics; metrics are averaged
over images.  Result keys: abs_rel, sq_rel, rmse, rmse_log, log10, a1, a2, a3, n_images (+ scale_mean,
scale_std, n_skipped, model, data, frames, settings).  With mask_dir (one PNG per source frame, nonzero = in the
region, e.g. the masks/ of `pseudo-rgbd synth --moving N`) the metrics cover the region's pixels only (outside:
the rest), while the median scale still comes from the whole image (pseudo_rgbd.eval.depth_metrics).
The model is loaded with pseudo_rgbd.learning.onnx_model (onnxruntime, no torch) unless one is passed in.
"""

from __future__ import annotations

import json as _json
from pathlib import Path

from tqdm import tqdm

from ..errors import ModelError, SequenceError
from .depth_metrics import DepthMetricsAccumulator

CROP_CHOICES = ("none", "garg", "eigen", "nyu")


def _number_key(path: Path):
    """Sort key of a mask file: the numeric value of its stem ('0.033333', '000012'), else the name."""
    try:
        return (0, float(path.stem), path.name)
    except ValueError:
        return (1, 0.0, path.name)


class RegionMasks:
    """Per-frame region masks from a folder of PNGs: the k-th file in numeric order is source frame k."""

    def __init__(self, mask_dir, outside: bool = False):
        self.dir = Path(mask_dir)
        if not self.dir.is_dir():
            raise SequenceError(f"eval depth --mask-dir {self.dir}: not a folder")
        self.files = sorted(self.dir.glob("*.png"), key=_number_key)
        if not self.files:
            raise SequenceError(f"eval depth --mask-dir {self.dir}: no .png mask in the folder")
        self.outside = outside

    def __call__(self, index: int, shape: tuple[int, int]):
        """(H,W) bool region of source frame ``index`` at ``shape`` (nearest-neighbour resize)."""
        import cv2

        if not 0 <= index < len(self.files):
            raise SequenceError(f"eval depth --mask-dir {self.dir}: has {len(self.files)} masks, frame {index} "
                                "has none (expected one PNG per source frame, in frame order)")
        m = cv2.imread(str(self.files[index]), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise SequenceError(f"{self.files[index]}: cannot read the mask image")
        if m.shape != tuple(shape):
            m = cv2.resize(m, (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)
        return (m == 0) if self.outside else (m > 0)


def evaluate_depth_model(model_dir, data_path, frames: str | None = None, max_depth: float = 10.0,
                         min_depth: float = 0.1, crop: str | None = None, json: str | Path | None = None,
                         median_scaling: bool = True, num_threads: int = 2, model=None, progress: bool = True,
                         mask_dir=None, outside: bool = False, calib=None) -> dict:
    """Evaluate the depth of model_dir (or an already loaded ``model`` with predict_depth) on data_path.
    ``calib``: a calibration file overriding the sequence's (e.g. one with depth_* keys that registers an
    unregistered depth camera to the colour images, configs/calib/7scenes-color.yaml).

    Ground truth = FrameData.depth (metres, 0 invalid); frames without depth (or without region pixels, with
    ``mask_dir``) are skipped.  Returns the metric dict (see module docstring) and writes it to ``json`` when
    given.  SequenceError if no frame has ground truth.
    """
    from ..io.sequences import open_sequence
    from ..learning.onnx_model import load_model

    crop = None if crop in (None, "none") else crop
    if crop not in (None, "garg", "eigen", "nyu"):
        raise ModelError(f"eval depth --crop '{crop}': expected one of {', '.join(CROP_CHOICES)}")
    if not (0 <= min_depth < max_depth):
        raise ModelError(f"eval depth: need 0 <= --min-depth < --max-depth, got {min_depth}, {max_depth}")
    if outside and mask_dir is None:
        raise ModelError("eval depth --outside: expected --mask-dir DIR (the masks whose outside is scored)")
    if model is None:
        model = load_model(model_dir, num_threads=num_threads)
    region = RegionMasks(mask_dir, outside) if mask_dir is not None else None
    seq = open_sequence(data_path, frames=frames, calib=calib)
    acc = DepthMetricsAccumulator(min_depth=min_depth, max_depth=max_depth, median_scaling=median_scaling, crop=crop)
    no_gt = 0
    it = tqdm(seq, total=len(seq), desc="eval depth", unit="frame", disable=not progress)
    for fr in it:
        if fr.depth is None:
            no_gt += 1
            continue
        acc.update(fr.depth, model.predict_depth(fr.image),
                   None if region is None else region(fr.index, fr.depth.shape))
    if len(seq) and no_gt == len(seq):
        raise SequenceError(f"eval depth: {data_path} has no depth maps (the ground truth) in frames "
                            f"{frames or 'all'}; expected an RGB-D sequence (7-Scenes, TUM RGB-D, a synthetic folder)")
    if acc.n_images == 0:
        where = "" if region is None else f" {'outside' if outside else 'inside'} the masks of {mask_dir}"
        raise SequenceError(f"eval depth: no frame of {data_path} (frames {frames or 'all'}) has valid ground-truth "
                            f"depth in ({min_depth}, {max_depth}) m{where}")
    res = acc.result()
    res["n_skipped"] = int(acc.n_skipped + no_gt)
    res.update({"model": str(model_dir) if model_dir is not None else None, "data": str(data_path),
                "frames": frames, "calib": None if calib is None else str(calib), "min_depth": min_depth,
                "max_depth": max_depth, "median_scaling": median_scaling,
                "crop": crop or "none", "mask_dir": None if mask_dir is None else str(mask_dir),
                "region": None if mask_dir is None else ("outside" if outside else "inside")})
    _write_result(json, res)
    return res


def evaluate_consistency(model_dir, data_path, frames: str | None = None, threshold: float = 0.05,
                         max_depth: float = 10.0, subsample: int = 4, stride: int = 1, num_threads: int = 2,
                         json: str | Path | None = None, progress: bool = True, model=None) -> dict:
    """Scale consistency of a depth model over a sequence (thesis Table 3.5 idea), in metres.

    Every prediction gets ONE global scale (median over the frames of median(gt)/median(pred)), not a
    per-image one, so inconsistent scales show: ``scale_cv`` = std/mean of the per-image median ratios, and the
    Open3D registration fitness / inlier RMSE of consecutive selected frames (i, i+stride) moved with the
    ground-truth poses (pseudo_rgbd.eval.consistency, inlier within ``threshold`` m). Needs depth + poses.
    """
    import numpy as np

    from .consistency import depth_consistency
    from ..io.sequences import open_sequence
    from ..learning.onnx_model import load_model

    if model is None:
        model = load_model(model_dir, num_threads=num_threads)
    seq = open_sequence(data_path, frames=frames)
    preds, poses, ratios = [], [], []
    for fr in tqdm(seq, total=len(seq), desc="eval consistency", unit="frame", disable=not progress):
        if fr.depth is None or fr.pose_gt is None or not np.isfinite(fr.pose_gt).all():
            continue
        pred = model.predict_depth(fr.image)
        gt = fr.depth
        ok = (gt > 0.1) & (gt < max_depth) & (pred > 0)
        if ok.sum() < 100:
            continue
        ratios.append(float(np.median(gt[ok]) / np.median(pred[ok])))
        preds.append(pred)
        poses.append(fr.pose_gt)
    if len(preds) < stride + 1:
        raise SequenceError(f"eval consistency: {data_path} (frames {frames or 'all'}) has {len(preds)} frames with "
                            f"depth and pose; need more than {stride}")
    r = np.array(ratios)
    s = float(np.median(r))
    cam = seq.camera
    scaled = [np.minimum(p * s, max_depth) for p in preds]
    if scaled[0].shape != (cam.height, cam.width):
        cam = cam.scaled(scaled[0].shape[1], scaled[0].shape[0])
    c = depth_consistency(scaled, poses, cam, threshold, stride, subsample, max_depth)
    res = {"model": str(model_dir), "data": str(data_path), "frames": frames, "n_images": len(preds),
           "global_scale": s, "scale_cv": float(r.std() / r.mean()), "fitness": c["fitness"],
           "inlier_rmse": c["inlier_rmse"], "pairs": c["pairs"], "threshold": threshold, "stride": stride,
           "subsample": subsample, "max_depth": max_depth}
    _write_result(json, res)
    return res


def _write_result(json, res: dict) -> None:
    """Write the result dict to the JSON file ``json`` (nothing when it is None or empty)."""
    if json:
        p = Path(json)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(_json.dumps(res, indent=2) + "\n")
