"""Tiny deterministic image sequences for the training tests (a textured wall seen by a sideways camera)."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.learning import data as D
from pseudo_rgbd.learning.config import TrainConfig


def tiny_images(n: int = 12, w: int = 64, h: int = 48, step: int = 3, seed: int = 0) -> np.ndarray:
    """(n,h,w,3) uint8 frames: crops of a smooth random texture shifted by ``step`` pixels per frame."""
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur((rng.random((h + 8, w + step * n + 8, 3)) * 255).astype(np.uint8), (0, 0), 1.5)
    return np.stack([tex[4:4 + h, 4 + step * i:4 + step * i + w] for i in range(n)])


def tiny_camera(w: int = 64, h: int = 48) -> Camera:
    return Camera(50.0, 50.0, w / 2 - 0.5, h / 2 - 0.5, w, h)


def tiny_config(out_dir, **over) -> TrainConfig:
    """Small, fast config: 64x64 training size, width 0.25 nets, batch 2."""
    ov = ["data.width=64", "data.height=64", "model.width=0.25", "optim.batch_size=2", f"train.out_dir={out_dir}",
          "train.val_every=0", "train.preview_every=0", "train.log_every=1", "train.num_threads=1",
          "augment.scale_max=1.1"]
    ov += [f"{k.replace('__', '.')}={v}" for k, v in over.items()]
    return TrainConfig().with_overrides(ov)


def tiny_data(cfg: TrainConfig, n: int = 12, with_val: bool = False) -> D.TrainData:
    """TrainData over an in-memory tiny sequence (k=1 snippets; last 3 targets for validation if with_val)."""
    imgs = tiny_images(n)
    seq = D.ArraySequence(imgs, tiny_camera(), depths=np.full((n, 48, 64), 2.0, np.float32))
    store = D.load_frames(seq, range(n), cfg.data.width, cfg.data.height, depth_indices=range(n))
    sn = D.make_snippets(range(n), 1)
    tr, va = (sn[:-3], sn[-3:]) if with_val else (sn, [])
    train = D.SnippetDataset([store], [(0, s) for s in tr], cfg.augment)
    val = D.SnippetDataset([store], [(0, s) for s in va], None) if va else None
    return D.TrainData(train, val, D._depth_items(store, va), store.camera, "tiny")


def write_image_folder(folder: Path, n: int = 12) -> tuple[Path, Path]:
    """Write the tiny sequence as PNGs + a plain calibration YAML; returns (image folder, calib path)."""
    from pseudo_rgbd.camera.calib import write_plain_yaml

    img_dir = folder / "images"
    img_dir.mkdir(parents=True, exist_ok=True)
    for i, im in enumerate(tiny_images(n)):
        cv2.imwrite(str(img_dir / f"{i:06d}.png"), cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
    calib = folder / "cam.yaml"
    write_plain_yaml(tiny_camera(), calib)
    return img_dir, calib
