"""Loading flat dataclass configs (SLAM, loop closing) from YAML with typed, named errors."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import yaml

from .errors import ConfigError


def fill_flat_dataclass(cls, d: dict | None, source: str, base=None, nullable: tuple = ()):
    """An instance of the flat dataclass ``cls`` (a copy of ``base``, default ``cls()``) with the keys of ``d``
    set, each coerced to its default's type; keys in ``nullable`` are floats or None.

    Unknown keys and values of the wrong type raise ConfigError naming ``source`` and the key.
    """
    cfg = dataclasses.replace(base) if base is not None else cls()
    names = {f.name for f in dataclasses.fields(cls)}
    for k, v in (d or {}).items():
        if k not in names:
            raise ConfigError(f"{source}: unknown key '{k}' (expected one of {', '.join(sorted(names))})")
        default = getattr(cfg, k)
        try:
            if k in nullable:
                v = None if v is None else float(v)
            elif isinstance(default, bool):
                if not isinstance(v, bool):
                    raise ValueError
            elif isinstance(default, int):
                if isinstance(v, bool) or float(v) != int(v):
                    raise ValueError
                v = int(v)
            elif isinstance(default, float):
                v = float(v)
            elif isinstance(default, str):
                v = str(v)
        except (TypeError, ValueError):
            raise ConfigError(f"{source}: key '{k}': expected {type(default).__name__}, got {v!r}") from None
        setattr(cfg, k, v)
    return cfg


def read_yaml_mapping(path: str | Path, what: str) -> dict:
    """The key: value mapping of a YAML file; ConfigError naming the file when missing or malformed."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: {what} not found")
    try:
        d = yaml.safe_load(p.read_text()) or {}
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: invalid YAML ({e.__class__.__name__})") from None
    if not isinstance(d, dict):
        raise ConfigError(f"{p}: expected a mapping of key: value")
    return d


def parse_key_values(items, source: str = "--set") -> dict:
    """['key=value', ...] -> {key: YAML-parsed value}; a malformed item raises ConfigError naming it."""
    out = {}
    for it in items or ():
        if "=" not in it:
            raise ConfigError(f"{source} '{it}': expected KEY=VALUE")
        k, v = it.split("=", 1)
        try:
            out[k.strip()] = yaml.safe_load(v)
        except yaml.YAMLError as e:
            raise ConfigError(f"{source} '{it}': value is not valid YAML ({e})") from None
    return out
