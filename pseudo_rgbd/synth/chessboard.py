"""A planar chessboard filmed by a camera of known intrinsics, for testing calibration: each view is the exact
projection of the board plane (its homography K [r1 r2 t]), rendered at twice the resolution and area-averaged.
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from .paths import rot_x, rot_y, rot_z

PX_PER_SQUARE = 48  # board texture resolution
SUPERSAMPLE = 2  # render at this multiple of the image size, then area-average (antialiasing)


def board_texture(board: tuple[int, int]) -> np.ndarray:
    """(H,W) uint8 chessboard of board = (columns, rows) inner corners, one white square of margin around it; the
    first inner corner sits at texture pixel (2 P, 2 P), P = PX_PER_SQUARE."""
    cols, rows = board[0] + 1, board[1] + 1  # squares
    P = PX_PER_SQUARE
    tex = np.full(((rows + 2) * P, (cols + 2) * P), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            if (r + c) % 2 == 0:
                tex[(r + 1) * P:(r + 2) * P, (c + 1) * P:(c + 2) * P] = 0
    return tex


def chessboard_views(camera: Camera, n: int, board: tuple[int, int] = (9, 6), square: float = 0.025,
                     seed: int = 0) -> list[np.ndarray]:
    """n RGB views (H,W,3) uint8 of the board (``square`` metres) from random poses in front of ``camera``
    (pinhole; its distortion is ignored): 0.3-0.7 m away, tilted up to 40 degrees, rolled up to 30, anywhere in the
    image with the whole board visible."""
    import cv2

    rng = np.random.default_rng(seed)
    tex = board_texture(board)
    P = PX_PER_SQUARE
    A = np.array([[square / P, 0, -2 * square], [0, square / P, -2 * square], [0, 0, 1]])  # texture px -> plane m
    S = SUPERSAMPLE
    K = camera.K.copy()
    K[:2] *= S
    K[0, 2], K[1, 2] = (camera.cx + 0.5) * S - 0.5, (camera.cy + 0.5) * S - 0.5  # pixel centres at the larger size
    W, H = camera.width * S, camera.height * S
    centre = np.array([(board[0] - 1) * square / 2, (board[1] - 1) * square / 2, 0.0])
    corners = np.array([[-2, -2], [board[0] + 1, -2], [board[0] + 1, board[1] + 1], [-2, board[1] + 1]], float) * square
    views = []
    while len(views) < n:
        R = rot_z(rng.uniform(-0.5, 0.5)) @ rot_y(rng.uniform(-0.7, 0.7)) @ rot_x(rng.uniform(-0.7, 0.7))
        z = rng.uniform(0.3, 0.7)
        p = np.array([rng.uniform(-0.45, 0.45) * camera.width / camera.fx * z,
                      rng.uniform(-0.45, 0.45) * camera.height / camera.fy * z, z])
        t = p - R @ centre
        Xc = np.c_[corners, np.zeros(4)] @ R.T + t
        uv = Xc[:, :2] / Xc[:, 2:3] * [camera.fx, camera.fy] + [camera.cx, camera.cy]
        if (Xc[:, 2] < 0.1).any() or (uv < 2).any() or (uv[:, 0] > camera.width - 3).any() or \
                (uv[:, 1] > camera.height - 3).any():
            continue  # part of the board (with its margin) would leave the image
        Hm = K @ np.c_[R[:, 0], R[:, 1], t] @ A
        big = cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR, borderValue=120)
        img = cv2.resize(big, (camera.width, camera.height), interpolation=cv2.INTER_AREA).astype(np.float32)
        img += rng.normal(0, 2.0, img.shape)
        views.append(np.repeat(np.clip(img, 0, 255).astype(np.uint8)[:, :, None], 3, axis=2))
    return views
