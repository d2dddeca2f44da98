"""Lumen restoration: undo the stick filter's chords across a narrow lumen.

The stick filter accepts every stick whose two end pixels are white, so wherever the
lumen is narrower than a stick (25-30 px) sticks span it and fill it in: near the top
and bottom of a tube lying in the image plane the lumen strip is filled completely, in
a long tube descending gently across the field every slice's lumen tapers into a long
filled sliver, and the rim of a lumen seen in cross-section (a steep tube) is shaved by
chords all around (by up to 5.4 um for a lumen of radius 16 um and 24 um sticks). In
3-D the lumen is one wide channel, while the dim cells the filter is meant to bridge are
compact patches inside the wall; this stage tells them apart in 3-D.

``method='ball'`` (default): inside the outer envelope (the selected tissue and the
lumen classified on it, which the sticks make robust to dim cells, so nothing found
here can leak to the exterior) the *dark* voxels are those the threshold left black.
Every dark voxel covered by a ball of ``ball_radius_um`` that fits in the dark voxels
(a 3-D opening, :func:`~.distance.ball_opening`) and is connected to the classified
lumen is lumen. A sliver of lumen in one slice is covered by balls centred in the
neighbouring slices, where the channel is wide; a dim cell narrower than the ball's
diameter is not (a ball can bulge into its mouth by ``R - sqrt(R^2 - (w/2)^2)``).

``method='grow'``: the earlier 2-D rule: a background pixel is *wide background* when
a disk of radius ``radius_px`` that covers it fits in the background of the
despeckled threshold mask (threshold AND sticks), and the lumen grows, by at most
``steps`` voxel steps (6-connected in 3-D, 4-connected in 2-D), through wide
background, then one volume-preserving 3-D smoothing step. It cannot reach a sliver
narrower than the disk.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage as ndi

from .._validate import check_choice, check_ndim, check_positive
from ..errors import ParameterError
from .contours import bridge_slices as _bridge
from .distance import ball_opening

__all__ = [
    "LUMEN_METHODS",
    "LumenParams",
    "recover_lumen",
    "restore_lumen",
    "smooth_volume_preserving",
    "wide_background",
]

#: Choices of ``LumenParams.method``.
LUMEN_METHODS = ("ball", "grow")


@dataclass(frozen=True)
class LumenParams:
    """Parameters of :func:`restore_lumen` (field names equal its keywords).

    Attributes
    ----------
    restore : bool
        Apply the restoration (False keeps the stick-filter lumen, the text's method).
    method : {'ball', 'grow'}
        The 3-D ball rule (default) or the earlier 2-D wide-background growth (see the
        module docstring).
    ball_radius_um : float
        'ball': radius of the ball that must fit in the dark voxels, um (default 6:
        wider than a dim cell is deep, narrower than a lumen of radius >= 8 um).
    radius_px : int
        'grow': radius of the disk that must fit in background for it to count as
        lumen, px. Must exceed half the width of the dim gaps the stick filter should
        bridge.
    steps : int
        'grow': largest number of voxel steps the lumen may grow.
    smooth_sigma_um : tuple of 3 float
        'grow': (z, y, x) Gaussian sigma, um, of the volume-preserving 3-D smoothing
        step that follows the growth (0 in every axis = none).
    """

    restore: bool = True
    method: str = "ball"
    ball_radius_um: float = 6.0
    radius_px: int = 7
    steps: int = 4
    smooth_sigma_um: tuple = (1.5, 0.8, 0.8)

    def __post_init__(self):
        check_choice("LumenParams", "method", self.method, LUMEN_METHODS)
        check_positive("LumenParams", "ball_radius_um", self.ball_radius_um)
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


def recover_lumen(lumen, *, tissue, thresholded, voxel_size_um,
                  ball_radius_um: float = 6.0, bridge_slices: int = 0) -> np.ndarray:
    """The 3-D ball rule: dark voxels of the envelope a ball reaches from the lumen.

    Parameters
    ----------
    lumen : (Z, Y, X) ndarray of bool
        Lumen classified on the stick-filtered tissue (stage 5).
    tissue : (Z, Y, X) ndarray of bool
        The selected stick-filtered tissue; ``tissue | lumen`` is the envelope.
    thresholded : (Z, Y, X) ndarray of bool
        The stage-1 mask: its False voxels are dark.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    ball_radius_um : float
        Radius of the ball, um.
    bridge_slices : int
        The envelope is closed across gaps of this many slices above and below
        (:func:`~.contours.bridge_slices`): where a wall gap joined the lumen to the
        exterior in a few slices, the lumen there was not classified, and the envelope
        of the slices on either side bounds it.

    Returns
    -------
    (Z, Y, X) ndarray of bool
        The lumen plus every dark voxel of the envelope covered by a ball of
        ``ball_radius_um`` inside the dark voxels, connected (6-neighbours) to it.

    Examples
    --------
    A tube along x of lumen radius 6 voxels, every slice's lumen filled by sticks but
    the middle one's:

    >>> z, y = np.mgrid[0:15, 0:30]
    >>> r = np.hypot(z - 7, y - 15)
    >>> wall = np.repeat(((r >= 6) & (r < 10))[:, :, None], 40, axis=2)
    >>> filled = np.repeat((r < 10)[:, :, None], 40, axis=2)   # what the sticks left
    >>> lumen = np.zeros_like(wall); lumen[7] = (r[7] < 6)[:, None]
    >>> out = recover_lumen(lumen, tissue=filled & ~lumen, thresholded=wall,
    ...                     voxel_size_um=(1, 1, 1), ball_radius_um=3)
    >>> bool(out[(r < 6)].all()), bool(out[wall].any())
    (True, False)
    """
    func = "recover_lumen"
    lum = check_ndim(func, "lumen", lumen, 3).astype(bool)
    t = np.asarray(tissue, dtype=bool)
    thr = np.asarray(thresholded, dtype=bool)
    for name, arr in (("tissue", t), ("thresholded", thr)):
        if arr.shape != lum.shape:
            raise ParameterError(f"{func}: {name} shape {arr.shape} differs from {lum.shape}")
    check_positive(func, "ball_radius_um", ball_radius_um)
    if not lum.any():
        return lum.copy()
    envelope = _bridge(t | lum, max_slices=bridge_slices)
    idx = [np.flatnonzero(envelope.any(axis=tuple(a for a in range(3) if a != ax)))
           for ax in range(3)]
    box = tuple(slice(max(int(i[0]) - 1, 0), min(int(i[-1]) + 2, n))
                for i, n in zip(idx, lum.shape, strict=True))
    lb = lum[box]
    dark = (envelope[box] & ~thr[box]) | lb
    opened = ball_opening(dark, voxel_size_um=voxel_size_um, radius_um=ball_radius_um)
    candidate = opened | lb
    labels, n = ndi.label(candidate)
    keep = np.zeros(n + 1, bool)
    keep[np.unique(labels[lb])] = True
    keep[0] = False
    out = lum.copy()
    out[box] |= keep[labels]
    return out


def restore_lumen(
    lumen,
    *,
    thresholded,
    sticks,
    restore: bool = True,
    method: str = "ball",
    ball_radius_um: float = 6.0,
    radius_px: int = 7,
    steps: int = 4,
    smooth_sigma_um=(1.5, 0.8, 0.8),
    voxel_size_um=None,
    tissue=None,
    bridge_slices: int = 0,
) -> np.ndarray:
    """Bring back the lumen the stick filter filled (see the module docstring).

    Parameters
    ----------
    lumen : (M, N) or (Z, M, N) ndarray of bool
        Lumen classified on the stick-filtered tissue (stage 5).
    thresholded, sticks : ndarray of bool, same shape
        Stage-1 and stage-2 masks.
    restore : bool
        When False, return a copy of ``lumen``.
    method : {'ball', 'grow'}
        'ball' (default; needs a 3-D ``lumen``, ``tissue`` and ``voxel_size_um``,
        otherwise 'grow' is used): :func:`recover_lumen`. 'grow': the 2-D
        wide-background growth.
    ball_radius_um : float
        'ball': ball radius, um.
    radius_px : int
        'grow': disk radius of :func:`wide_background`, px.
    steps : int
        'grow': largest growth, in voxel steps (6-connected in 3-D).
    smooth_sigma_um : tuple of 3 float
        'grow': (z, y, x) sigma, um, of :func:`smooth_volume_preserving` applied to the
        grown 3-D lumen (needs ``voxel_size_um``; skipped for 2-D input).
    voxel_size_um : tuple of 3 float, optional
        (dz, dy, dx) in um.
    tissue : ndarray of bool, optional
        'ball': the selected stick-filtered tissue (the envelope is ``tissue | lumen``).
    bridge_slices : int
        'ball': see :func:`recover_lumen`.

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
    >>> out = restore_lumen(lumen, thresholded=t, sticks=np.ones_like(t), method="grow")
    >>> int(out[1].sum()) == 20 * 60
    True
    """
    lum = check_ndim("restore_lumen", "lumen", lumen, (2, 3)).astype(bool)
    check_choice("restore_lumen", "method", method, LUMEN_METHODS)
    _check(radius_px, steps)
    if not restore or not lum.any():
        return lum.copy()
    if method == "ball" and lum.ndim == 3 and voxel_size_um is not None and tissue is not None:
        return recover_lumen(lum, tissue=tissue, thresholded=thresholded,
                             voxel_size_um=voxel_size_um, ball_radius_um=ball_radius_um,
                             bridge_slices=bridge_slices)
    if steps == 0:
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
