"""Dim cells: dark tissue told from the empty lumen and the exterior by its local mean.

A dim cell is dark in the threshold mask, a little brighter than the background
(0.02-0.1 of the wall's brightness in our stacks, less than the noise of one voxel).
Under noise no single voxel shows it, the mean of the dark voxels around it does: the
mean of 50-120 voxels has a tenth of the noise or less. :func:`dark_window_mean` is that mean, over
the dark voxels more than ``DIM_MARGIN_UM`` from bright tissue and specks (beside a
bright wall, and above or below one, the blur raises the dark side), in a 6 um square
of the voxel's slice (81 voxels at 0.8 um pixels, 49 at 1 um).

Two stages read it. The lumen recovery (:func:`~.lumen.recover_lumen`) keeps dim cells
on the apical surface out of the lumen: :func:`dim_above_lumen` judges each window mean
under the noise measured in the same window (it holds when the noise grows with the
brightness), :func:`dim_pockets` each pocket the recovery's balls bulge into as a whole.
:func:`dim_cells_outside` puts dim cells on the
outer surface back into the tube: where a cluster of them sits on the wall the stick
filter bridges it by chords, a dent in the outer surface wider than the closing ball of
the edge stage (the tube's wall volume was 3-5 % low on stacks with 20-30 % dim cells).
Only voxels measurably brighter than the background around the tube are added, so no
tissue is made from background.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi

from .._validate import check_positive
from .distance import ball_closing, ball_opening, distance_inside_um

__all__ = ["DIM_TESTS", "DimCellParams", "above_reference", "bright_distance_um",
           "dark_window_mean", "dim_above_lumen", "dim_cells_outside", "dim_interface",
           "dim_pockets", "far_from_bright", "median_dim_test"]

#: Choices of ``LumenParams.dim_test``: the dark-voxel window mean against its local
#: noise (default), the 5 x 5 in-plane median, or the window mean against the lumen's
#: spread.
DIM_TESTS = ("local", "median", "mean")

#: Dim voxels closer than this to bright tissue (um) are not judged: the blur of a
#: bright wall raises the dark voxels beside it.
DIM_MARGIN_UM = 2.0
#: Dim voxels count only in blobs that hold a ball of this radius (um): single voxels
#: above the level are noise.
DIM_BLOB_UM = 1.5
#: The blur of a two-photon stack is about this many times longer in z than in-plane:
#: distances in z count this much less towards ``DIM_MARGIN_UM``.
Z_BLUR_RATIO = 2.0
#: Half-width (um) of the in-plane window of the local mean.
DIM_WINDOW_UM = 3.0
#: :func:`dim_interface`: voxels this close (um) to bright tissue are not averaged (the
#: blur there depends on the neighbour's own brightness).
INTERFACE_NEAR_UM = 1.0
#: Bins (um) of the core lumen's rise with the distance from bright tissue.
PROFILE_BIN_UM = 0.25
_PROFILE_MIN = 50
#: The exterior reference: dark voxels this far (um) beyond the closed outer region.
_SHELL_UM = 10.0


@dataclass(frozen=True)
class DimCellParams:
    """Parameters of :func:`dim_cells_outside` (the pipeline's ``dim_cells``).

    Attributes
    ----------
    outer_reach_um : float
        Dim cells are looked for in the dents of the outer region that a ball of this
        radius closes, um (0 = off, the default; 20 is the measured setting, see
        ``docs/method.md``). Larger than the edge stage's closing ball (8 um), which
        fills only dents narrower than a dim cell or two.
    sigma : float
        A dark voxel is dim tissue when its local mean exceeds the exterior's by this
        many robust standard deviations of the exterior's local means (2.5).
    """

    outer_reach_um: float = 0.0
    sigma: float = 2.5

    def __post_init__(self):
        check_positive("DimCellParams", "outer_reach_um", self.outer_reach_um, allow_zero=True)
        check_positive("DimCellParams", "sigma", self.sigma)


def median_dim_test(image, lumen, k):
    """Voxels whose 5 x 5 in-plane median is ``k`` robust sigmas above the lumen's.

    The earlier dim-cell test of the lumen recovery (``LumenParams.dim_test='median'``):
    a bright wall next to the lumen does not raise a median beyond a pixel or two from
    the wall, while a dim cell does; 25 voxels, though, show a dim cell only when it is
    brighter than the lumen by about the noise of one voxel. The lumen's level and
    spread are those of the medians inside ``lumen``.
    """
    import cv2

    med = np.empty(image.shape, np.float32)
    for z in range(image.shape[0]):
        med[z] = cv2.medianBlur(np.ascontiguousarray(image[z], dtype=np.float32), 5)
    vals = med[lumen]
    if vals.size < 100:
        return np.zeros(image.shape, bool)
    level = float(np.median(vals))
    spread = 1.4826 * float(np.median(np.abs(vals - level)))
    return med > level + k * max(spread, 1e-6)


def bright_distance_um(bright, *, voxel_size_um, workers: int = 1) -> np.ndarray:
    """Distance (um) of each voxel from the nearest ``bright`` voxel, z distances divided
    by ``Z_BLUR_RATIO`` (the blur of a bright wall above or below reaches farther than
    beside it), capped at ``DIM_MARGIN_UM + 1``; 0 on bright voxels.

    Examples
    --------
    >>> b = np.zeros((5, 1, 9), bool); b[2, 0, 0] = True
    >>> d = bright_distance_um(b, voxel_size_um=(2.0, 1.0, 1.0))
    >>> float(d[2, 0, 0]), float(d[2, 0, 2]), float(d[3, 0, 0]), float(d[2, 0, 8])
    (0.0, 2.0, 1.0, 3.0)
    """
    dz, dy, dx = (float(v) for v in voxel_size_um)
    return distance_inside_um(~np.asarray(bright, dtype=bool),
                              voxel_size_um=(dz / Z_BLUR_RATIO, dy, dx),
                              cap_um=DIM_MARGIN_UM + 1.0, workers=workers)


def far_from_bright(bright, *, voxel_size_um, workers: int = 1) -> np.ndarray:
    """Voxels more than ``DIM_MARGIN_UM`` from every ``bright`` voxel
    (:func:`bright_distance_um`)."""
    return bright_distance_um(bright, voxel_size_um=voxel_size_um,
                              workers=workers) > DIM_MARGIN_UM


def dark_window_mean(image, weights, *, voxel_size_um):
    """Mean of ``image`` over the ``weights`` voxels in a window around each voxel.

    The window is ``2 * DIM_WINDOW_UM`` um wide (at least 5 pixels) in the voxel's own
    slice: across slices the blur is longer, and a window spanning them would give the
    lumen beside a dim cell above or below it the dim cell's mean.

    Parameters
    ----------
    image : (Z, Y, X) ndarray
        Background-flattened stack.
    weights : (Z, Y, X) ndarray of bool
        The voxels averaged (the dark voxels away from bright tissue).
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.

    Returns
    -------
    mean : (Z, Y, X) ndarray of float32
        The local mean (0 where the window holds none of ``weights``).
    fill : (Z, Y, X) ndarray of float32
        The fraction of the window's voxels that are ``weights`` voxels (the mean's
        variance is inversely proportional to it).

    Examples
    --------
    >>> img = np.zeros((5, 20, 20), np.float32); img[:, :, 10:] = 1.0
    >>> mean, fill = dark_window_mean(img, np.ones(img.shape, bool),
    ...                               voxel_size_um=(2.0, 1.0, 1.0))
    >>> float(mean[2, 10, 2]), float(mean[2, 10, 17]), float(fill.min())
    (0.0, 1.0, 1.0)
    """
    size = tuple(2 * h + 1 for h in window_half(voxel_size_um))
    w = np.asarray(weights, dtype=np.float32)
    num = ndi.uniform_filter(np.asarray(image, dtype=np.float32) * w, size=size, mode="nearest")
    fill = ndi.uniform_filter(w, size=size, mode="nearest")
    mean = np.where(fill > 1e-3, num / np.maximum(fill, np.float32(1e-3)), np.float32(0))
    return mean.astype(np.float32, copy=False), fill


def dim_above_lumen(image, dark, far, reference, k, *, voxel_size_um) -> np.ndarray:
    """Dark voxels whose local mean exceeds the lumen's by ``k`` of its own deviations.

    The lumen recovery's default dim-cell test (``LumenParams.dim_test='local'``). The
    mean is :func:`dark_window_mean` over ``dark & far`` voxels; its deviation is that
    of a mean of the window's voxels under the noise measured in the same window (their
    variance over their number), plus the spread of the ``reference`` (lumen) voxels'
    means that the noise does not explain (blur and background left in the lumen).
    Where the noise grows with the brightness (photon counting: a Poisson variance
    equal to the mean) a brighter window gets the larger deviation it has, so the
    tails of a bright wall's blur in the lumen are not taken for dim cells; a window
    holding few voxels gets a larger one too. The local variance is never taken below
    the lumen's median (the darkest voxels are the least noisy ones; a window of a
    dozen voxels may happen to vary little).

    Parameters
    ----------
    image : (Z, Y, X) ndarray
        Background-flattened stack.
    dark, far : (Z, Y, X) ndarray of bool
        The dark voxels, and those far from bright tissue (:func:`far_from_bright`);
        only ``dark & far`` voxels are averaged and judged.
    reference : (Z, Y, X) ndarray of bool
        The classified lumen (the level and its spread).
    k : float
        Deviations above the lumen's level.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.

    Returns
    -------
    (Z, Y, X) ndarray of bool
        All False when fewer than 100 reference voxels are judged (their window at
        least a quarter full).

    Examples
    --------
    Lumen (0) beside a dim patch (0.05 above it) under Poisson noise of 60 photons
    at full scale: the patch is found and no lumen voxel is taken for it.

    >>> rng = np.random.default_rng(1)
    >>> clean = np.full((3, 40, 80), 0.005, np.float32); clean[:, :, 50:] += 0.05
    >>> img = rng.poisson(clean * 60) / np.float32(60)
    >>> ref = np.zeros(img.shape, bool); ref[:, :, :40] = True
    >>> on = np.ones(img.shape, bool)
    >>> dim = dim_above_lumen(img, on, on, ref, 2.5, voxel_size_um=(2.0, 1.0, 1.0))
    >>> bool(dim[:, 5:35, 55:75].mean() > 0.9), bool(dim[:, :, :40].mean() < 0.01)
    (True, True)
    """
    w = np.asarray(dark, dtype=bool) & np.asarray(far, dtype=bool)
    img = np.asarray(image, dtype=np.float32)
    mean, fill = dark_window_mean(img, w, voxel_size_um=voxel_size_um)
    mean2, _ = dark_window_mean(img * img, w, voxel_size_um=voxel_size_um)
    var = np.maximum(mean2 - mean * mean, np.float32(0))
    del mean2
    judged = w & (fill > 0.25)
    ref = np.asarray(reference, dtype=bool) & judged
    vals = mean[ref]
    if vals.size < 100:
        return np.zeros(mean.shape, bool)
    n_window = float(np.prod([2 * h + 1 for h in window_half(voxel_size_um)]))
    count = np.maximum(fill, np.float32(1e-3)) * np.float32(n_window)
    var = np.maximum(var, np.float32(np.median(var[ref])))
    se2 = var / count
    del var, count
    level = float(np.median(vals))
    spread2 = (1.4826 * float(np.median(np.abs(vals - level)))) ** 2
    extra2 = max(spread2 - float(np.median(se2[ref])), 0.0)
    limit = np.float32(k) * np.sqrt(se2 + np.float32(extra2))
    return judged & (mean - np.float32(level) > limit)


def dim_pockets(image, labels, far, core, k, *, voxel_size_um, min_voxels=20):
    """Labels of the pockets whose mean exceeds the lumen's around them by ``k`` deviations.

    A window of 50-80 voxels sees a dim cell only when it is brighter than the lumen by
    about a third of the noise; a pocket the lumen balls bulge into holds hundreds of
    voxels, and its mean sees a tenth of the noise. Each pocket's mean over its ``far``
    voxels is compared with the mean of the ``core`` lumen's ``far`` voxels around it
    (a window ``6 * DIM_WINDOW_UM`` wide in each slice, averaged over the pocket: the
    level of the lumen next to it, whatever the background left elsewhere); its
    deviation is that of a mean of so many voxels under the pocket's own noise (never
    below the core's), plus the spread of the core's window means that the noise
    does not explain.

    Parameters
    ----------
    image : (Z, Y, X) ndarray
        Background-flattened stack.
    labels : (Z, Y, X) ndarray of int
        The pockets, labelled 1..n (0 = none).
    far : (Z, Y, X) ndarray of bool
        The voxels far from bright tissue (:func:`far_from_bright`): the only ones
        averaged.
    core : (Z, Y, X) ndarray of bool
        The lumen no dim cell can be (the reference).
    k : float
        Deviations.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    min_voxels : int
        Pockets with fewer ``far`` voxels are not judged.

    Returns
    -------
    dim : (n + 1,) ndarray of bool
        True for the labels of dim pockets (``dim[0]`` False).
    """
    img = np.asarray(image, dtype=np.float32)
    lab = np.asarray(labels)
    n = int(lab.max()) if lab.size else 0
    out = np.zeros(n + 1, bool)
    ref = np.asarray(core, dtype=bool) & np.asarray(far, dtype=bool)
    if n == 0 or np.count_nonzero(ref) < 100:
        return out
    # the lumen's level around each voxel, from the core far from bright tissue
    half = window_half(voxel_size_um)
    level = core_level(img, ref, voxel_size_um=voxel_size_um)
    # noise and window-scale spread of the core
    mean, wfill = dark_window_mean(img, ref, voxel_size_um=voxel_size_um)
    mean2, _ = dark_window_mean(img * img, ref, voxel_size_um=voxel_size_um)
    judged = ref & (wfill > 0.25)
    var_core = float(np.median(np.maximum(mean2 - mean * mean, 0)[judged])) \
        if judged.any() else float(np.var(img[ref]))
    n_window = float(np.prod([2 * h + 1 for h in half]))
    spread = mean[judged] - level[judged]
    spread = spread[np.isfinite(spread)]
    extra2 = 0.0
    if spread.size >= 100:
        s2 = (1.4826 * float(np.median(np.abs(spread - np.median(spread))))) ** 2
        se2 = var_core / (float(np.median(wfill[judged])) * n_window)
        extra2 = max(s2 - se2, 0.0)
    del mean, mean2, wfill, judged
    sel = (lab > 0) & np.asarray(far, dtype=bool) & np.isfinite(level)
    vals = img[sel]
    li = lab[sel]
    cnt = np.bincount(li, minlength=n + 1).astype(float)
    tot = np.bincount(li, weights=vals, minlength=n + 1)
    tot2 = np.bincount(li, weights=vals.astype(np.float64) ** 2, minlength=n + 1)
    lev = np.bincount(li, weights=level[sel], minlength=n + 1)
    ok = cnt >= max(int(min_voxels), 2)
    c = np.maximum(cnt, 1.0)
    m = tot / c
    var = np.maximum(tot2 / c - m * m, var_core)
    dev = np.sqrt(var / c + extra2)
    out = ok & (m - lev / c > k * dev)
    out[0] = False
    return out


def core_level(image, reference, *, voxel_size_um) -> np.ndarray:
    """The mean of ``image`` over the ``reference`` voxels around each voxel, in-plane.

    The window spans three dark windows each way in y and x (``6 h + 1`` pixels,
    ``h`` from :func:`window_half`) and one slice in z, so the level follows a
    background that changes across the field without mixing slices.

    Parameters
    ----------
    image : ndarray, float (Z, Y, X)
        Intensities (image units).
    reference : ndarray, bool (Z, Y, X)
        The voxels whose level is wanted (e.g. the core lumen far from bright tissue).
    voxel_size_um : tuple of float
        (z, y, x) voxel size (um).

    Returns
    -------
    ndarray, float32 (Z, Y, X)
        The local mean (image units); NaN where no reference voxel lies in the window.

    Examples
    --------
    >>> img = np.zeros((1, 40, 40), np.float32); img[:, :, 20:] = 2.0
    >>> ref = np.zeros(img.shape, bool); ref[:, :, :10] = True
    >>> lev = core_level(img, ref, voxel_size_um=(2.0, 0.8, 0.8))
    >>> float(lev[0, 20, 5]), bool(np.isnan(lev[0, 20, 39]))
    (0.0, True)
    """
    half = window_half(voxel_size_um)
    size = (1, 6 * half[1] + 1, 6 * half[2] + 1)
    w = np.asarray(reference, dtype=bool).astype(np.float32)
    img = np.asarray(image, dtype=np.float32)
    num = ndi.uniform_filter(img * w, size=size, mode="nearest")
    fill = ndi.uniform_filter(w, size=size, mode="nearest")
    return np.where(fill > 1e-3, num / np.maximum(fill, np.float32(1e-3)), np.nan)


def _blur_rise(image, level, near_um, core):
    """The rise of the core lumen above its level with the distance from bright tissue.

    Returns a function of the distance (um): the median of ``image - level`` over the
    ``core`` voxels in each bin of ``PROFILE_BIN_UM`` between ``INTERFACE_NEAR_UM`` and
    ``DIM_MARGIN_UM`` (a bin holding fewer than ``_PROFILE_MIN`` voxels takes the value
    of the bin beyond it), 0 beyond ``DIM_MARGIN_UM``.
    """
    edges = np.arange(INTERFACE_NEAR_UM, DIM_MARGIN_UM + 1e-6, PROFILE_BIN_UM)
    nb = len(edges) - 1
    sel = core & (near_um > INTERFACE_NEAR_UM) & (near_um <= DIM_MARGIN_UM) & np.isfinite(level)
    d = near_um[sel]
    r = image[sel] - level[sel]
    b = np.clip(np.searchsorted(edges, d, side="left") - 1, 0, nb - 1)
    rise = np.zeros(nb + 1, np.float32)  # the last entry: beyond DIM_MARGIN_UM
    for i in range(nb - 1, -1, -1):
        ri = r[b == i]
        rise[i] = float(np.median(ri)) if ri.size >= _PROFILE_MIN else rise[i + 1]

    def at(dist):
        i = np.clip(np.searchsorted(edges, dist, side="left") - 1, 0, nb - 1)
        return np.where(dist > DIM_MARGIN_UM, np.float32(0), rise[i])

    return at


def window_half(voxel_size_um):
    """Half-sizes (z, y, x) of the window of :func:`dark_window_mean`, voxels.

    Examples
    --------
    >>> window_half((2.0, 0.8, 0.8)), window_half((3.0, 1.0, 1.0))
    ((0, 4, 4), (0, 3, 3))
    """
    _dz, dy, dx = (float(v) for v in voxel_size_um)
    return (0, max(2, int(round(DIM_WINDOW_UM / dy))), max(2, int(round(DIM_WINDOW_UM / dx))))


def above_reference(mean, fill, reference, k) -> np.ndarray:
    """Voxels whose local mean exceeds the ``reference`` voxels' by ``k`` deviations.

    The deviation of a voxel's mean is the robust standard deviation of the reference
    voxels' means scaled by ``sqrt(f_ref / f)``, with ``f`` the voxel's window fill and
    ``f_ref`` the reference's median fill: a mean over fewer voxels is noisier (a thin
    sliver of lumen beside the wall would otherwise pass for a dim cell). Voxels whose
    window is less than a quarter full are not judged. All False when fewer than 100
    reference voxels are judged.
    """
    judged = fill > 0.25
    ref = reference & judged
    vals = mean[ref]
    if vals.size < 100:
        return np.zeros(mean.shape, bool)
    level = float(np.median(vals))
    spread = 1.4826 * float(np.median(np.abs(vals - level)))
    f_ref = float(np.median(fill[ref]))
    limit = k * max(spread, 1e-6) * np.sqrt(f_ref / np.maximum(fill, np.float32(1e-3)))
    return judged & (mean - level > limit)


def _coarse_grid(mask, voxel_size_um):
    """``mask`` on a grid of ~2 um pixels (a coarse pixel is set when any of its fine
    ones is), its voxel size, and the function that repeats a coarse mask back."""
    dz, dy, dx = (float(v) for v in voxel_size_um)
    fy, fx = max(1, int(2.0 // dy)), max(1, int(2.0 // dx))
    nz, ny, nx = mask.shape
    py, px = (-ny) % fy, (-nx) % fx
    o = np.pad(mask, ((0, 0), (0, py), (0, px)), mode="edge") if (py or px) else mask
    coarse = o.reshape(nz, o.shape[1] // fy, fy, o.shape[2] // fx, fx).any(axis=(2, 4))

    def fine(m):
        return np.repeat(np.repeat(m, fy, axis=1), fx, axis=2)[:, :ny, :nx]

    return coarse, (dz, dy * fy, dx * fx), fine


def _closing_and_shell(outer, voxel_size_um, reach_um, workers=1):
    """The closing of ``outer`` by a ball of ``reach_um`` and the shell ``_SHELL_UM``
    beyond it, computed on a grid of ~2 um pixels (a 20 um ball needs no finer one;
    the dents are judged voxel by voxel afterwards) and repeated back."""
    coarse, vc, fine = _coarse_grid(outer, voxel_size_um)
    closed = ball_closing(coarse, voxel_size_um=vc, radius_um=reach_um, workers=workers)
    d = distance_inside_um(~closed, voxel_size_um=vc, cap_um=_SHELL_UM + 1.0, workers=workers)
    shell = (d > 0) & (d <= _SHELL_UM)
    return fine(closed) | outer, fine(shell) & ~outer


def dim_cells_outside(outer, *, image, bright, voxel_size_um, outer_reach_um=20.0,
                      sigma=2.5, workers=1):
    """Dim tissue in the dents of the outer region, to be added to it.

    Parameters
    ----------
    outer : (Z, Y, X) ndarray of bool
        The tube's outer region (tissue + lumen).
    image : (Z, Y, X) ndarray
        Background-flattened stack.
    bright : (Z, Y, X) ndarray of bool
        The threshold mask with its specks (bright voxels of any object).
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    outer_reach_um, sigma : float
        As :class:`DimCellParams`.
    workers : int
        Threads of the 3-D distance transforms (the result does not depend on them).

    Returns
    -------
    added : (Z, Y, X) ndarray of bool
        Dark voxels outside ``outer`` inside its closing by a ball of
        ``outer_reach_um``, in blobs (holding a ball of ``DIM_BLOB_UM``) whose local
        mean (:func:`dark_window_mean`) exceeds that of the exterior around the tube
        (``_SHELL_UM`` beyond the closing) by ``sigma`` robust standard deviations,
        each grown by ``DIM_MARGIN_UM + 1`` um within the dents (its voxels near the
        bright wall) and joined to ``outer``. Empty when off or when none.

    Examples
    --------
    A slab of bright tissue with a 16 x 16 voxel dent holding a dim cell (0.05 above
    the background, under noise 0.05) and an equal dent holding background:

    >>> rng = np.random.default_rng(0)
    >>> img = rng.normal(0, 0.05, (30, 40, 70)).astype(np.float32)
    >>> outer = np.zeros(img.shape, bool); outer[:, :20] = True; img[:, :20] = 1.0
    >>> cell = rng.normal(0.05, 0.05, (16, 16, 16))
    >>> outer[8:24, 4:20, 10:26] = False; img[8:24, 4:20, 10:26] = cell  # a dim cell
    >>> outer[8:24, 4:20, 44:60] = False; img[8:24, 4:20, 44:60] = cell - 0.05  # none
    >>> added = dim_cells_outside(outer, image=img, bright=img > 0.5,
    ...                           voxel_size_um=(1.0, 1.0, 1.0), outer_reach_um=12.0)
    >>> bool(added[8:24, 4:20, 10:26].mean() > 0.6), int(added[:, :, 40:].sum())
    (True, 0)
    """
    o = np.asarray(outer, dtype=bool)
    out = np.zeros(o.shape, bool)
    if outer_reach_um <= 0 or not o.any():
        return out
    lit = np.asarray(bright, dtype=bool)
    closed, shell = _closing_and_shell(o, voxel_size_um, float(outer_reach_um), workers)
    dents = closed & ~o & ~lit
    if not dents.any():
        return out
    far = far_from_bright(lit, voxel_size_um=voxel_size_um, workers=workers)
    shell &= ~lit & far
    mean, fill = dark_window_mean(image, ~o & ~lit & far, voxel_size_um=voxel_size_um)
    dim = above_reference(mean, fill, shell, sigma) & dents & far
    del mean, fill, shell
    dim = ball_opening(dim, voxel_size_um=voxel_size_um, radius_um=DIM_BLOB_UM,
                       workers=workers)
    if not dim.any():
        return out
    near = distance_inside_um(~dim, voxel_size_um=voxel_size_um, cap_um=DIM_MARGIN_UM + 2.0,
                              workers=workers) <= DIM_MARGIN_UM + 1.0
    grown = dim | (near & dents)
    labels, n = ndi.label(grown)
    touch = ndi.binary_dilation(o, structure=ndi.generate_binary_structure(3, 1)) & grown
    keep = np.zeros(n + 1, bool)
    keep[np.unique(labels[touch])] = True
    keep[0] = False
    return keep[labels]


#: :func:`dim_interface`: the lumen side of a dim interface is judged this deep, px.
INTERFACE_DEPTH_PX = 3
#: :func:`dim_interface`: the stretch of an interface pooled around each voxel: this
#: wide in-plane (um, about a cell) and ``INTERFACE_SLICES`` slices deep.
INTERFACE_WINDOW_UM = 18.0
INTERFACE_SLICES = 5


def dim_interface(reached, dark, image, near_um, core, k, *, voxel_size_um,
                  min_voxels: int = 10) -> np.ndarray:
    """The voxels of the recovered lumen that belong to the dim cells beside it.

    A dim cell against the lumen shows no edge in the threshold mask: the balls of the
    recovery bulge into it, and a window mean straddling the two sees half the cell's
    contrast, so the skin of the cell beside the lumen (1-2 px) passed for lumen (2.3-4.7 %
    of the lumen's voxels on tubes with 26-30 % dim cells at 1 x 3 and 0.8 x 2 um
    voxels: most of their lumen volume excess). Here the edge
    between the two is placed where the intensity is half-way between the lumen's
    level and the cell's, measured on profiles across the interface pooled over the
    stretch of it around each voxel.

    The unreached dark voxels of the envelope (``dark & ~reached``: dim cells, flagged
    or not, and lumen the balls did not reach) are the other side. Each voxel within
    ``INTERFACE_DEPTH_PX`` pixels of the interface, in its slice, has a coordinate
    across it (its in-plane distance to the other side less half a pixel: negative in
    the lumen, positive beyond). Voxels closer than ``INTERFACE_NEAR_UM`` to bright
    tissue are not used; each value is the image less the core lumen's level around it
    and less the rise the blur gives the core lumen at its distance from bright tissue
    (the median of the core's values in bins of ``PROFILE_BIN_UM``). Around each voxel
    (``INTERFACE_WINDOW_UM`` in-plane, ``INTERFACE_SLICES`` slices) the far side's
    mean ``D`` must exceed the lumen's level by ``k`` deviations of that mean (a dim
    cell, not lumen the balls missed); then, from the interface into the lumen, each
    1-px band of coordinates whose mean in the same window exceeds ``D / 2`` is the
    cell's, up to the first that does not.

    Parameters
    ----------
    reached : (Z, Y, X) ndarray of bool
        The recovered lumen.
    dark : (Z, Y, X) ndarray of bool
        The dark voxels of the envelope (the lumen, dim cells).
    image : (Z, Y, X) ndarray
        Background-flattened stack.
    near_um : (Z, Y, X) ndarray of float
        Distance from bright tissue (:func:`bright_distance_um`).
    core : (Z, Y, X) ndarray of bool
        The lumen no dim cell can be (its level is the reference).
    k : float
        Deviations.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    min_voxels : int
        A window needs this many voxels beyond the interface and in each band.

    Returns
    -------
    (Z, Y, X) ndarray of bool
        Voxels of ``reached`` to take out of the lumen (empty when none).

    Examples
    --------
    A lumen (level 0) beside a dim cell 0.04 above it (noise 0.04) into which the
    lumen reaches 2 px too far: those 2 px go back to the cell, none beyond.

    >>> rng = np.random.default_rng(2)
    >>> img = rng.normal(0, 0.04, (4, 40, 60)).astype(np.float32)
    >>> img[:, :, 30:] += 0.04                                    # the cell: x >= 30
    >>> reached = np.zeros(img.shape, bool); reached[:, :, :32] = True
    >>> dark = np.ones(img.shape, bool)
    >>> near = np.full(img.shape, 3.0, np.float32)
    >>> core = np.zeros(img.shape, bool); core[:, :, :28] = True
    >>> out = dim_interface(reached, dark, img, near, core, 2.5,
    ...                     voxel_size_um=(2.0, 1.0, 1.0))
    >>> bool(out[:, :, 30:32].mean() > 0.9), int(out[:, :, :30].sum())
    (True, 0)
    """
    r = np.asarray(reached, dtype=bool)
    beyond = np.asarray(dark, dtype=bool) & ~r
    out = np.zeros(r.shape, bool)
    if not beyond.any() or not r.any():
        return out
    _dz, dy, dx = (float(v) for v in voxel_size_um)
    px = float(np.sqrt(dy * dx))
    img = np.asarray(image, dtype=np.float32)
    near = np.asarray(near_um, dtype=np.float32)
    ref = np.asarray(core, dtype=bool) & (near > DIM_MARGIN_UM)
    if np.count_nonzero(ref) < 100:
        return out
    # the level of the core lumen around each voxel and the blur's rise near bright tissue
    level = core_level(img, ref, voxel_size_um=voxel_size_um)
    rise = _blur_rise(img, level, near, np.asarray(core, dtype=bool))
    # in-plane coordinates across the interface
    depth = INTERFACE_DEPTH_PX
    coord = np.full(r.shape, np.nan, np.float32)
    for z in range(r.shape[0]):
        if not beyond[z].any() or not r[z].any():
            continue
        d_l = ndi.distance_transform_edt(~beyond[z], sampling=(dy, dx))
        d_c = ndi.distance_transform_edt(~r[z], sampling=(dy, dx))
        lum_side = r[z] & (d_l <= depth * px + 1e-6)
        far_side = beyond[z] & (d_c <= depth * px + 1e-6)
        coord[z][lum_side] = -(d_l[lum_side] / px - 0.5)
        coord[z][far_side] = d_c[far_side] / px - 0.5
    use = np.isfinite(coord) & (near > INTERFACE_NEAR_UM) & np.isfinite(level)
    if not use.any():
        return out
    value = np.where(use, img - level - rise(np.where(use, near, 0)), 0).astype(np.float32)
    coord = np.where(use, coord, np.nan)
    del level
    wy, wx = (max(3, 2 * int(round(INTERFACE_WINDOW_UM / 2 / s)) + 1) for s in (dy, dx))
    size = (INTERFACE_SLICES, wy, wx)
    # in chunks of slices (overlapping by half a window): the pooled sums of a whole box
    # would hold a dozen float arrays of its size at once
    hz = INTERFACE_SLICES // 2
    n_z = r.shape[0]
    for z0 in range(0, n_z, _CHUNK_SLICES):
        z1 = min(z0 + _CHUNK_SLICES, n_z)
        lo, hi = max(z0 - hz, 0), min(z1 + hz, n_z)
        part = _interface_bands(r[lo:hi], coord[lo:hi], value[lo:hi], size, k, min_voxels,
                                depth)
        out[z0:z1] = part[z0 - lo : z1 - lo]
    return out & r


_CHUNK_SLICES = 16


def _interface_bands(reached, coord, value, size, k, min_voxels, depth):
    """:func:`dim_interface`'s pooled test on a chunk of slices (see there)."""
    n_window = float(np.prod(size))

    def pooled(sel):
        """Count and mean (and mean square) of ``value`` over ``sel`` in each window."""
        f = sel.astype(np.float32)
        cnt = ndi.uniform_filter(f, size=size, mode="constant") * np.float32(n_window)
        c = np.maximum(cnt, np.float32(1))
        s1 = ndi.uniform_filter(value * f, size=size, mode="constant") * np.float32(n_window)
        s1 /= c
        s2 = ndi.uniform_filter(value * value * f, size=size, mode="constant")
        s2 *= np.float32(n_window)
        s2 /= c
        return cnt, s1, s2

    out = np.zeros(reached.shape, bool)
    cnt_c, m_c, m2_c = pooled(coord > 0)
    var_c = np.maximum(m2_c - m_c * m_c, np.float32(0))
    del m2_c
    cont = reached & (cnt_c >= min_voxels)
    cont &= m_c > np.float32(k) * np.sqrt(var_c / np.maximum(cnt_c, np.float32(1)))
    del var_c, cnt_c
    if not cont.any():
        return out
    # from the interface into the lumen: the 1-px bands above half the far side's mean
    half_c = np.float32(0.5) * m_c
    del m_c
    for b in range(depth):
        band = (coord <= -b) & (coord > -(b + 1))
        cnt_b, m_b, _ = pooled(band)
        cont &= (cnt_b >= min_voxels) & (m_b > half_c)
        out |= band & cont
    return out
