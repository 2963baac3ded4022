"""Training configuration: one documented default, loaded from YAML plus dotted ``key=value`` overrides.

The config is a tree of dataclasses (``TrainConfig`` with sections data, augment, model, loss, optim,
train, val, v2, v3).  ``model.version`` picks the method: v1 (SC-Depth), v2 (SC-DepthV2: the Auto-Rectify
Network of section ``v2`` = ``v2_arn.ARNConfig`` rectifies the references during training) or v3
(SC-DepthV3: pseudo-depth losses of section ``v3`` = ``v3_losses.V3Config``; the thesis uses it with
loss.smooth = 0, loss.use_auto_mask = true, loss.per_pixel_min = true; configs/train/7scenes-v3.yaml says
where it deviates).  The v2/v3 sections are ignored by the other versions. ``load_config(path, overrides)`` starts from the defaults below, applies the YAML file,
then the overrides (``optim.lr=2e-4 data.frames=0:800``). Values are coerced to the type of the
default; an unknown key or a value of the wrong type raises ConfigError naming the key.
The plain-dict form (``to_dict``) is stored inside every checkpoint (``ckpt["config"]``).

YAML note: quote frame specs in YAML files (``frames: "0:800"``), since YAML 1.1 reads ``1:30``
as the sexagesimal integer 90. Overrides on the command line are not affected (strings stay strings).
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

import yaml

from ..errors import ConfigError
from ..flat_config import read_yaml_mapping
from .v2_arn import ARNConfig
from .v3_losses import V3Config

VERSIONS = ("v1", "v2", "v3")


@dataclass
class DataConfig:
    """Where the training snippets come from and how frames are prepared."""

    kind: str = "sequence"  # sequence (any open_sequence input) | sc_depth_pl (training/<scene>/*.jpg) | synthetic | rectified (pseudo-rgbd rectify output) | mix (the list data.sources)
    path: str = ""  # video file, image folder, 7-Scenes/TUM/KITTI folder or sc_depth_pl root; leading $DATA = shared data
    calib: str | None = None  # calibration file (--calib), needed for a plain video/image folder
    frames: str | None = None  # training frames START:STOP:STEP of the sequence (None = all)
    val_path: str | None = None  # validation sequence (None = same as path)
    val_frames: str | None = None  # validation frames of val_path (None = no validation snippets)
    skip: int = 1  # frame gap k: snippets are frames [t-k, t, t+k]
    width: int = 256  # training image width (pixels); frames are resized to it, K scaled
    height: int = 192  # training image height (pixels)
    static_threshold: float = 1.0  # drop a snippet if mean |I_t - I_ref| (0..255) of a ref is below this
    preload: bool = True  # keep resized frames in memory (small sets, fast CPU); false = decode on demand
    synth_kind: str = "room"  # synthetic: scene kind for pseudo_rgbd.synth.generate
    synth_frames: int = 120  # synthetic: frames per generated sequence
    synth_seeds: list = field(default_factory=lambda: [1, 2, 3])  # synthetic: training seeds (demo uses 0)
    synth_val_seed: int = 100  # synthetic: seed of the validation sequence
    synth_moving: int = 0  # synthetic: independently moving objects in every generated sequence
    synth_focal: list = field(default_factory=list)  # synthetic: fx / width of each seed in turn (cycled; [] = 0.78125)
    depth_supervision: bool = False  # supervise the depth of training targets with the source's exact depth (synthetic data; scale-invariant log loss, weight train.depth_sup_weight; not SC-Depth)
    teacher_depth: str = ""  # exported model folder whose depth of each training target supervises it (self-distillation: keeps a fine-tuned model's depth of this real source where the teacher had it; same loss as depth_supervision; no labels), "" = none
    sparse_depth: str = ""  # .npz of label-free sparse depth targets from a SLAM pass over this sequence (learning/sparse_depth.py; run --adapt writes it): same loss as depth_supervision, "" = none
    sources: list = field(default_factory=list)  # mix: one mapping of data.* keys per source (kind, path, frames, synth_*, skip ...); width/height/static_threshold/preload are the mix's own


@dataclass
class AugmentConfig:
    """Augmentations applied identically to the 3 frames of a snippet; K follows the image."""

    enabled: bool = True  # master switch (validation never augments)
    scale_max: float = 1.15  # random up-scale in [1, scale_max] then random crop back to the training size
    flip_prob: float = 0.5  # probability of a horizontal flip
    brightness: float = 0.1  # colour jitter: brightness factor drawn in [1-b, 1+b]
    contrast: float = 0.1  # colour jitter: contrast factor drawn in [1-c, 1+c]
    saturation: float = 0.1  # colour jitter: saturation factor drawn in [1-s, 1+s]
    grayscale_prob: float = 0.0  # probability of a grey snippet (luma in all 3 channels): monochrome cameras such as KITTI's image_0


@dataclass
class ModelConfig:
    """Depth and pose network sizes and the depth range of the sigmoid output."""

    version: str = "v1"  # v1 (SC-Depth) | v2 (+ Auto-Rectify Network, section v2) | v3 (+ pseudo-depth losses, section v3)
    num_layers: int = 18  # ResNet depth of both encoders (18 or 34/50 where supported)
    width: float = 0.5  # channel width multiplier of the encoders (1.0 = standard ResNet)
    min_depth: float = 0.1  # depth of sigmoid = 1 (model units)
    max_depth: float = 100.0  # depth of sigmoid = 0 (model units)


@dataclass
class LossConfig:
    """SC-Depth V1 loss (thesis eq. 3.1) weights and switches."""

    photo: float = 1.0  # alpha: photometric loss weight
    smooth: float = 0.1  # beta: edge-aware smoothness weight
    geometry: float = 0.5  # gamma: geometry consistency weight
    use_ssim: bool = True  # photometric loss = 0.15 L1 + 0.85 (1-SSIM)/2
    use_mask: bool = True  # self-discovered mask M_s = 1 - D_diff re-weights the photometric loss
    use_auto_mask: bool = True  # auto-mask M_a drops pixels the identity warp explains better
    use_geometry: bool = True  # add L_G to the total (off: reported only)
    per_pixel_min: bool = False  # per-pixel minimum over the two references (monodepth2 style; not thesis V1)
    ssim_window: int = 3  # SSIM patch size (thesis 3x3)
    l1_weight: float = 0.15  # lambda of thesis eq. 3.2 (L1 share of the photometric loss)
    smooth_on: str = "disparity"  # smoothness on mean-normalised "disparity" or on "depth" (sc_depth_pl code)


@dataclass
class OptimConfig:
    """Adam optimiser."""

    lr: float = 1e-4  # learning rate (thesis: 1e-4)
    beta1: float = 0.9  # Adam beta1
    beta2: float = 0.999  # Adam beta2
    weight_decay: float = 0.0  # L2 weight decay
    batch_size: int = 4  # snippets per iteration per process
    grad_clip: float = 0.0  # clip the global gradient norm to this (0 = off)


@dataclass
class RunConfig:
    """Loop length, budgets, logging, checkpointing, reproducibility."""

    out_dir: str = "runs/default"  # checkpoints, metrics.jsonl, previews/ go here
    init: str | None = None  # start from these weights: a training checkpoint or a model folder with weights.pt
    max_iterations: int = 200000  # stop after this many optimiser iterations
    max_minutes: float = 0.0  # stop gracefully after this much training wall time, summed over resumes (0 = off)
    ckpt_every: int = 200  # write last.ckpt every N iterations (and always at the end)
    val_every: int = 500  # validate every N iterations (and at the end); 0 = only at the end
    log_every: int = 20  # append a train record to metrics.jsonl every N iterations
    preview_every: int = 500  # write a colourised depth PNG every N iterations (0 = off)
    seed: int = 0  # seeds torch/numpy/random, the data order and the augmentations
    num_threads: int = 2  # torch.set_num_threads (CPU)
    num_workers: int = 0  # DataLoader worker processes (0 = in the main process)
    device: str = "auto"  # auto (cuda if available else cpu) | cpu | cuda | cuda:N
    max_bad_steps: int = 20  # this many NaN/Inf losses or gradients in a row stop training with an error
    pose_source: str = "net"  # net (SC-Depth, self-supervised) | gt: warp with the data's exact poses and train the pose net on them (not SC-Depth; see learning/pose_supervision.py)
    pose_sup_weight: float = 1.0  # weight of the L1 pose loss when pose_source is gt
    depth_sup_weight: float = 1.0  # weight of the scale-invariant log depth loss on data.depth_supervision sources
    depth_sup_lambda: float = 0.85  # its variance share (Eigen et al. 2014): 1 = fully scale-invariant, 0 = plain log L2


@dataclass
class ValConfig:
    """Validation on held-out snippets: photometric loss, and depth metrics where GT depth exists."""

    max_snippets: int = 40  # evenly sub-sample the validation snippets to at most this many
    min_depth: float = 0.1  # depth metrics: ignore GT below this (metres)
    max_depth: float = 10.0  # depth metrics: ignore GT above this and cap predictions at it (metres)


@dataclass
class TrainConfig:
    """The whole training configuration (see configs/train/default.yaml for the commented defaults)."""

    data: DataConfig = field(default_factory=DataConfig)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    train: RunConfig = field(default_factory=RunConfig)
    val: ValConfig = field(default_factory=ValConfig)
    v2: ARNConfig = field(default_factory=ARNConfig)
    v3: V3Config = field(default_factory=V3Config)

    def to_dict(self) -> dict:
        """Plain nested dict (YAML/checkpoint friendly)."""
        return dataclasses.asdict(self)

    @staticmethod
    def from_dict(d: dict, source: str = "config") -> "TrainConfig":
        """Defaults updated by the nested dict ``d``; unknown keys raise ConfigError."""
        cfg = TrainConfig()
        _update(cfg, d or {}, prefix="", source=source)
        validate(cfg, source)
        return cfg

    def with_overrides(self, overrides: typing.Iterable[str]) -> "TrainConfig":
        """A copy with dotted ``key=value`` overrides applied."""
        cfg = TrainConfig.from_dict(self.to_dict())
        for ov in overrides:
            if "=" not in ov:
                raise ConfigError(f"override '{ov}': expected key=value, e.g. optim.lr=2e-4")
            key, raw = ov.split("=", 1)
            _set_dotted(cfg, key.strip(), raw, source="command line")
        validate(cfg, "command line")
        return cfg

    def dump_yaml(self, path: str | Path, header: str = "") -> None:
        """Write the config as commented YAML (loadable by load_config)."""
        Path(path).write_text(commented_yaml(self, header))


def load_config(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> TrainConfig:
    """Defaults <- YAML file ``path`` (if given) <- dotted ``key=value`` overrides."""
    d = {} if path is None else read_yaml_mapping(path, "training config")
    cfg = TrainConfig.from_dict(d, source=str(path))
    return cfg.with_overrides(overrides)


_CHOICES = {
    "model.version": VERSIONS,
    "v2.rt_reduction": ("elementwise", "norm"),
    "v2.rc_mode": ("rot1", "random"),
    "v3.teacher_output": ("depth", "inverse_depth"),
}


def validate(cfg: TrainConfig, source: str = "config") -> None:
    """ConfigError naming the key when a choice-valued key (model.version, v2.rc_mode, ...) is not a choice, or
    the batch size is below 1."""
    for key, choices in _CHOICES.items():
        sec, name = key.split(".")
        val = getattr(getattr(cfg, sec), name)
        if val not in choices:
            raise ConfigError(f"{source}: key '{key}' = {val!r}: expected one of {', '.join(choices)}")
    if cfg.data.kind == "mix":
        if not cfg.data.sources:
            raise ConfigError(f"{source}: key 'data.sources' is empty: data.kind = mix needs a list of sources")
        for i, src in enumerate(cfg.data.sources):
            mix_source(cfg.data, src, i, source)
    for i, f in enumerate(cfg.data.synth_focal):
        if not (isinstance(f, (int, float)) and f > 0):
            raise ConfigError(f"{source}: key 'data.synth_focal[{i}]' = {f!r}: expected fx / width above 0")
    if cfg.optim.batch_size < 1:
        raise ConfigError(f"{source}: key 'optim.batch_size' = {cfg.optim.batch_size}: expected at least 1 snippet "
                          "per batch")


MIX_SHARED = ("width", "height", "static_threshold", "preload")  # data.* keys a mix sets for all its sources
MIX_KINDS = ("sequence", "sc_depth_pl", "synthetic")  # source kinds a mix may hold


def mix_source(d: DataConfig, src, i: int, source: str = "config") -> DataConfig:
    """The DataConfig of mix source i (data.sources[i]): its keys typed like data.*, over the defaults, with the
    mix's shared keys (MIX_SHARED); ConfigError naming data.sources[i].KEY when a key is unknown, shared or bad."""
    key = f"data.sources[{i}]"
    if not isinstance(src, dict) or src.get("kind") not in MIX_KINDS:
        got = src.get("kind") if isinstance(src, dict) else type(src).__name__
        raise ConfigError(f"{source}: key '{key}': expected a mapping with kind {', '.join(MIX_KINDS)} (got {got!r})")
    for k in ("sources", *MIX_SHARED):
        if k in src:
            raise ConfigError(f"{source}: key '{key}.{k}': set by the mix for all its sources (data.{k}); remove it")
    out = DataConfig()
    _update(out, src, key + ".", source)
    for k in MIX_SHARED:
        setattr(out, k, getattr(d, k))
    if out.skip < 1:
        raise ConfigError(f"{source}: key '{key}.skip' = {out.skip}: expected >= 1")
    for j, f in enumerate(out.synth_focal):
        if not (isinstance(f, (int, float)) and f > 0):
            raise ConfigError(f"{source}: key '{key}.synth_focal[{j}]' = {f!r}: expected fx / width above 0")
    return out


def field_comments() -> dict[str, str]:
    """Dotted key -> the comment written beside its field in this file (the config's documentation)."""
    import inspect
    import re

    out = {}
    for sec in dataclasses.fields(TrainConfig):
        cls = type(getattr(TrainConfig(), sec.name))
        src = inspect.getsource(cls)
        for f in dataclasses.fields(cls):
            m = re.search(rf"^\s+{f.name}:[^\n]*?#\s*(.*)$", src, re.M)
            out[f"{sec.name}.{f.name}"] = m.group(1).strip() if m else ""
        out[sec.name] = (cls.__doc__ or "").strip().splitlines()[0]
    return out


def commented_yaml(cfg: "TrainConfig | None" = None, header: str = "") -> str:
    """The config as YAML with every key commented once (the comments of this file)."""
    cfg = cfg or TrainConfig()
    com = field_comments()
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    for sec, vals in cfg.to_dict().items():
        lines.append(f"{sec}:  # {com[sec]}")
        for k, v in vals.items():
            val = yaml.safe_dump(v, default_flow_style=True, width=1000).strip()
            if val.endswith("\n..."):
                val = val[:-4].strip()
            val = val.replace("\n...", "").strip()
            if isinstance(v, str) and val == v and ":" in v:
                val = f'"{v}"'
            lines.append(f"  {k}: {val}  # {com[f'{sec}.{k}']}")
    return "\n".join(lines) + "\n"


def diff_configs(a: TrainConfig, b: TrainConfig) -> list[str]:
    """Dotted keys whose values differ between two configs."""
    out = []
    fa, fb = _flatten(a.to_dict()), _flatten(b.to_dict())
    for k in fa:
        if fa[k] != fb.get(k):
            out.append(k)
    return out


# ---------------------------------------------------------------------------------------------------------------


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flatten(v, prefix + k + "."))
        else:
            out[prefix + k] = v
    return out


def _update(obj, d: dict, prefix: str, source: str) -> None:
    if not isinstance(d, dict):
        raise ConfigError(f"{source}: key '{prefix.rstrip('.') or '<root>'}' expected a mapping")
    names = {f.name: f for f in dataclasses.fields(obj)}
    for k, v in d.items():
        key = prefix + str(k)
        if k not in names:
            raise ConfigError(f"{source}: unknown key '{key}' (known: {', '.join(names)})")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur):
            _update(cur, v, key + ".", source)
        else:
            setattr(obj, k, _coerce(v, names[k], cur, key, source, from_text=False))


def _set_dotted(cfg: TrainConfig, key: str, raw: str, source: str) -> None:
    parts = key.split(".")
    obj = cfg
    for i, part in enumerate(parts):
        names = {f.name: f for f in dataclasses.fields(obj)}
        sub = ".".join(parts[: i + 1])
        if part not in names:
            raise ConfigError(f"{source}: unknown key '{sub}' (known: {', '.join(names)})")
        cur = getattr(obj, part)
        if i == len(parts) - 1:
            if dataclasses.is_dataclass(cur):
                raise ConfigError(f"{source}: key '{sub}' is a section; set one of its keys, e.g. {sub}.<key>=...")
            setattr(obj, part, _coerce(raw, names[part], cur, sub, source, from_text=True))
        else:
            if not dataclasses.is_dataclass(cur):
                raise ConfigError(f"{source}: key '{sub}' is not a section")
            obj = cur


def _coerce(value, f: dataclasses.Field, default, key: str, source: str, from_text: bool):
    """Convert ``value`` to the declared type of field ``f`` (annotation is a string under __future__)."""
    ann = str(f.type)
    optional = "None" in ann
    base = ann.replace("| None", "").replace("None |", "").strip()

    def bad(expected: str):
        return ConfigError(f"{source}: key '{key}' = {value!r}: expected {expected}")

    if from_text and isinstance(value, str):
        if optional and value.strip().lower() in ("none", "null", "~", ""):
            return None
        if base == "str":
            return value
        if base in ("int", "float"):
            try:
                return int(value) if base == "int" else float(value)
            except ValueError:
                raise bad("an integer" if base == "int" else "a number") from None
        try:
            value = yaml.safe_load(value)
        except yaml.YAMLError:
            raise bad(base) from None
    if value is None:
        if optional:
            return None
        raise bad(f"a {base} (not null)")
    if base == "bool":
        if isinstance(value, bool):
            return value
        if isinstance(value, int) and value in (0, 1):
            return bool(value)
        raise bad("true or false")
    if base == "int":
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise bad("an integer")
        return int(value)
    if base == "float":
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise bad("a number")
        return float(value)
    if base == "str":
        if isinstance(value, (int, float)) and not isinstance(value, bool) and key.endswith("frames"):
            raise bad("a quoted string START:STOP:STEP (YAML read it as a number; write \"A:B\")")
        if not isinstance(value, (str, int, float)) or isinstance(value, bool):
            raise bad("a string")
        return str(value)
    if base == "list":
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return [value]
        if not isinstance(value, (list, tuple)):
            raise bad("a list, e.g. [1, 2, 3]")
        return list(value)
    raise bad(base)  # pragma: no cover - every field type is handled above
