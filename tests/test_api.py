"""The Python API: frames fed one by one from the caller's loop give the same kind of result as `run`."""

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.api import Slam
from pseudo_rgbd.errors import ConfigError, SequenceError
from pseudo_rgbd.io.trajectory import read_tum


def test_frames_fed_one_by_one_are_tracked_and_written(tmp_path):
    seq = synth.generate("room", 300, 320, 240).select("0:30")
    poses = []
    with Slam(seq.camera, depth="sensor") as slam:
        for fd in seq:
            p = slam.track(fd.image, fd.timestamp, depth=fd.depth)
            poses.append(p.T_wc)
            assert p.tracked and p.T_wc.shape == (4, 4)
    res = slam.result
    assert len(res.poses) == 30 and res.tracked.all()
    gt = seq.gt_poses()
    rel = lambda P: np.linalg.inv(P[0]) @ P[-1]  # noqa: E731
    assert np.linalg.norm(rel(np.stack(poses))[:3, 3] - rel(gt)[:3, 3]) < 0.02  # metres, online poses
    info = slam.write(tmp_path / "out")
    assert info["frames"] == 30 and len(read_tum(tmp_path / "out" / "trajectory.tum")) == 30
    with pytest.raises(RuntimeError, match="after finish"):
        slam.track(seq[0].image)


def test_the_default_model_and_bad_frames(tmp_path):
    seq = synth.generate("room", 300, 320, 240).select("0:5")
    cam = tmp_path / "cam.yaml"
    c = seq.camera
    cam.write_text(f"fx: {c.fx}\nfy: {c.fy}\ncx: {c.cx}\ncy: {c.cy}\nwidth: {c.width}\nheight: {c.height}\n")
    slam = Slam(cam)  # a calibration file, pseudo-RGBD with the default model
    out = [slam.track(fd.image) for fd in seq]
    assert [p.index for p in out] == [0, 1, 2, 3, 4] and out[1].timestamp == pytest.approx(1 / 30)
    with pytest.raises(SequenceError, match=r"frame 5: image \(100, 100, 3\) uint8, expected \(240, 320, 3\)"):
        slam.track(np.zeros((100, 100, 3), np.uint8))
    slam.finish()
    with pytest.raises(ConfigError, match="preset 'car'"):
        Slam(cam, preset="car")
    rgbd = Slam(cam, depth="sensor")
    with pytest.raises(SequenceError, match="depth= with each frame"):
        rgbd.track(seq[0].image)
    rgbd.finish()


def _readme_example() -> str:
    from pseudo_rgbd.paths import REPO_ROOT

    text = (REPO_ROOT / "README.md").read_text()
    start = text.index("```python\n") + len("```python\n")
    return text[start:text.index("```", start)]


def test_the_readme_example_runs_as_written(tmp_path, monkeypatch):
    seq = synth.generate("room", 300, 320, 240).select("0:20")
    c = seq.camera
    (tmp_path / "cam.yaml").write_text(f"fx: {c.fx}\nfy: {c.fy}\ncx: {c.cx}\ncy: {c.cy}\nwidth: {c.width}\n"
                                       f"height: {c.height}\n")
    monkeypatch.chdir(tmp_path)  # the example's cam.yaml and out/ are relative paths
    exec(_readme_example(), {"my_camera": lambda: ((fd.image, fd.timestamp) for fd in seq)})
    assert len(read_tum(tmp_path / "out" / "trajectory.tum")) == 20


def test_the_api_gives_the_trajectory_of_run(tmp_path):
    from pseudo_rgbd import open_sequence
    from pseudo_rgbd.cli.main import main
    from pseudo_rgbd.synth.writer import write_sequence

    folder = write_sequence(synth.generate("room", 300, 320, 240).select("0:40"), tmp_path / "tum", progress=False)
    assert main(["run", str(folder), "--depth", "sensor", "--deterministic", "--no-dense", "--rerun", "off",
                 "--no-progress", "--out", str(tmp_path / "run")]) == 0
    seq = open_sequence(str(folder))
    with Slam(seq.camera, depth="sensor", deterministic=True) as slam:
        for fd in seq:
            slam.track(fd.image, fd.timestamp, depth=fd.depth)
    slam.write(tmp_path / "api")
    ran, fed = (read_tum(tmp_path / d / "trajectory.tum") for d in ("run", "api"))
    assert len(fed) == 40
    np.testing.assert_array_equal(fed.poses, ran.poses)  # the same frames through the same system: the same poses
