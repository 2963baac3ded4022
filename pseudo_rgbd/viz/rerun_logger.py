"""Live/recorded Rerun view of a SLAM run (rerun-sdk 0.41, one RecordingStream, no global state).

Poses are camera-to-world T_wc (4x4, metres); they are logged as Transform3D with relation
ParentFromChild (world-from-camera) and a Pinhole with camera_xyz=RDF. Images are downsampled by
``image_scale`` and JPEG-compressed, depth is logged as float16 metres, so a recording stays small.
Every method may be called from any thread (a lock serialises them) and logs at the last frame
given to ``log_frame`` unless ``frame=`` is passed.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import ConfigError, PseudoRGBDError
from ..flat_config import fill_flat_dataclass
from . import blueprint as bp

log = logging.getLogger(__name__)

MODES = ("off", "save", "spawn", "serve", "connect")


@dataclass
class VizConfig:
    """What the Rerun view logs (the ``viz`` section of a preset, configs/presets/*.yaml)."""

    image_scale: float = 0.5  # logged image / depth resolution relative to the tracked frame (0, 1]
    jpeg_quality: int = 75  # JPEG quality of the logged images [1, 100]
    depth_every: int = 1  # log the depth map every this many frames
    trajectory_every: int = 10  # re-log the whole trajectory line every this many frames (and at the end)

    @staticmethod
    def from_dict(d: dict | None, source: str = "viz") -> "VizConfig":
        cfg = fill_flat_dataclass(VizConfig, d, source)
        cfg.validate(source)
        return cfg

    def validate(self, source: str = "viz") -> None:
        """ConfigError naming the first key out of its range."""
        cfg = self
        checks = (("image_scale", 0 < cfg.image_scale <= 1, "a factor in (0, 1]"),
                  ("jpeg_quality", 1 <= cfg.jpeg_quality <= 100, "an integer in [1, 100]"),
                  ("depth_every", cfg.depth_every >= 1, "a positive integer"),
                  ("trajectory_every", cfg.trajectory_every >= 1, "a positive integer"))
        for key, ok, expected in checks:
            if not ok:
                raise ConfigError(f"{source}: key '{key}' = {getattr(cfg, key)!r}: expected {expected}")


class RerunLogger:
    """Log a run to Rerun.

    mode: "off" (nothing), "save" (out_dir/recording.rrd, the default), "spawn" (start a native
    viewer), "serve" (gRPC server + web viewer on localhost; prints the URL), "connect" (to a running
    viewer at ``url``, e.g. rerun+http://127.0.0.1:9876/proxy).
    """

    def __init__(
        self,
        mode: str = "save",
        out_dir: str | Path | None = None,
        url: str | None = None,
        app_id: str = "pseudo-rgbd",
        cfg: VizConfig | None = None,
        grpc_port: int | None = None,
        web_port: int | None = None,
        recording_id: str | None = None,
    ):
        if mode not in MODES:
            raise ConfigError(f"--rerun '{mode}': expected one of {', '.join(MODES)}")
        if mode == "save" and out_dir is None:
            raise ConfigError("--rerun save: expected an output directory")
        if mode == "connect" and not url:
            raise ConfigError("--rerun connect: expected the viewer's URL in --rerun-url (e.g. rerun+http://127.0.0.1:9876/proxy)")
        cfg = cfg or VizConfig()
        cfg.validate()
        self.mode = mode
        self.image_scale = float(cfg.image_scale)
        self.jpeg_quality = int(cfg.jpeg_quality)
        self.depth_every = int(cfg.depth_every)
        self.trajectory_every = int(cfg.trajectory_every)
        self.path: Path | None = None
        self.url: str | None = None
        self._lock = threading.Lock()
        self._frame = 0
        self._traj: list[np.ndarray] = []
        self._traj_logged = 0  # length of the trajectory when it was last logged
        self._loops: list[np.ndarray] = []
        self._camera_logged: Camera | None = None
        self._closed = False
        self.rec = None
        if mode == "off":
            return
        import rerun as rr

        self._rr = rr
        self.rec = rr.RecordingStream(app_id, recording_id=recording_id)
        blueprint = bp.default_blueprint()
        if mode == "save":
            out = Path(out_dir)
            out.mkdir(parents=True, exist_ok=True)
            self.path = out / "recording.rrd"
            self.rec.save(self.path, default_blueprint=blueprint)
        elif mode == "spawn":
            try:
                self.rec.spawn(default_blueprint=blueprint)
            except Exception as e:
                raise PseudoRGBDError(f"--rerun spawn: could not start the Rerun viewer ({e}); try --rerun save or serve") from None
        elif mode == "serve":
            kw = {} if grpc_port is None else {"grpc_port": int(grpc_port)}
            self.url = self.rec.serve_grpc(default_blueprint=blueprint, **kw)
            wkw = {} if web_port is None else {"web_port": int(web_port)}
            rr.serve_web_viewer(connect_to=self.url, open_browser=False, **wkw)
            port = web_port or 9090
            print(f"Rerun web viewer: http://localhost:{port}/?url={self.url}  (native: rerun {self.url})")
        elif mode == "connect":
            self.url = url
            try:
                self.rec.connect_grpc(url, default_blueprint=blueprint)
            except Exception as e:
                raise ConfigError(f"--rerun-url {url}: not a Rerun viewer URL ({e})") from None
        self.rec.log(bp.WORLD, rr.ViewCoordinates.RDF, static=True)

    @property
    def enabled(self) -> bool:
        return self.rec is not None and not self._closed

    def _at(self, frame: int | None, timestamp: float | None = None) -> None:
        """Set this thread's time for the recording (thread-local in Rerun, so set on every call)."""
        self.rec.set_time("frame", sequence=int(self._frame if frame is None else frame))
        if timestamp is not None:
            self.rec.set_time("time", duration=float(timestamp))

    # --- per frame ------------------------------------------------------------------------------
    def log_frame(
        self,
        i: int,
        timestamp: float,
        T_wc: np.ndarray,
        camera: Camera,
        rgb: np.ndarray | None = None,
        depth: np.ndarray | None = None,
        keypoints_uv: np.ndarray | None = None,
        tracked: bool = True,
    ) -> None:
        """Camera pose + pinhole, JPEG image, depth (metres), keypoints (N,2 input pixels) of frame i."""
        if not self.enabled:
            return
        import cv2

        rr = self._rr
        T_wc = np.asarray(T_wc, dtype=np.float64)
        with self._lock:
            self._frame = int(i)
            self._at(i, timestamp)
            w = max(1, int(round(camera.width * self.image_scale)))
            h = max(1, int(round(camera.height * self.image_scale)))
            cam_s = camera if (w, h) == (camera.width, camera.height) else camera.scaled(w, h)
            if cam_s != self._camera_logged:
                self.rec.log(
                    bp.IMAGE,
                    rr.Pinhole(image_from_camera=cam_s.K, resolution=[w, h], camera_xyz=rr.ViewCoordinates.RDF),
                    static=True,
                )
                self._camera_logged = cam_s
            self.rec.log(
                bp.CAMERA,
                rr.Transform3D(
                    translation=T_wc[:3, 3], mat3x3=T_wc[:3, :3], relation=rr.TransformRelation.ParentFromChild
                ),
            )
            self._traj.append(T_wc[:3, 3].copy())
            if rgb is not None:
                img = np.asarray(rgb)
                if img.ndim == 2:
                    img = np.repeat(img[..., None], 3, axis=2)
                if (img.shape[1], img.shape[0]) != (w, h):
                    img = cv2.resize(img, (w, h), interpolation=cv2.INTER_AREA)
                ok, jpg = cv2.imencode(".jpg", np.ascontiguousarray(img[..., ::-1]),
                                       [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
                if ok:
                    self.rec.log(bp.IMAGE, rr.EncodedImage(contents=jpg.tobytes(), media_type="image/jpeg"))
            if depth is not None and i % self.depth_every == 0:
                d = np.asarray(depth, dtype=np.float32)
                if (d.shape[1], d.shape[0]) != (w, h):
                    d = cv2.resize(d, (w, h), interpolation=cv2.INTER_NEAREST)
                d = np.where(np.isfinite(d), d, 0.0).astype(np.float16)
                self.rec.log(bp.DEPTH, rr.DepthImage(d, meter=1.0))
            if keypoints_uv is not None:
                uv = np.asarray(keypoints_uv, dtype=np.float64).reshape(-1, 2)
                # pixel-centre-exact rescale, as Camera.scaled
                uv_s = (uv + 0.5) * [w / camera.width, h / camera.height] - 0.5
                color = [0, 220, 0] if tracked else [230, 40, 40]
                self.rec.log(bp.KEYPOINTS, rr.Points2D(uv_s, colors=color, radii=rr.Radius.ui_points(2.0)))
            if len(self._traj) % self.trajectory_every == 0:
                self._log_trajectory()

    def _log_trajectory(self, force: bool = False) -> None:
        if len(self._traj) >= 2 and (force or len(self._traj) != self._traj_logged):
            self.rec.log(bp.TRAJECTORY, self._rr.LineStrips3D([np.asarray(self._traj)], colors=[255, 170, 0]))
            self._traj_logged = len(self._traj)

    def log_trajectory(self, poses: list[np.ndarray] | np.ndarray, frame: int | None = None) -> None:
        """Replace the trajectory line with corrected poses (N,4,4) T_wc (e.g. after a loop closure)."""
        if not self.enabled:
            return
        with self._lock:
            self._at(frame)
            self._traj = [np.asarray(T)[:3, 3].copy() for T in poses]
            self._log_trajectory(force=True)

    # --- map ------------------------------------------------------------------------------------
    def log_keyframes(self, poses: list[np.ndarray] | np.ndarray, frame: int | None = None) -> None:
        """All current keyframe poses (list of T_wc): their centres as points."""
        if not self.enabled:
            return
        with self._lock:
            self._at(frame)
            c = np.asarray([np.asarray(T)[:3, 3] for T in poses], dtype=np.float64).reshape(-1, 3)
            self.rec.log(bp.KEYFRAMES, self._rr.Points3D(c, colors=[40, 120, 255], radii=self._rr.Radius.ui_points(5.0)))

    def log_map_points(self, xyz: np.ndarray, rgb: np.ndarray | None = None, frame: int | None = None) -> None:
        """Sparse map points (N,3) world metres, optional colours (N,3) uint8."""
        if not self.enabled:
            return
        with self._lock:
            self._at(frame)
            xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
            colors = [200, 200, 200] if rgb is None else np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
            self.rec.log(bp.MAP_POINTS, self._rr.Points3D(xyz, colors=colors, radii=self._rr.Radius.ui_points(1.5)))

    def log_loop_edge(self, T_a: np.ndarray, T_b: np.ndarray, frame: int | None = None) -> None:
        """Add a loop-closure edge between two keyframe poses (T_wc); logs all edges so far."""
        if not self.enabled:
            return
        with self._lock:
            self._at(frame)
            self._loops.append(np.stack([np.asarray(T_a)[:3, 3], np.asarray(T_b)[:3, 3]]).astype(np.float64))
            self.rec.log(bp.LOOPS, self._rr.LineStrips3D(self._loops, colors=[255, 0, 255]))

    def log_mesh(self, mesh, frame: int | None = None) -> None:
        """Dense mesh: a legacy o3d TriangleMesh, a dense.MeshData, or (vertices, triangles, colors uint8)."""
        if not self.enabled:
            return
        if isinstance(mesh, tuple):
            v, t, c = mesh
        else:
            v, t = np.asarray(mesh.vertices), np.asarray(mesh.triangles)
            c = getattr(mesh, "colors", None)
            if c is None:
                c = np.asarray(mesh.vertex_colors)
                c = (np.clip(c, 0, 1) * 255 + 0.5).astype(np.uint8) if len(c) == len(v) else None
        if len(v) == 0 or len(t) == 0:
            return
        with self._lock:
            self._at(frame)
            self.rec.log(
                bp.MESH,
                self._rr.Mesh3D(
                    vertex_positions=np.asarray(v, np.float32),
                    triangle_indices=np.asarray(t, np.uint32),
                    vertex_colors=None if c is None else np.asarray(c, np.uint8),
                ),
            )

    def log_scalars(self, i: int, values: dict[str, float]) -> None:
        """Time series at frame i: {name: value} -> plots/<name> (e.g. 'ms/track', 'tracked_points')."""
        if not self.enabled:
            return
        with self._lock:
            self._at(i)
            for k, v in values.items():
                if v is None or not np.isfinite(v):
                    continue
                self.rec.log(f"{bp.PLOTS}/{k}", self._rr.Scalars(float(v)))

    def close(self) -> None:
        """Log the final trajectory, flush and disconnect (a 'serve' server stops here). Idempotent."""
        if not self.enabled:
            self._closed = True
            return
        with self._lock:
            self._closed = True
            try:
                self._at(None)
                self._log_trajectory()
                self.rec.flush()
            except Exception as e:  # e.g. --rerun connect to a viewer that is not running
                where = f" at {self.url}" if self.url else ""
                raise PseudoRGBDError(f"--rerun {self.mode}: the recording could not be sent to the Rerun "
                                      f"viewer{where} ({e}); is the viewer running?") from None
            finally:
                try:
                    self.rec.disconnect()
                except Exception:  # noqa: BLE001 - the flush error above (or none) is the one to report
                    pass

    def __enter__(self) -> "RerunLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
