"""Runtime inference of an exported model folder (numpy + OpenCV + onnxruntime; no torch).

    model = load_model("models/NAME")           # depth.onnx, pose.onnx (optional), model.json
    D = model.predict_depth(rgb)                # rgb uint8 (H,W,3) -> float32 (H,W) depth in model units
    T_st = model.predict_pose(rgb_t, rgb_s)     # 4x4 float64, maps points of camera t into camera s

Any input image size is accepted: the image is resized to the network input size (cv2.INTER_AREA when shrinking,
INTER_LINEAR when enlarging), and the depth is resized back to the input size (INTER_LINEAR).  A model exported
with ``any_size`` (model.json) runs each image at ``input_size_for(width, height)``: the multiple-of-32 size of
about the training size's pixel count whose aspect ratio is nearest the image's, so a wide or tall camera is not
squashed (KITTI's 1226x370 runs a 192x128-trained model at 320x96).  A fixed-size model resizes every image to
its input size, changing the aspect ratio when it differs; ``aspect_mismatch(shape)`` lets the caller check it.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..errors import ModelError

DEFAULT_THREADS = 2
ANY_SIZE_AREA_RANGE = (0.7, 1.4)  # an any-size model's input keeps its pixel count within this factor of nominal
MODEL_FORMAT_VERSION = 1  # model.json format this code reads and export writes (a newer one is refused)


def fit_input_size(nominal: tuple[int, int], width: int, height: int) -> tuple[int, int]:
    """The input (w, h) of an any-size model for a width x height image: the multiple-of-32 size with about the
    nominal (w0, h0)'s pixel count (within ANY_SIZE_AREA_RANGE) whose aspect ratio is nearest the image's (ties:
    the pixel count nearest the nominal); the nominal size when no such size exists."""
    w0, h0 = int(nominal[0]), int(nominal[1])
    area, aspect = w0 * h0, width / height
    best, best_cost = (w0, h0), None
    for h in range(32, 8 * h0 + 1, 32):
        w = max(32, int(round(aspect * h / 32.0)) * 32)
        ratio = w * h / area
        if not ANY_SIZE_AREA_RANGE[0] <= ratio <= ANY_SIZE_AREA_RANGE[1]:
            continue
        cost = (round(abs(math.log((w / h) / aspect)), 6), abs(math.log(ratio)))
        if best_cost is None or cost < best_cost:
            best, best_cost = (w, h), cost
    return best


@dataclass(frozen=True)
class ModelInput:
    """An image pre-processed for the networks (OnnxModel.prepare): x (1,3,h,w) float32 in [0,1] at the model
    size, image_size (W, H) of the image it came from (the depth is resized back to it)."""

    x: np.ndarray
    image_size: tuple[int, int]


def euler_pose_to_matrix(vec) -> np.ndarray:
    """[tx,ty,tz,rx,ry,rz] -> 4x4 float64 T = [Rx@Ry@Rz t; 0 1] (same convention as geometry.pose_vec2mat)."""
    tx, ty, tz, rx, ry, rz = (float(v) for v in np.asarray(vec, dtype=np.float64).reshape(6))
    cx, sx, cy, sy, cz, sz = math.cos(rx), math.sin(rx), math.cos(ry), math.sin(ry), math.cos(rz), math.sin(rz)
    Rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    Ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    Rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = Rx @ Ry @ Rz
    T[:3, 3] = (tx, ty, tz)
    return T


class OnnxModel:
    """An exported SC-Depth model: depth (and optionally pose) ONNX sessions plus model.json metadata."""

    def __init__(self, model_dir, num_threads: int = DEFAULT_THREADS, providers: list[str] | None = None,
                 use_gpu: bool = True):
        import onnxruntime as ort

        self.model_dir = Path(model_dir)
        if self.model_dir.is_file():
            raise ModelError(f"model folder {self.model_dir}: is a file; expected the folder that holds depth.onnx "
                             "and model.json")
        if not self.model_dir.is_dir():
            raise ModelError(f"model folder {self.model_dir}: not found (expected depth.onnx, model.json)")
        meta_path = self.model_dir / "model.json"
        if not meta_path.is_file():
            raise ModelError(f"model folder {self.model_dir}: model.json not found")
        try:
            self.meta: dict = json.loads(meta_path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ModelError(f"{meta_path}: not valid JSON ({e})") from None
        version = self.meta.get("format_version", MODEL_FORMAT_VERSION)
        if not isinstance(version, int) or not 1 <= version <= MODEL_FORMAT_VERSION:
            raise ModelError(f"{meta_path}: field 'format_version' = {version!r}: expected an integer from 1 to "
                             f"{MODEL_FORMAT_VERSION} (a newer model format needs a newer pseudo-rgbd)")
        for key in ("input_width", "input_height"):
            if not isinstance(self.meta.get(key), int) or self.meta[key] <= 0:
                raise ModelError(f"{meta_path}: field '{key}': expected a positive integer")
        self.input_size: tuple[int, int] = (int(self.meta["input_width"]), int(self.meta["input_height"]))
        self.any_size = bool(self.meta.get("any_size", False))  # graphs accept any multiple-of-32 size
        # depth and pose translation x this = the model's units (adapt keeps the units of the model it started from)
        self.depth_unit_scale = _unit_scale(self.meta.get("depth_unit_scale", 1.0), self.model_dir)
        self._sizes: dict[tuple[int, int], tuple[int, int]] = {}
        files = self.meta.get("files") or {}
        depth_path = self.model_dir / (files.get("depth") or "depth.onnx")
        if not depth_path.is_file():
            raise ModelError(f"model folder {self.model_dir}: {depth_path.name} not found")
        pose_name = files.get("pose", "pose.onnx")
        pose_path = self.model_dir / pose_name if pose_name else None

        so = ort.SessionOptions()
        so.intra_op_num_threads = max(1, int(num_threads))
        so.inter_op_num_threads = 1
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        so.log_severity_level = 3
        # idle intra-op threads sleep instead of spin-waiting: the SLAM runs inference beside tracking, ORB and
        # BA threads, and on 2 cores the spinning took their CPU (7-Scenes run 12.8 -> 20.3 frames/s, KITTI 07
        # 10.3 -> 14.1, measured on the project's 2-core machine)
        so.add_session_config_entry("session.intra_op.allow_spinning", "0")
        if providers is None:
            avail = ort.get_available_providers()
            providers = (["CUDAExecutionProvider"] if use_gpu and "CUDAExecutionProvider" in avail else [])
            providers.append("CPUExecutionProvider")
        self.providers = list(providers)
        self.num_threads = int(num_threads)
        self._depth = self._session(ort, depth_path, so)
        self._depth_in = self._depth.get_inputs()[0].name
        self._depth_out = self._depth.get_outputs()[0].name
        self._pose = None
        if pose_path is not None and pose_path.is_file():
            self._pose = self._session(ort, pose_path, so)
            self._pose_in = [i.name for i in self._pose.get_inputs()]
            self._pose_out = [o.name for o in self._pose.get_outputs()]
            if len(self._pose_in) != 2:
                raise ModelError(f"{pose_path}: expected 2 inputs (tgt, ref), got {self._pose_in}")
        self._check_input_shape(self._depth, depth_path)

    def _session(self, ort, path: Path, so):
        try:
            return ort.InferenceSession(str(path), so, providers=self.providers)
        except Exception as e:  # noqa: BLE001 - onnxruntime raises various types for bad files
            raise ModelError(f"{path}: cannot be loaded by onnxruntime ({type(e).__name__}: {e})") from None

    def _check_input_shape(self, sess, path: Path) -> None:
        shape = sess.get_inputs()[0].shape
        w, h = self.input_size
        if len(shape) != 4 or shape[1] not in (3, "3") or (isinstance(shape[2], int) and shape[2] != h) or (
                isinstance(shape[3], int) and shape[3] != w):
            raise ModelError(f"{path}: input shape {shape} does not match model.json input {w}x{h} (B,3,{h},{w})")
        if self.any_size and len(shape) == 4 and (isinstance(shape[2], int) or isinstance(shape[3], int)):
            raise ModelError(f"{path}: model.json field 'any_size' is true but the graph's input is fixed at "
                             f"{shape}; re-export the model (pseudo-rgbd export MODEL --out MODEL --any-size)")

    # ------------------------------------------------------------------ properties
    @property
    def has_pose(self) -> bool:
        return self._pose is not None

    @property
    def min_depth(self) -> float:
        return float(self.meta.get("min_depth", 0.1))

    @property
    def max_depth(self) -> float:
        return float(self.meta.get("max_depth", 100.0))

    def input_size_for(self, width: int, height: int) -> tuple[int, int]:
        """(w, h) network input for an image of width x height: the model input size, or for an any-size model
        ``fit_input_size(input_size, width, height)``."""
        if not self.any_size:
            return self.input_size
        key = (int(width), int(height))
        if key not in self._sizes:
            self._sizes[key] = fit_input_size(self.input_size, width, height)
        return self._sizes[key]

    def aspect_mismatch(self, image_shape) -> float:
        """Relative aspect-ratio difference |r_img / r_net - 1| for an image of shape (H, W[, C]), r_net that of
        the network input the image runs at."""
        h, w = int(image_shape[0]), int(image_shape[1])
        mw, mh = self.input_size_for(w, h)
        return abs((w / h) / (mw / mh) - 1.0)

    # ------------------------------------------------------------------ preprocessing
    def prepare(self, rgb: np.ndarray) -> "ModelInput":
        """An image pre-processed once for both networks (a frame is the depth network's input and, twice, the
        pose network's: as the target and as the next frame's source)."""
        img = np.asarray(rgb)
        return ModelInput(self.preprocess(img), (int(img.shape[1]), int(img.shape[0])))

    def _tensor(self, img) -> np.ndarray:
        return img.x if isinstance(img, ModelInput) else self.preprocess(img)

    def preprocess(self, rgb: np.ndarray) -> np.ndarray:
        """RGB uint8 (H,W,3) (or (H,W) gray, or float in [0,1]) -> (1,3,h,w) float32 [0,1] at the model size."""
        img = np.asarray(rgb)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        if img.ndim != 3 or img.shape[2] not in (3, 4) or img.shape[0] < 2 or img.shape[1] < 2:
            raise ModelError(f"predict: expected an RGB image (H,W,3), got shape {img.shape}")
        img = img[:, :, :3]
        w, h = self.input_size_for(img.shape[1], img.shape[0])
        if img.shape[1] != w or img.shape[0] != h:
            shrink = img.shape[1] > w and img.shape[0] > h
            img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
        if img.dtype == np.uint8:
            x = img.astype(np.float32) * (1.0 / 255.0)
        else:
            x = img.astype(np.float32)
        return np.ascontiguousarray(x.transpose(2, 0, 1)[None])

    # ------------------------------------------------------------------ inference
    def predict_depth(self, rgb, resize_back: bool = True) -> np.ndarray:
        """Depth (float32, model units) at the input image size (or at the model size if not resize_back);
        rgb: an image or its ModelInput."""
        x = self._tensor(rgb)
        d = self._depth.run([self._depth_out], {self._depth_in: x})[0][0, 0]
        if self.depth_unit_scale != 1.0:
            d = d * np.float32(self.depth_unit_scale)
        if resize_back:
            W, H = rgb.image_size if isinstance(rgb, ModelInput) else np.asarray(rgb).shape[1::-1]
            if (W, H) != (d.shape[1], d.shape[0]):
                d = cv2.resize(d, (W, H), interpolation=cv2.INTER_LINEAR)
        return np.ascontiguousarray(d, dtype=np.float32)

    def predict_pose_vec(self, rgb_t, rgb_s) -> np.ndarray:
        """(6,) float64 [tx,ty,tz,rx,ry,rz] of T_st (t = target, s = source/reference); images or ModelInputs."""
        if self._pose is None:
            raise ModelError(f"model folder {self.model_dir}: has no pose.onnx (depth-only model)")
        feeds = {self._pose_in[0]: self._tensor(rgb_t), self._pose_in[1]: self._tensor(rgb_s)}
        vec = np.asarray(self._pose.run([self._pose_out[0]], feeds)[0], dtype=np.float64).reshape(6)
        vec[:3] *= self.depth_unit_scale
        return vec

    def predict_pose(self, rgb_t, rgb_s) -> np.ndarray:
        """4x4 float64 T_st mapping points of camera t into camera s (T_w_t = T_w_s @ T_st)."""
        return euler_pose_to_matrix(self.predict_pose_vec(rgb_t, rgb_s))

    def __repr__(self) -> str:
        w, h = self.input_size
        return f"OnnxModel({str(self.model_dir)!r}, {w}x{h}, pose={self.has_pose}, providers={self.providers})"


def _unit_scale(value, model_dir) -> float:
    """model.json "depth_unit_scale" checked: a positive finite number."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and v > 0):
        raise ModelError(f"{Path(model_dir) / 'model.json'}: field 'depth_unit_scale' is {value!r}; expected a "
                         "positive number (depth and pose translation are multiplied by it)")
    return v


def load_model(model_dir, num_threads: int = DEFAULT_THREADS, providers: list[str] | None = None,
               use_gpu: bool = True) -> OnnxModel:
    """Open a model folder (depth.onnx, optional pose.onnx, model.json); ModelError naming what is missing."""
    return OnnxModel(model_dir, num_threads=num_threads, providers=providers, use_gpu=use_gpu)
