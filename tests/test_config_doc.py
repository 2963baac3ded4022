"""docs/CONFIG.md is generated from the config classes (tools/config_doc.py): it must list every key with its
current default and meaning."""

import dataclasses
import importlib.util
from pathlib import Path

from pseudo_rgbd.slam.config import SlamConfig
from pseudo_rgbd.slam.loop.config import LoopConfig

ROOT = Path(__file__).resolve().parent.parent


def _tool():
    spec = importlib.util.spec_from_file_location("config_doc", ROOT / "tools" / "config_doc.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_config_md_is_current():
    text = _tool().render()
    assert (ROOT / "docs" / "CONFIG.md").read_text() == text, "docs/CONFIG.md is stale: run tools/config_doc.py"


def test_every_slam_and_loop_key_has_a_default_and_a_meaning():
    tool = _tool()
    text = tool.render()
    for cls in (SlamConfig, LoopConfig):
        table = tool._table(cls, ranges=tool.slam_ranges() if cls is SlamConfig else None)
        assert "\n".join(table) in text
        rows = {r.split("|")[1].strip().strip("`"): r.split("|") for r in table if r.startswith("| `")}
        for f in dataclasses.fields(cls):
            r = rows[f.name]
            assert r[2].strip() == (repr(f.default) if isinstance(f.default, str) else str(f.default))
            assert r[4].strip(), f"{f.name}: no comment beside the field"
        if cls is SlamConfig:
            assert rows["n_features"][3].strip() == "at least 1 feature"  # the range the loader checks
