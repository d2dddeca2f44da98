"""Files as inputs: what kind of file a path is (refusing FIFOs and devices), natural sort
order of file names."""

from __future__ import annotations

import os
import re

from ..errors import StackReadError

__all__ = [
    "natural_sort_key",
    "regular_file_kind",
]


def natural_sort_key(name) -> list:
    """Sort key that orders embedded numbers numerically (``z2`` before ``z10``).

    Examples
    --------
    >>> sorted(["z10.bmp", "z2.bmp", "z1.bmp"], key=natural_sort_key)
    ['z1.bmp', 'z2.bmp', 'z10.bmp']
    """
    parts = re.split(r"(\d+)", str(name))
    return [int(p) if i % 2 else p.lower() for i, p in enumerate(parts)]


def regular_file_kind(path) -> str | None:
    """None for a regular file, a folder or a missing path; else what ``path`` is instead
    (``'a FIFO (named pipe)'``, ``'a device'``, ``'a socket'``), which no reader may open:
    reading one would block for ever or never end."""
    import stat

    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if stat.S_ISREG(mode) or stat.S_ISDIR(mode):
        return None
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"  # pragma: no cover


def _check_regular(path, error=StackReadError) -> None:
    kind = regular_file_kind(path)
    if kind is not None:
        raise error(f"{path} is {kind}, not a file; airwayimg reads regular files and folders")
