"""Tiny ray-cast renderer of a textured box room, shared by tests/test_v2.py and tests/test_v3.py.

Exact ground truth: every pixel's depth and the camera poses (T_wc) are known analytically.
"""

from __future__ import annotations

import numpy as np

from pseudo_rgbd.geometry.transforms import so3_exp

# planes n . X = d (world frame, camera a looks along +z), with texture axes (u, v)
PLANES = [
    (np.array([0.0, 0.0, -1.0]), -5.0, np.array([1.0, 0, 0]), np.array([0, 1.0, 0])),  # back wall z = 5
    (np.array([0.0, -1.0, 0.0]), -1.5, np.array([1.0, 0, 0]), np.array([0, 0, 1.0])),  # floor y = 1.5
    (np.array([0.0, 1.0, 0.0]), -1.5, np.array([1.0, 0, 0]), np.array([0, 0, 1.0])),  # ceiling y = -1.5
    (np.array([1.0, 0.0, 0.0]), -2.5, np.array([0, 0, 1.0]), np.array([0, 1.0, 0])),  # left wall x = -2.5
    (np.array([-1.0, 0.0, 0.0]), -2.5, np.array([0, 0, 1.0]), np.array([0, 1.0, 0])),  # right wall x = 2.5
    (np.array([0.0, 0.0, -1.0]), -3.0, np.array([1.0, 0, 0]), np.array([0, 1.0, 0])),  # panel z = 3 (bounded)
]
PANEL = (-1.2, 0.3, -0.8, 0.6)  # x0, x1, y0, y1 of the bounded panel


def texture(seed: int = 0, size: int = 1024) -> np.ndarray:
    """(size,size,3) uint8 multi-scale blob texture (many SIFT features), sampled with wrap-around."""
    import cv2

    rng = np.random.default_rng(seed)
    acc = np.zeros((size, size, 3), np.float32)
    for sigma, amp in ((1.5, 1.0), (4.0, 1.5), (12.0, 2.0)):
        n = rng.normal(size=(size, size, 3)).astype(np.float32)
        acc += amp * cv2.GaussianBlur(n, (0, 0), sigma, borderType=cv2.BORDER_REFLECT) * sigma
    acc = (acc - acc.mean()) / (acc.std() + 1e-6)
    return np.clip(128 + 55 * acc, 0, 255).astype(np.uint8)


def K_of(width: int, height: int, f: float | None = None) -> np.ndarray:
    f = f or 0.9 * width
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def pose(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = so3_exp(np.asarray(rotvec, float))
    T[:3, 3] = t
    return T


def render(T_wc: np.ndarray, K: np.ndarray, width: int, height: int, tex: np.ndarray,
           px_per_m: float = 120.0) -> tuple[np.ndarray, np.ndarray]:
    """(rgb uint8 (H,W,3), z-depth float32 (H,W) metres) of the room seen from camera T_wc."""
    import cv2

    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    rays_c = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # z = 1
    R, o = T_wc[:3, :3], T_wc[:3, 3]
    rays_w = rays_c @ R.T
    best = np.full((height, width), np.inf)
    mu = np.zeros((height, width), np.float32)
    mv = np.zeros((height, width), np.float32)
    for k, (n, d, ua, va) in enumerate(PLANES):
        den = rays_w @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (d - n @ o) / den
        X = o + t[..., None] * rays_w
        ok = np.isfinite(t) & (t > 1e-6) & (t < best)
        if k == len(PLANES) - 1:
            x0, x1, y0, y1 = PANEL
            ok &= (X[..., 0] > x0) & (X[..., 0] < x1) & (X[..., 1] > y0) & (X[..., 1] < y1)
        best = np.where(ok, t, best)
        off = 97.0 * k  # different texture region per plane
        mu = np.where(ok, (X @ ua) * px_per_m + off, mu)
        mv = np.where(ok, (X @ va) * px_per_m + 1.7 * off, mv)
    size = tex.shape[0]
    img = cv2.remap(tex, np.mod(mu, size).astype(np.float32), np.mod(mv, size).astype(np.float32),
                    cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    depth = np.where(np.isfinite(best), best, 0).astype(np.float32)  # t along a z=1 ray = z-depth
    return img, depth
