"""Where each frame's depth comes from: the ONNX depth network (pseudo-RGBD) or the sensor (RGB-D)."""

from __future__ import annotations

import cv2
import numpy as np

from ..io.frame import FrameData


class DepthSource:
    """Depth (H,W) float32 at the tracking resolution (w,h), 0 = invalid, times ``scale``."""

    name = "none"

    def __init__(self, scale: float = 1.0):
        self.scale = float(scale)

    def __call__(self, fd: FrameData, size: tuple[int, int]) -> np.ndarray:
        raise NotImplementedError


class SensorDepth(DepthSource):
    """The sequence's own depth (metres), nearest-neighbour resized (no mixing across edges). A frame without
    a depth map (file missing or unreadable) gets none (zeros): System tracks it in 2D and lists it."""

    name = "sensor"

    def __call__(self, fd: FrameData, size: tuple[int, int]) -> np.ndarray:
        if fd.depth is None:
            return np.zeros((size[1], size[0]), np.float32)
        d = fd.depth
        if (d.shape[1], d.shape[0]) != tuple(size):
            d = cv2.resize(d, size, interpolation=cv2.INTER_NEAREST)
        return d.astype(np.float32) * self.scale if self.scale != 1.0 else d.astype(np.float32, copy=False)


class NetDepth(DepthSource):
    """Depth predicted by an OnnxModel (model units), bilinearly resized to the tracking resolution."""

    name = "net"

    def __init__(self, model, scale: float = 1.0):
        super().__init__(scale)
        self.model = model

    def __call__(self, fd: FrameData, size: tuple[int, int], net_input=None) -> np.ndarray:
        """net_input: fd.image already pre-processed (OnnxModel.prepare), else fd.image is."""
        d = self.model.predict_depth(fd.image if net_input is None else net_input)
        if (d.shape[1], d.shape[0]) != tuple(size):
            d = cv2.resize(d, size, interpolation=cv2.INTER_LINEAR)
        d = np.asarray(d, dtype=np.float32)
        return d * self.scale if self.scale != 1.0 else d
