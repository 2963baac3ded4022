"""Batched differentiable geometry for self-supervised depth: back-projection, rigid transform,
projection, bilinear sampling, pose vector <-> matrix, inverse warping of images and depths.

Pixel convention: pixel (u, v) = (column, row) with integer coordinates at pixel CENTRES, i.e. the
OpenCV/K convention (top-left pixel centre is (0,0)).  Sampling uses ``F.grid_sample(align_corners=True)``
with ``x_norm = 2u/(W-1) - 1`` so that u = 0 and u = W-1 map exactly onto the first/last pixel centres.
A projected point is valid when its depth in the source camera is > ``MIN_Z`` and it lands inside
[0, W-1] x [0, H-1].

Pose: a 6-vector [tx,ty,tz,rx,ry,rz] (radians, R = Rx @ Ry @ Rz) or a (B,4,4) matrix T_ref<-tgt mapping
target-camera points into the reference camera, as output by PoseNet(tgt, ref).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

MIN_Z = 1e-3  # points closer than this (or behind) the projecting camera are invalid (model units)
BORDER_TOL = 1e-3  # pixels: projections this far outside [0,W-1] still count as inside (float round-off)


# ----------------------------------------------------------------------------- pose conversions
def euler2mat(angle: torch.Tensor) -> torch.Tensor:
    """(B,3) Euler angles [rx, ry, rz] in radians -> (B,3,3) rotation R = Rx(rx) @ Ry(ry) @ Rz(rz)."""
    B = -1  # reshape with an inferred batch (ONNX-friendly)
    x, y, z = angle[:, 0], angle[:, 1], angle[:, 2]
    zeros = torch.zeros_like(x)
    ones = torch.ones_like(x)
    cx, sx, cy, sy, cz, sz = torch.cos(x), torch.sin(x), torch.cos(y), torch.sin(y), torch.cos(z), torch.sin(z)
    rx = torch.stack([ones, zeros, zeros, zeros, cx, -sx, zeros, sx, cx], 1).view(B, 3, 3)
    ry = torch.stack([cy, zeros, sy, zeros, ones, zeros, -sy, zeros, cy], 1).view(B, 3, 3)
    rz = torch.stack([cz, -sz, zeros, sz, cz, zeros, zeros, zeros, ones], 1).view(B, 3, 3)
    return rx @ ry @ rz


def pose_vec2mat(vec: torch.Tensor) -> torch.Tensor:
    """(B,6) [tx,ty,tz,rx,ry,rz] -> (B,4,4) T = [Rx@Ry@Rz  t; 0 0 0 1] (T_ref<-tgt)."""
    R = euler2mat(vec[:, 3:])
    t = vec[:, :3].unsqueeze(-1)
    top = torch.cat([R, t], 2)
    bottom = torch.cat([torch.zeros_like(vec[:, :3]), torch.ones_like(vec[:, :1])], 1).unsqueeze(1)  # no in-place: ONNX
    return torch.cat([top, bottom], 1)


def mat2euler(R: torch.Tensor) -> torch.Tensor:
    """(B,3,3) rotation -> (B,3) [rx,ry,rz] with R = Rx@Ry@Rz (inverse of euler2mat, |ry| < pi/2)."""
    # R = Rx Ry Rz: R[0,2] = sin(ry); R[0,0] = cy cz, R[0,1] = -cy sz; R[1,2] = -sx cy, R[2,2] = cx cy
    ry = torch.asin(R[:, 0, 2].clamp(-1.0, 1.0))
    rz = torch.atan2(-R[:, 0, 1], R[:, 0, 0])
    rx = torch.atan2(-R[:, 1, 2], R[:, 2, 2])
    return torch.stack([rx, ry, rz], 1)


def pose_mat2vec(T: torch.Tensor) -> torch.Tensor:
    """(B,4,4) or (B,3,4) -> (B,6) [tx,ty,tz,rx,ry,rz] (inverse of pose_vec2mat)."""
    return torch.cat([T[:, :3, 3], mat2euler(T[:, :3, :3])], 1)


def invert_pose_mat(T: torch.Tensor) -> torch.Tensor:
    """Inverse of a batch of rigid (B,4,4) transforms."""
    R = T[:, :3, :3]
    t = T[:, :3, 3:]
    Rt = R.transpose(1, 2)
    out = torch.zeros_like(T)
    out[:, :3, :3] = Rt
    out[:, :3, 3:] = -Rt @ t
    out[:, 3, 3] = 1.0
    return out


def as_pose_mat(pose: torch.Tensor) -> torch.Tensor:
    """Accept a (B,6) pose vector, (B,3,4) or (B,4,4) matrix; return (B,4,4)."""
    if pose.dim() == 2 and pose.shape[1] == 6:
        return pose_vec2mat(pose)
    if pose.dim() == 3 and pose.shape[1:] == (4, 4):
        return pose
    if pose.dim() == 3 and pose.shape[1:] == (3, 4):
        bottom = torch.zeros(pose.shape[0], 1, 4, dtype=pose.dtype, device=pose.device)
        bottom[:, 0, 3] = 1.0
        return torch.cat([pose, bottom], 1)
    raise ValueError(f"pose must be (B,6), (B,3,4) or (B,4,4), got {tuple(pose.shape)}")


def _as_K(K: torch.Tensor, B: int) -> torch.Tensor:
    """(3,3) or (B,3,3) (or (B,4,4)) intrinsics -> (B,3,3)."""
    if K.dim() == 2:
        K = K.unsqueeze(0)
    K = K[:, :3, :3]
    if K.shape[0] == 1 and B > 1:
        K = K.expand(B, 3, 3)
    return K


# ----------------------------------------------------------------------------- pixel grids
_GRID_CACHE: dict = {}


def pixel_grid(h: int, w: int, dtype=torch.float32, device=None) -> torch.Tensor:
    """(1,3,H*W) homogeneous pixel centres [u; v; 1] (u = column, v = row), cached per (h,w,dtype,device)."""
    key = (h, w, dtype, str(device))
    g = _GRID_CACHE.get(key)
    if g is None:
        v, u = torch.meshgrid(
            torch.arange(h, dtype=dtype, device=device), torch.arange(w, dtype=dtype, device=device), indexing="ij"
        )
        g = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(h * w, dtype=dtype, device=device)], 0).unsqueeze(0)
        if len(_GRID_CACHE) > 16:
            _GRID_CACHE.clear()
        _GRID_CACHE[key] = g
    return g


def backproject(depth: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Depth (B,1,H,W), K (B,3,3) -> camera points (B,3,H*W) of every pixel centre."""
    B, _, h, w = depth.shape
    Kb = _as_K(K, B)
    rays = torch.linalg.inv(Kb) @ pixel_grid(h, w, depth.dtype, depth.device)
    return rays * depth.reshape(B, 1, -1)


def project(points: torch.Tensor, K: torch.Tensor, T: torch.Tensor, h: int, w: int):
    """Points (B,3,H*W) in the target camera -> (uv (B,H,W,2) pixels in the ref image, z (B,1,H,W) in ref camera)."""
    B = points.shape[0]
    P = _as_K(K, B) @ as_pose_mat(T)[:, :3, :]
    cam = P[:, :, :3] @ points + P[:, :, 3:]
    z = cam[:, 2:3]
    uv = cam[:, :2] / z.clamp(min=MIN_Z)
    return uv.view(B, 2, h, w).permute(0, 2, 3, 1), z.view(B, 1, h, w)


def pixels_to_grid(uv: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """Pixel coordinates (B,H,W,2) -> grid_sample coordinates in [-1,1] (align_corners=True convention)."""
    scale = torch.tensor([2.0 / max(w - 1, 1), 2.0 / max(h - 1, 1)], dtype=uv.dtype, device=uv.device)
    return uv * scale - 1.0


def sample(img: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """Bilinearly sample img (B,C,H,W) at pixel coords uv (B,H',W',2); zeros outside the image."""
    h, w = img.shape[-2:]
    grid = pixels_to_grid(uv, h, w)
    return F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)


def valid_projection_mask(uv: torch.Tensor, z: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(B,1,H,W) float mask: z > MIN_Z and uv inside [0,W-1]x[0,H-1]."""
    u, v = uv[..., 0], uv[..., 1]
    tol = BORDER_TOL
    inside = (u >= -tol) & (u <= w - 1 + tol) & (v >= -tol) & (v <= h - 1 + tol)
    return (inside.unsqueeze(1) & (z > MIN_Z)).to(uv.dtype)


def inverse_warp(ref_img: torch.Tensor, tgt_depth: torch.Tensor, ref_depth: torch.Tensor | None,
                 pose: torch.Tensor, K: torch.Tensor):
    """Synthesise the target view from the reference image using the target depth and T_ref<-tgt.

    ref_img (B,C,H,W); tgt_depth, ref_depth (B,1,H,W) (ref_depth may be None); pose (B,6) vector or (B,4,4)
    T_ref<-tgt; K (3,3)/(B,3,3) of this resolution.  Returns
      warped_img       (B,C,H,W)  ref_img sampled at the projections of the target pixels (I_a'),
      valid_mask       (B,1,H,W)  1 where the projection is in front of the ref camera and inside the image,
      projected_depth  (B,1,H,W)  ref_depth sampled there (D_b'), or None,
      computed_depth   (B,1,H,W)  depth of the target points in the ref camera (D_b^a).
    """
    B, _, h, w = tgt_depth.shape
    pts = backproject(tgt_depth, K)
    uv, z = project(pts, K, pose, h, w)
    grid = pixels_to_grid(uv, h, w)
    warped = F.grid_sample(ref_img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    projected = None
    if ref_depth is not None:
        projected = F.grid_sample(ref_depth, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    mask = valid_projection_mask(uv, z, h, w)
    return warped, mask, projected, z
