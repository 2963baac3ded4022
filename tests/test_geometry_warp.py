"""Differentiable warping: known shifts on planes, identity, behind-camera masking, Euler convention, D_diff."""

import math

import numpy as np
import torch

from pseudo_rgbd.learning.geometry import (backproject, invert_pose_mat, inverse_warp, pose_mat2vec,
                                           pose_vec2mat, project)
from pseudo_rgbd.learning.losses import depth_inconsistency

H, W = 24, 32
FX, FY, CX, CY = 40.0, 42.0, 15.5, 11.5
K = torch.tensor([[FX, 0, CX], [0, FY, CY], [0, 0, 1.0]])


def _texture(seed=0, c=3):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(1, c, H, W, generator=g)


def _vec(tx=0.0, ty=0.0, tz=0.0, rx=0.0, ry=0.0, rz=0.0):
    return torch.tensor([[tx, ty, tz, rx, ry, rz]], dtype=torch.float32)


def test_identity_pose_reproduces_image():
    img = _texture()
    depth = torch.full((1, 1, H, W), 3.0)
    warped, mask, proj, comp = inverse_warp(img, depth, depth, _vec(), K)
    assert torch.allclose(warped, img, atol=1e-5)
    assert mask.all()
    assert torch.allclose(comp, depth, atol=1e-5) and torch.allclose(proj, depth, atol=1e-5)


def test_x_translation_on_fronto_parallel_plane_shifts_by_fx_tx_over_z():
    img = _texture(1)
    z, shift = 2.0, 3  # pixels
    tx = shift * z / FX  # u_ref = u_tgt + fx * tx / z
    depth = torch.full((1, 1, H, W), z)
    warped, mask, _, comp = inverse_warp(img, depth, depth, _vec(tx=tx), K)
    assert torch.allclose(warped[..., : W - shift], img[..., shift:], atol=1e-4)
    assert mask[..., : W - shift].all() and not mask[..., W - shift:].any()
    assert torch.allclose(comp, depth, atol=1e-5)
    # y translation shifts rows by fy*ty/z
    ty = 2 * z / FY
    warped, mask, _, _ = inverse_warp(img, depth, None, _vec(ty=ty), K)
    assert torch.allclose(warped[..., : H - 2, :], img[..., 2:, :], atol=1e-4)
    assert not mask[..., H - 2:, :].any()


def test_points_behind_camera_are_masked():
    img = _texture(2)
    depth = torch.full((1, 1, H, W), 2.0)
    _, mask, _, comp = inverse_warp(img, depth, depth, _vec(tz=-5.0), K)
    assert (comp < 0).all()
    assert not mask.any()
    # half the plane behind: depth 1 on the left half, 4 on the right, camera moved 2 forward along z
    depth2 = torch.ones(1, 1, H, W)
    depth2[..., W // 2:] = 4.0
    _, mask, _, comp = inverse_warp(img, depth2, None, _vec(tz=-2.0), K)
    assert not mask[..., : W // 2].any()
    assert (comp[..., W // 2:] > 0).all()


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def test_pose_vec2mat_matches_hand_built_rx_ry_rz_and_roundtrips():
    v = [0.1, -0.2, 0.3, 0.25, -0.4, 0.6]
    T = pose_vec2mat(torch.tensor([v], dtype=torch.float64))[0].numpy()
    R = _rx(v[3]) @ _ry(v[4]) @ _rz(v[5])
    assert np.allclose(T[:3, :3], R, atol=1e-12)
    assert np.allclose(T[:3, 3], v[:3]) and np.allclose(T[3], [0, 0, 0, 1])
    back = pose_mat2vec(torch.tensor(T)[None])[0].numpy()
    assert np.allclose(back, v, atol=1e-10)
    Ti = invert_pose_mat(torch.tensor(T)[None])[0].numpy()
    assert np.allclose(Ti @ T, np.eye(4), atol=1e-12)


def test_project_backproject_roundtrip_and_mat_vs_vec():
    torch.manual_seed(0)
    depth = 1.0 + torch.rand(2, 1, H, W)
    pts = backproject(depth, K)
    uv, z = project(pts, K, _vec().repeat(2, 1), H, W)
    v, u = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    assert torch.allclose(uv[..., 0], u.expand(2, H, W), atol=1e-4)
    assert torch.allclose(uv[..., 1], v.expand(2, H, W), atol=1e-4)
    assert torch.allclose(z, depth, atol=1e-5)
    vec = _vec(0.1, 0.0, 0.05, 0.02, -0.03, 0.01)
    img = _texture(3)
    a = inverse_warp(img, depth[:1], depth[:1], vec, K)
    b = inverse_warp(img, depth[:1], depth[:1], pose_vec2mat(vec), K)
    for x, y in zip(a, b):
        assert torch.allclose(x, y, atol=1e-6)


def _plane_depth(n, d, Kt, h, w):
    """Depth map of the plane n.X = d seen by a camera with intrinsics Kt."""
    v, u = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    rays = np.linalg.inv(Kt) @ np.stack([u.ravel(), v.ravel(), np.ones(h * w)])
    return (d / (n @ rays)).reshape(h, w)


def test_depth_inconsistency_zero_for_consistent_tilted_plane_positive_otherwise():
    Kn = K.double().numpy()
    n = np.array([0.2, -0.1, 1.0])
    n /= np.linalg.norm(n)
    d = 3.0
    vec = torch.tensor([[0.15, -0.05, 0.1, 0.03, -0.04, 0.02]], dtype=torch.float64)
    T = pose_vec2mat(vec)[0].numpy()  # T_ref<-tgt
    R, t = T[:3, :3], T[:3, 3]
    n_ref = R @ n
    d_ref = d + n_ref @ t  # plane n_ref . X' = d_ref in the reference camera
    tgt_depth = torch.tensor(_plane_depth(n, d, Kn, H, W))[None, None]
    ref_depth = torch.tensor(_plane_depth(n_ref, d_ref, Kn, H, W))[None, None]
    img = _texture(4).double()
    _, mask, proj, comp = inverse_warp(img, tgt_depth, ref_depth, vec, K.double())
    dd = depth_inconsistency(comp, proj)
    assert mask.sum() > 0.6 * H * W
    assert dd[mask > 0].max() < 2e-3
    # inconsistent reference depth (scaled by 1.3) -> D_diff ~ 0.3/2.3 everywhere valid
    dd_bad = depth_inconsistency(comp, inverse_warp(img, tgt_depth, 1.3 * ref_depth, vec, K.double())[2])
    assert torch.allclose(dd_bad[mask > 0], torch.tensor(0.3 / 2.3, dtype=torch.float64), atol=3e-3)


def test_warp_is_differentiable_wrt_depth_and_pose():
    img = _texture(5)
    depth = torch.full((1, 1, H, W), 2.0, requires_grad=True)
    vec = _vec(0.05, 0.0, 0.0, 0.0, 0.01, 0.0).requires_grad_(True)
    warped, mask, _, _ = inverse_warp(img, depth, None, vec, K)
    (warped * mask).sum().backward()
    assert depth.grad.abs().sum() > 0 and vec.grad.abs().sum() > 0
