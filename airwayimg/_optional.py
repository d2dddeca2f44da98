"""Import an optional dependency, or say in one sentence which extra installs it."""

from __future__ import annotations

import importlib

from .errors import MissingDependencyError

__all__ = ["import_optional"]


def import_optional(module: str, *, extra: str, needed_for: str, package=None, error=None):
    """Import ``module``; raise :class:`MissingDependencyError` naming the extra if absent.

    Parameters
    ----------
    module : str
        Module to import (e.g. ``"distributed"``).
    extra : str
        Name of the airwayimg extra that installs it (e.g. ``"dask"``).
    needed_for : str
        What needs it, for the message (e.g. ``"airwayimg batch"``).
    package : str, optional
        The name to install when it differs from ``module`` (``"pylibCZIrw"`` for
        ``"pylibCZIrw.czi"``).
    error : type, optional
        The exception class (a subclass of :class:`MissingDependencyError`; the
        stack readers raise :class:`~airwayimg.errors.ReaderMissingError`).

    Returns
    -------
    module

    Raises
    ------
    MissingDependencyError
        ``"airwayimg batch needs distributed, which is not installed; pip install
        'airwayimg[dask]'"``.

    Examples
    --------
    >>> import_optional("json", extra="none", needed_for="this example").__name__
    'json'
    """
    try:
        return importlib.import_module(module)
    except ImportError:
        raise (error or MissingDependencyError)(
            f"{needed_for} needs {package or module}, which is not installed; "
            f"pip install 'airwayimg[{extra}]'"
        ) from None
