"""Pinhole camera with Brown-Conrady distortion that scales its intrinsics with the image.

Pixel convention: (u, v) with the centre of the top-left pixel at (0, 0), as OpenCV.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np


@dataclass(frozen=True)
class Camera:
    """Intrinsics of one camera for images of ``width`` x ``height`` pixels.

    dist: OpenCV order (k1, k2, p1, p2, k3). bf: stereo baseline times fx (pixels*metres),
    as in ORB-SLAM2 settings, or None. depth_map_factor: depth PNG units per metre, or None.
    depth_K: (fx, fy, cx, cy) of the depth camera when the depth maps are NOT registered to this (colour)
    camera, at this image size, or None; readers resample such depth into this camera (register_depth).
    depth_t: (tx, ty, tz) metres, depth-camera points into this camera's frame, X = X_depth + depth_t (the
    rotation between the two is neglected); None or zeros = the same optical centre.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))
    fps: float | None = None
    bf: float | None = None
    depth_map_factor: float | None = None
    depth_K: tuple | None = None
    depth_t: tuple | None = None

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix (float64)."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) in pixels."""
        return (self.width, self.height)

    @property
    def dist_coeffs(self) -> np.ndarray:
        return np.asarray(self.dist, dtype=np.float64)

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(np.abs(self.dist_coeffs) > 0))

    @staticmethod
    def from_K(K: np.ndarray, width: int = 0, height: int = 0, **kw) -> "Camera":
        """The camera of a 3x3 intrinsic matrix; without a size (0 x 0) it serves projection only."""
        K = np.asarray(K, dtype=np.float64)
        return Camera(float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]), int(width), int(height), **kw)

    @staticmethod
    def from_dict(d: dict) -> "Camera":
        """The camera of ``to_dict`` (intrinsics, size, distortion, fps, bf, depth_map_factor)."""
        return Camera(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]), int(d["width"]),
                      int(d["height"]), tuple(float(x) for x in (d.get("distortion") or (0.0,) * 5)),
                      fps=d.get("fps"), bf=d.get("bf"), depth_map_factor=d.get("depth_map_factor"))

    @staticmethod
    def from_fov(width: int, height: int, fov_deg: float) -> "Camera":
        """A guess without calibration: square pixels, the principal point at the image centre, the horizontal
        field of view fov_deg, no distortion."""
        f = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
        return Camera(float(f), float(f), width / 2.0, height / 2.0, int(width), int(height))

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera for the image resized to (width, height).

        Uses the pixel-centre-exact mapping u' = (u + 0.5) * sx - 0.5 (as cv2.resize); bf scales with fx.
        """
        sx, sy = width / self.width, height / self.height
        return replace(
            self,
            fx=self.fx * sx,
            fy=self.fy * sy,
            cx=(self.cx + 0.5) * sx - 0.5,
            cy=(self.cy + 0.5) * sy - 0.5,
            width=int(width),
            height=int(height),
            bf=None if self.bf is None else self.bf * sx,
            depth_K=None if self.depth_K is None else (self.depth_K[0] * sx, self.depth_K[1] * sy,
                                                       (self.depth_K[2] + 0.5) * sx - 0.5,
                                                       (self.depth_K[3] + 0.5) * sy - 0.5),
        )

    def register_depth(self, depth: np.ndarray) -> np.ndarray:
        """Depth map (H,W) in metres of the depth camera (depth_K) resampled into this camera; unchanged
        when depth_K is None; 0 = no depth. With a depth_t baseline every depth pixel is moved into this
        camera and splatted to its nearest pixel, the nearest surface winning (occluded and disoccluded
        pixels get the right depth or none); without one, an inverse nearest lookup (same centre)."""
        if self.depth_K is None:
            return depth
        if self.depth_t is not None and any(x != 0.0 for x in self.depth_t):
            return self._splat_depth(depth)
        import cv2

        dfx, dfy, dcx, dcy = self.depth_K
        u = np.arange(self.width, dtype=np.float32)
        v = np.arange(self.height, dtype=np.float32)
        mu = np.broadcast_to(((u - self.cx) * (dfx / self.fx) + dcx)[None, :], (self.height, self.width))
        mv = np.broadcast_to(((v - self.cy) * (dfy / self.fy) + dcy)[:, None], (self.height, self.width))
        return cv2.remap(depth, np.ascontiguousarray(mu), np.ascontiguousarray(mv), cv2.INTER_NEAREST,
                         borderMode=cv2.BORDER_CONSTANT, borderValue=0)

    def _splat_depth(self, depth: np.ndarray) -> np.ndarray:
        dfx, dfy, dcx, dcy = self.depth_K
        tx, ty, tz = (np.float32(x) for x in self.depth_t)
        hd, wd = depth.shape
        flat = depth.ravel()
        idx = np.flatnonzero((flat > 0) & (flat < np.inf))
        z = flat[idx].astype(np.float32)
        ray_x = ((np.arange(wd, dtype=np.float32) - np.float32(dcx)) / np.float32(dfx))[idx % wd]
        ray_y = ((np.arange(hd, dtype=np.float32) - np.float32(dcy)) / np.float32(dfy))[idx // wd]
        zc = z + tz
        front = zc > 1e-6
        inv = np.float32(1.0) / np.where(front, zc, np.float32(1.0))
        uc = np.rint(np.float32(self.fx) * (ray_x * z + tx) * inv + np.float32(self.cx))
        vc = np.rint(np.float32(self.fy) * (ray_y * z + ty) * inv + np.float32(self.cy))
        ok = front & (uc >= 0) & (uc < self.width) & (vc >= 0) & (vc < self.height)
        lin = vc[ok].astype(np.int64) * self.width + uc[ok].astype(np.int64)
        zc = zc[ok]
        # far first, so the nearest depth of a pixel is written last; the order by millimetre (uint16: numpy's
        # radix sort, 10x faster than sorting floats) is exact to 1 mm; depths beyond 65 m tie
        key = (65535 - np.minimum(np.rint(zc * 1000.0), 65535)).astype(np.uint16)
        order = np.argsort(key, kind="stable")
        out = np.zeros(self.height * self.width, dtype=depth.dtype)
        out[lin[order]] = zc[order]
        return out.reshape(self.height, self.width)

    def cropped(self, x0: int, y0: int, width: int, height: int) -> "Camera":
        """The same camera for the crop [x0, x0+width) x [y0, y0+height)."""
        if x0 < 0 or y0 < 0 or x0 + width > self.width or y0 + height > self.height:
            raise ValueError(f"crop {x0},{y0},{width}x{height} outside image {self.width}x{self.height}")
        return replace(self, cx=self.cx - x0, cy=self.cy - y0, width=int(width), height=int(height))

    def flipped(self) -> "Camera":
        """The same camera for the horizontally mirrored image."""
        t = None if self.depth_t is None else (-self.depth_t[0], self.depth_t[1], self.depth_t[2])
        return replace(self, cx=self.width - 1 - self.cx, depth_t=t)

    def undistorted(self) -> "Camera":
        """The pinhole camera of the undistorted image (same K, no distortion)."""
        return replace(self, dist=(0.0, 0.0, 0.0, 0.0, 0.0))

    def undistort_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """cv2.remap maps (map_x, map_y) from the distorted image to the undistorted one, same K."""
        import cv2

        return cv2.initUndistortRectifyMap(
            self.K, self.dist_coeffs, None, self.K, (self.width, self.height), cv2.CV_32FC1
        )

    def undistort_points(self, uv: np.ndarray) -> np.ndarray:
        """Undistorted pixel coordinates (N,2) of distorted pixels (N,2), same K."""
        if not self.has_distortion or len(uv) == 0:
            return np.asarray(uv, dtype=np.float64)
        import cv2

        pts = np.asarray(uv, dtype=np.float64).reshape(-1, 1, 2)
        # OpenCV's default of 5 fixed-point iterations leaves ~0.02 px error near the corners for
        # k1 ~ -0.3; iterate to convergence instead.
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)
        return cv2.undistortPoints(pts, self.K, self.dist_coeffs, None, None, self.K, crit).reshape(-1, 2)

    # ---------------------------------------------------------------- the pinhole model (no distortion)
    # Camera frame: x right, y down, z forward (optical axis), any length unit; pixels (u, v) as above.
    def pixels(self, x: np.ndarray, y: np.ndarray, iz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u, v) = (fx x iz + cx, fy y iz + cy) of camera coordinates x, y at inverse depth iz = 1/z (arrays that
        broadcast): the form that shares iz with a Jacobian (motion-only BA). Not bit-equal to project's x / z."""
        return self.fx * x * iz + self.cx, self.fy * y * iz + self.cy

    def _uvz(self, X_c: np.ndarray, z_min: float, front: bool):
        z = X_c[..., 2]
        zs = safe_depth(z, z_min, front)
        return self.fx * X_c[..., 0] / zs + self.cx, self.fy * X_c[..., 1] / zs + self.cy, z, zs

    def project(self, X_c: np.ndarray, z_min: float = 1e-12, front: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Pixels (...,2) and depths z (...) of camera-frame points X_c (...,3): u = fx x / z + cx, v = fy y / z + cy.
        Depths too close to 0 divide by safe_depth(z, z_min, front) instead, so every pixel is finite; which points
        are valid (z > z_min, inside the image) is the caller's test on z."""
        u, v, z, _ = self._uvz(X_c, z_min, front)
        return np.stack([u, v], -1), z

    def project_stereo(self, X_c: np.ndarray, bf: float, z_min: float = 1e-12, front: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """project plus the virtual right coordinate uR = u - bf / z (...) of a stereo rig with baseline x fx bf
        (px x the unit of X_c; ORB-SLAM2's RGB-D residual): (uv (...,2), uR (...), z (...))."""
        u, v, z, zs = self._uvz(X_c, z_min, front)
        return np.stack([u, v], -1), u - bf / zs, z

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Camera-frame points (...,3) of pixels uv (...,2) at z-depths (...) (the inverse of project)."""
        x = (uv[..., 0] - self.cx) / self.fx * depth
        y = (uv[..., 1] - self.cy) / self.fy * depth
        return np.stack([x, y, depth], -1)

    def backproject_depth(self, depth: np.ndarray) -> np.ndarray:
        """Camera-frame points (H,W,3) of a full z-depth map (H,W) in metres."""
        h, w = depth.shape
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        return self.unproject(np.stack([u, v], -1), depth)

    def to_dict(self) -> dict:
        return {
            "fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy,
            "width": self.width, "height": self.height, "distortion": list(self.dist),
            "fps": self.fps, "bf": self.bf, "depth_map_factor": self.depth_map_factor,
        }


def safe_depth(z: np.ndarray, z_min: float, front: bool = False) -> np.ndarray:
    """The depths to divide by: z, or z_min where |z| <= z_min (front: where z <= z_min, points behind the camera
    too; otherwise those keep their negative depth)."""
    if front:
        return np.where(z > z_min, z, z_min)
    return np.where(np.abs(z) > z_min, z, z_min)


@dataclass(frozen=True)
class StereoCamera:
    """The SLAM's camera: the pinhole ``camera`` of the undistorted tracking image with the virtual stereo
    baseline x fx ``bf`` (px x depth unit) of the SLAM configuration, not of the lens (ORB-SLAM2 RGB-D: a
    keypoint at depth d is a stereo observation with uR = u - bf/d). Used by tracking, local mapping, the
    optimiser (motion-only BA, local BA; converted to GTSAM in optimizer.gtsam_calibrations) and loop
    verification. Picklable (sent to the BA process)."""

    camera: Camera
    bf: float

    # the pinhole intrinsics (px) of camera
    fx = property(lambda self: self.camera.fx)
    fy = property(lambda self: self.camera.fy)
    cx = property(lambda self: self.camera.cx)
    cy = property(lambda self: self.camera.cy)

    def pixels(self, x: np.ndarray, y: np.ndarray, iz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Camera.pixels."""
        return self.camera.pixels(x, y, iz)

    def project(self, X_c: np.ndarray, z_min: float = 1e-12, front: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Camera.project."""
        return self.camera.project(X_c, z_min, front)

    def project_stereo(self, X_c: np.ndarray, z_min: float = 1e-12, front: bool = False
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Camera.project_stereo with this bf: (uv (...,2), uR = u - bf/z (...), z (...))."""
        return self.camera.project_stereo(X_c, self.bf, z_min, front)
