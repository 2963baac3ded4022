"""Training config: defaults, YAML files, dotted overrides, errors naming the key."""

from __future__ import annotations

import re

import numpy as np
import pytest
import yaml

from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.learning.config import TrainConfig, commented_yaml, diff_configs, field_comments, load_config
from pseudo_rgbd.paths import CONFIGS_DIR

# the shipped configs (drafts of other issues, e.g. 7scenes-v2.yaml, need keys the loader does not have yet)
TRAIN_CONFIGS = [CONFIGS_DIR / "train" / f"{n}.yaml" for n in ("default", "7scenes-v1", "kitti", "synthetic", "general")]


def test_overrides_are_typed_by_the_default():
    cfg = TrainConfig().with_overrides(
        ["optim.lr=2e-4", "data.frames=1:30", "data.skip=5", "augment.enabled=false", "data.synth_seeds=[4, 5]",
         "data.calib=none", "train.max_minutes=70"])
    assert cfg.optim.lr == pytest.approx(2e-4) and isinstance(cfg.optim.lr, float)
    assert cfg.data.frames == "1:30"  # stays a string (YAML would read 1:30 as 90)
    assert cfg.data.skip == 5 and isinstance(cfg.data.skip, int)
    assert cfg.augment.enabled is False
    assert cfg.data.synth_seeds == [4, 5]
    assert cfg.data.calib is None
    assert cfg.train.max_minutes == 70.0
    assert sorted(diff_configs(TrainConfig(), cfg)) == sorted(
        ["optim.lr", "data.frames", "data.skip", "augment.enabled", "data.synth_seeds", "train.max_minutes"])
    # the default is untouched (overrides return a copy)
    assert TrainConfig().optim.lr == 1e-4


@pytest.mark.parametrize("override, key", [
    ("optim.lrr=1", "optim.lrr"), ("foo.bar=1", "foo"), ("model.width.x=1", "model.width"),
])
def test_unknown_key_is_named(override, key):
    with pytest.raises(ConfigError, match=re.escape(f"'{key}'")):
        TrainConfig().with_overrides([override])


@pytest.mark.parametrize("override, expected", [
    ("optim.lr=fast", "a number"), ("optim.batch_size=2.5", "an integer"), ("augment.enabled=maybe", "true or false"),
    ("optim=3", "section"), ("optim.lr", "key=value"), ("data.skip=none", "an integer"),
])
def test_bad_values_raise(override, expected):
    with pytest.raises(ConfigError, match=expected):
        TrainConfig().with_overrides([override])


def test_yaml_file_then_overrides(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("optim:\n  lr: 5.0e-4\n  batch_size: 8\ndata:\n  frames: \"0:800\"\n")
    cfg = load_config(p, ["optim.batch_size=2"])
    assert cfg.optim.lr == pytest.approx(5e-4) and cfg.optim.batch_size == 2 and cfg.data.frames == "0:800"
    p.write_text("optim:\n  lr: 1.0e-4\n  momentum: 0.9\n")
    with pytest.raises(ConfigError, match=r"'optim\.momentum'") as e:
        load_config(p)
    assert str(p) in str(e.value)
    p.write_text("data:\n  frames: 1:30\n")  # unquoted: YAML 1.1 sexagesimal integer 90
    with pytest.raises(ConfigError, match="quoted"):
        load_config(p)
    with pytest.raises(ConfigError, match="not found"):
        load_config(tmp_path / "missing.yaml")


def test_commented_yaml_round_trips_and_comments_every_key():
    cfg = TrainConfig().with_overrides(["data.frames=0:800", "optim.lr=3e-4", "data.calib=cam.yaml"])
    text = commented_yaml(cfg)
    assert TrainConfig.from_dict(yaml.safe_load(text)) == cfg
    com = field_comments()
    assert all(com[k] for k in com), [k for k in com if not com[k]]  # every field documented in config.py
    key_lines = [ln for ln in text.splitlines() if re.match(r"^\s*\w+:", ln)]
    assert len(key_lines) == len(com) and all(" # " in ln for ln in key_lines)


def test_default_yaml_matches_the_code():
    text = (CONFIGS_DIR / "train" / "default.yaml").read_text()
    assert TrainConfig.from_dict(yaml.safe_load(text)) == TrainConfig()
    body = "".join(ln + "\n" for ln in text.splitlines() if not ln.startswith("#"))
    assert body == commented_yaml()  # regenerate with commented_yaml() after changing config.py


@pytest.mark.parametrize("path", TRAIN_CONFIGS, ids=[p.name for p in TRAIN_CONFIGS])
def test_shipped_configs_load_and_comment_each_key_once(path):
    cfg = load_config(path)
    assert cfg.data.width % 32 == 0 and cfg.data.height % 32 == 0
    seen = []
    section = None
    list_indent = None  # inside a list of mappings (data.sources): its items are documented by their own comments
    for ln in path.read_text().splitlines():
        if list_indent is not None and (len(ln) - len(ln.lstrip()) > list_indent or not ln.strip()):
            assert "#" in ln or not ln.strip() or ln.rstrip().endswith(","), f"{path.name}: list item without comment"
            continue
        list_indent = None
        m = re.match(r"^(\s*)(\w+):", ln)
        if not m:
            continue
        if not m.group(1):
            section = m.group(2)
            continue
        if ln.split("#")[0].strip().endswith(":"):
            list_indent = len(m.group(1))
        key = f"{section}.{m.group(2)}"
        assert "#" in ln, f"{path.name}: key {key} has no comment"
        seen.append(key)
    assert len(seen) == len(set(seen)), f"{path.name}: a key appears twice"


def test_mix_of_sources_builds_each_with_its_own_settings():
    from pseudo_rgbd.learning import data as D
    from pseudo_rgbd.learning.config import validate
    from pseudo_rgbd.synth import generate

    src = [{"kind": "synthetic", "synth_kind": "room", "synth_frames": 6, "synth_seeds": [1, 2], "skip": 1,
            "synth_val_seed": 100, "synth_focal": [0.5, 1.0]},
           {"kind": "synthetic", "synth_kind": "street", "synth_frames": 8, "synth_seeds": [3], "skip": 2,
            "synth_val_seed": 101}]
    cfg = TrainConfig.from_dict({"data": {"kind": "mix", "width": 64, "height": 64, "static_threshold": 0,
                                          "sources": src}, "val": {"max_snippets": 2}})
    with pytest.raises(ConfigError, match="needs the scene generator"):
        D.build_data(cfg)  # learning/ does not import the generator: the caller hands it in
    td = D.build_data(cfg, generate=generate)
    stores = td.train.stores
    assert [s.name for s in stores] == ["synth:room:seed=1:moving=0", "synth:room:seed=2:moving=0",
                                        "synth:street:seed=3:moving=0"]
    assert [s.camera.fx for s in stores] == [32.0, 64.0, 0.78125 * 64]  # synth_focal cycles over the seeds
    per_store = np.bincount([i for i, _ in td.train.snippets])
    assert per_store.tolist() == [4, 4, 4]  # k = 1 in the rooms (6 frames), k = 2 in the street (8 frames)
    assert len(td.val.snippets) == 4 and len(td.depth_items) == 4  # each source's validation seed, exact depth
    bad = TrainConfig()
    bad.data.kind = "mix"
    with pytest.raises(ConfigError, match="data.sources' is empty"):
        validate(bad)
    for src, msg in [({"kind": "synthetic", "width": 32}, r"data.sources\[0\].width': set by the mix"),
                     ({"kind": "mix"}, r"data.sources\[0\]': expected a mapping with kind .* \(got 'mix'\)"),
                     ({"kind": "sequence", "frames": 90}, r"data.sources\[0\].frames' = 90: expected a quoted string"),
                     ({"kind": "sequence", "skip": 0}, r"data.sources\[0\].skip' = 0: expected >= 1"),
                     ({"kind": "synthetic", "bogus": 1}, r"unknown key 'data.sources\[0\].bogus'"),
                     ({"kind": "synthetic", "synth_focal": [0.5, 0]}, r"data.sources\[0\].synth_focal\[1\]' = 0")]:
        bad.data.sources = [src]
        with pytest.raises(ConfigError, match=msg):
            validate(bad)
