"""A bounded drop-oldest queue drained by one viewer thread: how training hands updates to a live
view without ever waiting on it.

``put(item)`` never blocks: when the queue is full the OLDEST queued item is dropped (and
counted in ``dropped``), so a slow or stalled viewer sees the newest state and the trainer goes
on. One daemon thread calls ``handler(item)`` for each item in order. The first exception in the
handler is reported once (``on_error``, default: one line on stderr) and the queue disables
itself: later puts are ignored and training is unaffected. ``close(timeout)`` lets the thread
drain what is queued and joins it (at most ``timeout`` seconds; it stays a daemon otherwise).
"""

from __future__ import annotations

import collections
import sys
import threading
import time
from collections.abc import Callable

DEFAULT_MAXSIZE = 16


def _print_error(name: str, err: BaseException) -> None:
    print(f"{name}: disabled after an error in the viewer thread: {type(err).__name__}: {err}", file=sys.stderr, flush=True)


class LiveQueue:
    """``LiveQueue(handler, maxsize=16, name="viewer")``; ``put``, ``close``, ``dropped``,
    ``handled``, ``cpu_s`` (the handler's CPU time), ``error`` (the exception that disabled it,
    or None), ``enabled``."""

    def __init__(self, handler: Callable[[object], None], maxsize: int = DEFAULT_MAXSIZE, name: str = "viewer",
                 on_error: Callable[[str, BaseException], None] | None = None):
        if maxsize < 1:
            raise ValueError("maxsize must be >= 1")
        self.handler, self.maxsize, self.name = handler, int(maxsize), name
        self._on_error = on_error or _print_error
        self._items: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._closing = False
        self._busy = False
        self.dropped = 0
        self.handled = 0
        self.cpu_s = 0.0  # CPU seconds the viewer thread spent in the handler (its cost, whatever the load)
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._loop, name=f"{name}-thread", daemon=True)
        self._thread.start()

    @property
    def enabled(self) -> bool:
        return self.error is None and not self._closing

    def put(self, item, wait: bool = False) -> bool:
        """Queue ``item`` without blocking; drops the oldest queued item when full. Returns False
        when the queue is disabled or closed (the item is ignored). ``wait=True`` (replaying a
        finished run, where nothing may be lost) waits for room instead of dropping."""
        with self._cond:
            while wait and len(self._items) >= self.maxsize and self.error is None and not self._closing:
                self._cond.wait(1.0)
            if self.error is not None or self._closing:
                return False
            if len(self._items) >= self.maxsize:
                self._items.popleft()
                self.dropped += 1
            self._items.append(item)
            self._cond.notify_all()  # the consumer, wait_idle and waiting puts share it
        return True

    def pending(self) -> int:
        with self._cond:
            return len(self._items) + int(self._busy)

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Wait until every queued item is handled (or the queue is disabled)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while (self._items or self._busy) and self.error is None:
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def _loop(self) -> None:
        while True:
            with self._cond:
                while not self._items and not self._closing:
                    self._cond.wait()
                if not self._items:  # closing and drained
                    return
                item = self._items.popleft()
                self._busy = True
                self._cond.notify_all()
            t0 = time.thread_time()
            try:
                self.handler(item)
            except BaseException as err:  # noqa: BLE001 - reported once, the view disables itself
                with self._cond:
                    self.error = err
                    self._items.clear()
                    self._busy = False
                    self._cond.notify_all()
                try:
                    self._on_error(self.name, err)
                except Exception:  # pragma: no cover - a broken reporter must not break anything
                    pass
                return
            with self._cond:
                self.cpu_s += time.thread_time() - t0
                self.handled += 1
                self._busy = False
                self._cond.notify_all()

    def close(self, timeout: float = 10.0) -> bool:
        """Stop taking items, let the thread handle what is queued, join it (at most ``timeout``
        seconds). Returns True when the thread ended."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(timeout)
        return not self._thread.is_alive()
