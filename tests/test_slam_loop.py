"""Relocalisation inside the SLAM run (synthetic room, exact sensor depth).

Five black frames mid-lap (loop detection off: relocalisation must still work) lose tracking; the
tracker must relocalise against the map (no new segment) and track every frame after the blackout.
A blackout longer than loop.reloc_max_frames must not start a map segment on a black frame either.
(A loop-closing test on one lap of the room is not here: the run currently closes no loop there —
see the issue note.)
"""

import dataclasses

import numpy as np
import pytest

synth = pytest.importorskip("pseudo_rgbd.synth")

from pseudo_rgbd.slam.config import SlamConfig, default_config_path  # noqa: E402
from pseudo_rgbd.slam.depth_source import SensorDepth  # noqa: E402
from pseudo_rgbd.slam.system import System  # noqa: E402

BLACK = (60, 65)  # positions of the black frames in the run
LONG_BLACK = (60, 75)  # 15 black frames: more than reloc_max_frames (10) + 1


@pytest.fixture(scope="module")
def runs():
    seq = synth.generate("room", 240, 320, 240).select("0:240:2")
    frames = list(seq)
    gt = seq.gt_poses()
    def black(a, b):
        return [dataclasses.replace(fd, image=np.zeros_like(fd.image)) if a <= k < b else fd
                for k, fd in enumerate(frames)]

    cfg = SlamConfig.from_yaml(default_config_path("tum")).replace(local_mapping_thread=False)
    out = {}
    for name, loop, fr in (("blackout", False, black(*BLACK)[:80]), ("long", False, black(*LONG_BLACK)[:90])):
        s = System(seq.camera, cfg, SensorDepth(cfg.depth_scale), loop_closing=loop)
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
