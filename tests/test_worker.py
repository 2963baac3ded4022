"""QueueWorker (the thread of local mapping and loop closing): order, batches, drain vs abort, first error stops."""

import threading

from pseudo_rgbd.slam.worker import QueueWorker


def test_items_are_handled_in_order_in_batches_and_stop_drains_the_queue():
    gate = threading.Event()
    seen: list[list[int]] = []

    def handle(items):
        gate.wait(5)
        seen.append(list(items))

    w = QueueWorker("test", handle, threaded=True, batch=True)
    for i in range(5):
        w.put(i)
    assert not w.idle
    gate.set()
    w.stop(drain=True, timeout=5)
    assert [i for b in seen for i in b] == [0, 1, 2, 3, 4]
    assert len(seen) < 5  # what was queued while the first item waited came as one batch
    assert w.idle and w.error is None


def test_abort_drops_the_queue_and_the_first_error_stops_the_thread():
    gate, started = threading.Event(), threading.Event()
    seen = []

    def handle(items):
        started.set()
        gate.wait(5)
        seen.extend(items)

    w = QueueWorker("test", handle, threaded=True)
    for i in range(4):
        w.put(i)
    assert started.wait(5)
    threading.Timer(0.2, gate.set).start()  # the first item is still being handled when the abort comes
    w.stop(drain=False, timeout=5)
    assert seen == [0]  # the item being handled finishes, the rest is dropped

    def failing(items):
        if items[0] == 1:
            raise RuntimeError("BA diverged")
        seen.append(items[0])

    seen.clear()
    w = QueueWorker("test", failing, threaded=True)
    for i in range(4):
        w.put(i)
    w.stop(drain=True, timeout=5)
    assert seen == [0] and isinstance(w.error, RuntimeError)
    w.put(9)  # after the error nothing more is handled
    assert seen == [0]


def test_without_a_thread_items_are_handled_in_the_caller():
    seen = []
    w = QueueWorker("inline", lambda items: seen.extend(items), threaded=False)
    w.put(1)
    assert seen == [1] and w.idle
