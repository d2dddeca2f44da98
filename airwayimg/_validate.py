"""Small shared argument checks, in the spirit of ``skimage._shared.utils.check_nD``.

Messages name the function, the parameter, the bad value and what is allowed.
"""

from __future__ import annotations

import functools
import warnings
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
    "as_mask",
    "is_grey_dtype",
    "renamed_keyword",
    "resolve_seed",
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


def check_spacing(func: str, name: str, value, *, error: type = ParameterError) -> tuple:
    """Return ``value`` as 3 floats (dz, dy, dx), um, after checking they are positive.

    The one check of a voxel size. ``error`` is the exception class to raise (default
    :class:`ParameterError`; the readers raise :class:`VoxelSizeError` for a voxel size
    given on the command line, or name a file in ``func``).

    Raises
    ------
    ParameterError (or ``error``)
        ``"<func>: <name> must be 3 positive numbers (dz, dy, dx) in um, got ..."``.

    Examples
    --------
    >>> check_spacing("f", "voxel_size_um", [2, 0.8, 0.8])
    (2.0, 0.8, 0.8)
    """
    try:
        sp = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        sp = ()
    if len(sp) != 3 or not all(np.isfinite(v) and v > 0 for v in sp):
        head = f"{func}: " if func else ""
        raise error(f"{head}{name} must be 3 positive numbers (dz, dy, dx) in um, got {value!r}")
    return sp


def is_grey_dtype(dtype, *, allow_bool: bool = True) -> bool:
    """True for integer and floating dtypes (and bool unless ``allow_bool=False``)."""
    dt = np.dtype(dtype)
    numeric = np.issubdtype(dt, np.integer) or np.issubdtype(dt, np.floating)
    return bool(numeric or (allow_bool and dt == np.dtype(bool)))


def as_mask(func: str, name: str, mask, ndim: int | Iterable[int], *, copy: bool = False):
    """Return ``mask`` as a bool array after checking its ndim and dtype.

    Bool arrays pass through (copied when ``copy``); integer and float arrays are
    accepted with nonzero as True (NaN is an error).

    Raises
    ------
    ParameterError
        Wrong ndim, empty, a dtype that is neither bool nor numeric, or NaN.

    Examples
    --------
    >>> as_mask("f", "mask", [[0, 2], [1, 0]], 2).tolist()
    [[False, True], [True, False]]
    """
    arr = check_ndim(func, name, mask, ndim)
    if arr.dtype == bool:
        return arr.copy() if copy else arr
    if not is_grey_dtype(arr.dtype, allow_bool=False):
        raise ParameterError(
            f"{func}: {name} must be a boolean mask (or numeric, nonzero = True), "
            f"got dtype {arr.dtype}"
        )
    if np.issubdtype(arr.dtype, np.floating) and np.isnan(arr).any():
        raise ParameterError(f"{func}: {name} contains NaN; pass a bool mask")
    return arr != 0


def resolve_seed(func: str, seed) -> int:
    """The seed a run uses: ``seed`` itself, or a fresh one drawn from OS entropy.

    ``seed=None`` asks for a fresh, unrepeatable run; the seed drawn here is what the
    run then uses and records, so the run can be repeated by passing it back.

    Parameters
    ----------
    func : str
        Name of the calling function (for the error message).
    seed : int >= 0 or None
        The requested seed.

    Returns
    -------
    int
        ``seed``, or an integer in ``[0, 2**32)`` drawn with
        :class:`numpy.random.SeedSequence` from fresh entropy.

    Raises
    ------
    ParameterError
        ``seed`` is not None and not an integer >= 0.

    Examples
    --------
    >>> resolve_seed("f", 7)
    7
    >>> 0 <= resolve_seed("f", None) < 2**32
    True
    """
    if seed is None:
        return int(np.random.SeedSequence().generate_state(1)[0])
    try:
        value = int(seed)
        ok = not isinstance(seed, bool) and value == seed and value >= 0
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise ParameterError(f"{func}: seed must be an integer >= 0 or None, got {seed!r}")
    return value


def renamed_keyword(old: str, new: str):
    """Decorator: accept the keyword ``old`` as a deprecated alias of ``new``.

    Passing ``old`` warns (``DeprecationWarning``) and is forwarded as ``new``; passing
    both is a :class:`ParameterError`.
    """

    def decorate(fn):
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            if old in kwargs:
                if new in kwargs:
                    raise ParameterError(
                        f"{fn.__name__}: pass {new} only ({old} is its deprecated name)"
                    )
                warnings.warn(
                    f"{fn.__name__}: the keyword {old} is deprecated, use {new}",
                    DeprecationWarning,
                    stacklevel=2,
                )
                kwargs[new] = kwargs.pop(old)
            return fn(*args, **kwargs)

        return wrapper

    return decorate
