"""Dense map: TSDF fusion of keyframes (colour + metric depth + T_wc) with Open3D's VoxelBlockGrid.

Frames: poses are camera-to-world T_wc (4x4, metres); Open3D's world-to-camera extrinsic is formed
only inside this module. Depth is z-depth in metres, 0 = invalid.

The map keeps every integrated keyframe (colour as JPEG, depth as zlib'd float16, at the integration
resolution) with its id and pose, so that ``update_poses`` after a loop closure can rebuild the grid
from the corrected poses. Memory is bounded by ``integrate_scale`` (resolution of what is fused and
kept), ``store_compress`` and ``max_blocks`` (a hard cap on allocated voxel blocks: the hash map is
grown by this module, never past it plus one keyframe's blocks; a 16^3 block of tsdf float32 + weight uint16 + colour 3 x uint16
takes 48 KiB, so the default 30000 blocks is at most ~1.4 GiB). Stored keyframes cost ~170 KiB each at
640x480 (JPEG q90 + zlib float16 depth).

The legacy ``o3d.pipelines.integration.ScalableTSDFVolume`` of open3d 0.20 extracts an empty mesh
on this setup; the tensor ``o3d.t.geometry.VoxelBlockGrid`` is used instead.
"""

from __future__ import annotations

import logging
import time
import zlib
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import ConfigError
from ..flat_config import fill_flat_dataclass
from ..geometry.transforms import inv_T, rotation_angle

log = logging.getLogger(__name__)


@dataclass
class DenseConfig:
    """TSDF settings (lengths in metres), the ``dense`` section of a preset (configs/presets/*.yaml); the defaults
    are for handheld indoor video, configs/presets/driving.yaml has the driving ones."""

    voxel_size: float = 0.02  # m, voxel edge length
    sdf_trunc: float = 0.08  # m, TSDF truncation distance (>= 2 voxels is sensible)
    depth_min: float = 0.1  # m, nearer depths are ignored
    depth_max: float = 4.0  # m, farther depths are ignored (depth cap)
    block_resolution: int = 16  # voxels per block edge
    block_count: int = 2000  # initial hash-map capacity in blocks (allocated up front; grows x2 up to max_blocks)
    max_blocks: int = 30000  # hard cap on allocated blocks (30000 x 48 KiB = 1.4 GiB); no new blocks beyond it
    weight_threshold: float = 1.0  # extract voxels with weight > this (each keyframe adds 1: 1.0 = seen twice)
    integrate_scale: float = 1.0  # keyframes are resized by this factor before fusing and storing
    consistency_threshold: float | None = None  # drop pixels with |d1-d2|/(d1+d2) > this vs the previous keyframe; None = off
    store_compress: bool = True  # keep keyframes as JPEG colour + zlib float16 depth (else raw uint8 + float16)
    jpeg_quality: int = 90  # JPEG quality of stored keyframe colour
    reintegrate_min_motion: float = 1e-4  # m / rad; update_poses ignores pose changes smaller than this
    worker: str = "process"  # DenseWorker backend: "process" (off the GIL), "thread" or "inline"
    worker_nice: int = 5  # "process" worker: niceness added to the child, so fusion yields the CPU to tracking
    queue_size: int = 32  # bounded keyframe queue of the worker; a put waits only when it is full
    device: str = "CPU:0"  # Open3D device

    def in_units(self, metres_per_unit: float) -> "DenseConfig":
        """The same config for depth and poses in other units (e.g. network depth in model units).

        The lengths (voxel_size, sdf_trunc, depth_min, depth_max) are metres here; fed with depth whose
        unit is ``metres_per_unit`` metres, they are divided by it, so the map keeps its metric
        resolution (7-Scenes with models/7scenes: 1 model unit ~ 5.1 m, `eval depth`'s scale_mean, so 0.02 m
        voxels are 0.004 units; left in metres they would be 10 cm voxels and a 51 cm near cut-off).
        """
        if not (metres_per_unit > 0 and np.isfinite(metres_per_unit)):
            raise ConfigError(f"dense: metres_per_unit: expected a positive number, got {metres_per_unit!r}")
        k = 1.0 / float(metres_per_unit)
        return replace(self, voxel_size=self.voxel_size * k, sdf_trunc=self.sdf_trunc * k,
                       depth_min=self.depth_min * k, depth_max=self.depth_max * k)

    @staticmethod
    def from_dict(d: dict | None, source: str = "dense") -> "DenseConfig":
        """Config from a YAML mapping (a preset's ``dense`` section) over the defaults.

        Raises ConfigError naming the key for unknown keys or bad values.
        """
        cfg = fill_flat_dataclass(DenseConfig, d, source, nullable=("consistency_threshold",))
        cfg.validate(source)
        return cfg

    def validate(self, source: str = "dense") -> None:
        def bad(name, expected):
            raise ConfigError(f"{source}: field '{name}': expected {expected}, got {getattr(self, name)!r}")

        if not self.voxel_size > 0:
            bad("voxel_size", "a positive length in metres")
        if not self.sdf_trunc >= self.voxel_size:
            bad("sdf_trunc", f">= voxel_size ({self.voxel_size})")
        if not 0 <= self.depth_min < self.depth_max:
            bad("depth_max", f"> depth_min ({self.depth_min})")
        if self.block_resolution < 1:
            bad("block_resolution", "a positive integer")
        if self.block_count < 1 or self.max_blocks < 1:
            bad("max_blocks", "a positive integer")
        if not 0 < self.integrate_scale <= 4:
            bad("integrate_scale", "a factor in (0, 4]")
        if self.consistency_threshold is not None and not 0 < self.consistency_threshold < 1:
            bad("consistency_threshold", "null or a relative difference in (0, 1)")
        if self.worker not in ("process", "thread", "inline"):
            bad("worker", "'process', 'thread' or 'inline'")
        if not 0 <= self.worker_nice <= 19:
            bad("worker_nice", "an integer niceness increment in [0, 19]")
        if self.queue_size < 1:
            bad("queue_size", "a positive integer")
        if not 1 <= self.jpeg_quality <= 100:
            bad("jpeg_quality", "an integer in [1, 100]")

    @property
    def block_bytes(self) -> int:
        """Bytes of one voxel block (tsdf f32 + weight u16 + colour 3 x u16 per voxel)."""
        return self.block_resolution**3 * (4 + 2 + 6)


@dataclass
class MeshData:
    """A coloured triangle mesh as plain arrays (picklable, for the worker and Rerun).

    vertices (N,3) float32 world metres, triangles (M,3) int32, colors (N,3) uint8 RGB.
    """

    vertices: np.ndarray
    triangles: np.ndarray
    colors: np.ndarray

    @staticmethod
    def from_o3d(mesh) -> "MeshData":
        v = np.asarray(mesh.vertices, dtype=np.float32)
        c = np.asarray(mesh.vertex_colors)
        c = (np.clip(c, 0, 1) * 255 + 0.5).astype(np.uint8) if len(c) == len(v) else np.full((len(v), 3), 200, np.uint8)
        return MeshData(v, np.asarray(mesh.triangles, dtype=np.int32), c)

    def to_o3d(self):
        import open3d as o3d

        m = o3d.geometry.TriangleMesh()
        m.vertices = o3d.utility.Vector3dVector(self.vertices.astype(np.float64))
        m.triangles = o3d.utility.Vector3iVector(self.triangles.astype(np.int32))
        m.vertex_colors = o3d.utility.Vector3dVector(self.colors.astype(np.float64) / 255.0)
        if len(self.triangles):
            m.compute_vertex_normals()
        return m


@dataclass
class _Keyframe:
    """A stored keyframe at integration resolution (depth already capped and masked)."""

    kf_id: int
    T_wc: np.ndarray
    shape: tuple[int, int]
    rgb: bytes | np.ndarray  # JPEG bytes or (H,W,3) uint8
    depth: bytes | np.ndarray  # zlib'd float16 bytes or (H,W) float16

    @property
    def nbytes(self) -> int:
        return sum(len(x) if isinstance(x, bytes) else x.nbytes for x in (self.rgb, self.depth))


def consistency_mask(
    depth: np.ndarray,
    depth_ref: np.ndarray,
    T_ref_cur: np.ndarray,
    camera: Camera,
    threshold: float = 0.05,
    keep_unverified: bool = True,
) -> np.ndarray:
    """Pixels of ``depth`` that agree with a neighbouring keyframe's depth (thesis D_diff / M_s, Eqn 3.5/3.7).

    depth, depth_ref: (H,W) z-depth in metres (0 = invalid) of this and the reference keyframe, both
    for ``camera``. T_ref_cur: 4x4 mapping points of this camera into the reference camera
    (= inv(T_w_ref) @ T_w_cur). Each valid pixel is back-projected, moved into the reference camera,
    projected, and compared with the reference depth at the nearest pixel:
    D_diff = |z_proj - d_ref| / (z_proj + d_ref). Returns (H,W) bool, True = keep (D_diff <= threshold).
    Invalid pixels of ``depth`` are False; pixels that leave the reference image or hit an invalid
    reference depth are ``keep_unverified``.
    """
    depth = np.asarray(depth, dtype=np.float64)
    h, w = depth.shape
    if depth_ref.shape != (h, w):
        raise ValueError(f"depth_ref shape {depth_ref.shape} != depth shape {(h, w)}")
    valid = np.isfinite(depth) & (depth > 0)
    keep = np.zeros((h, w), bool)
    vs, us = np.nonzero(valid)
    if len(us) == 0:
        return keep
    uv = np.stack([us, vs], 1).astype(np.float64)
    X = camera.unproject(uv, depth[vs, us])
    X_r = X @ T_ref_cur[:3, :3].T + T_ref_cur[:3, 3]
    uv_r, z = camera.project(X_r)
    ur = np.rint(uv_r[:, 0]).astype(np.int64)
    vr = np.rint(uv_r[:, 1]).astype(np.int64)
    inside = (z > 1e-9) & (ur >= 0) & (ur < w) & (vr >= 0) & (vr < h)
    d_ref = np.zeros(len(us))
    d_ref[inside] = depth_ref[vr[inside], ur[inside]]
    checked = inside & np.isfinite(d_ref) & (d_ref > 0)
    ok = np.full(len(us), keep_unverified)
    diff = np.abs(z[checked] - d_ref[checked]) / (z[checked] + d_ref[checked])
    ok[checked] = diff <= threshold
    keep[vs, us] = ok
    return keep


def _pose_motion(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """max(translation change in m, rotation change in rad) between two poses."""
    dT = inv_T(T_a) @ T_b
    return max(float(np.linalg.norm(dT[:3, 3])), rotation_angle(dT[:3, :3]))


class TSDFMap:
    """TSDF volume over keyframes; not thread-safe (use one thread, e.g. via DenseWorker)."""

    def __init__(self, cfg: DenseConfig, camera: Camera):
        import open3d as o3d

        cfg.validate()
        self.cfg = cfg
        self.camera = camera
        w = max(1, int(round(camera.width * cfg.integrate_scale)))
        h = max(1, int(round(camera.height * cfg.integrate_scale)))
        self.int_camera = camera if (w, h) == (camera.width, camera.height) else camera.scaled(w, h)
        self._o3d = o3d
        try:
            self._dev = o3d.core.Device(cfg.device)
        except Exception:
            raise ConfigError(f"dense: field 'device': expected an Open3D device like 'CPU:0', got {cfg.device!r}") from None
        if self._dev.get_type() == o3d.core.Device.DeviceType.CUDA and not o3d.core.cuda.is_available():
            raise ConfigError(f"dense: field 'device': {cfg.device} requested but this Open3D has no CUDA device")
        self._K = o3d.core.Tensor(self.int_camera.K, o3d.core.float64)
        self._trunc_mult = float(cfg.sdf_trunc / cfg.voxel_size)
        self._kfs: dict[int, _Keyframe] = {}
        self._prev: tuple[int, np.ndarray] | None = None  # (kf_id, unmasked depth) of the last keyframe
        self._dirty = False
        self._cap_warned = False
        self.blocks_refused = 0
        self.last_timing: dict[str, float] = {}  # ms of the last integrate: prepare (caps, mask), store, fuse
        self._new_grid()

    # --- grid ---------------------------------------------------------------------------------
    def _new_grid(self) -> None:
        o3d = self._o3d
        c = self.cfg
        self._vbg = o3d.t.geometry.VoxelBlockGrid(
            attr_names=("tsdf", "weight", "color"),
            attr_dtypes=(o3d.core.float32, o3d.core.uint16, o3d.core.uint16),
            attr_channels=((1), (1), (3)),
            voxel_size=c.voxel_size,
            block_resolution=c.block_resolution,
            block_count=min(c.block_count, c.max_blocks),
            device=self._dev,
        )

    @property
    def num_blocks(self) -> int:
        return int(self._vbg.hashmap().size())

    @property
    def keyframe_ids(self) -> list[int]:
        return list(self._kfs)

    @property
    def dirty(self) -> bool:
        """True when poses changed and the grid waits for ``rebuild()``."""
        return self._dirty

    def poses(self) -> dict[int, np.ndarray]:
        return {k: kf.T_wc.copy() for k, kf in self._kfs.items()}

    @property
    def capacity(self) -> int:
        """Allocated voxel blocks (<= max_blocks unless block_count was larger)."""
        return int(self._vbg.hashmap().capacity())

    def memory_bytes(self) -> dict:
        """Approximate memory in bytes: used and allocated voxel blocks, stored keyframes."""
        return {
            "blocks": self.num_blocks * self.cfg.block_bytes,
            "allocated": self.capacity * self.cfg.block_bytes,
            "keyframes": sum(kf.nbytes for kf in self._kfs.values()),
        }

    # --- keyframe storage -----------------------------------------------------------------------
    def _prepare(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Resize to integration resolution; depth to float32 metres with the caps applied."""
        import cv2

        cam = self.int_camera
        if rgb.shape[:2] != depth.shape[:2]:
            raise ValueError(f"rgb {rgb.shape[:2]} and depth {depth.shape[:2]} sizes differ")
        if (rgb.shape[1], rgb.shape[0]) != (self.camera.width, self.camera.height):
            raise ValueError(
                f"keyframe is {rgb.shape[1]}x{rgb.shape[0]} but the camera is {self.camera.width}x{self.camera.height}"
            )
        if rgb.ndim == 2:
            rgb = np.repeat(rgb[..., None], 3, axis=2)
        if (cam.width, cam.height) != (rgb.shape[1], rgb.shape[0]):
            rgb = cv2.resize(rgb, (cam.width, cam.height), interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth.astype(np.float32), (cam.width, cam.height), interpolation=cv2.INTER_NEAREST)
        d = np.asarray(depth, dtype=np.float32).copy()
        d[~np.isfinite(d) | (d < self.cfg.depth_min) | (d > self.cfg.depth_max)] = 0.0
        # round through float16 so the first fusion and a rebuild from storage see the same depth
        d = d.astype(np.float16).astype(np.float32)
        return np.ascontiguousarray(rgb, dtype=np.uint8), d

    def _store(self, kf_id: int, rgb: np.ndarray, depth: np.ndarray, T_wc: np.ndarray) -> None:
        import cv2

        if self.cfg.store_compress:
            ok, jpg = cv2.imencode(".jpg", rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, int(self.cfg.jpeg_quality)])
            rgb_s = jpg.tobytes()
            depth_s = zlib.compress(depth.astype(np.float16).tobytes(), 1)
        else:
            rgb_s, depth_s = rgb.copy(), depth.astype(np.float16)
        self._kfs[kf_id] = _Keyframe(kf_id, np.array(T_wc, dtype=np.float64), depth.shape, rgb_s, depth_s)

    def _load(self, kf: _Keyframe) -> tuple[np.ndarray, np.ndarray]:
        import cv2

        h, w = kf.shape
        if isinstance(kf.rgb, bytes):
            rgb = cv2.imdecode(np.frombuffer(kf.rgb, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]
            depth = np.frombuffer(zlib.decompress(kf.depth), np.float16).reshape(h, w)
        else:
            rgb, depth = kf.rgb, kf.depth
        return np.ascontiguousarray(rgb), depth.astype(np.float32)

    # --- fusion --------------------------------------------------------------------------------
    def _fuse(self, rgb: np.ndarray, depth: np.ndarray, T_wc: np.ndarray) -> None:
        o3d = self._o3d
        c = self.cfg
        if not np.any(depth > 0):
            return
        d_img = o3d.t.geometry.Image(o3d.core.Tensor(np.ascontiguousarray(depth, np.float32), device=self._dev))
        c_img = o3d.t.geometry.Image(
            o3d.core.Tensor(np.ascontiguousarray(rgb, np.float32) * (1.0 / 255.0), device=self._dev)
        )
        E = o3d.core.Tensor(inv_T(T_wc), o3d.core.float64)  # Open3D extrinsic = world-to-camera
        try:
            coords = self._vbg.compute_unique_block_coordinates(d_img, self._K, E, 1.0, c.depth_max, self._trunc_mult)
        except RuntimeError as e:  # Open3D raises when no block is touched
            if "No block is touched" in str(e):
                return
            raise
        if len(coords) == 0:
            return
        hm = self._vbg.hashmap()
        size, cap = int(hm.size()), int(hm.capacity())
        if size + len(coords) > min(cap, c.max_blocks):  # may add blocks: enforce the cap, grow the map here
            _, found = hm.find(coords)
            found = found.cpu().numpy().astype(bool)
            new = np.flatnonzero(~found)
            allowed = max(0, c.max_blocks - size)
            if len(new) > allowed:
                keep = found.copy()
                keep[new[:allowed]] = True
                self.blocks_refused += len(new) - allowed
                if not self._cap_warned:
                    log.warning("dense map reached max_blocks=%d; new regions are no longer mapped", c.max_blocks)
                    self._cap_warned = True
                if not keep.any():
                    return
                coords = coords[o3d.core.Tensor(keep, device=coords.device)]
            # Open3D grows the map (x2) whenever size + len(coords) > capacity, counting blocks that
            # already exist; reserving that much here keeps capacity <= max_blocks + one keyframe's blocks
            need = size + len(coords)
            if need > cap:
                hm.reserve(max(min(2 * cap, c.max_blocks), need))
        self._vbg.integrate(coords, d_img, c_img, self._K, self._K, E, 1.0, c.depth_max, self._trunc_mult)

    def integrate(self, kf_id: int, rgb: np.ndarray, depth: np.ndarray, T_wc: np.ndarray) -> int:
        """Fuse one keyframe: rgb (H,W,3) uint8, depth (H,W) float32 metres (0 = invalid), T_wc 4x4.

        Applies the depth caps and, when ``consistency_threshold`` is set, the consistency mask
        against the previous keyframe; stores the keyframe for re-integration. Integrating an id
        that is already stored replaces it (the grid is then rebuilt lazily). Returns the number of
        depth pixels fused.
        """
        t0 = time.perf_counter()
        T_wc = np.asarray(T_wc, dtype=np.float64)
        rgb_i, d = self._prepare(np.asarray(rgb), np.asarray(depth))
        thr = self.cfg.consistency_threshold
        prev = self._prev
        self._prev = (kf_id, d)
        if thr is not None and prev is not None and prev[0] in self._kfs and prev[0] != kf_id:
            T_prev = self._kfs[prev[0]].T_wc
            m = consistency_mask(d, prev[1], inv_T(T_prev) @ T_wc, self.int_camera, thr)
            d = np.where(m, d, 0.0).astype(np.float32)
        t1 = time.perf_counter()
        replaced = kf_id in self._kfs
        if replaced:
            del self._kfs[kf_id]
            self._dirty = True
        self._store(kf_id, rgb_i, d, T_wc)
        t2 = time.perf_counter()
        if not self._dirty:
            self._fuse(rgb_i, d, T_wc)
        t3 = time.perf_counter()
        self.last_timing = {"prepare_ms": 1e3 * (t1 - t0), "store_ms": 1e3 * (t2 - t1), "fuse_ms": 1e3 * (t3 - t2)}
        return int(np.count_nonzero(d))

    def remove(self, kf_id: int) -> bool:
        """Forget a keyframe (e.g. culled by the SLAM); the grid is rebuilt lazily. False if unknown."""
        if self._kfs.pop(kf_id, None) is None:
            return False
        self._dirty = True
        return True

    def update_poses(self, poses: dict[int, np.ndarray], rebuild: bool = True) -> int:
        """Move stored keyframes to corrected T_wc (e.g. after a loop closure) and rebuild the grid.

        Unknown ids are ignored; changes below ``reintegrate_min_motion`` are ignored. With
        ``rebuild=False`` the grid is only marked dirty (``rebuild()`` or extraction rebuilds it).
        Returns the number of keyframes that moved.
        """
        moved = 0
        for k, T in poses.items():
            kf = self._kfs.get(int(k))
            if kf is None:
                continue
            T = np.asarray(T, dtype=np.float64)
            if _pose_motion(kf.T_wc, T) > self.cfg.reintegrate_min_motion:
                kf.T_wc = T.copy()
                moved += 1
        if moved:
            self._dirty = True
        if rebuild and self._dirty:
            self.rebuild()
        return moved

    def rebuild(self) -> None:
        """Re-create the grid from all stored keyframes at their current poses."""
        self._new_grid()
        self._cap_warned = False
        self.blocks_refused = 0
        for kf in self._kfs.values():
            rgb, d = self._load(kf)
            self._fuse(rgb, d, kf.T_wc)
        self._dirty = False

    # --- extraction -----------------------------------------------------------------------------
    def extract_mesh(self):
        """Coloured legacy ``o3d.geometry.TriangleMesh`` (world frame, metres) with vertex normals."""
        if self._dirty:
            self.rebuild()
        if self.num_blocks == 0:
            return self._o3d.geometry.TriangleMesh()
        mesh = self._vbg.extract_triangle_mesh(self.cfg.weight_threshold).to_legacy()
        _clip_colors(mesh)
        if len(mesh.triangles):
            mesh.compute_vertex_normals()
        return mesh

    def extract_points(self):
        """Coloured legacy ``o3d.geometry.PointCloud`` of the TSDF zero crossings (world frame)."""
        if self._dirty:
            self.rebuild()
        if self.num_blocks == 0:
            return self._o3d.geometry.PointCloud()
        pcd = self._vbg.extract_point_cloud(self.cfg.weight_threshold).to_legacy()
        _clip_colors(pcd)
        return pcd

    def save(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``mesh.ply`` and ``dense_points.ply`` into out_dir; returns their paths."""
        return save_geometry(out_dir, self.extract_mesh(), self.extract_points())


def _clip_colors(geom) -> None:
    """Clamp extracted colours to [0, 1] (the weighted average can overshoot by rounding)."""
    import open3d as o3d

    c = np.asarray(geom.vertex_colors if hasattr(geom, "vertex_colors") else geom.colors)
    if len(c) and (c.max() > 1.0 or c.min() < 0.0):
        v = o3d.utility.Vector3dVector(np.clip(c, 0.0, 1.0))
        if hasattr(geom, "vertex_colors"):
            geom.vertex_colors = v
        else:
            geom.colors = v


def save_geometry(out_dir: str | Path, mesh, points) -> dict[str, Path]:
    """Write a legacy mesh to out_dir/mesh.ply and a legacy point cloud to out_dir/dense_points.ply."""
    import open3d as o3d

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = {"mesh": out / "mesh.ply", "points": out / "dense_points.ply"}
    if len(mesh.vertices) == 0:
        log.warning("dense mesh is empty; writing an empty %s", paths["mesh"])
    o3d.io.write_triangle_mesh(str(paths["mesh"]), mesh, write_ascii=False)
    o3d.io.write_point_cloud(str(paths["points"]), points, write_ascii=False)
    return paths
