"""Sparse depth targets from a first SLAM pass over the video being adapted to (`data.sparse_depth`, no labels).

NOT part of SC-Depth. `run --adapt` first maps the input with the model it is about to adapt; the depths of the
map's multi-view points (seen by several keyframes, placed by bundle adjustment from the 2D observations, not only
by the network) are then a label-free, sparse target for the frames that track them: the scale-invariant log loss
of ``depth_supervision.py`` teaches the network the shape the video's own geometry shows, beside the photometric
loss. The file (``.npz``) holds, for each source frame ``index[i]``, the points ``uv[offsets[i]:offsets[i+1]]``
(pixels of the undistorted camera at ``width`` x ``height``) with their camera-frame depth ``z`` (map units; the
loss is free of the global scale).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError

SPARSE_FORMAT = "pseudo-rgbd-sparse-depth"
SPARSE_FORMAT_VERSION = 1


@dataclass
class SparseDepth:
    """Per-frame sparse depth: frame source index -> (uv (n,2) float32 pixels at width x height, z (n,) > 0)."""

    width: int
    height: int
    frames: dict

    def __contains__(self, index: int) -> bool:
        return int(index) in self.frames

    def __len__(self) -> int:
        return len(self.frames)

    def depth_map(self, index: int, width: int, height: int) -> np.ndarray:
        """(height, width) float32 map of frame ``index`` at that size (0 = no point; the mean depth of the points
        falling in a pixel), the pixel-centre mapping of an image resized from width x height."""
        out = np.zeros((height, width), np.float32)
        got = self.frames.get(int(index))
        if got is None:
            return out
        uv, z = got
        x = np.floor((uv[:, 0] + 0.5) * (width / self.width)).astype(np.int64)
        y = np.floor((uv[:, 1] + 0.5) * (height / self.height)).astype(np.int64)
        ok = (x >= 0) & (x < width) & (y >= 0) & (y < height) & np.isfinite(z) & (z > 0)
        flat = y[ok] * width + x[ok]
        s = np.bincount(flat, weights=z[ok], minlength=width * height)
        n = np.bincount(flat, minlength=width * height)
        np.divide(s, n, out=s, where=n > 0)
        return s.reshape(height, width).astype(np.float32)


def save_sparse_depth(path: str | Path, width: int, height: int, frames: dict) -> Path:
    """Write ``frames`` (source index -> (uv, z)) as the .npz above, atomically (temp file + rename)."""
    path = Path(path)
    idx = sorted(int(i) for i in frames)
    uv = [np.asarray(frames[i][0], np.float32).reshape(-1, 2) for i in idx]
    z = [np.asarray(frames[i][1], np.float32).reshape(-1) for i in idx]
    offsets = np.concatenate([[0], np.cumsum([len(a) for a in z])]).astype(np.int64)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, format=np.array(SPARSE_FORMAT), version=np.int64(SPARSE_FORMAT_VERSION),
                        width=np.int64(width), height=np.int64(height), index=np.array(idx, np.int64),
                        offsets=offsets, uv=np.concatenate(uv) if uv else np.zeros((0, 2), np.float32),
                        z=np.concatenate(z) if z else np.zeros(0, np.float32))
    tmp.replace(path)
    return path


def load_sparse_depth(path: str | Path) -> SparseDepth:
    """Read a file written by save_sparse_depth; ConfigError naming the file and what is wrong otherwise."""
    try:
        a = np.load(path, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise ConfigError(f"data.sparse_depth {path}: cannot be read ({e})") from None
    with a:
        if "format" not in a.files or str(a["format"]) != SPARSE_FORMAT:
            raise ConfigError(f"data.sparse_depth {path}: field 'format': expected {SPARSE_FORMAT}")
        if int(a["version"]) > SPARSE_FORMAT_VERSION:
            raise ConfigError(f"data.sparse_depth {path}: field 'version': expected <= {SPARSE_FORMAT_VERSION}, "
                              f"got {int(a['version'])}")
        idx, off, uv, z = a["index"], a["offsets"], a["uv"], a["z"]
        if len(off) != len(idx) + 1 or off[-1] != len(z) or uv.shape != (len(z), 2):
            raise ConfigError(f"data.sparse_depth {path}: fields 'offsets', 'uv', 'z': inconsistent lengths")
        frames = {int(i): (uv[off[r]:off[r + 1]], z[off[r]:off[r + 1]]) for r, i in enumerate(idx.tolist())}
        return SparseDepth(int(a["width"]), int(a["height"]), frames)
