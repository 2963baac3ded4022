"""Training data: 3-frame snippets [t-k, t, t+k] with intrinsics that follow every resize/crop/flip.

Sources (``data.kind``):
  * ``sequence``    any input ``pseudo_rgbd.io.sequences.open_sequence`` reads (video file or image folder plus
                    ``--calib``, 7-Scenes / TUM / KITTI folders), frames ``data.frames``;
  * ``sc_depth_pl`` the sc_depth_pl layout: ``ROOT/training/<scene>/*.jpg`` + ``cam.txt`` (3x3 K of the stored
                    images), scene lists ``train.txt`` / ``val.txt`` (in ROOT/training or ROOT); optional
                    ``ROOT/validation/color/*.jpg`` + ``ROOT/validation/depth/*.npy`` (metres) or ``*.png`` (mm)
                    for depth metrics (those images have no intrinsics, so they only feed the depth net);
  * ``synthetic``   sequences of ``pseudo_rgbd.synth.generate`` with ``data.synth_seeds``;
  * ``rectified``   a weak-rectification folder written by ``pseudo-rgbd rectify`` (``pairs.json``, thesis
                    §4.4): each rotation-free pair (a, b) with its own K becomes the snippet (b, a, b), i.e.
                    target a with the single reference b used twice (the loss equals the one-reference loss);
                    ``data.frames`` selects pairs by position; validation snippets come from ``data.val_path``
                    (a sequence) and ``data.val_frames`` if both are set;
  * ``mix``         several sequence / sc_depth_pl / synthetic sources at once (``data.sources``: a list of
                    data.* mappings, each with its own kind), all resized to the mix's ``data.width`` x ``data.height``; e.g. synthetic rooms and
                    streets beside real video for a general model (configs/train/general.yaml).

Every frame is undistorted if its camera has distortion, resized to the training size (``data.width`` x
``data.height``, K scaled by ``Camera.scaled``) once, and kept in memory (``data.preload``) as uint8.

SC-DepthV3 (``model.version: v3``): the pseudo depth of every training target is computed once by the
teacher (``v3.teacher``: teacher.make_teacher) on the source frame, undistorted and resized like the image,
and kept in memory (``FrameStore.pseudo``); a snippet then carries ``pseudo`` (1,h,w) of its target with the
same scale-crop and flip as the images (no colour jitter).  Validation snippets carry no pseudo depth.

Augmentation (training only, the same draw for the 3 frames of a snippet): random up-scale by s in
[1, scale_max] followed by a random crop back to the training size, horizontal flip, colour jitter
(brightness, contrast, saturation), and with probability grayscale_prob the grey image in all three channels
(what a monochrome camera gives the network). The camera is updated with ``Camera.scaled``/``cropped``/``flipped`` so
that a 3D point projects with the augmented K exactly onto the pixel where the augmented image shows it.

Determinism: the sampler yields ``(snippet index, augmentation seed)`` pairs; the seed is a pure function of
(config seed, epoch, position), so the augmentations do not depend on worker processes or on resuming.
"""

from __future__ import annotations

import dataclasses
import glob
import os
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset
from torch.utils.data.distributed import DistributedSampler

from ..camera import Camera
from ..errors import ConfigError, SequenceError
from ..io.frame import FrameData, Sequence, parse_frames
from .pose_supervision import snippet_relative_poses
from .config import AugmentConfig, DataConfig, TrainConfig, mix_source


# ----------------------------------------------------------------------------- in-memory / folder sequences
class ArraySequence(Sequence):
    """A Sequence over in-memory frames (images (N,H,W,3) uint8 RGB, optional depths (N,H,W) m, poses (N,4,4))."""

    def __init__(self, images, camera: Camera | None, depths=None, poses=None, fps: float = 30.0, path: str = "<array>"):
        super().__init__()
        self.images = images
        self.depths = depths
        self.poses = poses
        self.camera = camera
        self.fps = fps
        self.path = path

    def _num_frames(self) -> int:
        return len(self.images)

    def _load(self, i: int) -> FrameData:
        img = np.asarray(self.images[i])
        if img.ndim == 2:
            img = np.repeat(img[..., None], 3, 2)
        d = None if self.depths is None else np.asarray(self.depths[i], dtype=np.float32)
        p = None if self.poses is None else np.asarray(self.poses[i], dtype=np.float64)
        return FrameData(i, i / self.fps, img, d, p)

    def gt_poses(self):
        if self.poses is None:
            return None
        return np.stack([np.asarray(self.poses[i], dtype=np.float64) for i in self.indices])


class JpgSceneSequence(Sequence):
    """One sc_depth_pl training scene: sorted ``*.jpg`` (or ``*.png``) images with a 3x3 ``cam.txt``."""

    def __init__(self, folder: str | Path):
        super().__init__()
        self.path = str(folder)
        folder = Path(folder)
        self.files = sorted(glob.glob(str(folder / "*.jpg"))) or sorted(glob.glob(str(folder / "*.png")))
        if not self.files:
            raise SequenceError(f"sc_depth_pl scene {folder}: no *.jpg images")
        cam = folder / "cam.txt"
        if not cam.is_file():
            raise SequenceError(f"sc_depth_pl scene {folder}: cam.txt (3x3 intrinsics) not found")
        try:
            K = np.loadtxt(cam, dtype=np.float64).reshape(3, 3)
        except ValueError:
            raise SequenceError(f"sc_depth_pl scene {folder}: cam.txt: expected a 3x3 matrix") from None
        first = cv2.imread(self.files[0], cv2.IMREAD_COLOR)
        if first is None:
            raise SequenceError(f"sc_depth_pl scene {folder}: cannot read {self.files[0]}")
        self.camera = Camera.from_K(K, first.shape[1], first.shape[0])

    def _num_frames(self) -> int:
        return len(self.files)

    def _load(self, i: int) -> FrameData:
        bgr = cv2.imread(self.files[i], cv2.IMREAD_COLOR)
        if bgr is None:
            raise SequenceError(f"cannot read image {self.files[i]}")
        return FrameData(i, float(i), cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))


# ----------------------------------------------------------------------------- frame store
def resize_image(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """cv2.resize with INTER_AREA when shrinking, INTER_LINEAR when enlarging (pixel-centre mapping)."""
    if img.shape[1] == width and img.shape[0] == height:
        return img
    shrink = width < img.shape[1] and height < img.shape[0]
    return cv2.resize(img, (width, height), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


MAP_MIN_SUPPORT = 0.5  # a resampled depth-like map pixel is valid if >= this share of its taps were valid


def _valid_average(value: np.ndarray, support: np.ndarray) -> np.ndarray:
    """Resampled (map * valid) / resampled valid where the support is large enough, else 0 (invalid)."""
    ok = support >= MAP_MIN_SUPPORT
    return np.where(ok, value / np.where(ok, support, 1.0), 0.0).astype(np.float32)


def resize_depth_like(m: np.ndarray, width: int, height: int) -> np.ndarray:
    """Resize a depth-like (h,w) float map (0 = invalid) with the interpolation resize_image uses for the
    images, averaging valid pixels only (the same pixel-centre mapping, so the map stays aligned)."""
    m = np.asarray(m, np.float32)
    if m.shape[1] == width and m.shape[0] == height:
        return m
    valid = (np.isfinite(m) & (m > 0)).astype(np.float32)
    m = np.where(valid > 0, m, 0).astype(np.float32)
    shrink = width < m.shape[1] and height < m.shape[0]
    interp = cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    return _valid_average(cv2.resize(m, (width, height), interpolation=interp),
                          cv2.resize(valid, (width, height), interpolation=interp))


def remap_depth_like(m: np.ndarray, maps) -> np.ndarray:
    """cv2.remap (undistortion maps) of a depth-like map, averaging valid pixels only."""
    m = np.asarray(m, np.float32)
    valid = (np.isfinite(m) & (m > 0)).astype(np.float32)
    m = np.where(valid > 0, m, 0).astype(np.float32)
    return _valid_average(cv2.remap(m, maps[0], maps[1], cv2.INTER_LINEAR),
                          cv2.remap(valid, maps[0], maps[1], cv2.INTER_LINEAR))


@dataclass
class FrameStore:
    """Frames of one sequence at the training size: images (N,h,w,3) uint8 and the camera of that size.

    ``positions`` maps a source frame index to its row; ``depths`` holds GT depth (metres, original size)
    for the rows that need it (validation targets), keyed by row. Without preloading, ``images`` is None
    and ``image(i)`` decodes the source frame on demand (``loader``); ``thumbs`` then holds small grayscale
    copies for the static-frame filter. ``pseudo`` (v3) holds the teacher's depth-like map of the training
    targets at the training size (h,w) float32, keyed by row (always in memory, computed once).
    """

    images: np.ndarray | None
    camera: Camera
    positions: dict
    depths: dict = field(default_factory=dict)
    name: str = ""
    loader: object = None
    thumbs: dict = field(default_factory=dict)
    pseudo: dict = field(default_factory=dict)
    poses: dict = field(default_factory=dict)  # source index -> ground-truth T_wc (4x4) when the sequence has it
    sup: dict = field(default_factory=dict)  # row -> exact depth (h,w) float32 metres at the training size (depth supervision)

    def image(self, i: int) -> np.ndarray:
        """(h,w,3) uint8 training-size image of source frame ``i``."""
        if self.images is not None:
            return self.images[self.positions[i]]
        return self.loader(i)

    def diff_image(self, i: int) -> np.ndarray:
        """The image the static filter compares (full image if preloaded, else the grayscale thumbnail)."""
        return self.images[self.positions[i]] if self.images is not None else self.thumbs[i]

    def pseudo_depth(self, i: int) -> np.ndarray | None:
        """(h,w) float32 teacher map of source frame ``i`` at the training size, or None (not a v3 target)."""
        return self.pseudo.get(self.positions[i])

    def sup_depth(self, i: int) -> np.ndarray | None:
        """(h,w) float32 exact depth (metres, 0 = invalid) of source frame ``i`` at the training size, or None."""
        return self.sup.get(self.positions[i])


def load_frames(seq: Sequence, indices, width: int, height: int, depth_indices=(), desc: str = "",
                preload: bool = True, teacher=None, teacher_indices=None, sup_indices=(), sparse=None,
                distill=None) -> FrameStore:
    """Decode the source frames ``indices`` of ``seq`` once, undistort, resize to (width, height).

    preload=False keeps only grayscale half-size thumbnails (for the static filter) and GT depths; the
    training images are then decoded on demand (use train.num_workers > 0 to decode in parallel).
    teacher (v3, a ``teacher.Teacher``): its map of each frame in ``teacher_indices`` (default: all) is
    computed on the source frame, undistorted and resized like the image and stored in ``pseudo``.
    sup_indices: frames whose sensor / exact depth is kept at the training size in ``sup`` (depth supervision;
    SequenceError when such a frame has no depth). sparse (a ``sparse_depth.SparseDepth``): those frames take their
    depth from it instead (no points: an all-zero map, not supervised). distill (an ``onnx_model.OnnxModel``):
    those frames take its depth of the undistorted frame instead (model units; ``data.teacher_depth``).
    """
    cam0 = seq.camera
    if cam0 is None:
        raise ConfigError(f"data: sequence {getattr(seq, 'path', '?')} has no calibration; set data.calib=CAM.yaml "
                          "(adapt: --calib CAM.yaml)")
    maps = None
    if cam0.has_distortion:
        maps = cam0.undistort_maps()
        cam0 = cam0.undistorted()
    indices = sorted(set(int(i) for i in indices))
    depth_indices = set(int(i) for i in depth_indices)
    sup_indices = set(int(i) for i in sup_indices)
    sup = {}
    teacher_indices = set(indices) if teacher_indices is None else set(int(i) for i in teacher_indices)
    pseudo = {}
    imgs = np.empty((len(indices), height, width, 3), np.uint8) if preload else None
    depths, thumbs, poses = {}, {}, {}
    from tqdm import tqdm

    def undistort(fr: FrameData) -> np.ndarray:
        """The frame's image, undistorted, at its own size."""
        img = fr.image
        if img.shape[1] != cam0.width or img.shape[0] != cam0.height:
            raise SequenceError(f"{seq.path}: frame {fr.index} is {img.shape[1]}x{img.shape[0]} but the calibration "
                                f"is {cam0.width}x{cam0.height}")
        return cv2.remap(img, maps[0], maps[1], cv2.INTER_LINEAR) if maps is not None else img

    for row, i in enumerate(tqdm(indices, desc=f"loading {desc or seq.path}", leave=False,
                                 disable=len(indices) < 50 or not os.isatty(2))):
        fr = seq._load(i)
        full = undistort(fr)
        img = resize_image(full, width, height)
        if fr.pose_gt is not None and np.all(np.isfinite(fr.pose_gt)):
            poses[i] = np.asarray(fr.pose_gt, np.float64)
        if preload:
            imgs[row] = img
        else:
            thumbs[i] = cv2.resize(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY), (max(1, width // 2), max(1, height // 2)),
                                   interpolation=cv2.INTER_AREA)[..., None]
        if i in depth_indices:
            if fr.depth is not None:
                d = fr.depth
                if maps is not None:
                    d = cv2.remap(d, maps[0], maps[1], cv2.INTER_NEAREST)
                depths[row] = d.astype(np.float32)
            if not preload:  # validation targets stay in memory (few)
                thumbs[("img", i)] = img
        if i in sup_indices and sparse is not None:
            sup[row] = sparse.depth_map(i, width, height)
        elif i in sup_indices and distill is not None:
            sup[row] = resize_depth_like(np.asarray(distill.predict_depth(full), np.float32), width, height)
        elif i in sup_indices:
            if fr.depth is None:
                raise SequenceError(f"{seq.path}: frame {fr.index} has no depth (data.depth_supervision needs the "
                                    "depth of every training target; set it only on sources with depth)")
            d = fr.depth.astype(np.float32)
            sup[row] = resize_depth_like(remap_depth_like(d, maps) if maps is not None else d, width, height)
        if teacher is not None and i in teacher_indices:
            m = np.asarray(teacher(fr), np.float32)
            if m.shape != fr.image.shape[:2]:
                raise SequenceError(f"{seq.path}: teacher {teacher.name} map of frame {fr.index} is "
                                    f"{m.shape[1]}x{m.shape[0]}, expected the image size {img.shape[1]}x{img.shape[0]}")
            if maps is not None:
                m = remap_depth_like(m, maps)
            pseudo[row] = resize_depth_like(m, width, height)
    store = FrameStore(imgs, cam0.scaled(width, height), {i: r for r, i in enumerate(indices)}, depths, str(seq.path),
                       thumbs=thumbs, pseudo=pseudo, poses=poses, sup=sup)
    if not preload:
        store.loader = lambda i: resize_image(undistort(seq._load(i)), width, height)
    return store


# ----------------------------------------------------------------------------- snippets
def make_snippets(indices, k: int) -> list[tuple[int, int, int]]:
    """Snippets (t-k, t, t+k) of source frame indices, all three inside the selected ``indices``."""
    sel = set(indices)
    return [(t - k, t, t + k) for t in indices if (t - k) in sel and (t + k) in sel]


def mean_abs_diff(a: np.ndarray, b: np.ndarray) -> float:
    """Mean absolute intensity difference (0..255) of two uint8 images."""
    return float(np.mean(np.abs(a.astype(np.int16) - b.astype(np.int16))))


def filter_static(store: FrameStore, snippets, threshold: float) -> list:
    """Snippets whose target differs from BOTH references by a mean abs difference >= threshold (0..255)."""
    if threshold <= 0:
        return list(snippets)
    out = []
    for s in snippets:
        t = store.diff_image(s[1])
        if all(mean_abs_diff(t, store.diff_image(r)) >= threshold for r in (s[0], s[2])):
            out.append(s)
    return out


# ----------------------------------------------------------------------------- augmentation
def augment_snippet_maps(images: list[np.ndarray], maps: list[np.ndarray], camera: Camera, cfg: AugmentConfig,
                         rng: np.random.Generator):
    """Apply one random scale-crop, flip and colour jitter to all images of a snippet, and the same scale-crop and
    flip (not the colour jitter) to ``maps``.

    images: list of (h,w,3) uint8 at the training size of ``camera``. maps: (h,w) float32 depth-like maps (0 =
    invalid, e.g. the v3 pseudo depth) aligned with the images; resampled with the images' interpolation,
    averaging valid pixels only (maps draw nothing from rng). Returns (list of (h,w,3) float32 images in [0,1],
    maps, augmented Camera of the same size, flipped). A flipped snippet shows the mirrored world: a point
    (X, Y, Z) of the original camera frame appears at the projection of (-X, Y, Z) with the flipped camera.
    """
    h, w = images[0].shape[:2]
    cam = camera
    out = images
    if cfg.scale_max > 1.0:
        s = rng.uniform(1.0, cfg.scale_max)
        nw, nh = max(w, int(round(w * s))), max(h, int(round(h * s)))
        x0 = int(rng.integers(0, nw - w + 1))
        y0 = int(rng.integers(0, nh - h + 1))
        if (nw, nh) != (w, h):
            out = [cv2.resize(im, (nw, nh), interpolation=cv2.INTER_LINEAR)[y0:y0 + h, x0:x0 + w] for im in out]
            maps = [_resize_map_linear(m, nw, nh)[y0:y0 + h, x0:x0 + w] for m in maps]
            cam = cam.scaled(nw, nh).cropped(x0, y0, w, h)
    flipped = bool(cfg.flip_prob > 0 and rng.uniform() < cfg.flip_prob)
    if flipped:
        out = [im[:, ::-1] for im in out]
        maps = [m[:, ::-1] for m in maps]
        cam = cam.flipped()
    maps = [np.ascontiguousarray(m, dtype=np.float32) for m in maps]
    out = [np.ascontiguousarray(im).astype(np.float32) / 255.0 for im in out]
    b = rng.uniform(1 - cfg.brightness, 1 + cfg.brightness) if cfg.brightness > 0 else 1.0
    c = rng.uniform(1 - cfg.contrast, 1 + cfg.contrast) if cfg.contrast > 0 else 1.0
    sat = rng.uniform(1 - cfg.saturation, 1 + cfg.saturation) if cfg.saturation > 0 else 1.0
    if (b, c, sat) != (1.0, 1.0, 1.0):
        mean = float(np.mean([im.mean() for im in out]))  # one contrast centre for the whole snippet
        res = []
        for im in out:
            im = im * b
            im = (im - mean * b) * c + mean * b
            gray = im.mean(2, keepdims=True)
            im = (im - gray) * sat + gray
            res.append(np.clip(im, 0.0, 1.0))
        out = res
    if cfg.grayscale_prob > 0 and rng.uniform() < cfg.grayscale_prob:  # a monochrome camera (e.g. KITTI image_0)
        out = [np.repeat(im @ np.float32([0.299, 0.587, 0.114])[:, None], 3, 2) for im in out]
    return out, maps, cam, flipped


def _resize_map_linear(m: np.ndarray, width: int, height: int) -> np.ndarray:
    """INTER_LINEAR resize of a depth-like map over its valid pixels (as the augmentation resizes images)."""
    valid = (m > 0).astype(np.float32)
    return _valid_average(cv2.resize(np.where(valid > 0, m, 0).astype(np.float32), (width, height),
                                     interpolation=cv2.INTER_LINEAR),
                          cv2.resize(valid, (width, height), interpolation=cv2.INTER_LINEAR))


def to_tensor(img01: np.ndarray) -> torch.Tensor:
    """(h,w,3) float [0,1] -> (3,h,w) float32 tensor."""
    return torch.from_numpy(np.ascontiguousarray(img01.transpose(2, 0, 1), dtype=np.float32))


# ----------------------------------------------------------------------------- datasets
class SnippetDataset(Dataset):
    """3-frame snippets over one or more FrameStores.

    Item ``i`` (or ``(i, aug_seed)`` from SnippetSampler) -> dict tgt (3,h,w) and refs (2,3,h,w) in [0,1],
    K (3,3) float32 of the (augmented) training image, index (int), flipped (bool: mirrored snippet), and
    pseudo (1,h,w) float32 (the target's teacher map, same augmentation) when the store has one (v3), and
    gt_depth (1,h,w) float32 (the target's exact depth in metres, 0 = invalid, same scale-crop and flip) when
    its source has ``data.depth_supervision``.
    """

    def __init__(self, stores: list[FrameStore], snippets: list[tuple[int, tuple]], augment: AugmentConfig | None):
        self.stores = stores
        self.snippets = snippets  # (store id, (i_prev, i_t, i_next))
        self.augment = augment if (augment is not None and augment.enabled) else None

    def __len__(self) -> int:
        return len(self.snippets)

    def __getitem__(self, item):
        idx, seed = item if isinstance(item, tuple) else (item, idx_seed(0, 0, item))
        sid, (a, t, b) = self.snippets[idx]
        st = self.stores[sid]
        imgs = [st.image(j) for j in (t, a, b)]
        # the target's depth-like maps, by batch key: the v3 teacher's and the exact depth of depth supervision
        named = {k: m for k, m in (("pseudo", st.pseudo_depth(t) if st.pseudo else None),
                                   ("gt_depth", st.sup_depth(t) if st.sup else None)) if m is not None}
        maps = list(named.values())
        cam = st.camera
        flipped = False
        if self.augment is not None:
            imgs, maps, cam, flipped = augment_snippet_maps(imgs, maps, cam, self.augment, np.random.default_rng(seed))
        else:
            imgs = [im.astype(np.float32) / 255.0 for im in imgs]
        ts = [to_tensor(im) for im in imgs]
        item = {"tgt": ts[0], "refs": torch.stack(ts[1:]), "K": torch.from_numpy(cam.K.astype(np.float32)),
                "index": idx, "flipped": flipped}
        for key, m in zip(named, maps):
            item[key] = torch.from_numpy(np.ascontiguousarray(m, dtype=np.float32))[None]
        rel = snippet_relative_poses(st.poses, (a, t, b), flipped) if st.poses else None
        if rel is not None:
            item["gt_rel"] = torch.from_numpy(rel)
        return item

    @property
    def has_pseudo(self) -> bool:
        """True when every store holds the teacher map of each of its snippet targets (v3 training data)."""
        return bool(self.snippets) and all(
            self.stores[sid].positions[sn[1]] in self.stores[sid].pseudo for sid, sn in self.snippets)


@dataclass
class DepthItem:
    """One validation image with ground-truth depth: image at training size (h,w,3) uint8, GT (H,W) metres."""

    image: np.ndarray
    depth: np.ndarray
    name: str


def idx_seed(seed: int, epoch: int, pos: int) -> int:
    """Augmentation seed of sample ``pos`` of ``epoch`` (a pure function, so resume reproduces it)."""
    return int(np.random.SeedSequence([seed, epoch, pos]).generate_state(1)[0])


class SnippetSampler(DistributedSampler):
    """DistributedSampler (shuffled per epoch from ``seed + epoch``) that yields ``(index, aug_seed)`` and can
    start part-way into an epoch (``set_start``), so a resumed run sees exactly the remaining samples."""

    def __init__(self, dataset, num_replicas: int = 1, rank: int = 0, seed: int = 0, shuffle: bool = True):
        super().__init__(dataset, num_replicas=num_replicas, rank=rank, shuffle=shuffle, seed=seed, drop_last=True)
        self.start = 0

    def set_start(self, start: int) -> None:
        """Skip the first ``start`` samples of this rank in the current epoch."""
        self.start = int(start)

    def __iter__(self):
        idxs = list(super().__iter__())
        for pos in range(self.start, len(idxs)):
            yield (int(idxs[pos]), idx_seed(self.seed, self.epoch, pos * self.num_replicas + self.rank))

    def __len__(self) -> int:
        return max(0, self.num_samples - self.start)


@dataclass
class TrainData:
    """Everything the loop needs: the training dataset, validation snippets and depth items."""

    train: SnippetDataset
    val: SnippetDataset | None
    depth_items: list
    camera: Camera  # training-size camera of the first training sequence
    description: str


def evenly(seq: list, n: int) -> list:
    """At most n elements of seq, evenly spaced (all if n <= 0 or len <= n)."""
    if n <= 0 or len(seq) <= n:
        return list(seq)
    pick = np.linspace(0, len(seq) - 1, n).round().astype(int)
    return [seq[i] for i in pick]


def resolve_path(p: str | None) -> str | None:
    """Expand a leading ``$DATA`` (or ``${DATA}``) to the shared data folder (pseudo_rgbd.paths.data_dir())."""
    if not p:
        return p
    from ..paths import data_dir

    for tok in ("${DATA}", "$DATA"):
        if p.startswith(tok):
            return str(data_dir()) + p[len(tok):]
    return p


def _open(path: str, frames: str | None, calib: str | None) -> Sequence:
    path, calib = resolve_path(path), resolve_path(calib)
    try:
        from ..io.sequences import open_sequence
    except ImportError as e:  # pragma: no cover - readers missing
        raise ConfigError(f"data.kind=sequence needs pseudo_rgbd.io.sequences ({e})") from None
    return open_sequence(path, None, calib)


def _sequence_sets(seq: Sequence, train_spec, val_spec, cfg: TrainConfig, teacher=None):
    """(train FrameStore or None, train snippets, val FrameStore or None, val snippets) of one sequence.

    teacher (v3): the pseudo depth of every training target is computed into the train store."""
    d, k = cfg.data, cfg.data.skip
    n = seq._num_frames()
    # a scene may be shorter than the spec (one data.frames for all scenes): the empty-selection checks come later
    tr_idx = list(parse_frames(train_spec, n, allow_empty=True)) if train_spec is not False else []
    va_idx = list(parse_frames(val_spec, n, allow_empty=True)) if val_spec else []
    tr_sn = make_snippets(range(tr_idx[0], tr_idx[-1] + 1), k) if tr_idx else []
    tr_sn = [s for s in tr_sn if s[1] in set(tr_idx)]  # targets follow STEP; refs stay k apart in the source
    # validation snippets: targets from the val spec, refs k apart, all inside the val frame range
    va_sn = []
    if va_idx:
        lo, hi = min(va_idx), max(va_idx)
        va_sn = [s for s in make_snippets(range(lo, hi + 1), k) if s[1] in set(va_idx)]
        va_sn = evenly(va_sn, cfg.val.max_snippets)
    tr_store = va_store = None
    if tr_sn:
        need = {j for s in tr_sn for j in s}
        targets = {s[1] for s in tr_sn}
        sparse = None
        if d.sparse_depth:
            from .sparse_depth import load_sparse_depth

            sparse = load_sparse_depth(resolve_path(d.sparse_depth))
        distill = None
        if d.teacher_depth:
            if d.depth_supervision or sparse is not None:
                raise ConfigError(f"data.teacher_depth = {d.teacher_depth}: expected at most one of "
                                  "depth_supervision, sparse_depth and teacher_depth on a source")
            from .onnx_model import OnnxModel

            distill = OnnxModel(resolve_path(d.teacher_depth), num_threads=1)
        tr_store = load_frames(seq, need, d.width, d.height, desc="train frames", preload=d.preload,
                               teacher=teacher, teacher_indices=targets if teacher else None,
                               sup_indices=targets if (d.depth_supervision or sparse is not None
                                                       or distill is not None) else (),
                               sparse=sparse, distill=distill)
    if va_sn:
        need = {j for s in va_sn for j in s}
        va_store = load_frames(seq, need, d.width, d.height, depth_indices=[s[1] for s in va_sn], desc="val frames")
    return tr_store, tr_sn, va_store, va_sn


def _depth_items(store: FrameStore | None, snippets) -> list:
    if store is None:
        return []
    out = []
    for s in snippets:
        r = store.positions[s[1]]
        if r in store.depths and np.any(store.depths[r] > 0):
            img = store.images[r] if store.images is not None else store.thumbs[("img", s[1])]
            out.append(DepthItem(img, store.depths[r], f"{store.name}:{s[1]}"))
    return out


def build_data(cfg: TrainConfig, rank: int = 0, generate=None) -> TrainData:
    """Build the training/validation sets described by ``cfg.data`` (decodes and caches the frames). ``generate``:
    the scene generator of synthetic sources (``pseudo_rgbd.synth.generate``; `pseudo-rgbd train` passes it)."""
    d = cfg.data
    if d.width % 32 or d.height % 32:
        raise ConfigError(f"data.width/height = {d.width}x{d.height}: expected multiples of 32")
    if d.skip < 1:
        raise ConfigError(f"data.skip = {d.skip}: expected >= 1")
    stores, snippets, vstores, vsnippets, depth_items = [], [], [], [], []
    teacher_for = TeacherFactory(cfg) if cfg.model.version == "v3" else (lambda scene=None: None)

    def add(tr_store, tr_sn, va_store, va_sn):
        if tr_store is not None:
            kept = filter_static(tr_store, tr_sn, d.static_threshold)
            stores.append(tr_store)
            snippets.extend((len(stores) - 1, s) for s in kept)
        if va_store is not None:
            vstores.append(va_store)
            vsnippets.extend((len(vstores) - 1, s) for s in va_sn)
            depth_items.extend(_depth_items(va_store, va_sn))

    if d.kind == "mix":
        for i, src in enumerate(d.sources):
            sub = dataclasses.replace(cfg, data=mix_source(d, src, i))
            _build_source(sub, add, depth_items, teacher_for, generate)
    else:
        _build_source(cfg, add, depth_items, teacher_for, generate)
    if not snippets:
        raise ConfigError(
            f"data: no training snippets (kind={d.kind}, path={d.path!r}, frames={d.frames!r}, skip={d.skip}, "
            f"static_threshold={d.static_threshold})")
    train = SnippetDataset(stores, snippets, cfg.augment)
    val = SnippetDataset(vstores, vsnippets, None) if vsnippets else None
    desc = (f"{len(snippets)} train snippets from {len(stores)} sequence(s), {len(vsnippets)} val snippets, "
            f"{len(depth_items)} val depth images, {d.width}x{d.height}, k={d.skip}")
    if cfg.model.version == "v3":
        desc += f", pseudo depth from {teacher_for.description}"
    return TrainData(train, val, depth_items, stores[0].camera, desc)


def _build_source(cfg: TrainConfig, add, depth_items: list, teacher_for, generate=None) -> None:
    """Add the training / validation sets of one source (cfg.data.kind: sequence | sc_depth_pl | rectified |
    synthetic; a mix holds only the first, second and last) through ``add``."""
    d = cfg.data
    if d.kind == "sequence":
        if not d.path:
            raise ConfigError("data.path: expected a video file, image folder or dataset folder")
        seq = _open(d.path, None, d.calib)
        vpath = d.val_path or d.path
        if d.val_frames and os.path.abspath(resolve_path(vpath)) != os.path.abspath(resolve_path(d.path)):
            add(*_sequence_sets(seq, d.frames, None, cfg, teacher_for()))
            add(*_sequence_sets(_open(vpath, None, d.calib), False, d.val_frames, cfg))
        else:
            add(*_sequence_sets(seq, d.frames, d.val_frames, cfg, teacher_for()))
    elif d.kind == "sc_depth_pl":
        _build_sc_depth_pl(cfg, add, depth_items, teacher_for)
    elif d.kind == "rectified":
        _build_rectified(cfg, add)
    elif d.kind == "synthetic":
        if generate is None:
            raise ConfigError("data.kind=synthetic: needs the scene generator (build_data(..., "
                              "generate=pseudo_rgbd.synth.generate); `pseudo-rgbd train` passes it)")
        for j, s in enumerate(list(d.synth_seeds) + [d.synth_val_seed]):
            focal = d.synth_focal[j % len(d.synth_focal)] if d.synth_focal else None  # the val seed takes its turn too
            seq = _synth_sequence(generate, d, int(s), focal)
            if s == d.synth_val_seed:
                n = seq._num_frames()
                add(*_sequence_sets(seq, False, f"0:{n}", cfg))
            else:
                add(*_sequence_sets(seq, None, None, cfg, teacher_for()))
    else:
        raise ConfigError(f"data.kind = '{d.kind}': expected sequence, sc_depth_pl, synthetic, rectified or mix")


class TeacherFactory:
    """The v3 teacher of each training sequence, built once from ``v3.teacher`` (teacher.make_teacher).

    ``standin`` -> StandInTeacher(seed = train.seed, noise_length = v3.standin_noise_length) (needs sensor
    depth; tests/measurements only);
    a folder -> FolderTeacher (for data.kind sc_depth_pl, FOLDER/<scene> when that subfolder exists);
    a file -> OnnxTeacher (one session for all sequences, train.num_threads threads).
    """

    def __init__(self, cfg: TrainConfig):
        self.spec = resolve_path(cfg.v3.teacher) or ""
        if not self.spec:
            raise ConfigError("model.version = v3: key 'v3.teacher' is empty; set it (train --teacher PATH) to a depth "
                              "model .onnx, a folder of per-frame maps (.npy / 16-bit .png), or standin (tests only)")
        self.output = cfg.v3.teacher_output
        self.seed = cfg.train.seed
        self.standin_noise_length = cfg.v3.standin_noise_length
        self.threads = max(1, cfg.train.num_threads)
        self._cache = {}

    def __call__(self, scene: str | None = None):
        from .teacher import make_teacher

        p = Path(self.spec)
        key = None
        if self.spec != "standin" and p.is_dir() and scene and (p / scene).is_dir():
            key = scene
        if key not in self._cache:
            if self.spec == "standin":
                t = make_teacher(self.spec, seed=self.seed, noise_length=self.standin_noise_length)
            elif p.is_dir():
                t = make_teacher(str(p / key) if key else self.spec, self.output)
            else:
                t = make_teacher(self.spec, self.output, threads=self.threads)
            self._cache[key] = t
        return self._cache[key]

    @property
    def description(self) -> str:
        names = sorted({t.name for t in self._cache.values()})
        return ", ".join(names) or self.spec


def _build_rectified(cfg: TrainConfig, add) -> None:
    """Snippets (b, a, b) of the weakly rectified pairs of ``data.path`` (one FrameStore per pair, own K)."""
    from .v2_rectify import load_rectified_pair, read_pairs

    d = cfg.data
    if cfg.model.version == "v3":
        raise ConfigError("data.kind = rectified: model.version v3 is not supported (no pseudo depth for pairs)")
    folder = Path(resolve_path(d.path) or "")
    pairs = read_pairs(folder)
    if d.frames:
        pairs = [pairs[i] for i in parse_frames(d.frames, len(pairs))]
    from tqdm import tqdm

    for rec in tqdm(pairs, desc=f"loading {folder}", leave=False, disable=len(pairs) < 50 or not os.isatty(2)):
        img_a, img_b, K = load_rectified_pair(folder, rec)
        cam = Camera.from_K(K, img_a.shape[1], img_a.shape[0])
        imgs = np.stack([resize_image(im, d.width, d.height) for im in (img_a, img_b)])
        store = FrameStore(imgs, cam.scaled(d.width, d.height), {0: 0, 1: 1},
                           name=f"{folder}:pair{rec.pair_id}({rec.index_a},{rec.index_b})")
        add(store, [(1, 0, 1)], None, None)
    if d.val_path and d.val_frames:
        add(*_sequence_sets(_open(d.val_path, None, d.calib), False, d.val_frames, cfg))


def _synth_sequence(generate, d: DataConfig, seed: int, focal: float | None = None) -> Sequence:
    """Adapt the synth generator's output (a Sequence, or a dict/obj with images/camera) to a Sequence.
    focal: fx / width (None = the generator's default)."""
    kw = {"fx": float(focal) * d.width} if focal else {}
    out = generate(d.synth_kind, d.synth_frames, d.width, d.height, seed, moving_objects=int(d.synth_moving), **kw)
    if isinstance(out, Sequence):
        return out
    get = (lambda k: out.get(k)) if isinstance(out, dict) else (lambda k: getattr(out, k, None))
    images, camera = get("images"), get("camera")
    if images is None or camera is None:
        raise ConfigError("pseudo_rgbd.synth.generate: expected a Sequence or images + camera")
    return ArraySequence(images, camera, get("depths"), get("poses"), path=f"synth:{d.synth_kind}:{seed}")


def _read_list(root: Path, name: str) -> list[str] | None:
    for p in (root / "training" / name, root / name):
        if p.is_file():
            return [ln.strip() for ln in p.read_text().splitlines() if ln.strip()]
    return None


def _build_sc_depth_pl(cfg: TrainConfig, add, depth_items: list, teacher_for=None) -> None:
    d = cfg.data
    root = Path(resolve_path(d.path))
    tdir = root / "training"
    if not tdir.is_dir():
        raise ConfigError(f"data.path {root}: expected the sc_depth_pl layout ROOT/training/<scene>/*.jpg")
    train_scenes = _read_list(root, "train.txt")
    if train_scenes is None:
        train_scenes = sorted(p.name for p in tdir.iterdir() if p.is_dir())
    for sc in train_scenes:
        add(*_sequence_sets(JpgSceneSequence(tdir / sc), d.frames, None, cfg, teacher_for(sc) if teacher_for else None))
    for sc in _read_list(root, "val.txt") or []:
        add(*_sequence_sets(JpgSceneSequence(tdir / sc), False, "0:", cfg))
    vdir = root / "validation"
    colors = sorted(glob.glob(str(vdir / "color" / "*.jpg"))) + sorted(glob.glob(str(vdir / "color" / "*.png")))
    for f in evenly(colors, cfg.val.max_snippets):
        stem = Path(f).stem
        dfile = next((p for p in (vdir / "depth" / f"{stem}.npy", vdir / "depth" / f"{stem}.png") if p.is_file()), None)
        if dfile is None:
            continue
        depth = np.load(dfile).astype(np.float32) if dfile.suffix == ".npy" else \
            cv2.imread(str(dfile), cv2.IMREAD_UNCHANGED).astype(np.float32) / 1000.0
        rgb = cv2.cvtColor(cv2.imread(f, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        depth_items.append(DepthItem(resize_image(rgb, d.width, d.height), depth, f))


def collate(batch: list[dict]) -> dict:
    """Stack snippet dicts into a batch: tgt (B,3,h,w), refs (B,2,3,h,w), K (B,3,3), index (B,), and pseudo
    (B,1,h,w) when every snippet has one (v3); gt_depth (B,1,h,w) when any snippet has one (zeros = no
    supervision for the others: a mix of supervised and self-supervised sources)."""
    out = {"tgt": torch.stack([b["tgt"] for b in batch]), "refs": torch.stack([b["refs"] for b in batch]),
           "K": torch.stack([b["K"] for b in batch]), "index": torch.tensor([b["index"] for b in batch])}
    if batch and all("pseudo" in b for b in batch):
        out["pseudo"] = torch.stack([b["pseudo"] for b in batch])
    if any("gt_depth" in b for b in batch):
        shape = next(b["gt_depth"] for b in batch if "gt_depth" in b).shape
        out["gt_depth"] = torch.stack([b.get("gt_depth", torch.zeros(shape)) for b in batch])
    if batch and all("gt_rel" in b for b in batch):
        out["gt_rel"] = torch.stack([b["gt_rel"] for b in batch])  # (B,4,4,4): T_a<-t, T_b<-t, T_t<-a, T_t<-b
    return out
