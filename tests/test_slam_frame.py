"""Keypoint depth next to depth edges (edge_masked_depth) and the run's --set / sensor-motion defaults."""

from __future__ import annotations

import numpy as np
import pytest

from pseudo_rgbd.slam.config import SlamConfig
from pseudo_rgbd.slam.frame import edge_masked_depth


def test_edge_masked_depth_drops_pixels_near_edges_and_holes():
    d = np.full((40, 60), 2.0, np.float32)
    d[:, 30:] = 4.0  # a depth step at u = 30
    d[5, 5] = 0.0  # a hole
    m = edge_masked_depth(d, 2, 1.1)
    assert (m[:, 28:32] == 0).all()  # within 2 px of the step
    assert (m[:, 20:27] == 2.0).all() and (m[:, 33:50] == 4.0).all()
    assert (m[3:8, 3:8] == 0).all() and m[10, 10] == 2.0
    # a gentle slope (ratio below the threshold over the window) keeps its depth
    slope = np.tile(np.linspace(2.0, 2.2, 60, dtype=np.float32), (40, 1))
    assert (edge_masked_depth(slope, 2, 1.1) > 0).all()
    assert edge_masked_depth(d, 0, 1.1) is d  # off


def test_slam_config_from_dict_override_types():
    cfg = SlamConfig.from_dict({**SlamConfig().to_dict(), "depth_edge_radius": 3, "bf": 60})
    assert cfg.depth_edge_radius == 3 and cfg.bf == 60


def test_frame_rescale_depth_updates_close_flags_and_right_coordinates():
    from pseudo_rgbd.camera import Camera
    from pseudo_rgbd.slam.frame import Frame
    from pseudo_rgbd.slam.orb_extractor import Features

    uv = np.array([[10.0, 10.0], [20.0, 20.0], [30.0, 30.0]])
    feats = Features(uv=uv, uv_un=uv, octave=np.zeros(3, int), angle=np.zeros(3), desc=np.zeros((3, 32), np.uint8))
    depth = np.full((40, 40), 2.0, np.float32)
    depth[20, 20] = 3.5  # close at scale 1, far after x1.2 (th_depth 4)
    depth[30, 30] = 0.0  # no depth stays no depth
    cam = Camera(fx=100.0, fy=100.0, cx=20.0, cy=20.0, width=40, height=40)
    f = Frame(0, 0, 0.0, cam, feats, depth, bf=10.0, th_depth_m=4.0, min_depth=0.1)
    assert f.close.tolist() == [True, True, False]
    f.rescale_depth(1.2)
    np.testing.assert_allclose(f.depth_kp, [2.4, 4.2, 0.0], rtol=1e-6)
    assert f.close.tolist() == [True, False, False]
    assert f.ur[0] == pytest.approx(10.0 - 10.0 / 2.4) and np.isnan(f.ur[1]) and np.isnan(f.ur[2])
    assert f.depth_map[20, 20] == pytest.approx(4.2) and depth[20, 20] == 3.5  # the input array is not changed
