"""Edges where the wall is: move the masks' boundaries to the half-way intensity.

The threshold edge of a blurred wall is not the wall's edge: a threshold below the
half-way intensity between tissue and background puts the edge outside the tissue (the
outer surface too far out, the lumen too narrow) by a fraction of the blur width, and
the stick filter and the smoothing move it further. For a symmetric blur of a step,
the intensity half-way between the two sides is reached exactly at the step, whatever
the blur's width and whatever the step's height; that is where this stage puts each
surface.

For each slice and each surface (the basal: the boundary of tissue + lumen; the
apical: the boundary of the lumen), with ``g`` the signed in-plane distance of every
pixel to the mask's sub-pixel boundary (um, positive inside the mask; the level set of
the same indicator field the contours use):

1. the tissue level and the dark level are the median intensities (of the
   background-flattened, despeckled image; pixels beside a side of the image that the
   mask reaches left out) at
   ``plateau_um`` from the boundary on either side (for the basal surface the tissue is
   inside the mask, for the apical surface outside it);
2. the *edge profile* is the mean normalised intensity in bins of ``g`` across the
   boundary; the edge is where a straight line fitted to the profile's transition
   (normalised intensity 0.15-0.85, bins weighted by their pixels) crosses the half-way
   level. That is robust to noise, to the few distinct ``g`` values a digital straight
   edge has, and to the tails of the blur (which the background can clip). Where the
   transition has too few bins, the equivalent step (the step with the same integral
   over the ``2 * plateau_um[0]`` um around the boundary) is used. Bins holding fewer
   than a quarter of the mean pixels per bin are left out: along a pixel diagonal the
   boundary's pixels sit at a few distances only, and a handful of pixels from the
   mask's ends at other distances would otherwise set the line;
3. steps 1-2 are done twice, the second time around the edge found the first time (so
   the blur of the edge does not pull the tissue level down);
   its offset ``g*`` is smoothed over neighbouring slices (a running median of
   ``smooth_slices``) and clipped to ``max_shift_um``;
4. the new mask is ``g > g*`` (its boundary moved by ``-g*``), where the wall is bright;
5. the outer surface's dim stretches (dim cells on the surface: no bright tissue near the
   boundary, where steps 1-4 have no evidence) get their own edge, between the dim
   tissue and the background: the step of a two-level fit to the bin medians of the
   profile of the pixels farther than ``dim_margin_um`` from bright tissue (outside: of
   those facing such pixels), from ``dim_reach_um`` outside the boundary to
   ``plateau_um[1]`` inside, pooled over ``smooth_slices`` slices, in slices where the
   dim tissue is measurably brighter than the background (``dim_min_snr``).
   Where the sticks bridged a dim cell by a chord, the boundary lay up to a cell's
   thickness inside the tube there, beyond any window around the boundary.

Because every later product (contours, surfaces, areas, volumes) is computed from the
moved masks, they all agree with each other. Slices with fewer than ``min_pixels``
boundary pixels take the median offset of the stack. On a mask pixel grid a shift
smaller than half a pixel is represented statistically (pixels flip where the
boundary runs obliquely); along rows or columns it is rounded.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._validate import check_ndim, check_positive, check_spacing
from ..errors import ParameterError
from .distance import _plane_distance, ball_closing, ball_opening
from .stream import per_slice

__all__ = ["EdgeParams", "edge_offsets", "refine_edges"]


@dataclass(frozen=True)
class EdgeParams:
    """Parameters of :func:`refine_edges` (field names equal its keywords).

    Attributes
    ----------
    refine : bool
        Move the apical and basal boundaries to the half-way intensity (default True;
        False keeps the threshold edges of the method text).
    band_um : float
        Half-width of the band around the boundary sampled for the profile, um.
    plateau_um : tuple of 2 float
        Distances from the boundary (um) between which the tissue and dark levels are
        read, on either side.
    bin_um : float
        Bin width of the profile, um.
    smooth_slices : int
        Running median of the per-slice offsets over this many slices (odd).
    max_shift_um : float
        Largest move of a boundary, um.
    min_pixels : int
        Fewest boundary-band pixels for a slice to get its own offset.
    outer_closing_um : float
        Before the edges are moved: the outer region (tissue + lumen) is closed by a
        ball of this radius, um (0 = off). Where a dim cell sits on the outer surface
        the sticks bridge it by a chord, a dent in the surface; the closing fills dents
        narrower than the ball's diameter (8 um: a cell is ~9 um, clusters of dim cells
        more) and leaves the convex tube as it is.
    lumen_opening_um : float
        Likewise the lumen is opened by a ball of this radius, um (0 = off): where a dim
        cell sits on the apical surface the lumen restoration bulges into it; the
        opening removes bulges narrower than the ball and keeps a lumen wider than it
        (at most 8 um). The pipeline skips it when the ball's radius is at most two
        slice spacings (on so coarse a grid it shaves the lumen's first and last
        slices).
    opening_fraction : float
        The pipeline opens the lumen by ``min(lumen_opening_um, opening_fraction *
        scale)``, ``scale`` the lumen radius estimated from the restored lumen (0.55).
    support_um : float
        The edge is measured only where bright (thresholded) tissue lies within this
        distance of the boundary (see :func:`edge_offsets`), 1.5 um.
    dim_margin_um : float
        The dim stretches of the outer surface: pixels farther than this from bright
        tissue (on the dark side: those whose nearest tissue-side pixel is) make their
        own edge profile, and the boundary where no bright tissue supports it moves to its
        step (see ``dim_reach_um``), um (3; 0 = off: those stretches stay where the
        sticks left them).
    dim_apical : bool
        The same for the apical surface (default False: where slices cut the apical
        wall obliquely, the wall's blur from the neighbouring slices passes for dim
        tissue and the lumen shrinks).
    dim_min_snr : float
        A slice's dim step counts only when its inner level exceeds its outer level by
        this many standard errors of the difference (6): a dent of background is not
        moved.
    dim_reach_um : float
        How far beyond the boundary the dim stretches' edge is searched, um (10): the
        largest outward move there. The sticks bridge a dim cell on the outer surface by
        a chord, so the boundary can lie a whole cell (the wall's thickness) inside the
        tube there; the edge found (a step between the dim tissue and the background)
        is taken wherever it lies within this reach. Inwards the move stays within
        ``max_shift_um``.
    """

    refine: bool = True
    band_um: float = 5.5
    plateau_um: tuple = (2.5, 5.0)
    bin_um: float = 0.1
    smooth_slices: int = 5
    max_shift_um: float = 2.0
    min_pixels: int = 300
    outer_closing_um: float = 8.0
    lumen_opening_um: float = 8.0
    opening_fraction: float = 0.55
    support_um: float = 1.5
    dim_margin_um: float = 3.0
    dim_apical: bool = False
    dim_min_snr: float = 6.0
    dim_reach_um: float = 10.0

    def __post_init__(self):
        object.__setattr__(self, "plateau_um", tuple(float(v) for v in self.plateau_um))
        _check("EdgeParams", self.band_um, self.plateau_um, self.bin_um, self.smooth_slices,
               self.max_shift_um, self.min_pixels)
        check_positive("EdgeParams", "outer_closing_um", self.outer_closing_um, allow_zero=True)
        check_positive("EdgeParams", "lumen_opening_um", self.lumen_opening_um, allow_zero=True)
        check_positive("EdgeParams", "dim_margin_um", self.dim_margin_um, allow_zero=True)
        check_positive("EdgeParams", "dim_min_snr", self.dim_min_snr, allow_zero=True)
        check_positive("EdgeParams", "dim_reach_um", self.dim_reach_um)


def _check(func, band_um, plateau_um, bin_um, smooth_slices, max_shift_um, min_pixels):
    check_positive(func, "band_um", band_um)
    check_positive(func, "bin_um", bin_um)
    check_positive(func, "max_shift_um", max_shift_um)
    lo, hi = plateau_um
    if not 0 <= lo < hi <= band_um:
        raise ParameterError(
            f"{func}: plateau_um must be (low, high) with 0 <= low < high <= band_um, "
            f"got {plateau_um!r}")
    for name, v in (("smooth_slices", smooth_slices), ("min_pixels", min_pixels)):
        if isinstance(v, bool) or int(v) != v or v < 1:
            raise ParameterError(f"{func}: {name} must be an integer >= 1, got {v!r}")
    if int(smooth_slices) % 2 == 0:
        raise ParameterError(f"{func}: smooth_slices must be odd, got {smooth_slices!r}")


#: Gaussian sigma (pixels) of the indicator whose probit gives the sub-pixel distance.
_PROBIT_SIGMA_PX = 1.5
#: A profile bin counts when it holds at least this share of the mean pixels per bin.
_MIN_BIN_SHARE = 0.25


def _signed_distance(mask, voxel_size_um, cap_um, workers=1):
    """Signed in-plane distance (um, > 0 inside) to each slice's boundary, sub-pixel.

    Near the boundary (within ~2 sigma) it is ``sigma * probit(f)`` of the indicator
    ``f`` blurred by a Gaussian of ``sigma = 1.5`` px, exact for a straight edge (a
    blurred step is the normal CDF of the distance); farther away, the distance to the
    nearest pixel across the boundary minus half a pixel, clipped to ``cap_um``. The
    slices on ``workers`` threads (the same bits on any number).
    """
    import cv2
    from scipy.special import ndtri

    _dz, dy, dx = voxel_size_um
    px = float(np.sqrt(dy * dx))
    sig = _PROBIT_SIGMA_PX
    out = np.empty(mask.shape, np.float32)
    cap = np.float32(cap_um)
    edged = []  # slices with a boundary
    for z in range(mask.shape[0]):
        m = mask[z]
        if not m.any():
            out[z] = -cap
        elif m.all():
            out[z] = cap
        else:
            edged.append(z)

    def near_boundary(i):
        z = edged[i]
        m = np.ascontiguousarray(mask[z])
        # pixel distances to the nearest pixel across the boundary
        d_in, d_out = _plane_distance(m, 1.0, 1.0), _plane_distance(~m, 1.0, 1.0)
        out[z] = np.where(m, d_in - 0.5, 0.5 - d_out) * np.float32(px)
        g = out[z]
        f = cv2.GaussianBlur(m.astype(np.float32), (0, 0), sig, borderType=cv2.BORDER_REPLICATE)
        near = (f > 0.01) & (f < 0.99)
        g[near] = (ndtri(f[near].astype(np.float64)) * sig * px).astype(np.float32)
        np.clip(g, -cap, cap, out=g)

    per_slice(near_boundary, len(edged), workers)
    return out


def _bright_distance(bright, voxel_size_um, workers=1):
    """In-plane distance (um) of each pixel to the nearest bright pixel, per slice
    (float32), and which slices have any bright pixel (the others are not measured);
    the slices on ``workers`` threads."""
    _dz, dy, dx = voxel_size_um
    b = np.asarray(bright, dtype=bool)
    has = b.any(axis=(1, 2))
    d_b = np.zeros(b.shape, np.float32)
    zs = np.flatnonzero(has)

    def plane(i):
        d_b[zs[i]] = _plane_distance(~np.ascontiguousarray(b[zs[i]]), dy, dx)

    per_slice(plane, len(zs), workers)
    return d_b, has


def _equivalent_step(vals, bins, centres, n_bins, lo, hi, tissue_inside):
    """Position of the step equivalent to one slice's edge profile (um, NaN if none).

    The profile is normalised between the dark and tissue levels (medians of the pixels
    ``lo``-``hi`` um on either side of the edge found so far); its integral over the
    ``2 lo`` um across that edge, taken bin by bin (so the pixel density, which varies
    with the boundary's curvature, does not weigh in), equals the distance from the
    window's tissue-side end to the step. For a symmetric blur the step is the
    half-way crossing; as an integral it is far less noisy than the crossing itself.
    Mixtures (dim cells among bright ones) scale the profile and cancel out.
    """
    width = centres[1] - centres[0]
    cnt = np.bincount(bins, minlength=n_bins)
    # bins holding a stray few pixels are left out: where the boundary runs along a
    # pixel diagonal (or a row) its pixels sit at a few distances only, and the
    # handful at other distances (from the ends and bends of the mask) would be most
    # of the bins in the transition and set the line's slope
    full = cnt >= max(1.0, _MIN_BIN_SHARE * cnt.sum() / n_bins)
    at = 0.0
    for _ in range(2):  # the levels are read relative to the edge found so far
        near = np.abs(centres - at)
        tis_side = (centres - at) > 0 if tissue_inside else (centres - at) < 0
        in_t = np.isin(bins, np.flatnonzero(tis_side & (near >= lo) & (near <= hi)))
        in_d = np.isin(bins, np.flatnonzero(~tis_side & (near >= lo) & (near <= hi)))
        if in_t.sum() < 20 or in_d.sum() < 20:
            return np.nan
        tissue, dark = np.median(vals[in_t]), np.median(vals[in_d])
        if not tissue > dark:
            return np.nan
        u = np.clip((vals - dark) / (tissue - dark), -0.5, 1.5)
        tot = np.bincount(bins, weights=u, minlength=n_bins)
        mean = np.interp(centres, centres[full], tot[full] / cnt[full])
        q_t, q_d = mean[tis_side & (near >= lo) & (near <= hi)].mean(), \
            mean[~tis_side & (near >= lo) & (near <= hi)].mean()
        if not q_t > q_d:
            return np.nan
        q = (mean - q_d) / (q_t - q_d)
        win = near < lo
        integral = float(q[win].sum() * width)
        step = at + lo - integral if tissue_inside else at - lo + integral
        # the half-way crossing itself, from a straight line through the transition
        # (0.15 < q < 0.85, bins weighted by their pixels): immune to what happens in
        # the tails, which the integral is not
        mid = win & full & (q > 0.15) & (q < 0.85)
        if np.count_nonzero(mid) >= 3:
            w = cnt[mid].astype(float)
            slope, icpt = np.polyfit(centres[mid], q[mid], 1, w=np.sqrt(w))
            if (slope > 0) == tissue_inside and slope != 0:
                cross = (0.5 - icpt) / slope
                if abs(cross - step) < lo:
                    step = cross
        at = step
        if not np.isfinite(at) or abs(at) > hi:
            return np.nan
    return float(at)


def edge_offsets(image, mask, *, voxel_size_um, tissue_inside: bool, band_um=5.5,
                 plateau_um=(2.5, 5.0), bin_um=0.1, min_pixels=300, distance=None,
                 bright=None, support_um=1.5):
    """Per-slice offset (um) of the half-way intensity from the mask's boundary.

    Parameters
    ----------
    image : (Z, Y, X) ndarray
        Background-flattened, despeckled stack.
    mask : (Z, Y, X) ndarray of bool
        The region whose boundary is measured.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    tissue_inside : bool
        True when the tissue is inside the mask (the outer region), False when it is
        outside (the lumen).
    band_um, plateau_um, bin_um, min_pixels
        As :class:`EdgeParams`.
    distance : (Z, Y, X) ndarray of float32, optional
        The signed distance of the mask (computed when not given).
    bright : (Z, Y, X) ndarray of bool, optional
        The thresholded tissue. When given, the edge is measured only where the wall is
        bright: a pixel on the tissue side is used when it lies within ``support_um`` of
        a bright pixel, one on the dark side when its nearest bright pixel is at most
        ``support_um`` farther than the boundary. Where a dim cell sits on the surface
        (as dark as the background) the boundary runs across it on no intensity
        evidence, and its profile would pull the edge towards the bright tissue.
    support_um : float
        See ``bright``.

    Returns
    -------
    offsets : (Z,) ndarray of float
        Signed distance ``g*`` (um) of the half-way crossing: negative when the edge lies
        outside the mask. NaN where a slice has too few boundary pixels or no crossing.
    counts : (Z,) ndarray of int
        Boundary-band pixels used in each slice.
    """
    func = "edge_offsets"
    img = check_ndim(func, "image", image, 3)
    m = np.asarray(mask, dtype=bool)
    if m.shape != img.shape:
        raise ParameterError(f"{func}: mask shape {m.shape} differs from image {img.shape}")
    voxel = check_spacing(func, "voxel_size_um", voxel_size_um)
    g = _signed_distance(m, voxel, band_um + 1.0) if distance is None else distance
    near_bright = None if bright is None else _bright_distance(bright, voxel)
    return _offsets(img, m, g, near_bright, voxel_size_um=voxel, tissue_inside=tissue_inside,
                    band_um=band_um, plateau_um=plateau_um, bin_um=bin_um,
                    min_pixels=min_pixels, support_um=support_um)


def _drop_touched_sides(sel, plane, edge_px):
    """Clear, in place, ``sel`` within ``edge_px`` of each image side ``plane`` reaches."""
    for side, touched in ((np.s_[:edge_px, :], plane[0].any()),
                          (np.s_[-edge_px:, :], plane[-1].any()),
                          (np.s_[:, :edge_px], plane[:, 0].any()),
                          (np.s_[:, -edge_px:], plane[:, -1].any())):
        if touched:
            sel[side] = False


def _offsets(img, m, g, near_bright, *, voxel_size_um, tissue_inside, band_um, plateau_um,
             bin_um, min_pixels, support_um, workers=1):
    """:func:`edge_offsets` given the signed distance ``g`` and the distance to the
    bright tissue (:func:`_bright_distance`, or None)."""
    voxel = voxel_size_um
    n_bins = int(np.ceil(2 * band_um / bin_um))
    centres = -band_um + (np.arange(n_bins) + 0.5) * bin_um
    lo, hi = plateau_um
    nz = m.shape[0]
    offsets = np.full(nz, np.nan)
    counts = np.zeros(nz, int)
    picked = [None] * nz  # (values, bins) of each slice's profile pixels
    # pixels within a band of a side of the image that the mask reaches are left out:
    # there the boundary is bent by the border (the sticks and the flow see nothing
    # beyond it), and where a wall leaves the field obliquely that bend would pull the
    # measured edge inwards. Sides the mask does not reach keep their pixels, so a wider
    # empty field around the same tube gives the same profile.
    edge = int(np.ceil(float(band_um) / float(min(voxel[1], voxel[2])))) + 2

    def select(z):
        plane = m[z]
        if not plane.any() or plane.all():
            return
        gz = g[z]
        sel = np.abs(gz) < band_um
        _drop_touched_sides(sel, plane, edge)
        n = int(np.count_nonzero(sel))
        counts[z] = n
        if n < min_pixels:
            return
        if near_bright is not None:
            if not near_bright[1][z]:
                return
            d_b = near_bright[0][z]
            t_side = gz > 0 if tissue_inside else gz < 0
            sel &= np.where(t_side, d_b <= support_um, d_b <= np.abs(gz) + support_um)
        vals = img[z][sel].astype(np.float64)
        bins = np.clip(((gz[sel] + band_um) / bin_um).astype(np.int64), 0, n_bins - 1)
        picked[z] = (vals, bins)

    def measure(z):
        if picked[z] is None or picked[z][0].size < min_pixels:
            return
        vals, bins = picked[z]
        offsets[z] = _equivalent_step(vals, bins, centres, n_bins, lo, hi, tissue_inside)

    per_slice(select, nz, workers)
    per_slice(measure, nz, workers)
    return offsets, counts


def _dim_zone(tissue, near_bright, dim_margin_um, voxel_size_um, workers=1):
    """The dim stretches' pixels: on the tissue side, those farther than
    ``dim_margin_um`` from bright tissue; on the dark side, those whose nearest
    tissue-side pixel is (they face a dim stretch, however short). False in slices
    without bright tissue."""
    from scipy import ndimage as ndi

    _dz, dy, dx = voxel_size_um
    d_b, has = near_bright
    zone = np.zeros(tissue.shape, bool)
    todo = np.flatnonzero(has)

    def plane(i):
        z = todo[i]
        t = tissue[z]
        if not t.any() or t.all():
            return
        far = d_b[z] > dim_margin_um
        iy, ix = ndi.distance_transform_edt(~t, sampling=(dy, dx), return_distances=False,
                                            return_indices=True)
        zone[z] = np.where(t, far, far[iy, ix])

    per_slice(plane, len(todo), workers)
    return zone


def _dim_step_offsets(img, m, g, zone, *, voxel_size_um, reach_um, inside_um, min_snr,
                      min_pixels, pool_slices, bin_um=0.25, exclude=None, workers=1):
    """Per-slice offset (um, NaN where none) of the outer surface's dim stretches, found
    as the step of a two-level fit to their profile.

    The profile is that of the dim stretches' pixels (``zone``, :func:`_dim_zone`; ``g``
    positive on the tissue side), from ``reach_um`` outside the boundary to
    ``inside_um`` inside it, pooled over ``pool_slices`` slices. The
    boundary runs there on no evidence (the sticks bridged the dim cells by chords), so
    the dim tissue may reach several um beyond it: no window around the boundary holds
    both its levels. The step is put where splitting the profile's bins into an inner
    and an outer level explains the most of their variance (each bin one value, so the
    many background pixels far out do not outweigh the few near the boundary), and
    counts when the inner level exceeds the outer by ``min_snr`` standard errors of
    the difference (the outer pixels' robust spread). Pixels of ``exclude`` (the lumen,
    for the outer surface: behind a thin wall it is within reach) are left out.
    """
    dz, dy, dx = voxel_size_um
    nz = m.shape[0]
    n_bins = int(np.ceil((reach_um + inside_um) / bin_um))
    offsets = np.full(nz, np.nan)
    picked = [None] * nz

    def select(z):
        plane = m[z]
        if not zone[z].any() or not plane.any() or plane.all():
            return
        gz = g[z]
        sel = (gz > -reach_um) & (gz < inside_um)
        # the image sides the mask reaches are left out (as for the profile)
        _drop_touched_sides(sel, plane, int(np.ceil(reach_um / min(dy, dx))) + 2)
        sel &= zone[z]
        if exclude is not None:
            sel &= ~exclude[z]
        if not sel.any():
            return
        picked[z] = (img[z][sel].astype(np.float64),
                     np.clip(((gz[sel] + reach_um) / bin_um).astype(np.int64), 0, n_bins - 1))

    h = int(pool_slices) // 2
    centres = -reach_um + (np.arange(n_bins) + 0.5) * bin_um

    def measure(z):
        if picked[z] is None:
            return
        parts = [picked[k] for k in range(max(z - h, 0), min(z + h + 1, nz))
                 if picked[k] is not None]
        vals = np.concatenate([p[0] for p in parts])
        if vals.size < min_pixels:
            return
        bins = np.concatenate([p[1] for p in parts])
        cnt = np.bincount(bins, minlength=n_bins)
        full = cnt >= max(3.0, _MIN_BIN_SHARE * cnt.sum() / n_bins)
        if np.count_nonzero(full) < 8:
            return
        # each bin's median (a speck, not bright tissue after despeckling, holds a few
        # pixels of a bin and must not raise its level)
        order = np.lexsort((vals, bins))
        start = np.concatenate([[0], np.cumsum(cnt)[:-1]])
        mean = vals[order][(start + (cnt - 1) // 2)[full]]
        c = centres[full]
        # the split of the bins (outer | inner) with the least within-level variance
        k = np.arange(2, mean.size - 1)  # at least 2 bins on either side
        cs, cs2 = np.cumsum(mean), np.cumsum(mean**2)
        n_out, n_in = k, mean.size - k
        s_out, s_in = cs[k - 1], cs[-1] - cs[k - 1]
        sse = (cs2[-1] - s_out**2 / n_out - s_in**2 / n_in)
        best = int(k[np.argmin(sse)])
        if c[best] - c[best - 1] > 1.0:
            return  # no pixels where the step would be: no evidence of its place
        at = 0.5 * (c[best - 1] + c[best])
        inner, outer = vals[bins >= np.searchsorted(centres, at)], \
            vals[bins < np.searchsorted(centres, at)]
        if inner.size < 20 or outer.size < 20:
            return
        lev_in, lev_out = float(np.median(inner)), float(np.median(outer))
        sd = 1.4826 * float(np.median(np.abs(outer - lev_out)))
        se = sd * np.sqrt(1.0 / inner.size + 1.0 / outer.size)
        if lev_in - lev_out > min_snr * max(se, 1e-12):
            offsets[z] = at

    per_slice(select, nz, workers)
    per_slice(measure, nz, workers)
    return offsets


def _smooth_offsets(offsets, smooth_slices, max_shift_um, fill=True):
    """Running median over slices (NaN-aware), the stack median where none (NaN
    when ``fill`` is False), clipped."""
    out = np.asarray(offsets, float).copy()
    finite = np.isfinite(out)
    if not finite.any():
        return np.zeros_like(out) if fill else np.full_like(out, np.nan)
    fill = float(np.median(out[finite])) if fill else np.nan
    h = int(smooth_slices) // 2
    sm = np.empty_like(out)
    for z in range(len(out)):
        w = out[max(z - h, 0) : z + h + 1]
        w = w[np.isfinite(w)]
        sm[z] = float(np.median(w)) if w.size else fill
    return np.clip(sm, -max_shift_um, max_shift_um)


def _bright_support(g, near_bright, tissue_inside, support_um, workers=1):
    """Where the wall is bright, as :func:`edge_offsets` measures it: a tissue-side pixel
    within ``support_um`` of a bright pixel, a dark-side one whose nearest bright pixel
    is at most ``support_um`` farther than the boundary (False in slices without any)."""
    d_b, has = near_bright
    supp = np.zeros(g.shape, bool)
    todo = np.flatnonzero(has)

    def plane(i):
        z = todo[i]
        t_side = g[z] > 0 if tissue_inside else g[z] < 0
        supp[z] = np.where(t_side, d_b[z] <= support_um, d_b[z] <= np.abs(g[z]) + support_um)

    per_slice(plane, len(todo), workers)
    return supp


def _in_box(op, mask, voxel, radius_um, workers=1):
    """``op`` (a ball opening or closing) on the bounding box of ``mask`` plus a margin."""
    margin = [int(np.ceil(radius_um / v)) + 1 for v in voxel]
    idx = [np.flatnonzero(mask.any(axis=tuple(a for a in range(3) if a != ax)))
           for ax in range(3)]
    box = tuple(slice(max(int(i[0]) - g, 0), min(int(i[-1]) + g + 1, n))
                for i, g, n in zip(idx, margin, mask.shape, strict=True))
    out = np.zeros_like(mask)
    out[box] = op(mask[box], voxel_size_um=voxel, radius_um=radius_um, workers=workers)
    return out


def refine_edges(image, outer, lumen, *, voxel_size_um, refine=True, band_um=5.5,
                 plateau_um=(2.5, 5.0), bin_um=0.1, smooth_slices=5, max_shift_um=2.0,
                 min_pixels=300, outer_closing_um=0.0, lumen_opening_um=0.0,
                 opening_fraction=None, bright=None, support_um=1.5, dim_margin_um=0.0,
                 dim_apical=False, dim_min_snr=6.0, dim_reach_um=10.0, workers=1):
    """Move the basal (outer) and apical (lumen) boundaries to the half-way intensity.

    Parameters
    ----------
    image : (Z, Y, X) ndarray
        Background-flattened, despeckled stack.
    outer, lumen : (Z, Y, X) ndarray of bool
        Tissue + lumen, and the lumen.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    refine, band_um, plateau_um, bin_um, smooth_slices, max_shift_um, min_pixels
        As :class:`EdgeParams`.
    outer_closing_um, lumen_opening_um : float
        As :class:`EdgeParams` (default 0 here: off).
    opening_fraction : float, optional
        Not used here (the caller applies it to ``lumen_opening_um``).
    bright : (Z, Y, X) ndarray of bool, optional
        The thresholded tissue (see :func:`edge_offsets`).
    support_um, dim_margin_um, dim_apical, dim_min_snr, dim_reach_um
        As :class:`EdgeParams` (the dim stretches need ``bright``; default off here).
    workers : int
        Threads for the per-slice work (the result does not depend on them).

    Returns
    -------
    outer, lumen : (Z, Y, X) ndarray of bool
        The moved masks (the lumen kept inside the outer region).
    report : dict
        ``basal_offset_um`` and ``apical_offset_um``: the per-slice shifts applied
        (um, positive = the surface moved outwards, away from the mask's inside for the
        basal surface and into the wall for the apical one), with their medians; with
        the dim stretches, ``basal_dim_offset_um`` (None where a slice's neighbourhood
        has none measured) and ``basal_dim_slices_measured``.

    Examples
    --------
    A blurred bright ring (edges at radius 23.96 and 11.94 px: the equivalent radii
    of its pixels) whose masks were drawn 1 px too wide (outer) and 1 px too narrow
    (lumen):

    >>> from scipy import ndimage as ndi
    >>> yy, xx = np.mgrid[:90, :90]
    >>> r = np.hypot(yy - 44.5, xx - 44.5)
    >>> ring = ((r >= 12) & (r < 24)).astype(float) * 100
    >>> img = np.repeat(ndi.gaussian_filter(ring, 0.6)[None], 3, axis=0)
    >>> outer = np.repeat((r < 25)[None], 3, axis=0); lumen = np.repeat((r < 11)[None], 3, axis=0)
    >>> o, l, rep = refine_edges(img, outer, lumen, voxel_size_um=(1, 1, 1), min_pixels=50)
    >>> [round(float(np.sqrt(m[1].sum() / np.pi)), 1) for m in (outer, o, lumen, l)]
    [25.1, 24.0, 11.1, 11.9]
    """
    func = "refine_edges"
    img = check_ndim(func, "image", image, 3)
    o = np.asarray(outer, dtype=bool)
    lum = np.asarray(lumen, dtype=bool)
    voxel = check_spacing(func, "voxel_size_um", voxel_size_um)
    _check(func, band_um, tuple(plateau_um), bin_um, smooth_slices, max_shift_um, min_pixels)
    if not refine or not o.any():
        return o.copy(), lum.copy(), {"refined": False}
    report = {"refined": True}
    if outer_closing_um > 0:
        o = _in_box(ball_closing, o, voxel, outer_closing_um, workers)
    if lumen_opening_um > 0 and lum.any():
        lum = _in_box(ball_opening, lum, voxel, lumen_opening_um, workers) & o
    kw = dict(voxel_size_um=voxel, band_um=band_um, plateau_um=tuple(plateau_um),
              bin_um=bin_um, min_pixels=min_pixels)
    cap = float(band_um) + 1.0
    # the distance to the bright tissue, once for both surfaces
    near_bright = None if bright is None else _bright_distance(bright, voxel, workers)
    new = {}
    for name, mask, tissue_inside in (("basal", o, True), ("apical", lum, False)):
        if not mask.any():
            new[name] = mask.copy()
            continue
        dim_here = (near_bright is not None and dim_margin_um > 0
                    and (tissue_inside or dim_apical))
        reach = float(dim_reach_um)
        g_far = _signed_distance(mask, voxel, max(cap, reach + 1.0) if dim_here else cap,
                                 workers)
        g = np.clip(g_far, -cap, cap) if dim_here else g_far
        raw, counts = _offsets(img, mask, g, near_bright, tissue_inside=tissue_inside,
                               support_um=support_um, workers=workers, **kw)
        shift = _smooth_offsets(raw, smooth_slices, max_shift_um)
        moved = g > shift[:, None, None].astype(np.float32)
        if near_bright is not None:
            # move the boundary only where the wall is bright (as measured)
            supp = _bright_support(g, near_bright, tissue_inside, support_um, workers)
            kept = mask
            if dim_here:
                # the dim stretches: their own edge, the step between the dim tissue and
                # the background, searched up to ``reach`` um beyond the boundary (slices
                # whose neighbourhood has none measured: kept)
                sign = np.float32(1.0 if tissue_inside else -1.0)
                zone = _dim_zone(mask if tissue_inside else ~mask, near_bright,
                                 dim_margin_um, voxel, workers)
                raw_d = _dim_step_offsets(
                    img, mask, g_far * sign, zone, voxel_size_um=voxel, reach_um=reach,
                    inside_um=float(plateau_um[1]), min_snr=dim_min_snr,
                    min_pixels=min_pixels, pool_slices=smooth_slices,
                    exclude=lum if tissue_inside else ~o, workers=workers)
                shift_d = np.clip(_smooth_offsets(raw_d, smooth_slices, np.inf, fill=False),
                                  -reach, max_shift_um) * float(sign)
                has_d = np.isfinite(shift_d)
                if has_d.any():
                    kept = mask.copy()
                    zs = np.flatnonzero(has_d)
                    kept[zs] = np.where(np.abs(g_far[zs]) < reach + 0.5,
                                        g_far[zs] > shift_d[zs, None, None].astype(np.float32),
                                        mask[zs])
                del zone
                report[f"{name}_dim_offset_um"] = [
                    round(-float(v), 4) if np.isfinite(v) else None for v in shift_d]
                report[f"{name}_dim_slices_measured"] = int(np.count_nonzero(np.isfinite(raw_d)))
            moved = np.where(supp, moved, kept)
        new[name] = moved
        # report outward moves of the surface: -shift for both (g > 0 inside the mask)
        report[f"{name}_offset_um"] = [round(-float(v), 4) for v in shift]
        report[f"{name}_offset_median_um"] = float(-np.median(shift))
        report[f"{name}_slices_measured"] = int(np.count_nonzero(np.isfinite(raw)))
    outer_new = new["basal"] | new["apical"]
    return outer_new, new["apical"] & outer_new, report
