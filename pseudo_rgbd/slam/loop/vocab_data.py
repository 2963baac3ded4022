"""Training descriptors for a vocabulary: ORB features (the SLAM's extractor) of images, image
folders, sequences (any format ``open_sequence`` reads; ``PATH@START:STOP:STEP`` selects frames) or
synthetic sequences ``synth:KIND:N[:WxH[:SEED]]``."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from ...errors import ConfigError, SequenceError
from ...io.frame import to_gray

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".pgm", ".tif", ".tiff")
_SYNTH = re.compile(r"^synth:(room|street):(\d+)(?::(\d+)x(\d+))?(?::(\d+))?$")


def iter_images(source: str, every: int = 1, generate=None) -> Iterator[np.ndarray]:
    """Grayscale uint8 images of one input (every ``every``-th frame of a sequence or folder;
    a ``@START:STOP:STEP`` suffix selects frames first). ``generate``: the scene generator for ``synth:`` sources
    (pseudo_rgbd.synth.generate; `pseudo-rgbd vocab` passes it)."""
    frames = None
    if "@" in source and not Path(source).exists():
        source, frames = source.rsplit("@", 1)
    m = _SYNTH.match(source)
    if m:
        if generate is None:
            raise ConfigError(f"{source}: a synth: source needs the scene generator (pseudo-rgbd vocab passes it)")
        kind, n = m.group(1), int(m.group(2))
        w, h = (int(m.group(3)), int(m.group(4))) if m.group(3) else (640, 480)
        seed = int(m.group(5)) if m.group(5) else 0
        seq = generate(kind, n, width=w, height=h, seed=seed).select(frames)
        for i in range(0, len(seq), every):
            yield to_gray(seq[i].image)
        return
    p = Path(source)
    if p.is_file() and p.suffix.lower() in IMAGE_EXTS:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise SequenceError(f"{p}: cannot be read as an image")
        yield img
        return
    from ...io.sequences import open_sequence

    seq = open_sequence(p, frames)
    for i in range(0, len(seq), every):
        yield to_gray(seq[i].image)


def collect_descriptors(sources: list[str], n_features: int = 1000, every: int = 1, max_width: int = 0,
                        progress: bool = True, generate=None) -> tuple[np.ndarray, np.ndarray]:
    """(descriptors (N,32) uint8, image id (N,)) of all inputs, with the SLAM's ORB extractor.

    max_width > 0 resizes wider images to that width first (as the SLAM's tracking_width)."""
    from ..orb_extractor import OrbExtractor

    ext = OrbExtractor(n_features)
    descs, ids = [], []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(desc="ORB", unit="img")
    n_img = 0
    for src in sources:
        for g in iter_images(src, every, generate):
            if max_width and g.shape[1] > max_width:
                h = int(round(g.shape[0] * max_width / g.shape[1]))
                g = cv2.resize(g, (max_width, h), interpolation=cv2.INTER_AREA)
            d = ext.extract(g).desc
            if len(d):
                descs.append(d)
                ids.append(np.full(len(d), n_img, np.int64))
            n_img += 1
            if bar is not None:
                bar.update(1)
    if bar is not None:
        bar.close()
    if not descs:
        raise SequenceError(f"no ORB features found in {', '.join(sources)}")
    return np.concatenate(descs), np.concatenate(ids)
