"""Drift between the frames of a time series: where the tissue moved, in um.

The drift of frame t is where the tissue point that was frame 0's *landmark* (the
arc-length centroid of frame 0's axis) is in frame t, minus where it was in frame 0. A
growing tube moves its cells apart (a tube lengthening 1 % per frame moves cells 100 um
from the point it grows about by 1 um more than that point), so "where the tissue
went" needs a point of the tissue; the landmark is that point. Two measurements,
combined by :func:`frame_drift`:

- **Cells (consecutive frames, :class:`CellTracker`).** Each frame gives a
  *registration volume* (:func:`registration_volume`): the image band-passed (minus a
  3 um gaussian blur, then a blur of 1 um and at least one voxel) and weighted by its
  tissue mask, softly eroded, so what it holds is the texture of the cells inside the
  wall, not the wall's outline. Each frame is registered against the one before it tile
  by tile (:func:`local_displacements`: gaussian windows of 20 um on the previous
  frame's axis stations, 40 um apart, cross-correlated with the next frame at sub-voxel
  precision, :func:`register_translation`); a linear field fitted to the tiles
  (:func:`fit_field`) gives the step of the landmark, and the steps are summed. The
  outline is left out on purpose: as the tube widens its walls move outwards on every
  side, and a straight tube that leaves the field looks the same wherever it slid
  along its axis; its cells do not. A rigid registration of the whole field would
  report the displacement of wherever its cells are on average, which for a tube
  drifting along its axis out of the field is not the landmark.
- **Centre line (each frame against frame 0).** Where the axis of both frames ends at
  closed bud tips inside the stack, the drift is the displacement of the axis'
  centroid (arc-length weighted), which growth about the middle leaves in place;
  otherwise the axis fixes the drift across the tube (the mean perpendicular offset of
  the stations to frame 0's axis, iterated as in ICP) and the cells fix it along the
  tube, where the axis cannot.

Measured on synthetic series (growth about the landmark, cells fixed to the tissue):
see ``benchmarks/bench_timelapse.py`` and the README.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from .._geometry import arc_length, polyline_projection

__all__ = [
    "REGISTRATION",
    "CellTracker",
    "CroppedVolume",
    "axis_centroid_um",
    "axis_end_types",
    "register_translation",
    "registration_bin",
    "registration_volume",
    "frame_drift",
    "local_displacements",
    "fit_field",
    "LinearField",
]

#: How the drift is measured (recorded in ``series.json``).
REGISTRATION = {
    "volume": "image minus its 3 um gaussian blur, times the tissue mask "
    "blurred 1.5 um and thresholded at half (soft erosion), blurred 1 um (at least 1 "
    "voxel), binned in x and y to ~1.6 um",
    "cells": "consecutive frames, tile by tile: gaussian windows (sigma 20 um) on the "
    "previous frame's axis stations 40 um apart, 4-10 um from the field's faces faded out, "
    "cross-correlated with the next frame (no spectral whitening, the peak refined to "
    "1/20 voxel by the upsampled DFT and a parabola); a linear field fitted to the tiles "
    "(least squares, one pass of outlier removal) gives the step of the landmark (frame "
    "0's axis centroid); the steps summed from frame 0",
    "axis": "each frame against frame 0: closed tubes (both axis ends at bud tips inside "
    "the stack in both frames): displacement of the arc-length centroid of the axis; "
    "otherwise the mean perpendicular offset of the axis stations to frame 0's axis "
    "(ICP, 5 iterations) across the tube, the cells along it",
}

_HIGHPASS_UM = 3.0
_LOWPASS_UM = 1.0
_ERODE_UM = 1.5
_LOWPASS_MIN_VOXELS = 1.0
_FACE_GAP_UM = 4.0
_FACE_RAMP_UM = 6.0
_UPSAMPLE = 20
_BAND_CYCLES = 0.35  # per voxel: what the low-pass of at least one voxel leaves
_PAD = 6  # voxels of zeros around the content: more than a frame's drift


def registration_bin(voxel_size_um) -> int:
    """In-plane binning of the registration volume: pixels of about 1.6 um."""
    pixel = float(np.sqrt(float(voxel_size_um[1]) * float(voxel_size_um[2])))
    return max(1, int(round(1.6 / pixel)))


class CroppedVolume:
    """A registration volume kept only where it holds content: ``data`` at ``offset``.

    ``data`` is the box of the full (Z, Y', X') volume starting at voxel ``offset``
    (z, y, x); everything outside it is zero. Small to send from a worker process.
    """

    def __init__(self, data, offset, full_shape=None):
        self.data = np.asarray(data, dtype=np.float32)
        self.offset = tuple(int(v) for v in offset)
        self.full_shape = None if full_shape is None else tuple(int(v) for v in full_shape)

    @property
    def shape(self) -> tuple:
        return self.data.shape

    def __array__(self, dtype=None, copy=None):  # the box alone (for inspection)
        return self.data if dtype is None else self.data.astype(dtype)


def registration_volume(image, tissue, *, voxel_size_um) -> CroppedVolume:
    """The volume a frame is registered by: the cells' texture inside its tissue.

    Parameters
    ----------
    image : (Z, Y, X) ndarray
        The frame's grey values.
    tissue : (Z, Y, X) ndarray of bool
        Its tissue (wall) mask.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)``, um.

    Returns
    -------
    CroppedVolume
        Binned by ``b = registration_bin(voxel_size_um)`` in y and x (see the module
        notes for the filters), cropped to the box of its non-zero voxels.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> img = rng.random((8, 64, 64)).astype(np.float32)
    >>> tissue = np.zeros(img.shape, bool); tissue[2:6, 20:40, 24:44] = True
    >>> v = registration_volume(img, tissue, voxel_size_um=(2, 0.8, 0.8))
    >>> v.shape < (8, 32, 32), v.offset > (0, 0, 0)
    (True, True)
    """
    b = registration_bin(voxel_size_um)
    img = np.asarray(image)
    nz, ny, nx = img.shape
    spacing = np.array([voxel_size_um[0], voxel_size_um[1] * b, voxel_size_um[2] * b], float)

    def binned(v):  # block means, slice by slice: no full-size float copy of the frame
        out = np.empty((nz, ny // b, nx // b), np.float32)
        for k in range(nz):
            block = v[k, : ny // b * b, : nx // b * b].reshape(ny // b, b, nx // b, b)
            out[k] = block.mean(axis=(1, 3), dtype=np.float32)
        return out

    weight = binned(np.asarray(tissue)) > 0.5
    weight_shape = weight.shape
    if not weight.any():
        return CroppedVolume(np.zeros((0, 0, 0), np.float32), (0, 0, 0))
    # work in the box of the tissue (plus the filters' reach), then crop to the content
    reach = np.ceil(4.0 * max(_HIGHPASS_UM, _ERODE_UM, _LOWPASS_UM) / spacing).astype(int)
    lo = [max(int(np.flatnonzero(weight.any(axis=tuple(k for k in range(3) if k != a)))[0])
              - reach[a], 0) for a in range(3)]
    hi = [min(int(np.flatnonzero(weight.any(axis=tuple(k for k in range(3) if k != a)))[-1])
              + reach[a] + 1, weight.shape[a]) for a in range(3)]
    box = tuple(slice(a, z) for a, z in zip(lo, hi, strict=True))
    grey = binned(img)[box]
    weight = ndimage.gaussian_filter(weight[box].astype(np.float32), _ERODE_UM / spacing)
    np.clip(2.0 * weight - 1.0, 0.0, 1.0, out=weight)
    grey -= ndimage.gaussian_filter(grey, _HIGHPASS_UM / spacing)
    grey *= weight
    out = ndimage.gaussian_filter(grey, np.maximum(_LOWPASS_UM / spacing, _LOWPASS_MIN_VOXELS))
    inside = weight > 0
    scale = float(np.std(out[inside])) if inside.any() else 0.0
    if scale > 0:
        out /= scale
    nonzero = np.abs(out) > 1e-4 * float(np.abs(out).max())  # the blurs' far tails: nothing
    if not nonzero.any():
        return CroppedVolume(np.zeros((0, 0, 0), np.float32), (0, 0, 0))
    lo2 = [int(np.flatnonzero(nonzero.any(axis=tuple(k for k in range(3) if k != a)))[0])
           for a in range(3)]
    hi2 = [int(np.flatnonzero(nonzero.any(axis=tuple(k for k in range(3) if k != a)))[-1]) + 1
           for a in range(3)]
    crop = tuple(slice(a, z) for a, z in zip(lo2, hi2, strict=True))
    return CroppedVolume(out[crop].copy(), [a + c for a, c in zip(lo, lo2, strict=True)],
                         full_shape=weight_shape)


def _as_cropped(v) -> CroppedVolume:
    return v if isinstance(v, CroppedVolume) else CroppedVolume(v, (0, 0, 0))


def register_translation(reference, moving, *, spacing_um, max_frequency=None,
                         pad_voxels=_PAD) -> np.ndarray:
    """How far the content moved from ``reference`` to ``moving``, (x, y, z) um.

    Cross-correlation of the two volumes on the union of their boxes (plus 6 voxels of
    zeros), the integer peak refined to 1/20 voxel by evaluating the correlation's
    Fourier series on a fine grid around it (the upsampled-DFT method of Guizar-Sicairos
    et al., Opt. Lett. 33, 156 (2008), that ``skimage.registration.phase_cross_correlation``
    also uses). Real-input transforms in single precision (the half spectrum, with its
    Hermitian weights in the refinement), so it needs about two half-spectra and one box.

    Parameters
    ----------
    reference, moving : ndarray or CroppedVolume
        Registration volumes on the same voxel grid (arrays of one shape, or the
        cropped volumes of :func:`registration_volume`).
    spacing_um : tuple of 3 float
        Voxel size of the volumes ``(dz, dy, dx)``, um.
    max_frequency : float, optional
        The volumes hold no power above this frequency (cycles per voxel, every axis):
        the refinement leaves the higher terms out (0.35 for volumes blurred by a voxel or
        more keeps 1/3 of the terms and what they hold but 1 %).
    pad_voxels : int
        Zeros added around the content on every side: shifts up to about this many voxels
        are found (the correlation is circular).

    Returns
    -------
    (3,) ndarray
        Position in ``moving`` minus position in ``reference``, x, y, z in um.

    Examples
    --------
    >>> rng = np.random.default_rng(1)
    >>> a = np.zeros((16, 32, 32), np.float32)
    >>> a[4:12, 8:24, 8:24] = rng.random((8, 16, 16))
    >>> b = np.roll(a, 3, axis=2)
    >>> np.round(register_translation(a, b, spacing_um=(2, 1, 1)), 2).tolist()
    [3.0, 0.0, 0.0]
    """
    from scipy import fft

    ref, mov = _as_cropped(reference), _as_cropped(moving)
    if ref.data.size == 0 or mov.data.size == 0:
        return np.zeros(3)
    lo = [min(a, b) - pad_voxels for a, b in zip(ref.offset, mov.offset, strict=True)]
    hi = [max(a + n, b + m) + pad_voxels for a, n, b, m in
          zip(ref.offset, ref.shape, mov.offset, mov.shape, strict=True)]
    # padded up to sizes the FFT is fast at (the zeros only widen the margin)
    shape = tuple(fft.next_fast_len(h - low, real=True) for h, low in zip(hi, lo, strict=True))

    def spectrum(v):
        box = np.zeros(shape, np.float32)
        at = tuple(slice(o - low, o - low + n) for o, low, n in
                   zip(v.offset, lo, v.shape, strict=True))
        box[at] = v.data
        return fft.rfftn(box, workers=1)

    cross = spectrum(ref)
    cross *= np.conj(spectrum(mov))
    corr = fft.irfftn(cross, s=shape, workers=1)
    peak = np.array(np.unravel_index(int(np.argmax(corr)), shape), float)
    del corr
    n = np.array(shape, float)
    shift = np.where(peak > n // 2, peak - n, peak)
    # the correlation near the peak, on a grid 1/_UPSAMPLE voxel apart: the inverse DFT
    # evaluated there; along the last axis the half spectrum counts twice (Hermitian)
    # except at 0 and Nyquist
    size = int(np.ceil(1.5 * _UPSAMPLE))
    grid = (np.arange(size) - size // 2) / _UPSAMPLE
    freqs = [fft.fftfreq(shape[0]), fft.fftfreq(shape[1]), fft.rfftfreq(shape[2])]
    if max_frequency is not None:  # content without power above it: drop those terms
        keep = [np.flatnonzero(np.abs(f) <= max_frequency) for f in freqs]
        cross = cross[np.ix_(*keep)]
        freqs = [f[k] for f, k in zip(freqs, keep, strict=True)]
    fine = cross
    for ax in range(3):
        freq, weight = freqs[ax], None
        if ax == 2:
            weight = np.where((freq == 0) | (freq == 0.5), 1.0, 2.0)
        kernel = np.exp(2j * np.pi * np.outer(freq, shift[ax] + grid))
        if weight is not None:
            kernel *= weight[:, None]
        fine = np.moveaxis(np.tensordot(fine, kernel.astype(np.complex64), axes=([ax], [0])),
                           -1, ax)
    fine = fine.real
    best = np.unravel_index(int(np.argmax(fine)), fine.shape)
    shift = shift + grid[list(best)]
    for ax in range(3):  # a parabola through the best grid point and its neighbours
        k = best[ax]
        if 0 < k < size - 1:
            at = list(best)
            lo_v, mid_v = fine[tuple(at[:ax] + [k - 1] + at[ax + 1:])], fine[tuple(at)]
            hi_v = fine[tuple(at[:ax] + [k + 1] + at[ax + 1:])]
            curv = lo_v - 2.0 * mid_v + hi_v
            if curv < 0:
                shift[ax] += float(np.clip(0.5 * (lo_v - hi_v) / curv, -0.5, 0.5)) / _UPSAMPLE
    # content that moved by +d correlates best at a lag of -d
    dz, dy, dx = -shift * np.asarray(spacing_um, float)
    return np.array([dx, dy, dz]) + 0.0  # + 0.0: no negative zeros


#: Tiles of the local registration: gaussian windows of this sigma, um, centred on axis
#: stations at least ``_TILE_STEP_UM`` apart.
_TILE_SIGMA_UM = 20.0
_TILE_STEP_UM = 40.0
_TILE_REACH = 2.0  # the tile's box reaches this many sigmas from its centre


def _volume_coordinates(voxel_size_um):
    """(origin, spacing) of a registration volume's voxel grid, (z, y, x) um.

    Voxel ``(k, j, i)`` of the binned grid is the mean of pixels ``b j .. b j + b - 1``
    (and likewise in x), so its centre is ``origin + (k, j, i) * spacing``.
    """
    b = registration_bin(voxel_size_um)
    dz, dy, dx = (float(v) for v in voxel_size_um)
    return np.array([0.0, 0.5 * (b - 1) * dy, 0.5 * (b - 1) * dx]), np.array([dz, dy * b, dx * b])


def _box_of(v: CroppedVolume, lo, hi) -> np.ndarray:
    """The voxels ``lo .. hi - 1`` (z, y, x) of the full volume ``v`` crops, as an array."""
    out = np.zeros(tuple(int(h - low) for h, low in zip(hi, lo, strict=True)), np.float32)
    src, dst = [], []
    for a in range(3):
        s0 = max(int(lo[a]), v.offset[a])
        s1 = min(int(hi[a]), v.offset[a] + v.shape[a])
        if s1 <= s0:
            return out
        src.append(slice(s0 - v.offset[a], s1 - v.offset[a]))
        dst.append(slice(s0 - int(lo[a]), s1 - int(lo[a])))
    out[tuple(dst)] = v.data[tuple(src)]
    return out


def _tile_centres(stations_um, step_um) -> np.ndarray:
    """Axis stations at least ``step_um`` apart (greedy, in order; any tree of branches)."""
    chosen = []
    for p in np.asarray(stations_um, float):
        if not chosen or np.min(np.linalg.norm(np.asarray(chosen) - p, axis=1)) >= step_um:
            chosen.append(p)
    return np.asarray(chosen, float).reshape(-1, 3)


def _gaussian_window(lo, shape, origin, spacing, centre_zyx, sigma_um) -> np.ndarray:
    """A separable gaussian of ``sigma_um`` centred at ``centre_zyx`` (um) on a voxel box."""
    w = np.ones(shape, np.float32)
    for k in range(3):
        g = origin[k] + (lo[k] + np.arange(shape[k])) * spacing[k]
        prof = np.exp(-0.5 * ((g - centre_zyx[k]) / sigma_um) ** 2).astype(np.float32)
        w *= prof.reshape([-1 if j == k else 1 for j in range(3)])
    return w


def _face_ramp(lo, shape, full_shape, spacing) -> np.ndarray:
    """0 within ``_FACE_GAP_UM`` of the field's faces, rising to 1 over ``_FACE_RAMP_UM``."""
    w = np.ones(shape, np.float32)
    for k in range(3):
        at = (lo[k] + np.arange(shape[k])) * spacing[k]
        gap = np.minimum(at, (full_shape[k] - 1) * spacing[k] - at) - _FACE_GAP_UM
        prof = np.sin(0.5 * np.pi * np.clip(gap / _FACE_RAMP_UM, 0.0, 1.0)) ** 2
        w *= prof.astype(np.float32).reshape([-1 if j == k else 1 for j in range(3)])
    return w


def local_displacements(reference, moving, *, voxel_size_um, stations_um, predicted=None,
                        sigma_um=None, step_um=None) -> tuple:
    """How far the cells moved from ``reference`` to ``moving``, tile by tile.

    Each tile is a gaussian window (``sigma_um``) centred on an axis station ``c`` of the
    reference frame (stations at least ``step_um`` apart): it weights the reference
    around ``c`` and the moving frame around ``c + u``, ``u`` the tile's displacement,
    and the two are registered by :func:`register_translation`. A window left in place
    would pull the estimate towards no motion (by about 1 % of the motion for a 20 um
    window), so ``u`` starts from ``predicted`` and the tile is registered again with
    the window moved when the first estimate is more than 0.25 um from it. A tile's
    displacement is that of its cells at the centroid of the windowed reference's
    energy (where its texture is).

    Parameters
    ----------
    reference, moving : CroppedVolume
        :func:`registration_volume` of two frames of one series.
    voxel_size_um : tuple of 3 float
        The frames' voxel size ``(dz, dy, dx)``, um.
    stations_um : (K, 3) array_like
        The reference frame's axis stations (x, y, z), um.
    predicted : callable, optional
        Maps (N, 3) positions to the expected (N, 3) displacements (x, y, z, um), e.g.
        the previous step's :class:`LinearField`; default no motion.
    sigma_um, step_um : float, optional
        Window size and spacing of the tiles, um (default 20 and 40).

    Returns
    -------
    centres : (N, 3) ndarray
        Where each tile's displacement applies, reference frame (x, y, z), um.
    displacements : (N, 3) ndarray
        Position in ``moving`` minus position in ``reference`` (x, y, z), um.

    Examples
    --------
    A slab of cells (filling the stack in z) moved by (2, -1, 0.5) um:

    >>> rng = np.random.default_rng(2)
    >>> img = ndimage.gaussian_filter(rng.random((30, 120, 120)), 1.5).astype(np.float32)
    >>> tissue = np.zeros(img.shape, bool); tissue[:, 40:80, 10:110] = True
    >>> moved = ndimage.shift(img, (0.25, -1, 2), order=3)
    >>> ref = registration_volume(img, tissue, voxel_size_um=(2, 1, 1))
    >>> mov = registration_volume(moved, np.roll(tissue, (-1, 2), axis=(1, 2)),
    ...                           voxel_size_um=(2, 1, 1))
    >>> axis = np.column_stack([np.arange(10.0, 110, 5), np.full(20, 60.0), np.full(20, 30.0)])
    >>> c, u = local_displacements(ref, mov, voxel_size_um=(2, 1, 1), stations_um=axis)
    >>> len(c), bool(np.abs(u - [2, -1, 0.5]).max() < 0.25)
    (3, True)
    """
    sigma_um = _TILE_SIGMA_UM if sigma_um is None else float(sigma_um)
    step_um = _TILE_STEP_UM if step_um is None else float(step_um)
    ref, mov = _as_cropped(reference), _as_cropped(moving)
    origin, spacing = _volume_coordinates(voxel_size_um)
    if ref.data.size == 0 or mov.data.size == 0:
        return np.zeros((0, 3)), np.zeros((0, 3))
    stations = _tile_centres(stations_um, step_um)
    guess = (np.zeros_like(stations) if predicted is None
             else np.asarray(predicted(stations), float).reshape(-1, 3))
    reach = _TILE_REACH * sigma_um
    slack_um = 10.0 if predicted is None else 4.0
    centres, moves, energy = [], [], []
    for c_xyz, g_xyz in zip(stations, guess, strict=True):
        c = np.asarray(c_xyz, float)[::-1]  # z, y, x
        lo = np.floor((c - reach - origin) / spacing).astype(int)
        hi = np.ceil((c + reach - origin) / spacing).astype(int) + 1
        a = _box_of(ref, lo, hi)
        if not a.any():
            continue
        a *= _gaussian_window(lo, a.shape, origin, spacing, c, sigma_um)
        if ref.full_shape is not None:
            a *= _face_ramp(lo, a.shape, ref.full_shape, spacing)
        e = a * a
        total = float(e.sum())
        if total <= 0:
            continue
        where = [float((e.sum(axis=tuple(j for j in range(3) if j != k))
                        * (origin[k] + (lo[k] + np.arange(a.shape[k])) * spacing[k])).sum())
                 / total for k in range(3)]
        # the moving frame, not windowed, on the box the reference's content can reach:
        # the prediction plus 4 um (10 um without one); the reference's zeros around its
        # window leave the circular correlation unwrapped that far
        extra = np.ceil((np.abs(np.asarray(g_xyz, float)[::-1]) + slack_um) / spacing).astype(int)
        b = _box_of(mov, lo - extra, hi + extra)
        if not b.any():
            continue
        big = np.zeros(b.shape, np.float32)
        big[tuple(slice(e_, e_ + n) for e_, n in zip(extra, a.shape, strict=True))] = a
        centres.append(where[::-1])
        moves.append(register_translation(big, b, spacing_um=tuple(spacing),
                                          max_frequency=_BAND_CYCLES, pad_voxels=0))
        energy.append(total)
    if not centres:
        return np.zeros((0, 3)), np.zeros((0, 3))
    centres, moves, energy = np.array(centres), np.array(moves), np.array(energy)
    keep = energy >= 0.05 * np.median(energy)  # a window that barely touches the tissue
    return centres[keep], moves[keep] + 0.0


class LinearField:
    """A displacement field ``u(x) = u0 + G (x - x0)`` (x, y, z, um): see :func:`fit_field`.

    Attributes
    ----------
    origin_um, at_origin_um : (3,) ndarray
        ``x0`` and ``u0``.
    gradient : (3, 3) ndarray
        ``G`` (du_i / dx_j; zero along directions the tiles did not spread over).
    n_tiles, n_used : int
        Tiles measured and tiles the fit kept.
    """

    def __init__(self, origin_um, at_origin_um, gradient, n_tiles, n_used):
        self.origin_um = np.asarray(origin_um, float)
        self.at_origin_um = np.asarray(at_origin_um, float)
        self.gradient = np.asarray(gradient, float)
        self.n_tiles, self.n_used = int(n_tiles), int(n_used)

    def summary(self) -> dict:
        """What ``series.json`` records of the field (JSON-able)."""
        return {"n_tiles": self.n_tiles, "n_used": self.n_used,
                "gradient": [[float(v) for v in row] for row in self.gradient]}

    def __call__(self, points_um) -> np.ndarray:
        p = np.asarray(points_um, float)
        return self.at_origin_um + (p - self.origin_um) @ self.gradient.T + 0.0


def fit_field(centres_um, displacements_um, *, origin_um, spread_um=_TILE_SIGMA_UM / 2,
              outlier_um=0.3):
    """A linear displacement field fitted to tiles, by least squares.

    Growth makes the cells' displacement vary along the tissue (a tube lengthening by 1 %
    moves cells 100 um from the point it grows about by 1 um more than that point), so
    a rigid registration of the whole field reports the displacement of wherever its
    texture is on average; the field gives it at any point, e.g. a tissue landmark.
    The gradient is fitted only along directions the tile centres spread over by more
    than ``spread_um`` (RMS), with at least two more tiles than unknowns; tiles whose
    residual is above ``outlier_um`` and above 3 robust standard deviations are left
    out of a second fit.

    Parameters
    ----------
    centres_um, displacements_um : (N, 3) array_like
        From :func:`local_displacements`.
    origin_um : (3,) array_like
        The point the field is expressed about (its value there is the least-squares
        intercept).
    spread_um, outlier_um : float

    Returns
    -------
    LinearField or None
        None when there are no tiles.

    Examples
    --------
    Cells along x moving by 2 um in y plus a 1 % stretch about x = 50:

    >>> c = np.column_stack([np.arange(0.0, 101, 20), np.zeros(6), np.zeros(6)])
    >>> u = np.column_stack([0.01 * (c[:, 0] - 50), np.full(6, 2.0), np.zeros(6)])
    >>> f = fit_field(c, u, origin_um=[50, 0, 0])
    >>> np.round(f([[50, 0, 0], [150, 0, 0]]), 6).tolist()
    [[0.0, 2.0, 0.0], [1.0, 2.0, 0.0]]
    """
    c = np.asarray(centres_um, float).reshape(-1, 3)
    u = np.asarray(displacements_um, float).reshape(-1, 3)
    if len(c) == 0:
        return None
    p = np.asarray(origin_um, float)

    def fit(keep):
        cc, uu = c[keep], u[keep]
        cov = np.cov((cc - cc.mean(axis=0)).T, bias=True) if len(cc) > 1 else np.zeros((3, 3))
        w, v = np.linalg.eigh(cov)
        dirs = v[:, np.sqrt(np.clip(w, 0, None)) > spread_um][:, ::-1]
        dirs = dirs[:, : max(0, len(cc) - 2)]
        design = np.column_stack([np.ones(len(cc)), (cc - p) @ dirs])
        coef, *_ = np.linalg.lstsq(design, uu, rcond=None)
        grad = (dirs @ coef[1:]).T if dirs.shape[1] else np.zeros((3, 3))
        return coef[0], grad, design @ coef - uu

    keep = np.ones(len(c), bool)
    at, grad, resid = fit(keep)
    r = np.linalg.norm(resid, axis=1)
    bad = r > max(outlier_um, 3.0 * 1.4826 * float(np.median(r)))
    if bad.any() and (~bad).sum() >= 3:
        keep = ~bad
        at, grad, _ = fit(keep)
    return LinearField(p, at, grad, len(c), int(keep.sum()))


class CellTracker:
    """The cells' estimate of the drift, frame after frame: where the tissue point at
    frame 0's landmark (the arc-length centroid of its axis) went.

    Each new frame is registered against the one before it, tile by tile
    (:func:`local_displacements` around the previous frame's axis stations, the
    previous step's field as the prediction); a linear field fitted to the tiles
    (:func:`fit_field`) gives the step of the landmark, at its estimated position in
    the previous frame, and the steps are summed. Chaining consecutive frames keeps the
    cells comparable while the tissue grows (frame 0 and frame 9 of a tube growing 1 %
    per frame differ by 9 % in scale); the landmark, not the average of the field, is
    what is followed, so growth about any point does not read as drift.

    Parameters
    ----------
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` of the frames, um.

    Examples
    --------
    >>> rng = np.random.default_rng(2)
    >>> img = ndimage.gaussian_filter(rng.random((30, 120, 120)), 1.5).astype(np.float32)
    >>> tissue = np.zeros(img.shape, bool); tissue[:, 40:80, 10:110] = True
    >>> axis = np.column_stack([np.arange(10.0, 110, 5), np.full(20, 60.0), np.full(20, 30.0)])
    >>> tracker = CellTracker(voxel_size_um=(2, 1, 1))
    >>> tracker.add(registration_volume(img, tissue, voxel_size_um=(2, 1, 1)), axis).tolist()
    [0.0, 0.0, 0.0]
    >>> moved = ndimage.shift(img, (0.25, -1, 2), order=3)
    >>> d = tracker.add(registration_volume(moved, np.roll(tissue, (-1, 2), axis=(1, 2)),
    ...                                     voxel_size_um=(2, 1, 1)), axis)
    >>> bool(np.abs(d - [2, -1, 0.5]).max() < 0.1)
    True
    """

    def __init__(self, voxel_size_um):
        self.voxel_size_um = tuple(float(v) for v in voxel_size_um)
        b = registration_bin(self.voxel_size_um)
        dz, dy, dx = self.voxel_size_um
        self._spacing = (dz, dy * b, dx * b)
        self.landmark_um = None  # frame 0's, (x, y, z)
        self.drift_um = []  # per frame added
        self.fields = []  # per frame: the step's field summary (None for frame 0)
        self._prev = self._prev_stations = self._field = None

    def add(self, volume, stations_um, branch_ids=None) -> np.ndarray:
        """Add the next frame: its :func:`registration_volume` and axis stations (x, y, z,
        um; ``branch_ids`` as :func:`axis_centroid_um`). Returns its drift from frame 0."""
        stations = np.asarray(stations_um, float).reshape(-1, 3)
        if self._prev is None:
            self.landmark_um = axis_centroid_um(stations, branch_ids)
            d, summary = np.zeros(3), None
        else:
            at = self.landmark_um + self.drift_um[-1]
            centres, moves = local_displacements(self._prev, volume,
                                                 voxel_size_um=self.voxel_size_um,
                                                 stations_um=self._prev_stations,
                                                 predicted=self._field)
            field = fit_field(centres, moves, origin_um=at)
            if field is None:  # no tile holds tissue in both frames: the rigid estimate
                step = register_translation(self._prev, volume, spacing_um=self._spacing)
                summary = {"n_tiles": 0, "n_used": 0, "rigid": True}
            else:
                step, summary = field.at_origin_um, field.summary()
            self._field = field
            d = self.drift_um[-1] + step
        self._prev, self._prev_stations = volume, stations
        self.drift_um.append(np.asarray(d, float))
        self.fields.append(summary)
        return np.asarray(d, float) + 0.0

def axis_end_types(points_um, *, box_hi_um, tolerance_um) -> tuple:
    """``('face' | 'tip', 'face' | 'tip')``: whether each end of an axis is at the stack's
    faces (the tube leaves the stack) or inside it (a closed bud tip).

    Parameters
    ----------
    points_um : (K, 3) array_like
        Axis stations (x, y, z), um.
    box_hi_um : (3,) array_like
        The far corner of the box of pixel centres (x, y, z), um (the near one is 0).
    tolerance_um : float
        An end closer than this to a face is at the face.

    Examples
    --------
    >>> axis_end_types([[0.0, 5, 5], [6, 5, 5]], box_hi_um=[10, 10, 10], tolerance_um=1)
    ('face', 'tip')
    """
    p = np.asarray(points_um, float)
    hi = np.asarray(box_hi_um, float)

    def kind(q):
        gap = min(float(np.min(q)), float(np.min(hi - q)))
        return "face" if gap <= tolerance_um else "tip"

    return kind(p[0]), kind(p[-1])


def axis_centroid_um(points_um, branch_ids=None) -> np.ndarray:
    """Arc-length-weighted centroid of a polyline, or of a tree of branches (x, y, z), um.

    Parameters
    ----------
    points_um : (K, 3) array_like
    branch_ids : (K,) array_like, optional
        Branch of each station (``axis.csv``'s ``branch_id``): the step from one
        branch's last station to the next branch's first is not part of the axis.

    Examples
    --------
    >>> axis_centroid_um([[0.0, 0, 0], [2, 0, 0], [10, 0, 0], [10, 4, 0]], [0, 0, 1, 1]).tolist()
    [7.0, 1.3333333333333333, 0.0]
    """
    p = np.asarray(points_um, float)
    if len(p) < 2:
        return p.mean(axis=0)
    seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
    if branch_ids is not None:
        b = np.asarray(branch_ids)
        seg = np.where(b[1:] == b[:-1], seg, 0.0)
    if seg.sum() <= 0:
        return p.mean(axis=0)
    mid = 0.5 * (p[1:] + p[:-1])
    return (mid * seg[:, None]).sum(axis=0) / seg.sum()


def _axis_offset(ref_points, points, drift, *, face_gap_um, n_iter=5, rank_tol=0.15):
    """ICP of ``points - drift`` onto the ``ref_points`` polyline, across the tube only.

    Returns the corrected drift: each iteration moves it by the mean perpendicular
    residual of the stations, restricted to the directions the residuals constrain
    (eigenvalues of the summed normal projectors above ``rank_tol`` of the count);
    along a straight tube the drift stays as given. Stations whose foot falls past an
    end of the reference, or within ``face_gap_um`` of an end of their own axis (the
    straight run to the face), are left out.
    """
    d = np.asarray(drift, float).copy()
    s = arc_length(points)
    keep = (s > face_gap_um) & (s < s[-1] - face_gap_um)
    pts = np.asarray(points, float)[keep]
    if len(pts) < 3:
        return d
    for _ in range(n_iter):
        foot, _, tan, beyond = polyline_projection(pts - d, ref_points)
        ok = beyond == 0
        if ok.sum() < 3:
            return d
        resid = foot[ok] - (pts[ok] - d)
        tt = tan[ok]
        proj = np.eye(3)[None] - tt[:, :, None] * tt[:, None, :]
        a = proj.sum(axis=0)
        b = np.einsum("nij,nj->i", proj, resid)
        w, v = np.linalg.eigh(a)
        good = w > rank_tol * ok.sum()
        step = v[:, good] @ ((v[:, good].T @ b) / w[good])
        d -= step
        if np.abs(step).max() < 1e-3:
            break
    return d


def frame_drift(axis0, ends0, axis_t, ends_t, cells_um, *, face_gap_um,
                branched=False) -> tuple:
    """The drift of one frame from frame 0, (x, y, z) um, and how it was measured.

    Parameters
    ----------
    axis0, axis_t : (K, 3) array_like
        Axis stations of frame 0 and of frame t, each in its own image coordinates, um.
    ends0, ends_t : (str, str)
        :func:`axis_end_types` of each.
    cells_um : (3,) array_like
        The cells' estimate for frame t: consecutive :func:`register_translation` steps
        summed from frame 0 (x, y, z), um.
    face_gap_um : float
        Stations this close to an end of their axis are left out of the axis fit.
    branched : bool
        Either axis is a tree of branches: the drift is the cells' estimate. The axis'
        centroid and its offset across the tube assume one tube growing about its middle;
        growth moves a daughter branch sideways (it does not run through the landmark),
        which the axis would read as drift (2.8 um by frame 9 on a synthetic Y-branch
        growing 1 % per frame, against 0.8 um for the cells alone).

    Returns
    -------
    drift : (3,) ndarray
        Position in frame t minus position in frame 0, um.
    method : str
        ``'axis centroid'`` (both axes end at closed tips inside the stack),
        ``'cells + axis'``, or ``'cells'`` (a branched axis).

    Examples
    --------
    A closed tube (both ends inside the stack) moved by (1, 2, 0.5) um:

    >>> a = np.column_stack([np.linspace(10, 30, 21), np.full(21, 20.0), np.full(21, 8.0)])
    >>> d, how = frame_drift(a, ("tip", "tip"), a + [1, 2, 0.5], ("tip", "tip"), [0, 0, 0],
    ...                      face_gap_um=2.0)
    >>> np.round(d, 6).tolist(), how
    ([1.0, 2.0, 0.5], 'axis centroid')
    """
    if branched:
        return np.asarray(cells_um, float) + 0.0, "cells"
    if tuple(ends0) == ("tip", "tip") and tuple(ends_t) == ("tip", "tip"):
        return axis_centroid_um(axis_t) - axis_centroid_um(axis0), "axis centroid"
    d = _axis_offset(np.asarray(axis0, float), np.asarray(axis_t, float),
                     np.asarray(cells_um, float), face_gap_um=face_gap_um)
    return d, "cells + axis"
