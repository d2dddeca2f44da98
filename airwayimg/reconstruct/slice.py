"""The five 2-D stages on one slice: threshold, sticks, smoothing, selection, contours.

:func:`reconstruct_slice` runs stages 1-5 on one slice with the 2-D marching selection
and returns every intermediate mask in a :class:`~.types.SliceResult` (what the QC
panels show). For a stack the pipeline reuses the two halves:
:func:`preprocess_slice` (stages 1-3, per slice), then the 3-D selection
(:func:`~.selection.select_objects` on the stacked masks), then :func:`finish_slice`
(stage 5, per slice).
"""

from __future__ import annotations

from dataclasses import asdict
from typing import NamedTuple

import numpy as np

from .._validate import as_mask, check_ndim, is_grey_dtype
from ..errors import ParameterError
from .contours import ContourParams, classify_lumen, find_loops
from .selection import SelectionParams, select_objects
from .smoothing import SmoothingParams, smooth_mask
from .sticks import StickParams, stick_filter
from .threshold import ThresholdParams, threshold_mask
from .threshold import threshold_value as _threshold_value
from .types import SliceResult

__all__ = ["Preprocessed", "finish_slice", "preprocess_slice", "reconstruct_slice"]


class Preprocessed(NamedTuple):
    """Output of stages 1-3 on one slice (:func:`preprocess_slice`)."""

    threshold_value: float
    threshold: np.ndarray
    sticks: np.ndarray
    smoothed: np.ndarray


def _check_type(func, name, value, cls):
    if not isinstance(value, cls):
        raise ParameterError(
            f"{func}: {name} must be a {cls.__name__}, got {type(value).__name__}"
        )


def _check_slice(func, image):
    arr = check_ndim(func, "image", image, 2)
    if not is_grey_dtype(arr.dtype):
        raise ParameterError(f"{func}: image must be numeric, got dtype {arr.dtype}")
    return arr


def preprocess_slice(
    image,
    *,
    threshold: ThresholdParams = ThresholdParams(),
    sticks: StickParams = StickParams(),
    smoothing: SmoothingParams = SmoothingParams(),
    seed=None,
    threshold_value: float | None = None,
) -> Preprocessed:
    """Stages 1-3 on one slice: threshold, stick filter, gradient-flow smoothing.

    Parameters
    ----------
    image : (M, N) ndarray
        Grey-scale slice (uint8, uint16, float...).
    threshold, sticks, smoothing : dataclasses, optional
        Stage parameters (:class:`ThresholdParams`, :class:`StickParams`,
        :class:`SmoothingParams`).
    seed : int or None, optional
        Seed of the Monte-Carlo stick filter.
    threshold_value : float, optional
        Intensity to threshold at instead of computing it from the slice (e.g. one
        value for the whole stack); ``threshold.method`` and ``threshold.scale`` are then
        not used.

    Returns
    -------
    Preprocessed
        ``(threshold_value, threshold, sticks, smoothed)``; masks are (M, N) bool.

    Raises
    ------
    ParameterError
        Bad image or parameters.
    """
    func = "preprocess_slice"
    arr = _check_slice(func, image)
    _check_type(func, "threshold", threshold, ThresholdParams)
    _check_type(func, "sticks", sticks, StickParams)
    _check_type(func, "smoothing", smoothing, SmoothingParams)
    if threshold_value is None:
        if float(np.max(arr)) > float(np.min(arr)):
            value = _threshold_value(
                arr, method=threshold.method, despeckle_px=threshold.despeckle_px
            ) * float(threshold.scale)
        else:
            value = float(np.max(arr))
    else:
        value = float(threshold_value)
    thr = threshold_mask(arr, value=value, despeckle_px=threshold.despeckle_px)
    st = stick_filter(thr, seed=seed, **asdict(sticks))
    sm = smooth_mask(st, **asdict(smoothing))
    return Preprocessed(float(value), thr, st, sm)


def finish_slice(tissue, *, contours: ContourParams = ContourParams()):
    """Stage 5 on one slice: classify the lumen and find the apical/basal loops.

    Parameters
    ----------
    tissue : (M, N) ndarray of bool
        Selected tissue of the slice (stage 4 output).
    contours : ContourParams, optional
        Stage 5 parameters, every field used (:meth:`ContourParams.lumen_kwargs` for
        the lumen, :meth:`ContourParams.loop_kwargs` for the loops).

    Returns
    -------
    lumen : (M, N) ndarray of bool
        Lumen pixels (:func:`~.contours.classify_lumen`).
    loops : list of Loop
        Basal then apical loops (:func:`~.contours.find_loops`).

    Raises
    ------
    ParameterError
        Bad mask or parameters.
    """
    func = "finish_slice"
    _check_type(func, "contours", contours, ContourParams)
    arr = as_mask(func, "tissue", tissue, 2)
    lumen = classify_lumen(arr, **contours.lumen_kwargs())
    loops = find_loops(arr, lumen, **contours.loop_kwargs())
    return lumen, loops


def reconstruct_slice(
    image,
    *,
    threshold: ThresholdParams = ThresholdParams(),
    sticks: StickParams = StickParams(),
    smoothing: SmoothingParams = SmoothingParams(),
    selection: SelectionParams = SelectionParams(),
    contours: ContourParams = ContourParams(),
    seed=None,
    threshold_value: float | None = None,
) -> SliceResult:
    """Run the five 2-D stages on one slice (2-D marching selection).

    Parameters
    ----------
    image : (M, N) ndarray
        Grey-scale slice (uint8, uint16 or float).
    threshold, sticks, smoothing, selection, contours : dataclasses, optional
        Parameters of stages 1-5.
    seed : int or None, optional
        Seed of the Monte-Carlo stick filter (same image and seed: identical result).
    threshold_value : float, optional
        Fixed intensity threshold overriding ``threshold`` (see :func:`preprocess_slice`).

    Returns
    -------
    SliceResult
        The raw slice, the mask of each stage, the lumen, the classified loops and the
        threshold value. A constant (e.g. all-black) slice gives empty masks and no loop.

    Raises
    ------
    ParameterError
        Image not 2-D, empty or non-numeric; parameter of the wrong type.

    Examples
    --------
    >>> rr, cc = np.mgrid[:128, :128]
    >>> d = np.hypot(rr - 63.5, cc - 63.5)
    >>> img = np.where((d > 30) & (d < 50), 200, 10).astype(np.uint8)
    >>> res = reconstruct_slice(img, seed=0)
    >>> [lp.kind for lp in res.loops]
    ['basal', 'apical']
    """
    func = "reconstruct_slice"
    arr = _check_slice(func, image)
    _check_type(func, "selection", selection, SelectionParams)
    _check_type(func, "contours", contours, ContourParams)
    pre = preprocess_slice(
        arr,
        threshold=threshold,
        sticks=sticks,
        smoothing=smoothing,
        seed=seed,
        threshold_value=threshold_value,
    )
    selected = select_objects(pre.smoothed, **asdict(selection))
    lumen, loops = finish_slice(selected, contours=contours)
    return SliceResult(
        raw=arr,
        threshold=pre.threshold,
        sticks=pre.sticks,
        smoothed=pre.smoothed,
        selected=selected,
        lumen=lumen,
        loops=loops,
        threshold_value=pre.threshold_value,
    )
