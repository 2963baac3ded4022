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
