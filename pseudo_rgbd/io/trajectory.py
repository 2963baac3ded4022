"""Camera trajectories and their text formats: TUM, KITTI (plain and indexed), EuRoC ground-truth CSV.

A `Trajectory` holds camera-to-world poses T_wc (N,4,4, float64, metres) with one stamp each:
seconds for TUM/EuRoC, frame indices for KITTI.

Formats:
- TUM: ``t tx ty tz qx qy qz qw`` per line, '#' comments.
- KITTI: 12 numbers per line (row-major 3x4 [R|t]); the indexed variant that kitti-odom-eval
  accepts has the frame index first (13 numbers), so frames may be missing.
- EuRoC ground truth CSV: ``timestamp_ns, px, py, pz, qw, qx, qy, qz, ...`` (extra columns ignored),
  '#' header; stamps are converted to seconds (ns / 1e9, as evo does).
Any bad line raises TrajectoryError naming the file and the line number.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import TrajectoryError
from ..geometry.transforms import quat_to_rot, rot_to_quat

FORMATS = ("tum", "kitti", "euroc")


@dataclass
class Trajectory:
    """Stamped camera-to-world poses.

    stamps: (N,) float64, seconds (TUM/EuRoC) or frame indices (KITTI);
    poses: (N,4,4) float64 T_wc in metres.
    """

    stamps: np.ndarray
    poses: np.ndarray

    def __post_init__(self) -> None:
        self.stamps = np.asarray(self.stamps, dtype=np.float64).reshape(-1)
        self.poses = np.asarray(self.poses, dtype=np.float64)
        if self.poses.ndim != 3 or self.poses.shape[1:] != (4, 4):
            raise ValueError(f"Trajectory poses must have shape (N,4,4), got {self.poses.shape}")
        if len(self.stamps) != len(self.poses):
            raise ValueError(f"Trajectory has {len(self.stamps)} stamps but {len(self.poses)} poses")

    def __len__(self) -> int:
        return len(self.stamps)

    @property
    def positions(self) -> np.ndarray:
        """(N,3) camera centres in the world frame, metres."""
        return self.poses[:, :3, 3]

    def subset(self, idx) -> "Trajectory":
        """Trajectory restricted to the given indices (array, list or slice), copied."""
        return Trajectory(self.stamps[idx].copy(), self.poses[idx].copy())

    def path_length(self) -> float:
        """Total distance travelled by the camera centre, metres."""
        if len(self) < 2:
            return 0.0
        return float(np.linalg.norm(np.diff(self.positions, axis=0), axis=1).sum())


# ----------------------------------------------------------------------------------------------
# reading


def _data_lines(path: Path, comment: str = "#"):
    """Yield (line_number, stripped_line) of the non-empty, non-comment lines of a text file."""
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise TrajectoryError(f"trajectory file {path}: not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise TrajectoryError(f"trajectory file {path}: cannot be read ({e})") from None
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith(comment):
            continue
        yield n, line


def _parse_numbers(path: Path, n: int, fields: list[str], expected: str) -> np.ndarray:
    try:
        vals = np.array([float(f) for f in fields], dtype=np.float64)
    except ValueError:
        raise TrajectoryError(f"trajectory file {path}: line {n}: expected {expected}, got non-numbers") from None
    if not np.all(np.isfinite(vals)):
        raise TrajectoryError(f"trajectory file {path}: line {n}: expected {expected}, got inf/nan")
    return vals


def _check_quat(path: Path, n: int, q: np.ndarray) -> None:
    if np.linalg.norm(q) < 1e-9:
        raise TrajectoryError(f"trajectory file {path}: line {n}: expected a non-zero quaternion")


def _poses_from_tq(t: np.ndarray, q_xyzw: np.ndarray) -> np.ndarray:
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    if len(t):
        poses[:, :3, :3] = quat_to_rot(q_xyzw)
        poses[:, :3, 3] = t
    return poses


def read_tum(path) -> Trajectory:
    """Read a TUM trajectory ``t tx ty tz qx qy qz qw`` (seconds, metres, '#' comments)."""
    path = Path(path)
    rows = []
    expected = "8 numbers 'timestamp tx ty tz qx qy qz qw'"
    for n, line in _data_lines(path):
        fields = line.replace(",", " ").split()
        if len(fields) != 8:
            raise TrajectoryError(f"trajectory file {path}: line {n}: expected {expected}, got {len(fields)} fields")
        v = _parse_numbers(path, n, fields, expected)
        _check_quat(path, n, v[4:8])
        rows.append(v)
    if not rows:
        raise TrajectoryError(f"trajectory file {path}: expected TUM poses, found no data lines")
    m = np.array(rows)
    return Trajectory(m[:, 0], _poses_from_tq(m[:, 1:4], m[:, 4:8]))


def read_kitti(path) -> Trajectory:
    """Read KITTI poses: 12 numbers (3x4 row-major) per line, or the indexed variant 'index + 12 numbers'.

    Stamps are frame indices: the line number (from 0) for the plain format, the given index otherwise.
    """
    path = Path(path)
    expected = "12 numbers (3x4 pose) or 13 (frame index + 3x4 pose)"
    stamps, mats = [], []
    indexed = None
    for n, line in _data_lines(path):
        fields = line.replace(",", " ").split()
        if len(fields) not in (12, 13):
            raise TrajectoryError(f"trajectory file {path}: line {n}: expected {expected}, got {len(fields)} fields")
        this_indexed = len(fields) == 13
        if indexed is None:
            indexed = this_indexed
        elif indexed != this_indexed:
            raise TrajectoryError(
                f"trajectory file {path}: line {n}: expected {13 if indexed else 12} numbers like the first line "
                f"(indexed and plain KITTI lines mixed)"
            )
        v = _parse_numbers(path, n, fields, expected)
        if this_indexed:
            idx = v[0]
            if idx != np.round(idx) or idx < 0:
                raise TrajectoryError(f"trajectory file {path}: line {n}: expected a non-negative integer frame index, got {fields[0]}")
            stamps.append(idx)
            v = v[1:]
        else:
            stamps.append(float(len(mats)))
        T = np.eye(4)
        T[:3, :] = v.reshape(3, 4)
        mats.append(T)
    if not mats:
        raise TrajectoryError(f"trajectory file {path}: expected KITTI poses, found no data lines")
    return Trajectory(np.array(stamps), np.array(mats))


def read_euroc(path) -> Trajectory:
    """Read an EuRoC ground-truth CSV (timestamp ns, p xyz, q wxyz, ...); stamps -> seconds."""
    path = Path(path)
    expected = "at least 8 comma-separated numbers 'timestamp_ns, px, py, pz, qw, qx, qy, qz'"
    rows = []
    for n, line in _data_lines(path):
        fields = [f.strip() for f in line.split(",")]
        if fields and fields[-1] == "":
            fields = fields[:-1]
        if len(fields) < 8:
            raise TrajectoryError(f"trajectory file {path}: line {n}: expected {expected}, got {len(fields)} fields")
        v = _parse_numbers(path, n, fields[:8], expected)
        _check_quat(path, n, v[4:8])
        rows.append(v)
    if not rows:
        raise TrajectoryError(f"trajectory file {path}: expected EuRoC poses, found no data lines")
    m = np.array(rows)
    q_xyzw = m[:, [5, 6, 7, 4]]
    return Trajectory(m[:, 0] / 1e9, _poses_from_tq(m[:, 1:4], q_xyzw))


def detect_format(path) -> str:
    """Guess the format of a trajectory file: '.csv' -> euroc, 8 columns -> tum, 12/13 -> kitti."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return "euroc"
    for n, line in _data_lines(path):
        if "," in line and len(line.split(",")) >= 8:
            return "euroc"
        k = len(line.split())
        if k == 8:
            return "tum"
        if k in (12, 13):
            return "kitti"
        raise TrajectoryError(
            f"trajectory file {path}: line {n}: expected 8 (TUM), 12 or 13 (KITTI) numbers, got {k} fields"
        )
    raise TrajectoryError(f"trajectory file {path}: expected poses, found no data lines")


def read_trajectory(path, fmt: str | None = None) -> Trajectory:
    """Read a trajectory file in format 'tum', 'kitti' or 'euroc' (None: detected from the file)."""
    fmt = detect_format(path) if fmt is None else fmt.lower()
    if fmt == "tum":
        return read_tum(path)
    if fmt == "kitti":
        return read_kitti(path)
    if fmt == "euroc":
        return read_euroc(path)
    raise TrajectoryError(f"trajectory file {path}: format '{fmt}': expected one of {', '.join(FORMATS)}")


# ----------------------------------------------------------------------------------------------
# writing (shortest round-trip float text, so that write -> read is exact)


def _f(x: float) -> str:
    return repr(float(x))


TUM_HEADER = "# timestamp tx ty tz qx qy qz qw"


def tum_line(stamp: float, T: np.ndarray) -> str:
    """One TUM line ``t tx ty tz qx qy qz qw`` of a 4x4 pose (quaternion with qw >= 0), no newline."""
    q = rot_to_quat(T[:3, :3])
    return " ".join(_f(v) for v in (stamp, *T[:3, 3], *q))


def write_tum(path, traj: Trajectory) -> None:
    """Write ``t tx ty tz qx qy qz qw`` lines (quaternion with qw >= 0)."""
    _write(path, [TUM_HEADER] + [tum_line(s, T) for s, T in zip(traj.stamps, traj.poses)])


def write_kitti(path, traj: Trajectory, indexed: bool = False) -> None:
    """Write KITTI 3x4 row-major poses; indexed=True prefixes each line with its frame index (the stamp)."""
    lines = []
    for s, T in zip(traj.stamps, traj.poses):
        nums = " ".join(_f(v) for v in T[:3, :].reshape(-1))
        if indexed:
            if s != np.round(s):
                raise TrajectoryError(f"trajectory file {path}: indexed KITTI needs integer frame indices, got stamp {s}")
            nums = f"{int(round(s))} {nums}"
        lines.append(nums)
    _write(path, lines)


def write_euroc(path, traj: Trajectory) -> None:
    """Write an EuRoC ground-truth style CSV: timestamp ns, p xyz, q wxyz."""
    lines = ["#timestamp [ns],p_RS_R_x [m],p_RS_R_y [m],p_RS_R_z [m],q_RS_w [],q_RS_x [],q_RS_y [],q_RS_z []"]
    for s, T in zip(traj.stamps, traj.poses):
        x, y, z, w = rot_to_quat(T[:3, :3])
        ns = int(round(float(s) * 1e9))
        lines.append(",".join([str(ns)] + [_f(v) for v in (*T[:3, 3], w, x, y, z)]))
    _write(path, lines)


def write_trajectory(path, traj: Trajectory, fmt: str = "tum") -> None:
    """Write in format 'tum', 'kitti' (plain), 'kitti-indexed' or 'euroc'."""
    fmt = fmt.lower()
    if fmt == "tum":
        write_tum(path, traj)
    elif fmt == "kitti":
        write_kitti(path, traj)
    elif fmt == "kitti-indexed":
        write_kitti(path, traj, indexed=True)
    elif fmt == "euroc":
        write_euroc(path, traj)
    else:
        raise TrajectoryError(f"trajectory file {path}: format '{fmt}': expected tum, kitti, kitti-indexed or euroc")


def _write(path, lines: list[str]) -> None:
    """Write the file whole or not at all (a temporary file renamed over it: a full disk or a kill mid-write
    leaves the previous version)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, "\n".join(lines) + "\n")


def write_atomic(path, text: str) -> None:
    """Write text to path through ``path.tmp`` + rename; the temporary file is removed when writing fails."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if isinstance(e, OSError) and e.filename is None:  # a failed write (disk full) names no file: name it
            raise OSError(e.errno, e.strerror, str(path)) from None
        raise
