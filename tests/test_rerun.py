"""RerunLogger: save a recording, read the .rrd back with rerun.chunk.RrdReader (rerun-sdk 0.41), check
entities, row counts, frame indices and logged values."""

from __future__ import annotations

import threading
from collections import defaultdict

import numpy as np
import pytest

from pseudo_rgbd.camera import Camera
from pseudo_rgbd.dense import MeshData
from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.geometry.transforms import make_T, so3_exp
from pseudo_rgbd.viz.rerun_logger import VizConfig
from pseudo_rgbd.viz import RerunLogger

import rerun as rr
from rerun.chunk import RrdReader

CAM = Camera(262.5, 262.5, 159.5, 119.5, 320, 240)
N = 23


def read_rrd(path, store=None) -> dict:
    """{(entity, component): [(frame or None, value), ...]} of every row in the first recording."""
    rows = defaultdict(list)
    for ch in RrdReader(path).stream(store=store).to_chunks():
        rb = ch.to_record_batch()
        frames = rb.column("frame").to_pylist() if "frame" in rb.schema.names else [None] * ch.num_rows
        for name in rb.schema.names:
            if ":" in name:
                for f, v in zip(frames, rb.column(name).to_pylist()):
                    rows[(ch.entity_path, name)].append((f, v))
    return rows


def pose(i: int) -> np.ndarray:
    return make_T(so3_exp([0.01 * i, 0.3, -0.02 * i]), [0.1 * i, -0.05 * i, 0.02 * i])


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    out = tmp_path_factory.mktemp("rr")
    rng = np.random.default_rng(0)
    kps = rng.uniform([0, 0], [CAM.width, CAM.height], (40, 2))
    lg = RerunLogger("save", out, cfg=VizConfig(image_scale=0.5, depth_every=2, trajectory_every=5), recording_id="test")
    for i in range(N):
        rgb = rng.integers(0, 255, (CAM.height, CAM.width, 3), dtype=np.uint8)
        depth = np.full((CAM.height, CAM.width), 1.5 + 0.01 * i, np.float32)
        lg.log_frame(i, i / 30.0, pose(i), CAM, rgb, depth, kps, tracked=i != 7)
        lg.log_scalars(i, {"ms/track": 5.0 + i, "tracked_points": 40 - i})
        if i % 10 == 0:
            lg.log_map_points(rng.normal(size=(100 + i, 3)), rng.integers(0, 255, (100 + i, 3)))
            lg.log_keyframes([pose(k) for k in range(0, i + 1, 5)])
    lg.log_loop_edge(pose(0), pose(N - 1))
    lg.log_loop_edge(pose(3), pose(N - 2))
    mesh = MeshData(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32), np.array([[0, 1, 2]], np.int32),
                    np.array([[255, 0, 0]] * 3, np.uint8))
    # from another thread: it must still be stamped with the last frame (Rerun's time is thread-local)
    th = threading.Thread(target=lg.log_mesh, args=(mesh,))
    th.start()
    th.join()
    lg.close()
    return lg, read_rrd(lg.path), kps


def test_recording_written_with_blueprint(recording):
    lg, _, _ = recording
    assert lg.path.name == "recording.rrd" and lg.path.stat().st_size > 0
    r = RrdReader(lg.path)
    assert [s.application_id for s in r.recordings()] == ["pseudo-rgbd"]
    assert len(r.blueprints()) == 1
    bp_rows = read_rrd(lg.path, store=r.blueprints()[0])
    names = [v for key, vals in bp_rows.items() if key[1] == "ViewBlueprint:display_name" for _, v in vals]
    assert sorted(n[0] for n in names) == ["3D", "depth", "image", "plots"]
    origins = [v[0] for key, vals in bp_rows.items() if key[1] == "ViewBlueprint:space_origin" for _, v in vals]
    assert sorted(o.strip("/") for o in origins) == ["plots", "world", "world/camera/image", "world/camera/image"]


def test_entities_and_counts(recording):
    _, rows, _ = recording

    def frames(entity, comp):
        return [f for f, _ in rows[(entity, comp)]]

    assert frames("/world/camera", "Transform3D:translation") == list(range(N))
    assert frames("/world/camera/image", "EncodedImage:blob") == list(range(N))
    assert frames("/world/camera/image/depth", "DepthImage:buffer") == list(range(0, N, 2))
    assert frames("/world/camera/image/keypoints", "Points2D:positions") == list(range(N))
    assert frames("/plots/ms/track", "Scalars:scalars") == list(range(N))
    assert frames("/plots/tracked_points", "Scalars:scalars") == list(range(N))
    assert frames("/world/map_points", "Points3D:positions") == [0, 10, 20]
    assert frames("/world/keyframes", "Points3D:positions") == [0, 10, 20]
    # the trajectory line is re-logged every 5 frames and at close (if it grew since)
    assert frames("/world/trajectory", "LineStrips3D:strips") == [4, 9, 14, 19, N - 1]
    assert frames("/world/loops", "LineStrips3D:strips") == [N - 1, N - 1]
    assert frames("/world/mesh", "Mesh3D:vertex_positions") == [N - 1]
    # static: world view coordinates and the pinhole, once
    assert frames("/world/camera/image", "Pinhole:image_from_camera") == [None]
    assert frames("/world", "ViewCoordinates:xyz") == [None]


def test_logged_values(recording):
    _, rows, kps = recording
    # world-from-camera transform; Rerun stores Mat3x3 column-major
    f, t = rows[("/world/camera", "Transform3D:translation")][9]
    np.testing.assert_allclose(np.array(t).reshape(3), pose(9)[:3, 3], atol=1e-6)
    _, m = rows[("/world/camera", "Transform3D:mat3x3")][9]
    np.testing.assert_allclose(np.array(m).reshape(3, 3).T, pose(9)[:3, :3], atol=1e-6)
    _, rel = rows[("/world/camera", "Transform3D:relation")][9]
    assert np.ravel(rel)[0] == rr.TransformRelation.ParentFromChild.value
    # pinhole of the half-size image
    _, K = rows[("/world/camera/image", "Pinhole:image_from_camera")][0]
    np.testing.assert_allclose(np.array(K).reshape(3, 3).T, CAM.scaled(160, 120).K, atol=1e-5)
    _, res = rows[("/world/camera/image", "Pinhole:resolution")][0]
    assert list(np.ravel(res)) == [160, 120]
    # keypoints rescaled to the logged image, red when tracking is lost
    _, uv = rows[("/world/camera/image/keypoints", "Points2D:positions")][3]
    np.testing.assert_allclose(np.array(uv), (kps + 0.5) * 0.5 - 0.5, atol=1e-4)
    cols = dict(rows[("/world/camera/image/keypoints", "Points2D:colors")])
    assert cols[3] != cols[7]
    # the trajectory holds every camera centre so far; map points keep their count
    _, strips = rows[("/world/trajectory", "LineStrips3D:strips")][-1]
    np.testing.assert_allclose(np.array(strips[0]), [pose(i)[:3, 3] for i in range(N)], atol=1e-6)
    assert [len(v) for _, v in rows[("/world/map_points", "Points3D:positions")]] == [100, 110, 120]
    assert [len(v) for _, v in rows[("/world/keyframes", "Points3D:positions")]] == [1, 3, 5]
    assert len(rows[("/world/loops", "LineStrips3D:strips")][-1][1]) == 2
    assert [v for _, v in rows[("/plots/ms/track", "Scalars:scalars")]][:3] == [[5.0], [6.0], [7.0]]


def test_off_mode_logs_nothing(tmp_path):
    lg = RerunLogger("off", tmp_path)
    lg.log_frame(0, 0.0, np.eye(4), CAM, np.zeros((240, 320, 3), np.uint8))
    lg.log_scalars(0, {"a": 1.0})
    lg.close()
    assert not lg.enabled and list(tmp_path.iterdir()) == []


def test_bad_mode_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="--rerun 'window': expected one of off, save"):
        RerunLogger("window", tmp_path)
    with pytest.raises(ConfigError, match="--rerun connect: expected the viewer's URL in --rerun-url"):
        RerunLogger("connect", tmp_path)


def test_the_slam_observer_shows_loop_edges_and_a_loaded_map(tmp_path):
    """RerunObserver: a loaded map's keyframes and points before the first frame, each closed loop as a line
    between its two keyframes at their corrected poses."""
    from types import SimpleNamespace

    from pseudo_rgbd.slam.keyframe import KeyFrame
    from pseudo_rgbd.slam.map import Map
    from pseudo_rgbd.observers import RerunObserver

    m = Map()
    for k in range(3):
        m.keyframes[k] = KeyFrame.restore(kf_id=k, T_wc=pose(4 * k), mp=np.zeros(0, np.int64))
    ids = m.points.add(np.array([[0.0, 0, 1], [1, 0, 2]]), np.zeros((2, 32), np.uint8), np.tile([0.0, 0, 1], (2, 1)),
                       np.ones(2), np.zeros(2, np.int64), 1.2, 8, 0)
    assert len(ids) == 2
    obs = RerunObserver("save", tmp_path, None)
    obs.on_map_loaded(m)
    obs.on_loop(SimpleNamespace(kf_id=2, cand_id=0), m)
    obs.logger.close()
    rows = read_rrd(obs.logger.path)
    f, centres = rows[("/world/keyframes", "Points3D:positions")][-1]
    assert f == 0 and np.allclose(centres, [pose(4 * k)[:3, 3] for k in range(3)])
    assert len(rows[("/world/map_points", "Points3D:positions")][-1][1]) == 2
    (strip,) = rows[("/world/loops", "LineStrips3D:strips")][-1][1]
    assert np.allclose(strip, [pose(0)[:3, 3], pose(8)[:3, 3]])
