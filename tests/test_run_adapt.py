"""`run --adapt MINUTES`: test-time adaptation on the input before tracking, reused by a second run; the
default model of each input kind."""

from __future__ import annotations

import json

import pytest
from _room_video import room_video

from pseudo_rgbd.api import GENERAL_MODEL, default_model_dir
from pseudo_rgbd.cli.main import main
from pseudo_rgbd.io.sequences import open_sequence
from pseudo_rgbd.paths import MODELS_DIR


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    """A 16-frame synthetic room video (320x240) with its cam.yaml."""
    return room_video(tmp_path_factory, 16)


def _run(video, out, *extra):
    return main(["run", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"), "--model",
                 str(MODELS_DIR / "synthetic"), "--out", str(out), "--no-progress", "--no-dense", "--rerun", "off",
                 "--no-loop", *extra])


def test_adapt_in_run_trains_writes_and_reuses_the_adapted_model(video, tmp_path):
    out = tmp_path / "run"
    assert _run(video, out, "--adapt", "0.02") == 0
    model = out / "adapted_model"
    for name in ("depth.onnx", "pose.onnx", "model.json", "weights.pt", "adapt.json"):
        assert (model / name).is_file(), name
    info = json.loads((out / "run.json").read_text())
    assert info["model"] == str(model)
    first = info["adapt"]
    assert first["reused"] is False and first["iterations"] >= 1 and first["stop_reason"] == "max_minutes"
    assert first["input"] == str((video / "video.mp4").resolve())
    assert first["init"] == str((MODELS_DIR / "synthetic").resolve())
    meta = json.loads((model / "model.json").read_text())
    assert meta["training"]["config"]["data"]["path"] == str(video / "video.mp4")  # trained on the input itself
    assert first["depth_unit_scale"] == meta.get("depth_unit_scale", 1.0) > 0  # run.json says the model.json's units
    assert info["frames"] == 16
    stamp = (model / "depth.onnx").stat().st_mtime_ns

    # the same input, model and budget: the adapted model is reused, not trained again
    assert _run(video, out, "--adapt", "0.02") == 0
    again = json.loads((out / "run.json").read_text())["adapt"]
    assert again["reused"] is True and again["iterations"] == first["iterations"]
    assert (model / "depth.onnx").stat().st_mtime_ns == stamp

    # a model adapted before adapt kept its init's depth units (a record without depth_unit_scale) is not reused
    rec = json.loads((model / "adapt.json").read_text())
    del rec["depth_unit_scale"]
    (model / "adapt.json").write_text(json.dumps(rec))
    assert _run(video, out, "--adapt", "0.02") == 0
    redo = json.loads((out / "run.json").read_text())["adapt"]
    assert redo["reused"] is False and redo["depth_unit_scale"] > 0
    assert "depth_unit_scale" in json.loads((model / "adapt.json").read_text())

    # another budget adapts again (its own checkpoint folder), and a changed input is not reused either
    assert _run(video, out, "--adapt", "0.04") == 0
    more = json.loads((out / "run.json").read_text())["adapt"]
    assert more["reused"] is False and more["iterations"] >= 1 and more["minutes"] == 0.04
    assert len(list(out.glob("adapt_work-*"))) == 2
    (video / "video.mp4").touch()
    assert _run(video, out, "--adapt", "0.04") == 0
    assert json.loads((out / "run.json").read_text())["adapt"]["reused"] is False


def test_adapt_in_run_rejects_bad_budgets_and_sensor_depth(video, tmp_path, capsys):
    assert _run(video, tmp_path / "a", "--adapt", "-1") == 1
    assert "--adapt -1: expected a training budget in minutes" in capsys.readouterr().err
    assert _run(video, tmp_path / "a", "--adapt", "inf") == 1
    assert "--adapt inf: expected a training budget in minutes" in capsys.readouterr().err
    assert _run(video, tmp_path / "b", "--adapt", "1", "--depth", "sensor") == 1
    assert "--adapt: adapts the depth network; it needs --depth net" in capsys.readouterr().err
    assert not (tmp_path / "b" / "adapted_model").exists()


def test_default_model_by_input_kind(video, sevenscenes_dir, kitti_dir):
    assert default_model_dir(open_sequence(str(video / "video.mp4"), None, str(video / "cam.yaml"))) == \
        MODELS_DIR / GENERAL_MODEL
    assert default_model_dir(open_sequence(str(sevenscenes_dir), "0:2")) == MODELS_DIR / "7scenes"
    assert default_model_dir(open_sequence(str(kitti_dir / "sequences" / "07"), "0:2")) == \
        MODELS_DIR / "kitti"


def test_kill_9_during_adapt_resumes_and_stays_within_the_budget(video, tmp_path):
    """A run killed with SIGKILL while adapting: the same command again resumes from the adaptation's checkpoint
    (the iteration counter goes on) and trains no longer than the budget summed over both starts."""
    import os
    import signal
    import subprocess
    import sys
    import time

    from pseudo_rgbd.learning.checkpoint import load_checkpoint

    out = tmp_path / "run"
    budget_min = 1.5  # room for the first checkpoint (iteration 100) before the budget ends on a slow day (1.0 gave 76)
    cmd = [sys.executable, "-m", "pseudo_rgbd", "run", str(video / "video.mp4"), "--calib", str(video / "cam.yaml"),
           "--model", str(MODELS_DIR / "synthetic"), "--out", str(out), "--no-progress", "--no-dense", "--rerun",
           "off", "--no-loop", "--adapt", str(budget_min)]
    p = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    t0 = time.monotonic()
    ckpts = []
    while not ckpts and time.monotonic() - t0 < 120 and p.poll() is None:
        time.sleep(0.2)
        ckpts = list(out.glob("adapt_work-*/last.ckpt"))
    assert ckpts, "no adaptation checkpoint within 120 s"
    time.sleep(0.5)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait(timeout=10)
    assert not (out / "adapted_model" / "adapt.json").exists()  # an interrupted adaptation is not recorded as done
    killed_at = load_checkpoint(ckpts[0])["iteration"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rec = json.loads((out / "adapted_model" / "adapt.json").read_text())
    assert rec["iterations"] > killed_at >= 100 and rec["stop_reason"] == "max_minutes"
    assert rec["train_s"] <= budget_min * 60 + 5  # training seconds over both starts (elapsed kept in the checkpoint)


def test_adapt_in_run_learns_the_depth_of_a_first_slam_pass(video, tmp_path):
    """A budget with room for the SLAM pass (its share: 40 %): the pass maps the input with the model being adapted,
    and the adaptation learns the depths of the map's points beside the photometric loss."""
    out = tmp_path / "run"
    assert _run(video, out, "--adapt", "0.5") == 0
    rec = json.loads((out / "run.json").read_text())["adapt"]
    assert rec["slam_pass"] is True and rec["sparse_frames"] >= 5  # of the 16 frames (7-10 tracked by the pass)
    assert 0 < rec["slam_pass_s"] <= 0.4 * 30 + 2 and rec["iterations"] >= 1
    work = next(out.glob("adapt_work-*"))
    assert (work / "slam_pass" / "sparse_depth.npz").is_file() and (work / "slam_pass" / "map" / "map.json").is_file()
    records = [json.loads(x) for x in (work / "metrics.jsonl").read_text().splitlines()]
    assert any(r.get("depth_sup", 0) > 0 for r in records)  # the sparse depth loss was learnt
    meta = json.loads((out / "adapted_model" / "model.json").read_text())
    assert meta["training"]["config"]["data"]["sparse_depth"].endswith("sparse_depth.npz")


def test_adapt_keeps_the_depth_units_of_the_model_it_started_from(video, tmp_path):
    """The self-supervised losses leave the depth's scale free; the SLAM's thresholds act in model units. An init
    whose outputs are 3x its raw network (depth_unit_scale 3) trains from the raw weights: the adapted model must
    come back to the init's units (depth_unit_scale ~3), not stay at the raw network's."""
    import shutil

    import numpy as np

    from pseudo_rgbd.learning.adapt import adapt, depth_unit_scale
    from pseudo_rgbd.learning.export import set_depth_unit_scale
    from pseudo_rgbd.learning.onnx_model import load_model

    init = tmp_path / "init"
    shutil.copytree(MODELS_DIR / "synthetic", init)
    set_depth_unit_scale(init, 3.0, "test")
    assert depth_unit_scale(MODELS_DIR / "synthetic", init, str(video / "video.mp4")) == pytest.approx(1 / 3, rel=1e-5)
    out = tmp_path / "adapted"
    _, meta = adapt(str(video / "video.mp4"), str(init), str(out), 0.02, calib=str(video / "cam.yaml"),
                    work_dir=str(tmp_path / "work"))
    assert meta["depth_unit_scale"] == pytest.approx(3.0, rel=0.1)
    img = open_sequence(video / "video.mp4")[8].image
    ratio = np.median(load_model(out).predict_depth(img)) / np.median(load_model(init).predict_depth(img))
    assert ratio == pytest.approx(1.0, abs=0.05)
