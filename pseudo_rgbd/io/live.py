"""Live input: a camera (``0``, ``/dev/video0``) or a stream URL (``rtsp://``, ``http://`` MJPEG, anything OpenCV's
VideoCapture opens), and ``--realtime`` playback of a file at its own frame rate.

Both keep only the newest frame: a reader thread puts each frame into a one-frame slot, and a frame the SLAM has
not taken before the next one arrives is dropped (its source index goes to ``dropped``), so the pose is never
more than a frame or two behind the source. ``FrameData.t_read`` is the ``time.perf_counter()`` when the frame was
read, the start of its latency. Iterating starts the reader; closing the iteration (end, Ctrl-C) stops it.
"""

from __future__ import annotations

import re
import threading
import time
import warnings
from pathlib import Path
from typing import Iterator

import numpy as np

from ..camera import Camera
from ..camera.calib import load_calibration
from ..errors import SequenceError
from .frame import FrameData, Sequence

STREAM_SCHEMES = ("rtsp", "rtsps", "rtmp", "http", "https", "udp", "tcp", "srt")
LIVE_READ_FAILURES = 30  # a camera that fails this many reads in a row has ended
_DEVICE = re.compile(r"^(\d+|/dev/video\d+)$")


def is_live_source(path: str | Path) -> bool:
    """A camera index, a /dev/videoN device or a stream URL (not a file)."""
    s = str(path)
    if _DEVICE.match(s):
        return True
    m = re.match(r"^([a-zA-Z][a-zA-Z0-9+.-]*)://", s)
    return bool(m) and m.group(1).lower() in STREAM_SCHEMES


class NewestFrame:
    """A one-frame slot between a reader thread and the consumer; a frame not taken in time is dropped."""

    def __init__(self):
        self._cv = threading.Condition()
        self._item: FrameData | None = None
        self._ended = False
        self._error: BaseException | None = None
        self.dropped: list[int] = []

    def put(self, fd: FrameData) -> None:
        with self._cv:
            if self._item is not None:
                self.dropped.append(int(self._item.index))
            self._item = fd
            self._cv.notify()

    def end(self, error: BaseException | None = None) -> None:
        with self._cv:
            self._ended, self._error = True, error
            self._cv.notify()

    def take(self) -> FrameData | None:
        """The newest frame (waits for one); None once the reader ended and the slot is empty."""
        with self._cv:
            while self._item is None and not self._ended:
                self._cv.wait(0.1)
            fd, self._item = self._item, None
            if fd is None and self._error is not None:
                raise self._error
            return fd


class _Dropping:
    """Iteration through a reader thread and a NewestFrame slot; subclasses implement ``_produce(slot, stop)``."""

    live = True  # consumers: no random access, frames may be dropped
    path: str
    camera: Camera | None

    def __init__(self):
        self.dropped: list[int] = []
        self.unreadable: list[dict] = []

    def _produce(self, slot: NewestFrame, stop: threading.Event) -> None:
        raise NotImplementedError

    def __iter__(self) -> Iterator[FrameData]:
        slot, stop = NewestFrame(), threading.Event()
        slot.dropped = self.dropped  # one list, visible while the run goes on

        def run() -> None:
            try:
                self._produce(slot, stop)
            except BaseException as e:  # surfaces in the consumer at its next frame
                slot.end(e)
            else:
                slot.end()

        reader = threading.Thread(target=run, name="live-reader", daemon=True)
        reader.start()
        try:
            while True:
                fd = slot.take()
                if fd is None:
                    return
                yield fd
        finally:
            stop.set()
            reader.join(timeout=5)


class LiveSequence(_Dropping):
    """A camera or stream read with cv2.VideoCapture; the calibration (``--calib``, else camera None) must match its
    frame size. Timestamps: seconds since the first frame (the reader's clock). Frames are numbered in arrival
    order."""

    def __init__(self, source: str, calib: str | Path | None):
        super().__init__()
        import cv2

        self.path = str(source)
        dev = int(self.path) if self.path.isdigit() else self.path
        self._cap = cv2.VideoCapture(dev)
        if not self._cap.isOpened():
            raise SequenceError(f"{self.path}: cannot be opened as a camera or stream (expected a camera index, "
                                "/dev/videoN or a URL OpenCV/FFmpeg can read)")
        ok, bgr = self._cap.read()
        if not ok or bgr is None:
            self._cap.release()
            raise SequenceError(f"{self.path}: opened, but no frame arrived")
        self._first = (bgr, time.perf_counter())
        self.size = (bgr.shape[1], bgr.shape[0])
        self.camera = load_calibration(calib, image_size=self.size) if calib is not None else None

    def __len__(self) -> int:
        raise TypeError(f"{self.path}: a live source has no length")

    def _produce(self, slot: NewestFrame, stop: threading.Event) -> None:
        import cv2

        cap, first = self._cap, self._first
        t0 = first[1]
        k, fails = 0, 0
        try:
            bgr, t = first
            while not stop.is_set():
                if bgr is None:
                    ok, bgr = cap.read()
                    t = time.perf_counter()
                    if not ok or bgr is None:
                        bgr = None
                        fails += 1
                        if fails >= LIVE_READ_FAILURES or not self.path.isdigit():
                            return  # the stream ended (a camera: after repeated failures)
                        continue
                fails = 0
                if (bgr.shape[1], bgr.shape[0]) != self.size:
                    warnings.warn(f"{self.path}: frame {k} is {bgr.shape[1]}x{bgr.shape[0]}, not {self.size[0]}x"
                                  f"{self.size[1]}; skipped", stacklevel=2)
                    self.unreadable.append({"index": k, "reason": "frame size changed"})
                else:
                    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                    slot.put(FrameData(k, t - t0, rgb, t_read=t))
                k += 1
                bgr = None
        finally:
            cap.release()


class RealtimeSequence(_Dropping):
    """A file sequence played at its own pace (``--realtime``): frame k is released at its timestamp after the
    first one's, and dropped when the SLAM is still busy with an earlier frame."""

    def __init__(self, seq: Sequence):
        super().__init__()
        self.seq = seq
        self.path = seq.path
        self.camera = seq.camera
        self.unreadable = seq.unreadable

    def __len__(self) -> int:
        return len(self.seq)

    def gt_poses(self) -> np.ndarray | None:
        return self.seq.gt_poses() if hasattr(self.seq, "gt_poses") else None

    def _produce(self, slot: NewestFrame, stop: threading.Event) -> None:
        t0 = s0 = None
        for fd in self.seq:
            if stop.is_set():
                return
            if t0 is None:
                t0, s0 = time.perf_counter(), fd.timestamp
            wait = t0 + (fd.timestamp - s0) - time.perf_counter()
            if wait > 0 and stop.wait(wait):
                return
            fd.t_read = time.perf_counter()
            slot.put(fd)
