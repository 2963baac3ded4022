"""Ray-cast renderer of the synthetic scenes: RGB, exact z-depth, normals, object ids, moving masks.

One ray per pixel centre through Open3D's ``RaycastingScene`` (Embree, float32); the hit distance
is then recomputed in float64 from the hit triangle's plane, so depth is exact to float32
storage. Pixel convention: (u, v) with the centre of the top-left pixel at (0, 0), as Camera.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from ..camera import Camera
from .scene import Mesh, Scene
from .textures import MaterialTable, texture, triplanar_uv

MIN_GRAZING_COS = 0.05  # clamp of |cos(view, normal)| when sizing a pixel's footprint on the surface


def _mm(a: np.ndarray, M: np.ndarray) -> np.ndarray:
    """a @ M for (N,3) x (3,3); a contiguous M avoids numpy's slow strided path."""
    return a @ np.ascontiguousarray(M)


@dataclass
class RenderResult:
    """One rendered view.

    image: (H,W,3) uint8 RGB; depth: (H,W) float32 z-depth in the camera frame (m), 0 = no hit;
    static_depth: the same for the static scene alone (moving objects removed);
    moving_mask: (H,W) bool, True where a moving object is the first hit;
    object_id: (H,W) int32, static object index, n_static + k for moving object k, -1 for no hit;
    normals: (H,W,3) float32 unit world-frame normals facing the camera (0 where no hit).
    """

    image: np.ndarray
    depth: np.ndarray
    static_depth: np.ndarray
    moving_mask: np.ndarray
    object_id: np.ndarray
    normals: np.ndarray


class _TriangleSet:
    """Triangles in a RaycastingScene plus their float64 planes (unit normal n, offset d = n.v0)."""

    def __init__(self, mesh: Mesh) -> None:
        v, f = mesh.vertices, mesh.triangles
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(np.ascontiguousarray(v, np.float32)),
                                 o3d.core.Tensor(np.ascontiguousarray(f, np.uint32)))
        a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
        n = np.cross(b - a, c - a)
        self.normal = n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        self.offset = np.einsum("ij,ij->i", self.normal, a)

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hits of rays origin + t*dirs (dirs (N,3) float64).

        Returns t (N,) float64 (inf = miss), triangle index (N,) (-1 = miss) and the hit
        triangle's unit normal (N,3) (arbitrary where missed).
        """
        rays = np.empty((len(dirs), 6), np.float32)
        rays[:, :3] = origin
        rays[:, 3:] = dirs
        ans = self.scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        t32 = ans["t_hit"].numpy().astype(np.float64)
        prim = ans["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t32)
        prim[~hit] = -1
        safe = np.maximum(prim, 0)
        n = np.take(self.normal, safe, axis=0)
        dn = np.einsum("ij,ij->i", n, dirs)
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            t64 = (np.take(self.offset, safe) - n @ origin) / dn
        # keep the float64 plane intersection unless it is ill-conditioned (grazing / edge)
        ok = hit & (np.abs(t64 - t32) <= 1e-3 * t32 + 1e-4)
        return np.where(ok, t64, t32), prim, n


class Renderer:
    """Renders a Scene through a pinhole Camera (no distortion) at given poses and times."""

    def __init__(self, scene: Scene, camera: Camera) -> None:
        self.scene = scene
        self.camera = camera
        mesh, owner = scene.static_mesh()
        self._static = _TriangleSet(mesh)
        self._static_owner = owner
        self._obj_material = np.array([o.material for o in scene.objects] + [m.material for m in scene.moving])
        self._table = MaterialTable.build(scene.materials)
        self._n_static = len(scene.objects)
        if scene.moving:
            self._moving_owner = np.concatenate([np.full(len(m.mesh.triangles), k) for k, m in enumerate(scene.moving)])
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        self._dirs_c = np.stack([(u - camera.cx) / camera.fx, (v - camera.cy) / camera.fy, np.ones_like(u)],
                                -1).reshape(-1, 3)
        self._focal = 0.5 * (camera.fx + camera.fy)

    def _moving_rays(self, meshes: list[Mesh], R: np.ndarray, o: np.ndarray) -> np.ndarray | None:
        """Indices of the pixels whose rays may hit the moving objects (their projected bounding
        boxes), or None when none is in view."""
        cam = self.camera
        mask = np.zeros((cam.height, cam.width), bool)
        for m in meshes:
            lo, hi = m.vertices.min(0), m.vertices.max(0)
            corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
            Xc = _mm(corners - o, R)
            if np.all(Xc[:, 2] <= 0):
                continue
            if np.any(Xc[:, 2] <= 1e-3):
                return np.arange(cam.width * cam.height)  # straddles the camera plane: test every ray
            uv, _ = cam.project(Xc)
            u0, v0 = np.floor(uv.min(0)).astype(int) - 1
            u1, v1 = np.ceil(uv.max(0)).astype(int) + 2
            mask[max(v0, 0):max(min(v1, cam.height), 0), max(u0, 0):max(min(u1, cam.width), 0)] = True
        idx = np.flatnonzero(mask)
        return idx if len(idx) else None

    def render(self, T_wc: np.ndarray, t: float) -> RenderResult:
        """The view from camera pose T_wc (4x4, camera-to-world) at scene time t (s)."""
        cam = self.camera
        H, W = cam.height, cam.width
        R, o = T_wc[:3, :3], T_wc[:3, 3].astype(np.float64)
        dirs = _mm(self._dirs_c, R.T)  # camera z component 1 -> ray parameter = z-depth
        t_s, tri_s, normal = self._static.cast(o, dirs)
        obj = np.where(tri_s >= 0, np.take(self._static_owner, np.maximum(tri_s, 0)), -1)
        t_hit = t_s.copy()
        moving = np.zeros(len(dirs), bool)
        poses = []
        if self.scene.moving:
            poses = [m.motion.pose(t) for m in self.scene.moving]
            meshes = [m.mesh.transformed(P) for m, P in zip(self.scene.moving, poses)]
            idx = self._moving_rays(meshes, R, o)
            if idx is not None:
                dyn = _TriangleSet(Mesh.concat(meshes))
                t_d, tri_d, n_d = dyn.cast(o, dirs[idx])
                front = (tri_d >= 0) & (t_d < t_s[idx])
                sel = idx[front]
                moving[sel] = True
                t_hit[sel] = t_d[front]
                obj[sel] = self._n_static + self._moving_owner[tri_d[front]]
                normal[sel] = n_d[front]
        hit = obj >= 0
        h = slice(None) if hit.all() else np.flatnonzero(hit)

        # unit normals facing the camera
        d_h = dirs[h]
        dn = np.einsum("ij,ij->i", normal[h], d_h)
        n_h = normal[h] * -np.sign(dn)[:, None]
        out_n = np.zeros((len(dirs), 3), np.float32)
        out_n[h] = n_h
        img = np.empty((len(dirs), 3), np.float32)
        img[:] = np.asarray(self.scene.sky if self.scene.sky is not None else (0.0, 0.0, 0.0), np.float32)
        img[h] = self._shade(o, d_h, t_hit[h], n_h, np.abs(dn), obj[h], moving[h], poses)
        depth = np.where(hit, t_hit, 0.0).astype(np.float32)
        static_depth = np.where(tri_s >= 0, t_s, 0.0).astype(np.float32)
        image = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        return RenderResult(
            image=image.reshape(H, W, 3), depth=depth.reshape(H, W), static_depth=static_depth.reshape(H, W),
            moving_mask=moving.reshape(H, W), object_id=obj.astype(np.int32).reshape(H, W),
            normals=out_n.reshape(H, W, 3),
        )

    def _shade(self, o, dirs, t, n, abs_dn, obj, moving, poses) -> np.ndarray:
        """Colour (N,3) of hit points: procedural texture times Lambert shading of the fixed light.

        n: unit normals facing the camera; abs_dn = |n . dirs|.
        """
        p = o + t[:, None] * dirs
        dlen = np.sqrt(np.einsum("ij,ij->i", dirs, dirs))
        cosv = np.maximum(abs_dn / dlen, MIN_GRAZING_COS)
        footprint = (t * dlen / (self._focal * cosv)).astype(np.float32)  # pixel size on the surface (m)

        # texture frame: world for static objects, the object's own frame for moving ones
        p_tex, n_tex = p, n
        if moving.any():
            p_tex, n_tex = p.copy(), n.copy()
            for k, P in enumerate(poses):
                m = np.flatnonzero(obj == self._n_static + k)
                if len(m):
                    p_tex[m] = _mm(p[m] - P[:3, 3], P[:3, :3])
                    n_tex[m] = _mm(n[m], P[:3, :3])
        u, v = triplanar_uv(p_tex, n_tex)
        albedo = texture(u, v, footprint, np.take(self._obj_material, obj), self._table)

        light = self.scene.light
        if light.kind == "point":
            L = light.vector - p
            lam = np.einsum("ij,ij->i", n, L) / np.sqrt(np.einsum("ij,ij->i", L, L))
        else:
            lam = n @ light.vector
        shade = (light.ambient + (1.0 - light.ambient) * np.maximum(lam, 0.0)).astype(np.float32)
        albedo *= shade[:, None]
        return albedo
