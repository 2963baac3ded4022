"""A frame the local map loses but its last frame's matches hold (SlamConfig.odometry_keyframe): where the map is
thin, e.g. after poor network depth got its points culled, the frame is tracked on the last frame's map and depth
points and made a keyframe, instead of reloc_max_frames lost frames and a new map segment."""

from __future__ import annotations

import numpy as np

from pseudo_rgbd.geometry.transforms import inv_T
from pseudo_rgbd.io.frame import FrameData
from pseudo_rgbd.settings import load_settings
from pseudo_rgbd.slam.depth_source import SensorDepth
from pseudo_rgbd.slam.system import System
from pseudo_rgbd.synth import generate


def _track_after_the_map_is_emptied(**over):
    """Track frames 0-9 of a generated room, mark every map point bad, then track frame 10: its record and the
    system."""
    seq = generate("room", 300, 320, 240, seed=2).select("0:12")
    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False, ba_process=False,
                                                motion_model="constant_velocity", **over)
    sysm = System(seq.camera, cfg, SensorDepth(), loop_closing=False)
    for i in range(10):
        assert sysm.process(FrameData(i, seq[i].timestamp, seq[i].image, seq[i].depth)).tracked
    n_kf = len(sysm.map.keyframes)
    with sysm.map.lock:
        sysm.map.points.bad[: sysm.map.points.n] = True  # no map point left to track against
    rec = sysm.process(FrameData(10, seq[10].timestamp, seq[10].image, seq[10].depth))
    return rec, sysm, n_kf, seq


def test_a_frame_the_map_loses_is_tracked_on_its_last_frame_and_made_a_keyframe():
    rec, sysm, n_kf, seq = _track_after_the_map_is_emptied()
    assert rec.tracked and rec.event == "odometry"
    assert len(sysm.map.keyframes) == n_kf + 1  # its depth refills the map
    assert sysm.map.points.good_ids().size > 100
    gt = seq.gt_poses()
    rel_true = inv_T(gt[0]) @ gt[10]  # the map's world is the first frame's camera
    T_est = sysm.tracker.last.T_wc
    assert np.linalg.norm(rel_true[:3, 3]) > 0.05
    assert np.linalg.norm(T_est[:3, 3] - rel_true[:3, 3]) < 0.01

def test_without_odometry_keyframes_that_frame_is_lost():
    rec, sysm, n_kf, _ = _track_after_the_map_is_emptied(odometry_keyframe=False)
    assert not rec.tracked and len(sysm.map.keyframes) == n_kf
