"""Export a run folder (the --out of `pseudo-rgbd run`) or a saved map (``run --save-map``; cli/cmd_map.py makes it a
RunFolder) for 3D reconstruction, NeRF or Gaussian splatting: a COLMAP text model, a nerfstudio ``transforms.json``,
or a coloured PLY of the map points.

The keyframes are exported: their poses from keyframes.tum (T_wc, the map's units: metres with sensor depth, the
network's units otherwise), their images re-read from the run's input (run.json ``input``, ``frame_selection``,
``calib``) and matched by timestamp, the camera from run.json ``camera`` (the input's native calibration). COLMAP gets
world-to-camera poses (qw qx qy qz tx ty tz) and map points without tracks; nerfstudio gets camera-to-world
matrices in its OpenGL camera axes (x right, y up, z backwards).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import SequenceError
from ..geometry.transforms import inv_T, rot_to_quat
from .ply import read_ply_points, write_ply
from .trajectory import Trajectory, read_tum, write_atomic

FORMATS = ("colmap", "nerfstudio", "ply")
STAMP_TOL = 1e-6  # s: a keyframe's timestamp matches its frame's
OPENGL_AXES = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes (x right, y down, z forward) -> OpenGL


@dataclass
class RunFolder:
    """What an export needs from a run folder or a saved map: the native camera, keyframe poses, map points, and the
    inputs to read the keyframe images from again."""

    path: Path
    camera: Camera
    keyframes: Trajectory
    points: np.ndarray  # (N,3) world, map units
    colors: np.ndarray  # (N,3) uint8
    info: dict  # run.json (a saved map: its manifest)
    # the inputs as run read them ({input, frame_selection, calib, live}; a saved map: one per session) and the index
    # of each keyframe's input; None: run.json's own input for every keyframe
    inputs: list[dict] | None = None
    kf_input: np.ndarray | None = None

    def sources(self) -> tuple[list[dict], np.ndarray]:
        if self.inputs is not None:
            return self.inputs, np.asarray(self.kf_input, np.int64)
        keys = ("input", "frame_selection", "calib", "live")
        return [{k: self.info.get(k) for k in keys}], np.zeros(len(self.keyframes), np.int64)


def load_run(run_dir: str | Path) -> RunFolder:
    """The run folder's run.json, keyframes.tum and map_points.ply; SequenceError naming what is missing."""
    d = Path(run_dir)
    for name in ("run.json", "keyframes.tum", "map_points.ply"):
        if not (d / name).is_file():
            raise SequenceError(f"{d}: {name} not found (expected the --out folder of `pseudo-rgbd run`)")
    info = json.loads((d / "run.json").read_text())
    cam = info.get("camera")
    if not isinstance(cam, dict):
        raise SequenceError(f"{d / 'run.json'}: field 'camera': expected the run's calibration (written by "
                            "run.json format version 2 and later; run again)")
    camera = Camera.from_dict(cam)
    xyz, rgb = read_ply_points(d / "map_points.ply")
    return RunFolder(d, camera, read_tum(d / "keyframes.tum"), xyz, rgb, info)


def keyframe_images(run: RunFolder, out_dir: Path) -> list[str]:
    """Write each keyframe's input frame as out_dir/NNNNNN.jpg (NNNNNN = its source index; with several inputs
    SS_NNNNNN.jpg, SS = the input's number); the file names in keyframe order. Each input is read again (its input,
    frame_selection, calib)."""
    inputs, kf_input = run.sources()
    names: list[str | None] = [None] * len(run.keyframes)
    out_dir.mkdir(parents=True, exist_ok=True)
    for j, src in enumerate(inputs):
        sel = np.flatnonzero(kf_input == j)
        if len(sel):
            prefix = f"{j:02d}_" if len(inputs) > 1 else ""
            for i, name in zip(sel.tolist(), _input_images(run, src, run.keyframes.stamps[sel], out_dir, prefix)):
                names[i] = name
    return names  # type: ignore[return-value]


def _input_images(run: RunFolder, src: dict, want: np.ndarray, out_dir: Path, prefix: str) -> list[str]:
    """The frames of one input at the timestamps ``want``, written as out_dir/PREFIXNNNNNN.jpg; their names."""
    import cv2

    from .sequences import open_sequence

    if not src.get("input") or src.get("live"):
        raise SequenceError(f"{run.path}: field 'input': expected a file or folder to read the keyframe images from "
                            "(a live source cannot be read again)")
    seq = open_sequence(src["input"], src.get("frame_selection"), src.get("calib"))
    names: list[str | None] = [None] * len(want)
    left = len(want)
    for fd in seq:
        k = np.flatnonzero(np.abs(want - fd.timestamp) <= STAMP_TOL)
        if len(k) == 0:
            continue
        name = f"{prefix}{fd.index:06d}.jpg"
        cv2.imwrite(str(out_dir / name), cv2.cvtColor(fd.image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
        for i in k:
            names[i] = name
            left -= 1
        if left == 0:
            break
    missing = [float(want[i]) for i, n in enumerate(names) if n is None]
    if missing:
        raise SequenceError(f"{src['input']}: no frame at the timestamps of keyframes {missing[:5]} (is it the run's "
                            "input?)")
    return names  # type: ignore[return-value]


def _colmap_camera(c: Camera) -> str:
    k1, k2, p1, p2, k3 = (list(c.dist) + [0.0] * 5)[:5]
    if not c.has_distortion:
        return f"PINHOLE {c.width} {c.height} {c.fx!r} {c.fy!r} {c.cx!r} {c.cy!r}"
    if k3 == 0.0:
        return f"OPENCV {c.width} {c.height} {c.fx!r} {c.fy!r} {c.cx!r} {c.cy!r} {k1!r} {k2!r} {p1!r} {p2!r}"
    return (f"FULL_OPENCV {c.width} {c.height} {c.fx!r} {c.fy!r} {c.cx!r} {c.cy!r} {k1!r} {k2!r} {p1!r} {p2!r} "
            f"{k3!r} 0.0 0.0 0.0")


def export_colmap(run: RunFolder, out: Path) -> dict:
    """out/sparse/0/{cameras,images,points3D}.txt + out/images/: a COLMAP text model of the keyframes."""
    names = keyframe_images(run, out / "images")
    sparse = out / "sparse" / "0"
    sparse.mkdir(parents=True, exist_ok=True)
    write_atomic(sparse / "cameras.txt", "# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n"
                                         f"1 {_colmap_camera(run.camera)}\n")
    lines = ["# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "# POINTS2D[] as (X, Y, POINT3D_ID)"]
    for i, (T_wc, name) in enumerate(zip(run.keyframes.poses, names), start=1):
        T_cw = inv_T(T_wc)
        qx, qy, qz, qw = rot_to_quat(T_cw[:3, :3])
        tx, ty, tz = T_cw[:3, 3]
        pose = " ".join(repr(float(v)) for v in (qw, qx, qy, qz, tx, ty, tz))
        lines += [f"{i} {pose} 1 {name}", ""]  # no 2D points: the map points carry no tracks
    write_atomic(sparse / "images.txt", "\n".join(lines) + "\n")
    pts = ["# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]
    pts += [f"{j} {x!r} {y!r} {z!r} {r} {g} {b} 0.0" for j, ((x, y, z), (r, g, b))
            in enumerate(zip(run.points.tolist(), run.colors.tolist()), start=1)]
    write_atomic(sparse / "points3D.txt", "\n".join(pts) + "\n")
    return {"images": len(names), "points": len(run.points), "model": str(sparse)}


def export_nerfstudio(run: RunFolder, out: Path) -> dict:
    """out/transforms.json + out/images/ (+ out/points.ply, the map points, as ``ply_file_path``)."""
    names = keyframe_images(run, out / "images")
    c = run.camera
    k1, k2, p1, p2, k3 = (list(c.dist) + [0.0] * 5)[:5]
    frames = [{"file_path": f"images/{n}", "transform_matrix": (T @ OPENGL_AXES).tolist()}
              for T, n in zip(run.keyframes.poses, names)]
    write_ply(out / "points.ply", run.points, run.colors)
    doc = {"camera_model": "OPENCV", "fl_x": c.fx, "fl_y": c.fy, "cx": c.cx, "cy": c.cy, "w": c.width,
           "h": c.height, "k1": k1, "k2": k2, "k3": k3, "p1": p1, "p2": p2, "ply_file_path": "points.ply",
           "frames": frames}
    write_atomic(out / "transforms.json", json.dumps(doc, indent=2) + "\n")
    return {"images": len(names), "points": len(run.points), "transforms": str(out / "transforms.json")}


def export_run(run_dir: str | Path | RunFolder, fmt: str, out: str | Path) -> dict:
    """Export the run folder (or a RunFolder, e.g. of a saved map) as ``fmt`` (colmap | nerfstudio | ply) into
    ``out``; returns a summary."""
    if fmt not in FORMATS:
        raise SequenceError(f"--format '{fmt}': expected one of {', '.join(FORMATS)}")
    run = run_dir if isinstance(run_dir, RunFolder) else load_run(run_dir)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if fmt == "colmap":
        return export_colmap(run, out)
    if fmt == "nerfstudio":
        return export_nerfstudio(run, out)
    write_ply(out / "map_points.ply", run.points, run.colors)
    return {"points": len(run.points), "ply": str(out / "map_points.ply")}
