"""Optional pose supervision from a sequence's ground-truth poses (`train.pose_source: gt`).

NOT part of SC-Depth, which is self-supervised: this mode exists because, trained from scratch on a
CPU budget (no ImageNet weights can be fetched here), the pose network needs far more iterations to
find the motion than the depth network needs once the motion is right. With `pose_source: gt` the
views are warped with the exact relative poses of the snippet (depth stays self-supervised by the
photometric + geometry losses) and the pose network is trained on those poses with an L1 loss.
Models trained this way record it in model.json ("training.pose_source": "gt").

Poses: T_ref<-tgt (4x4) maps points of the target camera into the reference camera, the PoseNet
convention; a horizontally flipped snippet sees the mirrored world, T' = F T F with F = diag(-1,1,1,1).
"""

from __future__ import annotations

import numpy as np
import torch

from .geometry import pose_mat2vec

_F = np.diag([-1.0, 1.0, 1.0, 1.0])


def snippet_relative_poses(poses: dict, snippet: tuple[int, int, int], flipped: bool) -> np.ndarray | None:
    """(4,4,4) float32 [T_a<-t, T_b<-t, T_t<-a, T_t<-b] for snippet (a, t, b) of T_wc `poses`, or None."""
    a, t, b = snippet
    if any(poses.get(i) is None for i in (a, t, b)):
        return None

    def rel(src: int, dst: int) -> np.ndarray:
        T = np.linalg.inv(poses[dst]) @ poses[src]
        return _F @ T @ _F if flipped else T

    return np.stack([rel(t, a), rel(t, b), rel(a, t), rel(b, t)]).astype(np.float32)


def pose_supervision_loss(pred_vec: torch.Tensor, gt_mat: torch.Tensor, rot_weight: float = 10.0) -> torch.Tensor:
    """Mean L1 between predicted pose vectors (N,6) [t, euler] and ground-truth matrices (N,4,4).

    Rotation (radians) is weighted by rot_weight so that ~0.1 rad and ~1 cm errors count alike indoors.
    """
    gt = pose_mat2vec(gt_mat)
    err = (pred_vec - gt).abs()
    return err[:, :3].mean() + rot_weight * err[:, 3:].mean()
