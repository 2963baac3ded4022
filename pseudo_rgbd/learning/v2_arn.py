"""SC-DepthV2 Auto-Rectify Network (ARN, thesis §4.5) and its losses L_RT (eq. 4.8) and L_RC (eq. 4.9).

Used only during training; the exported depth/pose networks are unchanged.

Rotation convention (same as PoseNet): ``ARN(a, b)`` returns a rotation vector r (axis-angle, radians) with
R = exp(r) the rotation part of T_b<-a (points of camera a expressed in camera b).  The homography
H = K R K^-1 maps a pixel of image a to image b for a pure rotation, so

    rotation_warp(I_b, r, K)(x) = I_b(K R K^-1 x)        (eq. 4.3-4.5)

synthesises the view of b rotated into the image plane of a ("I_b'" of Fig. 4.3, co-planar with I_a).

Per reference image (thesis §4.5.1, as JiawangBian/sc_depth_pl ``SC_DepthV2.rectify_imgs``):
    Rot1 = ARN(I_a, I_b)        I_b' = rotation_warp(I_b, Rot1)
    Rot2 = ARN(I_a, I_b')       should be ~0 after rectification
    Rot3 = ARN(I_b', I_b)       I_b' was rotated from I_b by Rot1, so Rot1 is the ground truth of Rot3
    L_RT = max(|Rot2| - |Rot1| + margin, 0)    (the pair must be better aligned after the warp)
    L_RC = |Rot3 - Rot1|_1

Rot1/Rot2/Rot3 are ARN predictions (not PoseNet's).  L_RT reduction (``rt_reduction``):
  * ``"elementwise"`` (default, sc_depth_pl): mean over batch and the 3 components of
    clamp(|rot2_i| - |rot1_i| + margin, 0) with margin 0.05;
  * ``"norm"`` (thesis eq. 4.8 literally): per pair max(||rot2||_1 - ||rot1||_1 + margin, 0), mean over the
    batch; the thesis margin is 0.5 (its unit is not stated; 0.5 rad is far larger than the inter-frame
    rotations of 30 Hz video, hence the released code's 0.05).
L_RC (``rc_mode``): ``"rot1"`` (thesis) uses Rot1 as the target (detached when ``rc_detach_target``;
sc_depth_pl does not detach) and, like sc_depth_pl, is replaced by the constant ``rc_min_rot`` (no gradient)
while mean|Rot1| <= rc_min_rot, so a collapsed ARN is not rewarded; ``"random"`` instead rotates I_b by a
known random rotation (uniform per axis in +-rc_random_deg) and asks ARN(I_b^rand, I_b) to predict it.
Thesis weights: 0.5 for L_RT, 0.1 for L_RC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import torch
import torch.nn as nn
import torch.nn.functional as F

from .geometry import _as_K, pixel_grid, pixels_to_grid
from .networks import ResnetEncoder, _ch, normalize_image

EPS = 1e-7


# ----------------------------------------------------------------------------- rotations
def rotvec_to_matrix(r: torch.Tensor) -> torch.Tensor:
    """(B,3) rotation vectors (radians) -> (B,3,3) matrices (Rodrigues); smooth and finite at r = 0."""
    B = r.shape[0]
    th2 = (r * r).sum(1)
    small = th2 < 1e-8
    th2_safe = torch.where(small, torch.ones_like(th2), th2)
    th = th2_safe.sqrt()
    A = torch.where(small, 1 - th2 / 6, torch.sin(th) / th)  # sin(t)/t
    Bc = torch.where(small, 0.5 - th2 / 24, (1 - torch.cos(th)) / th2_safe)  # (1-cos t)/t^2
    zero = torch.zeros_like(r[:, 0])
    Kx = torch.stack([zero, -r[:, 2], r[:, 1], r[:, 2], zero, -r[:, 0], -r[:, 1], r[:, 0], zero], 1).view(B, 3, 3)
    eye = torch.eye(3, dtype=r.dtype, device=r.device).expand(B, 3, 3)
    return eye + A.view(B, 1, 1) * Kx + Bc.view(B, 1, 1) * (Kx @ Kx)


def as_rotation_matrix(rot: torch.Tensor) -> torch.Tensor:
    """(B,3) rotation vector or (B,3,3) matrix -> (B,3,3)."""
    if rot.dim() == 2 and rot.shape[1] == 3:
        return rotvec_to_matrix(rot)
    if rot.dim() == 3 and rot.shape[1:] == (3, 3):
        return rot
    raise ValueError(f"rotation must be (B,3) rotation vectors or (B,3,3) matrices, got {tuple(rot.shape)}")


def rotation_homography(rot: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(B,3,3) H = K R K^-1 (pixel of the target plane -> pixel of the rotated source image)."""
    R = as_rotation_matrix(rot)
    Kb = _as_K(K.to(R.dtype), R.shape[0])
    return Kb @ R @ torch.linalg.inv(Kb)


def rotation_warp(img: torch.Tensor, rot: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotate the source image into the target plane: out(x) = img(K R K^-1 x), differentiable in img and rot.

    img (B,C,H,W); rot (B,3) rotation vector or (B,3,3) = R of T_src<-tgt; K (3,3) or (B,3,3) at this size.
    Returns (warped (B,C,H,W), valid (B,1,H,W) float: 1 where the sample lies inside the source image and in
    front of the camera).  Outside samples are zero (pixel-centre convention of geometry.py).
    """
    B, _, h, w = img.shape
    H = rotation_homography(rot, K).to(img.dtype)
    pix = pixel_grid(h, w, img.dtype, img.device)  # (1,3,HW)
    q = H @ pix
    z = q[:, 2:3]
    uv = q[:, :2] / torch.where(z.abs() < EPS, torch.full_like(z, EPS), z)
    uv = uv.view(B, 2, h, w).permute(0, 2, 3, 1)
    grid = pixels_to_grid(uv, h, w)
    out = F.grid_sample(img, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    u, v = uv[..., 0], uv[..., 1]
    valid = (u >= 0) & (u <= w - 1) & (v >= 0) & (v <= h - 1) & (z.view(B, h, w) > 0)
    return out, valid.unsqueeze(1).to(img.dtype)


# ----------------------------------------------------------------------------- network
class RotDecoder(nn.Module):
    """conv_squeeze 1x1 (C->256w) + ReLU, 3x3 + ReLU, 3x3 + ReLU, 1x1 -> 3; spatial mean; x out_scale."""

    def __init__(self, num_ch_enc: list[int], width: float = 1.0, out_scale: float = 0.01):
        super().__init__()
        c = _ch(256, width)
        self.out_scale = float(out_scale)
        self.conv_squeeze = nn.Conv2d(num_ch_enc[-1], c, 1)
        self.convs_rot = nn.ModuleList([nn.Conv2d(c, c, 3, 1, 1), nn.Conv2d(c, c, 3, 1, 1), nn.Conv2d(c, 3, 1)])
        self.relu = nn.ReLU()

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        out = self.relu(self.conv_squeeze(features[-1]))
        out = self.relu(self.convs_rot[0](out))
        out = self.relu(self.convs_rot[1](out))
        out = self.convs_rot[2](out)
        return self.out_scale * out.mean(3).mean(2).view(-1, 3)


class ARN(nn.Module):
    """Auto-Rectify Network: two normalised images (B,3,H,W) -> (B,3) rotation vector of T_b<-a.

    ResNet encoder with a 6-channel first layer (the core's ``ResnetEncoder``, width multiplier ``width``),
    rotation decoder like the PoseNet's with 3 outputs scaled by ``out_scale`` (0.01, as the PoseNet).
    The input pair is resized by ``input_scale`` first (sc_depth_pl: 0.5); H*input_scale and
    W*input_scale should be multiples of 32.  Parameters are not shared with the PoseNet (§4.5.2); it may
    start as a copy of one (``init_arn_from_pose``, config ``v2.init_from_pose``).
    """

    def __init__(self, num_layers: int = 18, width: float = 1.0, out_scale: float = 0.01, input_scale: float = 0.5):
        super().__init__()
        self.num_layers, self.width, self.input_scale = num_layers, width, float(input_scale)
        self.encoder = ResnetEncoder(num_layers, width, 2)
        self.decoder = RotDecoder(self.encoder.num_ch_enc, width, out_scale)

    def forward(self, img_a: torch.Tensor, img_b: torch.Tensor) -> torch.Tensor:
        x = torch.cat([img_a, img_b], 1)
        if self.input_scale != 1.0:
            h, w = x.shape[-2:]
            size = (max(1, int(round(h * self.input_scale))), max(1, int(round(w * self.input_scale))))
            x = F.interpolate(x, size=size, mode="bilinear", align_corners=False)
        return self.decoder(self.encoder(x))


# ----------------------------------------------------------------------------- losses
def rotation_triplet_loss(rot1: torch.Tensor, rot2: torch.Tensor, margin: float = 0.05,
                          reduction: str = "elementwise") -> torch.Tensor:
    """L_RT (eq. 4.8): the ARN-rectified pair (rot2) must show less rotation than the original (rot1).

    rot1, rot2 (..., 3).  ``elementwise``: mean of clamp(|rot2| - |rot1| + margin, 0) over all components
    (sc_depth_pl); ``norm``: mean over pairs of max(||rot2||_1 - ||rot1||_1 + margin, 0) (thesis).
    """
    if reduction == "elementwise":
        return (rot2.abs() - rot1.abs() + margin).clamp(min=0).mean()
    if reduction == "norm":
        return (rot2.abs().sum(-1) - rot1.abs().sum(-1) + margin).clamp(min=0).mean()
    raise ValueError(f"rt_reduction must be 'elementwise' or 'norm', got {reduction!r}")


def rotation_consistency_loss(rot3: torch.Tensor, target: torch.Tensor, min_rot: float = 0.0) -> torch.Tensor:
    """L_RC (eq. 4.9): mean |rot3 - target| over batch and components.

    When mean|target| <= min_rot the constant ``min_rot`` is returned instead (no gradient), as sc_depth_pl
    does for Rot1 targets (a near-zero target carries no rotation to learn from).
    """
    if min_rot > 0 and float(target.detach().abs().mean()) <= min_rot:
        return torch.zeros((), dtype=rot3.dtype, device=rot3.device) + min_rot
    return (rot3 - target).abs().mean()


@dataclass
class ARNConfig:
    """ARN network and loss settings (config section ``v2``; thesis §4.5, weights §4.6.1)."""

    num_layers: int = 18  # ResNet depth of the ARN encoder
    width: float = 0.5  # ARN encoder width multiplier (1.0 = standard ResNet-18)
    out_scale: float = 0.01  # rotation output scale (as the PoseNet's x0.01)
    input_scale: float = 0.5  # the image pair is resized by this before the encoder (sc_depth_pl: 0.5)
    rt_weight: float = 0.5  # weight of L_RT (thesis 0.5)
    rc_weight: float = 0.1  # weight of L_RC (thesis 0.1)
    rt_margin: float = 0.05  # L_RT margin delta (sc_depth_pl 0.05 with elementwise; thesis 0.5 with norm)
    rt_reduction: str = "elementwise"  # elementwise (sc_depth_pl) | norm (thesis eq. 4.8, per-pair L1 norms)
    rc_mode: str = "rot1"  # rot1 (thesis: I_b' warped by Rot1, target Rot1) | random (known random rotation)
    rc_detach_target: bool = True  # treat Rot1 as ground truth (no gradient through the target)
    rc_min_rot: float = 0.02  # rot1 mode: L_RC is the constant rc_min_rot while mean|Rot1| <= this (rad)
    rc_random_deg: float = 5.0  # random mode: per-axis rotation drawn uniformly in +-this (degrees)
    init_from_pose: bool = False  # with train.init (weights without an ARN): start the ARN from that PoseNet

    @classmethod
    def from_dict(cls, d: dict | None) -> "ARNConfig":
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        bad = set(d) - names
        if bad:
            raise ValueError(f"unknown v2 option(s) {sorted(bad)}; known: {sorted(names)}")
        return cls(**d)


def build_arn(cfg: ARNConfig | None = None) -> ARN:
    """ARN from its config."""
    cfg = cfg or ARNConfig()
    return ARN(cfg.num_layers, cfg.width, cfg.out_scale, cfg.input_scale)


def init_arn_from_pose(arn: ARN, pose_net: nn.Module) -> None:
    """Copy a PoseNet into the ARN in place: the whole encoder, the decoder's first three convs, and the rotation
    rows (3:6) of its last 1x1 conv, rescaled from the PoseNet's x0.01 to the ARN's ``out_scale``.

    The PoseNet's rotation is Euler (R = Rx Ry Rz), the ARN's an axis-angle vector: the two agree to first order
    (at the 3 deg of 30 Hz handheld pairs they differ by ~0.1 deg), so the ARN starts as the PoseNet's rotation
    estimator.  It sees the pair at ``input_scale`` of the PoseNet's size (1.0 gives exactly the PoseNet's
    rotation).  ValueError when the architectures (num_layers, width) differ.
    """
    try:
        arn.encoder.load_state_dict(pose_net.encoder.state_dict())
        dec, pd = arn.decoder, pose_net.decoder
        dec.conv_squeeze.load_state_dict(pd.conv_squeeze.state_dict())
        for i in (0, 1):
            dec.convs_rot[i].load_state_dict(pd.convs_pose[i].state_dict())
        k = 0.01 / dec.out_scale
        with torch.no_grad():
            dec.convs_rot[2].weight.copy_(pd.convs_pose[2].weight[3:6] * k)
            dec.convs_rot[2].bias.copy_(pd.convs_pose[2].bias[3:6] * k)
    except (RuntimeError, AttributeError) as e:
        raise ValueError(f"the ARN (v2.num_layers / v2.width) does not match the PoseNet (model.num_layers / "
                         f"model.width): {str(e).splitlines()[0]}") from None


@dataclass
class ARNOutput:
    """Result of ``arn_forward`` for one snippet.

    ref_imgs: the rectified references I_b' ([0,1], zero outside); ref_valid: their (B,1,H,W) validity masks;
    losses: {"rt", "rc"} unweighted scalars, {"arn"} = rt_weight*rt + rc_weight*rc;
    stats: {"rot_before": mean|Rot1|, "rot_after": mean|Rot2|} (detached, radians).
    """

    ref_imgs: list
    ref_valid: list
    rot1: list
    rot2: list
    rot3: list
    losses: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)


def _random_rotvec(B: int, max_deg: float, like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    u = torch.rand(B, 3, generator=generator, dtype=like.dtype, device="cpu").to(like.device)
    return (2 * u - 1) * math.radians(max_deg)


def arn_forward(arn: ARN, tgt_img: torch.Tensor, ref_imgs: list, K: torch.Tensor, cfg: ARNConfig | None = None,
                generator: torch.Generator | None = None) -> ARNOutput:
    """Rectify each reference towards the target with the ARN and compute L_RT / L_RC.

    tgt_img, ref_imgs: (B,3,H,W) RGB in [0,1] (normalised internally for the ARN); K (3,3)/(B,3,3) at this size.
    Feed ``out.ref_imgs`` (instead of ref_imgs) to the depth net, the pose net and v1_loss, and add
    ``out.losses["arn"]`` to the total loss.
    """
    cfg = cfg or ARNConfig()
    tgt_n = normalize_image(tgt_img)
    warped, valids, r1s, r2s, r3s = [], [], [], [], []
    for ref in ref_imgs:
        ref_n = normalize_image(ref)
        rot1 = arn(tgt_n, ref_n)
        ref_w, valid = rotation_warp(ref, rot1, K)
        rot2 = arn(tgt_n, normalize_image(ref_w))
        if cfg.rc_mode == "rot1":
            rot3 = arn(normalize_image(ref_w), ref_n)
            tgt3 = rot1.detach() if cfg.rc_detach_target else rot1
        elif cfg.rc_mode == "random":
            r_rand = _random_rotvec(ref.shape[0], cfg.rc_random_deg, ref, generator)
            ref_r, _ = rotation_warp(ref, r_rand, K)
            rot3 = arn(normalize_image(ref_r), ref_n)
            tgt3 = r_rand
        else:
            raise ValueError(f"rc_mode must be 'rot1' or 'random', got {cfg.rc_mode!r}")
        warped.append(ref_w)
        valids.append(valid)
        r1s.append(rot1)
        r2s.append(rot2)
        r3s.append((rot3, tgt3))
    rot1 = torch.stack(r1s)
    rot2 = torch.stack(r2s)
    rot3 = torch.stack([a for a, _ in r3s])
    target3 = torch.stack([b for _, b in r3s])
    l_rt = rotation_triplet_loss(rot1, rot2, cfg.rt_margin, cfg.rt_reduction)
    min_rot = cfg.rc_min_rot if cfg.rc_mode == "rot1" else 0.0
    l_rc = rotation_consistency_loss(rot3, target3, min_rot)
    losses = {"rt": l_rt, "rc": l_rc, "arn": cfg.rt_weight * l_rt + cfg.rc_weight * l_rc}
    stats = {"rot_before": rot1.detach().abs().mean(), "rot_after": rot2.detach().abs().mean()}
    return ARNOutput(warped, valids, r1s, r2s, [a for a, _ in r3s], losses, stats)
