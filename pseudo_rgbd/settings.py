"""One config tree: a preset YAML (configs/presets/NAME.yaml) with the sections ``slam``, ``loop``, ``dense`` and
``viz``, each a flat mapping of the keys of its dataclass (SlamConfig, LoopConfig, DenseConfig, VizConfig; every key
with its default and meaning in docs/CONFIG.md). A preset names only what differs from the dataclass defaults, and
may start from another preset (``base: indoor``). ``--set section.key=value`` overrides one key; a key without a
section is accepted where exactly one section has it."""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass
from pathlib import Path

from .dense.tsdf import DenseConfig
from .errors import ConfigError
from .flat_config import parse_key_values, read_yaml_mapping
from .paths import CONFIGS_DIR, PRESETS
from .slam.config import SlamConfig
from .slam.loop.config import LoopConfig
from .viz.rerun_logger import VizConfig

SECTIONS = {"slam": SlamConfig, "loop": LoopConfig, "dense": DenseConfig, "viz": VizConfig}
PRESET_ALIASES = {"tum": "indoor", "kitti": "driving"}  # the names of the configs/slam/*.yaml they replace
DRIVING_MIN_ASPECT = 2.5  # auto preset: an input without a dataset kind is 'driving' when width / height >= this
                          # (KITTI's cropped 1241x376 is 3.3; 4:3 and 16:9 video stay 'indoor': pass --preset driving)


@dataclass
class Settings:
    """Every setting of a run, by section, and the preset they came from (``load_settings`` makes one)."""

    slam: SlamConfig
    loop: LoopConfig
    dense: DenseConfig
    viz: VizConfig
    preset: str  # the preset's name, or the path of a preset file

    def replace(self, **kw) -> "Settings":
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        """{preset, slam: {...}, loop: {...}, dense: {...}, viz: {...}} (run.json's ``config``)."""
        return {"preset": self.preset, **{s: dataclasses.asdict(getattr(self, s)) for s in SECTIONS}}


def preset_path(name: str) -> Path:
    """configs/presets/NAME.yaml of a preset name (or an old alias); ConfigError for an unknown name."""
    name = PRESET_ALIASES.get(name, name)
    if name not in PRESETS:
        raise ConfigError(f"preset '{name}': expected one of {', '.join(PRESETS)} or a preset YAML file")
    return CONFIGS_DIR / "presets" / f"{name}.yaml"


def _preset_layers(preset: str | Path, seen: tuple = ()) -> list[tuple[str, dict]]:
    """[(source, {section: mapping})] from the innermost base to ``preset`` (a name or a YAML path)."""
    text = str(preset)
    is_path = isinstance(preset, Path) or text.endswith((".yaml", ".yml")) or "/" in text
    path = Path(preset) if is_path else preset_path(text)
    if path.resolve() in seen:
        raise ConfigError(f"{path}: field 'base': presets include each other")
    d = read_yaml_mapping(path, "preset")
    unknown = sorted(set(d) - set(SECTIONS) - {"base"})
    if unknown:
        raise ConfigError(f"{path}: unknown section '{unknown[0]}' (expected base, {', '.join(SECTIONS)}; "
                          "a flat SLAM YAML goes under 'slam:')")
    for s in SECTIONS:
        if not isinstance(d.get(s) or {}, dict):
            raise ConfigError(f"{path}: section '{s}': expected a mapping of key: value")
    layers = _preset_layers(d["base"], seen + (path.resolve(),)) if d.get("base") else []
    return layers + [(str(path), {s: d.get(s) or {} for s in SECTIONS})]


def route_overrides(items, source: str = "--set") -> dict[str, dict]:
    """['section.key=value' | 'key=value', ...] -> {section: {key: value}}; a key without a section goes to the one
    section that has it (a note says so on stderr), and an unknown or ambiguous key raises ConfigError."""
    names = {s: {f.name for f in dataclasses.fields(c)} for s, c in SECTIONS.items()}
    out: dict[str, dict] = {s: {} for s in SECTIONS}
    for k, v in parse_key_values(items, source).items():
        sec, _, key = k.partition(".")
        if key and sec in SECTIONS:
            out[sec][key] = v
            continue
        owners = [s for s in SECTIONS if k in names[s]]
        if len(owners) != 1:
            why = f"in sections {' and '.join(owners)}" if owners else "in no section"
            raise ConfigError(f"{source} {k}: key {why}; write SECTION.{k} (sections: {', '.join(SECTIONS)})")
        if owners[0] != "slam":
            print(f"note: {source} {k}: read as {owners[0]}.{k}", file=sys.stderr)
        out[owners[0]][k] = v
    return out


def load_settings(preset: str | Path = "indoor", overrides=()) -> Settings:
    """The settings of ``preset`` (a name of PRESETS or a YAML path) with ``--set`` overrides applied."""
    layers = _preset_layers(preset) + [("--set", route_overrides(list(overrides)))]
    merged: dict[str, dict] = {s: {} for s in SECTIONS}
    sources = []
    for src, secs in layers:
        if any(secs.values()):
            sources.append(src)
        for s in SECTIONS:
            merged[s].update(secs[s])
    src = " + ".join(sources) or str(preset)
    sections = {s: cls.from_dict(merged[s], f"{src} {s}") for s, cls in SECTIONS.items()}
    return Settings(**sections, preset=PRESET_ALIASES.get(str(preset), str(preset)))


def auto_preset(seq, camera) -> tuple[str, str]:
    """(preset name, why) for an input: its dataset's kind (KITTI: driving), else the calibration's aspect ratio."""
    if type(seq).__name__ == "KittiSequence":
        return "driving", "a KITTI sequence"
    w, h = camera.width, camera.height
    if h and w / h >= DRIVING_MIN_ASPECT:
        return "driving", f"a {w}x{h} image, wider than {DRIVING_MIN_ASPECT:g}:1"
    return "indoor", f"a {w}x{h} image; --preset driving for dashcam video"
