"""The bounded drop-oldest queue between training and a live view (ctrlc_viz.live_queue)."""

from __future__ import annotations

import threading
import time

import pytest

from ctrlc_viz.live_queue import LiveQueue


def test_items_arrive_in_order_and_close_drains():
    seen = []
    q = LiveQueue(seen.append, maxsize=100)
    for i in range(50):
        assert q.put(i)
    assert q.close(timeout=10)
    assert seen == list(range(50)) and q.dropped == 0 and q.handled == 50
    assert not q.put(99) and seen[-1] == 49  # closed: ignored


def test_a_full_queue_drops_the_oldest_and_counts_without_blocking():
    gate, seen = threading.Event(), []

    def slow(item):
        gate.wait(10)
        seen.append(item)

    q = LiveQueue(slow, maxsize=3)
    q.put(0)
    for _ in range(10_000):  # until the thread holds item 0 and waits at the gate
        if q.handled == 0 and q._busy and not q._items:
            break
        time.sleep(0.001)
    for i in range(1, 11):  # 10 more while the viewer is stuck: only the newest 3 stay
        assert q.put(i)
    assert q.dropped == 7
    gate.set()
    assert q.close(timeout=10)
    assert seen == [0, 8, 9, 10] and q.handled == 4


def test_put_with_wait_loses_nothing():
    seen = []
    q = LiveQueue(lambda item: (time.sleep(0.001), seen.append(item)), maxsize=2)
    for i in range(30):
        assert q.put(i, wait=True)
    assert q.close(timeout=10)
    assert seen == list(range(30)) and q.dropped == 0


def test_an_error_in_the_viewer_is_reported_once_and_disables_the_queue():
    reports = []

    def boom(item):
        if item == 2:
            raise RuntimeError("viewer went away")

    q = LiveQueue(boom, maxsize=10, name="test view", on_error=lambda name, err: reports.append((name, str(err))))
    for i in range(5):
        q.put(i)
    assert q.wait_idle(10)
    assert reports == [("test view", "viewer went away")]
    assert not q.enabled and isinstance(q.error, RuntimeError)
    assert not q.put(7) and q.handled == 2
    assert q.close(timeout=10)


def test_close_with_a_stuck_viewer_returns_after_the_timeout():
    gate = threading.Event()
    q = LiveQueue(lambda item: gate.wait(30), maxsize=2)
    q.put(1)
    assert q.close(timeout=0.2) is False  # the thread is a daemon: it cannot hold the process
    gate.set()
    assert q._thread.join(10) is None and not q._thread.is_alive()


def test_maxsize_must_be_positive():
    with pytest.raises(ValueError):
        LiveQueue(print, maxsize=0)
