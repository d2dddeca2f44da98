"""Stage 0: flatten the background of each slice before the threshold.

Two-photon slices rarely have a flat background: it rises towards one side of the field
(uneven illumination or autofluorescence) and falls towards the corners (vignetting).
A threshold low enough for the dim cells of the wall is then inside the noise on the
bright side of an empty slice, and the stick filter turns that noise into a web of
phantom tissue. This stage estimates the large-scale background of every slice and
subtracts it, so the threshold measures height above the local background.

The estimate, per slice: the slice is cut into square blocks of ``block_um``; each
block's ``quantile`` (default the 25th percentile) is its background sample (a block
partly covered by tissue still gives its background as long as less than three quarters
of it is tissue); a polynomial surface of ``degree`` (default 2: a plane plus the
quadratic fall-off of vignetting) is fitted by least squares to the block samples,
then refitted ``iterations`` times without the blocks more than ``reject_sigma`` robust
standard deviations above it (blocks filled by tissue, the lobe in a corner), and
lifted to the median of the kept blocks (the background level). The flattened slice
is the slice minus that surface (float32; the background is then about 0 everywhere
and tissue is positive).

Measured on :mod:`airwayimg.synthetic` stacks with a background rising 30-150 % across
the field and 0-35 % vignetting (``benchmarks/bench_robustness.py``): see the README,
"Beyond the method text".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import check_choice, check_ndim, check_positive, check_range, check_spacing
from ..errors import ParameterError

__all__ = ["BACKGROUND_METHODS", "BackgroundParams", "FlattenedStack",
           "background_coefficients", "flatten_background"]

#: Choices of ``method``.
BACKGROUND_METHODS = ("polynomial", "none")


@dataclass(frozen=True)
class BackgroundParams:
    """Parameters of :func:`flatten_background` (field names equal its keywords).

    Attributes
    ----------
    method : {'polynomial', 'none'}
        Subtract a robust polynomial background surface per slice (default), or leave
        the image as it is (the method text).
    block_um : float
        Side of the blocks whose low quantile samples the background, um. Larger
        than the wall is thick (so a block is rarely all tissue) and small enough to
        sample a gradient: 24 um (30 px at 0.8 um).
    quantile : float
        Quantile of each block taken as its background sample (0.25).
    degree : int
        Degree of the polynomial surface in x and y (0: a constant, 1: a plane,
        2: default, 3 at most).
    reject_sigma : float
        Blocks more than this many robust standard deviations above the fitted surface
        are left out of the next fit (tissue).
    iterations : int
        Number of refits after the first.
    """

    method: str = "polynomial"
    block_um: float = 24.0
    quantile: float = 0.25
    degree: int = 2
    reject_sigma: float = 2.5
    iterations: int = 5

    def __post_init__(self):
        _check("BackgroundParams", self.method, self.block_um, self.quantile, self.degree,
               self.reject_sigma, self.iterations)


def _check(func, method, block_um, quantile, degree, reject_sigma, iterations):
    check_choice(func, "method", method, BACKGROUND_METHODS)
    check_positive(func, "block_um", block_um)
    check_range(func, "quantile", quantile, 0.0, 1.0)
    check_positive(func, "reject_sigma", reject_sigma)
    for name, v, lo, hi in (("degree", degree, 0, 3), ("iterations", iterations, 0, 100)):
        if isinstance(v, bool) or int(v) != v or not lo <= v <= hi:
            raise ParameterError(f"{func}: {name} must be an integer in [{lo}, {hi}], got {v!r}")


def _terms(u, v, degree):
    """Monomials u^i v^j, i + j <= degree, of broadcastable u, v (list of arrays)."""
    return [u**i * v ** (d - i) for d in range(degree + 1) for i in range(d, -1, -1)]


def _normalised(shape):
    """Normalised pixel coordinates u (columns) and v (rows), in [-1, 1]."""
    ny, nx = shape
    u_px = (np.arange(nx) - 0.5 * (nx - 1)) / max(0.5 * (nx - 1), 1.0)
    v_px = (np.arange(ny) - 0.5 * (ny - 1)) / max(0.5 * (ny - 1), 1.0)
    return u_px, v_px


def _block_samples(plane, block_px, quantile):
    """Block quantiles and block-centre pixel coordinates (row, col) of one slice."""
    ny, nx = plane.shape
    by, bx = max(ny // block_px, 1), max(nx // block_px, 1)
    hy, hx = ny // by, nx // bx
    oy, ox = (ny - by * hy) // 2, (nx - bx * hx) // 2
    crop = plane[oy : oy + by * hy, ox : ox + bx * hx].astype(np.float32, copy=False)
    blocks = crop.reshape(by, hy, bx, hx).transpose(0, 2, 1, 3).reshape(by, bx, hy * hx)
    q, med = (a.ravel() for a in np.quantile(blocks, [quantile, 0.5], axis=-1))
    rows = oy + (np.arange(by) + 0.5) * hy - 0.5
    cols = ox + (np.arange(bx) + 0.5) * hx - 0.5
    rr, cc = np.meshgrid(rows, cols, indexing="ij")
    return q, med, rr.ravel(), cc.ravel()


def _fit_slice(plane, block_px, quantile, degree, reject_sigma, iterations):
    ny, nx = plane.shape
    q, med, rr, cc = _block_samples(plane, block_px, quantile)
    u = (cc - 0.5 * (nx - 1)) / max(0.5 * (nx - 1), 1.0)
    v = (rr - 0.5 * (ny - 1)) / max(0.5 * (ny - 1), 1.0)
    design = np.column_stack(_terms(u, v, degree))
    k = design.shape[1]
    # start from the darker blocks: where tissue covers much of the slice, a first fit
    # to every block would run through it (the robust spread breaks down past 50 %)
    use = q <= np.percentile(q, 40)
    coef = np.zeros(k)
    coef[0] = float(np.median(q))
    for it in range(int(iterations) + 1):
        if use.sum() < k:
            break
        coef, *_ = np.linalg.lstsq(design[use], q[use], rcond=None)
        if it == int(iterations):
            break
        res = q - design @ coef
        sigma = 1.4826 * float(np.median(np.abs(res[use] - np.median(res[use]))))
        sigma = max(sigma, 1e-6 * max(float(np.abs(q).max()), 1.0))
        new = res <= reject_sigma * sigma
        if np.array_equal(new, use):
            break
        use = new
    # the surface follows the blocks' low quantile; lift it to their median (the
    # background level itself, noise included) over the blocks it was fitted to
    coef = np.array(coef, float)
    coef[0] += float(np.median((med - design @ coef)[use]))
    return coef


def background_coefficients(stack, *, voxel_size_um, block_um=24.0, quantile=0.25, degree=2,
                            reject_sigma=2.5, iterations=5) -> np.ndarray:
    """Coefficients of the background surface of every slice.

    Parameters
    ----------
    stack : (Z, Y, X) or (Y, X) ndarray
        Grey-scale stack or slice.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um (a slice needs it too: the block size is in um).
    block_um, quantile, degree, reject_sigma, iterations
        As :class:`BackgroundParams`.

    Returns
    -------
    (Z, K) ndarray of float
        Per slice, the coefficients of the monomials ``u^i v^j`` (``i + j <= degree``,
        ordered by total degree, then by descending power of u) in the normalised
        coordinates ``u = (col - (X-1)/2) / ((X-1)/2)``, ``v`` likewise for rows; the
        first coefficient is the background at the field centre. (1, K) for a slice.
    """
    func = "background_coefficients"
    arr = check_ndim(func, "stack", stack, (2, 3))
    _dz, dy, dx = check_spacing(func, "voxel_size_um", voxel_size_um)
    _check(func, "polynomial", block_um, quantile, degree, reject_sigma, iterations)
    planes = arr[None] if arr.ndim == 2 else arr
    block_px = max(int(round(float(block_um) / np.sqrt(dy * dx))), 2)
    return np.array([
        _fit_slice(p, block_px, float(quantile), int(degree), float(reject_sigma), iterations)
        for p in planes
    ])


def flatten_background(stack, *, voxel_size_um, method="polynomial", block_um=24.0,
                       quantile=0.25, degree=2, reject_sigma=2.5, iterations=5,
                       coefficients=None) -> np.ndarray:
    """The stack minus its background surface, slice by slice (float32).

    Parameters
    ----------
    stack : (Z, Y, X) or (Y, X) ndarray
        Grey-scale stack or slice (uint8, uint16 or float).
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    method, block_um, quantile, degree, reject_sigma, iterations
        As :class:`BackgroundParams`; ``method='none'`` returns the image as float32.
    coefficients : (Z, K) ndarray, optional
        Precomputed :func:`background_coefficients` (otherwise computed here).

    Returns
    -------
    ndarray of float32, same shape
        ``image - background``: about 0 on background, tissue positive. For integer
        input the surface is rounded to whole numbers, so the result keeps the input's
        intensity steps.

    Examples
    --------
    A slice whose background rises from 10 to 40 across the field, with a bright bar:

    >>> img = np.tile(np.linspace(10, 40, 64), (64, 1)).astype(np.float32)
    >>> img[28:36, 8:56] += 100
    >>> flat = flatten_background(img, voxel_size_um=(1, 1, 1), block_um=8)
    >>> bool(abs(np.median(flat[:20])) < 0.5), bool(abs(np.median(flat[30]) - 100) < 2)
    (True, True)
    """
    func = "flatten_background"
    arr = check_ndim(func, "stack", stack, (2, 3))
    _check(func, method, block_um, quantile, degree, reject_sigma, iterations)
    out = arr.astype(np.float32)
    if method == "none":
        return out
    if coefficients is None:
        coefficients = background_coefficients(
            arr, voxel_size_um=voxel_size_um, block_um=block_um, quantile=quantile,
            degree=degree, reject_sigma=reject_sigma, iterations=iterations)
    coefficients = np.atleast_2d(np.asarray(coefficients, float))
    planes = out[None] if out.ndim == 2 else out
    if len(coefficients) != len(planes):
        raise ParameterError(
            f"{func}: {len(coefficients)} sets of coefficients for {len(planes)} slices")
    u, v = _normalised(planes.shape[1:])
    terms = [t.astype(np.float32) for t in np.broadcast_arrays(*_terms(u[None, :], v[:, None],
                                                                       int(degree)))]
    integer = np.issubdtype(arr.dtype, np.integer)
    for z, plane in enumerate(planes):
        surface = np.zeros(plane.shape, np.float32)
        for c, t in zip(coefficients[z], terms, strict=True):
            surface += np.float32(c) * t
        if integer:
            # keep the input's intensity steps (whole numbers): the threshold methods
            # iterate to half the smallest step, so a float residue would slow them
            np.rint(surface, out=surface)
        plane -= surface
    return out


class FlattenedStack:
    """A stack minus its background surfaces, computed slice by slice as it is read.

    Behaves as a read-only (Z, Y, X) array for the slice-by-slice stages
    (:func:`~.stream.iter_slices`, ``stack[z]``, ``stack[a:b]``) without a copy of the
    stack: each slice's background (:func:`background_coefficients`) is fitted the first
    time the slice is read and kept (a few numbers per slice). An integer stack gives
    int32 slices (the surface is rounded to whole numbers, so the thresholds can come
    from integer histograms as for the raw stack), a float stack float32 slices.

    Parameters
    ----------
    stack : (Z, Y, X) array-like
        The raw stack (an ndarray, a memory-mapped TIFF, a lazy array).
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    block_um, quantile, degree, reject_sigma, iterations
        As :class:`BackgroundParams`.

    Examples
    --------
    >>> img = np.tile(np.linspace(10, 40, 64), (3, 64, 1)).astype(np.uint8)
    >>> img[:, 28:36, 8:56] += 100
    >>> flat = FlattenedStack(img, voxel_size_um=(1, 1, 1), block_um=8)
    >>> flat.dtype, flat.shape, int(np.median(flat[1][:20])), int(flat[0:2].shape[0])
    (dtype('int32'), (3, 64, 64), 0, 2)
    """

    ndim = 3

    def __init__(self, stack, *, voxel_size_um, block_um=24.0, quantile=0.25, degree=2,
                 reject_sigma=2.5, iterations=5):
        _check("FlattenedStack", "polynomial", block_um, quantile, degree, reject_sigma,
               iterations)
        _dz, dy, dx = check_spacing("FlattenedStack", "voxel_size_um", voxel_size_um)
        self.stack = stack
        self.shape = tuple(int(v) for v in stack.shape)
        self.integer = np.issubdtype(np.dtype(stack.dtype), np.integer)
        self.dtype = np.dtype(np.int32 if self.integer else np.float32)
        self.chunks = getattr(stack, "chunks", None)
        self._fit = (max(int(round(float(block_um) / np.sqrt(dy * dx))), 2), float(quantile),
                     int(degree), float(reject_sigma), int(iterations))
        self._coefficients: dict[int, np.ndarray] = {}
        u, v = _normalised(self.shape[1:])
        self._terms = [t.astype(np.float32) for t in np.broadcast_arrays(
            *_terms(u[None, :], v[:, None], int(degree)))]

    def __len__(self) -> int:
        return self.shape[0]

    def coefficients(self, z: int) -> np.ndarray:
        """The background coefficients of slice ``z`` (fitted when first needed)."""
        z = int(z)
        if z not in self._coefficients:
            self._flat(z, np.asarray(self.stack[z]))
        return self._coefficients[z]

    def all_coefficients(self) -> np.ndarray:
        """(Z, K) coefficients of every slice (each fitted once)."""
        return np.array([self.coefficients(z) for z in range(self.shape[0])])

    def _flat(self, z, plane):
        coef = self._coefficients.get(z)
        if coef is None:
            coef = _fit_slice(plane, *self._fit)
            self._coefficients[z] = coef
        surface = np.zeros(plane.shape, np.float32)
        for c, t in zip(coef, self._terms, strict=True):
            surface += np.float32(c) * t
        if self.integer:
            return plane.astype(np.int32) - np.rint(surface).astype(np.int32)
        return plane.astype(np.float32) - surface

    def __getitem__(self, key):
        n = self.shape[0]
        rest = ()
        if isinstance(key, tuple):
            key, rest = key[0], key[1:]
        if isinstance(key, (int, np.integer)):
            z = int(key) + (n if key < 0 else 0)
            if not 0 <= z < n:
                raise IndexError(f"slice {key} is outside 0..{n - 1}")
            out = self._flat(z, np.asarray(self.stack[z]))
            return out[rest] if rest else out
        if isinstance(key, slice):
            zs = range(*key.indices(n))
            crop = tuple(rest) if rest else (slice(None),)
            # one full plane at a time (its background is fitted on the whole slice), cut
            # to the requested region at once: a box of a wide field never holds the
            # field's flattened planes
            planes = [self._flat(z, np.asarray(self.stack[z]))[crop].copy() for z in zs]
            if planes:
                return np.stack(planes)
            return np.zeros((0, *self.shape[1:]), self.dtype)[(slice(None), *crop)]
        raise TypeError(f"FlattenedStack: cannot index with {key!r}")

    def __array__(self, dtype=None, copy=None):
        out = self[0:self.shape[0]]
        return out if dtype is None else out.astype(dtype)
