"""Export trained DepthNet/PoseNet to a model folder: depth.onnx, pose.onnx, model.json.

Graphs (opset 17, dynamic batch; H x W fixed at the model input size, or any multiple of 32 when exported with
any_size, model.json "any_size": true):
  depth.onnx  input  "image" float32 (B,3,H,W) RGB in [0,1]   (normalisation (x-0.45)/0.225 is inside the graph)
              output "depth" float32 (B,1,H,W) in model units = 1/(a*sigmoid + b), within [min_depth, max_depth]
  pose.onnx   inputs "tgt", "ref" float32 (B,3,H,W) RGB in [0,1]
              outputs "pose" (B,6) [tx,ty,tz,rx,ry,rz] (R = Rx@Ry@Rz, radians) and "T" (B,4,4) = T_ref<-tgt,
              which maps points of the target camera into the reference camera.
model.json   input_width, input_height (the training size; an any-size model runs each camera at the multiple-of-32
             size of about that many pixels that keeps the camera's aspect ratio: OnnxModel.input_size_for), any_size, normalisation, min_depth, max_depth, pose_convention, architecture,
             training {...}, metrics {...}, export {opset, max_abs_diff_depth, max_abs_diff_pose, ...}; optional
             depth_unit_scale (default 1): OnnxModel multiplies the depth and the pose translation by it, so that a
             model `adapt` fine-tuned keeps the depth units of the model it started from (set_depth_unit_scale).
weights.pt   the torch weights as a training checkpoint (checkpoint.py format + "architecture"), so that a
             model folder can be fine-tuned (`train --init models/NAME`, `adapt`).
"""

from __future__ import annotations

import datetime as _dt
import json
import warnings
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from ..errors import ModelError
from .geometry import pose_vec2mat
from .onnx_model import MODEL_FORMAT_VERSION
from .networks import IMAGE_MEAN, IMAGE_STD, DepthNet, PoseNet, normalize_image, sigmoid_to_depth

OPSET = 17
POSE_CONVENTION = (
    "pose.onnx(tgt, ref) -> pose [tx,ty,tz,rx,ry,rz] (radians, R = Rx@Ry@Rz) and T 4x4 = T_ref<-tgt: "
    "X_ref = R X_tgt + t maps points of the target camera into the reference camera. "
    "OnnxModel.predict_pose(rgb_t, rgb_s) = T_st, so T_w_t = T_w_s @ T_st."
)
MODEL_FORMAT = "pseudo-rgbd-model"


class DepthGraph(nn.Module):
    """[0,1] RGB -> depth (model units): normalisation and sigmoid_to_depth baked in."""

    def __init__(self, net: DepthNet, min_depth: float, max_depth: float):
        super().__init__()
        self.net, self.min_depth, self.max_depth = net, float(min_depth), float(max_depth)

    def forward(self, image):
        return sigmoid_to_depth(self.net(normalize_image(image)), self.min_depth, self.max_depth)


class PoseGraph(nn.Module):
    """Two [0,1] RGB images -> (pose vector (B,6), T_ref<-tgt (B,4,4))."""

    def __init__(self, net: PoseNet):
        super().__init__()
        self.net = net

    def forward(self, tgt, ref):
        vec = self.net(normalize_image(tgt), normalize_image(ref))
        return vec, pose_vec2mat(vec)


def _fix_output_shapes(path: Path, output_shapes: dict) -> None:
    """Replace the exporter's (sometimes inconsistent) symbolic output shapes by the known ones; drop value_info."""
    import onnx

    m = onnx.load(str(path))
    for o in m.graph.output:
        if o.name in output_shapes:
            dims = o.type.tensor_type.shape.dim
            del dims[:]
            for d in output_shapes[o.name]:
                dims.add().__setattr__("dim_param" if isinstance(d, str) else "dim_value", d)
    del m.graph.value_info[:]
    onnx.checker.check_model(m)
    onnx.save(m, str(path))


def _onnx_export(module: nn.Module, args: tuple, path: Path, input_names, output_names,
                 output_shapes: dict | None = None, any_size: bool = False) -> None:
    """torch.onnx.export with the TorchScript exporter (stable for these convnets), falling back to dynamo.

    (torch 2.13: the dynamo exporter only implements opset >= 18 and fails converting ReflectionPad's Pad
    down to 17, so the TorchScript exporter, dynamo=False, is used first.)
    """
    dyn = {n: ({0: "batch", 2: "height", 3: "width"} if any_size else {0: "batch"}) for n in input_names}
    errors = []
    for dynamo in (False, True):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                kw = dict(input_names=list(input_names), output_names=list(output_names), opset_version=OPSET,
                          dynamo=dynamo)
                if dynamo:
                    kw.update(external_data=False, dynamic_shapes=None)
                else:
                    kw.update(dynamic_axes=dyn, do_constant_folding=True)
                torch.onnx.export(module, args, str(path), **kw)
            if output_shapes:
                _fix_output_shapes(path, output_shapes)
            return
        except Exception as e:  # noqa: BLE001 - try the other exporter, report both
            errors.append(f"dynamo={dynamo}: {type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
    raise ModelError(f"ONNX export of {path.name} failed ({'; '.join(errors)})")


def _ort_session(path: Path):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 2
    so.log_severity_level = 3
    return ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])


def export_model(depth_net: DepthNet, pose_net: PoseNet | None, cfg_dict: dict | None, out_dir, input_size,
                 extra_meta: dict | None = None, *, verify: bool = True, tol: float = 1e-4,
                 write_weights: bool = True, any_size: bool = False) -> dict:
    """Write depth.onnx, pose.onnx (if pose_net) and model.json into out_dir; returns the model.json dict.

    input_size (w, h): the network input (multiples of 32): fixed, or with any_size the nominal size of graphs
    whose height and width are free (multiples of 32; verified at a second size too).  cfg_dict: training config dict (stored under
    "training"); extra_meta: merged into model.json (e.g. {"metrics": {...}, "training": {"iterations": N}}).
    With verify, onnxruntime outputs are compared with torch on a random image; a difference above tol raises
    ModelError.
    """
    w, h = int(input_size[0]), int(input_size[1])
    if w <= 0 or h <= 0 or w % 32 or h % 32:
        raise ModelError(f"export --size {w}x{h}: expected width and height that are positive multiples of 32")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    depth_net = depth_net.eval().cpu()
    min_d, max_d = float(depth_net.min_depth), float(depth_net.max_depth)

    g = torch.Generator().manual_seed(0)
    img = torch.rand(1, 3, h, w, generator=g)
    img2 = torch.rand(1, 3, h, w, generator=g)
    dgraph = DepthGraph(depth_net, min_d, max_d).eval()
    hw = ["height", "width"] if any_size else [h, w]
    _onnx_export(dgraph, (img,), out / "depth.onnx", ["image"], ["depth"], {"depth": ["batch", 1, *hw]}, any_size)
    diffs = {}
    # check inputs (target, reference): an any-size graph is checked at a second, other-aspect size as well
    checks = [(img, img2)] + ([(torch.rand(1, 3, h + 32, w + 64, generator=g),
                                torch.rand(1, 3, h + 32, w + 64, generator=g))] if any_size else [])
    if verify:
        sess = _ort_session(out / "depth.onnx")
        diffs["max_abs_diff_depth"] = 0.0
        for x, _ in checks:
            with torch.no_grad():
                ref = dgraph(x).numpy()
            got = sess.run(["depth"], {"image": x.numpy()})[0]
            diffs["max_abs_diff_depth"] = max(diffs["max_abs_diff_depth"], _rel_check(got, ref, tol, "depth.onnx"))

    if pose_net is not None:
        pose_net = pose_net.eval().cpu()
        pgraph = PoseGraph(pose_net).eval()
        _onnx_export(pgraph, (img, img2), out / "pose.onnx", ["tgt", "ref"], ["pose", "T"],
                     {"pose": ["batch", 6], "T": ["batch", 4, 4]}, any_size)
        if verify:
            sess = _ort_session(out / "pose.onnx")
            diffs["max_abs_diff_pose"] = 0.0
            for a, b in checks:
                with torch.no_grad():
                    rv, rT = (t.numpy() for t in pgraph(a, b))
                gv, gT = sess.run(["pose", "T"], {"tgt": a.numpy(), "ref": b.numpy()})
                diffs["max_abs_diff_pose"] = max(diffs["max_abs_diff_pose"], _rel_check(gv, rv, tol, "pose.onnx"),
                                                 _rel_check(gT, rT, tol, "pose.onnx"))
    elif (out / "pose.onnx").exists():
        (out / "pose.onnx").unlink()

    cfg_dict = dict(cfg_dict or {})
    meta = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "input_width": w,
        "input_height": h,
        "any_size": bool(any_size),
        "input": "RGB float32 NCHW in [0,1]; normalisation is inside the graphs" + (
            "; any height and width that are multiples of 32" if any_size else ""),
        "normalisation": {"mean": IMAGE_MEAN, "std": IMAGE_STD},
        "min_depth": min_d,
        "max_depth": max_d,
        "depth_output": "depth (model units) = 1/(a*sigmoid + b), a = 1/min_depth - 1/max_depth, b = 1/max_depth",
        "pose_convention": POSE_CONVENTION,
        "architecture": {
            "depth": {"num_layers": depth_net.num_layers, "width": depth_net.width},
            "pose": None if pose_net is None else {"num_layers": pose_net.num_layers, "width": pose_net.width},
        },
        "files": {"depth": "depth.onnx", "pose": None if pose_net is None else "pose.onnx"},
        "training": {"config": cfg_dict} if cfg_dict else {},
        "metrics": {},
        "export": {"opset": OPSET, "torch": torch.__version__, "tolerance": tol,
                   "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"), **diffs},
    }
    for k, v in (extra_meta or {}).items():
        if isinstance(v, dict) and isinstance(meta.get(k), dict):
            meta[k] = {**meta[k], **v}
        else:
            meta[k] = v
    if write_weights:
        _write_weights(out / "weights.pt", depth_net, pose_net, cfg_dict, meta)
        meta["files"]["weights"] = "weights.pt"
    (out / "model.json").write_text(json.dumps(meta, indent=2, default=_json_default) + "\n")
    return meta


def _write_weights(path: Path, depth_net: DepthNet, pose_net: PoseNet | None, cfg_dict: dict, meta: dict) -> None:
    """weights.pt: a checkpoint (checkpoint.py format) of the exported nets, for fine-tuning (`adapt`, --init)."""
    from .checkpoint import save_checkpoint

    cfg = json.loads(json.dumps(cfg_dict, default=_json_default)) if cfg_dict else {}
    model = dict(cfg.get("model") or {})
    model.update(num_layers=depth_net.num_layers, width=depth_net.width, min_depth=float(depth_net.min_depth),
                 max_depth=float(depth_net.max_depth))
    cfg["model"] = model
    iters = (meta.get("training") or {}).get("iterations") or 0
    pose = pose_net if pose_net is not None else PoseNet(depth_net.num_layers if depth_net.num_layers != 50 else 18,
                                                         depth_net.width)
    arch = {"depth": dict(meta["architecture"]["depth"]), "pose": {"num_layers": pose.num_layers, "width": pose.width}}
    extra = {"depth_unit_scale": float(meta["depth_unit_scale"])} if "depth_unit_scale" in meta else {}
    save_checkpoint(path, depth_net, pose, cfg, int(iters), meta.get("metrics") or {},
                    architecture=arch, pose_is_trained=pose_net is not None, **extra)


def set_depth_unit_scale(model_dir, scale: float, note: str) -> dict:
    """Record in a model folder that its depth and pose translation are multiplied by ``scale`` (model.json
    "depth_unit_scale" and "depth_unit_note", weights.pt "depth_unit_scale", so a re-export keeps it), both written
    atomically; returns the new model.json dict."""
    from ..io.trajectory import write_atomic
    from .checkpoint import load_checkpoint, save_checkpoint_dict

    out = Path(model_dir)
    meta = json.loads((out / "model.json").read_text())
    meta["depth_unit_scale"] = float(scale)
    meta["depth_unit_note"] = note
    if (out / "weights.pt").is_file():
        ck = load_checkpoint(out / "weights.pt")
        ck["depth_unit_scale"] = float(scale)
        save_checkpoint_dict(out / "weights.pt", ck)
    write_atomic(out / "model.json", json.dumps(meta, indent=2, default=_json_default) + "\n")
    return meta


def _rel_check(got: np.ndarray, ref: np.ndarray, tol: float, name: str) -> float:
    """Max abs difference, relative to max(1, |ref|) per element; ModelError if above tol."""
    d = float(np.max(np.abs(got - ref) / np.maximum(1.0, np.abs(ref))))
    if not np.isfinite(d) or d > tol:
        raise ModelError(f"{name}: onnxruntime output differs from torch by {d:.3g} (tolerance {tol})")
    return d


def _json_default(o):
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.ndarray,)):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def export_checkpoint(ckpt_path, out_dir, input_size=None, *, verify: bool = True, any_size: bool = False) -> dict:
    """Export a training checkpoint (see checkpoint.py), or a model folder's weights.pt, to a model folder.

    input_size defaults to the training size.  The pose net size comes from ckpt["architecture"] when present.
    """
    from .checkpoint import build_networks, load_checkpoint

    if Path(ckpt_path).is_dir():  # a model folder: re-export its weights.pt (e.g. at another --size)
        ckpt_path = Path(ckpt_path) / "weights.pt"
    ckpt = load_checkpoint(ckpt_path)
    depth, pose, p = build_networks(ckpt, source=f"checkpoint {ckpt_path}")
    size = input_size or (p["input_width"], p["input_height"])
    cfg = ckpt.get("config", {}) or {}
    data = cfg.get("data", {}) if isinstance(cfg, dict) else {}
    lineage = ckpt.get("init") or {}
    extra = {
        "training": {
            "iterations": int(ckpt.get("iteration", 0)),
            "init": lineage or None,  # {"from", "iterations", "elapsed_s"} of the --init weights, if any
            "total_iterations": int(ckpt.get("iteration", 0)) + int(lineage.get("iterations", 0)),
            "data": {k: data.get(k) for k in ("kind", "path", "frames", "width", "height") if k in data},
            "checkpoint": str(ckpt_path),
            "source": "pseudo-rgbd train",
        },
        "metrics": dict(ckpt.get("metrics") or {}),
    }
    if "depth_unit_scale" in ckpt:  # re-exporting an adapted model keeps its units
        extra["depth_unit_scale"] = float(ckpt["depth_unit_scale"])
    return export_model(depth, pose, cfg, out_dir, size, extra, verify=verify, any_size=any_size)
