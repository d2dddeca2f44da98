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

    def __call__(self, done: int, total: int) -> None:
        if self.quiet or self._closed:
            return
        now = time.perf_counter()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        frac = 0.0 if total <= 0 else min(1.0, done / total)
        n = int(round(frac * self.width))
        bar = "#" * n + "-" * (self.width - n)
        elapsed = now - self._t0
        self.stream.write(f"\r{self.label} [{bar}] {done}/{total} {elapsed:5.1f}s")
        if done >= total:
            self.stream.write("\n")
            self._closed = True
        self.stream.flush()
