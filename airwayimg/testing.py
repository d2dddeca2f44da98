"""Test oracles: slow, obviously-right forms that the fast library code is checked against.

Nothing in the pipeline imports this module. It lives in the package (as
``numpy.testing`` does) rather than under ``tests/`` because the benchmarks use the
same oracles (``benchmarks/bench_sticks.py``, ``benchmarks/bench_tessellation.py``)
and import them from the installed package.

- :func:`grid_stick_filter_reference`: the grid stick filter, one shift per offset;
- :func:`ellipse_signed_distance_compiled`: the compiled per-point distance the
  tessellation kernels use, vectorised for comparison with
  :func:`airwayimg.model.geometry.ellipse_signed_distance`;
- :func:`nearest_ellipse_labels` and :func:`tessellation_iou`: the brute-force
  nearest-ellipse map and the per-cell agreement of a tessellation with it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ._validate import check_positive
from .errors import ParameterError
from .model.geometry import ellipse_signed_distance
from .model.params import ModelParams
from .model.tessellation import Tessellation
from .model.tessellation_kernels import _sd
from .reconstruct.sticks import _check_length_px, _offsets_cached, rasterize_stick

__all__ = [
    "ellipse_signed_distance_compiled",
    "grid_stick_filter_reference",
    "nearest_ellipse_labels",
    "tessellation_iou",
]


def grid_stick_filter_reference(mask, length_px=(25.0, 30.0)) -> np.ndarray:
    """Obviously-right numpy form of the grid stick filter (``border='black'``; slow).

    One shifted AND per integer stick offset (both end pixels white), then one
    shifted OR per pixel of the rasterised stick: what
    :func:`airwayimg.reconstruct.sticks.stick_filter` computes with its prefix
    trees of bit shifts.

    Examples
    --------
    >>> m = np.zeros((5, 60), dtype=bool); m[2, 3] = m[2, 30] = True
    >>> int(grid_stick_filter_reference(m).sum())
    28
    """
    m = np.asarray(mask, dtype=bool)
    h, w = m.shape
    lo, hi = _check_length_px("grid_stick_filter_reference", length_px)
    r = math.floor(hi)
    pm = np.zeros((h + 2 * r, w + 2 * r), dtype=bool)
    pm[r : r + h, r : r + w] = m
    po = np.zeros_like(pm)
    for dr, dc in _offsets_cached(lo, hi):
        accepted = m & pm[r + dr : r + dr + h, r + dc : r + dc + w]
        for qr, qc in rasterize_stick(dr, dc):
            po[r + qr : r + qr + h, r + qc : r + qc + w] |= accepted
    return po[r : r + h, r : r + w].copy()


@njit(cache=True)
def _sd_many(P, a, b):  # pragma: no cover - compiled
    out = np.empty(P.shape[0])
    for k in range(P.shape[0]):
        out[k] = _sd(P[k, 0], P[k, 1], a, b)[0]
    return out


def ellipse_signed_distance_compiled(points, a_um: float, b_um: float) -> np.ndarray:
    """Signed distance of (N, 2) points to the ellipse curve by the compiled kernel.

    The per-point function the tessellation's numba kernels call, applied to each
    point; it must agree with the numpy
    :func:`~airwayimg.model.geometry.ellipse_signed_distance`.

    Examples
    --------
    >>> float(ellipse_signed_distance_compiled([[0.0, 0.0]], 6.9, 4.7)[0])
    -4.7
    """
    p = np.ascontiguousarray(np.asarray(points, dtype=float).reshape(-1, 2))
    return _sd_many(p, float(a_um), float(b_um))


def nearest_ellipse_labels(
    points, centers, *, height_um, a_um=ModelParams.a_um, b_um=ModelParams.b_um
) -> np.ndarray:
    """Brute-force nearest ellipse of each point by signed distance to the ellipse curves.

    The reference the tessellation is checked against: each point goes to the
    ellipse whose curve is nearest in Euclidean distance, the distance being signed
    (negative inside, :func:`~airwayimg.model.geometry.ellipse_signed_distance`), so a
    point inside several overlapping ellipses goes to the one it lies deepest in.
    Periodic in y.  Candidates are the nearest centres in the ellipse norm ``rho``;
    the search is certified: every ellipse farther than the last candidate (norm
    ``rho_k``) has signed distance at least ``(rho_k - 1) b`` (``rho_k >= 1``) or
    ``(rho_k - 1) a`` (``rho_k < 1``), for ``b <= a``, and the candidate list grows
    until that bound exceeds the best distance found.

    Parameters
    ----------
    points : (N, 2) array_like of float
        Query points ``(x, y)`` in um.
    centers : (n, 2) array_like of float
        Ellipse centres in um (y taken modulo ``height_um``).
    height_um : float
        Period in y, um.
    a_um, b_um : float, optional
        Semi-axes along x and y, um (default: those of
        :class:`~airwayimg.model.params.ModelParams`).

    Returns
    -------
    (N,) ndarray of int
        Index of the nearest ellipse of each point (ties go to the lower index).

    Raises
    ------
    ParameterError
        On bad shapes or non-positive lengths.
    """
    from scipy.spatial import cKDTree

    func = "nearest_ellipse_labels"
    pts = np.asarray(points, dtype=float)
    c = np.asarray(centers, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise ParameterError(f"{func}: points must have shape (N, 2), got shape {pts.shape}")
    if c.ndim != 2 or c.shape[1] != 2 or c.shape[0] < 1:
        raise ParameterError(f"{func}: centers must have shape (n, 2), got shape {c.shape}")
    check_positive(func, "height_um", height_um)
    check_positive(func, "a_um", a_um)
    check_positive(func, "b_um", b_um)
    h, a, b = float(height_um), float(a_um), float(b_um)
    n = c.shape[0]
    c = c.copy()
    c[:, 1] = np.mod(c[:, 1], h)
    allc = np.concatenate([c, c + [0.0, h], c - [0.0, h]])
    own = np.tile(np.arange(n), 3)
    scale = np.array([1.0 / a, 1.0 / b])
    tree = cKDTree(allc * scale)
    q = pts.copy()
    q[:, 1] = np.mod(q[:, 1], h)
    lo_ax, hi_ax = min(a, b), max(a, b)
    labels = np.full(q.shape[0], -1, dtype=np.intp)
    todo = np.arange(q.shape[0])
    k = 8
    while todo.size:
        k = min(k, allc.shape[0])
        rho, idx = tree.query(q[todo] * scale, k=k)
        rho = rho.reshape(len(todo), k)
        idx = idx.reshape(len(todo), k)
        rel = q[todo][:, None, :] - allc[idx]
        d = ellipse_signed_distance(rel.reshape(-1, 2), a, b).reshape(len(todo), k)
        # Ties (equal distance) go to the lower cell index.
        lab = own[idx]
        best = np.min(d, axis=1)
        cand = np.where(d <= best[:, None], lab, np.iinfo(np.intp).max)
        win = cand.min(axis=1)
        rk = rho[:, -1]
        bound = np.where(rk >= 1.0, (rk - 1.0) * lo_ax, (rk - 1.0) * hi_ax)
        done = (bound > best) | (k >= allc.shape[0])
        labels[todo[done]] = win[done]
        todo = todo[~done]
        k *= 2
    return labels


def tessellation_iou(
    tess: Tessellation, *, a_um=ModelParams.a_um, b_um=ModelParams.b_um, step_um=0.2
) -> np.ndarray:
    """Per-cell intersection over union of the polygons with the brute-force ellipse map.

    A grid of spacing about ``step_um`` over ``[xmin, xmax] x [0, H)`` is labelled with
    :func:`nearest_ellipse_labels` (points outside the x bounds are not in any cell);
    each polygon (and its copies shifted by +-H) is rasterised on the same grid by
    point-in-polygon; IoU_i = |P_i & B_i| / |P_i | B_i|.

    Parameters
    ----------
    tess : Tessellation
        Output of :func:`tessellate`.
    a_um, b_um : float, optional
        The semi-axes the tessellation was made with, um (default: those of
        :class:`~airwayimg.model.params.ModelParams`).
    step_um : float
        Grid spacing, um (> 0).

    Returns
    -------
    (n,) ndarray of float
        IoU of each cell in [0, 1].

    Raises
    ------
    ParameterError
        If ``step_um`` is not > 0.
    """
    from matplotlib.path import Path

    check_positive("tessellation_iou", "step_um", step_um)
    h = float(tess.height_um)
    x0, x1 = tess.x_bounds_um
    nx = max(1, int(round((x1 - x0) / step_um)))
    ny = max(1, int(round(h / step_um)))
    hx, hy = (x1 - x0) / nx, h / ny
    gx = x0 + (np.arange(nx) + 0.5) * hx
    gy = (np.arange(ny) + 0.5) * hy
    X, Y = np.meshgrid(gx, gy)  # (ny, nx)
    brute = nearest_ellipse_labels(
        np.column_stack([X.ravel(), Y.ravel()]), tess.centers, height_um=h, a_um=a_um, b_um=b_um
    ).reshape(ny, nx)
    n = tess.n_cells
    bcount = np.bincount(brute.ravel(), minlength=n)
    iou = np.zeros(n)
    for i, poly in enumerate(tess.polygons):
        path = Path(poly)
        xlo, ylo = poly.min(axis=0)
        xhi, yhi = poly.max(axis=0)
        ix = np.arange(max(0, int(np.floor((xlo - x0) / hx)) - 1),
                       min(nx, int(np.ceil((xhi - x0) / hx)) + 1))
        jy = np.arange(int(np.floor(ylo / hy)) - 1, int(np.ceil(yhi / hy)) + 1)
        JX, JY = np.meshgrid(ix, jy)
        px = x0 + (JX + 0.5) * hx
        py = (JY + 0.5) * hy
        inside = path.contains_points(np.column_stack([px.ravel(), py.ravel()]))
        rows = np.mod(JY.ravel()[inside], ny)
        cols = JX.ravel()[inside]
        flat = np.unique(rows * nx + cols)  # unique even if the polygon spans > H
        inter = np.count_nonzero(brute.ravel()[flat] == i)
        union = flat.size + bcount[i] - inter
        iou[i] = inter / union if union else 0.0
    return iou
