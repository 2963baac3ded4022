"""PerturbedSequence: black / frozen / dropped frames on a tiny fake sequence with known content."""

import numpy as np
import pytest

from pseudo_rgbd.errors import SequenceError
from pseudo_rgbd.io.frame import FrameData, Sequence
from pseudo_rgbd.io.perturb import Perturbation, PerturbedSequence, parse_perturbation


class _Fake(Sequence):
    """n frames; image and depth filled with i + 1, timestamp i / 10 s, GT pose translation x = i."""

    path = "fake"

    def __init__(self, n=30):
        super().__init__()
        self.n = n
        self.camera = None

    def _num_frames(self):
        return self.n

    def _pose(self, i):
        T = np.eye(4)
        T[0, 3] = i
        return T

    def _load(self, i):
        img = np.full((4, 5, 3), i + 1, np.uint8)
        return FrameData(i, i / 10.0, img, np.full((4, 5), i + 1.0, np.float32), self._pose(i))

    def gt_poses(self):
        return np.stack([self._pose(i) for i in self.indices])


def test_black_frames():
    seq = PerturbedSequence(_Fake(), [parse_perturbation("black:10:15")])
    assert len(seq) == 30
    frames = list(seq)
    for fd in frames:
        black = 10 <= fd.index < 15
        assert (fd.image.max() == 0) == black and (fd.depth.max() == 0) == black
        assert fd.timestamp == pytest.approx(fd.index / 10.0)
        assert fd.pose_gt[0, 3] == fd.index  # the camera keeps moving
    assert frames[9].image.max() == 10


def test_frozen_camera():
    seq = PerturbedSequence(_Fake(), [Perturbation("freeze", 10, 15)])
    frames = list(seq)
    assert [f.index for f in frames] == list(range(30))
    ts = np.array([f.timestamp for f in frames])
    assert np.all(np.diff(ts) > 0)  # repeated frames get new, increasing timestamps
    for fd in frames[10:15]:
        assert fd.image.max() == 11 and fd.depth.max() == 11  # frame 10 repeated
        assert fd.pose_gt[0, 3] == 10  # with the frozen frame's GT pose
    assert frames[15].image.max() == 16 and frames[9].image.max() == 10
    gt = seq.gt_poses()
    assert gt.shape == (30, 4, 4)
    assert np.allclose(gt[10:15, 0, 3], 10) and gt[15, 0, 3] == 15
    frames[10].image[:] = 0  # copies: editing one repeated frame does not change the others
    assert seq[11].image.max() == 11


def test_drop_every_second_frame():
    seq = PerturbedSequence(_Fake(), [Perturbation("drop", 10, 20)])
    idx = [f.index for f in seq]
    assert idx == list(range(10)) + [10, 12, 14, 16, 18] + list(range(20, 30))
    assert len(seq) == 25 and seq.source_indices == idx
    assert np.allclose(seq.gt_poses()[:, 0, 3], idx)
    assert seq[12].image.max() == 15  # output position 12 = source frame 14


def test_combined_with_base_selection():
    base = _Fake(40).select("0:40:2")  # source indices 0, 2, ..., 38
    seq = PerturbedSequence(base, [Perturbation("black", 4, 8), Perturbation("drop", 20, 30)])
    idx = [f.index for f in seq]
    assert idx == [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 24, 28, 30, 32, 34, 36, 38]
    assert [f.index for f in seq if f.image.max() == 0] == [4, 6]


def test_bad_specs():
    with pytest.raises(SequenceError):
        parse_perturbation("blur:1:2")
    with pytest.raises(SequenceError):
        parse_perturbation("black:5:5")
    with pytest.raises(SequenceError):
        parse_perturbation("black:5")
    with pytest.raises(SequenceError):
        PerturbedSequence(_Fake(), [Perturbation("black", 0, 10), Perturbation("drop", 5, 12)])
