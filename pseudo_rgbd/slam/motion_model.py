"""Initial pose of a new frame (thesis eq. 3.11): PoseNet relative pose, or ORB-SLAM2's constant velocity.

pose_net: T_w_cur = T_w_prev @ model.predict_pose(cur_img, prev_img) (the model maps points of the
current camera into the previous one; its translation is scaled by ``scale`` like the depth).
constant_velocity: T_w_cur = T_w_prev @ (T_w_prevprev^-1 T_w_prev). The pose-net model falls back to
constant velocity when there is no pose network (and the very first prediction is the identity motion).
"""

from __future__ import annotations

import numpy as np

from ..geometry.transforms import inv_T


def rigid(T: np.ndarray) -> np.ndarray:
    """T with its rotation re-orthonormalised (SVD): composed poses must not drift off SE(3)."""
    U, _, Vt = np.linalg.svd(T[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:
        U[:, -1] *= -1
        R = U @ Vt
    out = np.array(T, dtype=np.float64, copy=True)
    out[:3, :3] = R
    out[3] = (0.0, 0.0, 0.0, 1.0)
    return out


class MotionModel:
    """Predicts T_wc of the current frame from the previous estimate(s)."""

    def __init__(self, kind: str = "constant_velocity", model=None, scale: float = 1.0):
        self.kind = kind if (kind != "pose_net" or (model is not None and getattr(model, "has_pose", False))) \
            else "constant_velocity"
        self.model = model
        self.scale = float(scale)
        self.velocity: np.ndarray | None = None  # T_prev_cur of the last step
        self.last_relative: np.ndarray | None = None

    def relative(self, cur_img: np.ndarray | None, prev_img: np.ndarray | None) -> np.ndarray:
        """T_prev_cur predicted for the current frame."""
        if self.kind == "pose_net" and cur_img is not None and prev_img is not None:
            T = np.asarray(self.model.predict_pose(cur_img, prev_img), dtype=np.float64).copy()
            T[:3, 3] *= self.scale
            return rigid(T)
        return self.velocity if self.velocity is not None else np.eye(4)

    def relative_net(self, cur_img: np.ndarray | None, prev_img: np.ndarray | None) -> np.ndarray | None:
        """T_prev_cur from the pose network, or None (constant velocity is applied at tracking time)."""
        if self.kind == "pose_net" and cur_img is not None and prev_img is not None:
            return self.relative(cur_img, prev_img)
        return None

    def update(self, T_wc_prev: np.ndarray, T_wc_cur: np.ndarray) -> None:
        """Record the estimated motion of the last step (constant-velocity state)."""
        self.velocity = rigid(inv_T(T_wc_prev) @ T_wc_cur)

    def reset(self) -> None:
        self.velocity = None
