"""SC-Depth V1 losses: photometric/SSIM values, masks, empty-mask safety, optimisation decreases the loss."""

import pytest
import torch
import torch.nn.functional as F

from pseudo_rgbd.learning.losses import (LossWeights, NonFiniteLossError, auto_mask, finite_or_raise,
                                         mean_on_mask, photometric_map, smooth_loss, ssim_map, v1_loss)
from pseudo_rgbd.learning.networks import DepthNet, normalize_image, sigmoid_to_depth

H, W = 32, 32
FX = 30.0
K = torch.tensor([[FX, 0, 15.5], [0, FX, 15.5], [0, 0, 1.0]])


def _texture(seed, h=H, w=W):
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(1, 3, h, w, generator=g)
    return F.avg_pool2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), 3, 1)  # mildly smooth texture


def test_photometric_zero_for_identical_images():
    img = _texture(0)
    assert photometric_map(img, img).abs().max() < 1e-6
    assert photometric_map(img, img, use_ssim=False).abs().max() == 0


def test_ssim_constant_patches_hand_value():
    a, b = 0.2, 0.6
    x, y = torch.full((1, 1, 5, 5), a, dtype=torch.float64), torch.full((1, 1, 5, 5), b, dtype=torch.float64)
    C1 = 0.01 ** 2
    expect = (2 * a * b + C1) / (a * a + b * b + C1)  # sigmas are 0 -> the C2 factors cancel
    assert torch.allclose(ssim_map(x, y), torch.full_like(x, expect), atol=1e-5)
    # photometric: 0.15*|a-b| + 0.85*(1-ssim)/2
    pm = photometric_map(x.expand(1, 3, 5, 5), y.expand(1, 3, 5, 5))
    assert torch.allclose(pm, torch.full_like(pm, 0.15 * 0.4 + 0.85 * (1 - expect) / 2), atol=1e-6)


def test_ssim_3x3_patch_matches_numpy_at_interior_pixel():
    g = torch.Generator().manual_seed(3)
    x, y = torch.rand(1, 1, 5, 5, generator=g, dtype=torch.float64), torch.rand(1, 1, 5, 5, generator=g,
                                                                                   dtype=torch.float64)
    px, py = x[0, 0, 1:4, 1:4].numpy(), y[0, 0, 1:4, 1:4].numpy()  # 3x3 patch around (2,2)
    mx, my = px.mean(), py.mean()
    sx, sy, sxy = px.var(), py.var(), ((px - mx) * (py - my)).mean()
    C1, C2 = 1e-4, 9e-4
    ref = (2 * mx * my + C1) * (2 * sxy + C2) / ((mx * mx + my * my + C1) * (sx + sy + C2))
    assert abs(ssim_map(x, y)[0, 0, 2, 2].item() - ref) < 1e-10


def test_auto_mask_removes_pixels_where_identity_beats_warp():
    tgt = torch.zeros(1, 3, 2, 2)
    ref = torch.zeros(1, 3, 2, 2)
    warped = torch.zeros(1, 3, 2, 2)
    ref[..., 0, 0] = 0.5      # identity bad, warp perfect -> keep
    warped[..., 0, 1] = 0.5   # identity perfect, warp bad -> drop
    ref[..., 1, 0] = 0.2
    warped[..., 1, 0] = 0.3   # warp worse than identity -> drop
    # (1,1): both perfect -> strict '<' drops it (static pixel)
    m = auto_mask(tgt, warped, ref)
    assert m[0, 0].tolist() == [[1.0, 0.0], [0.0, 0.0]]


def test_mean_on_empty_mask_is_zero_and_ignores_nan_outside():
    x = torch.tensor([[1.0, float("nan")], [3.0, float("inf")]])
    assert mean_on_mask(x, torch.zeros(2, 2)).item() == 0.0
    assert mean_on_mask(x, torch.tensor([[1.0, 0.0], [1.0, 0.0]])).item() == 2.0


def _snippet(shift_px=2, z=2.0, h=H, w=W):
    """tgt and two refs of a fronto-parallel textured plane at depth z, refs shifted by +-shift_px."""
    big = _texture(7, h, w + 2 * shift_px + 2)
    o = shift_px + 1
    W = w
    tgt = big[..., o:o + W]
    # ref_1 = camera moved by +tx: ref(u + s) = tgt(u)  ->  ref content = big shifted left by s
    ref1 = big[..., o - shift_px:o - shift_px + W]
    ref2 = big[..., o + shift_px:o + shift_px + W]
    tx = shift_px * z / FX
    pose = lambda t: torch.tensor([[t, 0, 0, 0, 0, 0.0]])  # noqa: E731
    return tgt, [ref1, ref2], [pose(tx), pose(-tx)], [pose(-tx), pose(tx)], z


def test_true_depth_and_pose_give_zero_photo_and_geometry_on_valid_pixels():
    tgt, refs, poses, poses_inv, z = _snippet()
    D = torch.full((1, 1, H, W), z)
    l1 = v1_loss(tgt, refs, D, [D, D], poses, poses_inv, K, LossWeights(use_auto_mask=False, use_ssim=False))
    assert l1["photo"].item() < 1e-5  # exact warp: L1 vanishes on every valid pixel
    out = v1_loss(tgt, refs, D, [D, D], poses, poses_inv, K, LossWeights(use_auto_mask=False))
    # with SSIM only the 3x3 windows touching the invalid (zero) border columns are non-zero
    assert out["geometry"].item() < 1e-6
    assert out["smooth"].item() < 1e-6  # constant disparity
    wrong = v1_loss(tgt, refs, 1.5 * D, [D, D], poses, poses_inv, K, LossWeights(use_auto_mask=False))
    assert wrong["photo"] > out["photo"] + 0.02 and wrong["geometry"] > 0.05
    assert torch.allclose(wrong["total"], wrong["photo"] + 0.1 * wrong["smooth"] + 0.5 * wrong["geometry"])
    no_g = v1_loss(tgt, refs, 1.5 * D, [D, D], poses, poses_inv, K, {"use_geometry": False})
    assert torch.allclose(no_g["total"], no_g["photo"] + 0.1 * no_g["smooth"])


def test_self_discovered_mask_downweights_inconsistent_pixels():
    tgt, refs, poses, poses_inv, z = _snippet()
    D = torch.full((1, 1, H, W), z)
    Dw = 1.5 * D
    cfg_on, cfg_off = LossWeights(use_auto_mask=False), LossWeights(use_auto_mask=False, use_mask=False)
    on = v1_loss(tgt, refs, Dw, [D, D], poses, poses_inv, K, cfg_on)["photo"]
    off = v1_loss(tgt, refs, Dw, [D, D], poses, poses_inv, K, cfg_off)["photo"]
    assert on < off  # M_s = 1 - D_diff < 1 for the inconsistent depths


def test_all_invalid_mask_gives_finite_zero_losses():
    tgt, refs, _, _, z = _snippet()
    D = torch.full((1, 1, H, W), z, requires_grad=True)
    behind = torch.tensor([[0, 0, -10.0, 0, 0, 0]])
    out = v1_loss(tgt, refs, D, [D, D], [behind, behind], [behind, behind], K)
    assert out["photo"].item() == 0.0 and out["geometry"].item() == 0.0
    finite_or_raise(out)
    out["total"].backward()
    assert torch.isfinite(D.grad).all()


def test_finite_or_raise_names_the_term():
    with pytest.raises(NonFiniteLossError, match="geometry"):
        finite_or_raise({"photo": torch.tensor(1.0), "geometry": torch.tensor(float("nan"))}, step=3)


def test_per_pixel_min_not_larger_than_average():
    tgt, refs, poses, poses_inv, z = _snippet()
    D = torch.full((1, 1, H, W), z)
    refs = [refs[0], torch.rand_like(refs[1])]  # second reference is garbage
    a = v1_loss(tgt, refs, D, [D, D], poses, poses_inv, K, {"per_pixel_min": True, "use_auto_mask": False})
    b = v1_loss(tgt, refs, D, [D, D], poses, poses_inv, K, {"use_auto_mask": False})
    assert a["photo"] < b["photo"]


def test_smoothness_is_scale_invariant_and_edge_aware():
    g = torch.Generator().manual_seed(1)
    depth = 1 + torch.rand(1, 1, 16, 16, generator=g)
    flat = torch.zeros(1, 3, 16, 16)
    s1, s2 = smooth_loss(depth, flat), smooth_loss(3.0 * depth, flat)
    assert torch.allclose(s1, s2, atol=1e-5)
    edges = torch.rand(1, 3, 16, 16, generator=g)
    assert smooth_loss(depth, edges) < s1  # image gradients reduce the penalty


def test_optimisation_reduces_v1_loss_and_gradients_reach_depth_net():
    torch.manual_seed(0)
    tgt, refs, poses, poses_inv, z = _snippet(h=64, w=64)  # known poses fix the scale: true depth z = 2
    Kb = K.clone()
    Kb[:2, 2] = 31.5
    mind, maxd = 0.5, 10.0
    net = DepthNet(18, width=0.125, min_depth=mind, max_depth=maxd)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    imgs = torch.cat([tgt] + refs, 0)

    def loss_once():
        d = sigmoid_to_depth(net(normalize_image(imgs)), mind, maxd)
        return v1_loss(tgt, refs, d[:1], [d[1:2], d[2:3]], poses, poses_inv, Kb)["total"], d[0].mean().item()

    first, d0 = loss_once()
    first.backward()
    g = net.encoder.encoder.conv1.weight.grad
    assert g is not None and g.abs().sum() > 0 and torch.isfinite(g).all()
    opt.step()
    for _ in range(14):
        opt.zero_grad()
        loss, _ = loss_once()
        loss.backward()
        opt.step()
    with torch.no_grad():
        last, d1 = loss_once()
    assert last < 0.5 * first.detach(), (first.item(), last.item())
    assert abs(d1 - z) < 0.5 * abs(d0 - z), (d0, d1)  # depth moved towards the true plane depth
