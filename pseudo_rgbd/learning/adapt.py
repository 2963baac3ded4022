"""Self-supervised fine-tuning on the user's own video (thesis: 7-Scenes fine-tuning), then export.

The training setup (network, input size, loss, augmentation) is taken from the --init model's stored training
config; only the data, the time budget and the output change. Interrupted runs resume from WORK_DIR/last.ckpt.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path

from ..errors import ConfigError, ModelError, SequenceError
from .config import TrainConfig
from .export import set_depth_unit_scale
from .train import TrainResult, export_trained, load_init_weights, train


def init_config(init: str | Path) -> TrainConfig:
    """The training config stored with the --init weights (weights.pt / checkpoint), else built from model.json."""
    _, _, cfg = load_init_weights(init)
    if cfg:
        return TrainConfig.from_dict(cfg, source=f"--init {init}")
    mj = Path(init) / "model.json"
    if not mj.is_file():
        raise ModelError(f"--init {init}: no training config in the weights and no model.json")
    meta = json.loads(mj.read_text())
    arch = (meta.get("architecture") or {}).get("depth") or {}
    c = TrainConfig()
    c.model.num_layers = int(arch.get("num_layers", c.model.num_layers))
    c.model.width = float(arch.get("width", c.model.width))
    c.model.min_depth = float(meta.get("min_depth", c.model.min_depth))
    c.model.max_depth = float(meta.get("max_depth", c.model.max_depth))
    c.data.width, c.data.height = int(meta["input_width"]), int(meta["input_height"])
    return c


def _any_size_input(init: str | Path, input_path: str, frames: str | None, calib: str | None):
    """(w, h) the any-size --init model runs the input's frames at (OnnxModel.input_size_for), else None."""
    mj = Path(init) / "model.json"
    if not mj.is_file():
        return None
    meta = json.loads(mj.read_text())
    if not meta.get("any_size"):
        return None
    from ..io.sequences import open_sequence
    from .onnx_model import fit_input_size

    cam = open_sequence(input_path, frames, calib).camera
    if cam is None:
        return None  # the data step names the missing calibration
    return fit_input_size((int(meta["input_width"]), int(meta["input_height"])), cam.width, cam.height)


SPARSE_WEIGHT = 1.0  # weight of the sparse SLAM-depth loss beside the photometric one (train.depth_sup_weight)
SPARSE_LAMBDA = 1.0  # its scale invariance (1: each image's scale is free; the SLAM map's units are not metres)


def default_work_dir(out: str | Path) -> Path:
    """adapt's checkpoint folder for the model folder ``out`` when --work-dir is not given."""
    return Path("runs") / f"adapt-{Path(out).name}"


EXPORT_RESERVE_S = 20.0  # of adapt's budget, kept for the ONNX export and its check (measured 5-15 s here)


def adapt(input_path: str, init: str, out: str, minutes: float, calib: str | None = None, frames: str | None = None,
          skip: int | None = None, lr: float | None = None, work_dir: str | None = None, device: str | None = None,
          overrides=(), sparse_depth: str | Path | None = None) -> tuple[TrainResult, dict]:
    """Fine-tune ``init`` on ``input_path`` and export to ``out``; (result, model.json). Reading the frames counts
    toward ``minutes``: training stops EXPORT_RESERVE_S before the budget's end (after at least one iteration),
    and never trains longer than ``minutes`` summed over resumes. sparse_depth: an .npz of sparse depth targets
    from a SLAM pass over the input (sparse_depth.py), learnt beside the photometric loss with the scale-free
    log loss (weight SPARSE_WEIGHT)."""
    if not (minutes > 0 and math.isfinite(minutes)):  # the budget is the only stop (max_iterations is unbounded)
        raise ConfigError(f"adapt --minutes {minutes}: expected a time budget above 0 minutes")
    deadline = time.monotonic() + max(0.0, minutes * 60.0 - EXPORT_RESERVE_S)
    base = init_config(init)
    work = work_dir or str(default_work_dir(out))
    ov = ["data.kind=sequence", f"data.path={input_path}", f"data.calib={calib or 'none'}",
          f"data.frames={frames or 'none'}", "data.val_path=none", "data.val_frames=none",
          f"train.max_minutes={minutes}", "train.max_iterations=100000000", f"train.out_dir={work}",
          f"train.init={init}", "train.val_every=0", "train.ckpt_every=100", "train.preview_every=0",
          "train.pose_source=net"]  # no labels on the user's video: self-supervised, whatever the init used
    if skip is not None:
        ov.append(f"data.skip={skip}")
    if sparse_depth:  # the map's multi-view depths teach shape; the scale stays the photometric loss's
        ov += [f"data.sparse_depth={sparse_depth}", f"train.depth_sup_weight={SPARSE_WEIGHT}",
               f"train.depth_sup_lambda={SPARSE_LAMBDA}"]
    size = _any_size_input(init, input_path, frames, calib)
    if size is not None:  # an any-size model adapts at the size it will run the input at (its aspect ratio)
        ov += [f"data.width={size[0]}", f"data.height={size[1]}"]
    ov.append(f"optim.lr={lr if lr is not None else 1e-4}")
    cfg = base.with_overrides(ov + list(overrides))
    res = train(cfg, resume="auto", device=device, init=init, deadline=deadline)
    meta = export_trained(res.checkpoint, out)
    scale = depth_unit_scale(init, out, input_path, frames, calib)
    if scale is not None and abs(math.log(scale)) > UNIT_TOLERANCE:
        meta = set_depth_unit_scale(out, scale, f"depth and pose translation x {scale:.4g}: the units of --init "
                                    f"{init} on this input (median over {UNIT_FRAMES} frames)")
    return res, meta


UNIT_FRAMES = 24  # frames of the input on which adapt compares the adapted model's depth with its init's
# |log| of the unit factor below which the adapted model's units are left as they are. The self-supervised losses
# leave the depth's scale free, so fine-tuning moves it (7-Scenes, 10 minutes: depth x 1.5); the SLAM's depth
# thresholds (bf, th_depth) act in model units, so the adapted model is brought back to its init's units. 7-Scenes
# 0-999, two adapted models, 2 runs each: ATE 0.033 / 0.035 and 0.038 / 0.037 m in the init's units against 0.049 /
# 0.053 / 0.059 m (the first) in their own (docs/RESULTS.md)
UNIT_TOLERANCE = 0.01


def depth_unit_scale(init: str | Path, model_dir: str | Path, input_path: str, frames: str | None = None,
                     calib: str | None = None, n: int = UNIT_FRAMES) -> float | None:
    """The factor that brings the depth of the model in model_dir to the units of ``init``: the median over n frames
    of the input (evenly spaced) of median(init depth) / median(model depth). None when init has no ONNX graph
    (a bare checkpoint) or no frame could be read."""
    import numpy as np

    from ..io.sequences import open_sequence
    from .onnx_model import load_model

    if not (Path(init) / "depth.onnx").is_file():
        return None
    ref, new = load_model(init, num_threads=2), load_model(model_dir, num_threads=2)
    seq = open_sequence(input_path, frames, calib)
    ratios = []
    for i in np.unique(np.linspace(0, len(seq) - 1, n).round().astype(int)).tolist():
        try:
            img = seq[i].image
        except SequenceError:
            continue
        a, b = ref.predict_depth(img), new.predict_depth(img)
        if np.median(b) > 0:
            ratios.append(float(np.median(a) / np.median(b)))
    return float(np.median(ratios)) if ratios else None


ADAPT_RECORD = "adapt.json"  # written into an adapted model folder: what it was adapted on, for reuse


def _stamp(path: str | Path) -> list | None:
    """(size, mtime_ns) of a file, or of a folder's newest entry: changes when the file is re-recorded or retrained."""
    p = Path(path)
    try:
        if p.is_dir():
            st = [q.stat() for q in p.iterdir()]
            return [len(st), max((x.st_mtime_ns for x in st), default=0)]
        st = p.stat()
        return [st.st_size, st.st_mtime_ns]
    except OSError:
        return None


def adapt_cached(input_path: str, init: str | Path, out: str | Path, minutes: float, calib: str | None = None,
                 frames: str | None = None, work_dir: str | Path | None = None,
                 device: str | None = None, slam_pass=None) -> tuple[Path, dict]:
    """``adapt`` for ``run --adapt``: fine-tune ``init`` on the input unless ``out`` already holds a model
    adapted on the same input, frames, calibration, init model and budget (then it is reused as it is; a changed
    input file or init model is adapted again).

    An interrupted adaptation resumes from its checkpoint folder (one per input, init, frames, calibration and
    budget) and raises KeyboardInterrupt without recording the half-trained model as done.
    slam_pass: a callable (folder, minutes) -> (sparse-depth .npz or None, seconds it took, frames with targets)
    (``run --adapt``'s first SLAM pass over the input, given the budget; its time counts toward ``minutes``), whose
    targets the adaptation learns too.
    Returns (model folder, record); the record (``out/adapt.json``) says what was trained and how long.
    """
    out = Path(out)
    want = {"input": str(Path(input_path).resolve()), "init": str(Path(init).resolve()), "minutes": float(minutes),
            "frames": frames, "calib": str(Path(calib).resolve()) if calib else None,
            "input_stamp": _stamp(input_path), "init_stamp": _stamp(Path(init) / "weights.pt"),
            "slam_pass": slam_pass is not None}
    rec_path = out / ADAPT_RECORD
    if rec_path.is_file() and (out / "model.json").is_file():
        try:
            rec = json.loads(rec_path.read_text())
        except (OSError, ValueError):
            rec = {}
        # a record without depth_unit_scale: a model adapted before adapt kept its init's units, adapted again
        if (all(rec.get(k) == v for k, v in want.items()) and rec.get("stop_reason") != "signal"
                and "depth_unit_scale" in rec):
            return out, {**rec, "reused": True, "wall_s": 0.0}
    rec_path.unlink(missing_ok=True)  # the folder is about to hold another model
    if work_dir is None:  # one checkpoint folder per setting: never resume another input's or budget's training
        key = hashlib.sha1(json.dumps(want, sort_keys=True).encode())
        work_dir = out.parent / f"adapt_work-{key.hexdigest()[:8]}"
    t0 = time.perf_counter()
    sparse, n_sparse, pass_s = None, 0, 0.0
    if slam_pass is not None:
        sparse, pass_s, n_sparse = slam_pass(Path(work_dir) / "slam_pass", minutes)
    res, meta = adapt(input_path, str(init), str(out), max(minutes - pass_s / 60.0, 1e-3), calib=calib,
                      frames=frames, work_dir=str(work_dir), device=device, sparse_depth=sparse)
    if res.stop_reason == "signal":
        raise KeyboardInterrupt(f"adaptation interrupted at iteration {res.iteration}; run again to resume it")
    rec = {**want, "iterations": int(res.iteration), "stop_reason": res.stop_reason,
           "samples_per_s": round(float(res.samples_per_s), 3), "train_s": round(float(res.elapsed_s), 1),
           "slam_pass_s": round(pass_s, 1), "sparse_frames": n_sparse,
           "depth_unit_scale": float(meta.get("depth_unit_scale", 1.0))}
    tmp = rec_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(rec, indent=2) + "\n")
    tmp.replace(rec_path)
    return out, {**rec, "reused": False, "wall_s": round(time.perf_counter() - t0, 1)}
