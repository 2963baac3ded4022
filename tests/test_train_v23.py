"""SC-DepthV2 (ARN) and SC-DepthV3 (pseudo depth) in the training loop: configs, ARN training / checkpoint /
resume / DDP / export, pseudo depth aligned with the augmented image, V3 loss terms, V1 unchanged."""

from __future__ import annotations

import io
import json
import os
import re
import socket
from contextlib import redirect_stdout

import numpy as np
import pytest
import torch
import torch.nn.functional as F
import yaml

from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.learning import checkpoint as ckpt_io
from pseudo_rgbd.learning import data as D
from pseudo_rgbd.learning import train as T
from pseudo_rgbd.learning.config import TrainConfig, load_config
from pseudo_rgbd.learning.losses import LossWeights, v1_loss
from pseudo_rgbd.learning.teacher import StandInTeacher, Teacher
from pseudo_rgbd.learning.v3_losses import V3Config
from pseudo_rgbd.paths import CONFIGS_DIR

from _tiny_train_data import tiny_camera, tiny_config, tiny_data, tiny_images, write_image_folder

V23_CONFIGS = [CONFIGS_DIR / "train" / f"{n}.yaml" for n in ("7scenes-v2", "7scenes-v3")]


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    """Tiny tensors on a shared machine: one intra-op thread is faster and steadier."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _records(out, kind="train"):
    return [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines() if json.loads(ln)["type"] == kind]


def _v2_config(out, **over):
    return tiny_config(out, **{"model__version": "v2", "v2__width": 0.25, **over})


# ----------------------------------------------------------------------------- configs
@pytest.mark.parametrize("path", V23_CONFIGS, ids=[p.name for p in V23_CONFIGS])
def test_v2_v3_configs_load_and_comment_each_key_once(path):
    cfg = load_config(path)
    assert cfg.data.width % 32 == 0 and cfg.data.height % 32 == 0
    section, seen = None, []
    for ln in path.read_text().splitlines():
        m = re.match(r"^(\s*)(\w+):", ln)
        if not m:
            continue
        if not m.group(1):
            section = m.group(2)
            continue
        assert "#" in ln, f"{path.name}: key {section}.{m.group(2)} has no comment"
        seen.append(f"{section}.{m.group(2)}")
    assert len(seen) == len(set(seen))


def test_v2_v3_config_values_and_overrides():
    v2 = load_config(V23_CONFIGS[0], ["v2.rt_weight=0.3", "v2.rc_mode=random"])
    assert v2.model.version == "v2" and v2.v2.width == 0.25 and v2.v2.rt_weight == 0.3 and v2.v2.rc_mode == "random"
    assert v2.v2.rc_weight == 0.1 and v2.v2.rt_margin == 0.05  # thesis / sc_depth_pl values
    v3 = load_config(V23_CONFIGS[1], ["v3.teacher=standin", "v3.tau=0.2"])
    assert v3.model.version == "v3" and v3.v3.teacher == "standin" and v3.v3.tau == 0.2
    assert (v3.loss.geometry, v3.loss.use_auto_mask, v3.loss.per_pixel_min) == (0.5, True, True)
    # the shipped recipe (the config's header): DRR with the bounded ranking loss, the thesis' LSR normal terms,
    # V1's smoothness on
    assert (v3.loss.smooth, v3.v3.normal_weight, v3.v3.rank_weight, v3.v3.ern_weight) == (0.1, 0.1, 0.1, 0.1)
    assert (v3.v3.rank_form, v3.v3.rank_margin) == ("log_hinge", 0.3)
    # the code's defaults are the thesis' eq. 5.13 weights and eq. 5.9's softplus
    thesis = V3Config()
    assert (thesis.normal_weight, thesis.rank_weight, thesis.ern_weight) == (0.1, 0.1, 0.1)
    assert thesis.rank_form == "softplus"
    # the checkpointed dict round-trips, and a config written before v2/v3 existed still loads as v1
    assert TrainConfig.from_dict(v3.to_dict()) == v3
    old = TrainConfig().to_dict()
    for k in ("v2", "v3"):
        old.pop(k)
    old["model"].pop("version")
    assert TrainConfig.from_dict(old) == TrainConfig() and TrainConfig().model.version == "v1"
    for bad, key in (("model.version=v4", "model.version"), ("v2.rc_mode=both", "v2.rc_mode"),
                     ("v3.teacher_output=disparity", "v3.teacher_output"), ("v2.bogus=1", "v2.bogus")):
        with pytest.raises(ConfigError, match=re.escape(f"'{key}'")):
            TrainConfig().with_overrides([bad])


def test_train_cli_teacher_flag_sets_v3_teacher():
    from pseudo_rgbd.cli.main import main

    buf = io.StringIO()
    with redirect_stdout(buf):
        rc = main(["train", "--config", str(V23_CONFIGS[1]), "--teacher", "standin", "--print-config"])
    assert rc == 0
    cfg = TrainConfig.from_dict(yaml.safe_load(buf.getvalue()))
    assert cfg.model.version == "v3" and cfg.v3.teacher == "standin"


# ----------------------------------------------------------------------------- V1 unchanged
def test_v1_fixed_seed_step_unchanged():
    """Regression pin: forward_snippet of a fixed-seed V1 model on a fixed batch, measured before the V2/V3
    integration (same config, seed, batch and code path); V2/V3 must not change it."""
    cfg = tiny_config("unused", train__max_iterations=3)
    data = tiny_data(cfg)
    torch.manual_seed(0)
    dn, pn = T.build_networks(cfg)
    batch = D.collate([data.train[(i, 1000 + i)] for i in range(2)])
    with torch.no_grad():
        loss, _ = T.forward_snippet(dn, pn, batch, cfg, torch.device("cpu"))
    assert sorted(loss) == ["geometry", "photo", "smooth", "total"]  # no V2/V3 terms in a V1 run
    expect = {"total": 0.18257616460323334, "photo": 0.17843347787857056, "smooth": 0.009313780814409256,
              "geometry": 0.006422612816095352}
    for k, v in expect.items():
        assert float(loss[k]) == pytest.approx(v, rel=1e-4), k


# ----------------------------------------------------------------------------- ARN border mask in v1_loss
def _shift_snippet(shift=2, z=2.0, h=32, w=32, fx=30.0):
    g = torch.Generator().manual_seed(7)
    big = F.avg_pool2d(F.pad(torch.rand(1, 3, h, w + 2 * shift + 2, generator=g), (1, 1, 1, 1), mode="reflect"), 3, 1)
    o = shift + 1
    tgt, r1, r2 = big[..., o:o + w], big[..., o - shift:o - shift + w], big[..., o + shift:o + shift + w]
    tx = shift * z / fx
    pose = lambda t: torch.tensor([[t, 0, 0, 0, 0, 0.0]])  # noqa: E731
    K = torch.tensor([[fx, 0, (w - 1) / 2], [0, fx, (h - 1) / 2], [0, 0, 1.0]])
    return tgt, [r1, r2], [pose(tx), pose(-tx)], [pose(-tx), pose(tx)], torch.full((1, 1, h, w), z), K


def test_ref_valid_masks_the_black_border_in_both_directions():
    tgt, refs, poses, poses_inv, Dz, K = _shift_snippet()
    cfg = LossWeights(use_auto_mask=False, use_ssim=False)
    base = v1_loss(tgt, refs, Dz, [Dz, Dz], poses, poses_inv, K, cfg)
    ones = [torch.ones_like(Dz), torch.ones_like(Dz)]
    same = v1_loss(tgt, refs, Dz, [Dz, Dz], poses, poses_inv, K, cfg, ref_valid=ones)
    assert all(torch.equal(base[k], same[k]) for k in base)  # an all-valid mask changes nothing
    assert base["photo"] < 1e-5  # exact depth and pose
    # ref 0 gets an ARN-like black border (6 columns) that its valid mask marks
    border = torch.ones_like(Dz)
    border[..., -6:] = 0
    refs_b = [refs[0] * border, refs[1]]
    plain = v1_loss(tgt, refs_b, Dz, [Dz, Dz], poses, poses_inv, K, cfg)["photo"]
    masked = v1_loss(tgt, refs_b, Dz, [Dz, Dz], poses, poses_inv, K, cfg, ref_valid=[border, ones[1]])["photo"]
    assert plain > 0.01 and masked < 1e-5
    # each direction needs its mask: warping the border into the target, and the border in the ref plane
    from pseudo_rgbd.learning.losses import mean_on_mask, pair_maps

    fwd_only = pair_maps(tgt, refs_b[0], Dz, Dz, poses[0], K, cfg, ref_valid=border)
    bwd_plain = pair_maps(refs_b[0], tgt, Dz, Dz, poses_inv[0], K, cfg)
    bwd_masked = pair_maps(refs_b[0], tgt, Dz, Dz, poses_inv[0], K, cfg, tgt_valid=border)
    assert mean_on_mask(fwd_only[0], fwd_only[3]) < 1e-5
    assert mean_on_mask(bwd_plain[0], bwd_plain[3]) > 0.02 and mean_on_mask(bwd_masked[0], bwd_masked[3]) < 1e-5


# ----------------------------------------------------------------------------- V2 training
def test_v2_training_trains_the_arn_checkpoints_and_resumes(tmp_path):
    cfg_a = _v2_config(tmp_path / "a", train__max_iterations=3)
    T.Trainer(cfg_a, data=tiny_data(cfg_a, n=6), show_progress=False).run()
    recs = _records(tmp_path / "a")
    assert [r["iteration"] for r in recs] == [1, 2, 3]
    for r in recs:
        for k in ("rt", "rc", "arn", "rot_before", "rot_after"):
            assert np.isfinite(r[k]), (k, r)
        assert r["arn"] == pytest.approx(0.5 * r["rt"] + 0.1 * r["rc"], rel=1e-5)
        assert r["total"] == pytest.approx(r["photo"] + 0.1 * r["smooth"] + 0.5 * r["geometry"] + r["arn"], rel=1e-5)
    a = ckpt_io.load_checkpoint(tmp_path / "a" / "last.ckpt")
    assert "arn" in a and a["config"]["model"]["version"] == "v2"
    T.seed_everything(cfg_a.train.seed)  # the initial weights of that run
    T.build_networks(cfg_a)
    init_arn = T.build_arn_for(cfg_a).state_dict()
    moved = [k for k, v in init_arn.items() if v.dtype.is_floating_point and not torch.equal(v, a["arn"][k])]
    assert len(moved) > 0.9 * len([v for v in init_arn.values() if v.dtype.is_floating_point])
    # interrupted at 2 and resumed to 3 == 3 straight (ARN weights and Adam state restored)
    cfg_b = _v2_config(tmp_path / "b", train__max_iterations=2)
    T.Trainer(cfg_b, data=tiny_data(cfg_b, n=6), show_progress=False).run()
    cfg_b = _v2_config(tmp_path / "b", train__max_iterations=3)
    res = T.Trainer(cfg_b, data=tiny_data(cfg_b, n=6), show_progress=False).run()
    assert res.iteration == 3
    b = ckpt_io.load_checkpoint(tmp_path / "b" / "last.ckpt")
    for name in ("depth_net", "pose_net", "arn"):
        diff = max(float((a[name][k].double() - b[name][k].double()).abs().max()) for k in a[name])
        assert diff < 1e-5, name
    # the ARN architecture cannot change on resume
    with pytest.raises(ConfigError, match="v2.width"):
        cfg_c = _v2_config(tmp_path / "b", train__max_iterations=4, v2__width=0.5)
        T.Trainer(cfg_c, data=tiny_data(cfg_c, n=6), show_progress=False).run()
    # a V1 checkpoint cannot be resumed as V2
    cfg_v1 = tiny_config(tmp_path / "v1", train__max_iterations=1)
    T.Trainer(cfg_v1, data=tiny_data(cfg_v1, n=6), show_progress=False).run()
    with pytest.raises(ConfigError, match="model.version"):
        cfg_d = _v2_config(tmp_path / "v1", train__max_iterations=2)
        T.Trainer(cfg_d, data=tiny_data(cfg_d, n=6), show_progress=False).run()


def test_v2_init_from_pose_starts_the_arn_from_the_init_posenet(tmp_path):
    cfg_v1 = tiny_config(tmp_path / "v1", train__max_iterations=1)
    T.Trainer(cfg_v1, data=tiny_data(cfg_v1, n=6), show_progress=False).run()
    pose0 = ckpt_io.load_checkpoint(tmp_path / "v1" / "last.ckpt")["pose_net"]
    enc = [k for k in pose0 if k.startswith("encoder.") and "running_" not in k and pose0[k].dtype.is_floating_point]

    def arn_gap(**over):  # largest |ARN encoder weight - init PoseNet encoder weight| after one iteration
        cfg = _v2_config(tmp_path / f"v2{len(over)}", train__max_iterations=1, train__init=str(tmp_path / "v1" / "last.ckpt"),
                         v2__input_scale=1.0, **over)
        T.Trainer(cfg, data=tiny_data(cfg, n=6), show_progress=False).run()
        arn = ckpt_io.load_checkpoint(tmp_path / f"v2{len(over)}" / "last.ckpt")["arn"]
        return max(float((arn[k] - pose0[k]).abs().max()) for k in enc)

    assert arn_gap(v2__init_from_pose=True) < 0.01 < arn_gap()  # one Adam step away vs a fresh ARN
    with pytest.raises(ConfigError, match="train.init"):
        cfg = _v2_config(tmp_path / "no-init", train__max_iterations=1, v2__init_from_pose=True)
        T.Trainer(cfg, data=tiny_data(cfg, n=6), show_progress=False).run()


def test_arn_gets_gradients_from_its_losses_and_from_the_photometric_loss():
    cfg = _v2_config("unused")
    data = tiny_data(cfg, n=6)
    torch.manual_seed(0)
    dn, pn = T.build_networks(cfg)
    arn = T.build_arn_for(cfg)
    batch = D.collate([data.train[(i, 50 + i)] for i in range(2)])
    step = T.ARNStep(arn, cfg.v2)
    loss, _ = T.forward_snippet(dn, pn, batch, cfg, torch.device("cpu"), arn=step, generator=T.step_generator(0, 0))
    loss["total"].backward()
    grads = [p.grad for p in arn.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum() > 0) for g in grads) > 0.9 * len(grads)
    # without L_RT / L_RC the ARN still learns through the rectified references (photometric + geometry)
    arn.zero_grad()
    cfg0 = cfg.with_overrides(["v2.rt_weight=0", "v2.rc_weight=0"])
    loss0, _ = T.forward_snippet(dn, pn, batch, cfg0, torch.device("cpu"), arn=T.ARNStep(arn, cfg0.v2))
    assert loss0["arn"].item() == 0.0
    loss0["total"].backward()
    assert float(arn.decoder.convs_rot[2].weight.grad.abs().sum()) > 0


def test_v2_export_is_the_v1_model_format(tmp_path):
    import onnx

    outs = {}
    for name, cfg in (("v1", tiny_config(tmp_path / "r1", train__max_iterations=1)),
                      ("v2", _v2_config(tmp_path / "r2", train__max_iterations=1))):
        T.Trainer(cfg, data=tiny_data(cfg, n=6), show_progress=False).run()
        outs[name] = tmp_path / "models" / name
        T.export_trained(tmp_path / f"r{name[1]}" / "last.ckpt", outs[name], verify=False)
    files = {n: sorted(p.name for p in d.iterdir()) for n, d in outs.items()}
    assert files["v1"] == files["v2"]
    for f in ("depth.onnx", "pose.onnx"):  # the same graphs: no ARN weights inside
        shapes = {n: sorted((i.name, tuple(i.dims)) for i in onnx.load(str(d / f)).graph.initializer)
                  for n, d in outs.items()}
        assert shapes["v1"] == shapes["v2"], f
    w = torch.load(outs["v2"] / "weights.pt", weights_only=False)
    assert "arn" not in w and w["config"]["model"]["version"] == "v2"
    meta = json.loads((outs["v2"] / "model.json").read_text())
    assert meta["training"]["config"]["model"]["version"] == "v2"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_v2_ddp_two_processes_keep_identical_arn_weights(tmp_path):
    import torch.multiprocessing as mp

    out = str(tmp_path / "run")
    os.makedirs(out)
    ctx = mp.get_context("spawn")
    port = _free_port()
    procs = [ctx.Process(target=_ddp_v2_entry, args=(r, 2, port, out)) for r in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=240)
    assert all(p.exitcode == 0 for p in procs), [p.exitcode for p in procs]
    w = [torch.load(os.path.join(out, f"rank{r}.pt")) for r in range(2)]
    ck = ckpt_io.load_checkpoint(os.path.join(out, "last.ckpt"))
    assert ck["iteration"] == 2 and ck["train_state"]["world_size"] == 2
    for k, v in w[0].items():
        assert torch.equal(v, w[1][k]), f"arn.{k} differs between ranks"
        assert torch.equal(v, ck["arn"][k])
    T.seed_everything(0)
    T.build_networks(_v2_config(out))
    init = T.build_arn_for(_v2_config(out)).state_dict()
    assert any(not torch.equal(init[k], v) for k, v in w[0].items() if v.dtype.is_floating_point)


def _ddp_v2_entry(rank: int, world: int, port: int, out: str) -> None:
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    from pseudo_rgbd.learning import train as TT
    from pseudo_rgbd.learning.ddp import cleanup

    cfg = _v2_config(out, train__max_iterations=2, train__device="cpu")
    trainer = TT.Trainer(cfg, data=tiny_data(cfg, n=6), show_progress=False)
    captured = {}
    real = TT.broadcast_module

    def capture(module, info):
        real(module, info)
        if isinstance(module, TT.ARN):
            captured.update({k: v.detach().clone() for k, v in module.state_dict().items()})

    TT.broadcast_module = capture
    try:
        trainer.run()
    finally:
        cleanup(trainer.dist)
    torch.save(captured, os.path.join(out, f"rank{rank}.pt"))


# ----------------------------------------------------------------------------- V3 data
class _PatternTeacher(Teacher):
    """Exact teacher for the alignment test: depth-like map = 1 + gray(image) / 255 (never invalid)."""

    name = "pattern"

    def predict(self, frame):
        return 1.0 + frame.image.astype(np.float32).mean(2) / 255.0


def _v3_store(n=6, teacher=None, depth=None):
    imgs = tiny_images(n)
    depths = depth if depth is not None else np.full((n, 48, 64), 2.0, np.float32)
    seq = D.ArraySequence(imgs, tiny_camera(), depths=depths)
    return D.load_frames(seq, range(n), 64, 64, teacher=teacher, teacher_indices=range(1, n - 1))


def test_pseudo_depth_follows_the_image_through_scale_crop_flip():
    store = _v3_store(teacher=_PatternTeacher())
    assert sorted(store.pseudo) == [1, 2, 3, 4]  # targets only, training size
    assert store.pseudo[1].shape == (64, 64)
    aug = D.AugmentConfig(scale_max=1.3, flip_prob=0.5, brightness=0.0, contrast=0.0, saturation=0.0)
    ds = D.SnippetDataset([store], [(0, (0, 1, 2)), (0, (2, 3, 4))], aug)
    flips, scales = [], []
    for seed in range(10):
        item = ds[(seed % 2, seed)]
        p = item["pseudo"][0].numpy()
        expect = 1.0 + item["tgt"].numpy().mean(0)
        err = np.abs(p - expect)
        assert err.max() < 2.5 / 255, (seed, err.max())  # aligned to interpolation round-off
        assert np.abs(p[:, ::-1] - expect).mean() > 10 * err.mean()  # (a mirrored map would not be)
        flips.append(item["flipped"])
        scales.append(float(item["K"][0, 0]))
    assert any(flips) and not all(flips) and max(scales) / min(scales) > 1.05
    # colour jitter changes the image, never the pseudo depth (the geometric draws come first)
    jit = D.SnippetDataset([store], [(0, (0, 1, 2))], D.AugmentConfig(scale_max=1.3, flip_prob=0.5, brightness=0.3))
    a, b = ds[(0, 4)], jit[(0, 4)]
    assert torch.equal(a["pseudo"], b["pseudo"]) and not torch.equal(a["tgt"], b["tgt"])
    # batches carry it; validation snippets (no teacher) do not
    assert D.collate([ds[(0, 1)], ds[(1, 2)]])["pseudo"].shape == (2, 1, 64, 64)
    assert "pseudo" not in D.collate([D.SnippetDataset([_v3_store()], [(0, (0, 1, 2))], None)[0]])


def _pattern_frames(n=6, w=64, h=48):
    """(images uint8 (n,h,w,3), sensor depth (n,h,w) m) of a smooth left-right asymmetric pattern P in [0,1]
    shifted 2 px per frame: gray = 255 P and 1/depth = 1 + 2 P."""
    v, u = np.mgrid[:h, :w].astype(np.float64)
    imgs, depths = [], []
    for i in range(n):
        x = u + 2 * i
        P = 0.5 + 0.2 * np.sin(2 * np.pi * x / 37 + 0.4) * np.cos(2 * np.pi * v / 29) + 0.35 * (x / (w + 2 * n) - 0.5)
        P = np.clip(P + 0.05 * np.exp(-((x - 20) ** 2 + (v - 15) ** 2) / 30), 0, 1)
        imgs.append(np.repeat(np.round(255 * P).astype(np.uint8)[..., None], 3, 2))
        depths.append((1.0 / (1.0 + 2.0 * P)).astype(np.float32))
    return np.stack(imgs), np.stack(depths)


def test_standin_pseudo_depth_is_aligned_under_augmentation():
    """Stand-in teacher from a sensor depth with a known pattern (1/D = 1 + 2 gray): its inverse is affine in
    the pattern (random scale/shift + 3% noise), so the augmented 1/pseudo correlates with the augmented image."""
    imgs, depth = _pattern_frames()
    seq = D.ArraySequence(imgs, tiny_camera(), depths=depth)
    store = D.load_frames(seq, range(6), 64, 64, teacher=StandInTeacher(seed=0), teacher_indices=[2])
    ds = D.SnippetDataset([store], [(0, (1, 2, 3))], D.AugmentConfig(scale_max=1.3, flip_prob=0.5))
    for seed in range(6):
        item = ds[(0, seed)]
        inv = 1.0 / item["pseudo"][0].numpy().ravel()
        gray = item["tgt"].numpy().mean(0)
        assert np.corrcoef(inv, gray.ravel())[0, 1] > 0.9, seed
        assert np.corrcoef(inv, gray[:, ::-1].ravel())[0, 1] < 0.5, seed  # (the mirrored map: not)


def test_build_data_v3_needs_a_teacher_and_reads_a_folder_teacher(tmp_path):
    folder, calib = write_image_folder(tmp_path, 8)
    base = [f"data.path={folder}", f"data.calib={calib}", "data.width=64", "data.height=64", "data.skip=1",
            "model.version=v3"]
    with pytest.raises(ConfigError, match="v3.teacher"):
        D.build_data(TrainConfig().with_overrides(base))
    maps = tmp_path / "maps"
    maps.mkdir()
    for i, im in enumerate(tiny_images(8)):  # depth-like maps, the 48 x 64 source size
        np.save(maps / f"{i:06d}.npy", 1.0 + im.astype(np.float32).mean(2) / 255.0)
    td = D.build_data(TrainConfig().with_overrides(base + [f"v3.teacher={maps}", "v3.teacher_output=depth"]))
    assert td.train.has_pseudo and "folder:" in td.description
    st = td.train.stores[0]
    r = st.positions[3]
    expect = 1.0 + st.images[r].astype(np.float32).mean(2) / 255.0
    got = st.pseudo[r]
    assert np.corrcoef(got.ravel(), expect.ravel())[0, 1] > 0.999  # median-normalised, same pixels
    # a V1 config loads no pseudo depth
    assert not D.build_data(TrainConfig().with_overrides(base[:-1])).train.stores[0].pseudo


# ----------------------------------------------------------------------------- V3 training
def test_v3_training_logs_finite_pseudo_depth_terms(tmp_path):
    """A few V3 iterations on a rendered room (planes and depth edges) with the stand-in teacher."""
    from _v23_scene import K_of, pose, render, texture

    cfg = tiny_config(tmp_path / "r", model__version="v3", loss__smooth=0.0, loss__per_pixel_min=True,
                      v3__ern_anchors=100, train__max_iterations=2)
    tex, K = texture(0, 256), K_of(64, 48)
    frames = [render(pose([0, 0.02 * i, 0], [0.05 * i, 0, 0]), K, 64, 48, tex, px_per_m=60) for i in range(6)]
    seq = D.ArraySequence(np.stack([f[0] for f in frames]), tiny_camera().from_K(K, 64, 48),
                          depths=np.stack([f[1] for f in frames]))
    store = D.load_frames(seq, range(6), 64, 64, teacher=StandInTeacher(seed=0), teacher_indices=range(1, 5))
    sn = [(0, s) for s in D.make_snippets(range(6), 1)]
    data = D.TrainData(D.SnippetDataset([store], sn, cfg.augment), None, [], store.camera, "tiny v3")
    res = T.Trainer(cfg, data=data, show_progress=False).run()
    assert res.iteration == 2
    for r in _records(tmp_path / "r"):
        for k in ("normal", "rank", "ern", "v3"):
            assert np.isfinite(r[k]) and r[k] > 0, (k, r)
        assert r["v3"] == pytest.approx(0.1 * (r["normal"] + r["rank"] + r["ern"]), rel=1e-5)
        assert r["total"] == pytest.approx(r["photo"] + 0.5 * r["geometry"] + r["v3"], rel=1e-5)
    # the sampling of an iteration is reproducible (resume sees the same pairs)
    batch = D.collate([data.train[(i, 9 + i)] for i in range(2)])
    dn, pn = T.build_networks(cfg)
    with torch.no_grad():
        l1 = T.forward_snippet(dn, pn, batch, cfg, torch.device("cpu"), generator=T.step_generator(0, 5))[0]
        l2 = T.forward_snippet(dn, pn, batch, cfg, torch.device("cpu"), generator=T.step_generator(0, 5))[0]
        l3 = T.forward_snippet(dn, pn, batch, cfg, torch.device("cpu"), generator=T.step_generator(0, 6))[0]
    assert float(l1["rank"]) == float(l2["rank"]) and float(l1["ern"]) == float(l2["ern"])
    assert float(l1["rank"]) != float(l3["rank"])
    # v3 without pseudo depth in the data is refused
    with pytest.raises(ConfigError, match="pseudo depth"):
        T.Trainer(cfg.with_overrides([f"train.out_dir={tmp_path / 'x'}"]), data=tiny_data(cfg, n=6),
                  show_progress=False).run()


# ----------------------------------------------------------------------------- data.kind rectified
def test_rectified_pairs_folder_trains_v1(tmp_path):
    import cv2

    from pseudo_rgbd.learning.v2_rectify import PairRecord, RectifyConfig, RectifyResult, write_pairs

    imgs = tiny_images(8)
    (tmp_path / "pairs").mkdir()
    recs = []
    for j, (a, b) in enumerate([(0, 1), (2, 3), (4, 5), (6, 7)]):
        w, h = 60 - 2 * j, 44  # each pair has its own crop and K
        K = [[50.0, 0, w / 2 - 0.5 + j], [0, 50.0, h / 2 - 0.5], [0, 0, 1]]
        rec = PairRecord(j, a, b, [0, 0, 0], np.eye(3).tolist(), np.eye(3).tolist(), K, w, h, [0, 0, w, h], 100, 90,
                         f"pairs/{j:06d}_a.png", f"pairs/{j:06d}_b.png")
        for name, i in ((rec.file_a, a), (rec.file_b, b)):
            cv2.imwrite(str(tmp_path / name), cv2.cvtColor(np.ascontiguousarray(imgs[i][:h, :w]), cv2.COLOR_RGB2BGR))
        recs.append(rec)
    write_pairs(tmp_path, RectifyResult(recs, 4), RectifyConfig())
    cfg = tiny_config(tmp_path / "run", data__kind="rectified", data__path=str(tmp_path), data__frames="0:3",
                      train__max_iterations=1, augment__enabled="false")
    td = D.build_data(cfg)
    assert len(td.train.snippets) == 3 and len(td.train.stores) == 3  # data.frames picks pairs 0..2
    item = td.train[(2, 0)]
    st = td.train.stores[2]
    assert np.allclose(item["K"].numpy(), st.camera.K) and st.camera.width == 64
    assert np.allclose(st.camera.K[0, 0], 50.0 * 64 / 56) and np.allclose(st.camera.K[0, 2], (28 + 2) * 64 / 56 - 0.5)
    expect_b = D.resize_image(imgs[5][:44, :56], 64, 64).astype(np.float32) / 255
    assert torch.equal(item["refs"][0], item["refs"][1])  # the single reference b, twice
    assert np.abs(item["refs"][0].permute(1, 2, 0).numpy() - expect_b).max() < 1.5 / 255
    res = T.Trainer(cfg, data=td, show_progress=False).run()
    assert res.iteration == 1 and np.isfinite(_records(tmp_path / "run")[0]["total"])
    with pytest.raises(ConfigError, match="rectified"):
        D.build_data(cfg.with_overrides(["model.version=v3", "v3.teacher=standin"]))
