"""Bad input on the command line: one clear line naming the path / flag / key and what was expected, never a
traceback, and a run whose viewer fails still writes its trajectory."""

from __future__ import annotations

import json

import numpy as np
import pytest

from _room_video import room_video

from pseudo_rgbd.cli.main import main
from pseudo_rgbd.errors import ConfigError, TrajectoryError
from pseudo_rgbd.eval.kitti_odometry import evaluate_kitti
from pseudo_rgbd.io.trajectory import Trajectory, write_kitti
from pseudo_rgbd.paths import MODELS_DIR
from pseudo_rgbd.slam.config import SlamConfig


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """A 12-frame synthetic room video with its cam.yaml and exact groundtruth.txt."""
    return room_video(tmp_path_factory, 12)


def _run(video, tmp_path, *extra):
    return main(["run", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"), "--no-progress",
                 "--no-dense", "--rerun", "off", "--out", str(tmp_path / "out"), *extra])


def test_out_that_is_a_file_is_named(video, tmp_path, capsys):
    f = tmp_path / "a_file"
    f.write_text("x")
    assert main(["run", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"), "--no-dense", "--rerun",
                 "off", "--out", str(f)]) == 1
    assert f"{f}: exists and is not a folder" in capsys.readouterr().err
    assert main(["synth", "room", "--out", str(f / "sub"), "--frames", "3"]) == 1
    assert f"{f / 'sub'}: a part of this path is a file" in capsys.readouterr().err
    assert main(["run", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"), "--config", str(tmp_path)]) == 1
    assert f"{tmp_path}: is a folder (expected a file)" in capsys.readouterr().err


def test_a_frame_selection_that_picks_nothing_is_an_error(video, tmp_path, capsys):
    for spec in ("5:2", "0:0", "100:200"):
        assert _run(video, tmp_path, f"--frames={spec}") == 1
        err = capsys.readouterr().err
        assert f"--frames '{spec}': selects none of the 12 frames" in err and "video.mp4" in err
    assert not (tmp_path / "out" / "trajectory.tum").exists()


@pytest.mark.parametrize("kv, key", [("n_features=-5", "n_features"), ("scale_factor=1.0", "scale_factor"),
                                     ("n_levels=0", "n_levels"), ("tracking_width=7", "tracking_width"),
                                     ("bf=-40", "bf"), ("grid_cell=0", "grid_cell"),
                                     ("pose_opt_rounds=0", "pose_opt_rounds")])
def test_out_of_range_slam_settings_are_rejected_by_name(video, tmp_path, capsys, kv, key):
    assert _run(video, tmp_path, "--set", kv) == 1
    err = capsys.readouterr().err
    assert f"key '{key}' = " in err and "expected" in err


def test_out_of_range_slam_settings_raise_by_name():
    with pytest.raises(ConfigError, match="'match_ratio' = 1.5: expected a ratio in"):
        SlamConfig.from_dict({"match_ratio": 1.5})


def test_viewer_that_is_not_running_loses_no_output(video, tmp_path, capsys):
    rc = main(["run", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"), "--no-progress", "--no-dense",
               "--frames", "0:6", "--rerun", "connect", "--rerun-url", "rerun+http://127.0.0.1:1/proxy",
               "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert rc == 1
    assert "--rerun connect: the recording could not be sent to the Rerun viewer at rerun+http://127.0.0.1:1" in err
    run = json.loads((tmp_path / "out" / "run.json").read_text())
    assert run["frames"] == 6 and len(run["errors"]) == 1 and run["errors"][0].startswith("rerun viewer failed")
    lines = [x for x in (tmp_path / "out" / "trajectory.tum").read_text().splitlines() if not x.startswith("#")]
    assert len(lines) == run["frames"] and run["tracked"] > 0


def test_rerun_flags_are_named_as_the_cli_spells_them(video, tmp_path, capsys):
    assert _run(video, tmp_path, "--rerun-url", "rerun+http://127.0.0.1:9876/proxy") == 1
    assert "--rerun-url rerun+http://127.0.0.1:9876/proxy: only used with --rerun connect (got --rerun off)" in \
        capsys.readouterr().err
    args = ["run", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"), "--no-dense", "--out",
            str(tmp_path / "o2"), "--rerun", "connect"]
    assert main(args) == 1
    assert "--rerun connect: expected the viewer's URL in --rerun-url" in capsys.readouterr().err
    assert main([*args, "--rerun-url", "notaurl"]) == 1
    assert "--rerun-url notaurl: not a Rerun viewer URL" in capsys.readouterr().err


def test_model_paths_say_what_is_wrong(video, tmp_path, capsys):
    assert _run(video, tmp_path, "--model", str(MODELS_DIR / "7scenes" / "depth.onnx")) == 1
    assert "depth.onnx: is a file; expected the folder that holds depth.onnx and model.json" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert _run(video, tmp_path, "--model", str(tmp_path / "empty")) == 1
    assert "model.json not found" in capsys.readouterr().err
    no_pose = tmp_path / "no_pose"
    no_pose.mkdir()
    for name in ("depth.onnx", "model.json"):
        (no_pose / name).write_bytes((MODELS_DIR / "7scenes" / name).read_bytes())
    assert _run(video, tmp_path, "--model", str(no_pose), "--motion", "pose_net") == 1
    assert "--motion pose_net: model folder" in capsys.readouterr().err
    assert _run(video, tmp_path, "--model", str(no_pose)) == 0  # the preset's pose_net: constant velocity, said so
    assert f"warning: model folder {no_pose} has no pose network (pose.onnx)" in capsys.readouterr().err
    (no_pose / "depth.onnx").write_bytes((MODELS_DIR / "7scenes" / "depth.onnx").read_bytes()[:1000])  # truncated
    assert _run(video, tmp_path, "--model", str(no_pose)) == 1
    err = capsys.readouterr().err
    assert "depth.onnx: cannot be loaded by onnxruntime" in err and "Traceback" not in err
    (no_pose / "model.json").write_text('{"format": ')
    assert _run(video, tmp_path, "--model", str(no_pose)) == 1
    assert "model.json: not valid JSON" in capsys.readouterr().err


def test_adapt_needs_a_positive_budget_and_overrides_may_follow_the_options(video, tmp_path, capsys):
    for minutes in ("0", "-1", "inf"):
        assert main(["adapt", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"), "--init",
                     str(MODELS_DIR / "7scenes"), "--minutes", minutes, "--out", str(tmp_path / "ad")]) == 1
        assert f"adapt --minutes {float(minutes)}: expected a time budget above 0 minutes" in capsys.readouterr().err
        assert not (tmp_path / "ad").exists()
    # KEY=VALUE after the options reaches the config (and its check of the keys)
    assert main(["train", "--out", str(tmp_path / "tr"), "optim.lr=1e-4", "--fresh", "optim.bogus=1"]) == 1
    assert "unknown key 'optim.bogus'" in capsys.readouterr().err
    assert main(["adapt", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"), "--init",
                 str(MODELS_DIR / "7scenes"), "--minutes", "0.01", "--out", str(tmp_path / "ad"),
                 "optim.bogus=2"]) == 1
    assert "unknown key 'optim.bogus'" in capsys.readouterr().err
    assert not (tmp_path / "ad").exists()
    with pytest.raises(SystemExit):
        main(["train", "--out", str(tmp_path / "tr"), "--bogus"])
    assert "unrecognized arguments: --bogus" in capsys.readouterr().err


def test_eval_ate_names_the_plot_suffix_and_a_clock_mismatch(video, tmp_path, capsys):
    gt = video / "groundtruth.txt"
    assert main(["eval", "ate", "--ref", str(gt), "--est", str(gt), "--plot", str(tmp_path / "p.xyz")]) == 1
    assert "--plot" in (err := capsys.readouterr().err) and "expected an image file name ending in .png" in err
    assert not (tmp_path / "p.xyz").exists()
    from pseudo_rgbd.io.trajectory import read_tum

    write_kitti(tmp_path / "est.kitti", read_tum(gt))  # no timestamps: poses count 0, 1, 2, ...
    assert main(["eval", "ate", "--ref", str(gt), "--est", str(tmp_path / "est.kitti")]) == 1
    err = capsys.readouterr().err
    assert "is in TUM format and --est" in err and "a KITTI-format file has no timestamps" in err
    # clocks that barely meet (the estimate starts where the reference ends): too few poses associate
    from pseudo_rgbd.eval.ate import ate

    traj = read_tum(gt)
    shifted = Trajectory(traj.stamps + (traj.stamps[10] - traj.stamps[0]), traj.poses)
    with pytest.raises(TrajectoryError, match="only 2 of 12 reference / 12 estimated poses associate by timestamp"):
        ate(traj, shifted)


def test_eval_kitti_flags_a_partial_estimate_and_writes_null_without_segments(tmp_path, capsys):
    n = 60
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n) * 1.0  # 1 m a frame: 59 m, no 100 m segment
    (tmp_path / "gt").mkdir()
    (tmp_path / "est").mkdir()
    write_kitti(tmp_path / "gt" / "00.txt", Trajectory(np.arange(n, dtype=float), poses))
    write_kitti(tmp_path / "est" / "00.txt", Trajectory(np.arange(20, dtype=float), poses[:20]), indexed=True)
    assert main(["eval", "kitti", "--gt-dir", str(tmp_path / "gt"), "--est-dir", str(tmp_path / "est"),
                 "--json", str(tmp_path / "k.json")]) == 0
    out = capsys.readouterr().out
    assert "the estimate has 20 of the 60 ground-truth frames" in out and "(null in --json)" in out
    r = json.loads((tmp_path / "k.json").read_text())["sequences"]["00"]
    assert r["t_err"] is None and r["r_err"] is None and r["frames"] == 20 and r["gt_frames"] == 60
    assert r["ate"] == pytest.approx(0.0, abs=1e-9)
    full = evaluate_kitti(Trajectory(np.arange(n, dtype=float), poses), Trajectory(np.arange(n, dtype=float), poses))
    assert full.num_frames == full.gt_frames == n


def test_synth_and_eval_depth_reject_what_cannot_work(video, tmp_path, capsys):
    for fx in ("0", "-100"):
        assert main(["synth", "room", "--out", str(tmp_path / "s"), "--frames", "3", "--fx", fx]) == 1
        assert f"fx = {float(fx)}, expected a positive focal length in pixels" in capsys.readouterr().err
    assert main(["synth", "room", "--out", str(tmp_path / "s"), "--size", "100000x100000"]) == 1
    assert "size 100000x100000, expected 8x8 to 4096x4096" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
    assert main(["eval", "depth", "--model", str(MODELS_DIR / "7scenes"), "--data", str(video / "video.mp4"),
                 "--frames", "0:3"]) == 1
    assert "video.mp4 has no depth maps (the ground truth)" in capsys.readouterr().err
    assert main(["eval", "depth", "--model", str(MODELS_DIR / "7scenes"), "--data", str(video / "video.mp4"),
                 "--outside"]) == 1
    assert "--outside: expected --mask-dir DIR" in capsys.readouterr().err


def test_a_model_of_a_newer_format_is_refused(tmp_path):
    from pseudo_rgbd.errors import ModelError
    from pseudo_rgbd.learning.onnx_model import MODEL_FORMAT_VERSION, load_model

    m = tmp_path / "m"
    m.mkdir()
    (m / "depth.onnx").write_bytes((MODELS_DIR / "7scenes" / "depth.onnx").read_bytes())
    meta = json.loads((MODELS_DIR / "7scenes" / "model.json").read_text())
    assert meta["format_version"] == MODEL_FORMAT_VERSION  # the shipped models load (other tests run them)
    newer = MODEL_FORMAT_VERSION + 1
    (m / "model.json").write_text(json.dumps({**meta, "format_version": newer}))
    with pytest.raises(ModelError, match=f"field 'format_version' = {newer}: expected an integer from 1 to "
                                         f"{MODEL_FORMAT_VERSION}"):
        load_model(m)


def test_one_frame_spec_over_scenes_of_any_length_may_select_nothing_in_a_short_one():
    from pseudo_rgbd.errors import SequenceError
    from pseudo_rgbd.io.frame import parse_frames

    assert parse_frames("100:200", 40, allow_empty=True) == range(0)
    with pytest.raises(SequenceError, match="selects none of the 40 frames"):
        parse_frames("100:200", 40)
    assert parse_frames("0:10", 0) == range(0)  # an empty sequence is reported by its reader, not here
