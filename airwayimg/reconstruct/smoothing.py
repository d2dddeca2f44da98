"""Stage 3: gradient-flow smoothing of the stick image.

The flow is **mean-curvature flow** of the mask boundary, i.e. the L2 gradient flow of
its perimeter, computed by threshold dynamics (Merriman, Bence & Osher 1992): for each of
``n_steps`` steps of time ``dt = time_px2 / n_steps`` (pixels^2),

1. diffuse the indicator: ``u = gaussian_filter(mask, sqrt(2 dt))`` (heat flow for time
   ``dt``), then
2. re-threshold (the Gaussian is OpenCV's ``GaussianBlur`` with replicated edges):
   ``mask = u > level``.

With ``method='mbo'`` (default) the level is chosen at every step so that the **area is
preserved** (volume-preserving MBO, Ruuth & Wetton 2003): the pixels with the
``count(mask)`` largest values of ``u`` are kept. This is the area-preserving
curvature flow: bumps and dents of the stick-filter boundary (curvature ~1/stick length)
are flattened while a lumen of width w >> sqrt(time) stays open and the tissue neither
shrinks nor swells. ``method='mbo-plain'`` thresholds at 0.5: plain mean-curvature flow,
under which a disk of radius R shrinks as ``R^2 - 2 t`` and thin parts vanish; it is
offered for comparison, not as default, because it erodes the thin dim parts of the wall.
``method='none'`` returns the mask unchanged.

Each step moves the boundary by about ``dt * curvature`` pixels, and on the pixel grid a
move below ~0.5 px is rounded away (the known *pinning* of threshold dynamics). So with
the defaults ``time_px2=8``, ``n_steps=4`` (dt = 2 px^2, sigma = 2 px) only features
with a radius of curvature below ~2 dt = 4 px move: the ragged, pixel-scale edges and
spurs that the stick filter leaves, and one-pixel lines (which vanish), while smooth
boundaries (radius >~ 4 px) and a lumen 20-40 px wide stay where they are. Larger steps
(e.g. ``time_px2=80, n_steps=4``) follow the continuum flow closely (the tests check a
disk shrinking as ``R^2 - 2 t`` under 'mbo-plain').

References
----------
B. Merriman, J. K. Bence, S. J. Osher, "Diffusion generated motion by mean curvature",
UCLA CAM report 92-18 (1992).
S. J. Ruuth, B. T. R. Wetton, "A simple scheme for volume-preserving motion by mean
curvature", J. Sci. Comput. 19 (2003) 373-384. doi:10.1023/A:1025368328471
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .._validate import as_mask, check_choice, check_positive
from ..errors import ParameterError

__all__ = ["SMOOTHING_METHODS", "SmoothingParams", "smooth_mask"]

#: Choices of ``method``.
SMOOTHING_METHODS = ("mbo", "mbo-plain", "none")


def _check_args(func, method, time_px2, n_steps):
    check_choice(func, "method", method, SMOOTHING_METHODS)
    check_positive(func, "time_px2", time_px2, allow_zero=True)
    if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 1:
        raise ParameterError(f"{func}: n_steps must be an integer >= 1, got {n_steps!r}")


@dataclass(frozen=True)
class SmoothingParams:
    """Parameters of :func:`smooth_mask` (stage 3).

    Attributes
    ----------
    method : {'mbo', 'mbo-plain', 'none'}
        Area-preserving threshold dynamics (default), plain threshold dynamics at 0.5,
        or no smoothing.
    time_px2 : float
        Total flow time in pixels^2 (>= 0).
    n_steps : int
        Number of diffuse-and-threshold steps the time is split into.
    """

    method: str = "mbo"
    time_px2: float = 8.0
    n_steps: int = 4

    def __post_init__(self):
        _check_args("SmoothingParams", self.method, self.time_px2, self.n_steps)


def _keep_largest(u, count):
    """Mask of the ``count`` largest values of ``u`` (ties at the cut included).

    Only the transition band of the diffused indicator is partitioned (values near 1
    are certainly kept, values near 0 certainly dropped), which is exact and ~10x
    faster than partitioning every pixel.
    """
    if count <= 0:
        return np.zeros(u.shape, dtype=bool)
    flat = u.ravel()
    if count >= flat.size:
        return np.ones(u.shape, dtype=bool)
    top = flat > 0.999
    n_top = int(np.count_nonzero(top))
    band = flat[(flat > 1e-3) & ~top]
    k = count - n_top
    if 0 < k <= band.size:
        kth = np.partition(band, band.size - k)[band.size - k]
    else:
        kth = np.partition(flat, flat.size - count)[flat.size - count]
    return u >= kth


def smooth_mask(
    mask, *, method: str = "mbo", time_px2: float = 8.0, n_steps: int = 4
) -> np.ndarray:
    """Smooth a binary mask by mean-curvature flow (threshold dynamics).

    Parameters
    ----------
    mask : (M, N) ndarray of bool
        The stick image (any numeric array: nonzero is True).
    method : {'mbo', 'mbo-plain', 'none'}, optional
        'mbo' (default): area-preserving; each step thresholds the diffused indicator at
        the level that keeps the pixel count. 'mbo-plain': level 0.5 (perimeter flow
        that also shrinks the area). 'none': return a copy.
    time_px2 : float, optional
        Total flow time, pixels^2 (default 8). Per step ``dt = time_px2 / n_steps``,
        Gaussian sigma ``sqrt(2 dt)`` px (edge mode 'nearest').
    n_steps : int, optional
        Number of steps (default 4).

    Returns
    -------
    smoothed : (M, N) ndarray of bool
        The smoothed mask. With 'mbo' its pixel count equals the input's, up to ties
        of the diffused field at the cut (measured within 1 % in the tests).

    Raises
    ------
    ParameterError
        ``mask`` not 2-D or empty; unknown method; negative time; n_steps < 1.

    Examples
    --------
    >>> rr, cc = np.mgrid[:40, :40]
    >>> m = np.hypot(rr - 20, cc - 20) < 12; m[8:10, 20] = False   # a notch
    >>> s = smooth_mask(m)
    >>> bool(s[9, 20]), abs(int(s.sum()) - int(m.sum())) <= 2
    (True, True)
    """
    func = "smooth_mask"
    _check_args(func, method, time_px2, n_steps)
    arr = as_mask(func, "mask", mask, 2, copy=True)
    if method == "none" or float(time_px2) == 0 or not arr.any() or arr.all():
        return arr
    sigma = float(np.sqrt(2.0 * float(time_px2) / int(n_steps)))
    count = int(np.count_nonzero(arr))
    cur = arr
    for _ in range(int(n_steps)):
        # = scipy.ndimage.gaussian_filter(..., mode='nearest'), 5x faster
        u = cv2.GaussianBlur(cur.astype(np.float32), (0, 0), sigma, borderType=cv2.BORDER_REPLICATE)
        cur = _keep_largest(u, count) if method == "mbo" else u > 0.5
    return cur
