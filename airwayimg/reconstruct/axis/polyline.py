"""Polyline helpers of the axis: arc length, resampling, tangents, smoothing, order.

Stations are (K, 3) arrays of (x, y, z) um along the tube.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..._geometry import arc_length, polyline_distance, unit_vectors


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
    s = arc_length(p)
    n = max(1, round(s[-1] / spacing))
    q = np.linspace(0.0, s[-1], n + 1)
    return np.column_stack([np.interp(q, s, p[:, i]) for i in range(3)])


def _tangents(p):
    if len(p) < 2:
        return np.tile([1.0, 0.0, 0.0], (len(p), 1))
    t = np.gradient(p, axis=0)
    return unit_vectors(t)[0]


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
        s = arc_length(a)
        if len(a) < 3 or s[-1] <= 3.0 * end_um:
            return a
        mid = (s >= end_um) & (s <= s[-1] - end_um)
        # no station away from the ends (a few stations far apart): the whole polyline
        return a[mid] if mid.any() else a

    inside = max(float(polyline_distance(inner(q), p).max()),
                 float(polyline_distance(inner(p), q).max()))
    overall = max(float(polyline_distance(q, p).max()), float(polyline_distance(p, q).max()))
    return inside, overall


def _project_arclength(q, p):
    """Arc length along the polyline p (K, 3) of the nearest point of p to each q (M, 3)."""
    q = np.asarray(q, float)
    if len(p) < 2:
        return np.zeros(len(q))
    s = arc_length(p)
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
    s = arc_length(st)
    return not bool(np.any(np.abs(s[pairs[:, 0]] - s[pairs[:, 1]]) > 2.0 * r_lumen))
