"""train.pose_source: gt — exact snippet poses (mirrored with flips) warp the views and supervise the pose net."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.geometry import make_T, so3_exp
from pseudo_rgbd.learning import data as D
from pseudo_rgbd.learning import train as T
from pseudo_rgbd.learning.pose_supervision import pose_supervision_loss, snippet_relative_poses
from pseudo_rgbd.learning.geometry import pose_vec2mat

from _tiny_train_data import tiny_camera, tiny_config, tiny_data, tiny_images


def _poses(n: int) -> np.ndarray:
    # the tiny frames shift 3 px per frame at fx = 50 on a wall at 2 m: the camera moves 0.12 m along +x
    return np.stack([make_T(np.eye(3), [0.12 * i, 0.0, 0.0]) for i in range(n)])


def test_relative_poses_map_target_points_and_mirror_under_flip():
    rng = np.random.default_rng(0)
    P = {i: make_T(so3_exp(rng.normal(size=3) * 0.2), rng.normal(size=3)) for i in (3, 5, 7)}
    rel = snippet_relative_poses(P, (3, 5, 7), flipped=False)
    X_t = np.array([0.3, -0.2, 2.0, 1.0])
    X_w = P[5] @ X_t
    np.testing.assert_allclose(rel[0] @ X_t, np.linalg.inv(P[3]) @ X_w, atol=1e-5)  # T_a<-t
    np.testing.assert_allclose(rel[3] @ (np.linalg.inv(P[7]) @ X_w), X_t, atol=1e-5)  # T_t<-b
    mir = snippet_relative_poses(P, (3, 5, 7), flipped=True)
    F = np.diag([-1.0, 1, 1, 1])
    # the mirrored point of the mirrored view maps to the mirror of the original mapping
    np.testing.assert_allclose(mir[1] @ (F @ X_t), F @ (rel[1] @ X_t), atol=1e-5)
    assert snippet_relative_poses({3: P[3], 5: P[5]}, (3, 5, 7), False) is None


def test_pose_loss_is_zero_for_the_exact_pose_and_grows_with_error():
    vec = torch.tensor([[0.1, -0.05, 0.2, 0.01, -0.02, 0.03]])
    M = pose_vec2mat(vec)
    assert float(pose_supervision_loss(vec, M)) < 1e-6
    assert float(pose_supervision_loss(vec + 0.01, M)) > 0.01


def test_gt_pose_training_warps_with_the_exact_poses_and_supervises_the_pose_net(tmp_path):
    from pseudo_rgbd.learning import losses as L
    from pseudo_rgbd.learning.networks import DepthNet, PoseNet, normalize_image, sigmoid_to_depth

    n = 12
    cfg = tiny_config(tmp_path / "r", train__pose_source="gt", train__max_iterations=3, augment__enabled="false",
                      train__ckpt_every=1000)
    seq = D.ArraySequence(tiny_images(n), tiny_camera(), depths=np.full((n, 48, 64), 2.0, np.float32), poses=_poses(n))
    store = D.load_frames(seq, range(n), cfg.data.width, cfg.data.height)
    ds = D.SnippetDataset([store], [(0, s) for s in D.make_snippets(range(n), 1)], cfg.augment)
    batch = D.collate([ds[0], ds[1]])
    assert batch["gt_rel"].shape == (2, 4, 4, 4)
    # T_(t-1)<-t: camera t sits 0.12 m to the right of camera t-1
    np.testing.assert_allclose(batch["gt_rel"][0, 0, 0, 3].item(), 0.12, atol=1e-6)
    torch.manual_seed(0)
    dnet, pnet = DepthNet(18, 0.25), PoseNet(18, 0.25)
    loss, _ = T.forward_snippet(dnet, pnet, batch, cfg, "cpu")
    # the photometric term is the V1 loss of the exact poses
    with torch.no_grad():
        imgs = torch.cat([batch["tgt"], batch["refs"][:, 0], batch["refs"][:, 1]])
        d = sigmoid_to_depth(dnet(normalize_image(imgs)), cfg.model.min_depth, cfg.model.max_depth)
        g = batch["gt_rel"]
        ref = L.v1_loss(batch["tgt"], [batch["refs"][:, 0], batch["refs"][:, 1]], d[:2], [d[2:4], d[4:]],
                        [g[:, 0], g[:, 1]], [g[:, 2], g[:, 3]], batch["K"], __import__("dataclasses").asdict(cfg.loss))
    np.testing.assert_allclose(loss["photo"].detach().item(), ref["photo"].item(), rtol=1e-5)
    assert loss["pose_sup"].detach().item() > 0.03  # the untrained pose net is ~0.12 m off
    loss["total"].backward()
    assert all(p.grad is not None for p in pnet.parameters() if p.requires_grad)
    res = T.Trainer(cfg, data=D.TrainData(ds, None, [], store.camera, "tiny-posed"), show_progress=False).run()
    assert res.iteration == 3


def test_gt_pose_source_without_poses_is_a_clear_error(tmp_path):
    cfg = tiny_config(tmp_path / "r", train__pose_source="gt", train__max_iterations=2)
    with pytest.raises(ConfigError, match="pose_source"):
        T.Trainer(cfg, data=tiny_data(cfg), show_progress=False).run()
