"""Relocalisation inside the SLAM run (synthetic room, exact sensor depth).

Five black frames mid-lap (loop detection off: relocalisation must still work) lose tracking; the
tracker must relocalise against the map (no new segment) and track every frame after the blackout.
A blackout longer than loop.reloc_max_frames must not start a map segment on a black frame either,
and black frames are no relocalisation attempts: after a long blackout the tracker still tries
reloc_max_frames frames with keypoints before it gives up on the old map.
(A loop-closing test on one lap of the room is not here: the run currently closes no loop there —
see the issue note.)
"""

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.camera.camera import Camera, StereoCamera

from pseudo_rgbd.settings import load_settings
from pseudo_rgbd.slam.depth_source import SensorDepth
from pseudo_rgbd.slam.system import System
from pseudo_rgbd.slam.tracking import Tracker

BLACK = (60, 65)  # positions of the black frames in the run
LONG_BLACK = (60, 75)  # 15 black frames: more than reloc_max_frames (10) + 1
FAILED_TRIES = 3  # relocalisation attempts after the long blackout that are made to fail


class FailingFirst:
    """A relocaliser whose first n calls on frames with keypoints fail (a hard place to relocalise)."""

    def __init__(self, inner, n):
        self.inner, self.n, self.calls = inner, n, 0

    def relocalize(self, desc, *args, **kw):
        if len(desc):
            self.calls += 1
            if self.calls <= self.n:
                return None
        return self.inner.relocalize(desc, *args, **kw)


@pytest.fixture(scope="module")
def runs():
    seq = synth.generate("room", 240, 320, 240).select("0:240:2")
    frames = list(seq)
    gt = seq.gt_poses()
    def black(a, b):
        return [dataclasses.replace(fd, image=np.zeros_like(fd.image)) if a <= k < b else fd
                for k, fd in enumerate(frames)]

    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False)
    out = {}
    for name, loop, fr, n_fail in (("blackout", False, black(*BLACK)[:80], 0),
                                   ("long", False, black(*LONG_BLACK)[:90], 0),
                                   ("long_failing", False, black(*LONG_BLACK)[:90], FAILED_TRIES)):
        s = System(seq.camera, cfg, SensorDepth(cfg.depth_scale), loop_closing=loop)
        if n_fail:
            s.tracker.relocalizer = FailingFirst(s.tracker.relocalizer, n_fail)
        out[name] = s.run(fr, progress=False, prefetch=0)
    return out, gt


def test_blackout_recovered_by_relocalisation(runs):
    res, _ = runs
    r = res["blackout"]  # --no-loop keeps relocalisation
    assert r.relocalizations >= 1
    assert r.stats["segments"] == 1  # relocalised into the old map, no new segment
    pos = {int(i): k for k, i in enumerate(r.indices)}
    lost = {pos[i] for i in r.lost_frames}
    assert lost <= set(range(*BLACK))  # only the black frames are lost
    assert r.tracked[BLACK[1]:].all()
    assert r.stats["relocalized_frames"] == [int(r.indices[BLACK[1]])]


def test_a_long_blackout_starts_no_segment_on_black_frames(runs):
    res, _ = runs
    r = res["long"]
    assert r.stats["segment_starts"] == []  # no map segment from a frame without keypoints
    assert r.stats["segments"] == 1
    pos = {int(i): k for k, i in enumerate(r.indices)}
    assert {pos[i] for i in r.lost_frames} == set(range(*LONG_BLACK))
    assert r.stats["relocalized_frames"] == [int(r.indices[LONG_BLACK[1]])]  # back by relocalisation
    assert r.tracked[LONG_BLACK[1]:].all()


def test_black_frames_are_no_relocalisation_attempts(runs):
    """15 black frames (> reloc_max_frames) then FAILED_TRIES failed attempts: still relocalised into the
    old map (no new segment), FAILED_TRIES frames after the blackout."""
    res, _ = runs
    r = res["long_failing"]
    assert r.stats["segment_starts"] == []
    assert r.stats["segments"] == 1
    pos = {int(i): k for k, i in enumerate(r.indices)}
    stop = LONG_BLACK[1] + FAILED_TRIES
    assert {pos[i] for i in r.lost_frames} == set(range(LONG_BLACK[0], stop))
    assert r.stats["relocalized_frames"] == [int(r.indices[stop])]
    assert r.tracked[stop:].all()


def test_relocalisation_refinement_ignores_disagreeing_depth():
    """The relocalisation pose refinement uses the 2D reprojection only: keypoints whose depth disagrees
    with the map by 40% (pseudo-depth seen from another viewpoint) stay inliers and the pose is exact."""
    rng = np.random.default_rng(0)
    K = StereoCamera(Camera(500.0, 500.0, 320.0, 240.0, 640, 480), bf=40.0)
    n = 60
    Xc = np.c_[rng.uniform(-1.5, 1.5, n), rng.uniform(-1, 1, n), rng.uniform(2, 5, n)]
    T_cw = np.eye(4)
    T_cw[:3, 3] = [0.1, -0.05, 0.2]
    Xw = (Xc - T_cw[:3, 3]) @ T_cw[:3, :3]  # Xc = R Xw + t with R = I
    uv = np.c_[K.fx * Xc[:, 0] / Xc[:, 2] + K.cx, K.fy * Xc[:, 1] / Xc[:, 2] + K.cy]
    ur = uv[:, 0] - K.bf / (1.4 * Xc[:, 2])  # the frame's own depth: 40% too far
    cfg = load_settings("indoor").slam
    tr = SimpleNamespace(cfg=cfg, K=K, inv_sigma2=np.ones(8))
    f = SimpleNamespace(uv=uv, ur=ur, octave=np.zeros(n, int))
    T0 = T_cw.copy()
    T0[:3, 3] += [0.03, 0.02, -0.04]  # PnP-like start
    T, inl = Tracker._refine(tr, f)(T0, Xw, np.arange(n))
    assert inl.all()
    np.testing.assert_allclose(T, T_cw, atol=1e-6)


SHRINK = 0.7  # the depth source's scale change over the blackout


def _path_length(P: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(P, axis=0), axis=1).sum())


def test_relocalisation_rescales_drifted_network_depth():
    """Network depth drifts in scale: after BLACK the (network-like) depth is SHRINK x the truth. The
    relocalised frame measures the map/depth ratio at its inliers (depth_gain ~ 1/SHRINK) and scales the
    depth of every later frame by it, so the path after the blackout keeps the map's scale; with
    reloc_depth_rescale off the gain stays 1 and the path after the blackout shrinks."""
    seq = synth.generate("room", 240, 320, 240).select("0:240:2")
    frames = list(seq)
    fr = [dataclasses.replace(fd, image=np.zeros_like(fd.image)) if BLACK[0] <= k < BLACK[1] else fd
          for k, fd in enumerate(frames)][:80]
    first = frames[BLACK[1]].index

    class Shrunk(SensorDepth):
        name = "net"  # treated as network depth (sensor depth is never rescaled)

        def __call__(self, fd, size):
            d = super().__call__(fd, size)
            return d * np.float32(SHRINK) if fd.index >= first else d

    G = seq.gt_poses()[:80, :3, 3]
    out = {}
    for on in (True, False):
        cfg = load_settings("indoor").slam.replace(local_mapping_thread=False,
                                                                       reloc_depth_rescale=on)
        r = System(seq.camera, cfg, Shrunk(), loop_closing=False).run(fr, progress=False, prefetch=0)
        assert r.stats["relocalized_frames"] == [first] and r.stats["segments"] == 1
        assert r.tracked[BLACK[1]:].all()
        ratio = _path_length(r.poses[BLACK[1]:, :3, 3]) / _path_length(G[BLACK[1]:])
        out[on] = (r.stats["depth_gain"], ratio)
    gain, ratio = out[True]
    assert gain == pytest.approx(1 / SHRINK, rel=0.02)
    assert ratio == pytest.approx(1.0, abs=0.02)
    gain_off, ratio_off = out[False]
    assert gain_off == 1.0
    assert abs(ratio_off - 1) > 2 * abs(ratio - 1)
