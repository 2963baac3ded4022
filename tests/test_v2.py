"""SC-DepthV2: weak rectification (thesis §4.4) and the Auto-Rectify Network with L_RT / L_RC (§4.5).

Ground truth is exact: a ray-cast textured room (tests/_v23_scene.py) seen from known poses, and images
defined as functions of the viewing direction (so a pure rotation relates them exactly).
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from _v23_scene import K_of, pose, render, texture
from pseudo_rgbd.learning.v2_arn import (ARN, ARNConfig, arn_forward, init_arn_from_pose, rotation_consistency_loss,
                                         rotation_triplet_loss, rotation_warp, rotvec_to_matrix)
from pseudo_rgbd.learning.v2_rectify import (RectifyConfig, candidate_pairs, estimate_relative_pose,
                                             largest_rectangle, match_features, read_pairs, rectify_pair,
                                             rectifying_rotations, residual_rotation_deg, rotation_angle_deg,
                                             sift_features)
from pseudo_rgbd.geometry.transforms import so3_exp, so3_log

W, H = 320, 240


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Small tensors on a shared machine: one intra-op thread is faster and steadier than several."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
AXIS = np.array([0.3, 1.0, 0.2]) / np.linalg.norm([0.3, 1.0, 0.2])


@pytest.fixture(scope="module")
def room_pair():
    """Two views of the room: b is rotated 6 deg about AXIS and translated 32 cm from a."""
    K = K_of(W, H)
    tex = texture(0)
    Ta = pose([0, 0, 0], [0, 0, 0])
    Tb = pose(math.radians(6.0) * AXIS, [0.3, 0.05, 0.1])
    ia, _ = render(Ta, K, W, H, tex)
    ib, _ = render(Tb, K, W, H, tex)
    return K, Ta, Tb, ia, ib


# ----------------------------------------------------------------------------- weak rectification
def test_rectification_recovers_known_rotation(room_pair):
    K, Ta, Tb, ia, ib = room_pair
    pa, pb = match_features(sift_features(ia), sift_features(ib))
    assert len(pa) > 200
    R_ba, t, n_inl = estimate_relative_pose(pa, pb, K)
    R_gt = Tb[:3, :3].T @ Ta[:3, :3]
    assert rotation_angle_deg(R_gt) == pytest.approx(6.0, abs=1e-6)
    assert rotation_angle_deg(R_ba.T @ R_gt) < 1.0
    assert np.degrees(np.linalg.norm(so3_log(R_ba))) == pytest.approx(6.0, abs=1.0)
    t_gt = Tb[:3, :3].T @ (Ta[:3, 3] - Tb[:3, 3])
    assert float(t @ t_gt / np.linalg.norm(t_gt)) > 0.99  # translation direction too

    R_a, R_b = rectifying_rotations(R_ba)
    # half rotations each, and the rectified cameras share one orientation
    assert rotation_angle_deg(R_a) == pytest.approx(rotation_angle_deg(R_ba) / 2, abs=1e-6)
    np.testing.assert_allclose(R_b @ R_ba @ R_a.T, np.eye(3), atol=1e-9)
    rec = {"index_a": 0, "index_b": 1, "R_a": R_a, "R_b": R_b}
    before, after = residual_rotation_deg([rec], {0: Ta, 1: Tb})
    assert before[0] == pytest.approx(6.0, abs=1e-6)
    assert after[0] < 1.0


def test_rectified_crop_intrinsics_are_consistent(room_pair):
    """A 3D point seen at K X in image a appears at K_crop R_a X in the rectified crop (same colour)."""
    K, Ta, Tb, ia, ib = room_pair
    R_gt = Tb[:3, :3].T @ Ta[:3, :3]
    R_a, R_b = rectifying_rotations(R_gt)
    ra, rb, Kc, (x0, y0, cw, ch) = rectify_pair(ia, ib, K, R_a, R_b)
    assert ra.shape[:2] == (ch, cw) == rb.shape[:2]
    assert cw * ch > 0.6 * W * H
    assert Kc[0, 2] == pytest.approx(K[0, 2] - x0) and Kc[1, 2] == pytest.approx(K[1, 2] - y0)
    assert Kc[0, 0] == K[0, 0] and Kc[1, 1] == K[1, 1]
    rng = np.random.default_rng(1)
    errs = []
    for _ in range(300):
        u0, v0 = int(rng.integers(10, W - 10)), int(rng.integers(10, H - 10))
        q = Kc @ R_a @ np.linalg.inv(K) @ np.array([u0, v0, 1.0])  # depth-free for a rotation
        q = q[:2] / q[2]
        xi, yi = int(np.floor(q[0])), int(np.floor(q[1]))
        if not (0 <= xi < cw - 1 and 0 <= yi < ch - 1):
            continue
        fx, fy = q[0] - xi, q[1] - yi
        p = ra[yi:yi + 2, xi:xi + 2].astype(float)
        val = (p[0, 0] * (1 - fx) * (1 - fy) + p[0, 1] * fx * (1 - fy) + p[1, 0] * (1 - fx) * fy
               + p[1, 1] * fx * fy)
        errs.append(np.abs(val - ia[v0, u0].astype(float)).mean())
    assert len(errs) > 150
    assert np.median(errs) < 6.0  # grey levels (0..255); a 1 px misalignment gives ~20 on this texture


def test_largest_rectangle_matches_brute_force():
    import cv2

    rng = np.random.default_rng(3)
    for _ in range(5):
        m = np.zeros((24, 30), np.uint8)
        pts = (rng.uniform([0, 0], [30, 24], size=(6, 2))).astype(np.int32)
        cv2.fillConvexPoly(m, cv2.convexHull(pts), 1)
        mask = m.astype(bool)
        x0, y0, w, h = largest_rectangle(mask)
        assert mask[y0:y0 + h, x0:x0 + w].all()
        best = 0
        S = np.pad(np.cumsum(np.cumsum(mask, 0), 1), ((1, 0), (1, 0)))
        for ya in range(24):
            for yb in range(ya + 1, 25):
                for xa in range(30):
                    for xb in range(xa + 1, 31):
                        area = (yb - ya) * (xb - xa)
                        if area > best and S[yb, xb] - S[ya, xb] - S[yb, xa] + S[ya, xa] == area:
                            best = area
        assert w * h == best


def test_candidate_pairs_layout():
    cfg = RectifyConfig(m=10, k=10)
    pairs = candidate_pairs(35, cfg)
    assert pairs[:3] == [(0, 1), (0, 2), (0, 3)] and (0, 10) in pairs and (0, 11) not in pairs
    assert {a for a, _ in pairs} == {0, 10, 20, 30} and max(b for _, b in pairs) == 34
    assert (10, 100) in candidate_pairs(200, RectifyConfig(m=10, k=9, pair_stride=10))


def test_rectify_cli_writes_pairs(tmp_path):
    """`pseudo-rgbd rectify` on an image folder (+ --calib) writes the pair images and pairs.json."""
    import cv2

    from pseudo_rgbd.camera import Camera
    from pseudo_rgbd.camera.calib import write_plain_yaml
    from pseudo_rgbd.cli.main import main

    K = K_of(W, H)
    tex = texture(0)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(7):
        T = pose(math.radians(1.5 * i) * AXIS, [0.05 * i, 0.0, 0.02 * i])
        img, _ = render(T, K, W, H, tex)
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    calib = tmp_path / "calib.yaml"
    write_plain_yaml(Camera.from_K(K, W, H), calib)
    out = tmp_path / "rect"
    rc = main(["rectify", str(folder), "--calib", str(calib), "--out", str(out), "--m", "3", "--k", "2", "--quiet"])
    assert rc == 0
    doc = json.loads((out / "pairs.json").read_text())
    pairs = read_pairs(out)
    assert doc["candidates"] == 4  # key frames 0, 3, 6 with partners (1,2), (4,5), none
    assert len(pairs) + sum(doc["dropped"].values()) == 4 and len(pairs) >= 3
    for p in pairs:
        a = cv2.imread(str(out / p.file_a))
        assert a.shape[:2] == (p.height, p.width) == cv2.imread(str(out / p.file_b)).shape[:2]
        assert p.K[0][2] == pytest.approx(K[0, 2] - p.crop[0])
        # the estimated relative rotation is the known inter-frame one (1.5 deg per frame)
        assert p.rotation_deg == pytest.approx(1.5 * (p.index_b - p.index_a), abs=0.5)


# ----------------------------------------------------------------------------- differentiable rotation warp
def _direction_image(R_cw: torch.Tensor, K: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(1,3,h,w) image whose colour is a smooth function of the world viewing direction R_cw^T K^-1 x."""
    v, u = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    rays = torch.stack([u, v, torch.ones_like(u)], -1) @ torch.linalg.inv(K).T
    d = rays @ R_cw  # world directions (rows): (R_cw^T r)^T = r^T R_cw
    d = d / d.norm(dim=-1, keepdim=True)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    c = [0.5 + 0.25 * torch.sin(9 * x + 2 * k) * torch.cos(7 * y - k) + 0.2 * torch.sin(5 * (x + y) + 3 * z + k)
         for k in range(3)]
    return torch.stack(c, 0).unsqueeze(0).float()


def test_rotation_warp_aligns_rotated_image():
    h, w = 96, 128
    K = torch.tensor(K_of(w, h), dtype=torch.float64)
    r_ba = torch.tensor([[0.02, -0.05, 0.03]], dtype=torch.float64)  # rotation of T_b<-a (~3.4 deg)
    R_ba = rotvec_to_matrix(r_ba)[0]
    np.testing.assert_allclose(R_ba.numpy(), so3_exp(r_ba[0].numpy()), atol=1e-12)
    img_a = _direction_image(torch.eye(3, dtype=torch.float64), K, h, w)
    img_b = _direction_image(R_ba, K, h, w)  # camera b: X_b = R_ba X_a
    warped, valid = rotation_warp(img_b, r_ba.float(), K.float())
    m = valid.bool().expand_as(warped)
    assert valid.mean() > 0.7
    err = (warped - img_a).abs()[m].mean()
    ident = (img_b - img_a).abs().mean()
    assert err < 0.01 and err < 0.2 * ident
    # differentiable in the rotation: descending the photometric error from r = 0 recovers r_ba
    small_a, small_b = img_a[..., ::2, ::2], img_b[..., ::2, ::2]  # every other pixel: u' = u / 2
    Ks = K.float().clone()
    Ks[:2] *= 0.5
    r = torch.zeros(1, 3, requires_grad=True)
    opt = torch.optim.Adam([r], lr=0.01)
    for _ in range(50):
        opt.zero_grad()
        wimg, val = rotation_warp(small_b, r, Ks)
        loss = ((wimg - small_a).abs() * val).sum() / val.sum()
        loss.backward()
        opt.step()
    assert torch.linalg.norm(r.detach() - r_ba.float()) < math.radians(0.3)


def test_rotvec_to_matrix_is_finite_at_zero():
    r = torch.zeros(2, 3, requires_grad=True)
    R = rotvec_to_matrix(r)
    R.sum().backward()
    assert torch.allclose(R, torch.eye(3).expand(2, 3, 3))
    assert torch.isfinite(r.grad).all()


# ----------------------------------------------------------------------------- ARN losses
def test_rotation_triplet_loss_hand_values():
    rot1 = torch.tensor([[0.10, -0.20, 0.05]])
    rot2 = torch.tensor([[0.01, 0.02, -0.01]])
    # thesis form: per-pair L1 norms 0.35 and 0.04
    assert rotation_triplet_loss(rot1, rot2, 0.05, "norm") == 0  # |Rot2| + delta <= |Rot1|
    assert rotation_triplet_loss(rot2, rot1, 0.05, "norm").item() == pytest.approx(0.35 - 0.04 + 0.05)
    assert rotation_triplet_loss(rot1, rot2, 0.5, "norm").item() == pytest.approx(0.04 - 0.35 + 0.5)
    # sc_depth_pl form: elementwise clamp(|r2| - |r1| + m, 0), mean over the components
    assert rotation_triplet_loss(rot1, rot2, 0.05).item() == pytest.approx((0 + 0 + 0.01) / 3)
    assert rotation_triplet_loss(rot2, rot1, 0.05).item() == pytest.approx((0.14 + 0.23 + 0.09) / 3)


def test_rotation_consistency_loss_values():
    t = torch.tensor([[0.03, -0.02, 0.04]])
    assert rotation_consistency_loss(t.clone(), t, 0.02).item() == pytest.approx(0.0, abs=1e-9)
    assert rotation_consistency_loss(torch.zeros(1, 3), t).item() == pytest.approx(0.03)
    small = torch.tensor([[0.001, 0.0, -0.001]])
    out = rotation_consistency_loss(torch.zeros(1, 3, requires_grad=True), small, 0.02)
    assert out.item() == pytest.approx(0.02) and not out.requires_grad  # collapsed target: constant


class _FixedRotation(torch.nn.Module):
    """Stand-in ARN predicting the same rotation for every pair (to check the wiring of arn_forward)."""

    def __init__(self, r):
        super().__init__()
        self.r = torch.nn.Parameter(torch.tensor(r))

    def forward(self, a, b):
        return self.r.expand(a.shape[0], 3)


def test_arn_forward_wiring():
    h, w = 64, 96
    K = torch.tensor(K_of(w, h), dtype=torch.float32)
    torch.manual_seed(0)
    tgt, refs = torch.rand(2, 3, h, w), [torch.rand(2, 3, h, w), torch.rand(2, 3, h, w)]
    r = [0.03, -0.04, 0.05]
    out = arn_forward(_FixedRotation(r), tgt, refs, K, ARNConfig(rt_margin=0.05))
    for ref, warped, valid in zip(refs, out.ref_imgs, out.ref_valid):
        exp, ev = rotation_warp(ref, torch.tensor([r]).expand(2, 3), K)
        assert torch.allclose(warped, exp) and torch.equal(valid, ev)
        assert valid.mean() < 1  # rotated: part of the frame has no source pixel
    assert out.losses["rt"].item() == pytest.approx(0.05)  # |Rot2| = |Rot1|: exactly the margin
    assert out.losses["rc"].item() == pytest.approx(0.0, abs=1e-7)  # Rot3 = Rot1
    assert out.losses["arn"].item() == pytest.approx(0.5 * 0.05)
    assert out.stats["rot_before"].item() == pytest.approx(0.04)


def test_rc_loss_teaches_arn_a_known_rotation():
    """A few gradient steps of L_RC on a fixed pair (I_b rotated by a known r, I_b) drive ARN towards r."""
    torch.manual_seed(0)
    h, w = 64, 96
    K = torch.tensor(K_of(w, h), dtype=torch.float32)
    img = _direction_image(torch.eye(3, dtype=torch.float64), K.double(), h, w).repeat(2, 1, 1, 1)
    img[1] = img[1].flip(-1)
    r_true = torch.tensor([[0.03, -0.02, 0.015]]).expand(2, 3)
    rotated, _ = rotation_warp(img, r_true, K)
    from pseudo_rgbd.learning.networks import normalize_image

    arn = ARN(num_layers=18, width=0.125, input_scale=1.0)
    opt = torch.optim.Adam(arn.parameters(), lr=1e-2)
    a, b = normalize_image(rotated), normalize_image(img)
    err0 = (arn(a, b) - r_true).abs().mean().item()
    for _ in range(25):
        opt.zero_grad()
        loss = rotation_consistency_loss(arn(a, b), r_true)
        loss.backward()
        opt.step()
    with torch.no_grad():
        err = (arn(a, b) - r_true).abs().mean().item()
    assert err < 0.25 * err0 and err < 0.005


def test_arn_started_from_a_posenet_predicts_its_rotation():
    """init_arn_from_pose: at input_scale 1 the ARN returns the PoseNet's rotation outputs (any out_scale); an
    ARN of another width is refused."""
    from pseudo_rgbd.learning.networks import PoseNet

    torch.manual_seed(0)
    pn = PoseNet(18, 0.125)
    with torch.no_grad():  # a PoseNet whose rotation rows are not near zero
        pn.decoder.convs_pose[2].bias[3:6] = torch.tensor([2.0, -1.0, 0.5])
    a, b = torch.rand(2, 3, 64, 96), torch.rand(2, 3, 64, 96)
    for out_scale in (0.01, 0.02):
        arn = ARN(18, 0.125, out_scale=out_scale, input_scale=1.0)
        before = arn(a, b)
        init_arn_from_pose(arn, pn)
        with torch.no_grad():
            exp, got = pn(a, b)[:, 3:6], arn(a, b)
        assert torch.allclose(got, exp, atol=1e-7) and not torch.allclose(before, exp, atol=1e-3)
    with pytest.raises(ValueError, match="v2.width"):
        init_arn_from_pose(ARN(18, 0.25, input_scale=1.0), pn)
