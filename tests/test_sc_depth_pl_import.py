"""Import of a JiawangBian/sc_depth_pl Lightning checkpoint.

The checkpoint is built here from the documented sc_depth_pl layout alone (torchvision ResNet-18 names, the
DepthDecoder / PoseDecoder channel formulas, random values), NOT from our modules; the exported ONNX outputs
are compared with an independent functional re-implementation of sc_depth_pl's forward pass
(depth = 1/(10*sigmoid(dispconvs[0]) + 0.01), pose = 0.01 * spatial mean).
"""

import argparse
import json
import sys

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from pseudo_rgbd.cli.main import main as cli_main
from pseudo_rgbd.errors import ModelError
from pseudo_rgbd.learning.sc_depth_pl_import import import_sc_depth_pl

S = 64  # image size used for the checks


def _resnet18_shapes(in_ch):
    shapes = {"conv1.weight": (64, in_ch, 7, 7)}
    bn = lambda p, c: {f"{p}.weight": (c,), f"{p}.bias": (c,), f"{p}.running_mean": (c,),  # noqa: E731
                       f"{p}.running_var": (c,), f"{p}.num_batches_tracked": ()}
    shapes.update(bn("bn1", 64))
    cin = 64
    for li, c in enumerate((64, 128, 256, 512), start=1):
        for b in range(2):
            p = f"layer{li}.{b}"
            s_in = cin if b == 0 else c
            shapes[f"{p}.conv1.weight"] = (c, s_in, 3, 3)
            shapes.update(bn(f"{p}.bn1", c))
            shapes[f"{p}.conv2.weight"] = (c, c, 3, 3)
            shapes.update(bn(f"{p}.bn2", c))
            if b == 0 and li > 1:
                shapes[f"{p}.downsample.0.weight"] = (c, cin, 1, 1)
                shapes.update(bn(f"{p}.downsample.1", c))
        cin = c
    shapes["fc.weight"] = (1000, 512)
    shapes["fc.bias"] = (1000,)
    return shapes


def _sc_depth_pl_shapes():
    enc = [64, 64, 128, 256, 512]
    dec = [16, 32, 64, 128, 256]
    out = {f"depth_net.encoder.encoder.{k}": v for k, v in _resnet18_shapes(3).items()}
    for cnt, i in enumerate(range(4, -1, -1)):
        cin = enc[-1] if i == 4 else dec[i + 1]
        out[f"depth_net.decoder.upconvs0.{cnt}.conv.conv.weight"] = (dec[i], cin, 3, 3)
        out[f"depth_net.decoder.upconvs0.{cnt}.conv.conv.bias"] = (dec[i],)
        cin = dec[i] + (enc[i - 1] if i > 0 else 0)
        out[f"depth_net.decoder.upconvs1.{cnt}.conv.conv.weight"] = (dec[i], cin, 3, 3)
        out[f"depth_net.decoder.upconvs1.{cnt}.conv.conv.bias"] = (dec[i],)
    for s in range(4):
        out[f"depth_net.decoder.dispconvs.{s}.conv.weight"] = (1, dec[s], 3, 3)
        out[f"depth_net.decoder.dispconvs.{s}.conv.bias"] = (1,)
    out.update({f"pose_net.encoder.encoder.{k}": v for k, v in _resnet18_shapes(6).items()})
    out["pose_net.decoder.conv_squeeze.weight"] = (256, 512, 1, 1)
    out["pose_net.decoder.conv_squeeze.bias"] = (256,)
    for j, (co, ci, k) in enumerate([(256, 256, 3), (256, 256, 3), (6, 256, 1)]):
        out[f"pose_net.decoder.convs_pose.{j}.weight"] = (co, ci, k, k)
        out[f"pose_net.decoder.convs_pose.{j}.bias"] = (co,)
    return out


def _random_state_dict(seed=0):
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for k, shp in _sc_depth_pl_shapes().items():
        if k.endswith("num_batches_tracked"):
            sd[k] = torch.tensor(1000)
        elif k.endswith("running_var"):
            sd[k] = 0.5 + torch.rand(shp, generator=g)
        elif k.endswith("running_mean") or k.endswith(".bias"):
            sd[k] = 0.1 * torch.randn(shp, generator=g)
        elif len(shp) == 1:  # BN weight
            sd[k] = 1 + 0.1 * torch.randn(shp, generator=g)
        else:
            fan_in = int(np.prod(shp[1:]))
            sd[k] = torch.randn(shp, generator=g) * (1.0 / fan_in) ** 0.5
    return sd


# ------------------------------------------------------------------ independent functional sc_depth_pl forward
def _bn(x, sd, p):
    return F.batch_norm(x, sd[p + ".running_mean"], sd[p + ".running_var"], sd[p + ".weight"], sd[p + ".bias"],
                        False, 0.0, 1e-5)


def _encoder(x, sd, p):
    f0 = F.relu(_bn(F.conv2d(x, sd[p + "conv1.weight"], stride=2, padding=3), sd, p + "bn1"))
    feats = [f0]
    x = F.max_pool2d(f0, 3, 2, 1)
    for li in range(1, 5):
        for b in range(2):
            q = f"{p}layer{li}.{b}"
            stride = 2 if (b == 0 and li > 1) else 1
            out = F.relu(_bn(F.conv2d(x, sd[q + ".conv1.weight"], stride=stride, padding=1), sd, q + ".bn1"))
            out = _bn(F.conv2d(out, sd[q + ".conv2.weight"], padding=1), sd, q + ".bn2")
            idn = x
            if q + ".downsample.0.weight" in sd:
                idn = _bn(F.conv2d(x, sd[q + ".downsample.0.weight"], stride=stride), sd, q + ".downsample.1")
            x = F.relu(out + idn)
        feats.append(x)
    return feats


def _conv3x3_refl(x, w, b):
    return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="reflect"), w, b)


def _sc_depth(img01, sd):
    p = "depth_net.decoder."
    f = _encoder((img01 - 0.45) / 0.225, sd, "depth_net.encoder.encoder.")
    x = f[-1]
    for cnt, i in enumerate(range(4, -1, -1)):
        x = F.elu(_conv3x3_refl(x, sd[f"{p}upconvs0.{cnt}.conv.conv.weight"], sd[f"{p}upconvs0.{cnt}.conv.conv.bias"]))
        x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=False)
        if i > 0:
            x = torch.cat([x, f[i - 1]], 1)
        x = F.elu(_conv3x3_refl(x, sd[f"{p}upconvs1.{cnt}.conv.conv.weight"], sd[f"{p}upconvs1.{cnt}.conv.conv.bias"]))
    disp = 10 * torch.sigmoid(_conv3x3_refl(x, sd[f"{p}dispconvs.0.conv.weight"], sd[f"{p}dispconvs.0.conv.bias"])) + 0.01
    return 1.0 / disp


def _sc_pose(a01, b01, sd):
    p = "pose_net.decoder."
    x = torch.cat([(a01 - 0.45) / 0.225, (b01 - 0.45) / 0.225], 1)
    f = _encoder(x, sd, "pose_net.encoder.encoder.")[-1]
    out = F.relu(F.conv2d(f, sd[p + "conv_squeeze.weight"], sd[p + "conv_squeeze.bias"]))
    out = F.relu(F.conv2d(out, sd[p + "convs_pose.0.weight"], sd[p + "convs_pose.0.bias"], padding=1))
    out = F.relu(F.conv2d(out, sd[p + "convs_pose.1.weight"], sd[p + "convs_pose.1.bias"], padding=1))
    out = F.conv2d(out, sd[p + "convs_pose.2.weight"], sd[p + "convs_pose.2.bias"])
    return 0.01 * out.mean(3).mean(2).view(-1, 6)


@pytest.fixture(scope="module")
def lightning_ckpt(tmp_path_factory):
    sd = _random_state_dict()
    sd["rectify_net.dummy.weight"] = torch.zeros(3)  # other modules (e.g. V2's rectify net) are ignored
    hp = argparse.Namespace(dataset_name="nyu", resnet_layers=18, model_version="v1", lr=1e-4)
    ckpt = {"epoch": 99, "global_step": 100000, "pytorch-lightning_version": "1.9.0", "state_dict": sd,
            "hyper_parameters": {"hparams": hp}}
    path = tmp_path_factory.mktemp("scpl") / "epoch=99.ckpt"
    torch.save(ckpt, path)
    return path, sd


def test_import_consumes_every_key_and_reads_hparams(lightning_ckpt):
    path, sd = lightning_ckpt
    depth, pose, info = import_sc_depth_pl(path)
    n_nets = sum(1 for k in sd if k.startswith(("depth_net.", "pose_net.")) and ".fc." not in k)
    assert info["consumed_keys"] == n_nets
    assert sorted(info["ignored_keys"]) == sorted(
        ["depth_net.encoder.encoder.fc.weight", "depth_net.encoder.encoder.fc.bias",
         "pose_net.encoder.encoder.fc.weight", "pose_net.encoder.encoder.fc.bias", "rectify_net.dummy.weight"])
    assert info["num_layers"] == 18 and info["width"] == 1.0 and info["pose_num_layers"] == 18
    assert info["input_size"] == (320, 256)  # sc_depth_pl's nyu training size
    assert info["hparams"]["model_version"] == "v1" and info["global_step"] == 100000
    own = depth.state_dict()
    for k, v in sd.items():
        if k.startswith("depth_net.") and ".fc." not in k:
            assert torch.equal(own[k[len("depth_net."):]], v.float() if v.is_floating_point() else v)
    # torch modules reproduce the independent functional forward
    g = torch.Generator().manual_seed(1)
    a, b = torch.rand(1, 3, S, S, generator=g), torch.rand(1, 3, S, S, generator=g)
    with torch.no_grad():
        ours = depth.depth((a - 0.45) / 0.225)
        assert torch.allclose(ours, _sc_depth(a, sd), rtol=1e-5, atol=1e-6)
        assert torch.allclose(pose((a - 0.45) / 0.225, (b - 0.45) / 0.225), _sc_pose(a, b, sd), atol=1e-7)


def test_export_from_sc_depth_pl_onnx_matches_functional_forward(lightning_ckpt, tmp_path):
    import onnxruntime as ort

    path, sd = lightning_ckpt
    out = tmp_path / "scpl_model"
    assert cli_main(["export", "--from-sc-depth-pl", str(path), "--out", str(out), "--size", f"{S}x{S}"]) == 0
    meta = json.loads((out / "model.json").read_text())
    assert meta["training"]["source"] == "sc_depth_pl" and meta["training"]["dataset_name"] == "nyu"
    assert meta["max_depth"] == pytest.approx(100.0) and meta["min_depth"] == pytest.approx(1 / 10.01)
    g = torch.Generator().manual_seed(2)
    a, b = torch.rand(1, 3, S, S, generator=g), torch.rand(1, 3, S, S, generator=g)
    with torch.no_grad():
        d_ref = _sc_depth(a, sd).numpy()
        p_ref = _sc_pose(a, b, sd).numpy()
    d = ort.InferenceSession(str(out / "depth.onnx"), providers=["CPUExecutionProvider"]).run(None, {"image": a.numpy()})[0]
    pv = ort.InferenceSession(str(out / "pose.onnx"), providers=["CPUExecutionProvider"]).run(
        ["pose"], {"tgt": a.numpy(), "ref": b.numpy()})[0]
    assert d.std() > 1e-3
    assert np.max(np.abs(d - d_ref) / d_ref) < 1e-4
    assert np.max(np.abs(pv - p_ref)) < 1e-6


def _save(tmp_path, sd, name):
    p = tmp_path / name
    torch.save({"state_dict": sd}, p)
    return p


def test_bad_checkpoints_give_clear_model_errors(lightning_ckpt, tmp_path):
    _, sd = lightning_ckpt
    bad = dict(sd)
    bad["depth_net.decoder.extra.weight"] = torch.zeros(1)
    with pytest.raises(ModelError, match="unknown key.*decoder.extra.weight"):
        import_sc_depth_pl(_save(tmp_path, bad, "unknown.ckpt"))
    bad = {k: v for k, v in sd.items() if k != "depth_net.decoder.upconvs1.2.conv.conv.bias"}
    with pytest.raises(ModelError, match="missing key.*upconvs1.2.conv.conv.bias"):
        import_sc_depth_pl(_save(tmp_path, bad, "missing.ckpt"))
    bad = dict(sd)
    bad["pose_net.decoder.convs_pose.2.weight"] = torch.zeros(12, 256, 1, 1)
    with pytest.raises(ModelError, match="convs_pose.2.weight.*shape"):
        import_sc_depth_pl(_save(tmp_path, bad, "shape.ckpt"))
    torch.save({"foo": 1}, tmp_path / "nostate.ckpt")
    with pytest.raises(ModelError, match="state_dict"):
        import_sc_depth_pl(tmp_path / "nostate.ckpt")
    with pytest.raises(ModelError, match="not found"):
        import_sc_depth_pl(tmp_path / "absent.ckpt")


def test_lightning_classes_of_missing_packages_are_tolerated(lightning_ckpt, tmp_path, monkeypatch):
    """hyper_parameters pickled as a class of a package that is not installed (e.g. Lightning's AttributeDict)."""
    _, sd = lightning_ckpt
    mod_dir = tmp_path / "mods"
    mod_dir.mkdir()
    (mod_dir / "fake_lightning_mod.py").write_text("class AttributeDict(dict):\n    pass\n")
    monkeypatch.syspath_prepend(str(mod_dir))
    import fake_lightning_mod

    hp = fake_lightning_mod.AttributeDict(dataset_name="kitti", model_version="v2")
    p = tmp_path / "lenient.ckpt"
    torch.save({"state_dict": sd, "hyper_parameters": hp}, p)
    monkeypatch.delitem(sys.modules, "fake_lightning_mod")
    monkeypatch.syspath_prepend(str(tmp_path / "nowhere"))
    (mod_dir / "fake_lightning_mod.py").unlink()
    _, _, info = import_sc_depth_pl(p)
    assert info["input_size"] == (832, 256) and info["hparams"]["model_version"] == "v2"
