"""BackgroundWorker: one named thread over a FIFO, the worker of local mapping, loop closing, the global BA and the
dense map's thread mode (ORB-SLAM2 runs each in its own thread).

Items are handled in order, one call of ``handle(items)`` at a time (``batch``: everything queued at once; with
``latest_only`` only the newest of them, e.g. a global BA request superseded by a later loop). ``maxsize`` bounds
the queue: ``put`` then waits while it is full. The first exception stops the thread: it is kept in ``error`` for
the owner, which raises it (the tracking thread at its next frame), and later items are dropped (the state may be
inconsistent after it). ``join`` drains the queue and stops the thread, ``abort`` stops it after the item being
handled. Without a thread (``threaded=False``) ``put`` handles the item at once in the caller, which sees the
exception directly.
"""

from __future__ import annotations

import queue
import threading
from typing import Callable

_STOP = object()


class BackgroundWorker:
    """A named worker thread over a FIFO; ``idle`` when nothing is queued or being handled."""

    def __init__(self, name: str, handle: Callable[[list], None], threaded: bool = True, batch: bool = False,
                 latest_only: bool = False, maxsize: int = 0):
        self.name = name
        self._handle = handle
        self._batch = batch or latest_only
        self._latest_only = latest_only
        self._q: queue.Queue = queue.Queue(maxsize)
        self._lock = threading.Lock()  # guards _pending
        self._pending = 0
        self._abort = threading.Event()
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        if threaded:
            self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
            self._thread.start()

    @property
    def threaded(self) -> bool:
        return self._thread is not None

    @property
    def idle(self) -> bool:
        """Nothing queued and nothing being handled."""
        return self._pending == 0

    @property
    def queue_len(self) -> int:
        """Items waiting (not counting the ones being handled)."""
        return self._q.qsize()

    def put(self, item) -> None:
        """Queue an item (threaded; waits while a bounded queue is full) or handle it now (inline). Dropped once
        the worker stopped on an error or was aborted."""
        if self._thread is None:
            self._handle([item])
            return
        if self.error is not None or self._abort.is_set():
            return
        with self._lock:
            self._pending += 1
        while True:
            try:
                self._q.put(item, timeout=0.5)
                return
            except queue.Full:
                if self.error is not None or not self._thread.is_alive():
                    self._done(1)
                    return

    def join(self, timeout: float = 120.0) -> None:
        """Handle everything queued, then stop the thread (waits at most ``timeout`` seconds)."""
        if self._thread is not None and self._thread.is_alive():
            try:
                self._q.put(_STOP, timeout=timeout)  # behind the queued items
            except queue.Full:
                pass
            self._thread.join(timeout=timeout)

    def abort(self, timeout: float = 30.0) -> None:
        """Stop after the item being handled; the queue is dropped."""
        self._abort.set()
        if self._thread is not None and self._thread.is_alive():
            try:
                self._q.put_nowait(_STOP)  # wakes a thread waiting on an empty queue
            except queue.Full:  # a full queue: the thread sees the flag at its next item
                pass
            self._thread.join(timeout=timeout)

    def _done(self, n: int) -> None:
        with self._lock:
            self._pending = max(0, self._pending - n)

    def _next_batch(self, first) -> tuple[list, bool]:
        """(items to handle together, stop after them) starting from ``first``."""
        items = [first]
        while self._batch:
            try:
                nxt = self._q.get_nowait()
            except queue.Empty:
                break
            if nxt is _STOP:
                return items, True
            items.append(nxt)
        return items, False

    def _loop(self) -> None:
        while True:
            item = self._q.get()
            if item is _STOP or self._abort.is_set():
                return
            items, stop_after = self._next_batch(item)
            try:
                self._handle(items[-1:] if self._latest_only else items)
            except BaseException as e:  # kept for the owner; this thread stops
                self.error = e
                return
            finally:
                self._done(len(items))
            if stop_after:
                return
