"""A minimal progress bar on stderr, silent when ``quiet`` or not needed.

Library functions accept ``progress=None`` or a callable ``progress(done, total)``;
the CLI passes :class:`ProgressBar` instances so that library code never prints.
"""

from __future__ import annotations

import sys
import time

__all__ = ["ProgressBar"]


class ProgressBar:
    """Callable progress reporter: ``bar(done, total)`` redraws one line on stderr.

    ``bar(done, total, item)`` reports a finished item (a stack, a run) by name: on a
    terminal the bar shows the last one; in a log (stderr not a terminal) every call
    writes one line ``label: done/total item``.

    Parameters
    ----------
    label : str
        Text shown before the bar (e.g. the stack's file name).
    quiet : bool
        When true nothing is ever written.
    stream : file-like, optional
        Defaults to ``sys.stderr``.
    """

    def __init__(self, label: str, *, quiet: bool = False, stream=None, width: int = 30):
        self.label = label
        self.quiet = quiet
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self._t0 = time.perf_counter()
        self._last = -1.0
        self._closed = False
        isatty = getattr(self.stream, "isatty", None)
        self._tty = bool(isatty and isatty())
        self._next_quarter = 0
        self._done = -1

    def __call__(self, done: int, total: int, item: str | None = None) -> None:
        if self.quiet:
            return
        if item is not None and not self._tty:
            self.stream.write(f"{self.label}: {done}/{total} {item}\n")
            self.stream.flush()
            return
        if done < self._done:  # a new pass (e.g. a second reconstruction): a new bar
            self._closed, self._last, self._next_quarter = False, -1.0, 0
            self._t0 = time.perf_counter()
        self._done = done
        if self._closed:
            return
        now = time.perf_counter()
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        if not self._tty:
            # a log file: one line at each quarter instead of a redrawn bar
            if frac * 4 < self._next_quarter and done < total:
                return
            self._next_quarter = int(frac * 4) + 1
            self.stream.write(f"{self.label}: {done}/{total} ({100 * frac:.0f}%) "
                              f"{now - self._t0:.1f}s\n")
            self._closed = done >= total
            self.stream.flush()
            return
        if item is None and done < total and now - self._last < 0.1:
            return
        self._last = now
        n = int(round(frac * self.width))
        bar = "#" * n + "-" * (self.width - n)
        elapsed = now - self._t0
        tail = "" if item is None else f" {item[:60]:<60}"
        self.stream.write(f"\r{self.label} [{bar}] {done}/{total} {elapsed:5.1f}s{tail}")
        if done >= total:
            self.stream.write("\n")
            self._closed = True
        self.stream.flush()
