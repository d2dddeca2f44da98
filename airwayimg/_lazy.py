"""Attributes of a package imported on first use (PEP 562), so ``import airwayimg`` stays fast.

The command line builds its parser without importing the science; a name listed here
is imported from its module the first time it is looked up.
"""

from __future__ import annotations

import importlib

__all__ = ["lazy_attributes"]


def lazy_attributes(package: str, where: dict):
    """``__getattr__`` and ``__dir__`` for a package whose names live in submodules.

    Parameters
    ----------
    package : str
        The package's ``__name__``.
    where : dict of str -> str
        Attribute name -> module (relative to ``package``, e.g. ``'.io'``) defining it.

    Returns
    -------
    (getattr, dir) : functions to assign to the package's ``__getattr__`` / ``__dir__``.
    """

    def __getattr__(name):
        module = where.get(name)
        if module is None:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(module, package), name)
        globals_ = importlib.import_module(package).__dict__
        globals_[name] = value  # later lookups skip this function
        return value

    def __dir__():
        return sorted(set(importlib.import_module(package).__dict__) | set(where))

    return __getattr__, __dir__
