"""Saved maps (`run --save-map / --load-map / --localize`, `map info / export` of a saved map): the round trip keeps
the map as it was, localisation reproduces the poses that built it, a second session joins the first, and a map
from another camera or vocabulary is refused with a message naming the field."""

import dataclasses
import json

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.api import Slam
from pseudo_rgbd.cli.main import main
from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.eval.ate import ate
from pseudo_rgbd.io.trajectory import read_tum
from pseudo_rgbd.slam.map_io import check_compatible, load_map, read_manifest
from pseudo_rgbd.synth.writer import write_tum_folder

FLAGS = ["--depth", "sensor", "--no-progress", "--no-dense", "--rerun", "off", "--deterministic"]


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    root = tmp_path_factory.mktemp("maps")
    seq = synth.generate("room", 300, 320, 240).select("0:110")
    return write_tum_folder(seq, root / "room", progress=False), root


@pytest.fixture(scope="module")
def mapped(room):
    """Frames 0:70 mapped and saved."""
    folder, root = room
    assert main(["run", str(folder), "--frames", "0:70", "--out", str(root / "r1"), "--save-map",
                 str(root / "map")] + FLAGS) == 0
    return folder, root


def test_saved_map_loads_back_equal(room):
    folder, root = room
    seq = synth.generate("room", 300, 320, 240).select("0:40")
    slam = Slam(seq.camera, depth="sensor", overrides=["local_mapping_thread=false"])
    for fd in seq:
        slam.track(fd.image, fd.timestamp, depth=fd.depth)
    man = slam.save_map(root / "eq")
    assert man["depth"] == "sensor" and man["vocabulary"]["file"] == "orb_k10_L5.npz"
    s = slam.system
    got = load_map(root / "eq")
    a, b = s.map, got.map
    assert sorted(a.keyframes) == sorted(b.keyframes) and len(a.keyframes) >= 3
    for k, ka in a.keyframes.items():
        kb = b.keyframes[k]
        assert np.array_equal(ka.T_wc, kb.T_wc) and np.array_equal(ka.uv, kb.uv)
        assert np.array_equal(ka.desc, kb.desc) and np.array_equal(ka.mp, kb.mp)
        assert np.array_equal(ka.octave, kb.octave) and np.array_equal(ka.depth, kb.depth, equal_nan=True)
        assert ka.covis == kb.covis and ka.parent == kb.parent and ka.bad == kb.bad and ka.segment == kb.segment
    n = a.points.n
    assert n == b.points.n > 500
    for f in ("pos", "desc", "normal", "dmin", "dmax", "bad", "first_kf", "color"):
        assert np.array_equal(getattr(a.points, f)[:n], getattr(b.points, f)[:n]), f
    assert a.points.obs == b.points.obs
    # the frame records give the same poses from the loaded map
    rec = got.sessions[0]
    assert len(rec.index) == 40 and np.allclose(
        np.stack([b.kf_pose(int(k)) @ T for k, T in zip(rec.ref_kf, rec.T_ref_c)]), s.finish().poses, atol=1e-12)


def test_localize_reproduces_the_keyframe_poses_that_built_the_map(mapped):
    folder, root = mapped
    out = root / "loc"
    assert main(["run", str(folder), "--frames", "0:70", "--out", str(out), "--load-map", str(root / "map"),
                 "--localize"] + FLAGS) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["keyframes"] == 0 and info["tracked"] == 70 and info["map"]["localize"]
    assert info["map_points"] == read_manifest(root / "map")["map_points"]  # nothing added
    kf = read_tum(root / "r1" / "keyframes.tum")
    tr = read_tum(out / "trajectory.tum")
    at = {round(t, 6): T for t, T in zip(tr.stamps, tr.poses)}
    d = [np.linalg.norm(at[round(t, 6)][:3, 3] - T[:3, 3]) for t, T in zip(kf.stamps, kf.poses)]
    assert len(d) >= 3 and max(d) < 0.01


def test_second_session_joins_the_map(mapped, capsys):
    folder, root = mapped
    out = root / "s2"
    assert main(["run", str(folder), "--frames", "70:110", "--out", str(out), "--load-map", str(root / "map"),
                 "--save-map", str(root / "map2")] + FLAGS) == 0
    info = json.loads((out / "run.json").read_text())
    assert info["tracked"] == 40 and info["relocalizations"] >= 1 and info["lost_frames"] == []
    assert info["stats"]["segments"] == 1  # relocalised into the saved map, no new segment
    man = read_manifest(root / "map2")
    assert [s["frames"] for s in man["sessions"]] == ["0:70", "70:110"]
    assert man["keyframes"] > read_manifest(root / "map")["keyframes"]
    saved = load_map(root / "map2")
    assert {k.session for k in saved.map.good_keyframes()} == {0, 1}
    # every frame of both sessions in one frame of reference: the exact depth gives a tight ATE against the truth
    assert main(["map", "export", str(root / "map2"), "--format", "tum", "--out", str(root / "exp")]) == 0
    est = read_tum(root / "exp" / "trajectory.tum")
    gt = read_tum(root / "r1" / "groundtruth.tum")
    gt2 = read_tum(out / "groundtruth.tum")
    assert len(est) == 110
    from pseudo_rgbd.io.trajectory import Trajectory

    gt_all = Trajectory(np.concatenate([gt.stamps, gt2.stamps]), np.concatenate([gt.poses, gt2.poses]))
    assert ate(gt_all, est, align="se3")["rmse"] < 0.03
    capsys.readouterr()
    assert main(["map", "info", str(root / "map2")]) == 0
    text = capsys.readouterr().out
    assert "session 0:" in text and "session 1:" in text and "frames 70:110 (40/40 tracked" in text


def test_a_map_from_another_camera_or_vocabulary_is_refused(mapped, capsys):
    folder, root = mapped
    saved = load_map(root / "map")
    voc = saved.manifest["vocabulary"]
    cam = saved.camera
    assert check_compatible(saved, cam, voc, "sensor", None, root / "map") == []
    with pytest.raises(ConfigError, match=r"map.json: field 'camera.fx'"):
        check_compatible(saved, dataclasses.replace(cam, fx=cam.fx * 1.1), voc, "sensor", None, root / "map")
    with pytest.raises(ConfigError, match=r"field 'vocabulary.sha256'"):
        check_compatible(saved, cam, {"file": "other.npz", "sha256": "0" * 64}, "sensor", None, root / "map")
    w = check_compatible(saved, cam, voc, "net", {"path": "models/x", "sha256": "1"}, root / "map")
    assert len(w) == 1 and "--depth sensor" in w[0]
    # through the command line: another tracking resolution is another camera (one line, no traceback)
    capsys.readouterr()
    code = main(["run", str(folder), "--frames", "0:5", "--out", str(root / "bad"), "--load-map", str(root / "map"),
                 "--set", "tracking_width=160"] + FLAGS)
    err = capsys.readouterr().err
    assert code != 0 and "field 'camera.width'" in err and "Traceback" not in err


def test_damaged_or_missing_maps_are_named(mapped, tmp_path, capsys):
    folder, root = mapped
    with pytest.raises(ConfigError, match="not a saved map"):
        load_map(tmp_path)
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(root / "map", bad)
    with open(bad / "map.npz", "r+b") as f:
        f.seek(100)
        f.write(b"\0\0\0\0")
    with pytest.raises(ConfigError, match=r"map.npz: SHA-256 differs"):
        load_map(bad)
    capsys.readouterr()
    assert main(["run", str(folder), "--out", str(tmp_path / "o"), "--localize"] + FLAGS) != 0
    assert "--localize" in capsys.readouterr().err


def test_observers_see_the_loaded_map_before_the_first_frame(mapped):
    folder, root = mapped
    seq = synth.generate("room", 300, 320, 240).select("0:3")
    seen = []

    class Obs:
        def on_map_loaded(self, m):
            seen.append((len(m.good_keyframes()), len(m.points.good_ids())))

    slam = Slam(seq.camera, depth="sensor", overrides=["local_mapping_thread=false"])
    slam.system.observers.append(Obs())
    saved = load_map(root / "map")
    assert slam.load_map(root / "map", localize=True) == []  # same camera, vocabulary and depth: no warning
    assert seen == [(saved.manifest["keyframes"], saved.manifest["map_points"])]
    p = slam.track(seq[0].image, seq[0].timestamp, depth=seq[0].depth)
    assert p.tracked  # relocalised on its first frame
    slam.finish()


def test_localize_goes_on_by_odometry_where_the_saved_map_ends(room, tmp_path):
    """ORB-SLAM2's localisation mode: past the saved map's end, frames are tracked on the last frame's depth points
    (listed as odometry frames), not lost, and nothing is added to the map."""
    folder, root = room
    assert main(["run", str(folder), "--frames", "0:25", "--out", str(tmp_path / "m"), "--save-map",
                 str(tmp_path / "map")] + FLAGS) == 0
    out = tmp_path / "loc"
    assert main(["run", str(folder), "--frames", "0:110", "--out", str(out), "--load-map", str(tmp_path / "map"),
                 "--localize"] + FLAGS) == 0
    info = json.loads((out / "run.json").read_text())
    odo = info["stats"]["odometry_frames"]
    assert info["tracked"] == 110 and info["keyframes"] == 0 and len(odo) >= 20 and min(odo) >= 25
    assert ate(read_tum(out / "groundtruth.tum"), read_tum(out / "trajectory.tum"), align="se3")["rmse"] < 0.02


def test_a_two_session_map_exports_to_colmap_and_nerfstudio(mapped, tmp_path):
    """Every session's keyframes, with its images re-read from that session's input, at the map's poses."""
    pycolmap = pytest.importorskip("pycolmap")  # a test-only extra (pip install '.[test]')
    folder, root = mapped
    assert main(["run", str(folder), "--frames", "70:110", "--out", str(tmp_path / "s2"), "--load-map",
                 str(root / "map"), "--save-map", str(tmp_path / "map")] + FLAGS) == 0
    kfs = sorted(load_map(tmp_path / "map").map.good_keyframes(), key=lambda k: (k.session, k.id))
    assert {k.session for k in kfs} == {0, 1}
    assert main(["map", "export", str(tmp_path / "map"), "--format", "colmap", "--out", str(tmp_path / "c")]) == 0
    rec = pycolmap.Reconstruction(str(tmp_path / "c" / "sparse" / "0"))
    assert rec.num_images() == len(kfs) and rec.num_points3D() == load_map(tmp_path / "map").map.points.good_ids().size
    by_name = {im.name: im for im in rec.images.values()}
    for k in kfs:  # session number, then the frame's source index (30 fps timestamps)
        im = by_name[f"{k.session:02d}_{round(k.timestamp * 30):06d}.jpg"]
        cfw = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        assert np.allclose(cfw.matrix() @ k.T_wc, np.eye(4)[:3], atol=1e-6)
        assert (tmp_path / "c" / "images" / im.name).is_file()
    assert main(["map", "export", str(tmp_path / "map"), "--format", "nerfstudio", "--out", str(tmp_path / "n")]) == 0
    doc = json.loads((tmp_path / "n" / "transforms.json").read_text())
    assert len(doc["frames"]) == len(kfs) and {"fl_x", "fl_y", "cx", "cy", "w", "h"} <= set(doc)
    T = np.array(doc["frames"][-1]["transform_matrix"]) @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL -> OpenCV axes
    assert np.allclose(T, kfs[-1].T_wc, atol=1e-9)
