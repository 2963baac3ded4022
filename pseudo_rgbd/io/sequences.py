"""Sequence readers behind one entry point, ``open_sequence(path, frames, calib)``.

Formats, detected from the path:
- video file (.mp4 .avi .mkv .mov .m4v .webm), read with cv2.VideoCapture; timestamps index / fps;
- TUM RGB-D folder (``rgb.txt``; optional ``depth.txt``, ``groundtruth.txt``);
- KITTI odometry sequence (``sequences/XX`` with ``image_2`` or ``image_0``, ``calib.txt``,
  ``times.txt``; ground truth ``../../poses/XX.txt``), or its ``image_k`` folder itself;
- 7-Scenes frame folder (``frame-XXXXXX.color.{jpg,png}``, ``.depth.png`` mm, ``.pose.txt``);
- image folder (png/jpg/jpeg/bmp, natural sort: 2.png < 10.png); timestamps index / fps.

Frames are loaded lazily, one at a time. An unreadable frame inside a sequence is skipped with a
warning naming it while iterating (indexing it raises SequenceError); ``FrameData.index`` is the
source index, so consumers associate by it. Bad paths raise SequenceError, bad calibration
CalibrationError.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ..camera import Camera
from ..camera.calib import load_calibration
from ..errors import SequenceError
from ..geometry.transforms import quat_to_rot
from .frame import FrameData, Sequence

VIDEO_EXTS = (".mp4", ".avi", ".mkv", ".mov", ".m4v", ".webm")
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")
DEFAULT_FPS = 30.0  # timestamps of an image folder / video without a usable fps
KITTI_FPS = 10.0  # KITTI odometry frame rate, used when times.txt is missing or short
KITTI_DEPTH_FACTOR = 256.0  # depth_N/ PNG units per metre (the KITTI depth benchmark's 16-bit scale)
SEVENSCENES_FPS = 30.0  # 7-Scenes has no timestamps: index / 30 s
TUM_MAX_DT = 0.02  # s, max |t_rgb - t_depth| to associate (TUM associate.py default)
TUM_GT_MAX_GAP = 0.1  # s, max gap between the two ground-truth samples interpolated around a frame
TUM_DEPTH_FACTOR = 5000.0  # TUM depth PNG units per metre
TUM_ASSOCIATIONS = "associations.txt"  # TUM associate.py output (rgb first); when present its pairs are the frames
SEVENSCENES_DEPTH_FACTOR = 1000.0  # 7-Scenes depth PNG is in millimetres
FOLDER_CALIB_NAMES = ("calib.yaml", "cam.yaml", "cam.txt", "camera-intrinsics.txt")


class _UnreadableFrame(SequenceError):
    """One frame cannot be read; iteration skips it with a warning."""


# ----------------------------------------------------------------------------- helpers


def natural_key(name: str) -> list:
    """Sort key so that 'img2.png' < 'img10.png'."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


def _read_rgb(path: Path) -> np.ndarray | None:
    """(H,W,3) uint8 RGB of an image file (grayscale replicated), or None when unreadable."""
    import cv2

    if not path.is_file():
        return None
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        return None
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _image_size(path: Path) -> tuple[int, int] | None:
    img = _read_rgb(path)
    return None if img is None else (img.shape[1], img.shape[0])


def _read_depth(path: Path, units_per_metre: float, size: tuple[int, int] | None) -> np.ndarray | None:
    """(H,W) float32 metres of a 16-bit depth PNG (0 and 65535 = invalid -> 0), resized (nearest)
    to ``size`` = (W,H) when it differs; None when the file is missing, with a warning if unreadable."""
    import cv2

    if not path.is_file():
        return None
    raw = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if raw is None or raw.ndim != 2:
        warnings.warn(f"{path}: cannot be read as a single-channel depth image; frame has no depth", stacklevel=3)
        return None
    depth = raw.astype(np.float32) / np.float32(units_per_metre)
    if raw.dtype == np.uint16:
        depth[raw == 65535] = 0.0
    depth[~np.isfinite(depth)] = 0.0
    if size is not None and (depth.shape[1], depth.shape[0]) != tuple(size):
        depth = cv2.resize(depth, tuple(size), interpolation=cv2.INTER_NEAREST)
    return depth


def _list_images(folder: Path) -> list[Path]:
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_EXTS]
    return sorted(files, key=lambda p: natural_key(p.name))


def _camera(calib: str | Path | None, folder_candidates: list[Path], size: tuple[int, int],
            **kw) -> Camera | None:
    """Camera from --calib if given, else from the first existing candidate file, else None."""
    if calib is not None:
        return load_calibration(calib, image_size=size, **kw)
    for c in folder_candidates:
        if c.is_file():
            return load_calibration(c, image_size=size, **kw)
    return None


def _slerp_T(Ta: np.ndarray, Tb: np.ndarray, qa: np.ndarray, qb: np.ndarray, s: float) -> np.ndarray:
    """Pose between Ta (s=0) and Tb (s=1): linear translation, spherical rotation interpolation."""
    qa, qb = qa / np.linalg.norm(qa), qb / np.linalg.norm(qb)
    d = float(np.dot(qa, qb))
    if d < 0.0:
        qb, d = -qb, -d
    if d > 0.9995:
        q = qa + s * (qb - qa)
    else:
        th = np.arccos(min(d, 1.0))
        q = (np.sin((1 - s) * th) * qa + np.sin(s * th) * qb) / np.sin(th)
    T = np.eye(4)
    T[:3, :3] = quat_to_rot(q / np.linalg.norm(q))
    T[:3, 3] = (1 - s) * Ta[:3, 3] + s * Tb[:3, 3]
    return T


def _check_frame_size(img: np.ndarray, size: tuple[int, int], what: str) -> None:
    if (img.shape[1], img.shape[0]) != tuple(size):
        raise _UnreadableFrame(f"{what}: size {img.shape[1]}x{img.shape[0]} differs from the sequence's "
                               f"{size[0]}x{size[1]}; skipped")


class _LazySequence(Sequence):
    """Sequence whose iteration skips unreadable frames with a warning naming each."""

    def __iter__(self) -> Iterator[FrameData]:
        for i in self.indices:
            try:
                yield self._load(i)
            except _UnreadableFrame as e:
                warnings.warn(str(e), stacklevel=2)
                self.unreadable.append({"index": int(i), "reason": str(e)})

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.path!r}, {len(self)} frames)"


# ----------------------------------------------------------------------------- image folder


class ImageFolderSequence(_LazySequence):
    """Images of one folder in natural order; timestamps index / fps (fps from calib, else 30).

    Camera: --calib, else calib.yaml / cam.yaml / cam.txt / camera-intrinsics.txt in the folder, else None.
    """

    def __init__(self, path: str | Path, calib: str | Path | None = None, fps: float | None = None):
        super().__init__()
        self.path = str(path)
        folder = Path(path)
        self.files = _list_images(folder)
        if not self.files:
            raise SequenceError(f"{folder}: no images found (expected {'/'.join(e[1:] for e in IMAGE_EXTS)} files)")
        self.size = _first_size(self.files, folder)
        self.camera = _camera(calib, [folder / n for n in FOLDER_CALIB_NAMES], self.size)
        self.fps = float(fps or (self.camera.fps if self.camera and self.camera.fps else DEFAULT_FPS))

    def _num_frames(self) -> int:
        return len(self.files)

    def _load(self, i: int) -> FrameData:
        img = _read_rgb(self.files[i])
        if img is None:
            raise _UnreadableFrame(f"{self.files[i]}: frame {i} cannot be read as an image; skipped")
        _check_frame_size(img, self.size, f"{self.files[i]} (frame {i})")
        return FrameData(index=i, timestamp=i / self.fps, image=img)


def _first_size(files: list[Path], where: Path) -> tuple[int, int]:
    """Size (W,H) of the first readable image of ``files`` (warns about unreadable ones before it)."""
    for f in files[:20]:
        s = _image_size(f)
        if s is not None:
            return s
        warnings.warn(f"{f}: cannot be read as an image", stacklevel=3)
    raise SequenceError(f"{where}: none of the first images can be read (expected readable "
                        f"{'/'.join(e[1:] for e in IMAGE_EXTS)} images)")


# ----------------------------------------------------------------------------- 7-Scenes


class SevenScenesSequence(_LazySequence):
    """7-Scenes frames ``frame-XXXXXX.color.{jpg,png}`` with ``.depth.png`` (mm, 0/65535 invalid)
    and ``.pose.txt`` (camera-to-world 4x4); timestamps number / 30 s.

    Camera: --calib, else camera-intrinsics.txt in the folder or its parent, else None.
    """

    _COLOR = re.compile(r"^(frame-(\d+))\.color\.(jpg|jpeg|png)$", re.IGNORECASE)

    def __init__(self, path: str | Path, calib: str | Path | None = None):
        super().__init__()
        self.path = str(path)
        folder = Path(path)
        items = []
        for p in folder.iterdir():
            m = self._COLOR.match(p.name)
            if m:
                items.append((int(m.group(2)), folder / m.group(1), p))
        if not items:
            raise SequenceError(f"{folder}: no 7-Scenes colour frames (expected frame-XXXXXX.color.jpg/png)")
        items.sort()
        self.numbers = [n for n, _, _ in items]
        self.prefixes = [pre for _, pre, _ in items]
        self.color_files = [c for _, _, c in items]
        self.size = _first_size(self.color_files, folder)
        self.camera = _camera(calib, [folder / "camera-intrinsics.txt", folder.parent / "camera-intrinsics.txt"],
                              self.size)
        self.depth_factor = (self.camera.depth_map_factor if self.camera and self.camera.depth_map_factor
                             else SEVENSCENES_DEPTH_FACTOR)

    def _num_frames(self) -> int:
        return len(self.color_files)

    def _pose(self, i: int) -> np.ndarray | None:
        f = Path(str(self.prefixes[i]) + ".pose.txt")
        if not f.is_file():
            return None
        try:
            T = np.loadtxt(f, dtype=np.float64)
        except ValueError:
            T = None
        if T is None or T.shape != (4, 4):
            raise SequenceError(f"{f}: expected a 4x4 matrix of numbers (camera-to-world pose)")
        if not np.all(np.isfinite(T)):
            warnings.warn(f"{f}: pose has non-finite values (tracking lost); frame {i} has no ground truth",
                          stacklevel=3)
            return None
        return T

    def _load(self, i: int) -> FrameData:
        img = _read_rgb(self.color_files[i])
        if img is None:
            raise _UnreadableFrame(f"{self.color_files[i]}: frame {i} cannot be read as an image; skipped")
        _check_frame_size(img, self.size, f"{self.color_files[i]} (frame {i})")
        depth = (_read_depth(Path(str(self.prefixes[i]) + ".depth.png"), self.depth_factor, self.size)
                 if self.read_depth else None)
        if depth is not None and self.camera is not None:
            depth = self.camera.register_depth(depth)
        return FrameData(index=i, timestamp=self.numbers[i] / SEVENSCENES_FPS, image=img, depth=depth,
                         pose_gt=self._pose(i))

    def gt_poses(self) -> np.ndarray | None:
        """(N,4,4) T_wc of the selected frames (NaN rows where a pose is missing), None if none at all."""
        return _stack_poses([self._pose(i) for i in self.indices])


def _stack_poses(poses: list[np.ndarray | None]) -> np.ndarray | None:
    if not poses or all(p is None for p in poses):
        return None
    nan = np.full((4, 4), np.nan)
    return np.stack([nan if p is None else p for p in poses]).astype(np.float64)


# ----------------------------------------------------------------------------- KITTI


class KittiSequence(_LazySequence):
    """KITTI odometry sequence folder ``sequences/XX`` (image_2 preferred, else image_0).

    Frames are the images present (times.txt and the pose file may list more). Timestamps from
    times.txt (by image number), else number / 10. Camera: --calib, else calib.txt (P2 for image_2,
    P0 for image_0). Ground truth: ``../../poses/XX.txt`` (poses of the left grey camera cam0). Depth, where a
    ``depth_N/`` folder sits beside ``image_N/`` (the generator writes one; KITTI itself has none): 16-bit PNGs of
    the same names, metres x KITTI_DEPTH_FACTOR, 0 = none, for ``--depth sensor``.
    """

    def __init__(self, path: str | Path, calib: str | Path | None = None, image_dir: str | None = None):
        super().__init__()
        seq = Path(path)
        self.path = str(path)
        if image_dir is None:
            for name in ("image_2", "image_0"):
                if (seq / name).is_dir() and _list_images(seq / name):
                    image_dir = name
                    break
            else:
                raise SequenceError(f"{seq}: KITTI sequence without images (expected image_2/ or image_0/ with PNGs)")
        self.image_dir = seq / image_dir
        self.files = _list_images(self.image_dir)
        if not self.files:
            raise SequenceError(f"{self.image_dir}: no images found (expected KITTI PNGs 000000.png ...)")
        try:
            self.numbers = [int(p.stem) for p in self.files]
        except ValueError:
            bad = next(p for p in self.files if not p.stem.isdigit())
            raise SequenceError(f"{bad}: expected KITTI image names 000000.png, 000001.png, ...") from None
        self.size = _first_size(self.files, self.image_dir)
        cam_id = int(image_dir[-1]) if image_dir[-1].isdigit() else 0
        self.camera = _camera(calib, [seq / "calib.txt"], self.size, kitti_camera=cam_id)
        self.times = self._read_times(seq / "times.txt")
        self.poses_file = seq.parent.parent / "poses" / f"{seq.name}.txt"
        self._poses = _read_kitti_poses(self.poses_file) if self.poses_file.is_file() else None
        depth_dir = seq / f"depth_{cam_id}"
        self.depth_dir = depth_dir if depth_dir.is_dir() else None

    def has_depth(self) -> bool:
        """A depth_N/ folder beside the images (a frame without its depth PNG is tracked without depth)."""
        return self.depth_dir is not None

    def _read_times(self, f: Path) -> np.ndarray | None:
        if not f.is_file():
            return None
        try:
            t = np.loadtxt(f, dtype=np.float64, ndmin=1)
        except ValueError:
            raise SequenceError(f"{f}: expected one timestamp (seconds) per line") from None
        if len(t) <= max(self.numbers):
            warnings.warn(f"{f}: {len(t)} timestamps for images up to {max(self.numbers)}; "
                          f"using number / {KITTI_FPS:g} s beyond", stacklevel=3)
        return t

    def _num_frames(self) -> int:
        return len(self.files)

    def _time(self, i: int) -> float:
        n = self.numbers[i]
        if self.times is not None and n < len(self.times):
            return float(self.times[n])
        return n / KITTI_FPS

    def _pose(self, i: int) -> np.ndarray | None:
        n = self.numbers[i]
        if self._poses is None or n >= len(self._poses):
            return None
        return self._poses[n].copy()

    def _load(self, i: int) -> FrameData:
        img = _read_rgb(self.files[i])
        if img is None:
            raise _UnreadableFrame(f"{self.files[i]}: frame {i} cannot be read as an image; skipped")
        _check_frame_size(img, self.size, f"{self.files[i]} (frame {i})")
        depth = None
        if self.depth_dir is not None and self.read_depth:
            depth = _read_depth(self.depth_dir / self.files[i].name, KITTI_DEPTH_FACTOR, self.size)
        return FrameData(index=i, timestamp=self._time(i), image=img, depth=depth, pose_gt=self._pose(i))

    def gt_poses(self) -> np.ndarray | None:
        """(N,4,4) T_wc of the selected frames (NaN rows beyond the pose file), or None without poses."""
        if self._poses is None:
            return None
        return _stack_poses([self._pose(i) for i in self.indices])


def _read_kitti_poses(f: Path) -> np.ndarray:
    """(N,4,4) poses of a KITTI pose file (12 numbers per line, row-major 3x4 T_wc)."""
    rows = []
    for ln, line in enumerate(f.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            vals = [float(x) for x in line.split()]
        except ValueError:
            vals = []
        if len(vals) != 12:
            raise SequenceError(f"{f}: line {ln}: expected 12 numbers (row-major 3x4 pose)")
        rows.append(vals)
    P = np.zeros((len(rows), 4, 4))
    P[:, :3, :] = np.asarray(rows).reshape(-1, 3, 4)
    P[:, 3, 3] = 1.0
    return P


# ----------------------------------------------------------------------------- TUM RGB-D


def read_tum_list(f: Path) -> tuple[np.ndarray, list[str]]:
    """Stamps (N,) and the rest of each line of a TUM list file (rgb.txt, depth.txt); '#' comments."""
    stamps, rest = [], []
    for ln, line in enumerate(f.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split(None, 1)
        try:
            stamps.append(float(parts[0]))
        except ValueError:
            raise SequenceError(f"{f}: line {ln}: expected 'timestamp filename', got '{s[:60]}'") from None
        if len(parts) < 2:
            raise SequenceError(f"{f}: line {ln}: expected 'timestamp filename', got '{s[:60]}'")
        rest.append(parts[1].strip())
    return np.asarray(stamps, dtype=np.float64), rest


def associate(a: np.ndarray, b: np.ndarray, max_dt: float = TUM_MAX_DT) -> dict[int, int]:
    """One-to-one nearest-timestamp matches {i_a: i_b} with |a-b| < max_dt, greedy by smallest
    difference first (as TUM's associate.py, offset 0)."""
    order = np.argsort(b, kind="stable")
    bs = b[order]
    cands = []
    for i, t in enumerate(a):
        lo, hi = np.searchsorted(bs, t - max_dt, "left"), np.searchsorted(bs, t + max_dt, "right")
        for k in range(lo, hi):
            d = abs(t - bs[k])
            if d < max_dt:
                cands.append((d, i, int(order[k])))
    cands.sort()
    used_a, used_b, out = set(), set(), {}
    for _, i, j in cands:
        if i not in used_a and j not in used_b:
            used_a.add(i)
            used_b.add(j)
            out[i] = j
    return out


@dataclass
class _TumGroundTruth:
    stamps: np.ndarray  # (M,) seconds, sorted
    t: np.ndarray  # (M,3) positions
    q: np.ndarray  # (M,4) qx qy qz qw

    def pose_at(self, t: float, max_dt: float, max_gap: float) -> np.ndarray | None:
        """T_wc at time t: interpolated between the bracketing samples if they are <= max_gap apart,
        else the nearest sample within max_dt, else None."""
        s = self.stamps
        j = int(np.searchsorted(s, t))
        Ts = lambda k: _pose_from(self.t[k], self.q[k])  # noqa: E731
        if 0 < j < len(s) and s[j] - s[j - 1] <= max_gap:
            w = (t - s[j - 1]) / (s[j] - s[j - 1]) if s[j] > s[j - 1] else 0.0
            return _slerp_T(Ts(j - 1), Ts(j), self.q[j - 1], self.q[j], float(w))
        near = [k for k in (j - 1, j) if 0 <= k < len(s)]
        if not near:
            return None
        k = min(near, key=lambda k: abs(s[k] - t))
        return Ts(k) if abs(s[k] - t) < max_dt else None


def _pose_from(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = quat_to_rot(q / np.linalg.norm(q))
    T[:3, 3] = t
    return T


def _read_tum_gt(f: Path) -> _TumGroundTruth:
    rows = []
    for ln, line in enumerate(f.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        try:
            vals = [float(x) for x in s.replace(",", " ").split()]
        except ValueError:
            vals = []
        if len(vals) != 8:
            raise SequenceError(f"{f}: line {ln}: expected 'timestamp tx ty tz qx qy qz qw'")
        rows.append(vals)
    if not rows:
        raise SequenceError(f"{f}: no poses (expected lines 'timestamp tx ty tz qx qy qz qw')")
    a = np.asarray(rows)
    a = a[np.argsort(a[:, 0], kind="stable")]
    return _TumGroundTruth(a[:, 0], a[:, 1:4], a[:, 4:8])


def read_tum_associations(f: Path) -> tuple[np.ndarray, list[str], list[str]]:
    """(rgb stamps, rgb names, depth names) of an associations.txt (TUM associate.py output, as ORB-SLAM2's
    rgbd_tum reads it): lines 'rgb_stamp rgb/x.png depth_stamp depth/y.png'; '#' comments."""
    stamps, rgb, depth = [], [], []
    for ln, line in enumerate(f.read_text().splitlines(), 1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        parts = s.split()
        try:
            if len(parts) != 4:
                raise ValueError
            stamps.append(float(parts[0]))
            float(parts[2])
        except ValueError:
            raise SequenceError(f"{f}: line {ln}: expected 'rgb_timestamp rgb_file depth_timestamp depth_file', "
                                f"got '{s[:60]}'") from None
        rgb.append(parts[1])
        depth.append(parts[3])
    return np.asarray(stamps, dtype=np.float64), rgb, depth


class TUMSequence(_LazySequence):
    """TUM RGB-D folder: every entry of rgb.txt is a frame (timestamp = its stamp); depth from
    depth.txt associated within 0.02 s (else None), /5000 -> metres (or the calib's DepthMapFactor);
    ground truth from groundtruth.txt interpolated at the rgb stamp (else None). With an associations.txt
    (TUM's associate.py output, rgb first), its pairs are the frames, as ORB-SLAM2 reads them.

    Camera: --calib, else calib.yaml / cam.yaml in the folder, else None (no TUM default assumed).
    """

    def __init__(self, path: str | Path, calib: str | Path | None = None, max_dt: float = TUM_MAX_DT,
                 gt_max_gap: float = TUM_GT_MAX_GAP):
        super().__init__()
        folder = Path(path)
        self.path = str(path)
        listed = folder / TUM_ASSOCIATIONS
        dnames = None  # depth files paired by the associations file, else associated from depth.txt below
        if listed.is_file():
            self.stamps, names, dnames = read_tum_associations(listed)
        else:
            listed = folder / "rgb.txt"
            self.stamps, names = read_tum_list(listed)
        if len(self.stamps) == 0:
            raise SequenceError(f"{listed}: no frames (expected lines 'timestamp rgb/xxx.png')")
        self.rgb_files = [folder / n for n in names]
        self.depth_files: list[Path | None] = [None] * len(self.rgb_files)
        if dnames is not None:
            self.depth_files = [folder / n for n in dnames]
        elif (folder / "depth.txt").is_file():
            dstamps, dnames = read_tum_list(folder / "depth.txt")
            for i, j in associate(self.stamps, dstamps, max_dt).items():
                self.depth_files[i] = folder / dnames[j]
        self.size = _first_size(self.rgb_files, listed)
        self.camera = _camera(calib, [folder / "calib.yaml", folder / "cam.yaml"], self.size)
        self.depth_factor = (self.camera.depth_map_factor if self.camera and self.camera.depth_map_factor
                             else TUM_DEPTH_FACTOR)
        self._gt = _read_tum_gt(folder / "groundtruth.txt") if (folder / "groundtruth.txt").is_file() else None
        self.max_dt, self.gt_max_gap = max_dt, gt_max_gap

    def _num_frames(self) -> int:
        return len(self.rgb_files)

    def has_depth(self) -> bool:
        """Any selected frame with a depth partner in depth.txt (frames without one are tracked without depth)."""
        return any(self.depth_files[i] is not None for i in self.indices)

    def _pose(self, i: int) -> np.ndarray | None:
        return None if self._gt is None else self._gt.pose_at(float(self.stamps[i]), self.max_dt, self.gt_max_gap)

    def _load(self, i: int) -> FrameData:
        img = _read_rgb(self.rgb_files[i])
        if img is None:
            raise _UnreadableFrame(f"{self.rgb_files[i]}: frame {i} cannot be read as an image; skipped")
        _check_frame_size(img, self.size, f"{self.rgb_files[i]} (frame {i})")
        df = self.depth_files[i] if self.read_depth else None
        depth = None if df is None else _read_depth(df, self.depth_factor, self.size)
        if depth is not None and self.camera is not None:
            depth = self.camera.register_depth(depth)
        if df is not None and not df.is_file():
            warnings.warn(f"{df}: depth file listed in depth.txt is missing; frame {i} has no depth", stacklevel=2)
        return FrameData(index=i, timestamp=float(self.stamps[i]), image=img, depth=depth, pose_gt=self._pose(i))

    def gt_poses(self) -> np.ndarray | None:
        """(N,4,4) T_wc at the selected frames' stamps (NaN rows outside the ground truth), or None."""
        if self._gt is None:
            return None
        return _stack_poses([self._pose(i) for i in self.indices])


# ----------------------------------------------------------------------------- video


class VideoSequence(_LazySequence):
    """Video file read with cv2.VideoCapture; timestamps index / fps (the video's fps, else the
    calib's, else 30). Iteration decodes sequentially (streaming); indexing seeks.

    The frame count the container reports is checked by decoding its last frame; if that fails
    (truncated file) the decodable frames are counted and a warning says so.
    """

    def __init__(self, path: str | Path, calib: str | Path | None = None):
        super().__init__()
        import cv2

        self.path = str(path)
        cap = self._open()
        try:
            ok, frame = cap.read()
            if not ok or frame is None:
                raise SequenceError(f"{path}: no frame can be decoded (expected a readable video; file truncated "
                                    "or codec unsupported?)")
            self.size = (frame.shape[1], frame.shape[0])
            fps = cap.get(cv2.CAP_PROP_FPS)
            reported = cap.get(cv2.CAP_PROP_FRAME_COUNT)
            self.reported_frames = int(reported) if np.isfinite(reported) and reported > 0 else 0
            self._n = self._count_frames(cap)
        finally:
            cap.release()
        self.camera = load_calibration(calib, image_size=self.size) if calib is not None else None
        if np.isfinite(fps) and 0 < fps < 1000:
            self.fps = float(fps)
        else:
            self.fps = float(self.camera.fps) if self.camera and self.camera.fps else DEFAULT_FPS
        self._cap = None  # random-access capture, opened on first indexing
        self._pos = -1  # index of the frame the random-access capture reads next

    def _open(self):
        import cv2

        if not Path(self.path).is_file():
            raise SequenceError(f"{self.path}: no such video file")
        cap = cv2.VideoCapture(self.path)
        if not cap.isOpened():
            raise SequenceError(f"{self.path}: cannot be opened as a video (expected {'/'.join(VIDEO_EXTS)} "
                                "readable by OpenCV/FFmpeg; file truncated or codec unsupported?)")
        return cap

    def _count_frames(self, cap) -> int:
        import cv2

        n = self.reported_frames
        if n > 0:
            cap.set(cv2.CAP_PROP_POS_FRAMES, n - 1)
            ok, _ = cap.read()
            if ok:
                return n
        scan = self._open()  # count the decodable frames from the start with a fresh capture
        count = 0
        try:
            while scan.grab():
                count += 1
        finally:
            scan.release()
        if n > 0 and count < n:
            warnings.warn(f"{self.path}: the video reports {n} frames but only {count} can be decoded "
                          f"(frames {count}..{n - 1} skipped; file truncated?)", stacklevel=3)
        return count

    def _num_frames(self) -> int:
        return self._n

    def _frame(self, i: int, bgr: np.ndarray) -> FrameData:
        import cv2

        return FrameData(index=i, timestamp=i / self.fps, image=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))

    def _load(self, i: int) -> FrameData:
        import cv2

        if not 0 <= i < self._n:
            raise IndexError(i)
        if self._cap is None:
            self._cap = self._open()
            self._pos = 0
        if i != self._pos:
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, bgr = self._cap.read()
        self._pos = i + 1 if ok else -1
        if not ok:
            raise _UnreadableFrame(f"{self.path}: frame {i} cannot be decoded; skipped")
        return self._frame(i, bgr)

    def __iter__(self) -> Iterator[FrameData]:
        """Sequential decoding with its own capture: grab() skips unselected frames."""
        import cv2

        idx = self.indices
        if len(idx) == 0:
            return
        cap = self._open()
        try:
            pos = 0
            if idx[0] > 0:
                cap.set(cv2.CAP_PROP_POS_FRAMES, idx[0])
                pos = idx[0]
            for i in idx:
                while pos < i:  # skip frames between selected ones
                    if not cap.grab():
                        break
                    pos += 1
                ok, bgr = cap.read() if pos == i else (False, None)
                if not ok:
                    warnings.warn(f"{self.path}: frame {i} cannot be decoded; skipped", stacklevel=2)
                    cap.set(cv2.CAP_PROP_POS_FRAMES, i + 1)  # resynchronise on the next frame
                    pos = i + 1
                    continue
                pos = i + 1
                yield self._frame(i, bgr)
        finally:
            cap.release()

    def __getstate__(self) -> dict:
        """Picklable (e.g. for DataLoader workers): the open capture is not carried over."""
        state = self.__dict__.copy()
        state["_cap"], state["_pos"] = None, -1
        return state

    def close(self) -> None:
        """Release the random-access capture (iteration opens and closes its own)."""
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    def __del__(self):
        try:
            self.close()
        except Exception:
            pass


# ----------------------------------------------------------------------------- entry point


def detect_format(path: str | Path) -> str:
    """'video', 'tum', 'kitti', 'kitti-images', '7scenes' or 'images' for an input path; SequenceError."""
    p = Path(path)
    expected = ("a video file (" + ", ".join(VIDEO_EXTS) + "), an image folder, a TUM RGB-D folder (rgb.txt or associations.txt), "
                "a KITTI odometry sequence (image_0/ or image_2/) or a 7-Scenes folder (frame-*.color.*)")
    if not p.exists():
        raise SequenceError(f"{p}: no such file or folder (expected {expected})")
    if p.is_file():
        if p.suffix.lower() in VIDEO_EXTS:
            return "video"
        raise SequenceError(f"{p}: not a video file (expected {expected})")
    if (p / "rgb.txt").is_file() or (p / TUM_ASSOCIATIONS).is_file():
        return "tum"
    if any((p / n).is_dir() for n in ("image_0", "image_2")):
        return "kitti"
    if re.fullmatch(r"image_\d", p.name) and (p.parent / "calib.txt").is_file():
        return "kitti-images"
    try:
        names = [q.name for q in p.iterdir()]
    except OSError as e:
        raise SequenceError(f"{p}: cannot list the folder ({e.strerror})") from None
    if any(SevenScenesSequence._COLOR.match(n) for n in names):
        return "7scenes"
    if any(Path(n).suffix.lower() in IMAGE_EXTS for n in names):
        return "images"
    raise SequenceError(f"{p}: folder has no images (expected {expected})")


def open_sequence(path: str | Path, frames: str | None = None, calib: str | Path | None = None) -> Sequence:
    """The sequence at ``path`` (format detected), restricted to ``frames`` 'START:STOP:STEP'.

    ``calib`` (a --calib file) overrides the sequence's own calibration; its size must match the frames.
    """
    fmt = detect_format(path)
    p = Path(path)
    if fmt == "video":
        seq: Sequence = VideoSequence(p, calib)
    elif fmt == "tum":
        seq = TUMSequence(p, calib)
    elif fmt == "kitti":
        seq = KittiSequence(p, calib)
    elif fmt == "kitti-images":
        seq = KittiSequence(p.parent, calib, image_dir=p.name)
    elif fmt == "7scenes":
        seq = SevenScenesSequence(p, calib)
    else:
        seq = ImageFolderSequence(p, calib)
    return seq.select(frames)
