"""Drift between the frames of a time series: where the tissue moved, in um.

Two measurements, combined by :func:`frame_drift`:

- **Cells (consecutive frames).** Each frame gives a *registration volume*
  (:func:`registration_volume`): the image band-passed (minus a 3 um gaussian blur,
  then a 1 um blur) and weighted by its tissue mask, softly eroded, so what it holds is
  the texture of the cells inside the wall, not the wall's outline. Consecutive
  volumes are registered by cross-correlation with sub-voxel precision (upsampled
  DFT, no spectral whitening: :func:`register_translation`) and the steps are summed
  to frame 0. The outline is left out on
  purpose: as the tube widens its walls move outwards on every side, and a straight
  tube that leaves the field looks the same wherever it slid along its axis; its
  cells do not.
- **Centre line (each frame against frame 0).** Growth moves the tissue too (a
  longer tube, a wider lumen), so we fix the tissue frame by the centre line, which
  growth about its middle leaves in place: where the axis of both frames ends at
  closed bud tips inside the stack, the drift is the displacement of the axis'
  centroid (arc-length weighted); otherwise the axis fixes the drift across the
  tube (the mean perpendicular offset of the stations to frame 0's axis, iterated
  as in ICP) and the cells fix it along the tube, where the axis cannot.

Measured on synthetic series (growth about the tissue's centroid, cells fixed to the
tissue): see ``benchmarks/bench_timelapse.py`` and the README.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from .._geometry import arc_length, polyline_projection

__all__ = [
    "REGISTRATION",
    "CroppedVolume",
    "axis_centroid_um",
    "axis_end_types",
    "register_translation",
    "registration_bin",
    "registration_volume",
    "frame_drift",
]

#: How the drift is measured (recorded in ``series.json``).
REGISTRATION = {
    "volume": "image minus its 3 um gaussian blur, blurred 1 um, times the tissue mask "
    "blurred 1.5 um and thresholded at half (soft erosion), binned in x and y to ~1.6 um",
    "cells": "consecutive frames: cross-correlation of the volumes (no spectral whitening), "
    "the peak refined to 1/20 voxel by the upsampled DFT, summed to frame 0",
    "axis": "each frame against frame 0: closed tubes (both axis ends at bud tips inside "
    "the stack in both frames): displacement of the arc-length centroid of the axis; "
    "otherwise the mean perpendicular offset of the axis stations to frame 0's axis "
    "(ICP, 5 iterations) across the tube, the cells along it",
}

_HIGHPASS_UM = 3.0
_LOWPASS_UM = 1.0
_ERODE_UM = 1.5
_UPSAMPLE = 20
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

    def __init__(self, data, offset):
        self.data = np.asarray(data, dtype=np.float32)
        self.offset = tuple(int(v) for v in offset)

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
    out = ndimage.gaussian_filter(grey, _LOWPASS_UM / spacing)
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
    return CroppedVolume(out[crop].copy(), [a + c for a, c in zip(lo, lo2, strict=True)])


def _as_cropped(v) -> CroppedVolume:
    return v if isinstance(v, CroppedVolume) else CroppedVolume(v, (0, 0, 0))


def register_translation(reference, moving, *, spacing_um) -> np.ndarray:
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
    lo = [min(a, b) - _PAD for a, b in zip(ref.offset, mov.offset, strict=True)]
    hi = [max(a + n, b + m) + _PAD for a, n, b, m in
          zip(ref.offset, ref.shape, mov.offset, mov.shape, strict=True)]
    shape = tuple(h - low for h, low in zip(hi, lo, strict=True))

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
    fine = cross
    for ax in range(3):
        if ax < 2:
            freq, weight = fft.fftfreq(shape[ax]), None
        else:
            freq = fft.rfftfreq(shape[ax])
            weight = np.full(len(freq), 2.0)
            weight[0] = 1.0
            if shape[ax] % 2 == 0:
                weight[-1] = 1.0
        kernel = np.exp(2j * np.pi * np.outer(freq, shift[ax] + grid))
        if weight is not None:
            kernel *= weight[:, None]
        fine = np.moveaxis(np.tensordot(fine, kernel.astype(np.complex64), axes=([ax], [0])),
                           -1, ax)
    best = np.unravel_index(int(np.argmax(fine.real)), fine.shape)
    shift = shift + grid[list(best)]
    # content that moved by +d correlates best at a lag of -d
    dz, dy, dx = -shift * np.asarray(spacing_um, float)
    return np.array([dx, dy, dz]) + 0.0  # + 0.0: no negative zeros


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


def axis_centroid_um(points_um) -> np.ndarray:
    """Arc-length-weighted centroid of a polyline (x, y, z), um."""
    p = np.asarray(points_um, float)
    if len(p) < 2:
        return p.mean(axis=0)
    seg = np.diff(arc_length(p))
    mid = 0.5 * (p[1:] + p[:-1])
    return (mid * seg[:, None]).sum(axis=0) / max(seg.sum(), 1e-12)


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


def frame_drift(axis0, ends0, axis_t, ends_t, cells_um, *, face_gap_um) -> tuple:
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

    Returns
    -------
    drift : (3,) ndarray
        Position in frame t minus position in frame 0, um.
    method : str
        ``'axis centroid'`` (both axes end at closed tips inside the stack) or
        ``'cells + axis'``.

    Examples
    --------
    A closed tube (both ends inside the stack) moved by (1, 2, 0.5) um:

    >>> a = np.column_stack([np.linspace(10, 30, 21), np.full(21, 20.0), np.full(21, 8.0)])
    >>> d, how = frame_drift(a, ("tip", "tip"), a + [1, 2, 0.5], ("tip", "tip"), [0, 0, 0],
    ...                      face_gap_um=2.0)
    >>> np.round(d, 6).tolist(), how
    ([1.0, 2.0, 0.5], 'axis centroid')
    """
    if tuple(ends0) == ("tip", "tip") and tuple(ends_t) == ("tip", "tip"):
        return axis_centroid_um(axis_t) - axis_centroid_um(axis0), "axis centroid"
    d = _axis_offset(np.asarray(axis0, float), np.asarray(axis_t, float),
                     np.asarray(cells_um, float), face_gap_um=face_gap_um)
    return d, "cells + axis"
