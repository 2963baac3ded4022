"""Perturbed views of a sequence, for robustness tests of tracking / relocalisation.

``PerturbedSequence(base, [Perturbation(...), ...])`` wraps any sequence returned by
``open_sequence`` and is itself a ``Sequence`` (len, indexing, iteration, ``gt_poses``, ``camera``).
Ranges are half-open ``[start, stop)`` in *source* frame indices (``FrameData.index`` of the base
sequence, i.e. the numbers in the file names / the positions before ``--frames``):

- ``black``: image (and depth, when present) set to zero; timestamp, index and GT pose unchanged
  (the camera moves on while the picture is lost);
- ``freeze``: every frame of the range shows the frame at ``start`` (image, depth and GT pose of
  that frame), with its own index and timestamp (increasing), i.e. the camera stands still there;
  the first frame after the range is the original one (a jump of ``stop - start`` frames);
- ``drop``: every second frame of the range is removed (the 2nd, 4th, ... selected frame in it;
  source indices start+1, start+3, ... without ``--frames``).

Specs for command lines: ``KIND:START:STOP`` (e.g. ``black:400:430``), parsed by ``parse_perturbation``.
Perturbations apply in the order given; their ranges must not overlap.
"""

from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Iterator

import numpy as np

from ..errors import SequenceError
from .frame import FrameData, Sequence

KINDS = ("black", "freeze", "drop")


@dataclass(frozen=True)
class Perturbation:
    """One perturbation over source indices [start, stop)."""

    kind: str
    start: int
    stop: int

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise SequenceError(f"perturbation '{self.kind}': expected one of {', '.join(KINDS)}")
        if self.stop <= self.start:
            raise SequenceError(f"perturbation {self.kind}:{self.start}:{self.stop}: expected START < STOP")

    def __str__(self) -> str:
        return f"{self.kind}:{self.start}:{self.stop}"


def parse_perturbation(spec: str) -> Perturbation:
    """``KIND:START:STOP`` -> Perturbation (KIND one of black, freeze, drop; STOP exclusive)."""
    parts = spec.split(":")
    if len(parts) != 3:
        raise SequenceError(f"perturbation '{spec}': expected KIND:START:STOP (e.g. black:400:430)")
    try:
        start, stop = int(parts[1]), int(parts[2])
    except ValueError:
        raise SequenceError(f"perturbation '{spec}': START and STOP must be integers") from None
    return Perturbation(parts[0], start, stop)


@dataclass(frozen=True)
class _Item:
    """One output frame: base position giving index / timestamp, base position giving the content."""

    pos: int
    content_pos: int
    black: bool


class PerturbedSequence(Sequence):
    """A sequence with frames blacked out, frozen or dropped (see the module docstring).

    Output frames keep the base frames' ``index`` (unique, increasing) so that run outputs
    (``lost_frames``) name source frames; ``select`` applies to the output positions.
    """

    def __init__(self, base: Sequence, perturbations: list[Perturbation]):
        super().__init__()
        self.base = base
        self.perturbations = list(perturbations)
        self.path = getattr(base, "path", "")
        self.camera = base.camera
        ps = sorted(self.perturbations, key=lambda p: p.start)
        for a, b in zip(ps, ps[1:]):
            if b.start < a.stop:
                raise SequenceError(f"perturbations {a} and {b} overlap")
        src = list(base.indices)
        pos_of = {i: k for k, i in enumerate(src)}
        items: list[_Item] = []
        seen: dict[Perturbation, int] = {}  # frames of each drop range met so far
        for k, i in enumerate(src):
            p = next((p for p in ps if p.start <= i < p.stop), None)
            if p is None:
                items.append(_Item(k, k, False))
            elif p.kind == "black":
                items.append(_Item(k, k, True))
            elif p.kind == "freeze":
                first = pos_of.get(p.start)
                if first is None:  # start not selected: freeze on the first selected frame of the range
                    first = min(pos_of[j] for j in src if p.start <= j < p.stop)
                items.append(_Item(k, first, False))
            else:  # drop: keep the 1st, 3rd, ... frame of the range
                seen[p] = seen.get(p, 0) + 1
                if seen[p] % 2 == 1:
                    items.append(_Item(k, k, False))
        self._items = items
        self._frozen = {it.content_pos for it in items if it.content_pos != it.pos}
        self._cache: dict[int, FrameData] = {}

    def __repr__(self) -> str:
        return f"PerturbedSequence({self.base!r}, [{', '.join(map(str, self.perturbations))}], {len(self)} frames)"

    @property
    def source_indices(self) -> list[int]:
        """Base source index of every output frame (all of them, before ``select``)."""
        return [self.base.indices[it.pos] for it in self._items]

    def _num_frames(self) -> int:
        return len(self._items)

    def _content(self, pos: int) -> FrameData:
        """Base frame at position pos; frozen frames are read once and cached."""
        fd = self._cache.get(pos)
        if fd is None:
            fd = self.base[pos]
            if pos in self._frozen:
                self._cache[pos] = fd
        return fd

    def _load(self, k: int) -> FrameData:
        it = self._items[k]
        content = self._content(it.content_pos)
        if it.content_pos == it.pos and it.pos not in self._frozen:
            fd = content
        else:  # frozen: the frozen frame's pixels and GT pose, this frame's index and timestamp
            own = self.base[it.pos]
            fd = dataclasses.replace(content, index=own.index, timestamp=own.timestamp,
                                     image=content.image.copy(),
                                     depth=None if content.depth is None else content.depth.copy(),
                                     pose_gt=None if content.pose_gt is None else content.pose_gt.copy())
        if it.black:
            fd = dataclasses.replace(fd, image=np.zeros_like(fd.image),
                                     depth=None if fd.depth is None else np.zeros_like(fd.depth))
        return fd

    def __iter__(self) -> Iterator[FrameData]:
        for k in self.indices:
            try:
                yield self._load(k)
            except SequenceError as e:  # an unreadable base frame: skipped, as the base iterator does
                warnings.warn(str(e), stacklevel=2)

    def gt_poses(self) -> np.ndarray | None:
        """(N,4,4) GT T_wc of the selected output frames (frozen frames: the frozen frame's pose)."""
        g = self.base.gt_poses() if hasattr(self.base, "gt_poses") else None
        if g is None:
            return None
        return np.stack([g[self._items[k].content_pos] for k in self.indices]).astype(np.float64)
