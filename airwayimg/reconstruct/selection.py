"""Stage 4: marching object selection.

From each start point (default: the midpoints of the four image edges) a path marches
in a straight line towards a target (default: the image centre). The first white pixel
on the path selects its whole connected component; the union of the selected
components is the tissue of the airway. A path reaching the target without meeting a
white pixel selects nothing. Unrelated objects near the corners (the right lobe in the
method text's Fig. S1-1.2) are not on any path and are dropped.

**2-D or 3-D.** On a (Z, Y, X) stack the paths march in every slice, and each hit
selects its *3-D* connected component (connectivity in 3-D). The pipeline uses this by
default: a slice near the tips of a banana-shaped tube shows two small loops of wall
that may lie off every straight path from an edge midpoint to the centre, yet in 3-D
they belong to the tube, which the paths hit in other slices. A neighbouring lobe that
never touches the tube stays a separate 3-D component and is still dropped.

Paths are rasterised with ``skimage.draw.line`` between the rounded start and target
pixels; :func:`march_paths` returns them for the QC figure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage as ndi
from skimage.draw import line

from .._validate import as_mask, check_ndim, check_positive, check_range, check_spacing
from ..errors import ParameterError

__all__ = [
    "AirwayParams",
    "SelectionParams",
    "default_start_points",
    "keep_airway",
    "march_hits",
    "march_paths",
    "select_objects",
]


def _check_points(func, name, points, shape):
    """Validate a sequence of (row, col) points inside an image of ``shape`` (M, N)."""
    try:
        pts = np.asarray(points, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(f"{func}: {name} must be (row, col) pairs, got {points!r}") from None
    if pts.ndim == 1 and pts.size == 2 and name == "target_rc":
        pts = pts[None, :]
    if pts.ndim != 2 or pts.shape[1] != 2 or pts.shape[0] == 0 or not np.all(np.isfinite(pts)):
        raise ParameterError(f"{func}: {name} must be (row, col) pairs, got {points!r}")
    if shape is not None:
        m, n = shape
        bad = (
            (pts[:, 0] < -0.5) | (pts[:, 0] > m - 0.5) | (pts[:, 1] < -0.5) | (pts[:, 1] > n - 0.5)
        )
        if np.any(bad):
            raise ParameterError(
                f"{func}: {name} {pts[bad][0].tolist()} lies outside the image of shape {shape}"
            )
    return pts


def _check_connectivity(func, connectivity, ndim):
    if (
        isinstance(connectivity, bool)
        or not isinstance(connectivity, (int, np.integer))
        or not 1 <= connectivity <= ndim
    ):
        raise ParameterError(
            f"{func}: connectivity must be an integer in [1, {ndim}], got {connectivity!r}"
        )


@dataclass(frozen=True)
class SelectionParams:
    """Parameters of :func:`select_objects` (stage 4).

    Attributes
    ----------
    start_points_rc : tuple of (row, col) or None
        Start points of the marching paths, pixels; None = midpoints of the image edges.
    connectivity : int
        Neighbourhood of connected components (scikit-image convention: 1 = faces only,
        2 = 8-neighbour in 2-D / 18-neighbour in 3-D, 3 = 26-neighbour in 3-D).
    """

    start_points_rc: tuple | None = None
    connectivity: int = 2

    def __post_init__(self):
        if self.start_points_rc is not None:
            pts = _check_points("SelectionParams", "start_points_rc", self.start_points_rc, None)
            object.__setattr__(self, "start_points_rc", tuple(tuple(p) for p in pts.tolist()))
        _check_connectivity("SelectionParams", self.connectivity, 3)


@dataclass(frozen=True)
class AirwayParams:
    """Parameters of :func:`keep_airway` (field names equal its keywords).

    Attributes
    ----------
    min_lumen_fraction : float
        A tissue component is airway when the lumen it encloses is at least this
        fraction of the largest enclosed by any component (0.05). A web of noise or
        specks, or the corner lobe, met first by a marching path in some slice encloses
        none and is dropped; what is dropped is recorded (``geometry.json``,
        ``selection``).
    warn_fraction : float
        A dropped object larger than this fraction of the kept tissue volume is flagged
        ``large`` (the pipeline then warns; 0.1).
    """

    min_lumen_fraction: float = 0.05
    warn_fraction: float = 0.1

    def __post_init__(self):
        check_range("AirwayParams", "min_lumen_fraction", self.min_lumen_fraction, 0.0, 1.0)
        check_positive("AirwayParams", "warn_fraction", self.warn_fraction)


def default_start_points(shape) -> np.ndarray:
    """Midpoints of the four edges (top, bottom, left, right) of an (M, N) image, (row, col)."""
    m, n = shape[-2:]
    return np.array(
        [[0.0, (n - 1) / 2], [m - 1.0, (n - 1) / 2], [(m - 1) / 2, 0.0], [(m - 1) / 2, n - 1.0]]
    )


def march_paths(shape, *, start_points_rc=None, target_rc=None) -> list:
    """Pixels of the straight marching paths, from each start point to the target.

    Parameters
    ----------
    shape : tuple of int
        Image shape; the last two entries are (M, N).
    start_points_rc : (K, 2) array_like, optional
        Start points (row, col) in pixels; default :func:`default_start_points`.
    target_rc : (2,) array_like, optional
        Where every path ends; default the image centre ``((M-1)/2, (N-1)/2)``.

    Returns
    -------
    paths : list of (L, 2) ndarray of int
        Pixel (row, col) of each path, in marching order (start first).

    Raises
    ------
    ParameterError
        Points outside the image, malformed points.

    Examples
    --------
    >>> p = march_paths((5, 5))
    >>> p[0].tolist()
    [[0, 2], [1, 2], [2, 2]]
    """
    func = "march_paths"
    try:
        m, n = (int(v) for v in tuple(shape)[-2:])
    except (TypeError, ValueError):
        raise ParameterError(f"{func}: shape must be a tuple of ints, got {shape!r}") from None
    if m < 1 or n < 1:
        raise ParameterError(f"{func}: shape must be positive, got {shape!r}")
    starts = (
        default_start_points((m, n))
        if start_points_rc is None
        else _check_points(func, "start_points_rc", start_points_rc, (m, n))
    )
    target = (
        np.array([(m - 1) / 2, (n - 1) / 2])
        if target_rc is None
        else _check_points(func, "target_rc", target_rc, (m, n))[0]
    )
    lim = np.array([m - 1, n - 1])
    t = np.clip(np.rint(target).astype(int), 0, lim)
    out = []
    for p in starts:
        s = np.clip(np.rint(p).astype(int), 0, lim)
        rr, cc = line(int(s[0]), int(s[1]), int(t[0]), int(t[1]))
        out.append(np.column_stack([rr, cc]).astype(np.intp))
    return out


def march_hits(mask, *, start_points_rc=None, target_rc=None) -> list:
    """First white pixel met by each marching path of a 2-D mask (None when none).

    Parameters
    ----------
    mask : (M, N) ndarray of bool
    start_points_rc, target_rc : optional
        As in :func:`march_paths`.

    Returns
    -------
    hits : list of (row, col) tuple or None
        One entry per path.
    """
    arr = as_mask("march_hits", "mask", mask, 2)
    hits = []
    for p in march_paths(arr.shape, start_points_rc=start_points_rc, target_rc=target_rc):
        on = arr[p[:, 0], p[:, 1]]
        hits.append(tuple(int(v) for v in p[int(np.argmax(on))]) if on.any() else None)
    return hits


def select_objects(
    mask, *, start_points_rc=None, target_rc=None, connectivity: int = 2
) -> np.ndarray:
    """Keep the connected components of a mask hit first by marching paths.

    Parameters
    ----------
    mask : (M, N) or (Z, M, N) ndarray of bool
        Smoothed stick image of a slice, or the stack of them.
    start_points_rc : (K, 2) array_like, optional
        Start points (row, col), pixels; default the midpoints of the four image edges.
    target_rc : (2,) array_like, optional
        End of every path; default the image centre.
    connectivity : int, optional
        Connectivity of components, 1..ndim (default 2: 8-neighbour in 2-D,
        18-neighbour in 3-D).

    Returns
    -------
    selected : ndarray of bool, same shape as ``mask``
        Union of the components hit. For a stack, the paths march in every slice and
        the hits select 3-D components.

    Raises
    ------
    ParameterError
        Wrong ndim or empty mask, bad points, bad connectivity.

    Examples
    --------
    >>> m = np.zeros((9, 9), bool); m[3:6, 3:6] = True; m[0:2, 0:2] = True
    >>> s = select_objects(m)
    >>> bool(s[4, 4]), bool(s[0, 0])
    (True, False)
    """
    func = "select_objects"
    arr = as_mask(func, "mask", mask, (2, 3))
    _check_connectivity(func, connectivity, arr.ndim)
    paths = march_paths(arr.shape, start_points_rc=start_points_rc, target_rc=target_rc)
    stack = arr[None] if arr.ndim == 2 else arr
    seeds = []
    for p in paths:
        on = stack[:, p[:, 0], p[:, 1]]  # (Z, L)
        hit_z = np.flatnonzero(on.any(axis=1))
        if hit_z.size:
            first = np.argmax(on[hit_z], axis=1)
            seeds.append(np.column_stack([hit_z, p[first, 0], p[first, 1]]))
    out = np.zeros(stack.shape, dtype=bool)
    if seeds:
        seeds = np.concatenate(seeds)
        structure = ndi.generate_binary_structure(arr.ndim, connectivity)
        if arr.ndim == 2:
            labels, n = ndi.label(stack[0], structure=structure)
            labels = labels[None]
        else:
            labels, n = ndi.label(stack, structure=structure)
        keep = np.zeros(n + 1, dtype=bool)
        keep[labels[seeds[:, 0], seeds[:, 1], seeds[:, 2]]] = True
        keep[0] = False
        out = keep[labels]
    return out[0] if arr.ndim == 2 else out


def _bounding_box(mask, margin=1):
    idx = [np.flatnonzero(mask.any(axis=tuple(a for a in range(mask.ndim) if a != ax)))
           for ax in range(mask.ndim)]
    return tuple(slice(max(int(i[0]) - margin, 0), min(int(i[-1]) + margin + 1, n))
                 for i, n in zip(idx, mask.shape, strict=True))


def keep_airway(tissue, lumen, *, voxel_size_um, connectivity: int = 2,
                min_lumen_fraction: float = 0.05, warn_fraction: float = 0.1,
                origin_px=(0, 0, 0)):
    """Keep the 3-D tissue components that enclose lumen; report the others.

    Each 3-D component of the lumen (6-connected) is assigned to the tissue component
    (``connectivity``) that holds most of its in-plane neighbours; a tissue component
    is airway when the lumen assigned to it is at least ``min_lumen_fraction`` of the
    largest assigned to any component. The rest (phantom webs of noise or specks, an
    unrelated lobe) are dropped, with the lumen assigned to them.

    Parameters
    ----------
    tissue, lumen : (Z, Y, X) ndarray of bool
        Selected tissue (stage 4) and its classified lumen (stage 5).
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um (for the report).
    connectivity : int, optional
        Connectivity of the tissue components (as :func:`select_objects`).
    min_lumen_fraction : float, optional
        See above.
    warn_fraction : float, optional
        A dropped component larger than this fraction of the kept tissue volume is
        flagged ``large``.
    origin_px : (3,) int, optional
        Stack index (z, y, x) of the arrays' first voxel when they are a box of the
        stack: the reported positions are the stack's.

    Returns
    -------
    kept : (Z, Y, X) ndarray of bool
        The airway tissue (all of ``tissue`` when no component encloses lumen).
    dropped : list of dict
        One entry per dropped component: ``volume_um3``, ``n_voxels``,
        ``enclosed_lumen_um3``, ``centroid_um`` (x, y, z), ``box_um`` (x, y, z
        ranges) and ``large``.

    Examples
    --------
    A ring (with lumen) and a separate blob:

    >>> t = np.zeros((3, 20, 30), bool); t[:, 3:12, 3:12] = True; t[:, 6:9, 6:9] = False
    >>> t[:, 5:9, 20:25] = True
    >>> lum = np.zeros_like(t); lum[:, 6:9, 6:9] = True
    >>> kept, dropped = keep_airway(t, lum, voxel_size_um=(1, 1, 1))
    >>> bool(kept[1, 3, 3]), bool(kept[1, 6, 22]), [d["n_voxels"] for d in dropped]
    (True, False, [60])
    """
    func = "keep_airway"
    t = check_ndim(func, "tissue", tissue, 3).astype(bool)
    lum = np.asarray(lumen, dtype=bool)
    if lum.shape != t.shape:
        raise ParameterError(f"{func}: lumen shape {lum.shape} differs from tissue {t.shape}")
    voxel = check_spacing(func, "voxel_size_um", voxel_size_um)
    _check_connectivity(func, connectivity, 3)
    if not t.any() or not lum.any():
        return t, []
    box = _bounding_box(t | lum)
    tb, lb = t[box], lum[box]
    lab_t, n_t = ndi.label(tb, structure=ndi.generate_binary_structure(3, connectivity))
    if n_t <= 1:
        return t, []
    lab_l, n_l = ndi.label(lb)
    # in-plane neighbour pairs (lumen component, tissue component)
    pair_counts = np.zeros((n_l + 1) * (n_t + 1), np.int64)
    for ax in (1, 2):
        for step in (1, -1):
            src = [slice(None)] * 3
            dst = [slice(None)] * 3
            src[ax] = slice(None, -1) if step == 1 else slice(1, None)
            dst[ax] = slice(1, None) if step == 1 else slice(None, -1)
            a, b = lab_l[tuple(src)], lab_t[tuple(dst)]
            both = (a > 0) & (b > 0)
            pair_counts += np.bincount(a[both].astype(np.int64) * (n_t + 1) + b[both],
                                       minlength=pair_counts.size)
    pair_counts = pair_counts.reshape(n_l + 1, n_t + 1)
    owner = np.argmax(pair_counts, axis=1)  # tissue component of each lumen component
    owner[pair_counts.max(axis=1) == 0] = 0
    lumen_size = np.bincount(lab_l.ravel(), minlength=n_l + 1)
    enclosed = np.bincount(owner[1:], weights=lumen_size[1:], minlength=n_t + 1)
    enclosed[0] = 0
    if enclosed.max() <= 0:
        return t, []
    keep = enclosed >= float(min_lumen_fraction) * enclosed.max()
    keep[0] = False
    if keep[1:].all():
        return t, []
    kept = t.copy()
    kept[box] = keep[lab_t]
    dz, dy, dx = voxel
    vox = dz * dy * dx
    drop_ids = np.flatnonzero(~keep[1:]) + 1
    sizes = np.bincount(lab_t.ravel(), minlength=n_t + 1)
    objects = ndi.find_objects(lab_t)
    centroids = ndi.center_of_mass(tb, lab_t, drop_ids)
    dropped = []
    offset = np.array([b.start for b in box], float) + np.asarray(origin_px, float)
    for i, c in zip(drop_ids, centroids, strict=True):
        sl = objects[i - 1]
        zyx_lo = offset + [s.start for s in sl]
        zyx_hi = offset + [s.stop - 1 for s in sl]
        c = offset + np.asarray(c)
        dropped.append({
            "n_voxels": int(sizes[i]),
            "volume_um3": float(sizes[i] * vox),
            "enclosed_lumen_um3": float(enclosed[i] * vox),
            "centroid_um": [float(c[2] * dx), float(c[1] * dy), float(c[0] * dz)],
            "box_um": [[float(zyx_lo[2] * dx), float(zyx_hi[2] * dx)],
                       [float(zyx_lo[1] * dy), float(zyx_hi[1] * dy)],
                       [float(zyx_lo[0] * dz), float(zyx_hi[0] * dz)]],
        })
    kept_um3 = float(np.count_nonzero(kept)) * vox
    for d in dropped:
        d["large"] = bool(d["volume_um3"] > float(warn_fraction) * kept_um3)
    dropped.sort(key=lambda d: -d["n_voxels"])
    return kept, dropped
