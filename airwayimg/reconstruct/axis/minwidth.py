"""The method text's minimal-width axis (its Fig. 1.6): the first guess of the refinement.

Project the apical contours onto the xy-plane; the tube direction is parallel to the
pair of parallel lines of minimal separation that contain every projected point (the
minimum width of the convex hull, found by rotating calipers). Lines perpendicular to
that direction, ``spacing_um`` apart, cut the projected contours; the mean (x, y, z)
of the intersection points of one cutting line is an axis point.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from ...errors import NoLumenError, ParameterError

__all__ = ["MinWidthResult", "loops_xy_um", "minimal_width", "minwidth_axis"]


@dataclass
class MinWidthResult:
    """Everything the minimal-width axis computed (for :func:`~..figures.axis_figure` and QC).

    Attributes
    ----------
    hull_xy_um : (H, 2) ndarray of float
        Convex hull of the projected apical contour vertices, counter-clockwise (x, y) um.
    direction : (2,) ndarray of float
        Unit tube direction in xy (parallel to the minimal-width lines). Sign
        convention: ``dx + dy > 0`` (``dx > 0`` on a tie), which is unchanged when x and
        y are swapped.
    normal : (2,) ndarray of float
        ``direction`` rotated by +90 degrees.
    width_um : float
        Minimal width of the hull, um.
    support_lines_xy_um : (2, 2, 2) ndarray of float
        The two parallel supporting lines, each as two (x, y) end points spanning the hull.
    cut_positions_um : (M,) ndarray of float
        Position ``p . direction`` of each cutting line, um.
    cut_lines_xy_um : (M, 2, 2) ndarray of float
        Each cutting line as two (x, y) end points spanning the hull.
    intersections_um : list of (n_i, 3) ndarray of float
        Per cutting line, the (x, y, z) um points where it meets the projected contours.
    points_um : (K, 3) ndarray of float
        The raw minimal-width axis points (cuts with >= 2 intersections), ordered by
        increasing position along ``direction``.
    n_points : (K,) ndarray of int
        Number of intersections behind each axis point.
    cut_index : (K,) ndarray of int
        Index of each axis point's cutting line.
    """

    hull_xy_um: np.ndarray
    direction: np.ndarray
    normal: np.ndarray
    width_um: float
    support_lines_xy_um: np.ndarray
    cut_positions_um: np.ndarray
    cut_lines_xy_um: np.ndarray
    intersections_um: list = field(default_factory=list)
    points_um: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    n_points: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    cut_index: np.ndarray = field(default_factory=lambda: np.zeros(0, int))


def _orient_xy(d):
    """Apply the sign convention dx + dy > 0 (dx > 0 on a tie)."""
    s = d[0] + d[1]
    if s < -1e-12 or (abs(s) <= 1e-12 and d[0] < 0):
        return -d
    return d


def minimal_width(points_xy):
    """Minimum width of a planar point set by rotating calipers over its convex hull.

    Parameters
    ----------
    points_xy : (N, 2) array_like of float
        Points (any unit).

    Returns
    -------
    width : float
        Minimal distance between two parallel lines containing every point.
    direction : (2,) ndarray of float
        Unit vector parallel to those lines (sign: ``dx + dy > 0``).
    hull : (H, 2) ndarray of float
        Counter-clockwise hull vertices (two points for collinear input).
    edge : int
        Index ``i`` of the hull edge ``hull[i] -> hull[i + 1]`` that attains the width.
    antipode : int
        Index of the hull vertex farthest from that edge.

    Raises
    ------
    ParameterError
        If fewer than two distinct points are given.

    Notes
    -----
    For every hull edge the farthest hull vertex from the edge's line is tracked by an
    antipodal pointer that only advances (O(H) after the O(N log N) hull), as in
    Toussaint (1983), "Solving geometric problems with the rotating calipers".

    Examples
    --------
    >>> w, d, *_ = minimal_width([[0, 0], [4, 0], [4, 1], [0, 1], [2, 0.5]])
    >>> round(w, 6), np.round(np.abs(d), 6).tolist()
    (1.0, [1.0, 0.0])
    """
    pts = np.asarray(points_xy, float).reshape(-1, 2)
    uniq = np.unique(pts, axis=0)
    if len(uniq) < 2:
        raise ParameterError(
            f"minimal_width: points_xy needs at least 2 distinct points, got {len(uniq)}")
    try:
        hull = uniq[ConvexHull(uniq).vertices]
    except QhullError:
        hull = None
    if hull is None or len(hull) < 3:
        # collinear: the width is 0 along the points' line
        c = uniq - uniq.mean(axis=0)
        _, _, vt = np.linalg.svd(c, full_matrices=False)
        d = _orient_xy(vt[0])
        t = c @ d
        hull = np.array([uniq[np.argmin(t)], uniq[np.argmax(t)]])
        return 0.0, d, hull, 0, 1
    h = len(hull)
    nxt = np.roll(np.arange(h), -1)
    edges = hull[nxt] - hull
    lengths = np.linalg.norm(edges, axis=1)

    def dist(i, j):
        e = edges[i]
        w = hull[j] - hull[i]
        return (e[0] * w[1] - e[1] * w[0]) / lengths[i]

    best_w, best_i, best_j = np.inf, 0, 0
    j = 1
    for i in range(h):
        if i == 0:
            while dist(0, (j + 1) % h) > dist(0, j):
                j = (j + 1) % h
        else:
            while dist(i, (j + 1) % h) >= dist(i, j) and (j + 1) % h != i:
                j = (j + 1) % h
        w = dist(i, j)
        if w < best_w - 1e-12 * max(1.0, best_w if np.isfinite(best_w) else 1.0):
            best_w, best_i, best_j = w, i, j
    d = _orient_xy(edges[best_i] / lengths[best_i])
    return float(best_w), d, hull, int(best_i), int(best_j)


def loops_xy_um(apical_loops_by_slice, voxel_size_um):
    """Apical loops of every slice as (x, y) um arrays (for :func:`axis_figure`).

    Parameters
    ----------
    apical_loops_by_slice : list of list of Loop
        Index = z slice; loops of other kinds are skipped.
    voxel_size_um : (3,) sequence of float
        ``(dz, dy, dx)`` in um.

    Returns
    -------
    list of (N, 2) ndarray of float
    """
    _, dy, dx = (float(v) for v in voxel_size_um)
    return [lp.xy_um((dy, dx)) for loops in apical_loops_by_slice for lp in loops
            if lp.kind == "apical"]


def _segments(apical_loops_by_slice, voxel_size_um):
    """All contour segments as (start xyz, end xyz); segments along the border dropped."""
    dz, dy, dx = voxel_size_um
    starts, ends, verts = [], [], []
    for z, loops in enumerate(apical_loops_by_slice):
        for lp in loops:
            if lp.kind != "apical":
                continue
            rc = np.asarray(lp.points_rc, float)
            if len(rc) < 2:
                continue
            xyz = np.column_stack([rc[:, 1] * dx, rc[:, 0] * dy, np.full(len(rc), z * dz)])
            verts.append(xyz)
            border = np.asarray(lp.on_border, bool).reshape(-1)
            if border.shape != (len(rc),):
                border = np.zeros(len(rc), bool)
            nb = np.roll(border, -1)
            keep = ~(border & nb)
            starts.append(xyz[keep])
            ends.append(np.roll(xyz, -1, axis=0)[keep])
    if not verts:
        return None, None, None
    return np.concatenate(starts), np.concatenate(ends), np.concatenate(verts)


def minwidth_axis(apical_loops_by_slice, *, voxel_size_um, spacing_um=2.0):
    """The method text's minimal-width axis from stacked apical contours.

    Parameters
    ----------
    apical_loops_by_slice : list of list of Loop
        Index = z slice. Only ``kind == 'apical'`` loops are used. Contour segments
        with both ends on the image border (the loop running along the field of
        view) are not tube boundary and are ignored.
    voxel_size_um : (3,) sequence of float
        ``(dz, dy, dx)`` in um.
    spacing_um : float, optional
        Distance between cutting lines, um.

    Returns
    -------
    MinWidthResult

    Raises
    ------
    NoLumenError
        If no slice has an apical contour.

    Examples
    --------
    >>> from airwayimg.reconstruct.types import Loop
    >>> sq = np.array([[0, 0], [0, 10], [4, 10], [4, 0]], float)  # rows 0-4, cols 0-10
    >>> lp = Loop(points_rc=sq, kind="apical", on_border=np.zeros(4, bool))
    >>> mw = minwidth_axis([[lp]], voxel_size_um=(1, 1, 1), spacing_um=2.0)
    >>> mw.width_um, mw.points_um[0].tolist()
    (4.0, [1.0, 2.0, 0.0])
    """
    voxel_size_um = tuple(float(v) for v in voxel_size_um)
    a, b, verts = _segments(apical_loops_by_slice, voxel_size_um)
    if verts is None:
        raise NoLumenError("no lumen: compute_axis found no apical contour in any slice")
    width, d, hull, _ei, _aj = minimal_width(verts[:, :2])
    nrm = np.array([-d[1], d[0]])
    u_h, w_h = hull @ d, hull @ nrm
    t_lo, t_hi = float(u_h.min()), float(u_h.max())
    w_lo, w_hi = float(w_h.min()), float(w_h.max())
    # the two supporting lines: w = const through the extreme hull points
    pad = 0.05 * (t_hi - t_lo) + spacing_um
    ends_t = np.array([t_lo - pad, t_hi + pad])
    support = np.array([[t * d + w * nrm for t in ends_t] for w in (w_lo, w_hi)])
    n_cuts = int(np.floor((t_hi - t_lo) / spacing_um + 1e-9))
    mid = 0.5 * (t_lo + t_hi)
    cuts = mid + spacing_um * (np.arange(n_cuts) - (n_cuts - 1) / 2.0)
    pad_w = 0.05 * (w_hi - w_lo) + spacing_um
    cut_lines = np.array([[t * d + w * nrm for w in (w_lo - pad_w, w_hi + pad_w)]
                          for t in cuts]).reshape(-1, 2, 2)
    inter = [np.zeros((0, 3)) for _ in range(n_cuts)]
    if n_cuts and a is not None and len(a):
        t0 = cuts[0]
        ka = (a[:, :2] @ d - t0) / spacing_um
        kb = (b[:, :2] @ d - t0) / spacing_um
        lo, hi = np.minimum(ka, kb), np.maximum(ka, kb)
        f_lo, f_hi = np.floor(lo).astype(np.int64), np.floor(hi).astype(np.int64)
        count = f_hi - f_lo  # cuts k with lo < k <= hi
        seg = np.repeat(np.arange(len(a)), count)
        k = np.repeat(f_lo + 1, count) + (np.arange(count.sum())
                                          - np.repeat(np.cumsum(count) - count, count))
        ok = (k >= 0) & (k < n_cuts)
        seg, k = seg[ok], k[ok]
        lam = (k - ka[seg]) / (kb[seg] - ka[seg])
        pts = a[seg] + lam[:, None] * (b[seg] - a[seg])
        order = np.argsort(k, kind="stable")
        k, pts = k[order], pts[order]
        splits = np.searchsorted(k, np.arange(1, n_cuts))
        inter = list(np.split(pts, splits))
    counts = np.array([len(p) for p in inter], dtype=int)
    good = np.flatnonzero(counts >= 2)
    points = (np.array([inter[i].mean(axis=0) for i in good]) if len(good)
              else np.zeros((0, 3)))
    return MinWidthResult(
        hull_xy_um=hull,
        direction=d,
        normal=nrm,
        width_um=width,
        support_lines_xy_um=support,
        cut_positions_um=cuts,
        cut_lines_xy_um=cut_lines,
        intersections_um=inter,
        points_um=points.reshape(-1, 3),
        n_points=counts[good],
        cut_index=good,
    )
