"""Sequence readers: the real datasets, constructed folders/videos of every format, bad inputs."""

from __future__ import annotations

import pickle
import tracemalloc
import warnings

import cv2
import numpy as np
import pytest

from pseudo_rgbd.errors import CalibrationError, SequenceError
from pseudo_rgbd.geometry.transforms import rot_to_quat
from pseudo_rgbd.io import sequences as S
from pseudo_rgbd.io.sequences import (ImageFolderSequence, KittiSequence, SevenScenesSequence, TUMSequence,
                                      VideoSequence, associate, open_sequence)
from pseudo_rgbd.io.video import write_video


# ----------------------------------------------------------------------------- real data


def test_sevenscenes_real(sevenscenes_dir):
    seq = open_sequence(sevenscenes_dir)
    assert isinstance(seq, SevenScenesSequence) and len(seq) == 1000
    cam = seq.camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy, cam.width, cam.height) == (585, 585, 320, 240, 640, 480)
    f = seq[0]
    assert f.image.shape == (480, 640, 3) and f.image.dtype == np.uint8
    assert f.depth.shape == (480, 640) and f.depth.dtype == np.float32
    valid = f.depth[f.depth > 0]
    assert valid.size > 0.3 * f.depth.size
    assert 0.3 < np.percentile(valid, 1) and np.percentile(valid, 99) < 5.0
    raw = cv2.imread(str(sevenscenes_dir / "frame-000000.depth.png"), cv2.IMREAD_UNCHANGED)
    assert np.allclose(f.depth, raw.astype(np.float32) / 1000.0)
    pose_file = np.loadtxt(sevenscenes_dir / "frame-000000.pose.txt")
    assert np.array_equal(f.pose_gt[0], pose_file[0]) and np.array_equal(f.pose_gt, pose_file)
    assert f.timestamp == 0.0 and seq[30].timestamp == pytest.approx(1.0)
    sel = open_sequence(sevenscenes_dir, frames="800:1000:50")
    assert [fr.index for fr in sel] == [800, 850, 900, 950]
    gt = sel.gt_poses()
    assert gt.shape == (4, 4, 4)
    assert np.array_equal(gt[2], np.loadtxt(sevenscenes_dir / "frame-000900.pose.txt"))


def test_kitti_real(kitti_dir):
    seq_dir = kitti_dir / "sequences" / "07"
    seq = open_sequence(seq_dir)
    assert isinstance(seq, KittiSequence) and len(seq) == 160  # times.txt/poses have 1101 entries
    cam = seq.camera
    assert cam.fx == 707.0912 and cam.size == (1226, 370) and (cam.cx, cam.cy) == (601.8873, 183.1104)
    f = seq[10]
    assert f.image.shape == (370, 1226, 3)
    assert np.array_equal(f.image[..., 0], f.image[..., 1]) and np.array_equal(f.image[..., 0], f.image[..., 2])
    grey = cv2.imread(str(seq_dir / "image_0" / "000010.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(f.image[..., 0], grey)
    line10 = np.array([float(x) for x in (kitti_dir / "poses" / "07.txt").read_text().splitlines()[10].split()])
    assert np.array_equal(f.pose_gt[:3].ravel(), line10) and np.array_equal(f.pose_gt[3], [0, 0, 0, 1])
    times = np.loadtxt(seq_dir / "times.txt")
    assert len(times) == 1101 and f.timestamp == times[10]
    sel = open_sequence(seq_dir, frames="100::20")
    assert [fr.index for fr in sel] == [100, 120, 140]
    assert [fr.timestamp for fr in sel] == list(times[[100, 120, 140]])
    gt = sel.gt_poses()
    assert gt.shape == (3, 4, 4) and np.array_equal(gt[1], seq[120].pose_gt)
    # the image folder itself is recognised too
    assert len(open_sequence(seq_dir / "image_0")) == 160


# ----------------------------------------------------------------------------- KITTI, constructed


def _fake_kitti(root, n, size=(64, 32), image_dir="image_0", poses=None):
    seq = root / "sequences" / "05"
    (seq / image_dir).mkdir(parents=True)
    img = np.random.default_rng(0).integers(0, 255, (size[1], size[0]), dtype=np.uint8)
    data = cv2.imencode(".png", img)[1].tobytes()
    for i in range(n):
        (seq / image_dir / f"{i:06d}.png").write_bytes(data)
    P = "P{k}: 100 0 {cx} {tx} 0 100 16 0 0 0 1 0\n"
    (seq / "calib.txt").write_text("".join(P.format(k=k, cx=31.5 + k, tx=-50.0 * (k % 2)) for k in range(4)))
    (seq / "times.txt").write_text("".join(f"{0.1 * i + 0.003:.6e}\n" for i in range(n + 5)))
    if poses is not None:
        (root / "poses").mkdir()
        (root / "poses" / "05.txt").write_text("".join(" ".join(f"{v:.6e}" for v in T[:3].ravel()) + "\n"
                                                       for T in poses))
    return seq


def test_kitti_streaming_is_lazy(tmp_path, monkeypatch):
    """4541 frames (KITTI 00 length): iterating loads one frame at a time and holds none."""
    n = 4541
    seq_dir = _fake_kitti(tmp_path, n, size=(64, 32))
    loads = [0]
    real = S._read_rgb

    def counting_read(p):
        loads[0] += 1
        return real(p)

    monkeypatch.setattr(S, "_read_rgb", counting_read)
    seq = open_sequence(seq_dir)
    assert len(seq) == n and loads[0] == 1  # opening reads only the first image (for the size)
    loads[0] = 0
    tracemalloc.start()
    try:
        for k, fr in enumerate(seq):
            assert loads[0] == k + 1  # the k-th frame is loaded when it is reached, not before
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert fr.index == n - 1 and fr.timestamp == pytest.approx(0.1 * (n - 1) + 0.003)
    held_all = n * 64 * 32 * 3  # 27.9 MB if all frames were kept
    assert peak < held_all / 10, f"peak {peak} B while iterating"


def test_kitti_prefers_image_2_and_gt(tmp_path):
    rng = np.random.default_rng(1)
    poses = [np.eye(4) for _ in range(8)]
    for T in poses:
        T[:3, 3] = rng.normal(size=3)
    seq_dir = _fake_kitti(tmp_path, 10, image_dir="image_2", poses=poses)
    (seq_dir / "image_0").mkdir()
    cv2.imwrite(str(seq_dir / "image_0" / "000000.png"), np.zeros((32, 64), np.uint8))
    seq = open_sequence(seq_dir)
    assert seq.image_dir.name == "image_2" and seq.camera.cx == 33.5  # P2
    assert seq.camera.bf == pytest.approx(50.0)
    gt = seq.gt_poses()
    assert gt.shape == (10, 4, 4)
    assert np.allclose(gt[:8], np.stack(poses), atol=1e-6) and np.all(np.isnan(gt[8:]))
    assert seq[9].pose_gt is None
    with pytest.raises(CalibrationError, match=r"calib\.yaml.*'width'.*64x32"):
        (tmp_path / "calib.yaml").write_text("fx: 100\nfy: 100\ncx: 32\ncy: 16\nwidth: 128\nheight: 64\n")
        open_sequence(seq_dir, calib=tmp_path / "calib.yaml")


# ----------------------------------------------------------------------------- image folder


def test_image_folder_natural_order_and_skip(tmp_path):
    for i in (10, 2, 1, 33):
        img = np.full((24, 32, 3), i * 7, np.uint8)
        img[0, 0] = (255, 0, 0)  # RGB red in the corner: checks the channel order
        cv2.imwrite(str(tmp_path / f"img{i}.png"), img[..., ::-1])
    (tmp_path / "img20.jpg").write_bytes(b"not a jpeg")
    (tmp_path / "notes.txt").write_text("ignored")
    seq = open_sequence(tmp_path)
    assert isinstance(seq, ImageFolderSequence) and seq.camera is None
    assert [p.name for p in seq.files] == ["img1.png", "img2.png", "img10.png", "img20.jpg", "img33.png"]
    with pytest.warns(UserWarning, match=r"img20\.jpg: frame 3 cannot be read"):
        frames = list(seq)
    assert [f.index for f in frames] == [0, 1, 2, 4]
    assert [int(f.image[5, 5, 0]) for f in frames] == [7, 14, 70, 231]
    assert tuple(frames[0].image[0, 0]) == (255, 0, 0)
    assert frames[2].timestamp == pytest.approx(2 / 30)
    with pytest.raises(SequenceError, match=r"img20\.jpg"):
        seq[3]
    # camera from a cam.txt in the folder; fps from a calib
    (tmp_path / "cam.txt").write_text("30 0 16\n0 30 12\n0 0 1\n")
    assert open_sequence(tmp_path).camera.K[0, 2] == 16
    (tmp_path / "c.yaml").write_text("fx: 30\nfy: 30\ncx: 16\ncy: 12\nwidth: 32\nheight: 24\nfps: 5\n")
    seq = open_sequence(tmp_path, frames="1:", calib=tmp_path / "c.yaml")
    assert seq[0].index == 1 and seq[0].timestamp == pytest.approx(0.2)


def test_bad_paths(tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(SequenceError, match=r"empty: folder has no images"):
        open_sequence(empty)
    with pytest.raises(SequenceError, match=r"nothere: no such file or folder"):
        open_sequence(tmp_path / "nothere")
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(SequenceError, match=r"a\.txt: not a video file"):
        open_sequence(tmp_path / "a.txt")
    (tmp_path / "bad.mp4").write_bytes(b"\x00" * 1000)
    with pytest.raises(SequenceError, match=r"bad\.mp4: cannot be opened as a video"):
        open_sequence(tmp_path / "bad.mp4")
    with pytest.raises(SequenceError, match=r"STEP must be positive"):
        open_sequence(_img_dir(tmp_path), frames="::0")


def _img_dir(tmp_path):
    d = tmp_path / "imgs"
    d.mkdir()
    cv2.imwrite(str(d / "0.png"), np.zeros((4, 4), np.uint8))
    return d


# ----------------------------------------------------------------------------- video


def _write_test_video(path, n=20, size=(64, 48), fps=10.0, fourcc="mp4v", texture=False):
    """Frame i: grey level 10 + 12 i (identifies the frame after lossy coding), plus +-20 noise
    with ``texture`` (so that frames, not the container header, make up most of the file)."""
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, size)
    assert vw.isOpened()
    rng = np.random.default_rng(0)
    for i in range(n):
        noise = rng.integers(-20, 21, (size[1], size[0], 3)) if texture else 0
        vw.write(np.clip(np.full((size[1], size[0], 3), 10 + 12 * i) + noise, 0, 255).astype(np.uint8))
    vw.release()


def _level(img):
    return int(round((float(np.median(img)) - 10) / 12))


def test_video_read_in_order_and_seek(tmp_path):
    v = tmp_path / "clip.mp4"
    _write_test_video(v)
    seq = open_sequence(v)
    assert isinstance(seq, VideoSequence) and len(seq) == 20 and seq.fps == 10.0 and seq.camera is None
    frames = list(seq)
    assert [f.index for f in frames] == list(range(20))
    assert [_level(f.image) for f in frames] == list(range(20))
    assert frames[0].image.shape == (48, 64, 3) and frames[7].timestamp == pytest.approx(0.7)
    # random access (seek) gives the same frames, in any order
    assert [_level(seq[k].image) for k in (13, 2, 3, 19, 0)] == [13, 2, 3, 19, 0]
    sel = open_sequence(v, frames="5:15:3")
    assert [(f.index, _level(f.image)) for f in sel] == [(5, 5), (8, 8), (11, 11), (14, 14)]
    assert [_level(f.image) for f in pickle.loads(pickle.dumps(seq))] == list(range(20))  # after seq[...]
    # calibration must match the frame size
    (tmp_path / "c.yaml").write_text("fx: 50\nfy: 50\ncx: 32\ncy: 24\nwidth: 64\nheight: 48\n")
    assert open_sequence(v, calib=tmp_path / "c.yaml").camera.size == (64, 48)
    (tmp_path / "c.yaml").write_text("fx: 50\nfy: 50\ncx: 32\ncy: 24\nwidth: 640\nheight: 480\n")
    with pytest.raises(CalibrationError, match=r"c\.yaml: field 'width': expected 64 to match the frames \(64x48\)"):
        open_sequence(v, calib=tmp_path / "c.yaml")


def test_truncated_video(tmp_path):
    full = tmp_path / "full.avi"
    _write_test_video(full, n=20, fourcc="MJPG", texture=True)
    data = full.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    with pytest.warns(UserWarning, match=r"cut\.avi: the video reports 20 frames but only \d+ can be decoded"):
        seq = open_sequence(cut)
    assert 5 <= len(seq) < 20
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        levels = [_level(f.image) for f in seq]
    assert levels == list(range(len(seq)))
    # an mp4 cut before its index (moov atom) cannot be opened at all: a clear error, no cv2 traceback
    mp4 = tmp_path / "full.mp4"
    _write_test_video(mp4)
    (tmp_path / "cut.mp4").write_bytes(mp4.read_bytes()[:-200])
    with pytest.raises(SequenceError, match=r"cut\.mp4: cannot be opened as a video.*truncated"):
        open_sequence(tmp_path / "cut.mp4")


@pytest.mark.parametrize("even,expected", [("pad", (66, 48)), ("crop", (64, 46))])
def test_write_video_odd_size(tmp_path, even, expected):
    frames = [np.full((47, 65, 3), (40 * i, 100, 200 - 40 * i), np.uint8) for i in range(5)]
    out = tmp_path / "odd.mp4"
    assert write_video(out, iter(frames), fps=5, even=even) == 5
    seq = open_sequence(out)
    assert len(seq) == 5 and seq[0].image.shape[1::-1] == expected and seq.fps == 5.0
    for f, ref in zip(seq, frames):  # colours (RGB order) survive the round trip
        assert np.allclose(np.median(f.image.reshape(-1, 3), 0), ref[0, 0], atol=6)


# ----------------------------------------------------------------------------- TUM


def _tum_associate_reference(a, b, max_dt):
    """TUM associate.py (offset 0) written the slow way."""
    cands = sorted((abs(x - y), x, y) for x in a for y in b if abs(x - y) < max_dt)
    ua, ub, out = set(), set(), {}
    for _, x, y in cands:
        if x not in ua and y not in ub:
            ua.add(x)
            ub.add(y)
            out[x] = y
    return out


def test_associate_matches_tum_reference():
    rng = np.random.default_rng(3)
    a = np.sort(rng.uniform(0, 10, 300))
    b = np.sort(rng.uniform(0, 10, 280))
    ours = {a[i]: b[j] for i, j in associate(a, b, 0.02).items()}
    assert ours == _tum_associate_reference(list(a), list(b), 0.02) and len(ours) > 50


def _gt_pose(t):
    """Analytic trajectory: constant velocity, constant yaw rate (exactly what lerp+slerp reproduce)."""
    th = 0.3 * t
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [0.5 * t, -0.2 * t, 1.0 + 0.1 * t]
    return T


def test_tum_folder(tmp_path):
    t0 = 1305031102.175304
    n = 10
    (tmp_path / "rgb").mkdir()
    (tmp_path / "depth").mkdir()
    rgb_t = t0 + np.arange(n) / 30.0
    # depth: +7 ms offset; frame 3 has none; frame 6's depth is 25 ms early (not associated)
    depth_t = {i: rgb_t[i] + 0.007 for i in range(n) if i != 3}
    depth_t[6] = rgb_t[6] - 0.025  # 8 ms from frame 5, which keeps its own closer (7 ms) depth
    rgb_lines, depth_lines = ["# color images", "# timestamp filename"], ["# depth maps"]
    for i in range(n):
        name = f"rgb/{rgb_t[i]:.6f}.png"
        cv2.imwrite(str(tmp_path / name), np.full((12, 16, 3), 20 * i, np.uint8))
        rgb_lines.append(f"{rgb_t[i]:.6f} {name}")
        if i in depth_t:
            dn = f"depth/{depth_t[i]:.6f}.png"
            cv2.imwrite(str(tmp_path / dn), np.full((12, 16), 5000 * (1 + i), np.uint16))
            depth_lines.append(f"{depth_t[i]:.6f} {dn}")
    depth_lines[1:] = sorted(depth_lines[1:])
    (tmp_path / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (tmp_path / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    # ground truth at 100 Hz from 4 ms after frame 0 to t0 + 0.264 s (before frames 8 and 9)
    gt_t = t0 + 0.004 + np.arange(0, 27) * 0.01
    gt_lines = ["# ground truth trajectory", "# timestamp tx ty tz qx qy qz qw"]
    for t in gt_t:
        T = _gt_pose(t - t0)
        gt_lines.append(f"{t:.6f} " + " ".join(f"{v:.12f}" for v in (*T[:3, 3], *rot_to_quat(T[:3, :3]))))
    (tmp_path / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")

    seq = open_sequence(tmp_path)
    assert isinstance(seq, TUMSequence) and len(seq) == n and seq.camera is None  # no TUM default assumed
    frames = list(seq)
    assert [f.timestamp for f in frames] == [float(f"{t:.6f}") for t in rgb_t]
    for i, f in enumerate(frames):
        assert int(f.image[0, 0, 0]) == 20 * i
        if i in (3, 6):
            assert f.depth is None
        else:
            assert f.depth.dtype == np.float32 and np.allclose(f.depth, 1.0 + i)
    # frame 0 (0.004 s before the first gt sample) -> nearest; frames 1..7 interpolated; 8, 9 after the end
    for i in range(1, 8):
        assert np.allclose(frames[i].pose_gt, _gt_pose(frames[i].timestamp - t0), atol=1e-6), i
    assert np.allclose(frames[0].pose_gt, _gt_pose(0.004), atol=1e-6)
    assert frames[8].pose_gt is not None and frames[9].pose_gt is None  # 8 is 2.7 ms after the last sample
    gt = open_sequence(tmp_path, frames="::3").gt_poses()
    assert gt.shape == (4, 4, 4) and np.allclose(gt[1], frames[3].pose_gt) and np.all(np.isnan(gt[3]))
    # camera from a cam.yaml in the folder; its DepthMapFactor overrides 5000
    (tmp_path / "cam.yaml").write_text("fx: 10\nfy: 10\ncx: 8\ncy: 6\nwidth: 16\nheight: 12\ndepth_map_factor: 1000\n")
    seq = open_sequence(tmp_path)
    assert seq.camera.fx == 10 and np.allclose(seq[0].depth, 5.0)
    # an associations.txt (associate.py output, rgb first) defines the frames, as ORB-SLAM2 reads them:
    # its pairs only, even against depth.txt; rgb.txt is not needed then
    pairs = [(i, j) for i, j in ((0, 0), (2, 2), (4, 5), (7, 7))]
    lines = ["# rgb depth"] + [f"{rgb_t[i]:.6f} rgb/{rgb_t[i]:.6f}.png {depth_t[j]:.6f} depth/{depth_t[j]:.6f}.png"
                               for i, j in pairs]
    (tmp_path / "associations.txt").write_text("\n".join(lines) + "\n")
    (tmp_path / "rgb.txt").unlink()
    seq = open_sequence(tmp_path)
    assert isinstance(seq, TUMSequence) and len(seq) == 4
    fr = list(seq)
    assert [int(f.image[0, 0, 0]) for f in fr] == [0, 40, 80, 140]
    assert np.allclose(fr[2].depth, 30.0)  # frame 4 is paired with depth map 5 (5000 x 6 / 1000)
    assert fr[1].pose_gt is not None and np.allclose(fr[1].pose_gt, _gt_pose(fr[1].timestamp - t0), atol=1e-6)
    (tmp_path / "associations.txt").write_text("1.0 rgb/a.png 1.01\n")
    with pytest.raises(SequenceError, match="associations.txt: line 1"):
        open_sequence(tmp_path)


def test_calibration_presets_by_name():
    from pseudo_rgbd.camera.calib import load_calibration, preset_names

    assert {"tum-fr1", "tum-fr2", "tum-fr3"} <= set(preset_names())
    fr1 = load_calibration("tum-fr1", image_size=(640, 480))
    assert (fr1.fx, fr1.fy, fr1.cx, fr1.cy) == (517.3, 516.5, 318.6, 255.3) and fr1.dist[0] == 0.2624
    assert fr1.depth_map_factor == 5000.0
    fr3 = load_calibration("tum-fr3")
    assert fr3.fy == 539.2 and not any(fr3.dist)
    with pytest.raises(CalibrationError, match="preset name: .*tum-fr1"):
        load_calibration("tum-fr4")


# ----------------------------------------------------------------------------- 7-Scenes, constructed


def test_sevenscenes_constructed(tmp_path):
    scene = tmp_path / "scene"
    seq_dir = scene / "seq-01"
    seq_dir.mkdir(parents=True)
    (scene / "camera-intrinsics.txt").write_text("20 0 8\n0 20 6\n0 0 1\n")
    for i in range(3):
        cv2.imwrite(str(seq_dir / f"frame-{i:06d}.color.png"), np.full((12, 16, 3), 50 * i, np.uint8))
        d = np.full((12, 16), 1500, np.uint16)
        d[0, :4] = 0
        d[1, :4] = 65535  # original 7-Scenes marks invalid depth with 65535
        cv2.imwrite(str(seq_dir / f"frame-{i:06d}.depth.png"), d)
        T = np.eye(4)
        T[0, 3] = i
        if i == 2:
            T[1, 1] = np.inf
        np.savetxt(seq_dir / f"frame-{i:06d}.pose.txt", T)
    seq = open_sequence(seq_dir)
    assert isinstance(seq, SevenScenesSequence) and seq.camera.K[0, 2] == 8 and len(seq) == 3
    f = seq[1]
    assert f.depth[0, :4].max() == 0 and f.depth[1, :4].max() == 0 and np.allclose(f.depth[2:], 1.5)
    assert f.pose_gt[0, 3] == 1.0 and f.timestamp == pytest.approx(1 / 30)
    with pytest.warns(UserWarning, match=r"frame-000002\.pose\.txt: pose has non-finite values"):
        assert seq[2].pose_gt is None
    seq.read_depth = False  # a run on network depth: the depth PNGs are not decoded
    assert seq[1].depth is None and seq[1].image.shape == (12, 16, 3) and seq.has_depth()
    assert not seq.read_depth
