"""Depth metrics against values worked out by hand on tiny arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pseudo_rgbd.eval.depth_metrics import DepthMetricsAccumulator, compute_depth_metrics, crop_mask


def test_hand_computed_metrics_without_scaling():
    # gt 2, 4, 5, 10 vs pred 2, 5, 4, 8: differences 0, -1, 1, 2; ratios 1, 1.25, 1.25, 1.25
    gt = np.array([[2.0, 4.0], [5.0, 10.0]])
    pred = np.array([[2.0, 5.0], [4.0, 8.0]])
    m = compute_depth_metrics(gt, pred, min_depth=1e-3, max_depth=80, median_scaling=False)
    assert m["abs_rel"] == pytest.approx(0.1625)  # (0 + 1/4 + 1/5 + 2/10) / 4
    assert m["sq_rel"] == pytest.approx(0.2125)  # (0 + 1/4 + 1/5 + 4/10) / 4
    assert m["rmse"] == pytest.approx(math.sqrt(1.5))  # sqrt((0 + 1 + 1 + 4) / 4)
    assert m["rmse_log"] == pytest.approx(math.sqrt(0.75) * math.log(1.25))  # three |log ratio| = ln 1.25
    assert m["log10"] == pytest.approx(0.75 * math.log10(1.25))
    assert (m["a1"], m["a2"], m["a3"]) == (0.25, 1.0, 1.0)  # 1.25 is not < 1.25
    assert m["scale"] == 1.0 and m["n_valid"] == 4


def test_median_scaling_removes_a_global_scale():
    gt = np.array([[1.0, 2.0, 3.0]])
    m = compute_depth_metrics(gt, 2 * gt, median_scaling=True)
    assert m["scale"] == 0.5
    assert m["abs_rel"] == 0.0 and m["rmse"] == 0.0 and m["a1"] == 1.0
    m = compute_depth_metrics(gt, 2 * gt, median_scaling=False)
    assert m["abs_rel"] == pytest.approx(1.0)  # |1-2|/1, |2-4|/2, |3-6|/3


def test_validity_mask_and_clipping():
    # gt 0 (invalid) and 100 (>= cap 80) are ignored; pred 100 is clipped to 80 and 0.5 to min 1
    gt = np.array([[0.0, 5.0, 100.0, 5.0, 5.0]])
    pred = np.array([[7.0, 5.0, 7.0, 100.0, 0.5]])
    m = compute_depth_metrics(gt, pred, min_depth=1.0, max_depth=80.0, median_scaling=False)
    assert m["n_valid"] == 3
    assert m["abs_rel"] == pytest.approx((0 + 75 / 5 + 4 / 5) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt((0 + 75**2 + 4**2) / 3))
    with pytest.raises(ValueError, match="no valid pixel"):
        compute_depth_metrics(np.zeros((3, 3)), np.ones((3, 3)))


def test_prediction_is_resized_bilinearly_to_gt_size():
    gt = np.full((6, 8), 3.0)
    pred = np.full((3, 4), 1.5, np.float32)  # half size, constant: bilinear keeps it
    m = compute_depth_metrics(gt, pred, median_scaling=False)
    assert m["n_valid"] == 48 and m["abs_rel"] == pytest.approx(0.5)
    # a horizontal 2-pixel ramp [1, 3] upsampled to 4 columns, half-pixel centres: 1, 1.5, 2.5, 3
    ramp = np.array([[1.0, 3.0]], np.float32)
    gt = np.full((1, 4), 2.0)
    m = compute_depth_metrics(gt, ramp, median_scaling=False)
    assert m["abs_rel"] == pytest.approx((1 + 0.5 + 0.5 + 1) / 2 / 4)


def test_crops():
    assert crop_mask((100, 200), None).all()
    g = crop_mask((100, 200), "garg")  # rows 40:99, cols 7:192
    assert g.sum() == 59 * 185 and g[40, 7] and not g[39, 7] and not g[40, 6] and not g[99, 100]
    e = crop_mask((100, 200), "eigen")  # rows 33:91, cols 7:192
    assert e.sum() == 58 * 185 and e[33, 7] and not e[32, 7]
    n = crop_mask((480, 640), "nyu")  # Eigen NYU crop 45:471, 41:601
    assert n.sum() == 426 * 560 and n[45, 41] and n[470, 600] and not n[44, 41] and not n[45, 601]
    assert crop_mask((240, 320), "nyu").sum() == (235 - 22) * (300 - 20)  # scaled, truncated
    gt = np.full((480, 640), 2.0)
    gt[0, 0] = 1.0  # outside the NYU crop: ignored
    m = compute_depth_metrics(gt, np.full((480, 640), 2.0), max_depth=10, median_scaling=False, crop="nyu")
    assert m["abs_rel"] == 0.0 and m["n_valid"] == 426 * 560
    with pytest.raises(ValueError):
        crop_mask((10, 10), "kitti")


def test_accumulator_averages_per_image():
    acc = DepthMetricsAccumulator(min_depth=1e-3, max_depth=80, median_scaling=False)
    acc.update(np.array([[2.0, 4.0]]), np.array([[2.0, 4.0]]))  # abs_rel 0
    acc.update(np.array([[2.0, 4.0]]), np.array([[3.0, 6.0]]))  # abs_rel 0.5, ratios 1.5
    assert acc.update(np.zeros((2, 2)), np.ones((2, 2))) is None  # no valid gt: skipped
    r = acc.result()
    assert r["n_images"] == 2 and acc.n_skipped == 1
    assert r["abs_rel"] == pytest.approx(0.25)
    assert r["a1"] == 0.5 and r["a3"] == 1.0  # 1.5 < 1.25^2 = 1.5625
    assert r["a2"] == 1.0
    with pytest.raises(ValueError):
        DepthMetricsAccumulator().result()


def test_region_metrics_keep_the_whole_image_scale():
    # the prediction is exact (up to a global 0.5) except for a 4-pixel "object" (the farthest pixels, so the
    # image median stays put) whose depth is doubled
    gt = np.linspace(1.0, 4.0, 64).reshape(8, 8)
    region = np.zeros((8, 8), bool)
    region[7, 4:] = True
    pred = 0.5 * gt * np.where(region, 2.0, 1.0)
    inside = compute_depth_metrics(gt, pred, max_depth=10, region=region)
    outside = compute_depth_metrics(gt, pred, max_depth=10, region=~region)
    assert inside["scale"] == pytest.approx(2.0) and outside["scale"] == pytest.approx(2.0)
    assert inside["abs_rel"] == pytest.approx(1.0) and inside["n_valid"] == 4 and inside["a3"] == 0.0
    assert outside["abs_rel"] == pytest.approx(0.0, abs=1e-6) and outside["n_valid"] == 60
    # scaling inside the region alone would have hidden the error
    alone = compute_depth_metrics(gt[region].reshape(1, 4), pred[region].reshape(1, 4), max_depth=10)
    assert alone["abs_rel"] == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="region"):
        compute_depth_metrics(gt, pred, region=np.zeros((8, 8), bool))
    with pytest.raises(ValueError, match="region mask"):
        compute_depth_metrics(gt, pred, region=np.ones((4, 4), bool))


def test_eval_depth_on_the_moving_pixels_of_a_synthetic_folder(tmp_path):
    """`eval depth --mask-dir`: masks/ of `synth --moving` line up with their frames (numeric order)."""
    from pseudo_rgbd.errors import SequenceError
    from pseudo_rgbd.io.sequences import open_sequence
    from pseudo_rgbd.eval.depth_model import evaluate_depth_model
    from pseudo_rgbd.synth import generate
    from pseudo_rgbd.synth.writer import write_sequence

    # 12 frames: names 0.000000 .. 0.366667 sort like numbers; seed 100 has its boxes in view at the start
    syn = generate("room", 12, 64, 48, seed=100, moving_objects=3)
    folder = write_sequence(syn, tmp_path / "room", fmt="tum", progress=False)
    seq = open_sequence(folder)
    moving = {fr.image.tobytes(): syn.moving_mask(fr.index) for fr in seq}
    depth = {fr.image.tobytes(): fr.depth for fr in seq}

    class MovingTwiceAsFar:
        """Fake model: the sensor depth, doubled on the moving-object pixels of that frame."""

        def predict_depth(self, rgb):
            key = rgb.tobytes()
            return np.where(moving[key], 2.0, 1.0) * depth[key]

    fake = MovingTwiceAsFar()
    n_moving = sum(bool((m & (depth[k] > 0.1)).any()) for k, m in moving.items())
    assert n_moving >= 3
    inside = evaluate_depth_model(None, folder, model=fake, max_depth=20, mask_dir=folder / "masks", progress=False)
    outside = evaluate_depth_model(None, folder, model=fake, max_depth=20, mask_dir=folder / "masks", outside=True,
                                   progress=False)
    assert inside["n_images"] == n_moving and inside["region"] == "inside"
    assert inside["abs_rel"] > 0.9 and inside["a1"] < 0.05  # doubled depth: AbsRel ~1 on the boxes
    assert outside["n_images"] == 12 and outside["abs_rel"] < 0.02  # exact elsewhere (PNG depth quantisation)
    with pytest.raises(SequenceError, match="not a folder"):
        evaluate_depth_model(None, folder, model=fake, mask_dir=folder / "rgb.txt", progress=False)
