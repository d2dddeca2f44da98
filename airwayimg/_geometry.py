"""Small geometry helpers shared by the reconstruction, the spindles and the model.

One implementation each of: the shoelace (signed polygon) area, unit vectors, the arc
length along a polyline, and the distance of points to a polyline.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "arc_length", "polyline_distance", "polyline_projection", "shoelace_area", "unit_vectors",
]

#: Point-segment pairs evaluated at once by :func:`polyline_distance` (memory only).
_PAIRS_PER_CHUNK = 1 << 18


def shoelace_area(points_xy) -> float:
    """Signed area of a closed polygon, positive when counter-clockwise.

    Parameters
    ----------
    points_xy : (N, 2) array_like of float
        Vertices (x, y), the closing edge implicit (first vertex not repeated).

    Returns
    -------
    float
        ``0.5 * sum(x_i y_{i+1} - x_{i+1} y_i)``, computed about the first vertex
        (the same area, better rounding far from the origin). 0 for fewer than 3
        vertices.

    Examples
    --------
    >>> shoelace_area([[0, 0], [2, 0], [2, 1], [0, 1]])
    2.0
    >>> shoelace_area([[0, 0], [0, 1], [2, 1], [2, 0]])
    -2.0
    """
    p = np.asarray(points_xy, dtype=float)
    if len(p) < 3:
        return 0.0
    q = p - p[0]
    x, y = q[:, 0], q[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    return 0.5 * float(np.sum(x * yn - xn * y))


def unit_vectors(v, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors along ``axis`` and the norms they were divided by.

    Parameters
    ----------
    v : array_like of float
        One vector or an array of vectors along ``axis``.
    axis : int, optional
        The axis holding the components (default the last).

    Returns
    -------
    unit : ndarray of float
        ``v / |v|``; a zero vector stays zero (test ``norm > 0`` where it matters).
    norm : ndarray of float
        ``|v|``, with ``axis`` removed (a 0-d array for one vector).

    Examples
    --------
    >>> u, n = unit_vectors([[3.0, 4.0], [0.0, 0.0]])
    >>> u.tolist(), n.tolist()
    ([[0.6, 0.8], [0.0, 0.0]], [5.0, 0.0])
    """
    v = np.asarray(v, dtype=float)
    n = np.linalg.norm(v, axis=axis, keepdims=True)
    unit = v / np.where(n > 0, n, 1.0)
    return unit, np.squeeze(n, axis=axis)


def arc_length(points) -> np.ndarray:
    """Cumulative arc length along a polyline, from its first vertex.

    Parameters
    ----------
    points : (K, D) array_like of float
        Vertices in order.

    Returns
    -------
    (K,) ndarray of float
        0 at the first vertex; zeros when there are fewer than 2 vertices.

    Examples
    --------
    >>> arc_length([[0.0, 0.0], [3.0, 4.0], [3.0, 5.0]]).tolist()
    [0.0, 5.0, 6.0]
    """
    p = np.asarray(points, dtype=float)
    if len(p) < 2:
        return np.zeros(len(p))
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])


def polyline_distance(points, polyline) -> np.ndarray:
    """Exact Euclidean distance of each point to an open polyline.

    Parameters
    ----------
    points : (M, D) array_like of float
        Query points (one point of shape (D,) is taken as (1, D)).
    polyline : (K, D) array_like of float
        Vertices of the polyline in order; one vertex is a point.

    Returns
    -------
    (M,) ndarray of float
        Distance to the nearest point of any segment (segments of zero length count
        as their vertex).

    Examples
    --------
    >>> line = np.array([[0.0, 0, 0], [10.0, 0, 0]])
    >>> polyline_distance([[5.0, 3.0, 4.0], [-3.0, 0, 4.0], [12.0, 0, 0]], line).tolist()
    [5.0, 5.0, 2.0]
    """
    q = np.atleast_2d(np.asarray(points, dtype=float))
    if len(q) == 0:
        return np.zeros(0)
    foot, _, _, _ = polyline_projection(q, polyline)
    return np.linalg.norm(q - foot, axis=1)


def polyline_projection(points, polyline):
    """Nearest point of an open polyline to each point, with its arc length and direction.

    Parameters
    ----------
    points : (M, D) array_like of float
    polyline : (K, D) array_like of float, K >= 1

    Returns
    -------
    foot : (M, D) ndarray
        The nearest point of the polyline.
    arc : (M,) ndarray
        Arc length of the foot from the first vertex; for a point beyond an end, the
        arc length continued along the end segment (negative before the start, above
        the length after the end).
    tangent : (M, D) ndarray
        Unit direction of the segment holding the foot (zeros for one vertex).
    beyond : (M,) ndarray of int
        -1 before the start, +1 after the end, 0 otherwise.

    Examples
    --------
    >>> line = np.array([[0.0, 0.0], [10.0, 0.0]])
    >>> foot, arc, t, beyond = polyline_projection([[4.0, 2.0], [-3.0, 1.0]], line)
    >>> foot.tolist(), arc.tolist(), beyond.tolist()
    ([[4.0, 0.0], [0.0, 0.0]], [4.0, -3.0], [0, -1])
    """
    q = np.atleast_2d(np.asarray(points, dtype=float))
    p = np.atleast_2d(np.asarray(polyline, dtype=float))
    m = len(q)
    if len(p) == 1:
        return (np.repeat(p, m, axis=0), np.zeros(m), np.zeros_like(q), np.zeros(m, int))
    a, ab = p[:-1], np.diff(p, axis=0)
    seg_len = np.sqrt(np.einsum("ij,ij->i", ab, ab))
    ll = np.maximum(seg_len**2, 1e-300)
    s = np.concatenate([[0.0], np.cumsum(seg_len)])
    foot = np.empty_like(q)
    arc = np.empty(m)
    tangent = np.empty_like(q)
    beyond = np.zeros(m, int)
    step = max(1, _PAIRS_PER_CHUNK // len(a))
    for start in range(0, m, step):
        qq = q[start : start + step, None, :] - a
        raw = np.einsum("mkd,kd->mk", qq, ab) / ll
        lam = np.clip(raw, 0.0, 1.0)
        r = qq - lam[..., None] * ab
        j = np.argmin(np.einsum("mkd,mkd->mk", r, r), axis=1)
        rows = np.arange(len(j))
        lj, rawj = lam[rows, j], raw[rows, j]
        sl = slice(start, start + len(j))
        foot[sl] = a[j] + lj[:, None] * ab[j]
        tangent[sl] = ab[j] / np.where(seg_len[j] > 0, seg_len[j], 1.0)[:, None]
        first, last = (j == 0) & (rawj < 0), (j == len(a) - 1) & (rawj > 1)
        arc[sl] = s[j] + np.where(first | last, rawj, lj) * seg_len[j]
        beyond[sl] = np.where(first, -1, np.where(last, 1, 0))
    return foot, arc, tangent, beyond
