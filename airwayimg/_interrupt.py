"""Stopping a run cleanly: signals, cancellable worker threads, uninterruptible sections.

- :func:`handle_signals` (used by the command line) turns SIGINT, SIGTERM and SIGHUP into
  :class:`~airwayimg.errors.Interrupted`, a ``KeyboardInterrupt``, so every ``finally`` and
  :class:`~airwayimg.io.OutputBatch` clean-up runs; without it SIGTERM would kill the
  process on the spot and leave its temporary files behind.
- :func:`thread_pool` is a ``ThreadPoolExecutor`` that, when the caller is interrupted (or
  fails), cancels the queued tasks and tells the running ones to stop; long loops in
  those tasks call :func:`check_cancelled` between slices or chunks, so Ctrl-C is answered
  within a fraction of a second instead of after every queued slice.
- :func:`critical` defers a signal until the block ends (publishing a result: renaming
  files into place must not stop half-way).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from concurrent.futures import ThreadPoolExecutor

from .errors import Interrupted

__all__ = ["handle_signals", "thread_pool", "check_cancelled", "critical", "wait_first",
           "wait_result", "HANDLED_SIGNALS"]

#: The signals :func:`handle_signals` turns into :class:`Interrupted`.
HANDLED_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)

_STOP_ALL = threading.Event()  # a signal arrived: every task of the process stops
_local = threading.local()  # .token: the Event of the pool a worker thread runs for
_critical_lock = threading.Lock()
_critical_depth = 0
_pending: list = []
_stop_signum: list = []  # the first signal that stopped the run (its number), if any


class _Token:
    def __init__(self):
        self.event = threading.Event()


def check_cancelled() -> None:
    """Raise :class:`Interrupted` when the run this thread works for was stopped.

    Cheap (two flag reads); call it between slices, chunks or iterations of long work.
    It also re-raises a signal whose :class:`Interrupted` was lost: Python swallows an
    exception raised inside a ``__del__`` or a weakref callback ("Exception ignored"),
    and a signal handler may run there; the stop flag it set stays, and the next check
    raises with that signal's number.
    """
    token = getattr(_local, "token", None)
    if _STOP_ALL.is_set() or (token is not None and token.event.is_set()):
        raise Interrupted(_stop_signum[0] if _stop_signum else None)


def _run(token, fn, args):
    _local.token = token
    try:
        check_cancelled()
        return fn(*args)
    finally:
        _local.token = None


#: Seconds between two looks at a signal while waiting for a result.
_POLL_S = 0.1


def wait_first(futures) -> None:
    """Return when one of ``futures`` is done, waiting in short steps so that a signal is
    answered at once.

    A signal may be delivered to any thread of the process; a main thread blocked in one
    long lock wait would not see it until a result came (seconds or minutes later),
    while a wait in short steps runs the handler within :data:`_POLL_S` seconds, and
    :func:`check_cancelled` between the steps re-raises a signal whose exception was
    swallowed elsewhere.
    """
    from concurrent.futures import FIRST_COMPLETED, wait

    while True:
        check_cancelled()
        done, _ = wait(futures, timeout=_POLL_S, return_when=FIRST_COMPLETED)
        if done:
            return


def wait_result(future):
    """``future.result()``, waited for with :func:`wait_first`."""
    wait_first([future])
    return future.result()


class _CancellablePool:
    """What :func:`thread_pool` yields: ``map`` and ``submit`` of cancellable tasks."""

    def __init__(self, workers: int):
        self._pool = ThreadPoolExecutor(max_workers=int(workers))
        self._token = _Token()

    def submit(self, fn, *args):
        return self._pool.submit(_run, self._token, fn, args)

    def map(self, fn, iterable):
        """Like ``Executor.map`` (results in order, lazily)."""
        futures = [self.submit(fn, item) for item in iterable]

        def results():
            for f in futures:
                yield wait_result(f)

        return results()

    def _close(self, *, cancel: bool) -> None:
        if cancel:
            self._token.event.set()
        self._pool.shutdown(wait=True, cancel_futures=cancel)


@contextlib.contextmanager
def thread_pool(workers: int):
    """A thread pool whose tasks stop when the block is left by an exception.

    Parameters
    ----------
    workers : int
        Threads.

    Yields
    ------
    pool
        With ``map(fn, items)`` (ordered, lazy) and ``submit(fn, *args)``.

    Examples
    --------
    >>> with thread_pool(2) as pool:
    ...     list(pool.map(abs, [-1, 2, -3]))
    [1, 2, 3]
    """
    pool = _CancellablePool(workers)
    try:
        yield pool
    except BaseException:
        pool._close(cancel=True)
        raise
    pool._close(cancel=False)


def _handler(signum, frame):
    global _critical_depth
    with _critical_lock:
        if _critical_depth > 0:
            _pending.append(signum)
            return
    _stop(signum)
    raise Interrupted(signum)


def _stop(signum) -> None:
    """Set the process-wide stop flag, remembering the first signal's number."""
    if not _stop_signum:
        _stop_signum.append(signum)
    _STOP_ALL.set()


@contextlib.contextmanager
def handle_signals():
    """Turn SIGINT, SIGTERM and SIGHUP into :class:`Interrupted` for the block.

    The previous handlers are restored afterwards. Outside the main thread (where Python
    cannot install handlers) the block runs unchanged.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.getsignal(s) for s in HANDLED_SIGNALS}
    _STOP_ALL.clear()
    _stop_signum.clear()
    for s in HANDLED_SIGNALS:
        signal.signal(s, _handler)
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _STOP_ALL.clear()
        _pending.clear()
        _stop_signum.clear()


@contextlib.contextmanager
def critical():
    """Defer :func:`handle_signals`' signals until the block ends (then raise the first).

    A signal that arrives inside is raised when the outermost ``critical`` block ends
    without an exception of its own; nested blocks are allowed. Code that publishes calls
    :func:`check_cancelled` just before the block, so that a run stopped by a signal whose
    exception was swallowed publishes nothing; clean-up blocks do not.
    """
    global _critical_depth
    with _critical_lock:
        _critical_depth += 1
    ok = False
    try:
        yield
        ok = True
    finally:
        with _critical_lock:
            _critical_depth -= 1
            signum = _pending.pop(0) if _critical_depth == 0 and _pending else None
            if _critical_depth == 0:
                _pending.clear()
        if signum is not None and ok:
            _stop(signum)
            raise Interrupted(signum)
