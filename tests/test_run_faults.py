"""Faults during `pseudo-rgbd run` lose nothing: kill -9 (the journal, no orphaned workers), Ctrl-C to the
process group with the dense map on (mesh.ply still written, exit 130), a failing dense map or local mapping
(the run stops, run.json lists the error, exit code 1)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.cli.main import main
from pseudo_rgbd.io.trajectory import read_tum
from pseudo_rgbd.synth.writer import write_tum_folder

N_FRAMES = 240


@pytest.fixture(scope="module")
def room_folder(tmp_path_factory):
    """A synthetic room as a TUM RGB-D folder (colour, depth, cam.yaml), long enough to be stopped mid-run."""
    return write_tum_folder(synth.generate("room", N_FRAMES, 320, 240), tmp_path_factory.mktemp("room"),
                            progress=False)


def _start(folder, out, rerun="off"):
    """`pseudo-rgbd run` in its own process group (as a terminal starts it), sensor depth, dense map on."""
    cmd = [sys.executable, "-m", "pseudo_rgbd", "run", str(folder), "--depth", "sensor", "--out", str(out),
           "--no-progress", "--rerun", rerun]
    return subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _journal_lines(out) -> int:
    p = out / "trajectory.partial.tum"
    if not p.is_file():
        return 0
    return sum(1 for x in p.read_text().splitlines() if x and not x.startswith("#"))


def _wait_for_frames(proc, out, n, timeout=120.0) -> int:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        k = _journal_lines(out)
        if k >= n:
            return k
        if proc.poll() is not None:
            pytest.fail(f"run ended before {n} frames: rc {proc.returncode}\n{proc.stderr.read()}")
        time.sleep(0.05)
    proc.kill()
    pytest.fail(f"fewer than {n} frames tracked in {timeout} s")


def _group_alive(pgid) -> bool:
    try:
        os.killpg(pgid, 0)
    except ProcessLookupError:
        return False
    return True


def test_kill_9_leaves_every_tracked_frame_and_no_worker_process(room_folder, tmp_path):
    out = tmp_path / "run"
    proc = _start(room_folder, out)  # dense map on: a spawned worker process, plus the local-BA process
    n_before = _wait_for_frames(proc, out, 60)
    time.sleep(1.2)  # the journal is flushed per frame: everything tracked until now must be on disk
    n_now = _journal_lines(out)
    os.kill(proc.pid, signal.SIGKILL)  # the run's process only: its children must notice by themselves
    proc.wait(timeout=10)
    t0 = time.monotonic()
    while _group_alive(proc.pid) and time.monotonic() - t0 < 10.0:
        time.sleep(0.1)
    assert not _group_alive(proc.pid), "a child process of the run outlived it by 10 s"
    journal = read_tum(out / "trajectory.partial.tum")
    assert len(journal) >= n_now >= n_before
    assert not (out / "trajectory.tum").exists()  # the kill came long before the end
    stamps = np.diff(journal.stamps)
    assert np.all(stamps > 0)  # one complete line per frame, in order


def test_ctrl_c_to_the_process_group_with_the_dense_map_and_rerun_writes_everything(room_folder, tmp_path):
    out = tmp_path / "run"
    proc = _start(room_folder, out, rerun="save")
    _wait_for_frames(proc, out, 60)
    os.killpg(proc.pid, signal.SIGINT)  # what a terminal's Ctrl-C does: the workers get it too
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    info = json.loads((out / "run.json").read_text())
    assert info["interrupted"] and info["errors"] == [] and 60 <= info["frames"] < N_FRAMES
    assert len(read_tum(out / "trajectory.tum")) == info["frames"]
    assert (out / "mesh.ply").stat().st_size > 1000, err  # the dense worker ignored the signal and finished
    assert not (out / "trajectory.partial.tum").exists()  # replaced by the final trajectory
    assert (out / "recording.rrd").stat().st_size > 1000


@pytest.fixture
def small_room(monkeypatch):
    import pseudo_rgbd.io.sequences as sequences

    seq = synth.generate("room", 300, 320, 240).select("0:30")
    monkeypatch.setattr(sequences, "open_sequence", lambda path, frames=None, calib=None: seq)
    return seq


def test_a_dense_map_failure_stops_the_run_and_is_reported(small_room, tmp_path, monkeypatch, capsys):
    from pseudo_rgbd.dense import tsdf

    calls = []

    def integrate(self, *a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise MemoryError("no room for voxel blocks")

    monkeypatch.setattr(tsdf.TSDFMap, "integrate", integrate)
    out = tmp_path / "run"
    rc = main(["run", "synthetic-room", "--depth", "sensor", "--out", str(out), "--no-progress", "--rerun", "off",
               "--set", "dense.worker=inline"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "dense map failed at frame" in err and "MemoryError: no room for voxel blocks" in err
    assert "Traceback" not in err
    info = json.loads((out / "run.json").read_text())
    assert len(info["errors"]) == 1 and info["errors"][0].startswith("dense map failed at frame")
    assert info["frames"] < 30 and len(read_tum(out / "trajectory.tum")) == info["frames"]
    assert info["format"] == "pseudo-rgbd-run" and info["format_version"] == 8


def test_a_local_mapping_failure_stops_the_run_with_exit_code_1(small_room, tmp_path, monkeypatch, capsys):
    from pseudo_rgbd.slam.local_mapping import LocalMapping

    original = LocalMapping._local_ba
    calls = []

    def local_ba(self, kf):
        calls.append(kf.id)
        if len(calls) == 2:
            raise RuntimeError("Indeterminant linear system")
        return original(self, kf)

    monkeypatch.setattr(LocalMapping, "_local_ba", local_ba)
    out = tmp_path / "run"
    rc = main(["run", "synthetic-room", "--depth", "sensor", "--out", str(out), "--no-progress", "--no-dense",
               "--rerun", "off"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "local mapping failed: RuntimeError: Indeterminant linear system" in err and "Traceback" not in err
    info = json.loads((out / "run.json").read_text())
    assert info["errors"] == ["local mapping failed: RuntimeError: Indeterminant linear system"]
    assert len(read_tum(out / "trajectory.tum")) == info["frames"] >= 1


def _track(frames, camera, depth_source):
    from pseudo_rgbd.settings import load_settings
    from pseudo_rgbd.slam.system import System

    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False, ba_process=False)
    return System(camera, cfg, depth_source, loop_closing=False).run(frames, progress=False, prefetch=0)


def test_frames_without_depth_are_tracked_in_2d_and_listed():
    """Sensor mode with three depth maps missing, and a network that returns NaN for three frames: the run
    goes on, tracks those frames on their 2D matches and lists them (run.json frames_without_depth)."""
    import dataclasses

    from pseudo_rgbd.slam.depth_source import SensorDepth

    seq = synth.generate("room", 300, 320, 240).select("0:40")
    frames = [dataclasses.replace(fd, depth=None) if 20 <= k < 23 else fd for k, fd in enumerate(seq)]
    res = _track(frames, seq.camera, SensorDepth())
    assert res.frames_without_depth == [20, 21, 22]
    assert res.tracked.all()

    class NaNAt(SensorDepth):
        name = "net"

        def __call__(self, fd, size):
            d = super().__call__(fd, size)
            return np.full_like(d, np.nan) if 20 <= fd.index < 23 else d

    res = _track(list(seq), seq.camera, NaNAt())
    assert res.frames_without_depth == [20, 21, 22]
    assert res.tracked.all() and np.isfinite(res.poses).all()
    gt = seq.gt_poses()[:40]
    err = np.linalg.norm((np.linalg.inv(gt[0]) @ gt[23])[:3, 3] - (np.linalg.inv(res.poses[0]) @ res.poses[23])[:3, 3])
    assert err < 0.05  # metres: the depthless frames did not throw the trajectory off


def test_a_corrupt_image_in_a_folder_is_listed_and_the_run_goes_on(tmp_path, capsys):
    import cv2

    seq = synth.generate("room", 300, 320, 240).select("0:16")
    folder = tmp_path / "images"
    folder.mkdir()
    for k, fd in enumerate(seq):
        cv2.imwrite(str(folder / f"{k:06d}.png"), cv2.cvtColor(fd.image, cv2.COLOR_RGB2BGR))
    c = seq.camera
    (folder / "cam.yaml").write_text(f"fx: {c.fx}\nfy: {c.fy}\ncx: {c.cx}\ncy: {c.cy}\nwidth: {c.width}\n"
                                     f"height: {c.height}\n")
    bad = folder / "000007.png"
    bad.write_bytes(bad.read_bytes()[:200])  # truncated mid-file
    out = tmp_path / "run"
    with pytest.warns(UserWarning, match="000007.png"):
        rc = main(["run", str(folder), "--out", str(out), "--no-progress", "--no-dense", "--rerun", "off"])
    assert rc == 0
    info = json.loads((out / "run.json").read_text())
    assert [u["index"] for u in info["unreadable_frames"]] == [7]
    assert "000007.png" in info["unreadable_frames"][0]["reason"]
    assert info["frames"] == 15 and info["input_frames"] == 16
    assert 7 not in np.rint(read_tum(out / "trajectory.tum").stamps * 30).astype(int)  # no pose invented for it


@pytest.fixture
def tiny_disk(tmp_path):
    """A 64 KiB filesystem (tmpfs; needs root, which CI has): room for the journal and the trajectories, not
    for the map points."""
    d = tmp_path / "disk"
    d.mkdir()
    if os.geteuid() != 0:
        pytest.skip("mounting a small filesystem needs root")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64k", "tmpfs", str(d)], capture_output=True, text=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")
    try:
        yield d
    finally:
        subprocess.run(["umount", "-l", str(d)], check=False)  # lazy: a file still open in it must not keep it


def test_a_full_disk_is_one_line_and_what_was_written_stays_valid(small_room, tiny_disk, capsys):
    out = tiny_disk / "run"
    rc = main(["run", "synthetic-room", "--depth", "sensor", "--out", str(out), "--no-progress", "--no-dense",
               "--rerun", "off"])
    err = capsys.readouterr().err
    assert rc == 1
    assert "map_points.ply: No space left on device" in err and "Traceback" not in err
    assert len(read_tum(out / "trajectory.tum")) == 30  # written before the disk ran full, and whole
    assert not list(out.glob("*.tmp"))  # no half-written file left behind
    ply = out / "map_points.ply"
    assert not ply.exists() or ply.read_text().startswith("ply")
    # the observers still finished: no file of the run is left open (the pose journal was, keeping the disk busy)
    open_files = [os.readlink(f"/proc/self/fd/{fd}") for fd in os.listdir("/proc/self/fd")
                  if os.path.exists(f"/proc/self/fd/{fd}")]
    assert not [f for f in open_files if str(tiny_disk) in f]


def test_a_tum_folder_with_colour_frames_without_a_depth_partner_runs_to_the_end(tmp_path, capsys):
    """TUM's one-to-one association leaves some colour frames without depth (also the first one here): sensor mode
    tracks them without depth and lists them, instead of stopping."""
    folder = write_tum_folder(synth.generate("room", 300, 320, 240).select("0:30"), tmp_path / "tum", progress=False)
    lines = (folder / "depth.txt").read_text().splitlines()
    data = [x for x in lines if not x.startswith("#")]
    drop = {0, 11, 12}
    (folder / "depth.txt").write_text("\n".join([x for x in lines if x.startswith("#")]
                                                + [x for k, x in enumerate(data) if k not in drop]) + "\n")
    out = tmp_path / "run"
    assert main(["run", str(folder), "--depth", "sensor", "--out", str(out), "--no-progress", "--no-dense",
                 "--rerun", "off"]) == 0, capsys.readouterr().err
    info = json.loads((out / "run.json").read_text())
    assert info["frames"] == 30 and info["frames_without_depth"] == sorted(drop)
    assert info["tracked"] >= 28
