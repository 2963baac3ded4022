"""The Python API: Pseudo-RGBD SLAM fed frame by frame from your own loop (a robot's camera callback, a
notebook), and the choices ``pseudo-rgbd run`` makes on the command line.

Usage::

    from pseudo_rgbd.api import Slam

    with Slam("cam.yaml") as slam:                  # default model, indoor preset
        for image, t in my_camera():                # image: (H,W,3) uint8 RGB at the calibration's size
            p = slam.track(image, t)                # p.T_wc: 4x4 camera-to-world, map units; p.tracked
    result = slam.result                            # SlamResult: every pose after BA and loops, the map
    slam.write("out/")                              # trajectory.tum, keyframes.tum, map_points.ply, run.json

Poses are in metres with sensor depth (``depth="sensor"``, pass ``depth=`` to ``track``), in the network's units
otherwise. Local mapping and loop closing run in their threads as in ``run``; ``track`` returns once the frame is
tracked.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .camera import Camera
from .errors import ConfigError, SequenceError
from .io.frame import FrameData
from .paths import MODELS_DIR, resolve_model_dir

DATASET_MODELS = {"KittiSequence": "kitti", "SevenScenesSequence": "7scenes"}  # reader -> its dataset's model
# every other input (videos, image folders, TUM folders, live cameras, this API): models/general
# (configs/train/general.yaml: real and generated video of many cameras, 7-Scenes depth kept by self-distillation)
GENERAL_MODEL = "general"


def default_model_dir(seq=None) -> Path:
    """models/kitti for KITTI sequences, models/7scenes for 7-Scenes folders, else models/GENERAL_MODEL."""
    return MODELS_DIR / DATASET_MODELS.get(type(seq).__name__, GENERAL_MODEL)


def depth_and_motion(cfg, model, depth: str):
    """(DepthSource, MotionModel) of a run: the network's depth or the sensor's, and the config's motion model."""
    from .slam.depth_source import NetDepth, SensorDepth
    from .slam.motion_model import MotionModel

    source = SensorDepth(cfg.depth_scale) if depth == "sensor" else NetDepth(model, cfg.depth_scale)
    return source, MotionModel(cfg.motion_model, model, cfg.depth_scale)


@dataclass
class TrackedPose:
    """One tracked frame: its number (in the order given), timestamp (s), T_wc (4x4, map units, the online
    estimate), whether it was tracked against the map, and its inlier count."""

    index: int
    timestamp: float
    T_wc: np.ndarray
    tracked: bool
    n_inliers: int


class Slam:
    """Pseudo-RGBD (or RGB-D) SLAM on frames you feed. ``calib``: a Camera or a calibration file (any format
    ``--calib`` reads; ``image_size`` for files without a size). ``model``: a model folder (default
    models/GENERAL_MODEL; not needed with ``depth="sensor"``). ``preset``: ``indoor``, ``driving`` or ``synthetic``
    (configs/presets/NAME.yaml) or a preset YAML path; ``overrides``: SECTION.KEY=VALUE strings as ``run --set``;
    ``deterministic``: as ``run --deterministic``."""

    def __init__(self, calib: Camera | str | Path, model: str | Path | None = None, depth: str = "net",
                 preset: str | Path = "indoor", overrides: list[str] | tuple = (),
                 loop_closing: bool = True, image_size: tuple[int, int] | None = None, fps: float = 30.0,
                 deterministic: bool = False):
        from .camera.calib import load_calibration
        from .settings import load_settings
        from .slam.system import System

        if depth not in ("net", "sensor"):
            raise ConfigError(f"depth '{depth}': expected 'net' or 'sensor'")
        self.camera = calib if isinstance(calib, Camera) else load_calibration(calib, image_size=image_size)
        self.settings = load_settings(preset, overrides)
        cfg, loop_cfg = self.settings.slam, self.settings.loop
        if deterministic:  # as run --deterministic: local mapping and loop closing inline, the same poses every time
            from .slam.config import deterministic as inline

            cfg = inline(cfg)
        if depth == "sensor" and cfg.motion_model == "pose_net":
            cfg = cfg.replace(motion_model="constant_velocity")  # metric depth, network-unit pose translation
        self.model, self.model_dir = None, None
        if depth == "net" or cfg.motion_model == "pose_net":
            from .learning.onnx_model import load_model

            self.model_dir = resolve_model_dir(model) if model else default_model_dir()
            self.model = load_model(self.model_dir)
        source, motion = depth_and_motion(cfg, self.model, depth)
        self.depth = depth
        self.fps = float(fps)
        self.system = System(self.camera, cfg, source, motion, loop_cfg=loop_cfg, loop_closing=loop_closing)
        self.result = None
        self._n = 0

    def track(self, image: np.ndarray, timestamp: float | None = None, depth: np.ndarray | None = None
              ) -> TrackedPose:
        """Track one frame: image (H,W,3) uint8 RGB or (H,W) gray at the calibration's size; timestamp in
        seconds (default: frame number / fps); depth (H,W) float32 metres, 0 = invalid (``depth="sensor"``)."""
        if self.result is not None:
            raise RuntimeError("Slam.track after finish()")
        img = np.asarray(image)
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        w, h = self.camera.width, self.camera.height
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8 or img.shape[:2] != (h, w):
            raise SequenceError(f"frame {self._n}: image {img.shape} {img.dtype}, expected ({h}, {w}, 3) uint8 RGB "
                                "(the calibration's size)")
        if self.depth == "sensor" and depth is None:
            raise SequenceError(f"frame {self._n}: depth='sensor' needs depth= with each frame")
        t = float(timestamp) if timestamp is not None else self._n / self.fps
        rec = self.system.process(FrameData(self._n, t, img, depth))
        m = self.system.map
        with m.lock:
            T_wc = self.system.record_pose(rec)
        self._n += 1
        return TrackedPose(rec.index, rec.timestamp, T_wc, rec.tracked, rec.n_inliers)

    def finish(self):
        """Stop local mapping and loop closing; returns the SlamResult (also ``self.result``). Idempotent."""
        if self.result is None:
            self.result = self.system.finish()
        return self.result

    def write(self, out_dir: str | Path) -> dict:
        """Write the run's outputs (docs/OUTPUTS.md) into out_dir; returns the run.json dict."""
        from .slam.run_outputs import write_outputs

        return write_outputs(self.finish(), out_dir, {"camera": self.camera.to_dict(), "depth": self.depth})

    def load_map(self, map_dir: str | Path, localize: bool = False) -> list[str]:
        """Start in a map saved by ``run --save-map`` or save_map (before the first frame; ``localize``: track
        against it without adding to it). Refused (ConfigError) for another camera or vocabulary; returns the
        warnings (another depth source or model)."""
        from .slam.map_io import load_compatible

        saved, warnings = load_compatible(map_dir, self.system.cam, self._map_identity())
        self.system.load_map(saved, localize=localize)
        return warnings

    def save_map(self, map_dir: str | Path) -> dict:
        """Write the map (docs/OUTPUTS.md, "Saved maps") after finish(); returns its manifest."""
        self.finish()
        return self.system.save_map(map_dir, self._map_identity(), {"input": "api", "depth": self.depth})

    def _map_identity(self) -> dict:
        from .slam.map_io import map_identity

        return map_identity(self.system.loop_cfg.vocabulary_path(), self.system.cfg, self.depth, self.model,
                            self.model_dir)

    def __enter__(self) -> "Slam":
        return self

    def __exit__(self, *exc) -> None:
        self.finish()
