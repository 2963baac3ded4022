"""`pseudo-rgbd bench`: KITTI on the shared snippet (results file, the same ATE as `eval ate`, the published
trajectory beside it, resume), and a folder suite on generated TUM folders run two at a time."""

import json
from pathlib import Path

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.cli.main import main
from pseudo_rgbd.eval.ate import ate
from pseudo_rgbd.io.trajectory import read_kitti
from pseudo_rgbd.paths import MODELS_DIR
from pseudo_rgbd.synth.writer import write_tum_folder


def test_bench_kitti_writes_results_and_a_report_that_eval_ate_reproduces(kitti_dir, tmp_path, capsys):
    out = tmp_path / "bench"
    args = ["bench", "kitti", "--root", str(kitti_dir), "--seqs", "07", "--frames", "0:40", "--out", str(out)]
    assert main(args) == 0
    rep = json.loads((out / "report.json").read_text())
    row = rep["rows"][0]
    assert row["name"] == "07" and row["frames"] == 40 and row["align"] == "7dof"
    res = read_kitti(out / "results" / "07.txt")
    assert list(res.stamps.astype(int)) == list(range(40))  # indexed KITTI, as kitti-odom-eval reads partial runs
    again = ate(read_kitti(kitti_dir / "poses" / "07.txt"), res, align="sim3")
    assert row["ate"] == pytest.approx(again["rmse"], rel=1e-9)
    assert any(p["method"] == "ORB-SLAM2 stereo" and p["frames"] == "same" for p in row["published"])
    assert "| 07 | " in (out / "report.md").read_text()
    log = out / "runs" / "07" / "run.log"
    stamp = log.stat().st_mtime_ns
    capsys.readouterr()
    assert main(args) == 0  # finished with the same command: evaluated again, not run again
    assert log.stat().st_mtime_ns == stamp and "[bench] 07: pseudo-rgbd run" not in capsys.readouterr().err


def test_bench_tum_runs_folders_in_parallel_with_sensor_depth(tmp_path):
    folders = [write_tum_folder(synth.generate("room", 300, 320, 240, seed=s).select("0:40"), tmp_path / f"room{s}",
                                progress=False) for s in (0, 1)]
    out = tmp_path / "bench"
    assert main(["bench", "tum", "--root", *map(str, folders), "--depth", "sensor", "--jobs", "2",
                 "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert [r["name"] for r in rep["rows"]] == ["room0", "room1"] and rep["jobs"] == 2
    assert all(r["align"] == "se3" and r["ate"] < 0.02 and r["tracked"] == 40 for r in rep["rows"])
    assert rep["mean"]["ate"] == pytest.approx(sum(r["ate"] for r in rep["rows"]) / 2)


def test_bench_preset_reaches_every_run(tmp_path):
    """A 4:3 street is run as indoor by default; --preset driving reaches the run (its run.json says so)."""
    folder = write_tum_folder(synth.generate("street", 40, 320, 240, seed=2), tmp_path / "street", progress=False)
    for preset, want in (("auto", "indoor"), ("driving", "driving")):
        out = tmp_path / f"bench-{preset}"
        assert main(["bench", "tum", "--root", str(folder), "--depth", "sensor", "--preset", preset,
                     "--out", str(out)]) == 0
        info = json.loads((out / "runs" / "street" / "run.json").read_text())
        assert info["preset"] == want
        row = json.loads((out / "report.json").read_text())["rows"][0]
        assert row["tracked"] == 40 and row["ate"] < 0.5  # metres over 39 m of road


def test_bench_kitti_on_a_generated_kitti_layout_street(tmp_path):
    """The generator's KITTI layout (synth street --format kitti) runs through bench kitti end to end; a generated
    sequence named 00 gets no published KITTI 00 rows beside it."""
    root = tmp_path / "kitti"
    assert main(["synth", "street", "--format", "kitti", "--out", str(root), "--frames", "120", "--size", "416x128",
                 "--seq", "3"]) == 0
    assert (root / "sequences" / "03" / "image_0" / "000119.png").is_file() and (root / "poses" / "03.txt").is_file()
    out = tmp_path / "bench"
    assert main(["bench", "kitti", "--root", str(root), "--model", str(MODELS_DIR / "kitti"), "--out", str(out)]) == 0
    row = json.loads((out / "report.json").read_text())["rows"][0]
    assert row["name"] == "03" and row["frames"] == 120 and row["published"] == []
    assert row["segments"] > 0 and row["t_err"] is not None  # 120 m of road: a complete 100 m segment
    assert row["ate"] < 5.0  # metres over 120 m (measured 1.65 m with models/kitti at 416x128)


def test_bench_kitti_with_the_generators_exact_depth(tmp_path):
    """The generated KITTI layout carries its exact depth (depth_0/, metres x 256): --depth sensor runs on it, and
    the KITTI reader gives back the generator's depth to the PNG's resolution."""
    from pseudo_rgbd.io.sequences import KITTI_DEPTH_FACTOR, open_sequence

    root = tmp_path / "kitti"
    assert main(["synth", "street", "--format", "kitti", "--out", str(root), "--frames", "120", "--size", "416x128",
                 "--seq", "04"]) == 0
    seq = open_sequence(str(root / "sequences" / "04"))
    assert seq.has_depth()
    d = seq[7].depth
    ref = synth.generate("street", 120, 416, 128)[7].depth
    ok = (ref > 0) & (ref < 65535 / KITTI_DEPTH_FACTOR)
    assert d.dtype == np.float32 and ok.mean() > 0.5 and np.abs(d[ok] - ref[ok]).max() <= 0.5 / KITTI_DEPTH_FACTOR + 1e-4
    out = tmp_path / "bench"
    assert main(["bench", "kitti", "--root", str(root), "--depth", "sensor", "--out", str(out)]) == 0
    row = json.loads((out / "report.json").read_text())["rows"][0]
    assert row["frames"] == 120 and row["t_err"] is not None
    assert row["t_err"] < 2.0 and row["ate"] < 1.0  # exact metric depth, 6-DoF alignment (model-free run)


FAKE_PEER = """#!/bin/bash
# a stand-in for ORB-SLAM3's run.sh: records its arguments, writes the ground truth shifted by 1 cm as its trajectory
while [ $# -gt 0 ]; do case $1 in --out) out=$2; shift;; --path) path=$2; shift;; esac; echo "$1" >> "$ARGS_LOG"; shift; done
mkdir -p "$out"
awk '!/^#/ && NF==8 {print}' "$path/groundtruth.txt" > "$out/gt.txt"
awk '{printf "%s %.9f %s %s %s %s %s %s\\n", $1, $2 + 0.01, $3, $4, $5, $6, $7, $8}' "$out/gt.txt" > "$out/est.txt"
n=$(wc -l < "$out/gt.txt")
echo "{\\"frames\\": $n, \\"tracked_ok\\": $n, \\"fps_loop\\": 99.0, \\"paced\\": false}" > "$out/summary.json"
"""


def test_bench_peer_rows_beside_ours_evaluated_the_same_way(tmp_path, monkeypatch):
    """--peer orbslam3 with a stand-in runner: RGB-D mode for sensor depth on the same frames, its trajectory
    evaluated by our evaluator (a 1 cm shift: ATE 0.01 m after SE(3) alignment... here exactly the shift, since
    SE(3) alignment removes it: ATE ~0), its row in report.md and report.json; not run again when finished."""
    folder = write_tum_folder(synth.generate("room", 300, 320, 240, seed=0).select("0:30"), tmp_path / "room",
                              progress=False)
    script = tmp_path / "run.sh"
    script.write_text(FAKE_PEER)
    log = tmp_path / "args.log"
    monkeypatch.setenv("PSEUDO_RGBD_ORBSLAM3", str(script))
    monkeypatch.setenv("ARGS_LOG", str(log))
    out = tmp_path / "bench"
    args = ["bench", "tum", "--root", str(folder), "--depth", "sensor", "--frames", "0:30:2", "--peer", "orbslam3",
            "--out", str(out)]
    assert main(args) == 0
    passed = log.read_text().split()
    assert passed[passed.index("--mode") + 1] == "rgbd" and passed[passed.index("--frames") + 1] == "0:30:2"
    rep = json.loads((out / "report.json").read_text())
    peer = rep["peer"]["rows"][0]
    assert peer["method"] == "ORB-SLAM3 RGB-D" and peer["align"] == "se3" and peer["tracked"] == peer["frames"]
    from pseudo_rgbd.io.trajectory import read_tum
    again = ate(read_tum(out / "peer" / "room" / "gt.txt"), read_tum(out / "peer" / "room" / "est.txt"),
                align="se3")
    assert peer["ate"] == pytest.approx(again["rmse"], rel=1e-9) and peer["ate"] < 1e-6  # the shift is aligned away
    assert peer["fps"] == 99.0 and rep["peer"]["mean"]["fps"] == 99.0
    assert "| room ORB-SLAM3 RGB-D |" in (out / "report.md").read_text()
    import cv2
    plot = cv2.imread(rep["rows"][0]["plot"])  # the top view: ground truth, ours and the peer's
    assert plot is not None and plot.shape == (800, 800, 3) and "_xyz" not in peer
    log.unlink()
    assert main(args) == 0 and not log.exists()  # finished with the same command: not run again


def test_bench_peer_not_installed_is_a_note(tmp_path, monkeypatch):
    folder = write_tum_folder(synth.generate("room", 300, 320, 240, seed=0).select("0:20"), tmp_path / "room",
                              progress=False)
    monkeypatch.delenv("PSEUDO_RGBD_ORBSLAM3", raising=False)
    monkeypatch.setenv("PSEUDO_RGBD_DATA", str(tmp_path / "nodata"))  # no peers/ beside it
    out = tmp_path / "bench"
    assert main(["bench", "tum", "--root", str(folder), "--depth", "sensor", "--peer", "orbslam3",
                 "--out", str(out)]) == 0
    rep = json.loads((out / "report.json").read_text())
    assert rep["peer"]["rows"] == [] and "not installed" in rep["peer"]["note"]
    assert "ORB-SLAM3: not installed" in (out / "report.md").read_text()


def test_bench_peer_outputs_that_cannot_be_evaluated_are_a_failed_row(tmp_path, monkeypatch, capsys):
    folder = write_tum_folder(synth.generate("room", 300, 320, 240, seed=0).select("0:20"), tmp_path / "room",
                              progress=False)
    script = tmp_path / "run.sh"  # writes a summary but a trajectory with nothing in it
    script.write_text('while [ $# -gt 0 ]; do [ "$1" = --out ] && out=$2; shift; done; mkdir -p "$out"; '
                      ': > "$out/est.txt"; : > "$out/gt.txt"; echo "{}" > "$out/summary.json"\n')
    monkeypatch.setenv("PSEUDO_RGBD_ORBSLAM3", str(script))
    out = tmp_path / "bench"
    assert main(["bench", "tum", "--root", str(folder), "--depth", "sensor", "--peer", "orbslam3",
                 "--out", str(out)]) == 0  # our rows stand
    rep = json.loads((out / "report.json").read_text())
    assert rep["rows"][0]["tracked"] == 20 and rep["peer"]["rows"] == [] and rep["peer"]["failed"] == ["room"]
    assert "room: ORB-SLAM3's outputs cannot be evaluated" in capsys.readouterr().err


def test_bench_map_sessions_localise_and_join(tmp_path):
    """--map-frames maps first; --localize then tracks the rest in that map, scored with the mapping session's
    alignment (recomputed here); without it both sessions' frames of the joint map are scored."""
    from pseudo_rgbd.eval.ate import align_trajectory, associate
    from pseudo_rgbd.io.trajectory import read_tum

    folder = write_tum_folder(synth.generate("room", 300, 320, 240, seed=0).select("0:80"), tmp_path / "room",
                              progress=False)
    base = ["bench", "tum", "--root", str(folder), "--depth", "sensor", "--map-frames", "0:40", "--frames", "40:80"]
    out = tmp_path / "loc"
    assert main(base + ["--localize", "--out", str(out)]) == 0
    row = json.loads((out / "report.json").read_text())["rows"][0]
    runs = out / "runs"
    info = json.loads((runs / "room" / "run.json").read_text())
    assert info["map"]["localize"] and row["tracked"] == 40 and row["mapping_tracked"] == 40
    gt1, est1 = read_tum(runs / "room-mapping" / "groundtruth.tum"), read_tum(runs / "room-mapping" / "trajectory.tum")
    i, j = associate(gt1, est1)
    _, S, _ = align_trajectory(est1.subset(j), gt1.subset(i), "se3")
    gt, est = read_tum(runs / "room" / "groundtruth.tum"), read_tum(runs / "room" / "trajectory.tum")
    p = est.positions @ S[:3, :3].T + S[:3, 3]
    assert len(gt) == len(est) == 40
    assert row["ate"] == pytest.approx(float(np.sqrt(np.mean(np.sum((p - gt.positions) ** 2, axis=1)))), rel=1e-9)
    assert row["ate"] < 0.02 and "mapping session" in row["align"]

    out = tmp_path / "joint"
    assert main(base + ["--out", str(out)]) == 0
    row = json.loads((out / "report.json").read_text())["rows"][0]
    assert row["ate_pairs"] == 80 and row["ate"] < 0.02 and row["tracked"] == 40
    assert "both sessions" in (out / "report.md").read_text()
    assert main(["bench", "tum", "--root", str(folder), "--localize", "--out", str(tmp_path / "bad")]) == 1


def test_bench_stream_serves_each_folder_live_and_scores_the_frames_it_kept(tmp_path):
    """--stream 30: the folder played as an MJPEG stream; the row has latency and drops, and the ground truth written
    beside the run is each kept frame's own (matched by frame number, dropped frames left out)."""
    room = synth.generate("room", 300, 320, 240, seed=0).select("0:60")
    folder = write_tum_folder(room, tmp_path / "room", progress=False)
    out = tmp_path / "bench"
    assert main(["bench", "tum", "--root", str(folder), "--model", str(MODELS_DIR / "synthetic"), "--stream", "30",
                 "--out", str(out)]) == 0
    row = json.loads((out / "report.json").read_text())["rows"][0]
    run = out / "runs" / "room"
    info = json.loads((run / "run.json").read_text())
    assert info["live"] and row["stream_hz"] == 30 and row["input_frames"] == 60
    assert row["frames"] + row["dropped"] == 60 and row["tracked"] >= 0.9 * row["frames"]
    assert 0 < row["latency_median"] <= row["latency_p95"]
    kept = sorted(set(range(60)) - set(info["dropped_frames"]))
    from pseudo_rgbd.io.trajectory import read_tum
    gt = read_tum(run / "groundtruth.tum")
    assert np.allclose(gt.poses, room.gt_poses()[kept])
    assert row["ate"] < 0.1 * np.linalg.norm(np.diff(room.gt_poses()[:, :3, 3], axis=0), axis=1).sum()
    assert "latency p95 (ms)" in (out / "report.md").read_text()
    assert main(["bench", "tum", "--root", str(folder), "--stream", "30", "--depth", "sensor",
                 "--out", str(tmp_path / "bad")]) == 1


def test_bench_peer_that_hangs_is_stopped_with_its_children_and_reported(tmp_path, monkeypatch, capsys):
    """A peer that never finishes (its runner's child sleeping) is stopped after --peer-timeout, child included,
    and is a failed peer row; our own row and report are complete."""
    import time

    folder = write_tum_folder(synth.generate("room", 300, 320, 240, seed=0).select("0:20"), tmp_path / "room",
                              progress=False)
    pid_file = tmp_path / "child.pid"
    script = tmp_path / "run.sh"
    script.write_text(f"#!/bin/bash\nsleep 300 &\necho $! > {pid_file}\nwait\n")
    monkeypatch.setenv("PSEUDO_RGBD_ORBSLAM3", str(script))
    out = tmp_path / "bench"
    t0 = time.monotonic()
    assert main(["bench", "tum", "--root", str(folder), "--depth", "sensor", "--peer", "orbslam3",
                 "--peer-timeout", "3", "--out", str(out)]) == 0  # a peer failure is not ours
    assert time.monotonic() - t0 < 120
    rep = json.loads((out / "report.json").read_text())
    assert rep["rows"][0]["tracked"] == 20 and rep["peer"]["rows"] == [] and rep["peer"]["failed"] == ["room"]
    assert "did not finish in 3 s" in capsys.readouterr().err
    stat = Path(f"/proc/{int(pid_file.read_text())}/stat")  # the runner's child went with it (gone, or a zombie)
    time.sleep(0.5)
    assert not stat.exists() or stat.read_text().rsplit(")", 1)[1].split()[0] in ("Z", "X")
