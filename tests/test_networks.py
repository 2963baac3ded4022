"""DepthNet / PoseNet shapes, output ranges, width multiplier, depth conversion, sc_depth_pl naming."""

import torch

from pseudo_rgbd.learning.networks import (DepthNet, PoseNet, count_parameters, depth_coefficients,
                                           normalize_image, sigmoid_to_depth)


def test_sigmoid_to_depth_bounds_and_sc_depth_coefficients():
    s = torch.tensor([0.0, 0.5, 1.0])
    d = sigmoid_to_depth(s, 0.1, 100.0)
    assert torch.allclose(d[0], torch.tensor(100.0)) and torch.allclose(d[2], torch.tensor(0.1))
    assert 0.1 < d[1] < 100.0
    a, b = depth_coefficients(1 / 10.01, 100.0)  # sc_depth_pl: 1/(10*sig + 0.01)
    assert abs(a - 10.0) < 1e-9 and abs(b - 0.01) < 1e-12


def test_normalize_image():
    x = torch.full((1, 3, 2, 2), 0.45)
    assert torch.allclose(normalize_image(x), torch.zeros_like(x))
    assert torch.allclose(normalize_image(torch.ones(1, 3, 1, 1)), torch.full((1, 3, 1, 1), 0.55 / 0.225))


def test_depthnet_shape_range_and_width():
    torch.manual_seed(0)
    net = DepthNet(18, width=0.25).eval()
    x = normalize_image(torch.rand(2, 3, 64, 96))
    with torch.no_grad():
        s = net(x)
        d = net.depth(x)
    assert s.shape == (2, 1, 64, 96)
    assert (s > 0).all() and (s < 1).all()
    assert (d >= 0.1 - 1e-6).all() and (d <= 100.0 + 1e-4).all()
    full, half = count_parameters(DepthNet(18, 1.0)), count_parameters(DepthNet(18, 0.5))
    assert 3.5 < full / half < 4.5  # conv params scale ~ width^2
    # the standard ResNet-18 trunk (no fc) has 11,176,512 parameters
    enc = sum(p.numel() for n, p in DepthNet(18, 1.0).encoder.named_parameters())
    assert enc == 11176512


def test_resnet50_channels_and_sc_depth_pl_names():
    net = DepthNet(50, width=0.25)
    assert net.encoder.num_ch_enc == [16, 64, 128, 256, 512]
    names = set(DepthNet(18).state_dict())
    for k in ["encoder.encoder.conv1.weight", "encoder.encoder.layer2.0.downsample.0.weight",
              "encoder.encoder.layer4.1.bn2.running_var", "decoder.upconvs0.0.conv.conv.weight",
              "decoder.upconvs1.4.conv.conv.bias", "decoder.dispconvs.3.conv.weight"]:
        assert k in names, k
    # decoder step 0 works at 1/32: upconvs0[0] maps 512 -> 256; upconvs1[0] takes 256 + layer3 (256)
    d = DepthNet(18)
    assert d.decoder.upconvs0[0].conv.conv.weight.shape == (256, 512, 3, 3)
    assert d.decoder.upconvs1[0].conv.conv.weight.shape == (256, 512, 3, 3)
    assert d.decoder.upconvs1[4].conv.conv.weight.shape == (16, 16, 3, 3)  # full res: no skip


def test_posenet_output_and_direction_inputs():
    torch.manual_seed(0)
    net = PoseNet(18, width=0.25).eval()
    a, b = normalize_image(torch.rand(1, 3, 64, 64)), normalize_image(torch.rand(1, 3, 64, 64))
    with torch.no_grad():
        p_ab, p_ba = net(a, b), net(b, a)
    assert p_ab.shape == (1, 6)
    assert not torch.allclose(p_ab, p_ba)  # order of inputs matters (tgt, ref)
    assert net.encoder.encoder.conv1.weight.shape[1] == 6
    assert set(PoseNet(18).state_dict()) >= {"decoder.conv_squeeze.weight", "decoder.convs_pose.2.bias"}
    assert PoseNet(18).decoder.convs_pose[2].weight.shape == (6, 256, 1, 1)
