"""Calibration readers: one entry point, ``load_calibration``, that detects the file format.

Formats read:
- ORB-SLAM2 settings (``%YAML:1.0``, ``Camera.fx/fy/cx/cy/k1/k2/p1/p2/k3/width/height/fps/bf``,
  ``DepthMapFactor``), read with ``cv2.FileStorage``;
- ORB-SLAM3 settings (``Camera1.fx`` ..., ``Camera.width/height/fps``, ``Stereo.b``,
  ``RGBD.DepthMapFactor``; only ``Camera.type: PinHole``/``Rectified``);
- plain YAML: ``fx, fy, cx, cy, width, height``, optional ``distortion: [k1, k2, p1, p2, k3]``,
  ``fps``, ``bf``, ``depth_map_factor`` (what ``write_plain_yaml`` writes), and ``depth_fx, depth_fy,
  depth_cx, depth_cy`` when the depth maps come from another (unregistered) camera (Camera.depth_K), with
  ``depth_tx, depth_ty, depth_tz`` (metres) placing it (Camera.depth_t);
- KITTI odometry ``calib.txt`` (``P0: ...`` 3x4 projection matrices; P0 for image_0, P2 for image_2);
- a 3x3 K matrix as text (7-Scenes ``camera-intrinsics.txt``, sc_depth_pl ``cam.txt``).

Files without an image size (KITTI, 3x3 K, ORB-SLAM2 files without ``Camera.width``) take it from
``image_size`` (the size of the sequence's frames). Every problem raises ``CalibrationError``
naming the file, the field and what was expected.
"""

from __future__ import annotations

import math
import re
import warnings
from pathlib import Path
from typing import Any, Callable

import numpy as np
import yaml

from ..errors import CalibrationError
from .camera import Camera

ImageSize = tuple[int, int]  # (width, height) in pixels

_FORMATS_EXPECTED = (
    "a calibration file: ORB-SLAM2/3 settings YAML, plain YAML with fx, fy, cx, cy, width, height, "
    "KITTI calib.txt (P0..P3) or a 3x3 K matrix as text"
)


def preset_names() -> list[str]:
    """Names of the calibration presets (configs/calib/NAME.yaml), e.g. tum-fr1, for ``--calib NAME``."""
    from ..paths import CONFIGS_DIR

    return sorted(p.stem for p in (CONFIGS_DIR / "calib").glob("*.yaml"))


def preset_path(name: str) -> Path | None:
    """configs/calib/NAME.yaml of a preset name (no folder, no suffix), else None."""
    from ..paths import CONFIGS_DIR

    if not name or "/" in name or "\\" in name or name.endswith((".yaml", ".yml", ".txt")):
        return None
    p = CONFIGS_DIR / "calib" / f"{name}.yaml"
    return p if p.is_file() else None


def load_calibration(
    path: str | Path, image_size: ImageSize | None = None, kitti_camera: int | None = None
) -> Camera:
    """Camera of a calibration file (or of a preset name: configs/calib/NAME.yaml, e.g. ``tum-fr1``), for
    frames of ``image_size`` = (width, height) if given.

    The format is detected from the content. When the file has a size and ``image_size`` is given,
    they must be equal (no implicit resize). ``kitti_camera`` picks P0..P3 of a KITTI calib.txt;
    by default P2 when an ``image_2`` folder sits beside it, else P0.
    Raises CalibrationError.
    """
    path = Path(path)
    preset = None if path.exists() else preset_path(str(path))
    if preset is not None:
        path = preset
    if not path.is_file():
        what = "an existing calibration file" + (" (it is a folder)" if path.is_dir() else
                                                 f", or a preset name: {', '.join(preset_names())}")
        raise CalibrationError(path, None, what)
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError as e:
        raise CalibrationError(path, None, f"a readable file ({e.strerror})") from None
    if image_size is not None:
        image_size = (int(image_size[0]), int(image_size[1]))

    stripped = text.lstrip()
    if stripped.startswith("%YAML"):
        fields = _read_opencv_yaml(path)
        return _from_orbslam(path, fields, image_size)
    if re.match(r"P0\s*:", stripped):
        return _from_kitti(path, text, image_size, kitti_camera)
    nums = _numbers_only(text)
    if nums is not None:
        return _from_K_text(path, nums, image_size)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        line = getattr(getattr(e, "problem_mark", None), "line", None)
        at = f" (parse error at line {line + 1})" if line is not None else ""
        raise CalibrationError(path, None, _FORMATS_EXPECTED + at) from None
    if isinstance(data, dict) and isinstance(data.get("camera"), dict) and "fx" not in data:
        data = data["camera"]
    if not isinstance(data, dict):
        raise CalibrationError(path, None, _FORMATS_EXPECTED)
    if any(str(k).startswith(("Camera.", "Camera1.")) for k in data):
        return _from_orbslam(path, data, image_size)
    if "fx" in data or "fy" in data or "cx" in data or "cy" in data:
        return _from_plain(path, data, image_size)
    raise CalibrationError(path, None, _FORMATS_EXPECTED)


def write_plain_yaml(camera: Camera, path: str | Path) -> None:
    """Write ``camera`` as the plain YAML that ``load_calibration`` (and ``--calib``) reads."""
    d: dict[str, Any] = {
        "fx": float(camera.fx),
        "fy": float(camera.fy),
        "cx": float(camera.cx),
        "cy": float(camera.cy),
        "width": int(camera.width),
        "height": int(camera.height),
        "distortion": [float(x) for x in camera.dist],
    }
    if camera.fps is not None:
        d["fps"] = float(camera.fps)
    if camera.bf is not None:
        d["bf"] = float(camera.bf)
    if camera.depth_map_factor is not None:
        d["depth_map_factor"] = float(camera.depth_map_factor)
    if camera.depth_K is not None:
        d.update({k: float(x) for k, x in zip(("depth_fx", "depth_fy", "depth_cx", "depth_cy"), camera.depth_K)})
    if camera.depth_t is not None:
        d.update({k: float(x) for k, x in zip(("depth_tx", "depth_ty", "depth_tz"), camera.depth_t)})
    header = (
        "# pseudo-rgbd camera calibration (pinhole, pixels; centre of the top-left pixel = (0, 0)).\n"
        "# distortion: OpenCV order [k1, k2, p1, p2, k3].\n"
    )
    Path(path).write_text(header + yaml.safe_dump(d, sort_keys=False, default_flow_style=None))


# ----------------------------------------------------------------------------- field access


def _number(path: Path, fields: dict, key: str, *, required: bool, integer: bool = False,
            positive: bool = False, default: float | None = None) -> float | None:
    """Numeric field ``key`` of ``fields``; CalibrationError when missing (if required) or invalid."""
    if key not in fields or fields[key] is None:
        if required:
            what = "a positive integer" if integer else ("a positive number" if positive else "a number")
            raise CalibrationError(path, key, f"{what} (field is missing)")
        return default
    v = fields[key]
    kind = "a positive integer" if integer else ("a positive number" if positive else "a number")
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        if isinstance(v, str):
            try:
                v = float(v)
            except ValueError:
                raise CalibrationError(path, key, f"{kind}, got '{v}'") from None
        else:
            raise CalibrationError(path, key, f"{kind}, got {type(v).__name__} {v!r}")
    v = float(v)
    if not math.isfinite(v):
        raise CalibrationError(path, key, f"{kind}, got {v}")
    if integer and (v != int(v) or v <= 0):
        raise CalibrationError(path, key, f"{kind}, got {v:g}")
    if positive and v <= 0:
        raise CalibrationError(path, key, f"{kind}, got {v:g}")
    return int(v) if integer else v


def _size(path: Path, file_size: tuple[int | None, int | None], image_size: ImageSize | None,
          keys: tuple[str, str]) -> ImageSize:
    """Resolve the image size from the file and/or the frames; mismatch -> CalibrationError."""
    fw, fh = file_size
    if image_size is None:
        for k, v in zip(keys, (fw, fh)):
            if v is None:
                raise CalibrationError(path, k, "a positive integer (the file has no image size, and no "
                                       "frame size was given to take it from)")
        return int(fw), int(fh)
    W, H = image_size
    for k, v, ref in zip(keys, (fw, fh), (W, H)):
        if v is not None and int(v) != ref:
            raise CalibrationError(path, k, f"{ref} to match the frames ({W}x{H}), got {int(v)} "
                                   f"(calibration is for {fw}x{fh} images; no implicit resize)")
    return W, H


def _check_principal_point(path: Path, cam: Camera, keys: tuple[str, str]) -> Camera:
    """A principal point outside the image means the calibration is for another image size."""
    for k, c, n in zip(keys, (cam.cx, cam.cy), (cam.width, cam.height)):
        if not (0.0 <= c <= n):
            raise CalibrationError(path, k, f"a value inside the image (0..{n}), got {c:g} "
                                   f"(calibration for another image size?)")
    return cam


# ----------------------------------------------------------------------------- formats


def _read_opencv_yaml(path: Path) -> dict:
    """Scalar top-level fields of an OpenCV FileStorage YAML (ORB-SLAM settings) as a dict."""
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        ok = fs.isOpened()
    except Exception as e:  # OpenCV raises SystemError/cv2.error on malformed files
        msg = str(e).strip().splitlines()[-1] if str(e).strip() else type(e).__name__
        raise CalibrationError(path, None, f"a valid OpenCV YAML file (%YAML:1.0), parsing failed: "
                               f"{msg[:120]}") from None
    if not ok:
        raise CalibrationError(path, None, "a valid OpenCV YAML file (%YAML:1.0)")
    out: dict[str, Any] = {}
    try:
        root = fs.root()
        for key in root.keys():
            node = root.getNode(key)
            if node.isInt():
                out[key] = int(node.real())
            elif node.isReal():
                out[key] = float(node.real())
            elif node.isString():
                out[key] = node.string()
            else:
                out[key] = "<non-scalar>"
    finally:
        fs.release()
    return out


def _from_orbslam(path: Path, f: dict, image_size: ImageSize | None) -> Camera:
    """ORB-SLAM2 (Camera.*) or ORB-SLAM3 (Camera1.*) settings fields -> Camera."""
    v3 = any(str(k).startswith("Camera1.") for k in f)
    p = "Camera1." if v3 else "Camera."
    cam_type = f.get("Camera.type")
    if cam_type is not None and str(cam_type).strip().strip('"') not in ("PinHole", "Rectified"):
        raise CalibrationError(path, "Camera.type", f"PinHole or Rectified, got '{cam_type}' "
                               "(fisheye models are not supported)")
    get: Callable[..., Any] = lambda k, **kw: _number(path, f, k, **kw)  # noqa: E731
    fx = get(p + "fx", required=True, positive=True)
    fy = get(p + "fy", required=True, positive=True)
    cx = get(p + "cx", required=True)
    cy = get(p + "cy", required=True)
    dist = tuple(get(p + k, required=False, default=0.0) for k in ("k1", "k2", "p1", "p2", "k3"))
    wkey, hkey = "Camera.width", "Camera.height"
    if v3 and wkey not in f and "Camera1.width" in f:
        wkey, hkey = "Camera1.width", "Camera1.height"
    fw = get(wkey, required=False, integer=True)
    fh = get(hkey, required=False, integer=True)
    width, height = _size(path, (fw, fh), image_size, (wkey, hkey))
    fps = get("Camera.fps", required=False, positive=True)
    bf = get("Camera.bf", required=False)
    if bf is None and "Stereo.b" in f:
        bf = get("Stereo.b", required=True) * fx
    dmf = get("DepthMapFactor", required=False, positive=True)
    if dmf is None:
        dmf = get("RGBD.DepthMapFactor", required=False, positive=True)
    cam = Camera(fx, fy, cx, cy, width, height, dist=dist, fps=fps, bf=bf, depth_map_factor=dmf)
    return _check_principal_point(path, cam, (p + "cx", p + "cy"))


_PLAIN_KEYS = ("fx", "fy", "cx", "cy", "width", "height", "distortion", "fps", "bf", "depth_map_factor",
               "depth_fx", "depth_fy", "depth_cx", "depth_cy", "depth_tx", "depth_ty", "depth_tz")


def _from_plain(path: Path, f: dict, image_size: ImageSize | None) -> Camera:
    """Plain YAML (fx, fy, cx, cy, width, height, distortion, fps, bf, depth_map_factor) -> Camera."""
    unknown = sorted(str(k) for k in f if k not in _PLAIN_KEYS)
    if unknown:  # a warning, not an error: such files often carry a camera name or model too
        warnings.warn(f"{path}: unknown key(s) {', '.join(unknown)} ignored (known: {', '.join(_PLAIN_KEYS)})",
                      stacklevel=3)
    fx = _number(path, f, "fx", required=True, positive=True)
    fy = _number(path, f, "fy", required=True, positive=True)
    cx = _number(path, f, "cx", required=True)
    cy = _number(path, f, "cy", required=True)
    fw = _number(path, f, "width", required=False, integer=True)
    fh = _number(path, f, "height", required=False, integer=True)
    width, height = _size(path, (fw, fh), image_size, ("width", "height"))
    dist = (0.0,) * 5
    d = f.get("distortion")
    if d is not None:
        if not isinstance(d, (list, tuple)) or len(d) not in (4, 5):
            raise CalibrationError(path, "distortion", f"a list [k1, k2, p1, p2] or [k1, k2, p1, p2, k3], got {d!r}")
        vals = {f"distortion[{i}]": x for i, x in enumerate(d)}
        dist = tuple(_number(path, vals, k, required=True) for k in vals) + (0.0,) * (5 - len(d))
    fps = _number(path, f, "fps", required=False, positive=True)
    bf = _number(path, f, "bf", required=False)
    dmf = _number(path, f, "depth_map_factor", required=False, positive=True)
    dk = [_number(path, f, k, required=False, positive=k in ("depth_fx", "depth_fy"))
          for k in ("depth_fx", "depth_fy", "depth_cx", "depth_cy")]
    if any(x is not None for x in dk) and not all(x is not None for x in dk):
        missing = [k for k, x in zip(("depth_fx", "depth_fy", "depth_cx", "depth_cy"), dk) if x is None][0]
        raise CalibrationError(path, missing, "a number (depth_fx, depth_fy, depth_cx, depth_cy go together)")
    dt = [_number(path, f, k, required=False) for k in ("depth_tx", "depth_ty", "depth_tz")]
    if any(x is not None for x in dt) and dk[0] is None:
        raise CalibrationError(path, "depth_fx", "the depth camera's depth_fx, depth_fy, depth_cx, depth_cy "
                               "(depth_tx/ty/tz place that camera)")
    cam = Camera(fx, fy, cx, cy, width, height, dist=dist, fps=fps, bf=bf, depth_map_factor=dmf,
                 depth_K=tuple(dk) if dk[0] is not None else None,
                 depth_t=tuple(0.0 if x is None else x for x in dt) if any(x is not None for x in dt) else None)
    return _check_principal_point(path, cam, ("cx", "cy"))


def _parse_floats(path: Path, field: str, tokens: list[str], n: int) -> np.ndarray:
    if len(tokens) != n:
        raise CalibrationError(path, field, f"{n} numbers, got {len(tokens)}")
    try:
        return np.array([float(t) for t in tokens], dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise CalibrationError(path, field, f"{n} numbers, got '{bad}'") from None


def _is_float(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


def _from_kitti(path: Path, text: str, image_size: ImageSize | None, kitti_camera: int | None) -> Camera:
    """KITTI odometry calib.txt (lines 'Pk: 12 numbers') -> Camera of Pk (bf from P(k+1) when present)."""
    P: dict[int, np.ndarray] = {}
    for line in text.splitlines():
        m = re.match(r"\s*P(\d)\s*:(.*)", line)
        if m:
            P[int(m.group(1))] = _parse_floats(path, f"P{m.group(1)}", m.group(2).split(), 12).reshape(3, 4)
    if kitti_camera is None:
        kitti_camera = 2 if (path.parent / "image_2").is_dir() and 2 in P else 0
    if kitti_camera not in P:
        raise CalibrationError(path, f"P{kitti_camera}", "a line 'P%d: <12 numbers>' (field is missing)" % kitti_camera)
    Pk = P[kitti_camera]
    if Pk[0, 0] <= 0 or Pk[1, 1] <= 0:
        raise CalibrationError(path, f"P{kitti_camera}", "positive focal lengths P[0,0], P[1,1]")
    if image_size is None:
        raise CalibrationError(path, "width", "the image size from the sequence's images (KITTI calib.txt has none)")
    bf = None
    if kitti_camera + 1 in P:  # right camera of the stereo pair: P[0,3] = -fx * baseline (relative to cam0)
        bf = float(Pk[0, 3] - P[kitti_camera + 1][0, 3])
    cam = Camera(float(Pk[0, 0]), float(Pk[1, 1]), float(Pk[0, 2]), float(Pk[1, 2]),
                 image_size[0], image_size[1], fps=10.0, bf=bf)
    return _check_principal_point(path, cam, (f"P{kitti_camera}", f"P{kitti_camera}"))


def _numbers_only(text: str) -> list[str] | None:
    """Tokens of a file made only of numbers (comments '#' allowed), or None."""
    toks: list[str] = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            toks.extend(t for t in re.split(r"[,\s;]+", line) if t)
    if not toks or not all(_is_float(t) for t in toks):
        return None
    return toks


def _from_K_text(path: Path, toks: list[str], image_size: ImageSize | None) -> Camera:
    """A 3x3 K matrix as text (camera-intrinsics.txt, cam.txt) -> Camera; size from the frames."""
    K = _parse_floats(path, "K", toks, 9).reshape(3, 3)
    if not np.allclose(K[2], [0.0, 0.0, 1.0]) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(path, "K", "a 3x3 intrinsic matrix [[fx,0,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0")
    if image_size is None:
        raise CalibrationError(path, "width", "the image size from the sequence's images (a 3x3 K file has none)")
    cam = Camera.from_K(K, image_size[0], image_size[1])
    return _check_principal_point(path, cam, ("K", "K"))
