"""Live input: an MJPEG stream from 127.0.0.1 at 30 Hz, --realtime playback of a file (frames dropped when tracking
is behind, listed, ground truth still matched by index), --pose-out, latency in run.json, and what is refused."""

import dataclasses
import json

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.cli.main import main
from pseudo_rgbd.errors import SequenceError
from pseudo_rgbd.eval.ate import ate
from pseudo_rgbd.io.live import NewestFrame, is_live_source
from pseudo_rgbd.io.stream_server import MjpegServer
from pseudo_rgbd.io.trajectory import Trajectory, read_tum
from pseudo_rgbd.paths import MODELS_DIR

N_STREAM = 90  # frames served: 3 s at 30 Hz


@pytest.fixture(scope="module")
def room():
    return synth.generate("room", 300, 320, 240)


@pytest.fixture(scope="module")
def mjpeg(room, tmp_path_factory):
    """(URL, cam.yaml) of a local HTTP MJPEG server that streams the synthetic room at 30 Hz, once per client."""
    server = MjpegServer([fd.image for fd in room.select(f"0:{N_STREAM}")], 30.0)
    c = room.camera
    cam = tmp_path_factory.mktemp("cam") / "cam.yaml"
    cam.write_text(f"fx: {c.fx}\nfy: {c.fy}\ncx: {c.cx}\ncy: {c.cy}\nwidth: {c.width}\nheight: {c.height}\n")
    yield server.url, cam
    server.close()


def test_newest_frame_slot_drops_what_was_not_taken():
    from pseudo_rgbd.io.frame import FrameData

    slot = NewestFrame()
    for k in range(3):
        slot.put(FrameData(k, k / 30, np.zeros((2, 2, 3), np.uint8)))
    assert slot.take().index == 2 and slot.dropped == [0, 1]
    slot.end()
    assert slot.take() is None
    assert [is_live_source(s) for s in ("0", "/dev/video2", "rtsp://cam/1", "http://h/x.mjpg", "video.mp4",
                                        "data/0", "file://x")] == [True, True, True, True, False, False, False]


def test_an_mjpeg_stream_is_tracked_live_with_latency_and_drops_reported(mjpeg, room, tmp_path, capsys):
    url, cam = mjpeg
    out = tmp_path / "live"
    rc = main(["run", url, "--calib", str(cam), "--model", str(MODELS_DIR / "synthetic"), "--out", str(out),
               "--no-progress", "--rerun", "off", "--no-dense", "--pose-out", "-"])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    info = json.loads((out / "run.json").read_text())
    assert info["live"] and info["realtime"]
    assert info["frames"] + len(info["dropped_frames"]) == info["input_frames"] == N_STREAM
    assert info["frames"] >= 20 and info["tracked"] >= 0.9 * info["frames"]
    lat = info["latency_ms"]
    assert lat["n"] == info["frames"] and 0 < lat["median"] <= lat["p95"] <= lat["max"] < 5000
    # --pose-out -: one TUM line per frame on stdout, the moment it was tracked; the summary went to stderr
    lines = [x for x in cap.out.splitlines() if x and not x.startswith("#")]
    assert len(lines) == info["frames"] and "frames/s" in cap.err and "frames/s" not in cap.out
    # frames are numbered in arrival order: the served frame's ground truth, matched by number
    est = read_tum(out / "trajectory.tum")
    kept = sorted(set(range(N_STREAM)) - set(info["dropped_frames"]))
    r = ate(Trajectory(est.stamps, room.gt_poses()[kept]), est, align="sim3")
    path = np.linalg.norm(np.diff(room.gt_poses()[kept][:, :3, 3], axis=0), axis=1).sum()
    assert r["rmse"] < 0.1 * path  # measured 4.6 % (0.154 m on 3.3 m), the same as from the file (0.153 m)


def test_realtime_playback_drops_frames_and_keeps_the_ground_truth_matched(tmp_path, monkeypatch):
    import pseudo_rgbd.io.sequences as sequences

    from pseudo_rgbd.io.frame import Sequence

    room60 = synth.generate("room", 300, 320, 240).select("0:60")

    class Rendered(Sequence):  # rendered beforehand, so that reading is not what holds the playback back
        path, camera = "synthetic-room", room60.camera

        def __init__(self):
            super().__init__()
            # timestamps i / 120 s: played 4x faster than real time, tracking cannot keep up
            self.frames = [dataclasses.replace(fd, timestamp=fd.index / 120.0) for fd in room60]

        def _num_frames(self):
            return len(self.frames)

        def _load(self, i):
            return self.frames[i]

        def gt_poses(self):
            return room60.gt_poses()

    seq = Rendered()
    monkeypatch.setattr(sequences, "open_sequence", lambda path, frames=None, calib=None: seq)
    out = tmp_path / "rt"
    assert main(["run", "synthetic-room", "--depth", "sensor", "--realtime", "--out", str(out), "--no-progress",
                 "--no-dense", "--rerun", "off"]) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["realtime"] and not info["live"] and len(info["dropped_frames"]) > 0
    assert info["frames"] + len(info["dropped_frames"]) == info["input_frames"] == 60
    assert info["frames_without_pose"]["count"] == 0
    gt, est = read_tum(out / "groundtruth.tum"), read_tum(out / "trajectory.tum")
    kept = sorted(set(range(60)) - set(info["dropped_frames"]))
    assert np.allclose(gt.poses, seq.gt_poses()[kept])  # each pose beside its own frame's truth
    assert np.allclose(est.stamps, gt.stamps)


def test_live_sources_refuse_what_cannot_work(mjpeg, tmp_path, capsys):
    url, cam = mjpeg
    assert main(["run", url, "--frames", "0:10", "--calib", str(cam), "--out", str(tmp_path / "o")]) == 1
    assert "--frames needs a file or folder" in capsys.readouterr().err
    assert main(["run", url, "--out", str(tmp_path / "o")]) == 1
    assert "no calibration found; pass --calib CAM.yaml or --fov DEG" in capsys.readouterr().err
    from pseudo_rgbd.io.live import LiveSequence
    with pytest.raises(SequenceError, match="cannot be opened as a camera or stream"):
        LiveSequence("http://127.0.0.1:1/nothing.mjpg", cam)
