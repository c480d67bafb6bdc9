"""SIGTERM and SIGHUP end an app the way Ctrl-C does.

    with stop_signals_as_ctrl_c():
        ...  # serve; a `kill PID` or a closed terminal now unwinds like Ctrl-C (finally blocks run)

Inside the block either signal calls the SIGINT handler in force at that moment: Python's
(KeyboardInterrupt), or e.g. the training engine's stop request (finish the step, save, return).
Where SIGINT is ignored or left at its default, the handler raises KeyboardInterrupt. Only a
signal at its default action is taken over: one ignored at start (``nohup``) stays ignored, and
a handler someone else installed stays. Main thread only (Python delivers signals there).
"""

from __future__ import annotations

import signal
import threading

STOP_SIGNALS = tuple(getattr(signal, name) for name in ("SIGTERM", "SIGHUP") if hasattr(signal, name))


_received: list[int] = []  # the stop signals taken over so far, in order


def interrupt_exit_code() -> int:
    """The exit code of a run ended by an interrupt: 128 + the signal (130 for Ctrl-C, 143 for
    SIGTERM, 129 for SIGHUP), as a shell reports a process killed by it."""
    return 128 + (_received[-1] if _received else int(signal.SIGINT))


def _quiet_hung_up_terminal() -> None:
    """After a hang-up, writing to the lost terminal fails with EIO: stdout / stderr that are a
    terminal no longer working (a character device that ``isatty`` no longer recognises) go to
    /dev/null, so that the clean-up runs to its end. A live terminal (``kill -HUP``) is kept."""
    import os
    import stat

    for fd in (1, 2):
        try:
            if stat.S_ISCHR(os.fstat(fd).st_mode) and not os.isatty(fd):
                null = os.open(os.devnull, os.O_WRONLY)
                os.dup2(null, fd)
                os.close(null)
        except OSError:
            pass


def _as_ctrl_c(signum, frame) -> None:
    _received.append(int(signum))
    if hasattr(signal, "SIGHUP") and signum == signal.SIGHUP:
        _quiet_hung_up_terminal()
    handler = signal.getsignal(signal.SIGINT)
    if callable(handler):
        handler(signum, frame)
    else:
        raise KeyboardInterrupt


class stop_signals_as_ctrl_c:  # noqa: N801 (used as a context manager)
    """While active, SIGTERM and SIGHUP act as Ctrl-C (see the module docstring). ``with`` it, or
    ``install()`` then ``restore()``."""

    def __init__(self):
        self.saved: dict = {}

    def install(self) -> "stop_signals_as_ctrl_c":
        if not self.saved:
            _received.clear()  # a new run: its exit code tells its own signal, not an earlier run's in this process
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                if sig not in self.saved and signal.getsignal(sig) is signal.SIG_DFL:
                    self.saved[sig] = signal.signal(sig, _as_ctrl_c)
        return self

    def restore(self) -> None:
        while self.saved:
            sig, handler = self.saved.popitem()
            signal.signal(sig, handler)

    def __enter__(self) -> "stop_signals_as_ctrl_c":
        return self.install()

    def __exit__(self, *exc) -> None:
        self.restore()


def run_stoppable(run, *args) -> int:
    """``run(*args)`` with SIGTERM / SIGHUP acting as Ctrl-C; an interrupt that ``run`` does not
    handle itself (e.g. before serving) prints ``interrupted`` and gives :func:`interrupt_exit_code`."""
    import sys

    with stop_signals_as_ctrl_c():
        try:
            return run(*args)
        except KeyboardInterrupt:
            print("interrupted", file=sys.stderr)
            return interrupt_exit_code()


class interrupts_deferred:  # noqa: N801 (used as a context manager)
    """Ctrl-C, SIGTERM and SIGHUP wait until the block ends (e.g. a database transaction that
    must not stop half-way), then act: KeyboardInterrupt is raised after the block. Main thread
    only; elsewhere the block runs as it is."""

    def __init__(self):
        self.saved: dict = {}
        self.received: list[int] = []

    def _hold(self, signum, frame) -> None:
        self.received.append(int(signum))

    def __enter__(self) -> "interrupts_deferred":
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, *STOP_SIGNALS):
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self.saved[sig] = signal.signal(sig, self._hold)
        return self

    def __exit__(self, *exc) -> None:
        while self.saved:
            sig, handler = self.saved.popitem()
            signal.signal(sig, handler)
        if self.received and exc[0] is None:
            _received.extend(s for s in self.received if s != int(signal.SIGINT))
            raise KeyboardInterrupt
