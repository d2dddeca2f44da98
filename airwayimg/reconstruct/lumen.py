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
from .dimcells import (
    DIM_BLOB_UM,
    DIM_MARGIN_UM,
    DIM_TESTS,
    above_reference,
    bright_distance_um,
    dark_window_mean,
    dim_above_lumen,
    dim_interface,
    dim_pockets,
    median_dim_test,
)
from .distance import ball_opening, distance_inside_um

__all__ = [
    "LUMEN_METHODS",
    "LumenParams",
    "lumen_scale_um",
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
        'ball': largest radius of the ball that must fit in the dark voxels, um
        (default 6: wider than a dim cell is deep).
    ball_fraction : float
        'ball': the radius used is ``min(ball_radius_um, ball_fraction * scale)`` with
        ``scale`` the lumen radius estimated from the dark space inside the envelope
        (:func:`lumen_scale_um`), so that a thin lumen still holds the ball (0.4). A
        smaller ball fits into dim cells (~9 um) and takes them as lumen (3.7 um balls:
        +14 % lumen volume on a 10 um lumen with 29 % dim cells, 0.55 gave +7.7 %), a
        larger one no longer fits where a curved tube's lumen narrows (0.55 lost 49 um
        of the axis of a banana raised 50 degrees at 0.6 um pixels).
    dim_sigma : float
        'ball': dark voxels whose local intensity exceeds the lumen's by this many
        robust standard deviations are dim cells and stay tissue (2.5; 0 = off). See
        :func:`recover_lumen`.
    dim_test : {'local', 'median', 'mean'}
        'ball': the local intensity of that test. 'local' (default): the mean of the
        dark voxels away from bright tissue in a 6 um square of the slice, against the
        deviation of such a mean under the noise measured in the same window (so it
        holds where the noise grows with the brightness, photon counting), then every
        pocket the balls bulge into (outside the lumen's core) judged as a whole
        (:func:`~.dimcells.dim_above_lumen`, :func:`~.dimcells.dim_pockets`);
        'median', the 5 x 5 in-plane median of each slice (the earlier default);
        'mean', the window mean against the spread of the lumen's window means.
    spare_channel : bool
        'ball': a part of the lumen channel that dim blobs cut off from the classified
        lumen (larger than a ball of the lumen's radius) is lumen, with the blobs that
        cut it (True; a dim cell is a compact patch beside the channel, never across it).
    envelope_bridge_um : float
        'ball': the envelope is also closed along z across gaps of up to this many um
        that have the classified lumen at one end (36; 0 = off). A tube lying in the
        image plane has its side walls cut lengthwise in its middle slices, and one dim
        cell there joins its lumen to the exterior in every one of them (on a Y-branch
        at 1 x 3 um voxels with 22 % dim cells, six slices: 18 um), while the slices
        above are filled by the sticks: no lumen was classified there to bridge from,
        and the envelope (lumen below, tissue above) had an 18-21 um gap in z. A
        column through a tube's lumen crosses at most its diameter of it, so this
        closes such a gap in a lumen up to 36 um wide. A bay of exterior between two
        walls (inside a bend) has a wall at both ends of its columns, not lumen, and
        stays out (closing it too took dim cells of the wall through to it: a banana
        raised 50 degrees at 0.6 um pixels, lumen volume -0.4 -> +5.6 %).
    z_extend_um : float
        'ball': after the ball rule the lumen grows along z, by up to this many um,
        into background wide enough to hold the disk of ``radius_px`` (4 um; a slice
        next to a face of the stack whose lumen leaked out there; 0 = off).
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
    ball_fraction: float = 0.4
    dim_sigma: float = 2.5
    dim_test: str = "local"
    spare_channel: bool = True
    envelope_bridge_um: float = 36.0
    z_extend_um: float = 4.0
    radius_px: int = 7
    steps: int = 4
    smooth_sigma_um: tuple = (1.5, 0.8, 0.8)

    def __post_init__(self):
        check_choice("LumenParams", "method", self.method, LUMEN_METHODS)
        check_positive("LumenParams", "ball_radius_um", self.ball_radius_um)
        check_positive("LumenParams", "ball_fraction", self.ball_fraction)
        check_positive("LumenParams", "dim_sigma", self.dim_sigma, allow_zero=True)
        check_choice("LumenParams", "dim_test", self.dim_test, DIM_TESTS)
        check_positive("LumenParams", "z_extend_um", self.z_extend_um, allow_zero=True)
        check_positive("LumenParams", "envelope_bridge_um", self.envelope_bridge_um,
                       allow_zero=True)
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


def lumen_scale_um(region, *, voxel_size_um, cap_um: float = 30.0, workers: int = 1) -> float:
    """Radius (um) of the widest channel of a region, from its 3-D distance map.

    For a cylinder of radius R the distance from a voxel to the boundary exceeds ``x``
    for a fraction ``(1 - x / R)^2`` of the voxels, so its 99th percentile is ``0.9 R``;
    thin parts of the region (dim cells in a wall, say, when the region is the dark
    space inside a tube's envelope) add voxels of small distance and barely move it.
    The lumen stages use it to keep their balls well inside the lumen. 0 for an empty
    region. ``workers`` threads compute the distance map (the result does not depend on
    them).

    Examples
    --------
    >>> z, y, x = np.mgrid[0:30, 0:40, 0:40]
    >>> tube = (y - 19.5) ** 2 + (z - 14.5) ** 2 < 10 ** 2
    >>> round(lumen_scale_um(tube, voxel_size_um=(1, 1, 1)), 1)  # radius 10 on a voxel grid
    9.5
    """
    m = check_ndim("lumen_scale_um", "region", region, 3).astype(bool)
    if not m.any():
        return 0.0
    idx = [np.flatnonzero(m.any(axis=tuple(a for a in range(3) if a != ax))) for ax in range(3)]
    box = tuple(slice(max(int(i[0]) - 1, 0), min(int(i[-1]) + 2, n))
                for i, n in zip(idx, m.shape, strict=True))
    sub = m[box]
    # the box faces do not count as boundary: pad with False where the box is inside
    d = distance_inside_um(np.pad(sub, 1), voxel_size_um=voxel_size_um, cap_um=cap_um,
                           workers=workers)
    vals = d[1:-1, 1:-1, 1:-1][sub]
    return float(np.percentile(vals, 99) / 0.9)


def _close_lumen_gaps(envelope, lumen, max_slices):
    """``envelope`` plus every run of False voxels along z, at most ``max_slices`` long,
    with envelope at both its ends and ``lumen`` at one of them (the lumen is cut off
    there, not a bay of exterior between two walls)."""
    n = envelope.shape[0]
    k = int(max_slices)
    if k <= 0 or n < 3 or not lumen.any():
        return envelope
    dt = np.int16 if n < 2**15 - 1 else np.int32
    z = np.arange(n, dtype=dt)[:, None, None]
    below = np.where(envelope, z, dt(-1))
    np.maximum.accumulate(below, axis=0, out=below)  # the nearest envelope voxel at or below
    above = np.where(envelope, z, dt(n))[::-1]
    np.minimum.accumulate(above, axis=0, out=above)  # ... at or above
    above = above[::-1]
    gap = ~envelope & (below >= 0) & (above < n)
    gap &= (above.astype(np.int32) - below) <= k + 1
    if not gap.any():
        return envelope
    ends = np.take_along_axis(lumen, np.clip(below, 0, n - 1), axis=0)
    ends |= np.take_along_axis(lumen, np.clip(above, 0, n - 1), axis=0)
    return envelope | (gap & ends)


def recover_lumen(lumen, *, tissue, thresholded, voxel_size_um,
                  ball_radius_um: float = 6.0, bridge_slices: int = 0, image=None,
                  dim_sigma: float = 0.0, sticks=None, z_extend_slices: int = 0,
                  wide_radius_px: int = 7, at_stack_faces=(True, True),
                  bright=None, workers: int = 1, dim_test: str = "local",
                  lumen_gap_slices: int = 0, spare_channel: bool = True) -> np.ndarray:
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
    lumen_gap_slices : int
        The envelope is also closed across gaps along z of up to this many slices that
        have the lumen at one end (see ``LumenParams.envelope_bridge_um``).
    image : (Z, Y, X) ndarray, optional
        The background-flattened stack. With ``dim_sigma > 0``, dark voxels whose local
        mean (over the dark voxels more than ``DIM_MARGIN_UM`` from bright tissue, in a
        in-plane window ``2 * DIM_WINDOW_UM`` um wide) exceeds the lumen's by ``dim_sigma``
        deviations are dim cells, not lumen, and are left out (a dim cell is a little
        brighter than the empty lumen; the blur of a bright wall beside the lumen does
        not enter the mean); with 'local', so are the pockets of the recovered lumen
        whose mean as a whole does.
    dim_sigma : float
        See ``image`` (0 = off).
    dim_test : {'local', 'median', 'mean'}
        The dim-cell test (see :class:`LumenParams`); the description of ``image`` is
        of 'local' and 'mean'.
    spare_channel : bool
        Give back the lumen channel that dim blobs cut (see :class:`LumenParams`).
    bright : (Z, Y, X) ndarray of bool, optional
        'local', 'mean': bright voxels the dim-cell test keeps ``DIM_MARGIN_UM`` from, besides
        ``thresholded`` (the threshold mask with its specks, which ``thresholded`` may
        have lost: the blur of a speck is no dim cell).
    sticks : (Z, Y, X) ndarray of bool, optional
        The stick masks; with ``z_extend_slices > 0`` the lumen then also grows from
        slice to slice (along z only, at most that many slices) into background wide
        enough to hold a disk of ``wide_radius_px`` (:func:`wide_background`): a slice
        that lost its lumen to a leak where no envelope bounds it (next to a face of
        the stack, where nothing bridges it) gets it from its neighbour.
    z_extend_slices, wide_radius_px : int
        See ``sticks``: the growth is done only in the ``z_extend_slices`` slices at
        each end of the array, from the inner neighbour towards the end.
    at_stack_faces : (bool, bool)
        Whether the first and the last slice of the arrays are the stack's first and
        last (False when the arrays are a box inside the stack: no growth at that end).
    workers : int
        Threads of the 3-D distance transforms (the result does not depend on them).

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
    envelope |= _close_lumen_gaps(t | lum, lum, lumen_gap_slices)
    idx = [np.flatnonzero(envelope.any(axis=tuple(a for a in range(3) if a != ax)))
           for ax in range(3)]
    box = tuple(slice(max(int(i[0]) - 1, 0), min(int(i[-1]) + 2, n))
                for i, n in zip(idx, lum.shape, strict=True))
    lb = lum[box]
    dark = (envelope[box] & ~thr[box]) | lb
    del envelope
    reach_kw = dict(voxel_size_um=voxel_size_um, radius_um=ball_radius_um, workers=workers)
    dim = far = near = None
    if image is not None and dim_sigma > 0:
        img = np.asarray(image)[box]
        if dim_test in ("mean", "local"):
            # only away from bright tissue and specks (in 3-D): beside a bright wall, and
            # above or below one, the blur raises the lumen
            lit = thr[box] if bright is None else np.asarray(bright, dtype=bool)[box] | thr[box]
            near = bright_distance_um(lit, voxel_size_um=voxel_size_um, workers=workers)
            far = near > DIM_MARGIN_UM
            del lit
            if dim_test == "local":
                dim = dim_above_lumen(img, dark, far, lb, dim_sigma,
                                      voxel_size_um=voxel_size_um)
            else:
                mean, fill = dark_window_mean(img, dark & far, voxel_size_um=voxel_size_um)
                dim = above_reference(mean, fill, lb, dim_sigma) & far
                del mean, fill
        else:
            dim = median_dim_test(img, lb, dim_sigma)
            # only away from bright tissue (in 3-D)
            dim &= distance_inside_um(~thr[box], voxel_size_um=voxel_size_um,
                                      cap_um=DIM_MARGIN_UM + 1.0,
                                      workers=workers) > DIM_MARGIN_UM
        # a dim cell is a blob, noise a scatter of voxels (which would stop every ball)
        dim = ball_opening(dim, voxel_size_um=voxel_size_um, radius_um=DIM_BLOB_UM,
                           workers=workers)
        dim &= ~lb
    reached = _reached(dark if dim is None else dark & ~dim, lb, **reach_kw)
    if dim_test == "local" and far is not None:
        # the pockets the balls bulge into, judged each as a whole
        pockets = _dim_pockets(reached, lb, image=img, far=far, k=dim_sigma, **reach_kw)
        if pockets.any():
            dim |= pockets
            reached = _reached(dark & ~dim, lb, **reach_kw)
        del pockets
    if dim is not None and spare_channel and dim.any():
        reached = _spare_channel(reached, dark, dim, lb, **reach_kw)
    if dim_test == "local" and near is not None:
        # the skin of the dim cells the balls bulged into: back to the cells, up to the
        # half-way intensity between the lumen and the cell
        core = ball_opening(reached, voxel_size_um=voxel_size_um,
                            radius_um=CORE_RATIO * ball_radius_um, workers=workers)
        skin = dim_interface(reached, dark, img, near, core, dim_sigma,
                             voxel_size_um=voxel_size_um) & ~lb
        reached &= ~skin  # (no new components test: a skin taken never cuts the lumen off)
        del core, skin
    out = lum.copy()
    out[box] |= reached
    k = min(int(z_extend_slices), lum.shape[0] - 1)
    if k > 0 and sticks is not None:
        # where a slice next to a face of the stack lost its lumen to a leak (nothing
        # bridges it there: bridging needs lumen on both sides), the lumen reaches it
        # from its inner neighbour, through background wide enough to hold a disk; only
        # in the k slices at each stack face, and only towards the face (elsewhere this
        # would grow lumen out of the tube's end into the exterior)
        wide = wide_background(thr, np.asarray(sticks, dtype=bool), radius_px=wide_radius_px)
        wide &= ~t
        n = out.shape[0]
        if at_stack_faces[0]:
            for z in range(k - 1, -1, -1):
                out[z] |= out[z + 1] & wide[z]
        if at_stack_faces[1]:
            for z in range(n - k, n):
                out[z] |= out[z - 1] & wide[z]
    return out


def _reached(dark, lumen, *, voxel_size_um, radius_um, workers):
    """The voxels of ``dark`` covered by balls of ``radius_um`` inside it, in the
    components (6-neighbours) of that opening plus ``lumen`` that hold lumen."""
    candidate = ball_opening(dark, voxel_size_um=voxel_size_um, radius_um=radius_um,
                             workers=workers) | lumen
    return _holding(candidate, lumen)


def _holding(mask, lumen):
    """The components (6-neighbours) of ``mask`` that hold ``lumen`` voxels."""
    labels, n = ndi.label(mask)
    keep = np.zeros(n + 1, bool)
    keep[np.unique(labels[lumen & mask])] = True
    keep[0] = False
    return keep[labels]


#: A part of the lumen channel cut off by dim blobs is given back when it holds more
#: than this many balls of the lumen's radius (see :func:`_spare_channel`).
CUT_BALLS = 1.0
#: The pockets of :func:`_dim_pockets` lie outside the opening of the recovered lumen by
#: a ball this many times the recovery's.
CORE_RATIO = 1.5


def _spare_channel(reached, dark, dim, lumen, *, voxel_size_um, radius_um, workers):
    """Give back the lumen channel that dim blobs cut.

    A dim cell is a compact patch inside the wall, beside the lumen: leaving it out of
    the lumen loses the patch (and a thin shadow beside it, where a ball no longer
    fits). A patch taken for a dim cell inside the lumen channel (where the lumen
    narrows, or near its top and bottom, where the blur of the wall raises it) cuts the
    channel: the balls no longer reach the lumen beyond it. The parts reached when the
    dim blobs count as dark but not otherwise, holding more than ``CUT_BALLS`` balls of
    the lumen's radius (``radius_um / 0.4``: the recovery's ball is at most 0.4 of it),
    are given back with every dim blob that touches them.
    """
    every = _reached(dark, lumen, voxel_size_um=voxel_size_um, radius_um=radius_um,
                     workers=workers)
    lost = every & ~reached & ~dim
    if not lost.any():
        return reached
    labels, n = ndi.label(lost)
    sizes_um3 = np.bincount(labels.ravel(), minlength=n + 1)[1:] * float(np.prod(voxel_size_um))
    limit_um3 = CUT_BALLS * 4.0 / 3.0 * np.pi * (radius_um / 0.4) ** 3
    big = np.flatnonzero(sizes_um3 > limit_um3) + 1
    if big.size == 0:
        return reached
    cut = np.isin(labels, big)
    del labels
    blobs, _n = ndi.label(dim)
    touch = ndi.binary_dilation(cut, structure=ndi.generate_binary_structure(3, 1)) & dim
    spared = np.isin(blobs, np.unique(blobs[touch])) & dim
    return _reached(dark & ~(dim & ~spared), lumen, voxel_size_um=voxel_size_um,
                    radius_um=radius_um, workers=workers)


def _dim_pockets(reached, lumen, *, image, far, k, voxel_size_um, radius_um, workers):
    """The pockets of ``reached`` that are dim cells (:func:`~.dimcells.dim_pockets`).

    The pockets are the components of ``reached`` outside its opening by a ball
    ``CORE_RATIO`` times the recovery's (the lumen channel's core, the reference),
    not in ``lumen``."""
    core = ball_opening(reached, voxel_size_um=voxel_size_um,
                        radius_um=CORE_RATIO * radius_um, workers=workers)
    pockets = reached & ~core & ~lumen
    if not pockets.any():
        return pockets
    labels, _n = ndi.label(pockets)
    dim = dim_pockets(image, labels, far, core, k, voxel_size_um=voxel_size_um)
    return dim[labels]


def restore_lumen(
    lumen,
    *,
    thresholded,
    sticks,
    restore: bool = True,
    method: str = "ball",
    ball_radius_um: float = 6.0,
    ball_fraction: float | None = None,
    radius_px: int = 7,
    steps: int = 4,
    smooth_sigma_um=(1.5, 0.8, 0.8),
    voxel_size_um=None,
    tissue=None,
    bridge_slices: int = 0,
    image=None,
    dim_sigma: float = 2.5,
    envelope_bridge_um: float = 36.0,
    z_extend_um: float = 4.0,
    at_stack_faces=(True, True),
    bright=None,
    workers: int = 1,
    dim_test: str = "local",
    spare_channel: bool = True,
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
    ball_fraction : float, optional
        Not used here (the pipeline applies it to ``ball_radius_um``).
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
    bridge_slices, image, dim_sigma
        'ball': see :func:`recover_lumen`.
    envelope_bridge_um : float
        'ball': the envelope is also closed across z gaps of up to
        ``ceil(envelope_bridge_um / dz)`` slices that have the lumen at one end (see
        :class:`LumenParams`).
    z_extend_um : float
        'ball': the lumen also grows along z into wide background by up to this many
        um (``ceil(z_extend_um / dz)`` slices; see :func:`recover_lumen`).
    at_stack_faces : (bool, bool)
        'ball': whether the arrays' first and last slices are the stack's (see
        :func:`recover_lumen`).
    bright : ndarray of bool, optional
        'ball': see :func:`recover_lumen`.
    dim_test, spare_channel
        'ball': see :class:`LumenParams`.
    workers : int
        'ball': threads of its 3-D distance transforms (the result does not depend on
        them).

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
        z_extend_slices = int(np.ceil(float(z_extend_um) / float(voxel_size_um[0]) - 1e-9))
        check_positive("restore_lumen", "envelope_bridge_um", envelope_bridge_um,
                       allow_zero=True)
        gap_slices = int(np.ceil(float(envelope_bridge_um) / float(voxel_size_um[0]) - 1e-9))
        return recover_lumen(lum, tissue=tissue, thresholded=thresholded,
                             voxel_size_um=voxel_size_um, ball_radius_um=ball_radius_um,
                             bridge_slices=bridge_slices, lumen_gap_slices=gap_slices,
                             image=image, dim_sigma=dim_sigma,
                             sticks=sticks, z_extend_slices=z_extend_slices,
                             wide_radius_px=radius_px, at_stack_faces=at_stack_faces,
                             bright=bright, workers=workers, dim_test=dim_test,
                             spare_channel=spare_channel)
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
