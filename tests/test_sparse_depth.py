"""Sparse depth targets from a SLAM pass (`run --adapt`): the map's multi-view points projected into every tracked
frame, the .npz that carries them, and the training data that learns them."""

from __future__ import annotations

import numpy as np
import pytest

import pseudo_rgbd.synth as synth
from pseudo_rgbd.cli.main import main
from pseudo_rgbd.errors import ConfigError
from pseudo_rgbd.learning.data import load_frames
from pseudo_rgbd.learning.sparse_depth import SparseDepth, load_sparse_depth, save_sparse_depth
from pseudo_rgbd.slam.map_io import load_map, sparse_depth_targets
from pseudo_rgbd.synth.writer import write_tum_folder


@pytest.fixture(scope="module")
def mapped(tmp_path_factory):
    """A generated room (exact depth) mapped with sensor depth, frames 0:60, and its saved map."""
    root = tmp_path_factory.mktemp("sparse")
    seq = synth.generate("room", 60, 320, 240)
    folder = write_tum_folder(seq, root / "room", progress=False)
    assert main(["run", str(folder), "--depth", "sensor", "--out", str(root / "run"), "--save-map", str(root / "map"),
                 "--no-progress", "--no-dense", "--rerun", "off", "--deterministic"]) == 0
    return seq, load_map(root / "map")


def test_targets_cover_the_tracked_frames_at_their_true_depth(mapped):
    seq, saved = mapped
    frames = sparse_depth_targets(saved, min_obs=2)
    assert len(frames) >= 55  # nearly every one of the 60 frames tracks points that 2 keyframes see
    errs = []
    for fd in seq:
        if fd.index not in frames:
            continue
        uv, z = frames[fd.index]
        assert len(uv) >= 20 and np.all(z > 0)
        assert np.all((uv >= 0) & (uv < [320, 240]))
        d = fd.depth[uv[:, 1].astype(int), uv[:, 0].astype(int)]
        ok = d > 0
        errs.append(np.median(np.abs(z[ok] - d[ok]) / d[ok]))
    # metric sensor depth: the map's points sit at the rendered depth (a pixel's step at depth edges aside)
    assert np.median(errs) < 0.01 and max(errs) < 0.05
    # more keyframes per point: fewer targets, never more
    fewer = sparse_depth_targets(saved, min_obs=3)
    assert sum(len(z) for _, z in fewer.values()) < sum(len(z) for _, z in frames.values())


def test_the_file_round_trips_and_rasterises_at_the_training_size(tmp_path):
    frames = {7: (np.array([[0.0, 0.0], [2.2, 1.2], [2.6, 1.4], [10.0, 2.0], [-1.0, 0.0]], np.float32),
                  np.array([2.0, 4.0, 6.0, 1.0, 9.0], np.float32)),
              3: (np.zeros((0, 2), np.float32), np.zeros(0, np.float32))}
    path = save_sparse_depth(tmp_path / "s.npz", 8, 4, frames)
    sd = load_sparse_depth(path)
    assert isinstance(sd, SparseDepth) and len(sd) == 2 and 7 in sd and 5 not in sd
    assert np.array_equal(sd.frames[7][0], frames[7][0]) and np.array_equal(sd.frames[7][1], frames[7][1])
    m = sd.depth_map(7, 4, 2)  # half size: pixel (x, y) covers source pixels 2x..2x+1, 2y..2y+1
    want = np.zeros((2, 4), np.float32)
    want[0, 0] = 2.0
    want[0, 1] = 5.0  # (2.2, 1.2) and (2.6, 1.4) share a pixel: their mean
    assert np.array_equal(m, want)  # (10, 2) and (-1, 0) fall outside the 8x4 image
    assert not sd.depth_map(5, 4, 2).any()
    bad = tmp_path / "bad.npz"
    np.savez(bad, format=np.array("something else"))
    with pytest.raises(ConfigError, match="bad.npz: field 'format'"):
        load_sparse_depth(bad)


def test_training_targets_take_the_sparse_depth(tmp_path):
    seq = synth.generate("room", 6, 64, 48)
    sd = SparseDepth(64, 48, {2: (np.array([[10.0, 20.0], [40.5, 30.5]], np.float32), np.array([1.5, 2.5], np.float32))})
    store = load_frames(seq, range(6), 32, 32, sup_indices=[2, 3], sparse=sd)
    got = store.sup_depth(2)
    assert got.shape == (32, 32) and np.count_nonzero(got) == 2
    assert got[int((20 + 0.5) * 32 / 48), int((10 + 0.5) / 2)] == pytest.approx(1.5)
    assert not store.sup_depth(3).any()  # a target without points: all zero (not supervised)
    assert store.sup_depth(4) is None
