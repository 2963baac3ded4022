"""Import a JiawangBian/sc_depth_pl Lightning checkpoint (SC-Depth V1/V2/V3) into DepthNet/PoseNet.

Checkpoint layout (``ckpt["state_dict"]``):
  depth_net.encoder.encoder.{conv1,bn1,layer1..4.N.{conv1,bn1,conv2,bn2[,conv3,bn3],downsample.0,downsample.1},fc}.*
  depth_net.decoder.upconvs0.{0..4}.conv.conv.{weight,bias}    (k = 0..4 <-> decoder level i = 4..0)
  depth_net.decoder.upconvs1.{0..4}.conv.conv.{weight,bias}
  depth_net.decoder.dispconvs.{0..3}.conv.{weight,bias}         (side outputs, scale s; s = 0 full resolution)
  pose_net.encoder.encoder.*                                    (ResNet-18, 6 input channels)
  pose_net.decoder.conv_squeeze.*, pose_net.decoder.convs_pose.{0,1,2}.*
Our modules use the same names below ``depth_net.`` / ``pose_net.``, so the import is a prefix strip plus
strict checks: the torchvision ``fc`` classifier is dropped (unused by the encoder), other top-level modules
(e.g. V2's rectify_net) are ignored, and any unknown/missing key or shape mismatch raises ModelError.
sc_depth_pl's depth = 1/(10*sigmoid + 0.01), i.e. min_depth = 1/10.01, max_depth = 100; pose = 0.01 * mean,
[tx,ty,tz,rx,ry,rz], R = Rx@Ry@Rz, T_ref<-tgt -- identical to ours.  Input normalisation (x-0.45)/0.225.
"""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

import torch

from ..errors import ModelError
from .networks import DepthNet, PoseNet

SC_MIN_DEPTH = 1.0 / 10.01  # 1/(alpha + beta) with alpha = 10, beta = 0.01
SC_MAX_DEPTH = 100.0        # 1/beta
# sc_depth_pl get_training_size (H, W) per dataset_name -> our (W, H)
TRAINING_SIZES = {"kitti": (832, 256), "ddad": (640, 384), "nyu": (320, 256), "bonn": (320, 256), "tum": (320, 256)}
DEFAULT_SIZE = (832, 256)


class _Stub(dict):
    """Stand-in for classes of packages that are not installed (e.g. Lightning's AttributeDict): a dict that
    also absorbs pickled attribute state."""

    def __init__(self, *a, **k):
        super().__init__()

    def __setstate__(self, state):
        if isinstance(state, tuple) and len(state) == 2:  # (dict state, slots state)
            state = state[0]
        if isinstance(state, dict):
            self.update(state)


class _LenientUnpickler(pickle.Unpickler):
    def find_class(self, module, name):
        try:
            return super().find_class(module, name)
        except (ImportError, AttributeError):
            return type(name, (_Stub,), {})


class _LenientPickle:
    """pickle_module for torch.load that tolerates classes of missing packages."""

    Unpickler = _LenientUnpickler
    load = staticmethod(pickle.load)
    __name__ = "pickle"


def _load(path: Path) -> dict:
    if not path.is_file():
        raise ModelError(f"sc_depth_pl checkpoint {path}: file not found")
    try:
        with torch.serialization.safe_globals([argparse.Namespace]):
            return torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - fall back to a lenient full unpickle (user-provided file)
        pass
    try:
        return torch.load(path, map_location="cpu", weights_only=False, pickle_module=_LenientPickle)
    except Exception as e:  # noqa: BLE001
        raise ModelError(f"sc_depth_pl checkpoint {path}: cannot be read ({type(e).__name__}: {e})") from None


def _hparams(ckpt: dict) -> dict:
    """Flat dict of the training hyper-parameters stored by Lightning (hyper_parameters['hparams'] Namespace)."""
    hp = ckpt.get("hyper_parameters") or {}
    if hasattr(hp, "get") and hp.get("hparams") is not None:
        hp = hp.get("hparams")
    if isinstance(hp, argparse.Namespace):
        hp = vars(hp)
    elif not isinstance(hp, dict):
        hp = {k: v for k, v in getattr(hp, "__dict__", {}).items() if not k.startswith("_")}
    out = {}
    for k, v in dict(hp).items():
        if isinstance(v, (int, float, str, bool)) or v is None:
            out[str(k)] = v
    return out


def infer_resnet(sd: dict, prefix: str, where: str) -> tuple[int, float]:
    """(num_layers, width) of a ResNet encoder from its state_dict keys under prefix (e.g. 'encoder.encoder.')."""
    w = sd.get(prefix + "conv1.weight")
    if w is None:
        raise ModelError(f"{where}: missing key '{prefix}conv1.weight'")
    width = w.shape[0] / 64.0
    bottleneck = (prefix + "layer1.0.conv3.weight") in sd
    nblocks = []
    for i in range(1, 5):
        pre = f"{prefix}layer{i}."
        nblocks.append(len({k[len(pre):].split(".")[0] for k in sd if k.startswith(pre)}))
    table = {(False, (2, 2, 2, 2)): 18, (False, (3, 4, 6, 3)): 34, (True, (3, 4, 6, 3)): 50}
    n = table.get((bottleneck, tuple(nblocks)))
    if n is None:
        raise ModelError(f"{where}: unsupported ResNet (bottleneck={bottleneck}, blocks per layer {nblocks}); "
                         "expected ResNet-18, 34 or 50")
    return n, width


def _load_strict(net: torch.nn.Module, sd: dict, where: str) -> None:
    own = net.state_dict()
    unknown = sorted(set(sd) - set(own))
    missing = sorted(set(own) - set(sd))
    if unknown:
        raise ModelError(f"{where}: unknown key(s) {unknown[:5]}{' ...' if len(unknown) > 5 else ''}")
    if missing:
        raise ModelError(f"{where}: missing key(s) {missing[:5]}{' ...' if len(missing) > 5 else ''}")
    for k, v in sd.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise ModelError(f"{where}: key '{k}' has shape {tuple(v.shape)}, expected {tuple(own[k].shape)}")
    net.load_state_dict(sd, strict=True)


def split_state_dict(state_dict: dict, where: str) -> tuple[dict, dict, list[str]]:
    """(depth_net sd, pose_net sd, ignored keys) with the module prefixes stripped; fc.* dropped."""
    depth, pose, ignored = {}, {}, []
    for k, v in state_dict.items():
        if not torch.is_tensor(v):
            raise ModelError(f"{where}: state_dict entry '{k}' is not a tensor")
        if k.startswith("depth_net."):
            sub, dst = k[len("depth_net."):], depth
        elif k.startswith("pose_net."):
            sub, dst = k[len("pose_net."):], pose
        else:
            ignored.append(k)
            continue
        if sub.startswith("encoder.encoder.fc."):
            ignored.append(k)
            continue
        dst[sub] = v.detach().float() if v.is_floating_point() else v.detach()
    if not depth:
        raise ModelError(f"{where}: no 'depth_net.*' keys in state_dict (not a sc_depth_pl checkpoint?)")
    return depth, pose, ignored


def import_sc_depth_pl(path) -> tuple[DepthNet, PoseNet | None, dict]:
    """Build DepthNet/PoseNet loaded with a sc_depth_pl checkpoint; returns (depth, pose or None, info dict).

    info: {"num_layers", "width", "pose_num_layers", "hparams", "ignored_keys", "consumed_keys", "input_size"}.
    """
    path = Path(path)
    where = f"sc_depth_pl checkpoint {path}"
    ckpt = _load(path)
    sd = ckpt.get("state_dict") if isinstance(ckpt, dict) else None
    if not isinstance(sd, dict):
        raise ModelError(f"{where}: no 'state_dict' (expected a PyTorch Lightning checkpoint of sc_depth_pl)")
    dsd, psd, ignored = split_state_dict(sd, where)
    nl, width = infer_resnet(dsd, "encoder.encoder.", f"{where} depth_net")
    depth = DepthNet(nl, width, SC_MIN_DEPTH, SC_MAX_DEPTH)
    _load_strict(depth, dsd, f"{where} depth_net")
    depth.eval()
    pose, pnl = None, None
    if psd:
        pnl, pwidth = infer_resnet(psd, "encoder.encoder.", f"{where} pose_net")
        pose = PoseNet(pnl, pwidth)
        _load_strict(pose, psd, f"{where} pose_net")
        pose.eval()
    hp = _hparams(ckpt)
    ds = str(hp.get("dataset_name", "")).lower()
    info = {
        "num_layers": nl, "width": width, "pose_num_layers": pnl, "hparams": hp,
        "ignored_keys": ignored, "consumed_keys": len(dsd) + len(psd),
        "input_size": TRAINING_SIZES.get(ds, DEFAULT_SIZE),
        "epoch": ckpt.get("epoch"), "global_step": ckpt.get("global_step"),
    }
    return depth, pose, info


def export_sc_depth_pl(path, out_dir, input_size=None, *, verify: bool = True, any_size: bool = False) -> dict:
    """Import a sc_depth_pl checkpoint and export it as a model folder; returns model.json dict."""
    from .export import export_model

    depth, pose, info = import_sc_depth_pl(path)
    size = tuple(input_size) if input_size else info["input_size"]
    hp = info["hparams"]
    extra = {
        "training": {
            "source": "sc_depth_pl",
            "checkpoint": str(path),
            "model_version": hp.get("model_version"),
            "dataset_name": hp.get("dataset_name"),
            "iterations": info["global_step"],
            "epoch": info["epoch"],
            "hparams": hp,
        },
        "import": {"consumed_keys": info["consumed_keys"], "ignored_keys": info["ignored_keys"]},
    }
    return export_model(depth, pose, {}, out_dir, size, extra, verify=verify, any_size=any_size)
