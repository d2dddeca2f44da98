"""Where numba keeps its compiled kernels: beside the package, or a user folder.

The kernels are compiled with ``cache=True``: the first run after an install compiles
them (a few seconds) and writes them beside their modules (``__pycache__``); later runs
load them. A system-wide install may not be writable by the user, and then numba falls
back to its user cache folder; where neither can be written it refuses to cache at
all, and importing a cached kernel fails. :func:`ensure_numba_cache` (run when
:mod:`airwayimg` is imported) points ``NUMBA_CACHE_DIR`` at a folder that can be written
in that case, unless the user set it.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

__all__ = ["ensure_numba_cache"]


def _writable(folder: Path) -> bool:
    """True when files can be created in ``folder`` (created if missing), as numba tests."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError:
        return False
    return True


def ensure_numba_cache() -> str | None:
    """Set ``NUMBA_CACHE_DIR`` when the package's folders cannot hold numba's cache.

    Returns
    -------
    str or None
        The folder set, or None when nothing was needed (the package's ``__pycache__``
        is writable, or ``NUMBA_CACHE_DIR`` was already set).
    """
    if os.environ.get("NUMBA_CACHE_DIR"):
        return None
    if _writable(Path(__file__).resolve().parent / "__pycache__"):
        return None
    for base in (os.environ.get("XDG_CACHE_HOME"), Path.home() / ".cache",
                 tempfile.gettempdir()):
        if not base:
            continue
        folder = Path(base) / f"airwayimg-numba-{os.getuid() if hasattr(os, 'getuid') else 0}"
        if _writable(folder):
            os.environ["NUMBA_CACHE_DIR"] = str(folder)
            return str(folder)
    return None
