"""Pure polygon and ellipse geometry for the tissue model.

Polygons are ``(m, 2)`` arrays of ``(x, y)`` vertices in um, closed implicitly
(the last vertex is not repeated).  Counter-clockwise (CCW) polygons have a
positive signed area; the moment functions are orientation-independent.

Shape of a cell (``docs/method.md``, "Tissue model"): with the second moment of area
about the centroid ``S = integral r r^T da`` and the moment-of-inertia tensor
``I = integral (r.r Id - r r^T) da = tr(S) Id - S``, the aspect ratio is
``q = sqrt(l1 / l2)`` with ``l1 >= l2`` the eigenvalues of ``I`` (for a 2-D
region ``I`` and ``S`` have the same eigenvalues, swapped eigenvectors), so an
ellipse gives ``q = a / b``.  The long axis is the eigenvector of the LARGEST
eigenvalue of ``S`` (the direction of largest extent; the method text's
"eigenvector of l1 of I" is the short axis, a slip we do not copy).

References
----------
Method text, part 2 "Computing the aspect ratio"; ``docs/method.md``, "Tissue model".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .._geometry import shoelace_area
from .._validate import check_positive
from ..errors import ParameterError

__all__ = [
    "ellipse_parametric_angle",
    "ellipse_polygon",
    "ellipse_sector_area",
    "ellipse_signed_distance",
    "moment_tensor",
    "polygon_area",
    "polygon_centroid",
    "second_moment",
    "shape_descriptors",
    "shape_descriptors_batch",
]


def _as_polygon(func: str, poly) -> np.ndarray:
    p = np.asarray(poly, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError(f"{func}: poly must have shape (m, 2), got shape {p.shape}")
    if p.shape[0] < 3:
        raise ParameterError(f"{func}: poly needs at least 3 vertices, got {p.shape[0]}")
    if not np.all(np.isfinite(p)):
        raise ParameterError(f"{func}: poly has non-finite vertices")
    return p


def polygon_area(poly) -> float:
    """Signed area of a simple polygon (shoelace formula).

    Parameters
    ----------
    poly : (m, 2) array_like of float
        Vertices ``(x, y)`` in um, closed implicitly.

    Returns
    -------
    float
        Area in um^2, positive for counter-clockwise vertices, negative for clockwise.

    Raises
    ------
    ParameterError
        If ``poly`` is not ``(m, 2)`` with ``m >= 3`` finite vertices.

    Examples
    --------
    >>> polygon_area([[0, 0], [2, 0], [2, 1], [0, 1]])
    2.0
    """
    p = _as_polygon("polygon_area", poly)
    return shoelace_area(p)


def _centroid(p: np.ndarray) -> np.ndarray:
    q = p - p[0]
    x, y = q[:, 0], q[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    a = 0.5 * np.sum(cr)
    if a == 0.0:
        raise ParameterError("polygon_centroid: poly has zero area")
    cx = np.sum((x + xn) * cr) / (6.0 * a)
    cy = np.sum((y + yn) * cr) / (6.0 * a)
    return np.array([cx, cy]) + p[0]


def polygon_centroid(poly) -> np.ndarray:
    """Area centroid of a simple polygon.

    Parameters
    ----------
    poly : (m, 2) array_like of float
        Vertices ``(x, y)`` in um, either orientation.

    Returns
    -------
    (2,) ndarray of float
        Centroid ``(x, y)`` in um.

    Raises
    ------
    ParameterError
        If ``poly`` is malformed or has zero area.

    Examples
    --------
    >>> polygon_centroid([[0, 0], [2, 0], [2, 1], [0, 1]])
    array([1. , 0.5])
    """
    return _centroid(_as_polygon("polygon_centroid", poly))


def _raw_moments(q: np.ndarray) -> tuple[float, float, float]:
    """Integrals of x^2, y^2, xy over the polygon ``q`` (about the origin), CCW-positive."""
    x, y = q[:, 0], q[:, 1]
    xn, yn = np.roll(x, -1), np.roll(y, -1)
    cr = x * yn - xn * y
    sxx = np.sum(cr * (x * x + x * xn + xn * xn)) / 12.0
    syy = np.sum(cr * (y * y + y * yn + yn * yn)) / 12.0
    sxy = np.sum(cr * (x * yn + 2.0 * x * y + 2.0 * xn * yn + xn * y)) / 24.0
    return float(sxx), float(syy), float(sxy)


def second_moment(poly, *, about=None) -> np.ndarray:
    """Second moment of area ``S = integral r r^T da`` of a polygon.

    Parameters
    ----------
    poly : (m, 2) array_like of float
        Vertices ``(x, y)`` in um, either orientation.
    about : (2,) array_like of float, optional
        Reference point ``r = 0`` in um; default the polygon's centroid.

    Returns
    -------
    (2, 2) ndarray of float
        ``[[int x^2, int xy], [int xy, int y^2]]`` in um^4 (positive semi-definite
        whatever the vertex orientation).

    Raises
    ------
    ParameterError
        If ``poly`` is malformed or has zero area.

    Examples
    --------
    >>> second_moment([[-1, -1], [1, -1], [1, 1], [-1, 1]])  # 2x2 square: 4/3
    array([[1.33333333, 0.        ],
           [0.        , 1.33333333]])
    """
    p = _as_polygon("second_moment", poly)
    c = _centroid(p) if about is None else np.asarray(about, dtype=float).reshape(2)
    sxx, syy, sxy = _raw_moments(p - c)
    s = np.array([[sxx, sxy], [sxy, syy]])
    return s if shoelace_area(p) > 0 else -s


def moment_tensor(poly) -> np.ndarray:
    """Moment-of-inertia tensor ``I = integral (r.r Id - r r^T) da`` about the centroid.

    Parameters
    ----------
    poly : (m, 2) array_like of float
        Vertices ``(x, y)`` in um, either orientation.

    Returns
    -------
    (2, 2) ndarray of float
        ``[[int y^2, -int xy], [-int xy, int x^2]]`` in um^4.

    Raises
    ------
    ParameterError
        If ``poly`` is malformed or has zero area.

    Examples
    --------
    >>> moment_tensor([[0, 0], [2, 0], [2, 1], [0, 1]])  # 2 x 1 rectangle
    array([[0.16666667, 0.        ],
           [0.        , 0.66666667]])
    """
    s = second_moment(poly)
    return np.trace(s) * np.eye(2) - s


def _descriptors_from_moments(sxx, syy, sxy):
    """q and long-axis angle (deg, [0, 180)) from second-moment entries (arrays)."""
    half_tr = 0.5 * (sxx + syy)
    rad = np.hypot(0.5 * (sxx - syy), sxy)
    s1 = half_tr + rad  # largest eigenvalue of S (= l1 of I)
    s2 = half_tr - rad
    with np.errstate(divide="ignore", invalid="ignore"):
        q = np.sqrt(s1 / s2)
    q = np.where(s2 > 0, q, np.inf)
    q = np.maximum(q, 1.0)
    # Eigenvector of the largest eigenvalue of S: angle = 1/2 atan2(2 sxy, sxx - syy).
    ang = 0.5 * np.degrees(np.arctan2(2.0 * sxy, sxx - syy))
    ang = np.mod(ang, 180.0)
    ang = np.where(ang >= 180.0, 0.0, ang)  # guard the rounding of mod near 180
    return q, ang


def shape_descriptors(poly) -> tuple[float, float]:
    """Aspect ratio and long-axis angle of a polygon from its moment tensor.

    Parameters
    ----------
    poly : (m, 2) array_like of float
        Vertices ``(x, y)`` in um, either orientation.

    Returns
    -------
    q : float
        ``sqrt(l1 / l2) >= 1`` with ``l1 >= l2`` the eigenvalues of the moment
        tensor ``I``; ``a / b`` for an ellipse, 1 for a square or disc.
    long_axis_deg : float
        Angle in [0, 180) degrees from +x of the eigenvector of the largest
        eigenvalue of the second moment ``S`` (the direction of largest extent).
        Undefined (0 returned) when ``q == 1``.

    Raises
    ------
    ParameterError
        If ``poly`` is malformed or has zero area.

    Examples
    --------
    >>> q, ang = shape_descriptors([[0, 0], [2, 0], [2, 1], [0, 1]])
    >>> round(q, 6), round(ang, 6)
    (2.0, 0.0)
    """
    s = second_moment(poly)
    q, ang = _descriptors_from_moments(s[0, 0], s[1, 1], s[0, 1])
    return float(q), float(ang)


def shape_descriptors_batch(polygons: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised :func:`shape_descriptors` over many polygons.

    Parameters
    ----------
    polygons : sequence of (m_i, 2) array_like of float
        Polygons in um (any orientation, each with ``m_i >= 3``).

    Returns
    -------
    q : (n,) ndarray of float
        Aspect ratios ``>= 1``.
    long_axis_deg : (n,) ndarray of float
        Long-axis angles in [0, 180) degrees from +x.

    Raises
    ------
    ParameterError
        If a polygon is malformed or has zero area, or ``polygons`` is empty.

    Examples
    --------
    >>> q, ang = shape_descriptors_batch([[[0, 0], [2, 0], [2, 1], [0, 1]],
    ...                                   [[0, 0], [1, 0], [1, 3], [0, 3]]])
    >>> q.round(6).tolist(), ang.round(6).tolist()
    ([2.0, 3.0], [0.0, 90.0])
    """
    n = len(polygons)
    if n == 0:
        raise ParameterError("shape_descriptors_batch: polygons is empty")
    polys = [np.asarray(p, dtype=float) for p in polygons]
    for k, p in enumerate(polys):
        if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] < 3:
            raise ParameterError(
                f"shape_descriptors_batch: polygon {k} must have shape (m>=3, 2), got {p.shape}"
            )
    counts = np.array([p.shape[0] for p in polys])
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    v = np.concatenate(polys, axis=0)
    if not np.all(np.isfinite(v)):
        raise ParameterError("shape_descriptors_batch: polygons have non-finite vertices")
    return _batch_from_flat(v, starts, counts)


def _batch_from_flat(v, starts, counts):
    """Descriptors of polygons stored back to back in ``v`` ((N, 2)), segments by starts/counts."""
    owner = np.repeat(np.arange(len(counts)), counts)
    # Next vertex of each vertex within its own polygon.
    idx = np.arange(v.shape[0])
    nxt = idx + 1
    last = starts + counts - 1
    nxt[last] = starts
    ref = v[starts][owner]
    q = v - ref
    x, y = q[:, 0], q[:, 1]
    xn, yn = x[nxt], y[nxt]
    cr = x * yn - xn * y
    area = 0.5 * np.add.reduceat(cr, starts)
    if np.any(area == 0):
        raise ParameterError("shape_descriptors_batch: a polygon has zero area")
    cx = np.add.reduceat((x + xn) * cr, starts) / (6.0 * area)
    cy = np.add.reduceat((y + yn) * cr, starts) / (6.0 * area)
    x = x - cx[owner]
    y = y - cy[owner]
    xn, yn = x[nxt], y[nxt]
    cr = x * yn - xn * y
    sgn = np.sign(area)
    sxx = sgn * np.add.reduceat(cr * (x * x + x * xn + xn * xn), starts) / 12.0
    syy = sgn * np.add.reduceat(cr * (y * y + y * yn + yn * yn), starts) / 12.0
    sxy = sgn * np.add.reduceat(cr * (x * yn + 2.0 * x * y + 2.0 * xn * yn + xn * y), starts) / 24.0
    return _descriptors_from_moments(sxx, syy, sxy)


def ellipse_parametric_angle(a: float, b: float, phi):
    """Continuous parametric angle ``T(phi)`` of an x-aligned ellipse's point at polar angle phi.

    The ellipse point ``(a cos t, b sin t)`` lies on the ray at polar angle ``phi``
    when ``t = atan2(a sin(phi), b cos(phi))``; ``T`` is that ``t`` unwrapped so that
    it is continuous and increasing in ``phi`` (``T(phi + 2 pi) = T(phi) + 2 pi``).

    Parameters
    ----------
    a, b : float
        Semi-axes along x and y in um, > 0.
    phi : array_like of float
        Polar angles in radians.

    Returns
    -------
    ndarray of float
        Parametric angles in radians (same shape as ``phi``).
    """
    phi = np.asarray(phi, dtype=float)
    t = np.arctan2(a * np.sin(phi), b * np.cos(phi))
    # t and phi lie in the same quadrant, so |t - phi| < pi/2 after wrapping.
    d = np.mod(t - phi + np.pi, 2.0 * np.pi) - np.pi
    return phi + d


def ellipse_sector_area(a: float, b: float, phi0, phi1):
    """Exact area of the sector of an x-aligned ellipse between two rays from its centre.

    The ellipse is ``(x/a)^2 + (y/b)^2 <= 1``; the sector is swept counter-clockwise
    from the ray at polar angle ``phi0`` to the ray at ``phi1``.  With the
    parametric angle ``t = atan2(a sin(phi), b cos(phi))`` the area is
    ``a b / 2 (t1 - t0)`` (the affine map ``(x, y) -> (x/a, y/b)`` sends the sector
    to a unit-disc sector of angle ``t1 - t0`` and scales areas by ``a b``).

    Parameters
    ----------
    a, b : float
        Semi-axes along x and y in um, > 0.
    phi0, phi1 : array_like of float
        Polar angles of the two rays in radians (broadcast together).

    Returns
    -------
    float or ndarray of float
        Area in um^2: positive for ``phi1 > phi0`` (CCW sweep), negative when
        ``phi1 < phi0``; a sweep of ``2 pi`` gives the whole ellipse ``pi a b``.

    Raises
    ------
    ParameterError
        If ``a`` or ``b`` is not > 0.

    Examples
    --------
    >>> import numpy as np
    >>> float(ellipse_sector_area(2.0, 1.0, 0.0, np.pi / 2))  # a quarter: pi a b / 4
    1.5707963267948966
    """
    check_positive("ellipse_sector_area", "a", a)
    check_positive("ellipse_sector_area", "b", b)
    a, b = float(a), float(b)
    t0 = ellipse_parametric_angle(a, b, phi0)
    t1 = ellipse_parametric_angle(a, b, phi1)
    out = 0.5 * a * b * (t1 - t0)
    return float(out) if np.ndim(out) == 0 else out


def ellipse_polygon(
    a: float, b: float, n: int = 256, *, center=(0.0, 0.0), angle_deg: float = 0.0
) -> np.ndarray:
    """Polygon inscribed in an ellipse, vertices at equally spaced parametric angles.

    Parameters
    ----------
    a, b : float
        Semi-axes in um (> 0); ``a`` lies along the direction ``angle_deg``.
    n : int
        Number of vertices, >= 3.
    center : (2,) array_like of float
        Centre ``(x, y)`` in um.
    angle_deg : float
        Rotation of the ``a`` axis from +x, degrees (CCW).

    Returns
    -------
    (n, 2) ndarray of float
        CCW vertices ``(x, y)`` in um.  Its area is ``n a b sin(2 pi / n) / 2``,
        which tends to ``pi a b``.

    Raises
    ------
    ParameterError
        If ``a`` or ``b`` is not > 0, or ``n < 3``.

    Examples
    --------
    >>> ellipse_polygon(2.0, 1.0, 4).round(12)
    array([[ 2.,  0.],
           [ 0.,  1.],
           [-2.,  0.],
           [-0., -1.]])
    """
    check_positive("ellipse_polygon", "a", a)
    check_positive("ellipse_polygon", "b", b)
    if int(n) != n or n < 3:
        raise ParameterError(f"ellipse_polygon: n must be an integer >= 3, got {n!r}")
    t = 2.0 * np.pi * np.arange(int(n)) / int(n)
    x, y = a * np.cos(t), b * np.sin(t)
    th = np.radians(angle_deg)
    c, s = np.cos(th), np.sin(th)
    cx, cy = np.asarray(center, dtype=float).reshape(2)
    return np.column_stack([cx + c * x - s * y, cy + s * x + c * y])


def ellipse_signed_distance(points, a: float, b: float, *, n_iter: int = 80) -> np.ndarray:
    """Signed Euclidean distance from points to the curve of an x-aligned ellipse.

    The ellipse is ``(x/a)^2 + (y/b)^2 = 1`` centred at the origin.  The distance is
    the length to the nearest point of the curve, negative for points inside.
    Computed with Eberly's robust method (reflect into the first quadrant, bisect
    on the Lagrange parameter of the closest-point condition; vectorised, so
    ``n_iter`` bisection steps give full double precision for ``n_iter ~ 80``).

    Parameters
    ----------
    points : (N, 2) array_like of float
        Points ``(x, y)`` in um relative to the ellipse centre.
    a, b : float
        Semi-axes along x and y in um, > 0 (either may be the larger).
    n_iter : int
        Bisection steps.

    Returns
    -------
    (N,) ndarray of float
        Signed distance in um (< 0 inside, 0 on the curve, > 0 outside).

    Raises
    ------
    ParameterError
        If ``points`` is not ``(N, 2)`` or ``a``, ``b`` are not > 0.

    References
    ----------
    D. Eberly, "Distance from a Point to an Ellipse, an Ellipsoid, or a
    Hyperellipsoid", Geometric Tools (2013).

    Examples
    --------
    >>> ellipse_signed_distance([[3.0, 0.0], [0.0, 0.5], [0.0, 0.0]], 2.0, 1.0)
    array([ 1. , -0.5, -1. ])
    """
    check_positive("ellipse_signed_distance", "a", a)
    check_positive("ellipse_signed_distance", "b", b)
    p = np.asarray(points, dtype=float)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ParameterError(
            f"ellipse_signed_distance: points must have shape (N, 2), got shape {p.shape}"
        )
    # Reflect into the first quadrant with e0 >= e1 along the first coordinate.
    if a >= b:
        e0, e1 = float(a), float(b)
        y0, y1 = np.abs(p[:, 0]), np.abs(p[:, 1])
    else:
        e0, e1 = float(b), float(a)
        y0, y1 = np.abs(p[:, 1]), np.abs(p[:, 0])
    # Within 1e-9 of an axis the general root sits closer to its pole than double
    # precision resolves: snap to the axis (changes the distance by < 1e-9 b).
    y0 = np.where(y0 < 1e-9 * e0, 0.0, y0)
    y1 = np.where(y1 < 1e-9 * e1, 0.0, y1)
    inside = (y0 / e0) ** 2 + (y1 / e1) ** 2 < 1.0
    dist = np.empty(p.shape[0])

    # General case y1 > 0, y0 > 0: root s of G(s) = (r0 z0/(s+r0))^2 + (z1/(s+1))^2 - 1.
    gen = (y1 > 0) & (y0 > 0)
    z0, z1 = y0[gen] / e0, y1[gen] / e1
    g = z0 * z0 + z1 * z1 - 1.0
    r0 = (e0 / e1) ** 2
    n0 = r0 * z0
    s0 = z1 - 1.0
    s1 = np.where(g < 0, 0.0, np.hypot(n0, z1) - 1.0)
    for _ in range(int(n_iter)):
        s = 0.5 * (s0 + s1)
        ra, rb = n0 / (s + r0), z1 / (s + 1.0)
        gs = ra * ra + rb * rb - 1.0
        pos = gs > 0
        s0 = np.where(pos, s, s0)
        s1 = np.where(pos, s1, s)
    s = 0.5 * (s0 + s1)
    x0 = r0 * y0[gen] / (s + r0)
    x1 = y1[gen] / (s + 1.0)
    dist[gen] = np.hypot(x0 - y0[gen], x1 - y1[gen])

    # On the minor axis (y0 == 0): the closest point is the co-vertex.
    m = (y1 > 0) & (y0 == 0)
    dist[m] = np.abs(y1[m] - e1)
    # On the major axis (y1 == 0): off-axis closest point when deep enough inside.
    m = y1 == 0
    numer0 = e0 * y0[m]
    denom0 = e0 * e0 - e1 * e1
    near = numer0 < denom0
    with np.errstate(invalid="ignore", divide="ignore"):
        xde0 = np.where(near, numer0 / denom0 if denom0 > 0 else 0.0, 0.0)
    x0 = e0 * xde0
    x1 = e1 * np.sqrt(np.clip(1.0 - xde0 * xde0, 0.0, None))
    d_near = np.hypot(x0 - y0[m], x1)
    d_far = np.abs(y0[m] - e0)
    dist[m] = np.where(near, d_near, d_far)
    return np.where(inside, -dist, dist)
