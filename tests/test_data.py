"""Snippet dataset: K follows resize/crop/flip exactly, static-frame filtering, frame selection, sampler, layouts."""

from __future__ import annotations

import cv2
import numpy as np
import torch

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.learning import data as D
from pseudo_rgbd.learning.config import AugmentConfig, TrainConfig

from _tiny_train_data import tiny_images, write_image_folder


def _blob_image(cam: Camera, uv, sigma=3.0) -> np.ndarray:
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    g = np.exp(-((u - uv[0]) ** 2 + (v - uv[1]) ** 2) / (2 * sigma ** 2))
    return np.repeat((g * 250).astype(np.uint8)[..., None], 3, 2)


def _centroid(img01: np.ndarray) -> np.ndarray:
    w = np.maximum(img01.mean(2) - 0.02, 0)
    v, u = np.mgrid[: w.shape[0], : w.shape[1]]
    return np.array([(w * u).sum() / w.sum(), (w * v).sum() / w.sum()])


def test_K_follows_resize_crop_flip_exactly():
    """A 3D point drawn as a blob lands, after every augmentation, where the augmented K projects it."""
    raw = Camera(120.0, 118.0, 90.3, 70.1, 200, 150)
    X = np.array([[0.15, -0.10, 1.0]])
    uv_raw = raw.project(X)[0][0]
    img = _blob_image(raw, uv_raw)
    seq = D.ArraySequence(np.stack([img] * 3), raw)
    store = D.load_frames(seq, range(3), 128, 96)
    # resize only: K scaled with the pixel-centre mapping
    assert np.allclose(store.camera.K, [[120 * 0.64, 0, 90.8 * 0.64 - 0.5], [0, 118 * 0.64, 70.6 * 0.64 - 0.5], [0, 0, 1]])
    plain = D.SnippetDataset([store], [(0, (0, 1, 2))], None)[0]
    err0 = _centroid(plain["tgt"].permute(1, 2, 0).numpy()) - (plain["K"].double().numpy() @ X[0])[:2]
    assert np.abs(err0).max() < 0.05

    aug = AugmentConfig(scale_max=1.3, flip_prob=0.5, brightness=0.2, contrast=0.2, saturation=0.2)
    ds = D.SnippetDataset([store], [(0, (0, 1, 2))], aug)
    fxs, flipped = [], []
    for seed in range(12):
        item = ds[(0, seed)]
        K = item["K"].double().numpy()
        Xw = X[0] * ([-1, 1, 1] if item["flipped"] else [1, 1, 1])  # a flipped snippet shows the mirrored world
        expected = (K @ Xw)[:2] / Xw[2]
        got = _centroid(item["tgt"].permute(1, 2, 0).numpy())
        assert np.abs(got - expected).max() < 0.08, (seed, got, expected)
        # one augmentation draw for the whole snippet: identical inputs stay identical
        assert np.array_equal(item["refs"][0].numpy(), item["tgt"].numpy())
        assert np.array_equal(item["refs"][1].numpy(), item["tgt"].numpy())
        fxs.append(K[0, 0])
        flipped.append(item["flipped"])
    assert max(fxs) / min(fxs) > 1.05  # the scale really varied
    assert any(flipped) and not all(flipped)  # some draws flipped, some did not


def test_grayscale_augmentation_greys_whole_snippets_with_its_probability():
    rng = np.random.default_rng(0)
    imgs = [(rng.random((16, 16, 3)) * 255).astype(np.uint8) for _ in range(3)]
    cam = Camera(20.0, 20.0, 7.5, 7.5, 16, 16)
    grey = []
    for seed in range(40):
        out, _, _, _ = D.augment_snippet_maps(imgs, [], cam, AugmentConfig(scale_max=1.0, flip_prob=0.0, brightness=0.0,
                                                               contrast=0.0, saturation=0.0, grayscale_prob=0.5),
                                      np.random.default_rng(seed))
        g = [np.allclose(im[..., 0], im[..., 1]) and np.allclose(im[..., 1], im[..., 2]) for im in out]
        assert len(set(g)) == 1  # one draw for the snippet
        if g[0]:
            np.testing.assert_allclose(out[0][..., 0], imgs[0].astype(np.float32) @ [0.299, 0.587, 0.114] / 255.0,
                                       atol=1e-5)
        grey.append(g[0])
    assert 8 < sum(grey) < 32
    off, _, _, _ = D.augment_snippet_maps(imgs, [], cam, AugmentConfig(scale_max=1.0, flip_prob=0.0, brightness=0.0, contrast=0.0,
                                                           saturation=0.0), np.random.default_rng(1))
    np.testing.assert_array_equal(off[0], imgs[0].astype(np.float32) / 255.0)


def test_static_frames_are_dropped():
    imgs = tiny_images(10)
    imgs[4] = imgs[3]
    imgs[5] = imgs[3]
    store = D.load_frames(D.ArraySequence(imgs, Camera(50, 50, 31.5, 23.5, 64, 48)), range(10), 64, 64)
    snippets = D.make_snippets(range(10), 1)
    assert len(snippets) == 8
    kept = D.filter_static(store, snippets, threshold=1.0)
    assert kept == [(0, 1, 2), (1, 2, 3), (5, 6, 7), (6, 7, 8), (7, 8, 9)]
    assert D.filter_static(store, snippets, threshold=0.0) == snippets


def test_build_data_from_image_folder_with_frames_and_static_filter(tmp_path):
    folder, calib = write_image_folder(tmp_path, 12)
    cv2.imwrite(str(folder / "000007.png"), cv2.imread(str(folder / "000006.png")))  # a static pair 6-7
    base = [f"data.path={folder}", f"data.calib={calib}", "data.width=64", "data.height=64", "data.skip=1"]
    cfg = TrainConfig().with_overrides(base + ["data.frames=0:12", "data.val_frames=8:12"])
    td = D.build_data(cfg)
    targets = sorted(s[1][1] for s in td.train.snippets)
    assert targets == [1, 2, 3, 4, 5, 8, 9, 10]  # 6 and 7 dropped (6-7 identical)
    assert [s[1] for s in td.val.snippets] == [(8, 9, 10), (9, 10, 11)]
    assert np.allclose(td.camera.K, Camera(50, 50, 31.5, 23.5, 64, 48).scaled(64, 64).K)
    # decoding on demand (data.preload=false) gives the same snippets and the same samples
    lazy = D.build_data(cfg.with_overrides(["data.preload=false"]))
    assert lazy.train.snippets == td.train.snippets and lazy.train.stores[0].images is None
    for k in (0, 5):
        a, b = td.train[(k, 7)], lazy.train[(k, 7)]
        assert torch.equal(a["tgt"], b["tgt"]) and torch.equal(a["refs"], b["refs"]) and torch.equal(a["K"], b["K"])
    # STEP selects the targets; the references stay k frames apart inside [START, last selected]
    cfg = TrainConfig().with_overrides(base + ["data.frames=2:10:2", "data.static_threshold=0"])
    assert [s[1] for s in D.build_data(cfg).train.snippets] == [(3, 4, 5), (5, 6, 7)]


def test_sampler_is_deterministic_partitioned_and_resumable():
    ds = list(range(10))
    a = [D.SnippetSampler(ds, 2, r, seed=3) for r in (0, 1)]
    for s in a:
        s.set_epoch(4)
    r0, r1 = list(a[0]), list(a[1])
    assert len(r0) == len(r1) == 5
    assert not set(i for i, _ in r0) & set(i for i, _ in r1)  # ranks see disjoint samples
    again = D.SnippetSampler(ds, 2, 0, seed=3)
    again.set_epoch(4)
    assert list(again) == r0  # same seed + epoch -> same order and augmentation seeds
    again.set_start(2)
    assert list(again) == r0[2:]  # resuming part-way yields exactly the rest of the epoch
    other = D.SnippetSampler(ds, 2, 0, seed=3)
    other.set_epoch(5)
    assert [i for i, _ in other] != [i for i, _ in r0]


def test_sc_depth_pl_layout(tmp_path):
    root = tmp_path / "ds"
    K = np.array([[60.0, 0, 39.5], [0, 60.0, 29.5], [0, 0, 1]])
    for scene in ("sceneA", "sceneB"):
        d = root / "training" / scene
        d.mkdir(parents=True)
        for i, im in enumerate(tiny_images(8, w=80, h=60, seed=hash(scene) % 100)):
            cv2.imwrite(str(d / f"{i:07d}.jpg"), cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
        np.savetxt(d / "cam.txt", K)
    (root / "training" / "train.txt").write_text("sceneA\n")
    (root / "training" / "val.txt").write_text("sceneB\n")
    cfg = TrainConfig().with_overrides(
        ["data.kind=sc_depth_pl", f"data.path={root}", "data.width=64", "data.height=32", "data.skip=2",
         "data.static_threshold=0"])
    td = D.build_data(cfg)
    assert [s[1] for s in td.train.snippets] == [(0, 2, 4), (1, 3, 5), (2, 4, 6), (3, 5, 7)]
    assert len(td.val.snippets) == 4 and td.val.stores[0].name.endswith("sceneB")
    item = td.train[0]
    assert item["tgt"].shape == (3, 32, 64)
    assert np.allclose(item["K"].numpy(), Camera.from_K(K, 80, 60).scaled(64, 32).K, atol=1e-5)


def test_sevenscenes_split_and_intrinsics(sevenscenes_dir):
    cfg = TrainConfig().with_overrides(
        [f"data.path={sevenscenes_dir}", "data.frames=0:30", "data.val_frames=800:831:10", "data.skip=5",
         "data.width=128", "data.height=96"])
    td = D.build_data(cfg)
    used = {j for _, s in td.train.snippets for j in s}
    assert max(used) < 30 and sorted(s[1] for _, s in td.train.snippets)[0] == 5
    assert [s[1] for _, s in td.val.snippets] == [810, 820]
    assert np.allclose(td.camera.K, [[585 * 0.2, 0, 320.5 * 0.2 - 0.5], [0, 585 * 0.2, 240.5 * 0.2 - 0.5], [0, 0, 1]])
    gt = td.depth_items[0].depth
    assert gt.shape == (480, 640) and 0.3 < np.median(gt[gt > 0]) < 5.0  # metres


def test_synthetic_training_sequences_carry_the_configured_moving_objects():
    from pseudo_rgbd.synth import generate

    cfg = TrainConfig()
    cfg.data.kind, cfg.data.synth_frames, cfg.data.width, cfg.data.height = "synthetic", 4, 32, 24
    static = D._synth_sequence(generate, cfg.data, 100)
    cfg.data.synth_moving = 3
    moving = D._synth_sequence(generate, cfg.data, 100)
    assert static.n_moving == 0 and moving.n_moving == 3
    assert moving.moving_mask(0).any() and not static.moving_mask(0).any()
    assert not np.array_equal(static.render(0).image, moving.render(0).image)
