"""`pseudo-rgbd map export`: a run folder as a COLMAP text model and a nerfstudio transforms.json whose poses, camera
and images are the run's keyframes (conventions checked by projecting the map points into the exported views)."""

import json

import cv2
import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.cli.main import main
from pseudo_rgbd.errors import SequenceError
from pseudo_rgbd.geometry.transforms import quat_to_rot
from pseudo_rgbd.io.ply import read_ply_points
from pseudo_rgbd.io.trajectory import read_tum
from pseudo_rgbd.synth.writer import write_tum_folder


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("export")
    folder = write_tum_folder(synth.generate("room", 300, 320, 240).select("0:40"), root / "room", progress=False)
    out = root / "run"
    assert main(["run", str(folder), "--depth", "sensor", "--out", str(out), "--no-progress", "--no-dense",
                 "--rerun", "off", "--frames", "5:40"]) == 0
    return out


def _colmap_images(path):
    rows = [x for x in path.read_text().splitlines() if not x.startswith("#")]
    out = []
    for head in rows[0::2]:  # each image line is followed by its (here empty) 2D points line
        v = head.split()
        qw, qx, qy, qz, tx, ty, tz = map(float, v[1:8])
        T_cw = np.eye(4)
        T_cw[:3, :3] = quat_to_rot(np.array([qx, qy, qz, qw]))
        T_cw[:3, 3] = (tx, ty, tz)
        out.append((int(v[0]), int(v[8]), v[9], T_cw))
    return out


def test_colmap_model_has_the_keyframes_camera_and_images(run_dir, tmp_path):
    out = tmp_path / "colmap"
    assert main(["map", "export", str(run_dir), "--format", "colmap", "--out", str(out)]) == 0
    sparse = out / "sparse" / "0"
    cam = [x for x in (sparse / "cameras.txt").read_text().splitlines() if not x.startswith("#")]
    info = json.loads((run_dir / "run.json").read_text())
    c = info["camera"]
    assert cam == [f"1 PINHOLE 320 240 {c['fx']!r} {c['fy']!r} {c['cx']!r} {c['cy']!r}"]
    kf = read_tum(run_dir / "keyframes.tum")
    imgs = _colmap_images(sparse / "images.txt")
    assert len(imgs) == len(kf) == info["keyframes"] >= 3
    for (iid, cid, name, T_cw), T_wc, stamp in zip(imgs, kf.poses, kf.stamps):
        assert cid == 1 and np.allclose(T_cw @ T_wc, np.eye(4), atol=1e-6)  # world-to-camera
        assert int(name.split(".")[0]) == round(stamp * 30)  # the keyframe's own frame (30 fps timestamps)
        assert cv2.imread(str(out / "images" / name)).shape == (240, 320, 3)
    pts = [x.split() for x in (sparse / "points3D.txt").read_text().splitlines() if not x.startswith("#")]
    xyz, _ = read_ply_points(run_dir / "map_points.ply")
    assert len(pts) == len(xyz) == info["map_points"]
    # the map points seen by a keyframe lie in front of it and project inside its image (the convention is right)
    T_cw = imgs[0][3]
    Xc = xyz @ T_cw[:3, :3].T + T_cw[:3, 3]
    front = Xc[:, 2] > 0.1
    u = c["fx"] * Xc[front, 0] / Xc[front, 2] + c["cx"]
    v = c["fy"] * Xc[front, 1] / Xc[front, 2] + c["cy"]
    inside = (u >= 0) & (u < 320) & (v >= 0) & (v < 240)
    assert inside.sum() > 200


def test_nerfstudio_transforms_are_camera_to_world_in_opengl_axes(run_dir, tmp_path):
    out = tmp_path / "ns"
    assert main(["map", "export", str(run_dir), "--format", "nerfstudio", "--out", str(out)]) == 0
    doc = json.loads((out / "transforms.json").read_text())
    kf = read_tum(run_dir / "keyframes.tum")
    assert (doc["w"], doc["h"]) == (320, 240) and len(doc["frames"]) == len(kf)
    flip = np.diag([1.0, -1.0, -1.0, 1.0])
    for fr, T_wc in zip(doc["frames"], kf.poses):
        assert np.allclose(np.array(fr["transform_matrix"]) @ flip, T_wc, atol=1e-9)
        assert (out / fr["file_path"]).is_file()
    assert len(read_ply_points(out / doc["ply_file_path"])[0]) == json.loads((run_dir / "run.json").read_text())[
        "map_points"]


def test_export_names_what_is_missing(tmp_path, run_dir, capsys):
    with pytest.raises(SequenceError, match=r"run.json not found \(expected the --out folder of `pseudo-rgbd run`\)"):
        from pseudo_rgbd.io.export import export_run

        export_run(tmp_path, "colmap", tmp_path / "x")
    bad = tmp_path / "old"
    bad.mkdir()
    for name in ("keyframes.tum", "map_points.ply"):
        (bad / name).write_bytes((run_dir / name).read_bytes())
    info = json.loads((run_dir / "run.json").read_text())
    del info["camera"]
    (bad / "run.json").write_text(json.dumps(info))
    assert main(["map", "export", str(bad), "--format", "colmap", "--out", str(tmp_path / "y")]) == 1
    assert "run.json: field 'camera'" in capsys.readouterr().err


def test_map_info_summarises_the_run(run_dir, capsys):
    assert main(["map", "info", str(run_dir)]) == 0
    out = capsys.readouterr().out
    info = json.loads((run_dir / "run.json").read_text())
    assert f"{info['frames']} frames ({info['tracked']} tracked), {info['keyframes']} keyframes" in out
    assert f"{info['map_points']} map points" in out and "keyframe path" in out and " m;" in out



def test_colmap_model_reads_back_with_pycolmap(run_dir, tmp_path):
    """The exported text model is what COLMAP itself reads: same images, points and world-to-camera poses."""
    pycolmap = pytest.importorskip("pycolmap")  # a test-only extra (pip install '.[test]')
    out = tmp_path / "colmap"
    assert main(["map", "export", str(run_dir), "--format", "colmap", "--out", str(out)]) == 0
    rec = pycolmap.Reconstruction(str(out / "sparse" / "0"))
    kf = read_tum(run_dir / "keyframes.tum")
    xyz, _ = read_ply_points(run_dir / "map_points.ply")
    assert rec.num_images() == len(kf) and rec.num_points3D() == len(xyz) and rec.num_cameras() == 1
    by_name = {im.name: im for im in rec.images.values()}
    for T_wc, stamp in zip(kf.poses, kf.stamps):
        im = by_name[f"{round(stamp * 30):06d}.jpg"]
        cfw = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        assert np.allclose(cfw.matrix() @ T_wc, np.eye(4)[:3], atol=1e-6)  # (3,4) world-to-camera
    got = np.array(sorted(p.xyz.tolist() for p in rec.points3D.values()))
    assert np.allclose(got, np.array(sorted(xyz.tolist())), atol=1e-5)
