"""Pseudo-depth sources ("teachers") for SC-DepthV3 (thesis §5.3.2).

The thesis uses LeReS, a supervised monocular depth model: its depth is visually good (correct far/near
relations, sharp boundaries) but numerically inaccurate.  pseudo-rgbd ships NO such model: the user brings
one, either as
  * ``OnnxTeacher``: any ONNX monocular depth model (``--teacher model.onnx``); input NCHW float RGB in [0,1]
    (optionally mean/std normalised), resized to the model's input size when it is fixed (else to
    ``input_size`` or the image size rounded to a multiple of 32); output relative depth or inverse depth
    (``output`` says which, e.g. MiDaS/DPT output inverse depth, LeReS depth), resized back to the image;
  * ``FolderTeacher``: a folder of precomputed maps, one per frame, ``.npy`` (float) or 16-bit ``.png``,
    matched to frames by the last number in the file name (``000123.npy``, ``frame-000123.depth.png``);
  * ``StandInTeacher``: for tests and measurements only, a stand-in built from the sensor depth, distorted to
    be "visually good but numerically inaccurate": per image a random monotonic scale-and-shift in inverse
    depth, Gaussian blur and multiplicative noise.  It needs sensor depth and is NOT a real teacher.

Every teacher returns a depth-like map: float32 (H,W) at the frame's image size, larger = farther, arbitrary
positive scale (normalised to median 1), 0 = invalid.  Inverse-depth outputs are converted with
1 / max(inv, 1e-3 * max(inv)).  The V3 losses only use ratios and normals of it (both scale-invariant).
"""

from __future__ import annotations

import re
from abc import ABC, abstractmethod
from pathlib import Path

import numpy as np

from ..errors import ModelError, SequenceError
from ..io.frame import FrameData

OUTPUT_KINDS = ("depth", "inverse_depth")
INV_FLOOR = 1e-3  # inverse depth below this fraction of the image's maximum is clamped (sky / far / negative)


def to_depth_like(raw: np.ndarray, output: str) -> np.ndarray:
    """Raw teacher output -> float32 depth-like map (larger = farther), median 1, 0 = invalid."""
    if output not in OUTPUT_KINDS:
        raise ValueError(f"teacher output must be one of {OUTPUT_KINDS}, got {output!r}")
    a = np.asarray(raw, dtype=np.float64)
    finite = np.isfinite(a)
    if output == "inverse_depth":
        mx = np.max(a[finite]) if finite.any() else 0.0
        if mx <= 0:
            return np.zeros(a.shape, np.float32)
        d = 1.0 / np.maximum(np.where(finite, a, mx), INV_FLOOR * mx)
    else:
        d = np.where(finite & (a > 0), a, 0.0)
    valid = d > 0
    if not valid.any():
        return np.zeros(a.shape, np.float32)
    return (d / np.median(d[valid])).astype(np.float32)


class Teacher(ABC):
    """A source of pseudo depth for a frame."""

    name: str = "teacher"

    @abstractmethod
    def predict(self, frame: FrameData) -> np.ndarray:
        """Depth-like (H,W) float32 map at the frame's image size (larger = farther, 0 = invalid)."""

    def __call__(self, frame: FrameData) -> np.ndarray:
        return self.predict(frame)


# ----------------------------------------------------------------------------- ONNX
class OnnxTeacher(Teacher):
    """A user-supplied ONNX monocular depth model (first input NCHW RGB, first output the map)."""

    def __init__(self, path: str | Path, output: str = "inverse_depth", input_size: tuple[int, int] | None = None,
                 mean: tuple | None = None, std: tuple | None = None, threads: int = 2):
        import onnxruntime as ort

        self.path = Path(path)
        if not self.path.is_file():
            raise ModelError(f"teacher {self.path}: not found (expected an ONNX depth model file)")
        if output not in OUTPUT_KINDS:
            raise ModelError(f"teacher {self.path}: output '{output}': expected one of {OUTPUT_KINDS}")
        so = ort.SessionOptions()
        so.intra_op_num_threads = int(threads)
        try:
            self.sess = ort.InferenceSession(str(self.path), so, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises its own exception types
            raise ModelError(f"teacher {self.path}: cannot load ONNX model ({str(e).splitlines()[0]})") from None
        inp = self.sess.get_inputs()[0]
        shape = list(inp.shape)
        if len(shape) != 4 or (isinstance(shape[1], int) and shape[1] != 3):
            raise ModelError(f"teacher {self.path}: input '{inp.name}' shape {shape}: expected N x 3 x H x W")
        self.input_name = inp.name
        fixed = isinstance(shape[2], int) and isinstance(shape[3], int) and shape[2] > 0 and shape[3] > 0
        self.fixed_size = (int(shape[3]), int(shape[2])) if fixed else None  # (w, h)
        self.input_size = input_size
        self.output = output
        self.mean = None if mean is None else np.asarray(mean, np.float32).reshape(1, 3, 1, 1)
        self.std = None if std is None else np.asarray(std, np.float32).reshape(1, 3, 1, 1)
        self.name = f"onnx:{self.path.name}"

    def _size_for(self, w: int, h: int) -> tuple[int, int]:
        if self.fixed_size is not None:
            return self.fixed_size
        if self.input_size is not None:
            return tuple(self.input_size)
        return max(32, int(round(w / 32)) * 32), max(32, int(round(h / 32)) * 32)

    def predict_raw(self, rgb: np.ndarray) -> np.ndarray:
        """Raw model output (H,W) float32 at the image size."""
        import cv2

        h, w = rgb.shape[:2]
        sw, sh = self._size_for(w, h)
        x = cv2.resize(rgb, (sw, sh), interpolation=cv2.INTER_AREA if sw < w else cv2.INTER_LINEAR)
        x = x.astype(np.float32).transpose(2, 0, 1)[None] / 255.0
        if self.mean is not None:
            x = x - self.mean
        if self.std is not None:
            x = x / self.std
        y = np.asarray(self.sess.run(None, {self.input_name: x})[0], np.float32)
        y = np.squeeze(y)
        if y.ndim != 2:
            raise ModelError(f"teacher {self.path}: output shape {list(np.shape(y))}: expected 1 x 1 x H x W or H x W")
        return cv2.resize(y, (w, h), interpolation=cv2.INTER_LINEAR)

    def predict(self, frame: FrameData) -> np.ndarray:
        return to_depth_like(self.predict_raw(frame.image), self.output)


# ----------------------------------------------------------------------------- folder
_NUM = re.compile(r"(\d+)")


class FolderTeacher(Teacher):
    """Precomputed maps ``<folder>/*{.npy,.png}``; frame index = last number in the file name."""

    def __init__(self, folder: str | Path, output: str = "depth"):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise SequenceError(f"teacher folder {self.folder}: not found")
        if output not in OUTPUT_KINDS:
            raise SequenceError(f"teacher folder {self.folder}: output '{output}': expected one of {OUTPUT_KINDS}")
        self.output = output
        self.files: dict[int, Path] = {}
        for p in sorted(self.folder.iterdir()):
            if p.suffix.lower() not in (".npy", ".png"):
                continue
            nums = _NUM.findall(p.name)
            if nums:
                self.files.setdefault(int(nums[-1]), p)
        if not self.files:
            raise SequenceError(f"teacher folder {self.folder}: no .npy or .png maps with a frame number in the name")
        self.name = f"folder:{self.folder}"

    def load_raw(self, index: int) -> np.ndarray:
        import cv2

        p = self.files.get(int(index))
        if p is None:
            raise SequenceError(f"teacher folder {self.folder}: no map for frame {index} "
                                f"(expected a .npy/.png whose name ends in the number {index})")
        if p.suffix.lower() == ".npy":
            a = np.load(p)
        else:
            a = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if a is None or a.ndim != 2:
                raise SequenceError(f"teacher map {p}: expected a single-channel (16-bit) PNG")
        a = np.squeeze(np.asarray(a, np.float32))
        if a.ndim != 2:
            raise SequenceError(f"teacher map {p}: shape {list(a.shape)}: expected H x W")
        return a

    def predict(self, frame: FrameData) -> np.ndarray:
        import cv2

        a = self.load_raw(frame.index)
        h, w = frame.image.shape[:2]
        if a.shape != (h, w):
            a = cv2.resize(a, (w, h), interpolation=cv2.INTER_NEAREST)
        return to_depth_like(a, self.output)


# ----------------------------------------------------------------------------- stand-in (tests only)
def fill_holes_nearest(depth: np.ndarray) -> np.ndarray:
    """Copy of depth with every invalid (<= 0 / non-finite) pixel set to its nearest valid pixel."""
    import cv2

    d = np.asarray(depth, np.float32)
    valid = np.isfinite(d) & (d > 0)
    if valid.all() or not valid.any():
        return np.where(valid, d, 0).astype(np.float32)
    src = np.where(valid, 0, 255).astype(np.uint8)  # zeros = valid seeds
    _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    ys, xs = np.nonzero(valid)
    lut = np.zeros(labels.max() + 1, np.float32)
    lut[labels[ys, xs]] = d[ys, xs]
    return lut[labels]


class StandInTeacher(Teacher):
    """Stand-in pseudo depth from the SENSOR depth (tests and measurements only; users bring a real teacher).

    Per frame (seeded by ``seed`` and the frame index): holes filled with the nearest valid depth;
    inverse depth q = 1/D is mapped to s*q + c*median(q) with s ~ U(scale_range), c ~ U(shift_range) (a
    monotonic scale-and-shift, as the affine-invariant outputs of MiDaS/LeReS-like models), Gaussian blur of
    ``blur_sigma`` px (at 640 px width), multiplicative log-normal noise of std ``noise``; returned as depth.
    ``noise_length`` (px at 640 px width): the noise is a smooth field varying over about this distance, as the
    low-frequency errors of a real network; 0 = independent per pixel, which leaves no usable surface normal
    (7-Scenes at 160x128, median angle to the sensor depth's normals: 31.5 deg with 3 % per-pixel noise, 12 deg
    with noise_length 160, 9.5 deg without noise).
    Ordinal relations of the sensor depth survive except where blur/noise flip near-equal pairs; values do not.
    """

    def __init__(self, seed: int = 0, scale_range=(0.5, 2.0), shift_range=(0.3, 1.0), blur_sigma: float = 2.0,
                 noise: float = 0.03, noise_length: float = 0.0):
        self.seed = int(seed)
        self.scale_range, self.shift_range = tuple(scale_range), tuple(shift_range)
        self.blur_sigma, self.noise = float(blur_sigma), float(noise)
        self.noise_length = float(noise_length)
        self.name = "standin"

    def from_depth(self, depth: np.ndarray, index: int = 0) -> np.ndarray:
        import cv2

        d = np.asarray(depth, np.float32)
        if not (np.isfinite(d) & (d > 0)).any():
            raise SequenceError(f"stand-in teacher: frame {index} has no valid sensor depth")
        rng = np.random.default_rng([self.seed, int(index)])
        q = 1.0 / fill_holes_nearest(d).astype(np.float64)
        s = rng.uniform(*self.scale_range)
        c = rng.uniform(*self.shift_range)
        q = s * q + c * np.median(q)
        if self.blur_sigma > 0:
            sigma = self.blur_sigma * d.shape[1] / 640.0
            q = cv2.GaussianBlur(q, (0, 0), sigmaX=sigma, sigmaY=sigma, borderType=cv2.BORDER_REPLICATE)
        if self.noise > 0:
            h, w = q.shape
            if self.noise_length > 0:  # white noise on a coarse grid, bicubically upsampled: a smooth field
                step = max(self.noise_length * w / 640.0, 1.0)
                coarse = rng.normal(0.0, self.noise, (int(np.ceil(h / step)) + 1, int(np.ceil(w / step)) + 1))
                field = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC)
            else:
                field = rng.normal(0.0, self.noise, q.shape)
            q = q * np.exp(field)
        return to_depth_like(q, "inverse_depth")

    def predict(self, frame: FrameData) -> np.ndarray:
        import cv2

        if frame.depth is None:
            raise SequenceError(f"stand-in teacher: frame {frame.index} has no sensor depth "
                                f"(the stand-in needs RGB-D data; use --teacher model.onnx or a folder)")
        d = frame.depth
        h, w = frame.image.shape[:2]
        if d.shape != (h, w):
            d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
        return self.from_depth(d, frame.index)


# ----------------------------------------------------------------------------- factory and cache
def make_teacher(spec: str, output: str = "inverse_depth", **kw) -> Teacher:
    """``standin`` -> StandInTeacher(**kw); a directory -> FolderTeacher; a file -> OnnxTeacher(**kw)."""
    if not spec:
        raise ModelError("v3 needs a pseudo-depth teacher: set v3.teacher to model.onnx, a folder of maps, or standin")
    if spec == "standin":
        return StandInTeacher(**kw)
    p = Path(spec)
    if p.is_dir():
        return FolderTeacher(p, output)
    if p.suffix.lower() == ".onnx" or p.is_file():
        return OnnxTeacher(p, output, **kw)
    raise ModelError(f"teacher {spec}: not found (expected model.onnx, a folder of .npy/.png maps, or 'standin')")
