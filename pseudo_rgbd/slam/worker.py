"""QueueWorker: the background thread of LocalMapping and LoopClosing (ORB-SLAM2 runs each in its own thread).

Items are handled in order, one call of ``handle(items)`` at a time (``batch``: everything queued at once).
The first exception stops the thread: it is kept in ``error`` for the tracking thread, which raises it at its
next frame, and later items are dropped (the map may be inconsistent after it). Without a thread
(``threaded=False``) ``put`` handles the item at once in the caller, which sees the exception directly.
"""

from __future__ import annotations

import queue
import threading
from typing import Callable

_STOP = object()


class QueueWorker:
    """A named worker thread over a FIFO; ``pending`` counts items put and not yet handled."""

    def __init__(self, name: str, handle: Callable[[list], None], threaded: bool = True, batch: bool = False):
        self.name = name
        self._handle = handle
        self._batch = batch
        self._q: queue.Queue = queue.Queue()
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
        """Queue an item (threaded) or handle it now (inline). Dropped once the worker stopped on an error."""
        if self._thread is None:
            self._handle([item])
            return
        if self.error is not None or self._abort.is_set():
            return
        with self._lock:
            self._pending += 1
        self._q.put(item)

    def stop(self, drain: bool = True, timeout: float = 120.0) -> None:
        """Stop the thread: after the queued items (drain) or after the item being handled (abort)."""
        if self._thread is None:
            return
        if not drain:
            self._abort.set()
        self._q.put(_STOP)
        self._thread.join(timeout=timeout)

    def _done(self, n: int) -> None:
        with self._lock:
            self._pending = max(0, self._pending - n)

    def _loop(self) -> None:
        while True:
            item = self._q.get()
            if item is _STOP or self._abort.is_set():
                return
            items = [item]
            stop_after = False
            while self._batch:
                try:
                    nxt = self._q.get_nowait()
                except queue.Empty:
                    break
                if nxt is _STOP:
                    stop_after = True
                    break
                items.append(nxt)
            try:
                self._handle(items)
            except BaseException as e:  # kept for the tracking thread; this thread stops
                self.error = e
                return
            finally:
                self._done(len(items))
            if stop_after:
                return
