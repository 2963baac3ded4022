"""`pseudo-rgbd calibrate` on a chessboard video rendered with known intrinsics; `run --fov` without a calibration."""

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.camera import Camera
from pseudo_rgbd.camera.calib import load_calibration
from pseudo_rgbd.cli.main import main
from pseudo_rgbd.io.video import write_video
from pseudo_rgbd.synth.chessboard import chessboard_views

TRUE = Camera(512.0, 508.0, 322.5, 236.0, 640, 480)


@pytest.fixture(scope="module")
def board_video(tmp_path_factory):
    path = tmp_path_factory.mktemp("board") / "board.mp4"
    write_video(path, chessboard_views(TRUE, 45, seed=3), fps=30.0)
    return path


def test_calibrate_recovers_the_intrinsics_within_one_percent(board_video, tmp_path, capsys):
    out = tmp_path / "cam.yaml"
    assert main(["calibrate", str(board_video), "--board", "9x6", "--square", "0.025", "--out", str(out),
                 "--no-progress"]) == 0
    printed = capsys.readouterr().out
    assert "RMS reprojection error" in printed and "30 views used" in printed
    cam = load_calibration(out, image_size=(640, 480))  # the YAML that --calib reads
    for k in ("fx", "fy", "cx", "cy"):
        assert getattr(cam, k) == pytest.approx(getattr(TRUE, k), rel=0.01), k
    assert np.abs(cam.dist).max() < 0.05  # the rendering has no distortion


def test_calibrate_says_when_the_board_is_not_found(board_video, tmp_path, capsys):
    assert main(["calibrate", str(board_video), "--board", "7x7", "--square", "0.025", "--out", str(tmp_path / "c"),
                 "--no-progress"]) == 1
    assert "the 7x7 chessboard (inner corners) was found in 0 of 45 frames" in capsys.readouterr().err
    assert main(["calibrate", str(board_video), "--board", "9", "--square", "0.025", "--out", str(tmp_path / "c")]) == 1
    assert "--board 9: expected inner corners COLSxROWS" in capsys.readouterr().err


def test_run_without_calibration_guesses_it_from_fov(tmp_path, capsys):
    from pseudo_rgbd.synth.writer import write_video as write_synth_video

    video = write_synth_video(synth.generate("room", 300, 320, 240).select("0:8"), tmp_path / "v", progress=False)
    (tmp_path / "v" / "cam.yaml").unlink()
    assert main(["run", str(video), "--out", str(tmp_path / "o1"), "--no-progress", "--no-dense",
                 "--rerun", "off"]) == 1
    assert "no calibration found; pass --calib CAM.yaml or --fov DEG" in capsys.readouterr().err
    assert main(["run", str(video), "--fov", "60", "--out", str(tmp_path / "o2"), "--no-progress", "--no-dense",
                 "--rerun", "off"]) == 0
    err = capsys.readouterr().err
    assert "warning: no calibration: guessed from --fov 60" in err
    import json

    cam = json.loads((tmp_path / "o2" / "run.json").read_text())["camera"]
    assert cam["fx"] == pytest.approx(160 / np.tan(np.radians(30))) and (cam["cx"], cam["cy"]) == (160.0, 120.0)
