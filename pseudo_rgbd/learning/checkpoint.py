"""Training checkpoint format shared by `train` (writer) and `export` (reader).

A checkpoint is ``torch.save`` of a dict:
    depth_net  state_dict of networks.DepthNet
    pose_net   state_dict of networks.PoseNet
    config     plain nested dict (TrainConfig.to_dict()); model section {num_layers, width, min_depth, max_depth},
               training size in data {width, height} (or model {input_width, input_height})
    iteration  int, optimiser iterations done
    metrics    optional dict of the latest validation metrics
    (any other keys, e.g. optimizer/scheduler/rng state, are kept and ignored by export)
"""

from __future__ import annotations

from pathlib import Path

import torch

from ..errors import ModelError
from .networks import DepthNet, PoseNet

REQUIRED_KEYS = ("depth_net", "pose_net", "config", "iteration")


def save_checkpoint(path: str | Path, depth_net, pose_net, config: dict, iteration: int,
                    metrics: dict | None = None, **extra) -> Path:
    """Write a checkpoint atomically (tmp file + rename); returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ckpt = {"depth_net": depth_net.state_dict(), "pose_net": pose_net.state_dict(), "config": dict(config),
            "iteration": int(iteration), "metrics": dict(metrics or {})}
    ckpt.update(extra)
    return save_checkpoint_dict(path, ckpt)


def save_checkpoint_dict(path: str | Path, ckpt: dict) -> Path:
    """Write a checkpoint dict atomically (tmp file + rename); returns the path."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(ckpt, tmp)
    tmp.replace(path)
    return path


def load_checkpoint(path: str | Path) -> dict:
    """Read a checkpoint dict (CPU tensors); ModelError if missing, unreadable or lacking a required key."""
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"checkpoint {path}: file not found")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise ModelError(f"checkpoint {path}: cannot be read ({type(e).__name__}: {e})") from None
    if not isinstance(ckpt, dict):
        raise ModelError(f"checkpoint {path}: expected a dict, got {type(ckpt).__name__}")
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        hint = " (a sc_depth_pl Lightning checkpoint? use --from-sc-depth-pl)" if "state_dict" in ckpt else ""
        raise ModelError(f"checkpoint {path}: missing key(s) {missing}{hint}")
    return ckpt


def model_params(config: dict) -> dict:
    """{num_layers, width, min_depth, max_depth, input_width, input_height} from a checkpoint config dict."""
    m = dict(config.get("model", {}) or {})
    d = dict(config.get("data", {}) or {})
    return {
        "num_layers": int(m.get("num_layers", 18)),
        "width": float(m.get("width", 1.0)),
        "min_depth": float(m.get("min_depth", 0.1)),
        "max_depth": float(m.get("max_depth", 100.0)),
        "input_width": int(m.get("input_width", d.get("width", 256))),
        "input_height": int(m.get("input_height", d.get("height", 192))),
    }


def build_networks(ckpt: dict, source: str = "checkpoint") -> tuple[DepthNet, PoseNet, dict]:
    """Instantiate DepthNet/PoseNet from ckpt['config'] and load the weights strictly (eval mode).

    An optional ckpt['architecture'] = {"pose": {"num_layers", "width"}} overrides the pose net size (model
    folders imported from sc_depth_pl have a ResNet-50 depth net with a ResNet-18 pose net).
    """
    p = model_params(ckpt["config"])
    depth = DepthNet(p["num_layers"], p["width"], p["min_depth"], p["max_depth"])
    arch_pose = (ckpt.get("architecture") or {}).get("pose") or {}
    pose = PoseNet(int(arch_pose.get("num_layers", p["num_layers"])), float(arch_pose.get("width", p["width"])))
    for name, net in (("depth_net", depth), ("pose_net", pose)):
        try:
            net.load_state_dict(ckpt[name], strict=True)
        except RuntimeError as e:
            first = str(e).splitlines()[0:2]
            raise ModelError(f"{source}: '{name}' does not match model {p} ({' '.join(first)})") from None
    depth.eval()
    pose.eval()
    return depth, pose, p
