"""SC-Depth networks: ResNet encoder, DispNet-style depth decoder, pose decoder (torch, no torchvision).

Module and parameter names follow JiawangBian/sc_depth_pl (``encoder.encoder.layer1.0.conv1`` ...,
``decoder.upconvs0.k.conv.conv``, ``decoder.dispconvs.s.conv``, ``decoder.conv_squeeze``,
``decoder.convs_pose.k``), so that a published checkpoint of width 1.0 maps one-to-one onto these
modules (see sc_depth_pl_import.py).

Input normalisation (both networks): RGB in [0,1], then ``(x - 0.45) / 0.225`` (``normalize_image``);
the networks themselves take the normalised image.  H and W must be multiples of 32.

Depth: ``DepthNet`` outputs the sigmoid map (B,1,H,W) at full input resolution; depth in model units is
``sigmoid_to_depth(sig) = 1 / (a*sig + b)`` with ``a = 1/min_depth - 1/max_depth, b = 1/max_depth``,
bounded to [min_depth, max_depth] (paper: 0.1..100).  sc_depth_pl uses a=10, b=0.01 (i.e.
min_depth = 1/10.01, max_depth = 100).

Pose: ``PoseNet(tgt, ref)`` outputs (B,6) = [tx, ty, tz, rx, ry, rz] (already scaled by 0.01), Euler
angles in radians with R = Rx(rx) @ Ry(ry) @ Rz(rz); the 4x4 T = [R t; 0 1] = T_ref<-tgt maps 3D points
expressed in the target camera into the reference (source) camera: X_ref = R X_tgt + t.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

IMAGE_MEAN = 0.45
IMAGE_STD = 0.225

# sc_depth_pl decoder channels (index i = 0..4, i=0 is full resolution) before the width multiplier.
DECODER_CHANNELS = (16, 32, 64, 128, 256)
RESNET_BLOCKS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3), 50: (3, 4, 6, 3)}


def normalize_image(img01: torch.Tensor) -> torch.Tensor:
    """RGB in [0,1] (B,3,H,W) -> network input ``(img - 0.45) / 0.225``."""
    return (img01 - IMAGE_MEAN) / IMAGE_STD


def depth_coefficients(min_depth: float = 0.1, max_depth: float = 100.0) -> tuple[float, float]:
    """(a, b) of depth = 1/(a*sigmoid + b) so that depth spans [min_depth, max_depth]."""
    if not (0 < min_depth < max_depth):
        raise ValueError(f"need 0 < min_depth < max_depth, got {min_depth}, {max_depth}")
    b = 1.0 / max_depth
    a = 1.0 / min_depth - b
    return a, b


def sigmoid_to_depth(sig: torch.Tensor, min_depth: float = 0.1, max_depth: float = 100.0) -> torch.Tensor:
    """Sigmoid output in [0,1] -> depth = 1/(a*sig + b) in [min_depth, max_depth] (model units)."""
    a, b = depth_coefficients(min_depth, max_depth)
    return 1.0 / (a * sig + b)


def _ch(c: int, width: float) -> int:
    """Channel count scaled by the width multiplier (at least 4)."""
    return max(4, int(round(c * width)))


# ----------------------------------------------------------------------------- ResNet (torchvision names)
class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 3, stride, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.relu = nn.ReLU(inplace=True)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, 1, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.bn2(self.conv2(out))
        return self.relu(out + identity)


class Bottleneck(nn.Module):
    expansion = 4

    def __init__(self, inplanes: int, planes: int, stride: int = 1, downsample: nn.Module | None = None):
        super().__init__()
        self.conv1 = nn.Conv2d(inplanes, planes, 1, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)  # stride on the 3x3 (torchvision v1.5)
        self.bn2 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, planes * 4, 1, bias=False)
        self.bn3 = nn.BatchNorm2d(planes * 4)
        self.relu = nn.ReLU(inplace=True)
        self.downsample = downsample

    def forward(self, x):
        identity = x if self.downsample is None else self.downsample(x)
        out = self.relu(self.bn1(self.conv1(x)))
        out = self.relu(self.bn2(self.conv2(out)))
        out = self.bn3(self.conv3(out))
        return self.relu(out + identity)


class ResNet(nn.Module):
    """torchvision-layout ResNet trunk (conv1, bn1, maxpool, layer1..4; no fc) with a width multiplier."""

    def __init__(self, num_layers: int = 18, width: float = 1.0, in_channels: int = 3):
        super().__init__()
        if num_layers not in RESNET_BLOCKS:
            raise ValueError(f"num_layers must be one of {sorted(RESNET_BLOCKS)}, got {num_layers}")
        block = Bottleneck if num_layers >= 50 else BasicBlock
        base = [_ch(c, width) for c in (64, 128, 256, 512)]
        self.inplanes = base[0]
        self.conv1 = nn.Conv2d(in_channels, base[0], 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(base[0])
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(3, 2, 1)
        blocks = RESNET_BLOCKS[num_layers]
        self.layer1 = self._make_layer(block, base[0], blocks[0], 1)
        self.layer2 = self._make_layer(block, base[1], blocks[1], 2)
        self.layer3 = self._make_layer(block, base[2], blocks[2], 2)
        self.layer4 = self._make_layer(block, base[3], blocks[3], 2)
        self.num_ch_enc = [base[0]] + [c * block.expansion for c in base]
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)

    def _make_layer(self, block, planes: int, n: int, stride: int) -> nn.Sequential:
        downsample = None
        if stride != 1 or self.inplanes != planes * block.expansion:
            downsample = nn.Sequential(
                nn.Conv2d(self.inplanes, planes * block.expansion, 1, stride, bias=False),
                nn.BatchNorm2d(planes * block.expansion),
            )
        layers = [block(self.inplanes, planes, stride, downsample)]
        self.inplanes = planes * block.expansion
        layers += [block(self.inplanes, planes) for _ in range(1, n)]
        return nn.Sequential(*layers)


class ResnetEncoder(nn.Module):
    """Returns the 5 feature maps [conv1 (1/2), layer1 (1/4), layer2 (1/8), layer3 (1/16), layer4 (1/32)]."""

    def __init__(self, num_layers: int = 18, width: float = 1.0, num_input_images: int = 1):
        super().__init__()
        self.encoder = ResNet(num_layers, width, 3 * num_input_images)
        self.num_ch_enc = list(self.encoder.num_ch_enc)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        e = self.encoder
        f0 = e.relu(e.bn1(e.conv1(x)))
        f1 = e.layer1(e.maxpool(f0))
        f2 = e.layer2(f1)
        f3 = e.layer3(f2)
        f4 = e.layer4(f3)
        return [f0, f1, f2, f3, f4]


# ----------------------------------------------------------------------------- depth decoder
class Conv3x3(nn.Module):
    """Reflection pad 1 + 3x3 conv."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.pad = nn.ReflectionPad2d(1)
        self.conv = nn.Conv2d(int(in_channels), int(out_channels), 3)

    def forward(self, x):
        return self.conv(self.pad(x))


class ConvBlock(nn.Module):
    """Conv3x3 followed by ELU."""

    def __init__(self, in_channels: int, out_channels: int):
        super().__init__()
        self.conv = Conv3x3(in_channels, out_channels)
        self.nonlin = nn.ELU(inplace=True)

    def forward(self, x):
        return self.nonlin(self.conv(x))


def upsample2x(x: torch.Tensor) -> torch.Tensor:
    """Bilinear x2 upsampling (align_corners=False, as sc_depth_pl)."""
    return F.interpolate(x, scale_factor=2.0, mode="bilinear", align_corners=False)


class DepthDecoder(nn.Module):
    """DispNet/monodepth2-style decoder as in sc_depth_pl.

    For step k = 0..4 (i = 4-k, from 1/32 to full resolution): x = upconvs0[k](x); x = upsample2x(x);
    concat the encoder skip features[i-1] when i > 0; x = upconvs1[k](x).  dispconvs[s] (s = 0..3) is the
    side output at scale i = s; only dispconvs[0] (full resolution) is evaluated (the others exist so
    that checkpoints with 4 side outputs load).
    """

    def __init__(self, num_ch_enc: list[int], width: float = 1.0, scales: tuple[int, ...] = (0, 1, 2, 3)):
        super().__init__()
        self.num_ch_enc = list(num_ch_enc)
        self.num_ch_dec = [_ch(c, width) for c in DECODER_CHANNELS]
        up0, up1 = [], []
        for i in range(4, -1, -1):
            cin = self.num_ch_enc[-1] if i == 4 else self.num_ch_dec[i + 1]
            up0.append(ConvBlock(cin, self.num_ch_dec[i]))
            cin = self.num_ch_dec[i] + (self.num_ch_enc[i - 1] if i > 0 else 0)
            up1.append(ConvBlock(cin, self.num_ch_dec[i]))
        self.upconvs0 = nn.ModuleList(up0)
        self.upconvs1 = nn.ModuleList(up1)
        self.dispconvs = nn.ModuleList([Conv3x3(self.num_ch_dec[s], 1) for s in scales])

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        """Full-resolution sigmoid map (B,1,H,W)."""
        x = features[-1]
        for k, i in enumerate(range(4, -1, -1)):
            x = upsample2x(self.upconvs0[k](x))
            if i > 0:
                x = torch.cat([x, features[i - 1]], 1)
            x = self.upconvs1[k](x)
        return torch.sigmoid(self.dispconvs[0](x))


class DepthNet(nn.Module):
    """Single-image depth network: normalised image (B,3,H,W) -> sigmoid (B,1,H,W).

    Convert with ``sigmoid_to_depth`` (or ``self.depth(x)`` using this net's min/max depth).
    """

    def __init__(self, num_layers: int = 18, width: float = 1.0, min_depth: float = 0.1, max_depth: float = 100.0):
        super().__init__()
        self.num_layers, self.width = num_layers, width
        self.min_depth, self.max_depth = float(min_depth), float(max_depth)
        self.encoder = ResnetEncoder(num_layers, width, 1)
        self.decoder = DepthDecoder(self.encoder.num_ch_enc, width)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(x))

    def depth(self, x: torch.Tensor) -> torch.Tensor:
        """Normalised image -> depth (B,1,H,W) in [min_depth, max_depth]."""
        return sigmoid_to_depth(self(x), self.min_depth, self.max_depth)


# ----------------------------------------------------------------------------- pose
class PoseDecoder(nn.Module):
    """conv_squeeze 1x1 (C->256w) + ReLU, 3x3 256w + ReLU, 3x3 256w + ReLU, 1x1 -> 6; spatial mean; x0.01."""

    def __init__(self, num_ch_enc: list[int], width: float = 1.0):
        super().__init__()
        c = _ch(256, width)
        self.conv_squeeze = nn.Conv2d(num_ch_enc[-1], c, 1)
        self.convs_pose = nn.ModuleList([nn.Conv2d(c, c, 3, 1, 1), nn.Conv2d(c, c, 3, 1, 1), nn.Conv2d(c, 6, 1)])
        self.relu = nn.ReLU()

    def forward(self, features: list[torch.Tensor]) -> torch.Tensor:
        out = self.relu(self.conv_squeeze(features[-1]))
        out = self.relu(self.convs_pose[0](out))
        out = self.relu(self.convs_pose[1](out))
        out = self.convs_pose[2](out)
        return 0.01 * out.mean(3).mean(2).view(-1, 6)


class PoseNet(nn.Module):
    """Two normalised images -> (B,6) [tx,ty,tz,rx,ry,rz] = T_ref<-tgt (target-camera points into ref camera)."""

    def __init__(self, num_layers: int = 18, width: float = 1.0):
        super().__init__()
        self.num_layers, self.width = num_layers, width
        self.encoder = ResnetEncoder(num_layers, width, 2)
        self.decoder = PoseDecoder(self.encoder.num_ch_enc, width)

    def forward(self, tgt: torch.Tensor, ref: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.encoder(torch.cat([tgt, ref], 1)))


def count_parameters(module: nn.Module) -> int:
    """Number of trainable parameters."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)
