"""data.depth_supervision — the exact depth of a source's training targets follows the augmentation and
supervises the depth net with a scale-invariant log loss, beside self-supervised sources in the same batch."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pseudo_rgbd.errors import SequenceError
from pseudo_rgbd.learning import data as D
from pseudo_rgbd.learning import train as T
from pseudo_rgbd.learning.depth_supervision import silog_loss

from _tiny_train_data import tiny_camera, tiny_config, tiny_images


def test_silog_is_scale_free_at_lambda_one_and_counts_only_supervised_images():
    rng = np.random.default_rng(0)
    gt = torch.from_numpy(rng.uniform(1.0, 5.0, (3, 1, 8, 8)).astype(np.float32))
    assert float(silog_loss(gt * 2.5, gt, lam=1.0)) < 1e-3  # any global scale is free
    # lambda 0.85: a global scale error c costs sqrt(0.15) |log c|
    np.testing.assert_allclose(float(silog_loss(gt * 2.0, gt, lam=0.85)), math.sqrt(0.15) * math.log(2.0), rtol=1e-4)
    warped = gt * torch.linspace(0.5, 2.0, 8).view(1, 1, 1, 8)  # a wrong shape is not free
    assert float(silog_loss(warped, gt, lam=1.0)) > 0.3
    # an image without depth (all zeros) is not averaged in: the loss of the others is unchanged
    mixed = torch.cat([gt[:1], torch.zeros_like(gt[:1])])
    pred = torch.cat([warped[:1], torch.full_like(gt[:1], 7.0)])
    np.testing.assert_allclose(float(silog_loss(pred, mixed, 1.0)), float(silog_loss(warped[:1], gt[:1], 1.0)), rtol=1e-5)
    none = torch.ones(2, 1, 4, 4, requires_grad=True)
    z = silog_loss(none, torch.zeros(2, 1, 4, 4))
    z.backward()
    assert float(z.detach()) == 0.0 and none.grad is not None


def _depth_coded(n: int = 12):
    """Frames whose red channel encodes their own depth (red = 40 x depth in metres), so an aligned depth map
    can be read back from the augmented image."""
    imgs = tiny_images(n).copy()
    depths = np.stack([np.cumsum(np.ones((48, 64), np.float32), 1) / 20.0 + 1.0 + 0.1 * i for i in range(n)])
    imgs[..., 0] = np.round(depths * 40.0).astype(np.uint8)
    return imgs, depths


def test_supervised_depth_follows_scale_crop_and_flip_of_its_image(tmp_path):
    cfg = tiny_config(tmp_path / "r", augment__scale_max=1.4, augment__brightness=0, augment__contrast=0,
                      augment__saturation=0, augment__flip_prob=0.5)
    imgs, depths = _depth_coded()
    seq = D.ArraySequence(imgs, tiny_camera(), depths=depths)
    store = D.load_frames(seq, range(12), cfg.data.width, cfg.data.height, sup_indices=range(1, 11))
    ds = D.SnippetDataset([store], [(0, s) for s in D.make_snippets(range(12), 1)], cfg.augment)
    flips = set()
    for i in range(len(ds)):
        it = ds[(i, 1000 + i)]
        flips.add(bool(it["flipped"]))
        gt = it["gt_depth"][0].numpy()
        red = it["tgt"][0].numpy() * 255.0 / 40.0
        inner = (slice(2, -2), slice(2, -2))  # resampling borders
        assert np.all(gt[inner] > 0)
        np.testing.assert_allclose(gt[inner], red[inner], atol=0.05)
    assert flips == {True, False}


def test_a_mixed_batch_supervises_only_the_sources_with_depth(tmp_path):
    cfg = tiny_config(tmp_path / "r", augment__enabled="false")
    imgs, depths = _depth_coded()
    sup = D.load_frames(D.ArraySequence(imgs, tiny_camera(), depths=depths), range(12), 64, 64, sup_indices=[5])
    plain = D.load_frames(D.ArraySequence(tiny_images(12, seed=3), tiny_camera()), range(12), 64, 64)
    ds = D.SnippetDataset([sup, plain], [(0, (4, 5, 6)), (1, (4, 5, 6))], cfg.augment)
    batch = D.collate([ds[0], ds[1]])
    assert batch["gt_depth"].shape == (2, 1, 64, 64)
    assert float(batch["gt_depth"][0].min()) > 0 and float(batch["gt_depth"][1].abs().max()) == 0.0
    torch.manual_seed(0)
    dnet, pnet = T.build_networks(cfg)
    loss, d_tgt = T.forward_snippet(dnet, pnet, batch, cfg, "cpu")
    np.testing.assert_allclose(float(loss["depth_sup"].detach()),
                               float(silog_loss(d_tgt[:1], batch["gt_depth"][:1], cfg.train.depth_sup_lambda)), rtol=1e-5)
    without = {k: v for k, v in batch.items() if k != "gt_depth"}
    loss0, _ = T.forward_snippet(dnet, pnet, without, cfg, "cpu")
    np.testing.assert_allclose(float((loss["total"] - loss0["total"]).detach()),
                               cfg.train.depth_sup_weight * float(loss["depth_sup"].detach()), rtol=1e-4)


def test_training_with_depth_supervision_learns_the_shape(tmp_path):
    cfg = tiny_config(tmp_path / "r", augment__enabled="false", train__max_iterations=60, optim__lr=1e-3,
                      loss__photo=0, loss__smooth=0, loss__geometry=0, train__depth_sup_lambda=1.0)
    imgs, depths = _depth_coded()
    seq = D.ArraySequence(imgs, tiny_camera(), depths=depths)
    store = D.load_frames(seq, range(12), 64, 64, sup_indices=range(1, 11))
    ds = D.SnippetDataset([store], [(0, s) for s in D.make_snippets(range(12), 1)], cfg.augment)
    batch = D.collate([ds[i] for i in range(len(ds))])
    torch.manual_seed(0)
    dnet, pnet = T.build_networks(cfg)  # the trainer's own initial weights (same seed)
    with torch.no_grad():
        before = float(T.forward_snippet(dnet, pnet, batch, cfg, "cpu")[0]["depth_sup"])
    T.Trainer(cfg, data=D.TrainData(ds, None, [], store.camera, "tiny-depth"), show_progress=False).run()
    d_sd, p_sd, _ = T.load_init_weights(tmp_path / "r" / T.CKPT_NAME)
    dnet.load_state_dict(d_sd)
    pnet.load_state_dict(p_sd)
    with torch.no_grad():
        after = float(T.forward_snippet(dnet, pnet, batch, cfg, "cpu")[0]["depth_sup"])
    assert after < 0.5 * before, (before, after)


def test_depth_supervision_on_a_source_without_depth_names_the_fix(tmp_path):
    seq = D.ArraySequence(tiny_images(6), tiny_camera())
    with pytest.raises(SequenceError, match="depth_supervision"):
        D.load_frames(seq, range(6), 64, 64, sup_indices=[2])
