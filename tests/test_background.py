"""BackgroundWorker (the thread of local mapping, loop closing, the global BA, the dense map): order, batches, the
newest request only, a bounded queue, join vs abort, the first error stops."""

import threading

from pseudo_rgbd.background import BackgroundWorker


def test_items_are_handled_in_order_in_batches_and_join_drains_the_queue():
    gate = threading.Event()
    seen: list[list[int]] = []

    def handle(items):
        gate.wait(5)
        seen.append(list(items))

    w = BackgroundWorker("test", handle, threaded=True, batch=True)
    for i in range(5):
        w.put(i)
    assert not w.idle
    gate.set()
    w.join(timeout=5)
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

    w = BackgroundWorker("test", handle, threaded=True)
    for i in range(4):
        w.put(i)
    assert started.wait(5)
    threading.Timer(0.2, gate.set).start()  # the first item is still being handled when the abort comes
    w.abort(timeout=5)
    assert seen == [0]  # the item being handled finishes, the rest is dropped

    def failing(items):
        if items[0] == 1:
            raise RuntimeError("BA diverged")
        seen.append(items[0])

    seen.clear()
    w = BackgroundWorker("test", failing, threaded=True)
    for i in range(4):
        w.put(i)
    w.join(timeout=5)
    assert seen == [0] and isinstance(w.error, RuntimeError)
    w.put(9)  # after the error nothing more is handled
    assert seen == [0]


def test_without_a_thread_items_are_handled_in_the_caller():
    seen = []
    w = BackgroundWorker("inline", lambda items: seen.extend(items), threaded=False)
    w.put(1)
    assert seen == [1] and w.idle


def test_latest_only_skips_superseded_requests_and_a_bounded_queue_makes_put_wait():
    gate, started = threading.Event(), threading.Event()
    seen: list[list[int]] = []

    def handle(items):
        started.set()
        gate.wait(5)
        seen.append(list(items))

    w = BackgroundWorker("gba", handle, latest_only=True)
    w.put(0)
    assert started.wait(5)  # 0 is being handled while 1, 2, 3 arrive
    for i in range(1, 4):
        w.put(i)
    gate.set()
    w.join(timeout=5)
    assert seen == [[0], [3]]  # 1 and 2 were superseded by 3

    gate.clear()
    started.clear()
    w = BackgroundWorker("bounded", handle, maxsize=1)
    w.put(0)
    assert started.wait(5)  # being handled (waits at the gate)
    w.put(1)  # fills the queue
    t = threading.Thread(target=w.put, args=(2,))
    t.start()
    t.join(0.3)
    assert t.is_alive() and w.queue_len == 1  # the third put waits for room
    gate.set()
    t.join(5)
    w.join(timeout=5)
    assert not t.is_alive() and [b for b in seen[-3:]] == [[0], [1], [2]]


def test_abort_with_a_full_bounded_queue_drops_it_and_stops():
    gate, started = threading.Event(), threading.Event()
    seen = []

    def handle(items):
        started.set()
        gate.wait(5)
        seen.extend(items)

    w = BackgroundWorker("bounded", handle, maxsize=1)
    w.put(0)
    assert started.wait(5)
    w.put(1)  # the queue is full now
    threading.Timer(0.2, gate.set).start()
    w.abort(timeout=5)
    assert seen == [0] and not w._thread.is_alive()  # 1 was dropped, the thread ended
