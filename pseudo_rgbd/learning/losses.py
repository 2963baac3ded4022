"""SC-Depth V1 losses (thesis ch. 3): photometric (L1 + SSIM), edge-aware smoothness, geometry consistency,
self-discovered mask M_s and auto-mask M_a.

    L = photo * L_P^M + smooth * L_S + geometry * L_G

* Pair loss (target a, reference b): warp I_b into a with D_a and T_b<-a (``inverse_warp``), giving I_a',
  the validity mask V, D_b^a (depth of a's points in b) and D_b' (D_b sampled there).
* D_diff = |D_b^a - D_b'| / (D_b^a + D_b')  (in [0,1]);  L_G = mean_V D_diff.
* L_P(p) = 0.15 |I_a - I_a'| + 0.85 (1 - SSIM(I_a, I_a'))/2, averaged over colour channels; SSIM on
  ``ssim_window`` x ``ssim_window`` patches (avg-pool after reflection padding), C1 = 0.01^2, C2 = 0.03^2.
* M_s = 1 - D_diff (detached) multiplies L_P (``use_mask``).
* M_a(p) = [ |I_a - I_a'|_1 < |I_a - I_b|_1 ] removes pixels where the identity mapping wins (``use_auto_mask``).
* Every snippet (tgt, [ref_1..ref_n]) is used in both directions: tgt->ref_i with poses[i] = T_ref_i<-tgt and
  ref_i->tgt with poses_inv[i] = T_tgt<-ref_i.  All pair maps are pooled and averaged over valid points
  (V * M_a); an empty mask gives 0, not NaN.
* ``per_pixel_min``: for the pair maps that live in the target image plane (tgt->ref_i), keep per pixel the
  reference with the lowest photometric error (monodepth2 / sc_depth_pl "min optimize"); the reverse maps are
  kept as they are.  Off by default (the thesis V1 does not use it).
* Smoothness (``smooth_loss``): edge-aware first-order smoothness of the target DISPARITY (1/depth) normalised
  by its per-image mean (mean-normalisation makes it scale-free, as monodepth2 / sc_depth_pl):
  mean |d_x disp*| exp(-mean_c |d_x I|) + mean |d_y disp*| exp(-mean_c |d_y I|).
  (sc_depth_pl feeds the depth map into the same function; ``smooth_on="depth"`` reproduces that.)

Images are RGB in [0,1] (not normalised); depths (B,1,H,W) in model units; K (3,3) or (B,3,3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import torch
import torch.nn.functional as F

from .geometry import inverse_warp

EPS = 1e-7
REF_VALID_TOL = 1e-3  # a warped ref_valid mask below 1 - this touched an invalid (e.g. black border) pixel


class NonFiniteLossError(FloatingPointError):
    """A loss (or gradient) became NaN/inf during training."""


@dataclass
class LossWeights:
    """Loss weights and ablation flags (defaults = thesis V1: alpha=1, beta=0.1, gamma=0.5, M_s and M_a on)."""

    photo: float = 1.0
    smooth: float = 0.1
    geometry: float = 0.5
    use_ssim: bool = True           # SSIM term in L_P (else pure L1)
    use_mask: bool = True           # self-discovered mask M_s = 1 - D_diff weighting L_P
    use_auto_mask: bool = True      # auto-mask M_a (warp must beat identity)
    use_geometry: bool = True       # geometry consistency L_G (off: weight ignored, L_G reported but not added)
    per_pixel_min: bool = False     # per-pixel minimum over references for the target-plane maps
    ssim_window: int = 3            # SSIM patch size (thesis: 3x3; later sc_depth_pl code uses 7)
    l1_weight: float = 0.15         # lambda of Eqn. 3.2
    smooth_on: str = "disparity"    # "disparity" (1/depth, mean-normalised) or "depth" (as sc_depth_pl code)

    @classmethod
    def from_dict(cls, d: dict | None) -> "LossWeights":
        """Build from a (config) dict; missing keys take defaults, unknown keys raise ValueError."""
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        bad = set(d) - names
        if bad:
            raise ValueError(f"unknown loss option(s) {sorted(bad)}; known: {sorted(names)}")
        return cls(**d)


LossConfig = LossWeights  # alias


def _cfg(cfg) -> LossWeights:
    if cfg is None:
        return LossWeights()
    if isinstance(cfg, LossWeights):
        return cfg
    if isinstance(cfg, dict):
        return LossWeights.from_dict(cfg)
    raise TypeError(f"loss cfg must be LossWeights or dict, got {type(cfg).__name__}")


# ----------------------------------------------------------------------------- building blocks
def mean_on_mask(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean of x over mask (broadcast to x); 0 (with a valid graph) when the mask is empty."""
    m = mask.expand_as(x).to(x.dtype)
    num = torch.where(m > 0, x * m, torch.zeros_like(x)).sum()  # NaN/inf outside the mask cannot leak in
    return num / m.sum().clamp(min=EPS)


def ssim_map(x: torch.Tensor, y: torch.Tensor, window: int = 3, C1: float = 0.01 ** 2, C2: float = 0.03 ** 2):
    """Per-pixel SSIM (B,C,H,W) on window x window patches (reflection padded avg-pool)."""
    pad = window // 2
    x = F.pad(x, (pad, pad, pad, pad), mode="reflect")
    y = F.pad(y, (pad, pad, pad, pad), mode="reflect")
    mu_x = F.avg_pool2d(x, window, 1)
    mu_y = F.avg_pool2d(y, window, 1)
    sx = F.avg_pool2d(x * x, window, 1) - mu_x ** 2
    sy = F.avg_pool2d(y * y, window, 1) - mu_y ** 2
    sxy = F.avg_pool2d(x * y, window, 1) - mu_x * mu_y
    n = (2 * mu_x * mu_y + C1) * (2 * sxy + C2)
    d = (mu_x ** 2 + mu_y ** 2 + C1) * (sx + sy + C2)
    return n / d


def photometric_map(img: torch.Tensor, warped: torch.Tensor, use_ssim: bool = True, window: int = 3,
                    l1_weight: float = 0.15) -> torch.Tensor:
    """(B,1,H,W) per-pixel L_P = l1_w |I - I'| + (1 - l1_w)(1 - SSIM)/2, mean over channels."""
    l1 = (img - warped).abs().clamp(0, 1)
    if use_ssim:
        dssim = ((1 - ssim_map(img, warped, window)) / 2).clamp(0, 1)
        d = l1_weight * l1 + (1 - l1_weight) * dssim
    else:
        d = l1
    return d.mean(1, keepdim=True)


def depth_inconsistency(computed: torch.Tensor, projected: torch.Tensor) -> torch.Tensor:
    """D_diff = |D_b^a - D_b'| / (D_b^a + D_b'), in [0,1]; denominator clamped."""
    return ((computed - projected).abs() / (computed + projected).clamp(min=EPS)).clamp(0, 1)


def auto_mask(tgt_img: torch.Tensor, warped: torch.Tensor, ref_img: torch.Tensor) -> torch.Tensor:
    """(B,1,H,W) float M_a: 1 where mean_c |I_a - I_a'| < mean_c |I_a - I_b| (warp beats identity)."""
    warp_err = (tgt_img - warped).abs().mean(1, keepdim=True)
    ident_err = (tgt_img - ref_img).abs().mean(1, keepdim=True)
    return (warp_err < ident_err).to(tgt_img.dtype)


def smooth_loss(depth: torch.Tensor, img: torch.Tensor, on: str = "disparity") -> torch.Tensor:
    """Edge-aware smoothness of the mean-normalised disparity (or depth) of one image (scalar)."""
    if on == "disparity":
        d = 1.0 / depth.clamp(min=EPS)
    elif on == "depth":
        d = depth
    else:
        raise ValueError(f"smooth_on must be 'disparity' or 'depth', got {on!r}")
    d = d / (d.mean(dim=(2, 3), keepdim=True) + EPS)
    gdx = (d[:, :, :, :-1] - d[:, :, :, 1:]).abs()
    gdy = (d[:, :, :-1, :] - d[:, :, 1:, :]).abs()
    gix = (img[:, :, :, :-1] - img[:, :, :, 1:]).abs().mean(1, keepdim=True)
    giy = (img[:, :, :-1, :] - img[:, :, 1:, :]).abs().mean(1, keepdim=True)
    return (gdx * torch.exp(-gix)).mean() + (gdy * torch.exp(-giy)).mean()


def pair_maps(tgt_img, ref_img, tgt_depth, ref_depth, pose, K, cfg: LossWeights, ref_valid=None, tgt_valid=None):
    """Per-pixel maps of one direction a=tgt -> b=ref: (photo (M_s-weighted), colour L1, D_diff, valid mask).

    Optional (B,1,H,W) {0,1} masks of image content (e.g. the border of an ARN-rectified image, v2):
    ref_valid is warped into a with the same projection (a pixel counts only if all its bilinear taps are
    valid), tgt_valid multiplies the mask directly.  None = no extra mask (the plain V1 computation).
    """
    if ref_valid is None:
        warped, valid, projected, computed = inverse_warp(ref_img, tgt_depth, ref_depth, pose, K)
    else:
        c = ref_img.shape[1]
        both, valid, projected, computed = inverse_warp(torch.cat([ref_img, ref_valid.to(ref_img.dtype)], 1),
                                                        tgt_depth, ref_depth, pose, K)
        warped = both[:, :c]
        valid = valid * (both[:, c:] >= 1 - REF_VALID_TOL).to(valid.dtype)
    if tgt_valid is not None:
        valid = valid * tgt_valid.to(valid.dtype)
    ddiff = depth_inconsistency(computed, projected)
    valid = valid * (projected > EPS).to(valid.dtype)  # D_b' from zero padding is not a depth
    if cfg.use_auto_mask:
        valid = valid * auto_mask(tgt_img, warped, ref_img)
    photo = photometric_map(tgt_img, warped, cfg.use_ssim, cfg.ssim_window, cfg.l1_weight)
    if cfg.use_mask:
        photo = photo * (1 - ddiff).detach()
    color = (tgt_img - warped).abs().mean(1, keepdim=True)
    return photo, color, ddiff, valid


def v1_loss(tgt_img, ref_imgs, tgt_depth, ref_depths, poses, poses_inv, K, cfg=None, ref_valid=None) -> dict:
    """SC-Depth V1 loss of a snippet.

    tgt_img (B,3,H,W) in [0,1]; ref_imgs list of (B,3,H,W); tgt_depth / ref_depths (B,1,H,W);
    poses[i] = T_ref_i<-tgt (PoseNet(tgt, ref_i)), poses_inv[i] = T_tgt<-ref_i (PoseNet(ref_i, tgt)),
    (B,6) or (B,4,4); K intrinsics at this resolution; cfg LossWeights or dict.
    ref_valid: optional list of (B,1,H,W) {0,1} masks of the valid content of each reference (v2: the ARN
    warp leaves black borders); pixels mapping onto invalid reference content are dropped in both directions.
    Returns {"total", "photo", "smooth", "geometry"} scalar tensors (unweighted components, weighted total).
    """
    cfg = _cfg(cfg)
    if not (len(ref_imgs) == len(ref_depths) == len(poses) == len(poses_inv)):
        raise ValueError("ref_imgs, ref_depths, poses and poses_inv must have the same length")
    if ref_valid is not None and len(ref_valid) != len(ref_imgs):
        raise ValueError("ref_valid must have one mask per reference image")
    rvs = ref_valid if ref_valid is not None else [None] * len(ref_imgs)
    fwd, bwd = [], []
    for ref_img, ref_depth, pose, pose_inv, rv in zip(ref_imgs, ref_depths, poses, poses_inv, rvs):
        fwd.append(pair_maps(tgt_img, ref_img, tgt_depth, ref_depth, pose, K, cfg, ref_valid=rv))
        bwd.append(pair_maps(ref_img, tgt_img, ref_depth, tgt_depth, pose_inv, K, cfg, tgt_valid=rv))

    if cfg.per_pixel_min and len(fwd) > 1:
        photo, color, ddiff, valid = (torch.cat([m[k] for m in fwd], 1) for k in range(4))
        # invalid pixels must not win the minimum
        key = color + (1 - valid) * 1e3
        idx = torch.argmin(key, dim=1, keepdim=True)
        fwd = [tuple(torch.gather(t, 1, idx) for t in (photo, color, ddiff, valid))]

    maps = fwd + bwd
    photo = torch.cat([m[0] for m in maps], 1)
    ddiff = torch.cat([m[2] for m in maps], 1)
    valid = torch.cat([m[3] for m in maps], 1)
    l_photo = mean_on_mask(photo, valid)
    l_geom = mean_on_mask(ddiff, valid)
    l_smooth = smooth_loss(tgt_depth, tgt_img, cfg.smooth_on)
    total = cfg.photo * l_photo + cfg.smooth * l_smooth
    if cfg.use_geometry:
        total = total + cfg.geometry * l_geom
    return {"total": total, "photo": l_photo, "smooth": l_smooth, "geometry": l_geom}


def finite_or_raise(losses, step: int | None = None) -> None:
    """Raise NonFiniteLossError naming the offending term if any loss (dict of tensors/floats, or one) is NaN/inf."""
    items = losses.items() if isinstance(losses, dict) else [("loss", losses)]
    for name, v in items:
        val = float(v.detach()) if torch.is_tensor(v) else float(v)
        if not math.isfinite(val):
            where = f" at step {step}" if step is not None else ""
            raise NonFiniteLossError(f"loss '{name}' is {val}{where}")


def gradients_finite(module: torch.nn.Module) -> bool:
    """True when every existing parameter gradient of module is finite."""
    return all(torch.isfinite(p.grad).all().item() for p in module.parameters() if p.grad is not None)
