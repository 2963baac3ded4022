"""The map's update lock: tracking a frame and bulk corrections (BA write-back, loop correction) never
interleave. Measured without it on 7-Scenes: each of the 3 loop corrections landed between a frame's
last-frame step and its local-map step, the frame failed (10 inliers of 449 matches) and had to be
relocalised; with it, no frame of the run fell below 80 inliers."""

import threading
import time

import numpy as np
import pytest

import pseudo_rgbd.synth as synth

from pseudo_rgbd.geometry.transforms import inv_T
from pseudo_rgbd.settings import load_settings
from pseudo_rgbd.slam.depth_source import SensorDepth
from pseudo_rgbd.slam.loop.verification import VerifyResult
from pseudo_rgbd.slam.system import System


@pytest.fixture(scope="module")
def system():
    seq = synth.generate("room", 60, 320, 240).select("0:60:2")
    cfg = load_settings("indoor").slam.replace(local_mapping_thread=False)
    s = System(seq.camera, cfg, SensorDepth(cfg.depth_scale), loop_closing=True)
    held = []
    track = s.tracker.track

    def spy(f, T, T_alt=None):  # is the update lock held by this (the tracking) thread while the frame is tracked?
        held.append(s.map.update_lock._is_owned())
        return track(f, T, T_alt)

    s.tracker.track = spy
    s.run(list(seq), progress=False, prefetch=0)
    return s, held


def _blocked_while_held(s, work) -> None:
    """work() in another thread must wait while this thread holds the update lock, and run after."""
    done = threading.Event()
    th = threading.Thread(target=lambda: (work(), done.set()))
    with s.map.update_lock:
        th.start()
        time.sleep(0.3)
        assert not done.is_set(), "ran while a frame was being tracked"
    th.join(10)
    assert done.is_set()


def test_tracking_holds_the_update_lock(system):
    s, held = system
    assert len(held) == 30 and all(held)


def test_loop_correction_waits_for_the_tracked_frame(system):
    s, _ = system
    kfs = s.map.good_keyframes()
    assert len(kfs) >= 3
    cand, kf = kfs[0], kfs[-1]
    before = {k.id: k.T_wc.copy() for k in kfs}
    res = VerifyResult(True, inv_T(cand.T_wc) @ kf.T_wc, 50, 50, 50, np.zeros(0, np.int64), np.zeros(0, np.int64))
    _blocked_while_held(s, lambda: s.closer.correct(kf, cand, res))
    for k in s.map.good_keyframes():  # the measured relative pose equals the estimate: nothing moves
        np.testing.assert_allclose(k.T_wc, before[k.id], atol=1e-6)


def test_ba_write_back_waits_for_the_tracked_frame(system):
    s, _ = system
    kf = s.map.good_keyframes()[-1]
    with s.map.lock:
        snap = s.local_mapping._snapshot(kf)
    assert snap is not None
    applied = []
    _blocked_while_held(s, lambda: applied.append(s.local_mapping._solve_and_apply(snap, s.closer.epoch)))
    assert applied == [True]
