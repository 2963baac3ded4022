"""SC-Depth training loop (V1, V2, V3): self-supervised depth + pose from 3-frame snippets.

One iteration: depth of the 3 frames (one batched DepthNet pass over 3B images), poses tgt->ref_i and
ref_i->tgt (one batched PoseNet pass over 4B pairs), ``v1_loss`` (thesis eq. 3.1), Adam step.
``model.version`` adds:
  * v2 (thesis ch. 4): the Auto-Rectify Network (v2_arn.ARN, section ``v2``) first rotates each reference
    into the target's image plane (``arn_forward``); the depth/pose nets and v1_loss see the rectified
    references (their black borders masked out through ``ref_valid``) and the total adds
    rt_weight L_RT + rc_weight L_RC.  The ARN is trained with the other nets (same Adam), stored in the
    checkpoint under "arn", DDP-wrapped, and not exported (training only);
  * v3 (thesis ch. 5): the total adds the pseudo-depth terms of ``v3_losses`` (normal matching, confident
    depth ranking, edge-aware relative normals) on the target, whose teacher map comes with the batch
    (``batch["pseudo"]``, see data.py); set loss.smooth = 0, use_auto_mask and per_pixel_min (eq. 5.13).
Validation always evaluates the plain V1 terms (no ARN, no pseudo depth), so val_* records of V1/V2/V3 runs
compare directly.  The random sampling of V2 (rc_mode random) and V3 (pair sampling) is seeded per
iteration from (train.seed, iteration, rank), so resumed runs draw the same samples.

Robustness:
  * checkpoints ``OUT/last.ckpt`` every ``train.ckpt_every`` iterations and at the end, written atomically
    (tmp + rename, so a kill -9 never leaves a corrupt file); the config is stored inside;
  * resume: if ``OUT/last.ckpt`` exists the run continues from it (weights, Adam state, iteration counter,
    elapsed training time, skipped-step count); records of ``metrics.jsonl`` past the checkpoint are dropped;
  * data order: epoch e is the permutation ``DistributedSampler(seed + e)``; iteration i consumes batch
    ``i mod (batches per epoch)`` of epoch ``i // (batches per epoch)``, and the augmentation of each sample
    is seeded by (seed, epoch, position). A resumed run therefore sees exactly the samples it would have seen
    without the interruption (the weights match an uninterrupted run up to floating-point nondeterminism);
  * ``train.max_minutes``: training wall time summed over resumes; on expiry (or SIGTERM / Ctrl-C) the loop
    stops gracefully and writes the checkpoint;
  * NaN/Inf loss or gradient: the optimiser step is skipped and counted (the iteration still consumes its
    batch); ``train.max_bad_steps`` of them in a row raise PseudoRGBDError, leaving the last good checkpoint;
  * DDP (torchrun): gradients averaged across ranks, decisions (skip, stop) agreed through all-reduces,
    rank 0 alone writes files.

Outputs in ``train.out_dir``: last.ckpt, config.yaml, metrics.jsonl (one JSON record per line: type "train"
or "val"), previews/iter_XXXXXXX.png (RGB | colourised inverse depth).
"""

from __future__ import annotations

import dataclasses
import json
import os
import random
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from torch.utils.data import DataLoader

from ..errors import ConfigError, ModelError, PseudoRGBDError
from . import checkpoint as ckpt_io
from . import losses as losses_mod
from .config import TrainConfig, diff_configs, validate
from .data import SnippetSampler, TrainData, build_data, collate
from .ddp import DistInfo, all_true, any_true, barrier, broadcast_module, cleanup, init_distributed
from .networks import DepthNet, PoseNet, normalize_image, sigmoid_to_depth
from .depth_supervision import silog_loss
from .pose_supervision import pose_supervision_loss
from .v2_arn import ARN, arn_forward, build_arn, init_arn_from_pose

CKPT_NAME = "last.ckpt"
METRICS_NAME = "metrics.jsonl"
INIT_METRICS_NAME = "init_metrics.jsonl"  # the training logs of the --init weights (oldest first)


# ----------------------------------------------------------------------------- small helpers
def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch RNGs."""
    random.seed(seed)
    np.random.seed(seed % (2 ** 32))
    torch.manual_seed(seed)


def select_device(name: str) -> torch.device:
    """'auto' -> cuda if available else cpu; otherwise torch.device(name) (ConfigError if unavailable)."""
    if name in ("", "auto", None):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise ConfigError(f"train.device = '{name}': expected auto, cpu, cuda or cuda:N") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError(f"train.device = '{name}': CUDA is not available on this machine (use cpu or auto)")
    return dev


def build_networks(cfg: TrainConfig) -> tuple[DepthNet, PoseNet]:
    m = cfg.model
    return DepthNet(m.num_layers, m.width, m.min_depth, m.max_depth), PoseNet(m.num_layers, m.width)


def build_arn_for(cfg: TrainConfig) -> ARN | None:
    """The Auto-Rectify Network of a v2 config (section ``v2``), else None."""
    return build_arn(cfg.v2) if cfg.model.version == "v2" else None


ARN_NET_KEYS = ("v2.num_layers", "v2.width", "v2.out_scale", "v2.input_scale")  # must match on resume


class ARNStep(torch.nn.Module):
    """The whole ARN pass of a snippet (``arn_forward``) as one module call, so that DDP sees one forward
    per iteration although the ARN runs several times.  Returns (rectified refs, their valid masks, losses
    {"rt", "rc", "arn"}, stats {"rot_before", "rot_after"})."""

    def __init__(self, arn: ARN, cfg):
        super().__init__()
        self.arn = arn
        self.cfg = cfg

    def forward(self, tgt, refs: list, K, generator=None):
        out = arn_forward(self.arn, tgt, refs, K, self.cfg, generator=generator)
        return out.ref_imgs, out.ref_valid, out.losses, out.stats


def step_generator(seed: int, iteration: int, rank: int = 0) -> torch.Generator:
    """CPU generator of the random sampling of one iteration (v2 random rotations, v3 pair sampling)."""
    s = int(np.random.SeedSequence([int(seed), 0x5C3D, int(iteration), int(rank)]).generate_state(1)[0])
    return torch.Generator().manual_seed(s)


def forward_snippet(depth_net, pose_net, batch: dict, cfg: TrainConfig, device, arn=None,
                    generator: torch.Generator | None = None) -> tuple[dict, torch.Tensor]:
    """SC-Depth loss of a batch of snippets; returns (loss dict, target depth (B,1,h,w)).

    V1 terms always ({"total", "photo", "smooth", "geometry"}).  arn (an ``ARNStep``, v2): the references
    are rectified first and {"rt", "rc", "arn", "rot_before", "rot_after"} are added (total += arn).
    v3 with ``batch["pseudo"]``: {"normal", "rank", "ern", "v3"} are added (total += v3).
    ``batch["gt_depth"]`` (data.depth_supervision): "depth_sup" is added (total += depth_sup_weight x it).
    """
    tgt = batch["tgt"].to(device, non_blocking=True)
    refs = batch["refs"].to(device, non_blocking=True)
    K = batch["K"].to(device, non_blocking=True)
    B = tgt.shape[0]
    r0, r1 = refs[:, 0], refs[:, 1]
    extra, ref_valid = {}, None
    if arn is not None:
        ref_imgs, ref_valid, arn_losses, arn_stats = arn(tgt, [r0, r1], K, generator)
        r0, r1 = ref_imgs
        extra.update(arn_losses)
        extra.update(arn_stats)
    imgs = torch.cat([tgt, r0, r1], 0)
    norm = normalize_image(imgs)
    depth = sigmoid_to_depth(depth_net(norm), cfg.model.min_depth, cfg.model.max_depth)
    d_tgt, d_r0, d_r1 = depth[:B], depth[B:2 * B], depth[2 * B:]
    n_t, n_0, n_1 = norm[:B], norm[B:2 * B], norm[2 * B:]
    a = torch.cat([n_t, n_t, n_0, n_1], 0)
    b = torch.cat([n_0, n_1, n_t, n_t], 0)
    pv = pose_net(a, b)  # T_b<-a
    poses = [pv[:B], pv[B:2 * B]]
    poses_inv = [pv[2 * B:3 * B], pv[3 * B:]]
    if cfg.train.pose_source == "gt":  # not SC-Depth: exact poses warp, the pose net learns them (pose_supervision.py)
        if "gt_rel" not in batch:
            raise ConfigError("train.pose_source: gt needs ground-truth poses for every training frame "
                              "(the data has none); use train.pose_source=net")
        gt = batch["gt_rel"].to(device, non_blocking=True)
        poses, poses_inv = [gt[:, 0], gt[:, 1]], [gt[:, 2], gt[:, 3]]
        extra["pose_sup"] = pose_supervision_loss(pv, torch.cat([gt[:, 0], gt[:, 1], gt[:, 2], gt[:, 3]], 0))
    elif cfg.train.pose_source != "net":
        raise ConfigError(f"train.pose_source: expected net or gt, got '{cfg.train.pose_source}'")
    if ref_valid is None:
        loss = losses_mod.v1_loss(tgt, [r0, r1], d_tgt, [d_r0, d_r1], poses, poses_inv, K,
                                  dataclasses.asdict(cfg.loss))
    else:
        loss = losses_mod.v1_loss(tgt, [r0, r1], d_tgt, [d_r0, d_r1], poses, poses_inv, K,
                                  dataclasses.asdict(cfg.loss), ref_valid=ref_valid)
    if arn is not None:
        loss["total"] = loss["total"] + extra["arn"]
    if "pose_sup" in extra:
        loss["total"] = loss["total"] + cfg.train.pose_sup_weight * extra["pose_sup"]
    if "gt_depth" in batch:  # not SC-Depth: exact depth of the supervised sources' targets (depth_supervision.py)
        extra["depth_sup"] = silog_loss(d_tgt, batch["gt_depth"].to(device, non_blocking=True),
                                        cfg.train.depth_sup_lambda)
        loss["total"] = loss["total"] + cfg.train.depth_sup_weight * extra["depth_sup"]
    if cfg.model.version == "v3" and "pseudo" in batch:
        from .v3_losses import v3_losses

        pseudo = batch["pseudo"].to(device, non_blocking=True)
        v3 = v3_losses(tgt, [r0, r1], d_tgt, [d_r0, d_r1], poses, poses_inv, K, pseudo, ms=None, cfg=cfg.v3,
                       generator=generator)
        loss["total"] = loss["total"] + v3["total"]
        extra.update(normal=v3["normal"], rank=v3["rank"], ern=v3["ern"], v3=v3["total"])
    loss.update(extra)
    return loss, d_tgt


def colorize_depth(depth: np.ndarray) -> np.ndarray:
    """(h,w) depth -> (h,w,3) BGR uint8 inverse-depth visualisation (cv2 MAGMA, near = bright)."""
    disp = 1.0 / np.maximum(depth, 1e-6)
    lo, hi = np.percentile(disp, 1), np.percentile(disp, 99)
    u8 = np.clip((disp - lo) / max(hi - lo, 1e-9) * 255.0, 0, 255).astype(np.uint8)
    return cv2.applyColorMap(u8, cv2.COLORMAP_MAGMA)


def write_preview(path: Path, rgb01: np.ndarray, depth: np.ndarray) -> None:
    """Save RGB | colourised inverse depth side by side as PNG."""
    bgr = cv2.cvtColor((np.clip(rgb01, 0, 1) * 255).astype(np.uint8), cv2.COLOR_RGB2BGR)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), np.concatenate([bgr, colorize_depth(depth)], 1))


def expected_iterations(it: int, max_iterations: int, max_minutes: float, elapsed_s: float, it_per_s: float) -> int:
    """Iteration count at which training will stop: max_iterations, or sooner where the time budget
    (max_minutes of training wall time, 0 = none) runs out first at the current rate (iterations/s).
    The progress bar's total, so that a time-budgeted run (e.g. `adapt`) shows a true ETA."""
    if max_minutes <= 0 or it_per_s <= 0:
        return int(max_iterations)
    left_s = max(0.0, max_minutes * 60.0 - elapsed_s)
    return int(min(max_iterations, it + round(it_per_s * left_s)))


def append_jsonl(path: Path, record: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(record) + "\n")


def truncate_jsonl(path: Path, max_iteration: int) -> None:
    """Drop records with iteration > max_iteration (written after the checkpoint we resume from)."""
    if not path.is_file():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line).get("iteration", 0) <= max_iteration:
                keep.append(line)
        except json.JSONDecodeError:
            continue  # a half-written last line after kill -9
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text("".join(k + "\n" for k in keep))
    os.replace(tmp, path)


def init_checkpoint_file(path: str | Path) -> Path:
    """The checkpoint file behind --init: a model folder's ``weights.pt`` (written by export: the same keys
    as a checkpoint's depth_net / pose_net / config), else the path itself (a training checkpoint)."""
    p = Path(path)
    if p.is_dir():
        w = p / "weights.pt"
        if not w.is_file():
            raise ModelError(f"--init {p}: model folder has no weights.pt (re-export it, or pass a training checkpoint)")
        return w
    return p


def load_init_weights(path: str | Path) -> tuple[dict, dict, dict]:
    """(depth state_dict, pose state_dict, config dict) from a training checkpoint or a model folder."""
    ck = ckpt_io.load_checkpoint(init_checkpoint_file(path))
    return ck["depth_net"], ck["pose_net"], ck.get("config", {})


def init_lineage(path: str | Path, ck: dict | None = None) -> dict:
    """What --init weights carry over: {"from", "iterations", "elapsed_s"} summed over their own init chain.
    ck: the already loaded init checkpoint (else it is read from ``path``)."""
    f = init_checkpoint_file(path)
    ck = ck if ck is not None else ckpt_io.load_checkpoint(f)
    prev = ck.get("init") or {}
    elapsed = (ck.get("train_state") or {}).get("elapsed_s")
    log = f.parent / METRICS_NAME
    if elapsed is None and log.is_file():  # weights.pt of older exports: the log's last training time
        recs = [json.loads(line) for line in log.read_text().splitlines() if line.strip()]
        elapsed = max((float(r.get("elapsed_s", 0.0)) for r in recs), default=0.0)
    return {"from": str(path),
            "iterations": int(ck.get("iteration", 0)) + int(prev.get("iterations", 0)),
            "elapsed_s": float(elapsed or 0.0) + float(prev.get("elapsed_s", 0.0))}


def copy_init_logs(init: str | Path, out_dir: Path) -> None:
    """out_dir/init_metrics.jsonl = the init weights' own init logs followed by their metrics.jsonl."""
    d = init_checkpoint_file(init).parent
    text = "".join(q.read_text() for q in (d / INIT_METRICS_NAME, d / METRICS_NAME) if q.is_file())
    if text:
        (out_dir / INIT_METRICS_NAME).write_text(text)


@dataclass
class TrainResult:
    """Summary of a finished (or stopped) run."""

    iteration: int
    stop_reason: str
    checkpoint: Path | None
    metrics: dict
    samples_per_s: float
    skipped_steps: int
    elapsed_s: float


# ----------------------------------------------------------------------------- trainer
class _Rate:
    """Training samples per second between two calls of update (all processes together)."""

    def __init__(self, it: int, samples_per_it: int):
        self.t, self.it, self.per_it, self.sps = time.time(), it, samples_per_it, 0.0

    def update(self, it: int) -> float:
        now = time.time()
        if now > self.t and it > self.it:
            self.sps = (it - self.it) * self.per_it / (now - self.t)
        self.t, self.it = now, it
        return self.sps


class Trainer:
    """Runs ``cfg`` to completion (iterations or time budget), resuming from ``out_dir/last.ckpt``.

    resume: "auto" (resume if out_dir/last.ckpt exists), a checkpoint path, or False (start fresh; an existing
    last.ckpt is overwritten). init: weights to start from (checkpoint or model folder); default
    ``cfg.train.init``; ignored when resuming.
    """

    def __init__(self, cfg: TrainConfig, resume="auto", device: str | None = None, data: TrainData | None = None,
                 dist_info: DistInfo | None = None, init: str | None = None, show_progress: bool = True,
                 deadline: float | None = None, generate=None):
        self.cfg = cfg
        self.generate = generate  # scene generator of synthetic data sources (build_data)
        self.deadline = deadline  # time.monotonic() at which training stops like at max_minutes (None = none)
        self.out = Path(cfg.train.out_dir)
        self.resume = resume
        self.device = select_device(device or cfg.train.device)
        self.dist = dist_info if dist_info is not None else init_distributed(self.device.type == "cuda")
        if self.dist.enabled and self.device.type == "cuda":
            self.device = torch.device("cuda", self.dist.local_rank)
        self.init = init if init is not None else cfg.train.init
        self.show_progress = show_progress
        self._data = data
        self._stop_signal = False

    # -- setup ------------------------------------------------------------------------------------------------
    def _resume_path(self) -> Path | None:
        if self.resume is False or self.resume is None:
            return None
        if self.resume != "auto" and self.resume is not True:
            p = Path(self.resume)
            if not p.is_file():
                raise ModelError(f"--resume {p}: checkpoint not found")
            return p
        p = self.out / CKPT_NAME
        return p if p.is_file() else None

    def _install_signal_handlers(self):
        if threading.current_thread() is not threading.main_thread():
            return None
        old = {}

        def handler(signum, frame):
            self._stop_signal = True

        for s in (signal.SIGTERM, signal.SIGINT):
            old[s] = signal.signal(s, handler)
        return old

    def _restore(self, depth_net, pose_net, arn, state: dict):
        """Resume from the output folder's checkpoint (weights, optimizer, iteration and metrics into ``state``)
        or start from ``--init`` weights; returns (optimizer state or None, the --init lineage or None, the
        resumed checkpoint path or None)."""
        cfg, main = self.cfg, self.dist.is_main
        lineage = None  # what the --init weights were trained for (kept in every checkpoint)
        rpath = self._resume_path()
        opt_state = None
        if arn is not None and cfg.v2.init_from_pose and not (self.init or rpath):
            raise ConfigError("v2.init_from_pose = true: expected train.init (weights whose PoseNet the ARN starts from)")
        if rpath is not None:
            ck = ckpt_io.load_checkpoint(rpath)
            changed = [k for k in diff_configs(TrainConfig.from_dict(ck["config"]), cfg)
                       if k.startswith("model.") or (arn is not None and k in ARN_NET_KEYS)]
            if changed:
                raise ConfigError(f"resume {rpath}: model config differs from the checkpoint ({', '.join(changed)})")
            depth_net.load_state_dict(ck["depth_net"])
            pose_net.load_state_dict(ck["pose_net"])
            if arn is not None:
                if "arn" not in ck:
                    raise ModelError(f"resume {rpath}: checkpoint has no 'arn' weights (not a v2 checkpoint)")
                arn.load_state_dict(ck["arn"])
            opt_state = ck.get("optimizer")
            lineage = ck.get("init")
            ts = ck.get("train_state", {})
            state.update(iteration=int(ck["iteration"]), elapsed_s=float(ts.get("elapsed_s", 0.0)),
                         skipped_steps=int(ts.get("skipped_steps", 0)), metrics=dict(ck.get("metrics") or {}))
            if main:
                truncate_jsonl(self.out / METRICS_NAME, state["iteration"])
                print(f"[train] resumed from {rpath} at iteration {state['iteration']}", flush=True)
        elif self.init:
            ick = ckpt_io.load_checkpoint(init_checkpoint_file(self.init))
            try:
                depth_net.load_state_dict(ick["depth_net"])
                pose_net.load_state_dict(ick["pose_net"])
            except RuntimeError as e:
                raise ModelError(f"--init {self.init}: weights do not match model {cfg.model} ({str(e).splitlines()[0]})") from None
            arn_note = ""
            if arn is not None and "arn" in ick:  # a v2 training checkpoint also initialises the ARN
                try:
                    arn.load_state_dict(ick["arn"])
                    arn_note = " (ARN too)"
                except RuntimeError as e:
                    raise ModelError(f"--init {self.init}: ARN weights do not match section v2 "
                                     f"({str(e).splitlines()[0]})") from None
            elif arn is not None and cfg.v2.init_from_pose:  # weights without an ARN: start it from their PoseNet
                try:
                    init_arn_from_pose(arn, pose_net)
                except ValueError as e:
                    raise ConfigError(f"v2.init_from_pose with --init {self.init}: {e}") from None
                arn_note = " (ARN from its PoseNet)"
            lineage = init_lineage(self.init, ick)
            if main:
                copy_init_logs(self.init, self.out)
                print(f"[train] initialised from {self.init}{arn_note} ({lineage['iterations']} iterations)", flush=True)
        return opt_state, lineage, rpath

    def _networks(self, data, state: dict):
        """((depth net, pose net, ARN or None) on the device, their parameters, the resumed optimizer state, the
        --init lineage, the resumed checkpoint path): built, then resumed or initialised (_restore)."""
        cfg = self.cfg
        depth_net, pose_net = build_networks(cfg)
        arn = build_arn_for(cfg)  # v2 only; built after the depth/pose nets so their initialisation is V1's
        if cfg.model.version == "v3" and not getattr(data.train, "has_pseudo", False):
            raise ConfigError("model.version = v3: the training data has no pseudo depth for its targets "
                              "(build it with data.build_data and v3.teacher set)")
        nets = (depth_net, pose_net, arn)
        params = [p for n in nets if n is not None for p in n.parameters()]
        opt_state, lineage, rpath = self._restore(depth_net, pose_net, arn, state)
        for n in nets:
            if n is not None:
                n.to(self.device)
        return nets, params, opt_state, lineage, rpath

    def _progress_bar(self, it: int):
        from tqdm import tqdm

        return tqdm(total=self.cfg.train.max_iterations, initial=it, desc="train", dynamic_ncols=True,
                    mininterval=1.0 if os.isatty(2) else 30.0)

    def _stop_reason(self, it: int, elapsed_s: float) -> str | None:
        """Why training stops after iteration it (agreed by every process), or None: max_iterations, max_minutes
        (or the caller's deadline), signal (SIGTERM / Ctrl-C)."""
        cfg, dist_info, dev = self.cfg, self.dist, self.device
        stop = it >= cfg.train.max_iterations
        timeup = cfg.train.max_minutes > 0 and elapsed_s >= cfg.train.max_minutes * 60
        timeup = timeup or (self.deadline is not None and time.monotonic() >= self.deadline)
        sig = any_true(self._stop_signal, dist_info, dev)
        timeup = any_true(timeup, dist_info, dev)
        if stop or timeup or sig:
            return "max_iterations" if stop else ("max_minutes" if timeup else "signal")
        return None

    def _optimizer(self, params, opt_state, depth_net, pose_net, arn_step):
        """Adam over params (its resumed state applied, at the config's learning rate) and the models to run:
        DistributedDataParallel wrappers in a multi-process run. Returns (opt, depth, pose, arn step or None)."""
        cfg, dist_info, dev = self.cfg, self.dist, self.device
        opt = torch.optim.Adam(params, lr=cfg.optim.lr, betas=(cfg.optim.beta1, cfg.optim.beta2),
                               weight_decay=cfg.optim.weight_decay)
        if opt_state is not None:
            opt.load_state_dict(opt_state)
            for g in opt.param_groups:  # the config may change the learning rate on resume
                g["lr"] = cfg.optim.lr
        if dist_info.enabled:
            from torch.nn.parallel import DistributedDataParallel as DDP

            ids = [dev.index] if dev.type == "cuda" else None
            d_model = DDP(depth_net, device_ids=ids, find_unused_parameters=True)
            p_model = DDP(pose_net, device_ids=ids)
            a_model = DDP(arn_step, device_ids=ids) if arn_step is not None else None
        else:
            d_model, p_model, a_model = depth_net, pose_net, arn_step
        return opt, d_model, p_model, a_model

    def _step(self, models, nets, batch, opt, params, it: int):
        """One optimisation step on a batch: (losses, whether it was applied). A non-finite loss or gradient (in any
        process) skips it."""
        cfg, dist_info, dev = self.cfg, self.dist, self.device
        d_model, p_model, a_model = models
        d_model.train()
        p_model.train()
        if a_model is None and cfg.model.version == "v1":
            loss, _ = forward_snippet(d_model, p_model, batch, cfg, dev)
        else:
            if a_model is not None:
                a_model.train()
            loss, _ = forward_snippet(d_model, p_model, batch, cfg, dev, arn=a_model,
                                      generator=step_generator(cfg.train.seed, it, dist_info.rank))
        ok = all_true(bool(torch.isfinite(loss["total"]).item()), dist_info, dev)
        opt.zero_grad(set_to_none=True)
        if ok:
            loss["total"].backward()
            ok = all(losses_mod.gradients_finite(n) for n in nets if n is not None)
            ok = all_true(ok, dist_info, dev)
        if ok:
            if cfg.optim.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
            opt.step()
        else:
            opt.zero_grad(set_to_none=True)
        return loss, ok

    def _loader(self, data, sampler, it: int, per_epoch: int):
        """(epoch, DataLoader) that goes on from iteration it (the sampler starts at its position in the epoch)."""
        cfg = self.cfg
        bs = cfg.optim.batch_size
        epoch, pos = divmod(it, per_epoch)
        sampler.set_epoch(epoch)
        sampler.set_start(pos * bs)
        return epoch, DataLoader(data.train, batch_size=bs, sampler=sampler, collate_fn=collate,
                                 num_workers=cfg.train.num_workers, drop_last=True,
                                 pin_memory=self.device.type == "cuda", persistent_workers=False)

    def _skipped_step(self, it: int, bad_in_row: int, last_ckpt_it: int) -> None:
        """A step skipped for a non-finite loss or gradient: logged; max_bad_steps in a row stop the training."""
        if self.dist.is_main:
            append_jsonl(self.out / METRICS_NAME, {"type": "skip", "iteration": it + 1,
                                                   "reason": "non-finite loss or gradient"})
        if bad_in_row >= self.cfg.train.max_bad_steps:
            raise PseudoRGBDError(
                f"training diverged: {bad_in_row} consecutive non-finite losses/gradients at iteration "
                f"{it + 1} (lower optim.lr or set optim.grad_clip); last good checkpoint: "
                f"{self.out / CKPT_NAME} (iteration {max(last_ckpt_it, 0)})")

    def _save_checkpoint(self, nets, opt, lineage, it: int, metrics: dict, elapsed_s: float, skipped: int) -> None:
        """OUT/checkpoint: the weights (and the ARN's), optimizer, iteration, metrics, elapsed time, --init lineage."""
        depth_net, pose_net, arn = nets
        extra = {"arn": arn.state_dict()} if arn is not None else {}
        if lineage:
            extra["init"] = lineage
        ckpt_io.save_checkpoint(
            self.out / CKPT_NAME, depth_net, pose_net, self.cfg.to_dict(), it, metrics, optimizer=opt.state_dict(),
            train_state={"elapsed_s": elapsed_s, "skipped_steps": skipped, "world_size": self.dist.world_size},
            **extra)

    def _log_end(self, depth_net, data, it: int, stop_reason: str, elapsed_s: float, skipped: int) -> None:
        """The last preview and the 'end' line of metrics.jsonl."""
        if self.cfg.train.preview_every > 0:
            self._preview(depth_net, data, it)
        if self.dist.is_main:
            append_jsonl(self.out / METRICS_NAME, {"type": "end", "iteration": it, "reason": stop_reason,
                                                   "elapsed_s": round(elapsed_s, 1), "skipped_steps": skipped})

    def _log_train(self, it: int, epoch: int, loss: dict, opt, sps: float, elapsed_s: float, skipped: int,
                   pbar) -> None:
        """A 'train' line of metrics.jsonl, and the progress bar's expected end and postfix."""
        cfg = self.cfg
        rec = {"type": "train", "iteration": it, "epoch": epoch, **{k: float(v.detach()) for k, v in loss.items()},
               "lr": opt.param_groups[0]["lr"], "samples_per_s": round(sps, 3), "elapsed_s": round(elapsed_s, 1),
               "skipped_steps": skipped}
        append_jsonl(self.out / METRICS_NAME, rec)
        if pbar is not None:
            pbar.total = max(it, expected_iterations(it, cfg.train.max_iterations, cfg.train.max_minutes, elapsed_s,
                                                     sps / (cfg.optim.batch_size * self.dist.world_size)))
            pbar.set_postfix(loss=f"{rec['total']:.4f}", sps=f"{sps:.2f}", refresh=False)

    def run(self) -> TrainResult:
        cfg, dist_info, dev = self.cfg, self.dist, self.device
        torch.set_num_threads(max(1, cfg.train.num_threads))
        seed_everything(cfg.train.seed)
        main = dist_info.is_main
        if main:
            self.out.mkdir(parents=True, exist_ok=True)
        data = self._data or build_data(cfg, dist_info.rank, self.generate)
        if main and self.show_progress:
            print(f"[train] {data.description}; device {dev}, world size {dist_info.world_size}", flush=True)

        state = {"iteration": 0, "elapsed_s": 0.0, "skipped_steps": 0, "metrics": {}}
        (depth_net, pose_net, arn), params, opt_state, lineage, rpath = self._networks(data, state)
        arn_step = ARNStep(arn, cfg.v2) if arn is not None else None
        opt, d_model, p_model, a_model = self._optimizer(params, opt_state, depth_net, pose_net, arn_step)
        if main:
            cfg.dump_yaml(self.out / "config.yaml")

        validate(cfg)  # a config built in code has not been through the loader's checks
        bs = cfg.optim.batch_size
        sampler = SnippetSampler(data.train, dist_info.world_size, dist_info.rank, seed=cfg.train.seed)
        per_epoch = sampler.num_samples // bs
        if per_epoch < 1:
            raise ConfigError(f"optim.batch_size = {bs}: larger than the {sampler.num_samples} training snippets per process")

        old_handlers = self._install_signal_handlers()
        it = state["iteration"]
        t0 = time.time()
        elapsed0 = state["elapsed_s"]
        skipped = state["skipped_steps"]
        bad_in_row = 0
        last_val_it = int(state["metrics"].get("iteration", -1))  # metrics stored in a resumed checkpoint
        stop_reason = "max_iterations"
        last_ckpt_it = it if rpath is not None else -1
        rate = _Rate(it, bs * dist_info.world_size)
        sps = 0.0
        pbar = self._progress_bar(it) if main and self.show_progress else None

        def elapsed() -> float:
            return elapsed0 + (time.time() - t0)

        def save(metrics):
            nonlocal last_ckpt_it
            if main:
                self._save_checkpoint((depth_net, pose_net, arn), opt, lineage, it, metrics, elapsed(), skipped)
            last_ckpt_it = it

        try:
            if cfg.train.max_minutes > 0 and elapsed() >= cfg.train.max_minutes * 60 or it >= cfg.train.max_iterations:
                stop_reason = "max_minutes" if it < cfg.train.max_iterations else "max_iterations"
            else:
                stop_reason = None
            while stop_reason is None:
                epoch, loader = self._loader(data, sampler, it, per_epoch)
                for batch in loader:
                    loss, ok = self._step((d_model, p_model, a_model), (depth_net, pose_net, arn), batch, opt,
                                          params, it)
                    if ok:
                        bad_in_row = 0
                    else:
                        skipped += 1
                        bad_in_row += 1
                        self._skipped_step(it, bad_in_row, last_ckpt_it)
                    it += 1
                    if pbar is not None:
                        pbar.update(1)
                    if it % max(1, cfg.train.log_every) == 0 or it == 1:
                        sps = rate.update(it)
                        if main:
                            self._log_train(it, epoch, loss, opt, sps, elapsed(), skipped, pbar)
                    if cfg.train.preview_every > 0 and it % cfg.train.preview_every == 0:
                        self._preview(depth_net, data, it)
                    if cfg.train.val_every > 0 and it % cfg.train.val_every == 0:
                        state["metrics"] = self._validate(depth_net, pose_net, data, it, elapsed())
                        last_val_it = it
                    if cfg.train.ckpt_every > 0 and it % cfg.train.ckpt_every == 0:
                        save(state["metrics"])
                    stop_reason = self._stop_reason(it, elapsed())
                    if stop_reason is not None:
                        break
            # end of training: sync BN buffers, validate, checkpoint
            for net in (depth_net, pose_net, arn):
                if net is not None:
                    broadcast_module(net, dist_info)
            if it > 0 and last_val_it != it:
                state["metrics"] = self._validate(depth_net, pose_net, data, it, elapsed())
            if last_ckpt_it != it:
                save(state["metrics"])
            self._log_end(depth_net, data, it, stop_reason, elapsed(), skipped)
        finally:
            if pbar is not None:
                if stop_reason == "max_minutes":  # the budget's end is the bar's end
                    pbar.total = it
                pbar.close()
            if old_handlers:
                for s, h in old_handlers.items():
                    signal.signal(s, h)
        barrier(dist_info)
        return TrainResult(it, stop_reason, self.out / CKPT_NAME if main else None, state["metrics"], sps, skipped,
                           elapsed())

    # -- validation / previews --------------------------------------------------------------------------------
    @torch.no_grad()
    def _predict_depth(self, depth_net, images_u8: np.ndarray) -> np.ndarray:
        """(N,h,w,3) uint8 -> (N,h,w) depth (model units) with the net in eval mode."""
        x = torch.from_numpy(images_u8).permute(0, 3, 1, 2).float().div(255.0).to(self.device)
        sig = depth_net(normalize_image(x))
        return sigmoid_to_depth(sig, self.cfg.model.min_depth, self.cfg.model.max_depth)[:, 0].cpu().numpy()

    def _validate(self, depth_net, pose_net, data: TrainData, it: int, elapsed_s: float) -> dict:
        """Photometric val loss and median-scaled depth metrics (rank 0); appended to metrics.jsonl."""
        if not self.dist.is_main:
            barrier(self.dist)
            return {}
        cfg = self.cfg
        depth_net.eval()
        pose_net.eval()
        rec: dict = {"type": "val", "iteration": it, "elapsed_s": round(elapsed_s, 1)}
        try:
            with torch.no_grad():
                if data.val is not None and len(data.val):
                    sums, n = {}, 0
                    loader = DataLoader(data.val, batch_size=cfg.optim.batch_size, shuffle=False, collate_fn=collate)
                    for batch in loader:
                        loss, _ = forward_snippet(depth_net, pose_net, batch, cfg, self.device)
                        b = batch["tgt"].shape[0]
                        for k, v in loss.items():
                            sums[k] = sums.get(k, 0.0) + float(v) * b
                        n += b
                    rec.update({f"val_{k}": v / n for k, v in sums.items()})
                if data.depth_items:
                    rec.update(self._depth_metrics(depth_net, data.depth_items))
        finally:
            depth_net.train()
            pose_net.train()
        append_jsonl(self.out / METRICS_NAME, rec)
        keys = [k for k in ("val_photo", "val_total", "abs_rel", "a1") if k in rec]
        if self.show_progress and keys:  # nothing to print without validation data (e.g. adapt)
            print("[val] it %d: %s" % (it, ", ".join(f"{k}={rec[k]:.4f}" for k in keys)), flush=True)
        barrier(self.dist)
        return rec

    def _depth_metrics(self, depth_net, items) -> dict:
        try:
            from ..eval.depth_metrics import compute_depth_metrics
        except ImportError:  # eval module not installed in this build: photometric validation only
            return {}
        v = self.cfg.val
        per = []
        for i in range(0, len(items), 8):
            chunk = items[i:i + 8]
            preds = self._predict_depth(depth_net, np.stack([it.image for it in chunk]))
            for item, pred in zip(chunk, preds):
                gh, gw = item.depth.shape
                up = cv2.resize(pred, (gw, gh), interpolation=cv2.INTER_LINEAR)
                per.append(compute_depth_metrics(item.depth, up, v.min_depth, v.max_depth, median_scaling=True))
        keys = [k for k in per[0] if isinstance(per[0][k], (int, float)) and not isinstance(per[0][k], bool)]
        return {k: float(np.mean([p[k] for p in per])) for k in keys} | {"depth_images": len(per)}

    def _preview(self, depth_net, data: TrainData, it: int) -> None:
        if not self.dist.is_main:
            return
        src = data.val if data.val is not None and len(data.val) else data.train
        if data.depth_items:
            img = data.depth_items[0].image
        else:
            sid, sn = src.snippets[0]
            st = src.stores[sid]
            img = st.image(sn[1])
        depth_net.eval()
        try:
            pred = self._predict_depth(depth_net, img[None])[0]
        finally:
            depth_net.train()
        write_preview(self.out / "previews" / f"iter_{it:07d}.png", img.astype(np.float32) / 255.0, pred)


def train(cfg: TrainConfig, resume="auto", device: str | None = None, init: str | None = None,
          show_progress: bool = True, deadline: float | None = None, generate=None) -> TrainResult:
    """Run a training configuration (single process, or one rank under torchrun); deadline: a time.monotonic()
    value at which training stops as at max_minutes (adapt's budget for loading + training); generate: the scene
    generator of synthetic sources (pseudo_rgbd.synth.generate)."""
    t = Trainer(cfg, resume=resume, device=device, init=init, show_progress=show_progress, deadline=deadline,
                generate=generate)
    try:
        return t.run()
    finally:
        cleanup(t.dist)


def export_trained(ckpt_path: str | Path, model_dir: str | Path, input_size=None, verify: bool = True) -> dict:
    """Export a training checkpoint to a model folder and add what fine-tuning/reproduction needs.

    Writes (via learning-core's export_checkpoint) depth.onnx, pose.onnx, model.json, and then
    ``weights.pt`` (the checkpoint without optimiser state: depth_net, pose_net, config, iteration, metrics,
    init lineage, train_state — what ``--init`` reads), ``train_config.yaml`` and ``metrics.jsonl`` (+
    ``init_metrics.jsonl``, the logs of the init weights) copied from the run folder if present.
    """
    from .config import TrainConfig
    from .export import export_checkpoint

    ckpt_path, model_dir = Path(ckpt_path), Path(model_dir)
    meta = export_checkpoint(ckpt_path, model_dir, input_size, verify=verify)
    ck = ckpt_io.load_checkpoint(ckpt_path)
    slim = {k: ck[k] for k in ("depth_net", "pose_net", "config", "iteration", "metrics", "init", "train_state")
            if k in ck}
    ckpt_io.save_checkpoint_dict(model_dir / "weights.pt", slim)
    TrainConfig.from_dict(ck["config"]).dump_yaml(
        model_dir / "train_config.yaml", header=f"training config of this model ({int(ck['iteration'])} iterations)")
    import shutil

    for name in (METRICS_NAME, INIT_METRICS_NAME):
        if (ckpt_path.parent / name).is_file():
            shutil.copyfile(ckpt_path.parent / name, model_dir / name)
        elif name == INIT_METRICS_NAME and (model_dir / name).is_file():
            (model_dir / name).unlink()  # a stale log of an earlier model in this folder
    return meta
