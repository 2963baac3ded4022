"""`pseudo-rgbd run`: every output with one pose per input frame; Ctrl-C still writes what was computed."""

import json

import numpy as np
import pytest

from pseudo_rgbd.cli.main import main
from pseudo_rgbd.io.trajectory import read_kitti, read_tum

import pseudo_rgbd.synth as synth


class _Interrupting:
    """A sequence whose reader raises KeyboardInterrupt (as Ctrl-C) after ``stop`` frames."""

    def __init__(self, seq, stop):
        self.seq, self.stop, self.camera = seq, stop, seq.camera

    def __len__(self):
        return len(self.seq)

    def __iter__(self):
        for k, fd in enumerate(self.seq):
            if k == self.stop:
                raise KeyboardInterrupt
            yield fd

    def __getitem__(self, k):
        return self.seq[k]

    def gt_poses(self):
        return self.seq.gt_poses()


@pytest.fixture
def room():
    return synth.generate("room", 300, 320, 240).select("0:24")


def _patch(monkeypatch, seq):
    import pseudo_rgbd.io.sequences as sequences

    monkeypatch.setattr(sequences, "open_sequence", lambda path, frames=None, calib=None: seq)


def test_run_writes_all_outputs(room, tmp_path, monkeypatch):
    _patch(monkeypatch, room)
    out = tmp_path / "run"
    assert main(["run", "synthetic-room", "--depth", "sensor", "--out", str(out), "--no-progress", "--no-dense"]) == 0
    for name in ("trajectory.tum", "trajectory.kitti", "keyframes.tum", "map_points.ply", "run.json"):
        assert (out / name).is_file(), name
    tum = read_tum(out / "trajectory.tum")
    assert len(tum) == 24
    assert np.allclose(tum.stamps, [room.timestamp(i) for i in range(24)])
    assert len(read_kitti(out / "trajectory.kitti")) == 24
    info = json.loads((out / "run.json").read_text())
    for k in ("frames", "tracked", "lost_frames", "keyframes", "map_points", "loops", "relocalizations",
              "wall_s", "fps", "timing_ms"):
        assert k in info
    assert set(info["timing_ms"]) == {"depth", "pose", "features", "tracking", "local_ba", "loop", "dense"}
    assert info["frames"] == 24 and info["tracked"] + len(info["lost_frames"]) == 24
    kf = read_tum(out / "keyframes.tum")
    assert len(kf) == info["keyframes"] >= 1
    ply = (out / "map_points.ply").read_text().splitlines()
    n = int([ln for ln in ply if ln.startswith("element vertex")][0].split()[-1])
    assert n == info["map_points"] > 100
    # estimated poses follow the ground truth (exact depth)
    gt = room.gt_poses()
    rel_est = np.linalg.inv(tum.poses[0]) @ tum.poses[-1]
    rel_gt = np.linalg.inv(gt[0]) @ gt[-1]
    assert np.linalg.norm(rel_est[:3, 3] - rel_gt[:3, 3]) < 0.02


def test_ctrl_c_still_writes_trajectory_so_far(room, tmp_path, monkeypatch):
    _patch(monkeypatch, _Interrupting(room, 10))
    out = tmp_path / "run"
    assert main(["run", "synthetic-room", "--depth", "sensor", "--out", str(out), "--no-progress", "--no-dense"]) == 130
    tum = read_tum(out / "trajectory.tum")
    assert len(tum) == 10
    assert np.allclose(tum.stamps, [room.timestamp(i) for i in range(10)])
    info = json.loads((out / "run.json").read_text())
    assert info["interrupted"] and info["frames"] == 10
    assert info["frames_without_pose"]["count"] == 14
    assert (out / "map_points.ply").is_file() and (out / "keyframes.tum").is_file()


class _Terminating(_Interrupting):
    """A sequence whose reader sends SIGTERM to this process (kill, timeout) at frame ``stop``."""

    def __iter__(self):
        import os
        import signal

        for k, fd in enumerate(self.seq):
            if k == self.stop:
                os.kill(os.getpid(), signal.SIGTERM)
            yield fd


def test_sigterm_stops_like_ctrl_c_and_writes_the_ground_truth_so_far(room, tmp_path, monkeypatch):
    import signal

    before = signal.getsignal(signal.SIGTERM)
    _patch(monkeypatch, _Terminating(room, 10))
    out = tmp_path / "run"
    assert main(["run", "synthetic-room", "--depth", "sensor", "--out", str(out), "--no-progress", "--no-dense"]) == 130
    assert signal.getsignal(signal.SIGTERM) is before  # the run's handler is removed again
    tum = read_tum(out / "trajectory.tum")
    assert 1 <= len(tum) <= 11
    info = json.loads((out / "run.json").read_text())
    assert info["interrupted"] and info["frames"] == len(tum)
    gt = read_tum(out / "groundtruth.tum")
    assert np.allclose(gt.stamps, tum.stamps) and np.allclose(gt.poses, room.gt_poses()[: len(tum)])


def test_sigterm_whose_exception_is_swallowed_still_stops_the_run(room, tmp_path, monkeypatch):
    # a KeyboardInterrupt raised while Python runs a finaliser (__del__) is swallowed: the flag the handler
    # sets stops the run at the next frame all the same (seen once in CI: rerun's RecordingStream.__del__)
    import signal

    class _SwallowedTerm(_Terminating):
        def __iter__(self):
            for k, fd in enumerate(self.seq):
                if k == self.stop:
                    handler = signal.getsignal(signal.SIGTERM)
                    try:
                        handler(signal.SIGTERM, None)
                    except KeyboardInterrupt:
                        pass  # as in a __del__
                yield fd

    _patch(monkeypatch, _SwallowedTerm(room, 10))
    out = tmp_path / "run"
    assert main(["run", "synthetic-room", "--depth", "sensor", "--out", str(out), "--no-progress", "--no-dense"]) == 130
    info = json.loads((out / "run.json").read_text())
    assert info["interrupted"] and 10 <= info["frames"] <= 13


def test_deterministic_runs_give_the_same_trajectory_bit_for_bit(tmp_path, monkeypatch):
    seq = synth.generate("room", 300, 320, 240).select("0:60")
    _patch(monkeypatch, seq)
    texts = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        assert main(["run", "synthetic-room", "--deterministic", "--out", str(out), "--no-progress", "--no-dense",
                     "--rerun", "off"]) == 0
        texts.append((out / "trajectory.tum").read_text())
        info = json.loads((out / "run.json").read_text())
        slam = info["config"]["slam"]
        assert slam["local_mapping_thread"] is False and slam["kf_idle_frames"] == 12
    assert texts[0] == texts[1] and info["tracked"] == 60


def test_the_preset_follows_the_input_or_the_preset_flag(room, tmp_path, monkeypatch):
    _patch(monkeypatch, room)
    for preset, want in (("auto", "indoor"), ("driving", "driving"), ("indoor", "indoor")):
        out = tmp_path / preset
        assert main(["run", "synthetic-room", "--depth", "sensor", "--preset", preset, "--out", str(out),
                     "--no-progress", "--no-dense", "--rerun", "off", "--frames", "0:5"]) == 0
        info = json.loads((out / "run.json").read_text())
        assert info["preset"] == want and info["config"]["preset"] == want, preset
        assert info["config"]["dense"]["depth_max"] == (30.0 if want == "driving" else 4.0), preset


def test_pose_jumps_flags_single_frame_jumps_and_not_a_camera_at_rest():
    from pseudo_rgbd.slam.system import pose_jumps

    n = 120
    P = np.tile(np.eye(4), (n, 1, 1))
    x = np.cumsum(np.where((np.arange(n) // 30) % 2 == 0, 0.02, 0.001))  # moving, resting, moving, resting
    P[:, 0, 3] = x
    assert pose_jumps(P, 3.0, 15) == []
    Q = P.copy()
    Q[50, 1, 3] += 0.15  # one frame off the path and back (as the demo's frame 253)
    Q[80:, 2, 3] += 0.2  # a jump that stays
    assert pose_jumps(Q, 3.0, 15) == [50, 51, 80]
