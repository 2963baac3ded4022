"""One frame of an input sequence and the common sequence interface."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ..camera import Camera
from ..errors import SequenceError


def to_gray(img: np.ndarray) -> np.ndarray:
    """Grayscale uint8 (H,W) of an RGB (H,W,3) image; a grayscale image is returned as is."""
    import cv2

    return img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)


@dataclass
class FrameData:
    """One input frame.

    index: position in the source sequence (before selection); timestamp in seconds;
    image: (H,W,3) uint8 RGB (grayscale replicated); depth: (H,W) float32 metres, 0 = invalid,
    or None; pose_gt: ground-truth camera-to-world 4x4 (float64) or None; t_read: time.perf_counter() when a
    live source delivered it (the start of its latency; None: when the SLAM starts preparing it).
    """

    index: int
    timestamp: float
    image: np.ndarray
    depth: np.ndarray | None = None
    pose_gt: np.ndarray | None = None
    t_read: float | None = None


def parse_frames(spec: str | None, n: int, allow_empty: bool = False) -> range:
    """Indices selected by a 'START:STOP:STEP' spec (Python slice semantics) out of n frames; SequenceError when
    it selects none of n > 0 frames, unless allow_empty (e.g. one data.frames spec over scenes of any length)."""
    if spec is None or spec == "":
        return range(n)
    parts = spec.split(":")
    if len(parts) > 3:
        raise SequenceError(f"--frames '{spec}': expected START:STOP:STEP")
    try:
        vals = [int(p) if p.strip() != "" else None for p in parts]
    except ValueError:
        raise SequenceError(f"--frames '{spec}': expected integers in START:STOP:STEP") from None
    if len(vals) == 1:
        vals = [vals[0], None, None]
    sl = slice(*vals)
    if sl.step is not None and sl.step <= 0:
        raise SequenceError(f"--frames '{spec}': STEP must be positive")
    picked = range(n)[sl]
    if n > 0 and len(picked) == 0 and not allow_empty:
        raise SequenceError(f"--frames '{spec}': selects none of the {n} frames (expected START < STOP, "
                            f"counted from 0, within 0:{n})")
    return picked


class Sequence(ABC):
    """A readable, indexable, streamed sequence of frames.

    Subclasses implement ``_num_frames`` and ``_load(i)`` (i = source index); frames are loaded
    lazily, one at a time, so long sequences are never held in memory.
    """

    path: str
    camera: Camera | None = None
    # False: frames come without their depth map (a run on network depth skips decoding the PNGs)
    read_depth: bool = True

    def __init__(self) -> None:
        self._selection: range | None = None
        # frames skipped while iterating, {"index": source index, "reason": one line}, in order (run.json)
        self.unreadable: list[dict] = []

    @abstractmethod
    def _num_frames(self) -> int: ...

    @abstractmethod
    def _load(self, i: int) -> FrameData: ...

    def select(self, spec: str | None) -> "Sequence":
        """Restrict to frames 'START:STOP:STEP' (applied to the source indices); returns self."""
        try:
            self._selection = parse_frames(spec, self._num_frames())
        except SequenceError as e:
            raise SequenceError(f"{self.path}: {e}") from None
        return self

    @property
    def indices(self) -> range:
        return self._selection if self._selection is not None else range(self._num_frames())

    def __len__(self) -> int:
        return len(self.indices)

    def has_depth(self) -> bool:
        """Whether the sequence has depth maps (some frames may still lack one)."""
        keep, self.read_depth = self.read_depth, True
        try:
            return len(self) > 0 and self[0].depth is not None
        finally:
            self.read_depth = keep

    def __getitem__(self, k: int) -> FrameData:
        return self._load(self.indices[k])

    def __iter__(self) -> Iterator[FrameData]:
        for i in self.indices:
            yield self._load(i)

    def gt_poses(self) -> np.ndarray | None:
        """(N,4,4) ground-truth T_wc for the selected frames, or None when the sequence has none."""
        return None
