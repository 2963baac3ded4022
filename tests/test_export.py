"""ONNX export + runtime: onnxruntime == torch (1e-4), OnnxModel resizing/pose convention/errors,
`export` / `depth` / `eval depth` commands on real 7-Scenes frames."""

import json

import cv2
import numpy as np
import pytest
import torch

from pseudo_rgbd.cli.main import main as cli_main
from pseudo_rgbd.errors import ModelError
from pseudo_rgbd.eval.depth_model import evaluate_depth_model
from pseudo_rgbd.learning.checkpoint import build_networks, load_checkpoint, model_params, save_checkpoint
from pseudo_rgbd.learning.export import export_model
from pseudo_rgbd.learning.geometry import pose_vec2mat
from pseudo_rgbd.learning.networks import DepthNet, PoseNet, normalize_image, sigmoid_to_depth
from pseudo_rgbd.learning.onnx_model import euler_pose_to_matrix, load_model

W, H = 96, 64


def _randomise(net, seed):
    """Non-trivial BN statistics and biases so that the export check is not dominated by a constant output."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in net.modules():
            if isinstance(m, torch.nn.BatchNorm2d):
                m.running_mean.copy_(0.2 * torch.randn(m.running_mean.shape, generator=g))
                m.running_var.copy_(0.5 + torch.rand(m.running_var.shape, generator=g))
                m.weight.copy_(1 + 0.2 * torch.randn(m.weight.shape, generator=g))
                m.bias.copy_(0.1 * torch.randn(m.bias.shape, generator=g))
            elif isinstance(m, torch.nn.Conv2d) and m.bias is not None:
                m.bias.copy_(0.05 * torch.randn(m.bias.shape, generator=g))
    return net.eval()


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    torch.manual_seed(0)
    depth = _randomise(DepthNet(18, 0.125, 0.1, 100.0), 1)
    pose = _randomise(PoseNet(18, 0.125), 2)
    out = tmp_path_factory.mktemp("models") / "tiny"
    meta = export_model(depth, pose, {"model": {"num_layers": 18, "width": 0.125}}, out, (W, H),
                        {"metrics": {"abs_rel": 0.5}, "training": {"iterations": 7}})
    return depth, pose, out, meta


def test_model_json_and_files(tiny):
    _, _, out, meta = tiny
    assert {p.name for p in out.iterdir()} >= {"depth.onnx", "pose.onnx", "model.json", "weights.pt"}
    on_disk = json.loads((out / "model.json").read_text())
    assert on_disk["input_width"] == W and on_disk["input_height"] == H
    assert on_disk["normalisation"] == {"mean": 0.45, "std": 0.225}
    assert on_disk["min_depth"] == 0.1 and on_disk["max_depth"] == 100.0
    assert "T_ref<-tgt" in on_disk["pose_convention"]
    assert on_disk["metrics"]["abs_rel"] == 0.5 and on_disk["training"]["iterations"] == 7
    assert on_disk["export"]["max_abs_diff_depth"] <= 1e-4


def test_onnxruntime_equals_torch(tiny):
    depth, pose, out, _ = tiny
    import onnxruntime as ort

    g = torch.Generator().manual_seed(5)
    a, b = torch.rand(2, 3, H, W, generator=g), torch.rand(2, 3, H, W, generator=g)  # batch of 2 (dynamic axis)
    with torch.no_grad():
        d_ref = sigmoid_to_depth(depth(normalize_image(a)), 0.1, 100.0).numpy()
        p_ref = pose(normalize_image(a), normalize_image(b))
        T_ref = pose_vec2mat(p_ref).numpy()
    sd = ort.InferenceSession(str(out / "depth.onnx"), providers=["CPUExecutionProvider"])
    sp = ort.InferenceSession(str(out / "pose.onnx"), providers=["CPUExecutionProvider"])
    d = sd.run(None, {"image": a.numpy()})[0]
    pv, T = sp.run(None, {"tgt": a.numpy(), "ref": b.numpy()})
    assert d.shape == (2, 1, H, W)
    assert np.std(d) > 1e-3  # not a constant map
    assert np.max(np.abs(d - d_ref) / np.maximum(1, np.abs(d_ref))) < 1e-4
    assert np.max(np.abs(pv - p_ref.numpy())) < 1e-6 and np.max(np.abs(T - T_ref)) < 1e-6
    assert np.allclose(euler_pose_to_matrix(pv[0]), T[0], atol=1e-6)


def test_onnx_model_resizes_and_matches_torch(tiny):
    depth, pose, out, _ = tiny
    m = load_model(out, num_threads=1)
    assert m.input_size == (W, H) and m.has_pose
    rng = np.random.default_rng(0)
    img = cv2.GaussianBlur(rng.integers(0, 256, (150, 200, 3), dtype=np.uint8), (5, 5), 0)
    D = m.predict_depth(img)
    assert D.shape == (150, 200) and D.dtype == np.float32
    small = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
    x = torch.from_numpy(small.transpose(2, 0, 1))[None]
    with torch.no_grad():
        ref = sigmoid_to_depth(depth(normalize_image(x)), 0.1, 100.0)[0, 0].numpy()
    assert np.allclose(m.predict_depth(img, resize_back=False), ref, rtol=1e-4, atol=1e-5)
    assert np.allclose(D, cv2.resize(ref, (200, 150), interpolation=cv2.INTER_LINEAR), rtol=1e-4, atol=1e-5)
    assert m.aspect_mismatch(img.shape) == pytest.approx(abs((200 / 150) / (W / H) - 1))
    # pose: T_st of (t, s) = PoseNet(tgt=t, ref=s) as a matrix, float64 rigid
    img2 = np.roll(img, 5, axis=1)
    T = m.predict_pose(img, img2)
    y = torch.from_numpy(cv2.resize(img2, (W, H), interpolation=cv2.INTER_AREA).astype(np.float32).transpose(2, 0, 1)
                         / 255)[None]
    with torch.no_grad():
        T_ref = pose_vec2mat(pose(normalize_image(x), normalize_image(y)).double())[0].numpy()
    assert T.dtype == np.float64 and T.shape == (4, 4)
    assert np.allclose(T, T_ref, atol=1e-5)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    # gray image accepted (replicated)
    assert m.predict_depth(img[:, :, 0]).shape == (150, 200)
    # an image pre-processed once (as a run does for both networks) gives the same outputs, at the image's size
    a, b = m.prepare(img), m.prepare(img2)
    assert a.image_size == (200, 150)
    np.testing.assert_array_equal(m.predict_depth(a), D)
    np.testing.assert_array_equal(m.predict_pose(a, b), T)


def test_model_errors(tiny, tmp_path):
    _, _, out, _ = tiny
    with pytest.raises(ModelError, match="nope"):
        load_model(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ModelError, match="model.json"):
        load_model(tmp_path / "empty")
    bad = tmp_path / "nodepth"
    bad.mkdir()
    (bad / "model.json").write_text((out / "model.json").read_text())
    with pytest.raises(ModelError, match="depth.onnx"):
        load_model(bad)
    (bad / "depth.onnx").write_bytes((out / "depth.onnx").read_bytes())
    m = load_model(bad)  # depth-only model
    assert not m.has_pose
    with pytest.raises(ModelError, match="pose"):
        m.predict_pose(np.zeros((64, 96, 3), np.uint8), np.zeros((64, 96, 3), np.uint8))
    with pytest.raises(ModelError, match="RGB"):
        m.predict_depth(np.zeros((4, 5, 6, 7), np.uint8))
    with pytest.raises(ModelError, match="multiples of 32"):
        export_model(DepthNet(18, 0.125), None, {}, tmp_path / "x", (100, 64))


def test_export_command_from_training_checkpoint(tmp_path):
    torch.manual_seed(1)
    depth = _randomise(DepthNet(18, 0.125, 0.1, 10.0), 3)
    pose = _randomise(PoseNet(18, 0.125), 4)
    cfg = {"model": {"num_layers": 18, "width": 0.125, "min_depth": 0.1, "max_depth": 10.0},
           "data": {"width": 64, "height": 64, "kind": "sequence", "path": "x"}}
    ck = save_checkpoint(tmp_path / "last.ckpt", depth, pose, cfg, 123, {"abs_rel": 0.2})
    out = tmp_path / "models" / "m"
    assert cli_main(["export", str(ck), "--out", str(out), "--size", "96x64"]) == 0
    meta = json.loads((out / "model.json").read_text())
    assert (meta["input_width"], meta["input_height"]) == (96, 64)
    assert meta["max_depth"] == 10.0 and meta["training"]["iterations"] == 123
    assert meta["metrics"] == {"abs_rel": 0.2}
    # weights.pt reloads into identical networks
    d2, p2, _ = build_networks(load_checkpoint(out / "weights.pt"))
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        assert torch.equal(d2(x), depth(x)) and torch.equal(p2(x, x), pose(x, x))
    # default size = the training size (data.width/height of the config)
    assert model_params(cfg)["input_width"] == 64 and model_params(cfg)["input_height"] == 64
    assert cli_main(["export", str(ck), "--out", str(tmp_path / "m3"), "--size", "abc"]) == 1
    assert cli_main(["export", str(tmp_path / "missing.ckpt"), "--out", str(tmp_path / "m4")]) == 1


def test_depth_command_on_7scenes(tiny, sevenscenes_dir, tmp_path):
    _, _, out, _ = tiny
    dst = tmp_path / "pred"
    assert cli_main(["depth", str(sevenscenes_dir), "--model", str(out), "--out", str(dst), "--frames", "0:3"]) == 0
    files = sorted((dst / "depth").glob("*.png"))
    assert [f.name for f in files] == ["000000.png", "000001.png", "000002.png"]
    png = cv2.imread(str(files[1]), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (480, 640)
    img = cv2.cvtColor(cv2.imread(str(sevenscenes_dir / "frame-000001.color.png"))
                       if (sevenscenes_dir / "frame-000001.color.png").exists()
                       else cv2.imread(str(sevenscenes_dir / "frame-000001.color.jpg")), cv2.COLOR_BGR2RGB)
    D = load_model(out).predict_depth(img)
    assert np.abs(png.astype(np.float64) - np.round(D * 1000)).max() <= 1
    assert len(list((dst / "color").glob("*.png"))) == 3
    assert cli_main(["depth", str(sevenscenes_dir), "--model", str(out), "--out", str(dst / "n"),
                     "--frames", "5:6", "--format", "npy", "--no-color"]) == 0
    assert np.load(dst / "n" / "depth" / "000005.npy").shape == (480, 640)


def test_eval_depth_random_model_on_7scenes(tiny, sevenscenes_dir, tmp_path):
    _, _, out, _ = tiny
    js = tmp_path / "m.json"
    assert cli_main(["eval", "depth", "--model", str(out), "--data", str(sevenscenes_dir), "--frames", "800:805",
                     "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "log10", "a1", "a2", "a3", "n_images"):
        assert k in res
    assert res["n_images"] == 5
    assert 0 < res["abs_rel"] < 5 and 0 <= res["a1"] <= res["a2"] <= res["a3"] <= 1 and res["rmse"] > 0


class _GTTimes2:
    """Fake model: returns 2 x the sensor depth of the frame whose image it is given."""

    def __init__(self, seq):
        self.lut = {fr.image.tobytes(): fr.depth for fr in seq}

    def predict_depth(self, rgb):
        return 2.0 * self.lut[rgb.tobytes()]


def test_eval_depth_exact_with_fake_and_constant_models(sevenscenes_dir, tmp_path):
    from pseudo_rgbd.io.sequences import open_sequence

    seq = open_sequence(sevenscenes_dir, "800:805")
    fake = _GTTimes2(seq)
    r = evaluate_depth_model(None, sevenscenes_dir, "800:805", model=fake, progress=False)
    assert r["n_images"] == 5 and r["abs_rel"] < 1e-6 and r["a1"] == 1.0
    assert r["scale_mean"] == pytest.approx(0.5)
    raw = evaluate_depth_model(None, sevenscenes_dir, "800:805", model=fake, median_scaling=False, progress=False)
    assert raw["a3"] < 0.02 and 0.95 < raw["abs_rel"] <= 1.0  # pred = 2 gt (a few capped at 10 m)

    # a real ONNX model folder whose depth output is constant: median-scaled abs_rel = mean |g - med(g)| / g
    net = DepthNet(18, 0.125)
    with torch.no_grad():
        net.decoder.dispconvs[0].conv.weight.zero_()
        net.decoder.dispconvs[0].conv.bias.zero_()
    export_model(net, None, {}, tmp_path / "const", (96, 64))
    r = evaluate_depth_model(tmp_path / "const", sevenscenes_dir, "800:805", progress=False)
    expect = []
    for fr in seq:
        g = fr.depth[(fr.depth > 0.1) & (fr.depth < 10.0)].astype(np.float64)
        expect.append(np.mean(np.abs(g - np.median(g)) / g))
    assert r["abs_rel"] == pytest.approx(float(np.mean(expect)), rel=1e-4)


def test_eval_depth_calib_registers_the_ground_truth(sevenscenes_dir):
    """--calib with depth_* keys: the ground truth is the depth registered to the colour camera (the fake
    model returns exactly that, x2); without it the raw depth-camera map is the truth and differs."""
    from pseudo_rgbd.io.sequences import open_sequence
    from pseudo_rgbd.paths import CONFIGS_DIR

    calib = CONFIGS_DIR / "calib" / "7scenes-color.yaml"
    fake = _GTTimes2(open_sequence(sevenscenes_dir, "800:803", calib=calib))
    r = evaluate_depth_model(None, sevenscenes_dir, "800:803", model=fake, progress=False, calib=calib)
    assert r["n_images"] == 3 and r["abs_rel"] < 1e-6 and r["calib"] == str(calib)
    raw = evaluate_depth_model(None, sevenscenes_dir, "800:803", model=fake, progress=False)
    assert raw["abs_rel"] > 0.02


def test_any_size_model_keeps_the_camera_aspect_and_a_fixed_one_squashes(tiny, tmp_path):
    depth, pose, fixed_out, fixed_meta = tiny
    assert fixed_meta["any_size"] is False  # the default
    out = tmp_path / "any"
    assert export_model(depth, pose, {}, out, (W, H), any_size=True)["any_size"] is True
    m = load_model(out, num_threads=1)
    # a 2:1 camera runs at the 2:1 multiple-of-32 size of about 96x64's pixel count, a 3:2 one at the nominal size
    assert m.input_size_for(240, 120) == (128, 64) and m.input_size_for(960, 640) == (W, H)
    assert m.input_size_for(120, 240) == (64, 128)
    rng = np.random.default_rng(3)
    img = cv2.GaussianBlur(rng.integers(0, 256, (120, 240, 3), dtype=np.uint8), (5, 5), 0)
    x = torch.from_numpy(cv2.resize(img, (128, 64), interpolation=cv2.INTER_AREA).astype(np.float32)
                         .transpose(2, 0, 1) / 255)[None]
    with torch.no_grad():
        ref = sigmoid_to_depth(depth(normalize_image(x)), 0.1, 100.0)[0, 0].numpy()
    got = m.predict_depth(img, resize_back=False)
    assert got.shape == (64, 128) and np.allclose(got, ref, rtol=1e-4, atol=1e-5)
    assert m.predict_depth(img).shape == (120, 240) and m.aspect_mismatch(img.shape) == pytest.approx(0.0)
    assert m.predict_pose(img, np.roll(img, 3, axis=1)).shape == (4, 4)
    mf = load_model(fixed_out, num_threads=1)
    assert mf.input_size_for(240, 120) == (W, H)
    assert mf.predict_depth(img, resize_back=False).shape == (H, W)
    # model.json claiming any size over fixed graphs is refused with the fix
    bad = tmp_path / "bad"
    export_model(depth, pose, {}, bad, (W, H), verify=False)
    j = json.loads((bad / "model.json").read_text())
    j["any_size"] = True
    (bad / "model.json").write_text(json.dumps(j))
    with pytest.raises(ModelError, match="any_size"):
        load_model(bad, num_threads=1)


def test_adapt_trains_an_any_size_model_at_the_size_it_runs_the_input_at(tiny, tmp_path):
    from pseudo_rgbd.camera import Camera
    from pseudo_rgbd.camera.calib import write_plain_yaml
    from pseudo_rgbd.learning.adapt import _any_size_input

    out = tmp_path / "any"
    export_model(*tiny[:2], {}, out, (W, H), any_size=True, verify=False)
    folder = tmp_path / "wide"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"{i:06d}.png"), np.full((100, 200, 3), 40 * i, np.uint8))
    write_plain_yaml(Camera(150.0, 150.0, 99.5, 49.5, 200, 100), tmp_path / "cam.yaml")
    assert _any_size_input(out, str(folder), None, str(tmp_path / "cam.yaml")) == (128, 64)
    assert _any_size_input(tiny[2], str(folder), None, str(tmp_path / "cam.yaml")) is None  # a fixed-size model


def test_depth_unit_scale_multiplies_depth_and_translation_and_survives_a_reexport(tiny, tmp_path):
    import shutil

    from pseudo_rgbd.learning.export import export_checkpoint, set_depth_unit_scale

    _, _, out, _ = tiny
    scaled = tmp_path / "scaled"
    shutil.copytree(out, scaled)
    set_depth_unit_scale(scaled, 2.5, "test")
    rng = np.random.default_rng(3)
    a, b = (rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(2))
    m0, m1 = load_model(out), load_model(scaled)
    np.testing.assert_allclose(m1.predict_depth(a), 2.5 * m0.predict_depth(a), rtol=1e-5)
    v0, v1 = m0.predict_pose_vec(a, b), m1.predict_pose_vec(a, b)
    np.testing.assert_allclose(v1[:3], 2.5 * v0[:3], rtol=1e-9)
    np.testing.assert_array_equal(v1[3:], v0[3:])
    np.testing.assert_allclose(m1.predict_pose(a, b)[:3, 3], 2.5 * m0.predict_pose(a, b)[:3, 3], rtol=1e-9)
    # re-exporting the folder's weights.pt keeps the units
    again = tmp_path / "again"
    meta = export_checkpoint(scaled, again)
    assert meta["depth_unit_scale"] == 2.5 and load_model(again).depth_unit_scale == 2.5
    # a bad value is refused with the file and the field
    j = json.loads((scaled / "model.json").read_text())
    j["depth_unit_scale"] = -1
    (scaled / "model.json").write_text(json.dumps(j))
    with pytest.raises(ModelError, match=r"model\.json: field 'depth_unit_scale' is -1; expected a positive"):
        load_model(scaled)
