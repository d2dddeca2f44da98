"""Small shared argument checks, in the spirit of ``skimage._shared.utils.check_nD``.

Messages name the function, the parameter, the bad value and what is allowed.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from .errors import ParameterError

__all__ = [
    "check_ndim",
    "check_choice",
    "check_positive",
    "check_range",
    "check_nonempty",
    "check_spacing",
    "is_grey_dtype",
]


def check_ndim(func: str, name: str, array, ndim: int | Iterable[int]) -> np.ndarray:
    """Return ``np.asarray(array)`` after checking its number of dimensions.

    Raises
    ------
    ParameterError
        ``"<func>: <name> must be 2-D, got shape (3, 512, 512)"``.
    """
    arr = np.asarray(array)
    allowed = (ndim,) if isinstance(ndim, int) else tuple(ndim)
    if arr.ndim not in allowed:
        want = " or ".join(f"{d}-D" for d in allowed)
        raise ParameterError(f"{func}: {name} must be {want}, got shape {arr.shape}")
    if arr.size == 0:
        raise ParameterError(f"{func}: {name} is empty (shape {arr.shape})")
    return arr


def check_nonempty(func: str, name: str, mask) -> None:
    """Raise when a boolean mask has no True pixel."""
    if not np.any(mask):
        raise ParameterError(f"{func}: {name} has no foreground pixel (all False)")


def check_choice(func: str, name: str, value, choices: Iterable) -> None:
    """Raise unless ``value`` is one of ``choices``, listing them."""
    choices = tuple(choices)
    if value not in choices:
        pick = ", ".join(repr(c) for c in choices)
        raise ParameterError(f"{func}: {name}={value!r} is not valid. Pick one of {pick}")


def check_positive(func: str, name: str, value, *, allow_zero: bool = False) -> None:
    """Raise unless ``value`` is a finite number > 0 (or >= 0 with ``allow_zero``)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{func}: {name} must be a number, got {value!r}") from None
    ok = np.isfinite(v) and (v >= 0 if allow_zero else v > 0)
    if not ok:
        rel = ">= 0" if allow_zero else "> 0"
        raise ParameterError(f"{func}: {name} must be {rel}, got {value!r}")


def check_range(func: str, name: str, value, low=None, high=None) -> None:
    """Raise unless ``low <= value <= high`` (either bound may be None)."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ParameterError(f"{func}: {name} must be a number, got {value!r}") from None
    if not np.isfinite(v) or (low is not None and v < low) or (high is not None and v > high):
        lo = "-inf" if low is None else low
        hi = "inf" if high is None else high
        raise ParameterError(f"{func}: {name} must lie in [{lo}, {hi}], got {value!r}")


def check_spacing(func: str, name: str, value) -> tuple:
    """Return ``value`` as 3 floats (dz, dy, dx), um, after checking they are positive.

    Raises
    ------
    ParameterError
        ``"<func>: <name> must be 3 positive numbers (dz, dy, dx) in um, got ..."``.
    """
    try:
        sp = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        sp = ()
    if len(sp) != 3 or not all(np.isfinite(v) and v > 0 for v in sp):
        raise ParameterError(
            f"{func}: {name} must be 3 positive numbers (dz, dy, dx) in um, got {value!r}"
        )
    return sp


def is_grey_dtype(dtype, *, allow_bool: bool = True) -> bool:
    """True for integer and floating dtypes (and bool unless ``allow_bool=False``)."""
    dt = np.dtype(dtype)
    numeric = np.issubdtype(dt, np.integer) or np.issubdtype(dt, np.floating)
    return bool(numeric or (allow_bool and dt == np.dtype(bool)))
