"""ASCII PLY point clouds (the map points of a run): write, and read back what was written."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from ..errors import SequenceError
from .trajectory import write_atomic


def write_ply(path: str | Path, xyz: np.ndarray, rgb: np.ndarray | None = None) -> None:
    """ASCII PLY of points (N,3) with optional uint8 colours (N,3), written whole or not at all."""
    n = len(xyz)
    header = ["ply", "format ascii 1.0", f"element vertex {n}", "property float x", "property float y",
              "property float z"]
    if rgb is not None:
        header += ["property uchar red", "property uchar green", "property uchar blue"]
    header.append("end_header")
    f = io.StringIO()
    f.write("\n".join(header) + "\n")
    if n:
        if rgb is not None:
            data = np.concatenate([xyz.astype(np.float64), rgb.astype(np.float64)], 1)
            np.savetxt(f, data, fmt="%.6f %.6f %.6f %d %d %d")
        else:
            np.savetxt(f, xyz, fmt="%.6f %.6f %.6f")
    write_atomic(path, f.getvalue())


def read_ply_points(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(xyz (N,3) float64, rgb (N,3) uint8) of an ASCII PLY point cloud (as write_ply writes it)."""
    path = Path(path)
    lines = path.read_text().splitlines()
    try:
        end = lines.index("end_header")
        n = int(next(x for x in lines[:end] if x.startswith("element vertex")).split()[-1])
    except (ValueError, StopIteration):
        raise SequenceError(f"{path}: not an ASCII PLY point cloud (expected 'element vertex N' and "
                            "'end_header')") from None
    if n == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    a = np.loadtxt(lines[end + 1:end + 1 + n], ndmin=2)
    rgb = a[:, 3:6].astype(np.uint8) if a.shape[1] >= 6 else np.full((n, 3), 200, np.uint8)
    return a[:, :3], rgb
