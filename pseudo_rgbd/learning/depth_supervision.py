"""Optional depth supervision from a source's exact depth (`data.depth_supervision`, synthetic data).

NOT part of SC-Depth, which is self-supervised: this mode lets a general model learn the shape of rendered
scenes (rooms, streets, handheld paths) from their exact depth while its real sources stay self-supervised in
the same batches. The loss is the scale-invariant log error of Eigen et al. (2014),

    g = log D_pred - log D_gt over the valid pixels (D_gt > 0) of one image,
    L = sqrt(mean g^2 - lambda (mean g)^2),

averaged over the images that have depth (lambda = 1: any global scale is free, so the real sources keep
setting the scale; lambda = 0.85, the default, pulls the network gently towards metres). Models trained this
way record it in model.json ("training.config.data...depth_supervision").
"""

from __future__ import annotations

import torch

MIN_VALID_PIXELS = 16  # an image with fewer valid depth pixels adds nothing


def silog_loss(pred: torch.Tensor, gt: torch.Tensor, lam: float = 0.85) -> torch.Tensor:
    """Mean scale-invariant log loss over the images of a batch that have depth.

    pred (B,1,h,w) > 0 (model units); gt (B,1,h,w) metres, 0 = invalid (an all-zero image = not supervised).
    Returns a scalar (0 with a gradient path when no image has depth)."""
    valid = gt > 0
    n = valid.flatten(1).sum(1)
    use = n >= MIN_VALID_PIXELS
    if not bool(use.any()):
        return pred.sum() * 0.0
    g = torch.where(valid, torch.log(pred.clamp_min(1e-6)) - torch.log(gt.clamp_min(1e-6)), torch.zeros_like(pred))
    nn = n.clamp_min(1).to(pred.dtype)
    m1 = g.flatten(1).sum(1) / nn
    m2 = (g * g).flatten(1).sum(1) / nn
    per = torch.sqrt((m2 - lam * m1 * m1).clamp_min(1e-8))
    return per[use].mean()
