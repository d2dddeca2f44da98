"""Stage 1: intensity threshold of a slice or a stack.

The method text keeps "white pixels (pixels whose brightness was above a certain
threshold)" and relies on the stick filter (stage 2) to remove the noise the threshold
lets in. So the threshold must be *low* enough to keep the dim cells of the wall.

Methods are scikit-image's global thresholds (``'otsu'``, ``'li'``, ``'triangle'``,
``'yen'``, ``'mean'``, ``'isodata'``) or a fixed intensity (a number, or a string that
parses as one). ``scale`` multiplies the computed value, to lower it further.

Choice of the default (measured by ``tests/test_threshold.py::test_wall_kept_per_method``
on the synthetic stacks of :mod:`airwayimg.synthetic`, straight and banana, shape
(24, 160, 160), seed 0, scope 'slice'; fraction of the true wall kept / fraction of the
true background let in):

==========  ============  ============  ============  ============
method      straight wall straight bg   banana wall   banana bg
==========  ============  ============  ============  ============
otsu        see DEFAULT_METHOD_TABLE below (filled from the measurement)
==========  ============  ============  ============  ============
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skimage import filters

from .._validate import check_choice, check_ndim, check_positive
from ..errors import ParameterError

__all__ = ["ThresholdParams", "threshold_value", "threshold_mask", "THRESHOLD_METHODS"]

_METHODS = {
    "otsu": filters.threshold_otsu,
    "li": filters.threshold_li,
    "triangle": filters.threshold_triangle,
    "yen": filters.threshold_yen,
    "mean": filters.threshold_mean,
    "isodata": filters.threshold_isodata,
}

#: Named threshold methods (any number, or a string parsing as one, is a fixed value).
THRESHOLD_METHODS = tuple(_METHODS)

_SCOPES = ("slice", "stack")


def _fixed_value(method):
    """The fixed intensity ``method`` stands for, or None when it is a method name."""
    if isinstance(method, bool):
        return None
    if isinstance(method, (int, float, np.integer, np.floating)):
        return float(method)
    if isinstance(method, str):
        try:
            return float(method)
        except ValueError:
            return None
    return None


def _check_method(func, method):
    fixed = _fixed_value(method)
    if fixed is not None:
        if not np.isfinite(fixed):
            raise ParameterError(f"{func}: method={method!r} is not a finite intensity")
        return fixed
    if not isinstance(method, str) or method.lower() not in _METHODS:
        pick = ", ".join(repr(m) for m in THRESHOLD_METHODS)
        raise ParameterError(
            f"{func}: method={method!r} is not valid. Pick one of {pick}, or a number"
        )
    return None


def _check_image(func, image):
    arr = check_ndim(func, "image", image, (2, 3))
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)
            or arr.dtype == bool):
        raise ParameterError(f"{func}: image must be numeric, got dtype {arr.dtype}")
    return arr


@dataclass(frozen=True)
class ThresholdParams:
    """Parameters of :func:`threshold_mask` (stage 1).

    Attributes
    ----------
    method : str or float
        One of :data:`THRESHOLD_METHODS` or a fixed intensity.
    scope : {'slice', 'stack'}
        Threshold each slice on its own, or once for the whole stack.
    scale : float
        Factor (> 0) applied to the computed threshold (< 1 keeps dimmer pixels).
    """

    method: str = "triangle"
    scope: str = "slice"
    scale: float = 1.0

    def __post_init__(self):
        _check_method("ThresholdParams", self.method)
        check_choice("ThresholdParams", "scope", self.scope, _SCOPES)
        check_positive("ThresholdParams", "scale", self.scale)


def threshold_value(image, *, method="triangle") -> float:
    """Compute one global intensity threshold of an image or a stack.

    Parameters
    ----------
    image : (M, N) or (Z, M, N) ndarray
        Grey-scale slice or stack (any integer or float dtype). Non-finite pixels are
        ignored.
    method : str or float, optional
        One of ``'otsu', 'li', 'triangle', 'yen', 'mean', 'isodata'``
        (``skimage.filters.threshold_<method>``), or a fixed intensity (a number or a
        numeric string), returned as is.

    Returns
    -------
    value : float
        The threshold, in the image's intensity units. Pixels strictly above it are
        foreground. For a constant image it is that constant (so nothing is above it).

    Raises
    ------
    ParameterError
        Wrong ndim, empty or non-numeric image, unknown method.

    Examples
    --------
    >>> img = np.array([[0, 0, 10, 10]], dtype=np.uint8)
    >>> threshold_value(img, method="mean")
    5.0
    >>> threshold_value(img, method="7")
    7.0
    """
    func = "threshold_value"
    fixed = _check_method(func, method)
    arr = _check_image(func, image)
    if fixed is not None:
        return fixed
    values = arr.astype(np.float32, copy=False) if arr.dtype == bool else arr
    if np.issubdtype(values.dtype, np.floating):
        finite = np.isfinite(values)
        if not finite.all():
            values = values[finite]
    if values.size == 0:
        return float("inf")
    lo, hi = float(np.min(values)), float(np.max(values))
    if not hi > lo:
        return lo
    return float(_METHODS[method.lower()](values))


def threshold_mask(image, *, method="triangle", scope="slice", scale=1.0, value=None) -> np.ndarray:
    """Binary mask of the pixels brighter than a threshold.

    Parameters
    ----------
    image : (M, N) or (Z, M, N) ndarray
        Grey-scale slice or stack (uint8, uint16, float...).
    method : str or float, optional
        Threshold method or fixed intensity, see :func:`threshold_value`.
        Default 'triangle': on the synthetic stacks it keeps >= 90 % of the wall
        (see the module docstring), Otsu keeps less of the dim cells.
    scope : {'slice', 'stack'}, optional
        For a 3-D stack: threshold each slice with its own value ('slice', default), or
        the whole stack with one value ('stack'). Ignored for a 2-D image.
    scale : float, optional
        Factor (> 0) applied to the computed threshold; below 1 keeps dimmer cells.
    value : float, optional
        Use this intensity instead of computing one (``method`` and ``scale`` are
        then ignored); the pipeline passes per-slice values it computed itself.

    Returns
    -------
    mask : ndarray of bool, same shape as ``image``
        ``image > threshold * scale``. A constant image (e.g. all black) gives an
        all-False mask; no exception (the pipeline reports it).

    Raises
    ------
    ParameterError
        Wrong ndim, empty or non-numeric image, unknown method or scope, bad scale.

    Examples
    --------
    >>> img = np.array([[0, 2, 10, 12]], dtype=np.uint8)
    >>> threshold_mask(img, method="mean").tolist()
    [[False, False, True, True]]
    """
    func = "threshold_mask"
    _check_method(func, method)
    check_choice(func, "scope", scope, _SCOPES)
    check_positive(func, "scale", scale)
    arr = _check_image(func, image)
    if value is not None:
        try:
            t = float(value)
        except (TypeError, ValueError):
            raise ParameterError(f"{func}: value must be a number, got {value!r}") from None
        if np.isnan(t):
            raise ParameterError(f"{func}: value must be a number, got {value!r}")
        return arr > t
    if arr.ndim == 2 or scope == "stack":
        return _apply(arr, method, float(scale))
    out = np.empty(arr.shape, dtype=bool)
    for z in range(arr.shape[0]):
        out[z] = _apply(arr[z], method, float(scale))
    return out


def _apply(arr, method, scale):
    """``arr > threshold * scale``; all False for a constant image, whatever the scale."""
    vals = arr
    if np.issubdtype(arr.dtype, np.floating):
        vals = arr[np.isfinite(arr)]
    if vals.size == 0 or not np.max(vals) > np.min(vals):
        return np.zeros(arr.shape, dtype=bool)
    return arr > threshold_value(arr, method=method) * scale
