"""The one config tree: presets with sections (configs/presets/*.yaml), --set SECTION.KEY routing, the auto preset."""

from __future__ import annotations

import dataclasses

import pytest
import yaml

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.paths import CONFIGS_DIR
from pseudo_rgbd.settings import PRESETS, SECTIONS, auto_preset, load_settings, preset_path


@pytest.mark.parametrize("name", PRESETS)
def test_each_shipped_preset_loads_and_names_only_keys_it_changes(name):
    st = load_settings(name)
    assert st.preset == name
    d = yaml.safe_load(preset_path(name).read_text())
    base = load_settings(d["base"]) if d.get("base") else None
    for sec, cls in SECTIONS.items():
        keys = d.get(sec) or {}
        assert set(keys) <= {f.name for f in dataclasses.fields(cls)}, (name, sec)
        ref = getattr(base, sec) if base else cls()
        for k in keys:  # a key a preset lists differs from what it would be without it
            assert getattr(getattr(st, sec), k) != getattr(ref, k), (name, sec, k)
    assert sorted(p.stem for p in (CONFIGS_DIR / "presets").glob("*.yaml")) == sorted(PRESETS)


def test_driving_differs_from_indoor_where_driving_needs_it():
    indoor, driving = load_settings("indoor"), load_settings("driving")
    assert driving.dense.depth_max == 30.0 and indoor.dense.depth_max == 4.0
    assert driving.slam.n_features == 2000 and indoor.slam.n_features == 1000
    assert driving.loop == indoor.loop and driving.viz == indoor.viz
    assert load_settings("kitti") == driving.replace(preset="driving")  # the old name of the driving preset


def test_set_routes_keys_to_sections_and_refuses_ambiguous_or_unknown_ones(capsys):
    st = load_settings("indoor", ["slam.bf=60", "loop.consistency=3", "dense.voxel_size=0.05", "viz.depth_every=2",
                                  "n_features=1500", "sdf_trunc=0.2"])
    assert (st.slam.bf, st.loop.consistency, st.dense.voxel_size, st.viz.depth_every) == (60, 3, 0.05, 2)
    assert st.slam.n_features == 1500 and st.dense.sdf_trunc == 0.2
    assert "read as dense.sdf_trunc" in capsys.readouterr().err  # a flat key outside slam is named
    with pytest.raises(ConfigError, match="min_inliers: key in sections slam and loop"):
        load_settings("indoor", ["min_inliers=3"])
    assert load_settings("indoor", ["loop.min_inliers=3"]).loop.min_inliers == 3
    with pytest.raises(ConfigError, match="no_such_key: key in no section"):
        load_settings("indoor", ["no_such_key=1"])
    with pytest.raises(ConfigError, match="unknown key 'nope'"):
        load_settings("indoor", ["loop.nope=1"])
    with pytest.raises(ConfigError, match="'depth_every' = 0: expected a positive integer"):
        load_settings("indoor", ["viz.depth_every=0"])
    with pytest.raises(ConfigError, match="preset 'car': expected one of indoor, driving, synthetic"):
        load_settings("car")


def test_a_users_preset_file_starts_from_a_base_and_is_checked(tmp_path):
    own = tmp_path / "mine.yaml"
    own.write_text("base: driving\nslam:\n  bf: 20\nloop:\n  min_keyframes: 25\n")
    st = load_settings(own)
    assert st.slam.bf == 20 and st.loop.min_keyframes == 25 and st.dense.depth_max == 30.0  # from driving
    assert st.slam.n_features == 2000
    flat = tmp_path / "flat.yaml"
    flat.write_text("bf: 20\n")
    with pytest.raises(ConfigError, match=r"flat.yaml: unknown section 'bf'.*under 'slam:'"):
        load_settings(flat)
    loop = tmp_path / "a.yaml"
    loop.write_text(f"base: {loop}\n")
    with pytest.raises(ConfigError, match="include each other"):
        load_settings(loop)


def test_auto_preset_follows_the_dataset_kind_then_the_image_shape():
    class KittiSequence:  # the reader's class name is what counts
        pass

    cam = Camera(500, 500, 320, 240, 640, 480)
    assert auto_preset(KittiSequence(), cam)[0] == "driving"
    assert auto_preset(object(), cam)[0] == "indoor"
    assert auto_preset(object(), Camera(718, 718, 607, 185, 1241, 376))[0] == "driving"
    assert auto_preset(object(), Camera(900, 900, 960, 540, 1920, 1080))[0] == "indoor"  # 16:9: --preset driving


@pytest.mark.parametrize("command", [["run", "in.mp4"], ["bench", "kitti", "--root", "r"]])
def test_every_repeated_set_is_kept(command):
    # `--set a=1 --set b=2` once dropped a=1 silently (argparse keeps the last occurrence unless it extends)
    from pseudo_rgbd.cli.main import build_parser

    args = build_parser().parse_args(command + ["--set", "slam.bf=60", "slam.th_depth=20",
                                                "--set", "dense.voxel_size=0.05"])
    assert args.set == ["slam.bf=60", "slam.th_depth=20", "dense.voxel_size=0.05"]
    assert build_parser().parse_args(command).set == []
