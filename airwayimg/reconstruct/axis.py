"""Central axis of the airway tube (DESIGN.md stage 7).

Two methods:

``'minwidth'`` (the method text, Supplementary file S1, Fig. 1.6)
    Project the apical contours onto the xy-plane; the tube direction is parallel to
    the pair of parallel lines of minimal separation that contain every projected
    point (the minimum width of the convex hull, found by rotating calipers). Lines
    perpendicular to that direction, ``spacing_um`` apart, cut the projected contours;
    the mean (x, y, z) of the intersection points of one cutting line is an axis point.

``'refined'`` (default; beyond the text)
    Start from the minimal-width axis, resample it every ``spacing_um`` of arc length,
    cut the lumen with the plane perpendicular to the local tangent at each station
    (trilinear samples on a square grid, step ~ the smallest voxel size), move the
    station to the indicator-weighted centroid of its cross-section, smooth lightly,
    and iterate until the axis (away from its ends) moves less than ``tolerance_um``
    and its ends less than half a voxel. One global cutting direction is exact only
    for a straight tube: on a strongly bent ("banana") tube the minimal-width axis
    errs by several um near the tips, the refined one by < 1 um. A cross-section cut
    by the stack's box has a biased centroid and is not used: near a face the axis is
    extrapolated along its end tangent.

Ends (only ``'refined'`` places ends; 'minwidth' keeps the method text's points):
where the tube leaves the stack the axis runs straight along its end tangent to the
stack's face; at a closed bud tip it ends at the centre of the largest sphere that
fits the tip and touches its pole (for a hemispherical cap of radius R, R back from
the pole), found with an anisotropic Euclidean distance transform of the lumen
(``scipy.ndimage.distance_transform_edt(..., sampling=voxel_size_um)``, its bias
calibrated on the measured cross-sections: the farthest point c from the pole on
the end ray with EDT(c) >= |pole - c|), averaged with the centre implied by the
shrinking cap cross-sections (radius sqrt(R^2 - a^2) at a past the centre). On
perfect masks either alone is within ~0.6 um; on rough (0.8 um rms) masks the EDT
alone erred up to 3.9 um and the sections alone up to 1.3 um, on pipeline masks
(caps flattened by the segmentation) 2.1 and 2.9 um; the average up to 1.6 / 2.5 um.

Per-station measurements come from the same perpendicular cross-sections: the
lumen (outer) radius is ``sqrt(area / pi)`` of the lumen (outer = tissue | lumen)
cross-section (area = indicator-weighted sample count), the apical (basal)
circumference is its perimeter, measured as the total variation of the lightly
smoothed section indicator (coarea formula: the mean length of its level lines). A
cross-section cut by the stack's box gets NaN measurements.

Only the largest connected lumen component is used (with the outer component
around it and the apical loops on it): lumen-like holes in unrelated tissue would
otherwise pull the minimal-width hull and the axis away from the tube.

Known limits: one tube (no branches); a closed tip whose cap is itself cut by a
stack face may be taken for a tube leaving the stack (errors of a few um near that
end, 4.8 um in our test with R = 14 um); a bent tube that runs
along a face, cut by it over a long stretch, is extrapolated straight over that
stretch (errors of several um). (A circle fit to the intact part of cut sections
fixed the latter on perfect masks but amplified the segmentation errors of the
face slices on pipeline masks, so it is not used.)
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .._validate import check_choice, check_positive, check_range, check_spacing
from ..errors import NoLumenError, ParameterError
from .types import Axis

__all__ = [
    "AxisParams",
    "MinWidthResult",
    "axis_figure",
    "compute_axis",
    "loops_xy_um",
    "minimal_width",
    "minwidth_axis",
]

AXIS_METHODS = ("refined", "minwidth")


@dataclass(frozen=True)
class AxisParams:
    """Parameters of :func:`compute_axis` (field names equal its keywords).

    Attributes
    ----------
    method : {'refined', 'minwidth'}
        'refined' (default) iterates perpendicular cross-section centroids from the
        minimal-width axis; 'minwidth' is the method text's unrefined axis.
    spacing_um : float
        Station spacing, um (> 0). 2 um is about one to two xy pixels of a typical
        stack, so the nearest station to a spindle is never more than 1 um away along
        the tube, while a 300 um tube still has only ~150 stations (cheap).
    smoothing_um : float
        Gaussian sigma (arc length, um) of the light smoothing applied to the refined
        stations after each iteration (>= 0, 0 = none). The default 4 um (about a
        quarter of a lumen radius) damps the station jitter that rough segmented
        surfaces cause (without it the refinement of pipeline masks keeps moving by
        ~0.5 um and does not converge), while it pulls a bend of radius R_c inwards by
        only ~sigma^2 / (2 R_c), 0.09 um for R_c = 90 um.
    max_iterations : int
        Maximum number of refinement iterations (>= 1).
    tolerance_um : float
        Stop when no station moves more than this from the previous axis, um (> 0).
    """

    method: str = "refined"
    spacing_um: float = 2.0
    smoothing_um: float = 4.0
    max_iterations: int = 20
    tolerance_um: float = 0.05

    def __post_init__(self):
        _check_params("AxisParams", self.method, self.spacing_um, self.smoothing_um,
                      self.max_iterations, self.tolerance_um)


def _check_params(func, method, spacing_um, smoothing_um, max_iterations, tolerance_um):
    check_choice(func, "method", method, AXIS_METHODS)
    check_positive(func, "spacing_um", spacing_um)
    check_positive(func, "smoothing_um", smoothing_um, allow_zero=True)
    check_positive(func, "tolerance_um", tolerance_um)
    if isinstance(max_iterations, bool) or int(max_iterations) != max_iterations:
        raise ParameterError(f"{func}: max_iterations must be an integer, got {max_iterations!r}")
    check_range(func, "max_iterations", max_iterations, 1, None)


@dataclass
class MinWidthResult:
    """Everything the minimal-width axis computed (for :func:`axis_figure` and QC).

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
    iterations : int
        Refinement iterations run by :func:`compute_axis` (0 for 'minwidth').
    n_ignored_lumen_components, n_ignored_loops : int
        Lumen components other than the largest one, and apical loops not on the
        largest one, that :func:`compute_axis` ignored.
    converged : bool
        True when the last iteration moved the axis (apart from one lumen radius at
        each end, which the end rules re-place) less than ``tolerance_um`` and its
        ends less than half a voxel; False
        when it stopped at ``max_iterations`` or because the move stagnated (a
        voxel-scale limit cycle, typically a tip centre flipping by ~0.1 voxel).
    final_move_um : float
        Largest displacement of the last iteration, um (NaN for 'minwidth').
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
    iterations: int = 0
    n_ignored_lumen_components: int = 0
    n_ignored_loops: int = 0
    converged: bool = False
    final_move_um: float = float("nan")


# --------------------------------------------------------------------------- minimal width


def _unit(v):
    v = np.asarray(v, float)
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 0, n, 1.0)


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


# --------------------------------------------------------------------------- polylines


def _arclength(p):
    if len(p) < 2:
        return np.zeros(len(p))
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def _dedupe(p):
    if len(p) < 2:
        return p
    keep = np.concatenate([[True], np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9])
    return p[keep]


def _resample(p, spacing):
    """Resample a polyline at near-uniform arc length (both ends kept)."""
    p = _dedupe(np.asarray(p, float))
    if len(p) < 2:
        return p.copy()
    s = _arclength(p)
    n = max(1, round(s[-1] / spacing))
    q = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(q, s, p[:, i]) for i in range(3)])


def _tangents(p):
    if len(p) < 2:
        return np.tile([1.0, 0.0, 0.0], (len(p), 1))
    t = np.gradient(p, axis=0)
    return _unit(t)


def _smooth(p, sigma_um, spacing):
    """Gaussian smoothing along the polyline with point-reflected ends (keeps lines)."""
    if sigma_um <= 0 or len(p) < 3:
        return p
    sig = sigma_um / spacing
    r = int(np.ceil(3 * sig))
    if r < 1:
        return p
    r = min(r, len(p) - 1)
    head = 2 * p[0] - p[r:0:-1]
    tail = 2 * p[-1] - p[-2:-r - 2:-1]
    ext = np.concatenate([head, p, tail])
    out = ndimage.gaussian_filter1d(ext, sig, axis=0, mode="nearest", truncate=3.0)
    return out[r:r + len(p)]


def _interior_move(q, p, end_um):
    """Largest distance between polylines q and p: away from the ends, and overall.

    The ends (``end_um`` of arc at each) are re-placed by the end rules every
    iteration (face or tip centre) and may flip by a fraction of a voxel; the
    iteration has converged when the rest of the axis stops moving and the ends move
    less than half a voxel.
    """

    def inner(a):
        s = _arclength(a)
        if len(a) < 3 or s[-1] <= 3.0 * end_um:
            return a
        return a[(s >= end_um) & (s <= s[-1] - end_um)]

    inside = max(float(_dist_to_polyline(inner(q), p).max()),
                 float(_dist_to_polyline(inner(p), q).max()))
    overall = max(float(_dist_to_polyline(q, p).max()), float(_dist_to_polyline(p, q).max()))
    return inside, overall


def _dist_to_polyline(q, p):
    """Distance of each point of q (M, 3) to the polyline p (K, 3)."""
    q = np.asarray(q, float)
    if len(p) == 1:
        return np.linalg.norm(q - p[0], axis=1)
    a, b = p[:-1], p[1:]
    ab = b - a
    ll = np.maximum((ab * ab).sum(1), 1e-30)
    out = np.full(len(q), np.inf)
    for start in range(0, len(q), 256):
        qq = q[start:start + 256, None, :]
        lam = np.clip(((qq - a) * ab).sum(-1) / ll, 0.0, 1.0)
        d = np.linalg.norm(qq - (a + lam[..., None] * ab), axis=-1).min(axis=1)
        out[start:start + 256] = d
    return out


def _project_arclength(q, p):
    """Arc length along the polyline p (K, 3) of the nearest point of p to each q (M, 3)."""
    q = np.asarray(q, float)
    if len(p) < 2:
        return np.zeros(len(q))
    s = _arclength(p)
    a, b = p[:-1], p[1:]
    ab = b - a
    ll = np.maximum((ab * ab).sum(1), 1e-30)
    out = np.empty(len(q))
    for start in range(0, len(q), 256):
        qq = q[start:start + 256, None, :]
        lam = np.clip(((qq - a) * ab).sum(-1) / ll, 0.0, 1.0)
        d = np.linalg.norm(qq - (a + lam[..., None] * ab), axis=-1)
        k = np.argmin(d, axis=1)
        rows = np.arange(len(k))
        out[start:start + 256] = s[k] + lam[rows, k] * np.sqrt(ll[k])
    return out


def _increasing_subsequence(v):
    """Indices of a longest strictly increasing subsequence of v (deterministic)."""
    v = np.asarray(v, float)
    tails, tail_idx = [], []
    prev = np.full(len(v), -1)
    for i, x in enumerate(v):
        j = int(np.searchsorted(tails, x, side="left"))
        if j == len(tails):
            tails.append(x)
            tail_idx.append(i)
        else:
            tails[j] = x
            tail_idx[j] = i
        prev[i] = tail_idx[j - 1] if j > 0 else -1
    out = []
    i = tail_idx[-1] if tail_idx else -1
    while i >= 0:
        out.append(i)
        i = prev[i]
    return np.array(out[::-1], dtype=int)


def _ordered_along(cen, st):
    """Indices of the centroids ``cen`` that keep their order along the stations ``st``.

    A plane cut obliquely near a closed tip (or across a bend) can meet the tube
    farther back than its station: its centroid then lies behind earlier ones and
    the polyline through the centroids would fold back. Only the longest run of
    centroids whose nearest points on ``st`` advance strictly is kept.
    """
    if len(cen) < 2:
        return np.arange(len(cen))
    return _increasing_subsequence(_project_arclength(cen, st))


def _is_simple(p, spacing, r_lumen):
    """True if the polyline p is a plausible tube axis: a simple curve ordered along it.

    Resampled every ``spacing``, no step may turn by 90 degrees or more (no reversal
    of the tangent), and no two stations more than ``2 r_lumen`` apart along the
    curve may be closer than ``r_lumen`` in space (the lumens of the two stretches
    would overlap: the curve revisits the same place).
    """
    st = _resample(p, spacing)
    if len(st) < 3:
        return True
    seg = np.diff(st, axis=0)
    if np.any((seg[1:] * seg[:-1]).sum(1) <= 0):
        return False
    pairs = cKDTree(st).query_pairs(r_lumen, output_type="ndarray")
    if len(pairs) == 0:
        return True
    s = _arclength(st)
    return not bool(np.any(np.abs(s[pairs[:, 0]] - s[pairs[:, 1]]) > 2.0 * r_lumen))


# --------------------------------------------------------------------------- sampling


class _Field:
    """A bool stack as a float field in a cropped box, sampled in um."""

    def __init__(self, mask, voxel, lo, hi, shape):
        self.voxel = np.asarray(voxel, float)  # (dz, dy, dx)
        self.lo = np.asarray(lo, float)
        self.data = np.ascontiguousarray(mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]],
                                         dtype=np.float32)
        self.shape = np.asarray(shape, float)

    def index(self, xyz):
        """Crop (3, N) (z, y, x) index coordinates of (N, 3) x, y, z um points."""
        xyz = np.asarray(xyz, float).reshape(-1, 3)
        return (xyz[:, ::-1] / self.voxel - self.lo).T

    def inbox(self, idx):
        """True where crop index coordinates lie inside the full stack's box."""
        eps = 1e-6
        lo = (-self.lo - eps)[:, None]
        hi = (self.shape - 1 - self.lo + eps)[:, None]
        return np.all((idx >= lo) & (idx <= hi), axis=0)

    def sample(self, idx):
        """Trilinear samples; points outside the stack take the value at its face
        (callers mask them with :meth:`inbox`), so round-off at a face is harmless."""
        lo = (-self.lo)[:, None]
        hi = (self.shape - 1 - self.lo)[:, None]
        idx = np.clip(idx, lo, hi)
        return ndimage.map_coordinates(self.data, idx, order=1, mode="constant", cval=0.0,
                                       prefilter=False)


def _box_um(shape, voxel):
    dz, dy, dx = voxel
    return np.zeros(3), np.array([(shape[2] - 1) * dx, (shape[1] - 1) * dy,
                                  (shape[0] - 1) * dz])


def _plane_basis(t):
    t = _unit(t)
    ref = np.where(np.abs(t[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = _unit(np.cross(t, ref))
    v = np.cross(t, u)
    return u, v


@dataclass
class _Sections:
    status: np.ndarray      # 0 ok, 1 cut by box, 2 empty, 3 touches grid edge
    centroid: np.ndarray    # (K, 3)
    area: np.ndarray        # (K,) um^2 (NaN unless ok)
    perimeter: np.ndarray   # (K,)
    n_samples: np.ndarray   # (K,)


_IN_PLANE = np.zeros((3, 3, 3), bool)
_IN_PLANE[1] = True  # 8-connectivity inside each station's plane, none across stations


def _cross_sections(fld, stations, tangents, *, half_um, step_um, search_um,
                    want_perimeter=False, smooth_um=0.0):
    """Cut ``fld`` with the planes perpendicular to ``tangents`` at ``stations``.

    Every station's plane is sampled on a square grid (trilinear interpolation); the
    0.5-level connected component containing the station (or the nearest one within
    ``search_um``) is its cross-section. Its centroid and area are weighted by the
    interpolated indicator over the component and its one-sample rim, so they vary
    continuously with the station (no voxel-step jitter).

    A section cut by the stack's box (status 1) has a biased centroid: the
    refinement does not use it.
    """
    k = len(stations)
    status = np.full(k, 2, int)
    cen = np.array(stations, float, copy=True)
    area = np.full(k, np.nan)
    perim = np.full(k, np.nan)
    nsamp = np.zeros(k, int)
    if k == 0:
        return _Sections(status, cen, area, perim, nsamp)
    m = int(np.ceil(half_um / step_um))
    n = 2 * m + 1
    g = (np.arange(n) - m) * step_um
    u, v = _plane_basis(tangents)
    # (3, K, n, n) index coordinates, built per axis to keep temporaries small
    idx = np.empty((3, k, n, n))
    for ax_i, c in enumerate((2, 1, 0)):  # z, y, x
        idx[ax_i] = (stations[:, c, None, None] + g[None, :, None] * u[:, c, None, None]
                     + g[None, None, :] * v[:, c, None, None]) / fld.voxel[ax_i] - fld.lo[ax_i]
    idx = idx.reshape(3, -1)
    inbox = fld.inbox(idx).reshape(k, n, n)
    vals = fld.sample(idx).reshape(k, n, n)
    del idx
    inside = (vals >= 0.5) & inbox
    lab, _ = ndimage.label(inside, structure=_IN_PLANE)
    chosen = lab[:, m, m].copy()
    gu, gv = np.meshgrid(g, g, indexing="ij")
    r2 = gu * gu + gv * gv
    for i in np.flatnonzero(chosen == 0):
        cand = lab[i] > 0
        if not cand.any():
            continue
        j = int(np.argmin(np.where(cand, r2, np.inf)))
        if r2.flat[j] <= search_um ** 2:
            chosen[i] = lab[i].flat[j]
    found = chosen > 0
    comp = (lab == chosen[:, None, None]) & found[:, None, None]
    ring = ndimage.binary_dilation(comp, structure=_IN_PLANE)
    w = np.where(ring & inbox, vals, 0.0)
    wsum = w.sum(axis=(1, 2))
    safe = np.where(wsum > 0, wsum, 1.0)
    cu = np.einsum("kij,ij->k", w, gu) / safe
    cv = np.einsum("kij,ij->k", w, gv) / safe
    cen[found] = stations[found] + cu[found, None] * u[found] + cv[found, None] * v[found]
    nsamp = comp.sum(axis=(1, 2)).astype(int)
    cut = (ring & ~inbox).any(axis=(1, 2))
    edge = (comp[:, 0].any(axis=1) | comp[:, -1].any(axis=1) | comp[:, :, 0].any(axis=1)
            | comp[:, :, -1].any(axis=1))
    status[found] = 0
    status[found & edge] = 3
    status[found & cut] = 1
    ok = status == 0
    area[ok] = wsum[ok] * step_um * step_um
    if want_perimeter and ok.any():
        # coarea formula: the total variation of the smoothed section indicator is the
        # mean length of its level lines, i.e. the perimeter of the 0.5-level contour
        # to O(sigma^2 / R); smoothing removes the voxel staircase of oblique cuts
        f = np.where(ring[ok], vals[ok], 0.0)
        sig = smooth_um / step_um
        if sig > 0:
            f = ndimage.gaussian_filter(f, (0, sig, sig), mode="constant")
        gy, gx = np.gradient(f, axis=(1, 2))
        perim[ok] = np.sqrt(gy * gy + gx * gx).sum(axis=(1, 2)) * step_um
    return _Sections(status, cen, area, perim, nsamp)


def _measure(fld, stations, tangents, *, half_um, step_um, search_um, smooth_um,
             max_half_um):
    """Final cross-sections; stations whose section overflows the grid are retried larger."""
    sec = _cross_sections(fld, stations, tangents, half_um=half_um, step_um=step_um,
                          search_um=search_um, want_perimeter=True, smooth_um=smooth_um)
    while half_um < max_half_um:
        redo = np.flatnonzero(sec.status == 3)
        if len(redo) == 0:
            break
        half_um = min(2.0 * half_um, max_half_um)
        sub = _cross_sections(fld, stations[redo], tangents[redo], half_um=half_um,
                              step_um=step_um, search_um=search_um, want_perimeter=True,
                              smooth_um=smooth_um)
        for name in ("status", "centroid", "area", "perimeter", "n_samples"):
            getattr(sec, name)[redo] = getattr(sub, name)
    return sec


# --------------------------------------------------------------------------- ends


def _ray_box_exit(p, t, lo, hi):
    """Distance along unit t from p (inside the box) to the box's boundary."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = np.where(t > 1e-12, (hi - p) / t, np.where(t < -1e-12, (lo - p) / t, np.inf))
    return float(max(0.0, np.min(ta)))


def _end_tangent(q, back_um):
    """Unit direction of the last ``back_um`` of the polyline (least-squares line fit)."""
    s = _arclength(q)
    j = int(np.searchsorted(s, s[-1] - back_um, side="right")) - 1
    j = min(max(j, 0), len(q) - 2)
    tail = q[j:]
    c = tail - tail.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    t = vt[0]
    if t @ (q[-1] - q[j]) < 0:
        t = -t
    return _unit(t)


class _TipEDT:
    """Anisotropic distance transform of the lumen in boxes around the tips (cached)."""

    def __init__(self, lumen, voxel):
        self.lumen = lumen
        self.voxel = np.asarray(voxel, float)
        self.boxes = []  # (lo, hi, edt)

    def sample(self, xyz, seg_a, seg_b, margin_um):
        """EDT (um) at (N, 3) points, computed in the box around segment a-b + margin.

        Values up to ``margin_um`` are exact for points on the segment (their nearest
        background voxel lies inside the box).
        """
        shape = np.array(self.lumen.shape)
        ends = np.array([seg_a, seg_b], float)[:, ::-1] / self.voxel
        half = np.ceil(margin_um / self.voxel).astype(int) + 2
        lo = np.clip(np.floor(ends.min(0)).astype(int) - half, 0, shape)
        hi = np.clip(np.ceil(ends.max(0)).astype(int) + half + 1, 0, shape)
        for blo, bhi, edt in self.boxes:  # noqa: B007 (edt is used after the break)
            if np.all(blo <= lo) and np.all(bhi >= hi):
                break
        else:
            # grow the box a little so that later iterations (the pole moving by a
            # voxel or two) reuse it
            grow = np.ceil(0.1 * margin_um / self.voxel).astype(int) + 1
            blo, bhi = np.clip(lo - grow, 0, shape), np.clip(hi + grow, 0, shape)
            crop = self.lumen[blo[0]:bhi[0], blo[1]:bhi[1], blo[2]:bhi[2]]
            edt = ndimage.distance_transform_edt(crop, sampling=self.voxel)
            self.boxes.append((blo, bhi, edt))
        idx = (np.asarray(xyz, float).reshape(-1, 3)[:, ::-1] / self.voxel - blo).T
        return ndimage.map_coordinates(edt, idx, order=1, mode="nearest")


def _close_end(q, ok_r, fld, edt, box, *, spacing, r_lumen, step):
    """Continue the polyline ``q`` (ending at its last point) to a face or tip centre."""
    lo, hi = box
    back = max(2.0 * spacing, min(r_lumen, 0.25 * _arclength(q)[-1]))
    t = _end_tangent(q, back)
    e = q[-1]
    d_box = _ray_box_exit(e, t, lo, hi)
    ds = 0.25 * step
    n = int(np.ceil(d_box / ds)) + 1
    s = np.minimum(np.arange(n) * ds, d_box)
    ray = e + s[:, None] * t
    val = fld.sample(fld.index(ray))
    outside = np.flatnonzero(val < 0.5)
    # the extension must go outward: a ray that runs back through the lumen along
    # the axis's own body (a reversed end tangent, e.g. after a hook at the end)
    # would fold the axis back; then the end is left where it is this iteration
    sq = _arclength(q)
    body = q[sq <= sq[-1] - (back + 2.0 * r_lumen)]
    if len(body) >= 1:
        run = ray[: (outside[0] + 1) if len(outside) else len(ray)]
        if np.any(_dist_to_polyline(run, body) < r_lumen):
            return q
    pts, radii = ok_r
    margin = 1.5 * r_lumen + 2 * step
    if len(outside) == 0:
        # the lumen reaches the stack's face: run straight to it
        ext = e + np.arange(1, int(np.floor(d_box / spacing)) + 1)[:, None] * spacing * t
        face = e + d_box * t
        return np.concatenate([q, ext, face[None]]) if d_box > 1e-9 else q
    j = outside[0]
    if j == 0:
        s_pole = 0.0
    else:
        v0, v1 = val[j - 1], val[j]
        s_pole = s[j - 1] + (v0 - 0.5) / max(v0 - v1, 1e-12) * (s[j] - s[j - 1])
    pole = e + s_pole * t
    # largest sphere on the end ray that touches the pole and fits the lumen
    reach = 2.2 * r_lumen
    seg = (pole, pole - reach * t)
    sc = np.arange(0.0, 2.0 * r_lumen, 0.25 * step)
    cand = pole - sc[:, None] * t
    dist_edt = edt.sample(cand, *seg, margin)
    # calibrate the bias of the interpolated EDT (voxel-centre distances, trilinear
    # interpolation under-estimates near the axis) against the measured radii of the
    # cross-sections 1.5-2.2 radii behind the pole, where the tube is cylindrical; the
    # spread of that bias (rough surfaces) is the tolerance of the fit test
    corr, tol = 0.5 * step, 0.25 * step
    near = np.linalg.norm(pts - pole, axis=1)
    use = (near >= 1.5 * r_lumen) & (near <= reach) & np.isfinite(radii)
    if use.any():
        bias = edt.sample(pts[use], *seg, margin) - radii[use]
        corr = float(np.median(bias))
        if use.sum() >= 3:
            tol = max(tol, 2.0 * 1.4826 * float(np.median(np.abs(bias - corr))))
    # behind the cap centre g = -(distance behind it); in the cap g ~ 0 (+- roughness):
    # the centre is the farthest point from the pole with g >= -tol, moved by tol
    g = dist_edt - corr - sc
    fits = np.flatnonzero(g >= -tol)
    if len(fits) and fits[-1] + 1 < len(sc):
        jj = int(fits[-1])
        g0, g1 = g[jj] + tol, g[jj + 1] + tol
        s_c = sc[jj] + g0 / max(g0 - g1, 1e-12) * (sc[jj + 1] - sc[jj]) - tol
    elif len(fits):
        s_c = sc[-1]  # an elongated tip: the sphere fits 2 radii back
    else:
        s_c = min(r_lumen, s_pole)
    s_centre = s_pole - s_c
    # the same centre from the shrinking cross-sections of the cap: a section a past
    # the centre of a spherical cap has radius sqrt(R^2 - a^2). Areas are integrals,
    # robust to rough surfaces where the EDT (a minimum) is not; the EDT is better
    # where a segmentation flattens the cap. The two estimates are averaged.
    r_ref = float(np.median(radii[use])) if use.any() else r_lumen
    probe = np.arange(-r_lumen, s_pole, max(step, 0.05 * r_lumen))
    if len(probe) >= 3:
        sec = _cross_sections(fld, e + probe[:, None] * t, np.tile(t, (len(probe), 1)),
                              half_um=1.6 * r_lumen + 2 * step, step_um=step,
                              search_um=0.5 * r_lumen)
        r = np.sqrt(sec.area / np.pi)
        cap = (sec.status == 0) & (r > 0.4 * r_ref) & (r < 0.92 * r_ref)
        if cap.sum() >= 3:
            s_area = float(np.median(probe[cap] - np.sqrt(r_ref ** 2 - r[cap] ** 2)))
            s_centre = 0.5 * (s_centre + s_area)
    centre = e + s_centre * t
    return _trim_or_extend(q, e, t, centre, spacing)


def _trim_or_extend(q, e, t, centre, spacing):
    """End the polyline q (last point e, end tangent t) at ``centre``."""
    ahead = float((centre - e) @ t)
    if ahead >= 0:
        ext = e + np.arange(1, int(np.floor(ahead / spacing)) + 1)[:, None] * spacing * t
        return np.concatenate([q, ext, centre[None]])
    keep = (q - centre) @ t < -0.5 * spacing
    keep[0] = True
    last = int(np.flatnonzero(~keep)[0]) if (~keep).any() else len(q)
    return np.concatenate([q[:max(last, 1)], centre[None]])


# --------------------------------------------------------------------------- main


def _main_component(loops_by_slice, lumen, outer):
    """Keep the largest 6-connected lumen component, its outer component and its loops."""
    lab, n = ndimage.label(lumen)
    if n <= 1:
        return lumen, outer, loops_by_slice, 0, 0
    sizes = np.bincount(lab.ravel(), minlength=n + 1)
    sizes[0] = 0
    main = lab == int(np.argmax(sizes))
    del lab
    lab_o, n_o = ndimage.label(outer | main)
    if n_o > 1:
        keep = np.unique(lab_o[main])
        outer_main = np.isin(lab_o, keep[keep > 0])
    else:
        outer_main = outer | main
    del lab_o
    # loops: most vertices within 2 px (in-plane) of the main lumen
    near = ndimage.binary_dilation(main, structure=_IN_PLANE, iterations=2)
    m_y, m_x = lumen.shape[1] - 1, lumen.shape[2] - 1
    kept, dropped = [], 0
    for z, lps in enumerate(loops_by_slice):
        row = []
        for lp in lps:
            if lp.kind != "apical":
                continue
            rc = np.rint(np.asarray(lp.points_rc, float)).astype(int)
            r = np.clip(rc[:, 0], 0, m_y)
            c = np.clip(rc[:, 1], 0, m_x)
            if len(rc) and near[z, r, c].mean() >= 0.5:
                row.append(lp)
            else:
                dropped += 1
        kept.append(row)
    if not any(kept):  # loops inconsistent with the mask: keep them all
        return main, outer_main, loops_by_slice, n - 1, 0
    return main, outer_main, kept, n - 1, dropped



def compute_axis(
    apical_loops_by_slice,
    lumen,
    outer,
    *,
    voxel_size_um,
    method: str = "refined",
    spacing_um: float = 2.0,
    smoothing_um: float = 4.0,
    max_iterations: int = 20,
    tolerance_um: float = 0.05,
    progress=None,
):
    """Central axis of the tube with per-station radii and circumferences.

    Parameters
    ----------
    apical_loops_by_slice : list of list of Loop
        Index = z slice; loops whose ``kind`` is not 'apical' are skipped.
    lumen : (Z, Y, X) ndarray of bool
        Lumen mask.
    outer : (Z, Y, X) ndarray of bool
        Outer mask (tissue | lumen), same shape as ``lumen``.
    voxel_size_um : (3,) sequence of float
        ``(dz, dy, dx)`` in um.
    method : {'refined', 'minwidth'}, optional
        See the module docstring. The result records it in ``Axis.method``.
    spacing_um : float, optional
        Station spacing (um). For 'minwidth', the cutting-line spacing.
    smoothing_um : float, optional
        Gaussian sigma (um of arc length) of the per-iteration smoothing, 0 = none.
    max_iterations : int, optional
        Maximum number of refinement iterations.
    tolerance_um : float, optional
        Convergence: largest displacement of the axis between iterations, um (away
        from the ends; the ends must also move less than half a voxel). A sub-voxel
        limit cycle that stops improving for 3 iterations also ends the iteration
        (``minwidth.converged`` is then False).
    progress : callable(done, total), optional
        Called after each refinement iteration.

    Returns
    -------
    axis : Axis
        Stations ordered along the minimal-width direction (``s`` increases with
        ``p . direction``); unit tangents towards increasing ``s`` (central
        differences); ``n_points`` = contour intersections ('minwidth') or lumen
        cross-section samples ('refined'); ``lumen_radius_um`` / ``outer_radius_um`` =
        ``sqrt(area / pi)`` of the perpendicular cross-section; circumferences = its
        perimeter. NaN where the cross-section is cut by the stack's box or not found.
    minwidth : MinWidthResult
        The minimal-width diagnostics, plus ``iterations``, ``converged`` and
        ``final_move_um`` of the refinement and the number of ignored lumen
        components / apical loops (see the module docstring).

    Raises
    ------
    NoLumenError
        If no slice has an apical contour, or the lumen mask is empty.
    ParameterError
        On a wrong ``ndim``, mismatched shapes, a bad voxel size or parameter.

    References
    ----------
    Supplementary file S1 (``seed/000_32dca862a0d153b8.txt``), Fig. 1.6; DESIGN.md stage 7.

    Examples
    --------
    A tube of radius 4 um along x that leaves the stack through both x faces:

    >>> from skimage.measure import find_contours
    >>> from airwayimg.reconstruct.types import Loop
    >>> zz, yy, xx = np.mgrid[:9, :24, :48]
    >>> lumen = (yy - 11.5) ** 2 + (zz - 4) ** 2 < 16
    >>> outer = (yy - 11.5) ** 2 + (zz - 4) ** 2 < 49
    >>> def apical_loops(sl):
    ...     hi = np.array(sl.shape) - 1
    ...     out = []
    ...     for c in find_contours(np.pad(sl, 1).astype(float), 0.5):
    ...         rc = c[:-1] - 1
    ...         border = np.any((rc < 0) | (rc > hi), axis=1)
    ...         out.append(Loop(np.clip(rc, 0, hi), "apical", border))
    ...     return out
    >>> axis, mw = compute_axis([apical_loops(s) for s in lumen], lumen, outer,
    ...                         voxel_size_um=(1.0, 1.0, 1.0))
    >>> axis.method, mw.direction.tolist(), round(axis.length_um, 6)
    ('refined', [1.0, 0.0], 47.0)
    >>> bool(np.allclose(axis.points_um[:, 1:], [11.5, 4.0], atol=1e-3))
    True
    >>> bool(abs(np.nanmedian(axis.lumen_radius_um) - 4.0) < 0.15)
    True
    """
    func = "compute_axis"
    _check_params(func, method, spacing_um, smoothing_um, max_iterations, tolerance_um)
    lumen = np.asarray(lumen)
    outer = np.asarray(outer)
    for name, arr in (("lumen", lumen), ("outer", outer)):
        if arr.ndim != 3:
            raise ParameterError(f"{func}: {name} must be 3-D (Z, Y, X), got shape {arr.shape}")
    if lumen.shape != outer.shape:
        raise ParameterError(
            f"{func}: lumen and outer must have the same shape, got {lumen.shape} and "
            f"{outer.shape}")
    voxel = check_spacing(func, "voxel_size_um", voxel_size_um)
    if len(apical_loops_by_slice) != lumen.shape[0]:
        raise ParameterError(
            f"{func}: apical_loops_by_slice must have one list per slice "
            f"({lumen.shape[0]}), got {len(apical_loops_by_slice)}")
    lumen = lumen.astype(bool, copy=False)
    outer = outer.astype(bool, copy=False)
    if not lumen.any():
        raise NoLumenError("no lumen: compute_axis found an empty lumen mask and no apical "
                           "contour in any slice")
    spacing_um, smoothing_um = float(spacing_um), float(smoothing_um)
    tolerance_um, max_iterations = float(tolerance_um), int(max_iterations)

    # the tube's lumen is the largest connected lumen component; other components
    # (holes in unrelated tissue) and their apical loops would drag the axis off
    lumen, outer, loops, n_comp, n_loops = _main_component(apical_loops_by_slice, lumen, outer)
    mw = minwidth_axis(loops, voxel_size_um=voxel, spacing_um=spacing_um)
    mw.n_ignored_lumen_components, mw.n_ignored_loops = n_comp, n_loops
    if len(mw.points_um) == 0:
        raise NoLumenError("no lumen: compute_axis found no cutting line meeting two apical "
                           "contour points (no apical contour in any slice?)")

    shape = lumen.shape
    nz = np.flatnonzero(outer.any(axis=(1, 2)) | lumen.any(axis=(1, 2)))
    ny = np.flatnonzero(outer.any(axis=(0, 2)) | lumen.any(axis=(0, 2)))
    nx = np.flatnonzero(outer.any(axis=(0, 1)) | lumen.any(axis=(0, 1)))
    lo = (max(nz[0] - 1, 0), max(ny[0] - 1, 0), max(nx[0] - 1, 0))
    hi = (min(nz[-1] + 2, shape[0]), min(ny[-1] + 2, shape[1]), min(nx[-1] + 2, shape[2]))
    f_lumen = _Field(lumen, voxel, lo, hi, shape)
    f_outer = _Field(outer, voxel, lo, hi, shape)
    box = _box_um(shape, voxel)
    step = min(voxel)
    edt = _TipEDT(lumen, voxel)

    # radius scales for the section grids: volume / length of a cylinder
    pts0 = mw.points_um
    length0 = max(float(_arclength(pts0)[-1]) if len(pts0) > 1 else 0.0, spacing_um)
    vvox = float(np.prod(voxel))
    r_lumen = float(np.sqrt(np.count_nonzero(lumen) * vvox / (np.pi * length0)))
    r_lumen = float(np.clip(r_lumen, 2 * step, max(0.5 * mw.width_um, 2 * step)))
    r_outer = float(np.sqrt(np.count_nonzero(outer | lumen) * vvox / (np.pi * length0)))
    r_outer = max(r_outer, r_lumen)
    it_step = max(step, r_lumen / 12.0)

    iterations, converged, final_move = 0, False, float("nan")
    if method == "refined":
        p = _dedupe(pts0)
        best_move, stale = np.inf, 0
        # iterates that are simple curves ordered along the tube, with their move;
        # the start (minimal-width axis) is the fallback of last resort
        valid = [(np.inf, float("nan"), p)]
        last_valid = False
        for it in range(max_iterations):
            st = _resample(p, spacing_um)
            tg = _tangents(st)
            sec = _cross_sections(f_lumen, st, tg, half_um=2.0 * r_lumen + 2 * it_step,
                                  step_um=it_step, search_um=r_lumen)
            # tiny sections near a tip's pole are too noisy to place a station; sections
            # cut by the box are biased (the ends are extrapolated to the face instead)
            ok = (sec.status == 0) & (sec.area >= np.pi * (0.5 * r_lumen) ** 2)
            iterations = it + 1
            if ok.sum() < 2:
                break
            cen = sec.centroid[ok]
            radii = np.sqrt(sec.area[ok] / np.pi)
            # centroids out of order along the stations (an oblique cut meeting the
            # tube farther back) would fold the axis back on itself: drop them
            keep = _ordered_along(cen, st)
            if len(keep) < 2:
                break
            cen, radii = cen[keep], radii[keep]
            q = _smooth(cen, smoothing_um, spacing_um)
            r_lumen = max(float(np.nanmedian(radii)), 2 * step)
            cal = (q, radii)
            kw = {"spacing": spacing_um, "r_lumen": r_lumen, "step": step}
            q = _close_end(q, cal, f_lumen, edt, box, **kw)
            q = _close_end(q[::-1], cal, f_lumen, edt, box, **kw)[::-1]
            q = _dedupe(q)
            move, end_move = _interior_move(q, p, r_lumen)
            p = q
            last_valid = _is_simple(p, spacing_um, r_lumen)
            if last_valid:
                valid.append((move, end_move, p))
            if progress is not None:
                progress(it + 1, max_iterations)
            final_move = move
            if move < tolerance_um and end_move < max(tolerance_um, 0.5 * step):
                converged = last_valid
                break
            # voxel-scale limit cycles (a tip centre flipping by ~0.1 voxel): stop when
            # a sub-voxel move has not shrunk below 0.9 x its best for 3 iterations
            if move < 0.9 * best_move or end_move > step:
                best_move, stale = move, 0
            else:
                stale += 1
                if stale >= 3:
                    break
        if not converged and not last_valid:
            # never return a folded or self-overlapping axis: take the valid iterate
            # closest to a fixed point (the start if none was valid)
            final_move, _, p = min(valid[1:], key=lambda v: v[0]) if len(valid) > 1 \
                else valid[0]
        stations = _resample(p, spacing_um)
        tangents = _tangents(stations)
    else:
        stations = pts0.copy()
        tangents = _tangents(stations) if len(stations) > 1 else np.tile(
            np.r_[mw.direction, 0.0], (len(stations), 1))
    n_mw = mw.n_points.copy()
    # orientation: s increases along +direction (xy)
    if len(stations) > 1 and (stations[-1, :2] - stations[0, :2]) @ mw.direction < 0:
        stations, tangents = stations[::-1].copy(), -tangents[::-1]
        n_mw = n_mw[::-1]
    mw.iterations, mw.converged, mw.final_move_um = iterations, converged, final_move

    # per-station measurements (perimeters of lightly smoothed sections: the voxel
    # staircase of an oblique cut would otherwise lengthen them by a few %)
    smooth_c = 0.5 * max(voxel)
    diag = float(np.linalg.norm(box[1])) + 2 * step
    m_step = max(step, r_lumen / 16.0)
    sec_l = _measure(f_lumen, stations, tangents, half_um=1.4 * r_lumen + 2 * m_step,
                     step_um=m_step, search_um=r_lumen, smooth_um=smooth_c, max_half_um=diag)
    sec_o = _measure(f_outer, stations, tangents, half_um=1.25 * r_outer + 2 * m_step,
                     step_um=m_step, search_um=r_lumen, smooth_um=smooth_c, max_half_um=diag)
    r_l = np.sqrt(sec_l.area / np.pi)
    r_o = np.sqrt(sec_o.area / np.pi)
    n_points = sec_l.n_samples if method == "refined" else n_mw
    axis = Axis(
        points_um=stations,
        tangents=tangents,
        n_points=np.asarray(n_points, dtype=int),
        lumen_radius_um=r_l,
        outer_radius_um=r_o,
        apical_circumference_um=sec_l.perimeter,
        basal_circumference_um=sec_o.perimeter,
        method=method,
    )
    return axis, mw


# --------------------------------------------------------------------------- figure


def axis_figure(minwidth: MinWidthResult, loops_xy_um, *, axis=None):
    """The method text's Fig. 1.6: projected contours, minimal-width lines and axis.

    Parameters
    ----------
    minwidth : MinWidthResult
        From :func:`compute_axis` or :func:`minwidth_axis`.
    loops_xy_um : list of (N, 2) array_like of float
        Projected apical contours, (x, y) um (see :func:`loops_xy_um`).
    axis : Axis, optional
        Refined axis, drawn as a green line.

    Returns
    -------
    matplotlib.figure.Figure
        Blue projected contours, the two black minimal-width lines, dashed cutting
        lines, pink-asterisk axis points; y grows downwards as in the image.
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 6.4))
    ax = fig.add_subplot(1, 1, 1)
    for lp in loops_xy_um:
        lp = np.asarray(lp, float)
        if len(lp):
            closed = np.vstack([lp, lp[:1]])
            ax.plot(closed[:, 0], closed[:, 1], color="tab:blue", lw=0.6, alpha=0.6)
    for line in minwidth.cut_lines_xy_um:
        ax.plot(line[:, 0], line[:, 1], color="black", lw=0.5, ls="--", alpha=0.5)
    for line in minwidth.support_lines_xy_um:
        ax.plot(line[:, 0], line[:, 1], color="black", lw=1.5)
    pts = minwidth.points_um
    if len(pts):
        ax.plot(pts[:, 0], pts[:, 1], ls="none", marker="*", ms=7, color="hotpink",
                label="minimal-width axis")
    if axis is not None and len(axis.points_um):
        ax.plot(axis.points_um[:, 0], axis.points_um[:, 1], color="tab:green", lw=2,
                label=f"{axis.method} axis")
    ax.set_aspect("equal")
    allxy = [np.asarray(lp, float) for lp in loops_xy_um if len(lp)]
    if allxy:
        xy = np.vstack(allxy)
        pad = 0.1 * max(np.ptp(xy[:, 0]), np.ptp(xy[:, 1]), 1.0)
        ax.set_xlim(xy[:, 0].min() - pad, xy[:, 0].max() + pad)
        ax.set_ylim(xy[:, 1].max() + pad, xy[:, 1].min() - pad)
    ax.set_xlabel("x (um)")
    ax.set_ylabel("y (um)")
    ax.set_title(f"minimal width {minwidth.width_um:.1f} um, "
                 f"direction ({round(float(minwidth.direction[0]), 2) + 0.0:.2f}, "
                 f"{round(float(minwidth.direction[1]), 2) + 0.0:.2f})")
    if len(pts) or axis is not None:
        ax.legend(loc="best", fontsize=8)
    return fig
