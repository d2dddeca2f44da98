"""Lumen restoration: undo the stick filter's chords across a narrow lumen.

The stick filter accepts every stick whose two end pixels are white, so wherever the
lumen is narrower than a stick (25-30 px) sticks span it and fill it in: near the top
and bottom of a tube lying in the image plane the lumen strip is filled completely,
and the rim of a small lumen seen in cross-section is shaved by chords. On the
synthetic tubes (lumen radius 16 um at 0.8 um/px) this loses ~30 % of the lumen
volume. The dim gaps the filter is meant to bridge are small (about a cell), while a
lumen strip is long; this stage tells them apart by width and by 3-D contact with the
lumen the stick filter did leave.

A background pixel is *wide background* when a disk of radius ``radius_px`` that
covers it fits in the background of the despeckled threshold mask (threshold AND
sticks): the morphological opening of that background by the disk. The restored
lumen is the stick-filter lumen grown, by at most ``steps`` voxel steps
(6-connected in 3-D, 4-connected in 2-D), through wide background. Dim cells
narrower than ``2 * radius_px`` are not wide background and stay bridged; a leak
through a dim gap into the exterior is bounded by ``steps``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage as ndi

from .._validate import check_ndim, check_positive
from ..errors import ParameterError

__all__ = ["LumenParams", "wide_background", "restore_lumen", "smooth_volume_preserving"]


@dataclass(frozen=True)
class LumenParams:
    """Parameters of :func:`restore_lumen` (field names equal its keywords).

    Attributes
    ----------
    restore : bool
        Apply the restoration (False keeps the stick-filter lumen, the text's method).
    radius_px : int
        Radius of the disk that must fit in background for it to count as lumen, px.
        Must exceed half the width of the dim gaps the stick filter should bridge.
    steps : int
        Largest number of voxel steps the lumen may grow.
    smooth_sigma_um : tuple of 3 float
        (z, y, x) Gaussian sigma, um, of the volume-preserving 3-D smoothing step that
        follows the growth (0 in every axis = none): the restored boundary follows the
        raw threshold edge and jitters from slice to slice, which inflates the apical
        area (straight tube +2.8 %, +2.6 % after smoothing; banana +2.4 %, +2.1 %).
    """

    restore: bool = True
    radius_px: int = 7
    steps: int = 4
    smooth_sigma_um: tuple = (1.5, 0.8, 0.8)

    def __post_init__(self):
        _check(self.radius_px, self.steps)
        _check_sigma(self.smooth_sigma_um)
        object.__setattr__(self, "smooth_sigma_um", tuple(float(v) for v in self.smooth_sigma_um))


def _check_sigma(sigma_um):
    try:
        vals = [float(v) for v in sigma_um]
    except (TypeError, ValueError):
        vals = []
    if len(vals) != 3 or not all(np.isfinite(v) and v >= 0 for v in vals):
        raise ParameterError(
            f"restore_lumen: smooth_sigma_um must be 3 numbers >= 0 (z, y, x), got {sigma_um!r}"
        )


def _check(radius_px, steps):
    if int(radius_px) != radius_px or radius_px < 1:
        raise ParameterError(f"restore_lumen: radius_px must be an integer >= 1, got {radius_px!r}")
    if int(steps) != steps or steps < 0:
        raise ParameterError(f"restore_lumen: steps must be an integer >= 0, got {steps!r}")


def wide_background(thresholded, sticks, *, radius_px: int = 7) -> np.ndarray:
    """Background of ``thresholded & sticks`` covered by disks of ``radius_px`` inside it.

    Parameters
    ----------
    thresholded, sticks : (M, N) or (Z, M, N) ndarray of bool
        Stage-1 and stage-2 masks (per slice for 3-D input).
    radius_px : int
        Disk radius, px.

    Returns
    -------
    ndarray of bool, same shape
    """
    t = check_ndim("wide_background", "thresholded", thresholded, (2, 3)).astype(bool)
    s = np.asarray(sticks, dtype=bool)
    if s.shape != t.shape:
        raise ParameterError(
            f"wide_background: sticks shape {s.shape} differs from thresholded {t.shape}"
        )
    check_positive("wide_background", "radius_px", radius_px)
    r = int(radius_px)
    disk = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    back = (~(t & s)).astype(np.uint8)
    if back.ndim == 2:
        back = back[None]
    out = np.empty(back.shape, dtype=bool)
    for z in range(back.shape[0]):
        # opening = erosion then dilation; outside the slice counts as background in
        # the erosion (so wide regions reach the border) and as nothing in the dilation
        eroded = cv2.erode(back[z], disk, borderType=cv2.BORDER_CONSTANT, borderValue=1)
        opened = cv2.dilate(eroded, disk, borderType=cv2.BORDER_CONSTANT, borderValue=0)
        out[z] = opened.astype(bool) & back[z].astype(bool)
    return out[0] if np.ndim(thresholded) == 2 else out


def smooth_volume_preserving(mask, *, sigma_vox) -> np.ndarray:
    """One volume-preserving threshold-dynamics step in 3-D (mean-curvature flow).

    The mask is blurred with a Gaussian of ``sigma_vox`` (z, y, x voxels) and
    re-thresholded at the level that keeps its voxel count, inside the bounding box
    of the mask plus 3 sigma (so memory stays small).
    """
    m = np.asarray(mask, dtype=bool)
    k = int(m.sum())
    if k == 0 or not any(sigma_vox):
        return m.copy()
    idx = np.nonzero(m)
    margin = [int(np.ceil(3 * s)) + 1 for s in sigma_vox]
    lo = [max(0, int(i.min()) - g) for i, g in zip(idx, margin, strict=True)]
    hi = [min(n, int(i.max()) + g + 1) for i, g, n in zip(idx, margin, m.shape, strict=True)]
    box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    u = ndi.gaussian_filter(m[box].astype(np.float32), sigma=sigma_vox, mode="nearest")
    # exactly the k largest values (ties at the level would otherwise add whole bands)
    keep = np.zeros(u.size, dtype=bool)
    keep[np.argpartition(u.ravel(), u.size - k)[u.size - k :]] = True
    out = np.zeros_like(m)
    out[box] = keep.reshape(u.shape)
    return out


def restore_lumen(
    lumen,
    *,
    thresholded,
    sticks,
    restore: bool = True,
    radius_px: int = 7,
    steps: int = 4,
    smooth_sigma_um=(1.5, 0.8, 0.8),
    voxel_size_um=None,
) -> np.ndarray:
    """Grow the stick-filter lumen back into the wide background the sticks filled.

    Parameters
    ----------
    lumen : (M, N) or (Z, M, N) ndarray of bool
        Lumen classified on the stick-filtered tissue (stage 5).
    thresholded, sticks : ndarray of bool, same shape
        Stage-1 and stage-2 masks.
    restore : bool
        When False, return a copy of ``lumen``.
    radius_px : int
        Disk radius of :func:`wide_background`, px.
    steps : int
        Largest growth, in voxel steps (6-connected in 3-D).
    smooth_sigma_um : tuple of 3 float
        (z, y, x) sigma, um, of :func:`smooth_volume_preserving` applied to the grown
        3-D lumen (needs ``voxel_size_um``; skipped for 2-D input).
    voxel_size_um : tuple of 3 float, optional
        (dz, dy, dx) in um.

    Returns
    -------
    ndarray of bool
        The restored lumen (a superset of ``lumen``).

    Examples
    --------
    A 20-px-wide lumen strip filled by sticks in one slice is restored from its
    neighbour:

    >>> import numpy as np
    >>> t = np.ones((2, 60, 60), bool); t[:, 20:40, :] = False   # walls above/below
    >>> lumen = np.zeros_like(t); lumen[0, 20:40, :] = True         # slice 1 lost it
    >>> out = restore_lumen(lumen, thresholded=t, sticks=np.ones_like(t))
    >>> int(out[1].sum()) == 20 * 60
    True
    """
    lum = check_ndim("restore_lumen", "lumen", lumen, (2, 3)).astype(bool)
    _check(radius_px, steps)
    if not restore or steps == 0 or not lum.any():
        return lum.copy()
    _check_sigma(smooth_sigma_um)
    wide = wide_background(thresholded, sticks, radius_px=radius_px)
    structure = ndi.generate_binary_structure(lum.ndim, 1)
    grown = ndi.binary_dilation(lum, structure=structure, iterations=int(steps), mask=wide | lum)
    if lum.ndim == 3 and voxel_size_um is not None:
        pairs = zip(smooth_sigma_um, voxel_size_um, strict=True)
        sigma_vox = tuple(float(s) / float(v) for s, v in pairs)
        grown = smooth_volume_preserving(grown, sigma_vox=sigma_vox)
    return grown
