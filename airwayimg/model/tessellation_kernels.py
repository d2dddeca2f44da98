"""Numba kernels of the curved (nearest ellipse curve) tessellation.

- :func:`_sd`: signed distance from a point to an ellipse curve centred at the origin
  and its gradient (Eberly's reduction with a safeguarded Newton root);
- :func:`_solve_vertices`: Newton solve of the triple points ``D_i = D_j = D_k``;
- :func:`_flip_to_curve`: Lawson flips until every triple point is locally empty;
- :func:`_solve_samples`: points of each bisector ``D_p = D_q`` on rays from a centre;
- :func:`_max_at`: a scatter maximum.

These are per-point loops of Newton and bisection iterations with data-dependent
branches, which numpy does not vectorise; ``benchmarks/bench_tessellation.py`` times
the tessellation they serve (360 to 100,000 cells). The serial builds serve small
problems, the threaded (``parallel=True``) builds those above :data:`_THREADED_MIN`
work items. :func:`airwayimg.testing.ellipse_signed_distance_compiled` checks
:func:`_sd` against the numpy ``ellipse_signed_distance``.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__: list[str] = []


@njit(cache=True, inline="always")
def _sd(px, py, a, b):
    """Signed distance of (px, py) (relative to the centre) to the x-aligned ellipse curve.

    Returns (d, gx, gy): d < 0 inside, and the gradient of d (outward unit normal
    of the curve at the closest point).  Eberly's reduction to the first quadrant
    with a safeguarded Newton root of his function G(s).
    """
    if a >= b:
        e0, e1, u, v = a, b, px, py
    else:
        e0, e1, u, v = b, a, py, px
    y0, y1 = abs(u), abs(v)
    # Within 1e-9 of an axis the general root sits closer to its pole than double
    # precision resolves: snap to the axis (changes the distance by < 1e-9 b).
    if y1 < 1e-9 * e1:
        y1 = 0.0
    if y0 < 1e-9 * e0:
        y0 = 0.0
    if y1 > 0.0:
        if y0 > 0.0:
            z0, z1 = y0 / e0, y1 / e1
            g = z0 * z0 + z1 * z1 - 1.0
            r0 = (e0 / e1) * (e0 / e1)
            n0 = r0 * z0
            # G(lo) >= 0 (either term alone reaches 1 there), G(hi) <= 0; G is convex
            # and decreasing, so Newton from lo climbs monotonically to the root.
            lo = max(z1 - 1.0, n0 - r0)
            hi = 0.0 if g < 0.0 else np.sqrt(n0 * n0 + z1 * z1) - 1.0
            s = lo
            for _ in range(100):
                ra = n0 / (s + r0)
                rb = z1 / (s + 1.0)
                gs = ra * ra + rb * rb - 1.0
                if gs > 0.0:
                    lo = s
                elif gs < 0.0:
                    hi = s
                else:
                    break
                if hi - lo <= 1e-15 * (1.0 + abs(s)):
                    break
                dg = -2.0 * (ra * ra / (s + r0) + rb * rb / (s + 1.0))
                sn = s - gs / dg
                if abs(sn - s) <= 1e-10 * (s + 1.0):  # scale: distance to the pole
                    # Quadratic convergence: this last step leaves an error ~1e-20.
                    if lo < sn < hi:
                        s = sn
                    break
                if not (lo < sn < hi):
                    sn = 0.5 * (lo + hi)
                s = sn
            x0 = r0 * y0 / (s + r0)
            x1 = y1 / (s + 1.0)
        else:
            x0, x1 = 0.0, e1
    else:
        numer0 = e0 * y0
        denom0 = e0 * e0 - e1 * e1
        if numer0 < denom0:
            xde0 = numer0 / denom0
            x0 = e0 * xde0
            x1 = e1 * np.sqrt(max(0.0, 1.0 - xde0 * xde0))
        else:
            x0, x1 = e0, 0.0
    dx, dy = y0 - x0, y1 - x1
    d = np.sqrt(dx * dx + dy * dy)
    if (y0 / e0) ** 2 + (y1 / e1) ** 2 < 1.0:
        d = -d
    nx, ny = x0 / (e0 * e0), x1 / (e1 * e1)
    nn = np.sqrt(nx * nx + ny * ny)
    nx, ny = nx / nn, ny / nn
    if u < 0.0:
        nx = -nx
    if v < 0.0:
        ny = -ny
    if a >= b:
        return d, nx, ny
    return d, ny, nx


def _solve_vertices_py(P, simp, todo, V0, rlim, a, b, tol):  # pragma: no cover - compiled
    """Newton solve of D_i = D_j = D_k for the triangles ``todo``; start at ``V0``.

    Returns refined vertices (copy of V0 with the solved rows) and a flag per row
    (1 solved, 0 kept the start point because Newton failed or went too far).
    """
    V = V0.copy()
    ok = np.ones(V0.shape[0], dtype=np.int8)
    for kk in prange(todo.shape[0]):
        t = todo[kk]
        i, j, k = simp[t, 0], simp[t, 1], simp[t, 2]
        x, y, good = _solve_one(P, i, j, k, V0[t, 0], V0[t, 1], a, b, tol)
        if good and (x - V0[t, 0]) ** 2 + (y - V0[t, 1]) ** 2 <= rlim[t] * rlim[t]:
            V[t, 0], V[t, 1] = x, y
        else:
            ok[t] = 0
    return V, ok


def _solve_samples_py(P, ep, eq, A, B, m, a, b, tol):  # pragma: no cover - compiled
    """Points of the bisector D_p = D_q on m rays from centre p between its rays to A and B.

    The rays pass through m evenly spaced points of the chord AB; on each ray
    r -> c_p + r u the root of
    f(r) = D_p - D_q is bracketed (f(0) < 0 since the centre is the deepest point of
    its own ellipse) and found by safeguarded Newton.  Returns (R, m, 2) points and
    the number of rays without a bracket (point left on the chord).
    """
    R = ep.shape[0]
    out = np.empty((R, m, 2))
    nbad = 0
    for e in prange(R):
        p, q = ep[e], eq[e]
        cx, cy = P[p, 0], P[p, 1]
        ax, ay = A[e, 0] - cx, A[e, 1] - cy
        bx, by = B[e, 0] - cx, B[e, 1] - cy
        tx, ty = bx - ax, by - ay
        for k in range(m):
            f = (k + 1.0) / (m + 1.0)
            wx, wy = ax + f * tx, ay + f * ty
            out[e, k, 0], out[e, k, 1] = cx + wx, cy + wy
            rc = np.sqrt(wx * wx + wy * wy)
            if not rc > 0.0:
                nbad += 1
                continue
            ux, uy = wx / rc, wy / rc
            # Safeguarded Newton from the chord point; f(0) < 0 brackets from below.
            lo, hi = 0.0, np.inf
            r = rc
            good = False
            for _ in range(60):
                x, y = cx + r * ux, cy + r * uy
                dp, gpx, gpy = _sd(x - P[p, 0], y - P[p, 1], a, b)
                dq, gqx, gqy = _sd(x - P[q, 0], y - P[q, 1], a, b)
                fv = dp - dq
                if fv > 0.0:
                    hi = r
                elif fv < 0.0:
                    lo = r
                if abs(fv) <= tol:
                    good = True
                    break
                df = (gpx - gqx) * ux + (gpy - gqy) * uy
                rn = r - fv / df if df > 0.0 else -1.0
                if not (lo < rn < hi):
                    rn = 0.5 * (lo + hi) if hi < np.inf else 1.5 * r + 1e-3 * rc
                if abs(rn - r) <= 1e-13 * rc:
                    good = True
                    break
                r = rn
            if good and r < 8.0 * rc:
                out[e, k, 0], out[e, k, 1] = cx + r * ux, cy + r * uy
            else:
                nbad += 1
    return out, nbad


# Serial and threaded builds of the two solve loops (threads only pay off for big
# tissues; on a busy machine they cost milliseconds to start).
_solve_vertices_serial = njit(cache=True)(_solve_vertices_py)
_solve_vertices_threaded = njit(cache=True, parallel=True)(_solve_vertices_py)
_solve_samples_serial = njit(cache=True)(_solve_samples_py)
_solve_samples_threaded = njit(cache=True, parallel=True)(_solve_samples_py)
_THREADED_MIN = 20000  # work items above which the threaded build is used


def _solve_vertices(P, simp, todo, V0, rlim, a, b, tol):
    f = _solve_vertices_threaded if todo.shape[0] > _THREADED_MIN else _solve_vertices_serial
    return f(P, simp, todo, V0, rlim, a, b, tol)


def _solve_samples(P, ep, eq, A, B, m, a, b, tol):
    f = _solve_samples_threaded if ep.shape[0] * m > 3 * _THREADED_MIN else _solve_samples_serial
    return f(P, ep, eq, A, B, m, a, b, tol)


@njit(cache=True)
def _orient(Ps, i, j, k):  # pragma: no cover - compiled
    return (Ps[j, 0] - Ps[i, 0]) * (Ps[k, 1] - Ps[i, 1]) - (Ps[j, 1] - Ps[i, 1]) * (
        Ps[k, 0] - Ps[i, 0]
    )


@njit(cache=True)
def _residual(P, i, j, k, x, y, a, b):  # pragma: no cover - compiled
    di, gix, giy = _sd(x - P[i, 0], y - P[i, 1], a, b)
    dj, gjx, gjy = _sd(x - P[j, 0], y - P[j, 1], a, b)
    dk, gkx, gky = _sd(x - P[k, 0], y - P[k, 1], a, b)
    return di - dj, di - dk, gix - gjx, giy - gjy, gix - gkx, giy - gky


@njit(cache=True)
def _solve_one(P, i, j, k, x, y, a, b, tol):  # pragma: no cover - compiled
    """Damped Newton solve of D_i = D_j = D_k from (x, y); returns (x, y, converged).

    A full step is taken when it lowers |F|, else it is halved (up to 20 times), so
    poor starts (near-coincident centres) still converge.
    """
    f1, f2, j11, j12, j21, j22 = _residual(P, i, j, k, x, y, a, b)
    for _ in range(60):
        if abs(f1) <= tol and abs(f2) <= tol:
            return x, y, True
        det = j11 * j22 - j12 * j21
        if det == 0.0:
            return x, y, False
        dx = (j22 * f1 - j12 * f2) / det
        dy = (-j21 * f1 + j11 * f2) / det
        r0 = f1 * f1 + f2 * f2
        lam = 1.0
        for _ in range(20):
            xn, yn = x - lam * dx, y - lam * dy
            g1, g2, k11, k12, k21, k22 = _residual(P, i, j, k, xn, yn, a, b)
            if g1 * g1 + g2 * g2 < r0:
                break
            lam *= 0.5
        x, y = xn, yn
        f1, f2, j11, j12, j21, j22 = g1, g2, k11, k12, k21, k22
    return x, y, False


@njit(cache=True)
def _flip_to_curve(P, Ps, simp, nbr, V, ok, sx, a, b, tol, max_pass):  # pragma: no cover
    """Lawson flips until every triangle's triple point is nearest to its own three cells.

    For the triangle t = (a0, e1, e2) and its neighbour u = (s, e2, e1) across the edge
    (e1, e2): when ellipse s is nearer to t's triple point than a0, e1, e2 are, the
    curved diagram has the edge (a0, s) instead of (e1, e2): flip (if the quad is
    convex in the rescaled frame) and re-solve both triple points.  ``simp`` (CCW),
    ``nbr``, ``V`` and ``ok`` are updated in place; returns the number of flips.
    """
    T = simp.shape[0]
    dirty = np.ones(T, dtype=np.bool_)
    flips = 0
    for _ in range(max_pass):
        changed = 0
        nxt = np.zeros(T, dtype=np.bool_)
        for t in range(T):
            if not dirty[t] or ok[t] == 0:
                continue
            for kk in range(3):
                u = nbr[t, kk]
                if u < 0:
                    continue
                a0 = simp[t, kk]
                e1 = simp[t, (kk + 1) % 3]
                e2 = simp[t, (kk + 2) % 3]
                mu = 0
                for m in range(3):
                    if simp[u, m] != e1 and simp[u, m] != e2:
                        mu = m
                s_ = simp[u, mu]
                x, y = V[t, 0], V[t, 1]
                d0 = _sd(x - P[a0, 0], y - P[a0, 1], a, b)[0]
                ds = _sd(x - P[s_, 0], y - P[s_, 1], a, b)[0]
                if ds >= d0 - tol:
                    continue
                if _orient(Ps, a0, e1, s_) <= 0.0 or _orient(Ps, a0, s_, e2) <= 0.0:
                    continue
                n_t_e1 = nbr[t, (kk + 1) % 3]
                n_t_e2 = nbr[t, (kk + 2) % 3]
                n_u_e2 = nbr[u, (mu + 1) % 3]
                n_u_e1 = nbr[u, (mu + 2) % 3]
                simp[t, 0], simp[t, 1], simp[t, 2] = a0, e1, s_
                nbr[t, 0], nbr[t, 1], nbr[t, 2] = n_u_e2, u, n_t_e2
                simp[u, 0], simp[u, 1], simp[u, 2] = a0, s_, e2
                nbr[u, 0], nbr[u, 1], nbr[u, 2] = n_u_e1, n_t_e1, t
                if n_u_e2 >= 0:
                    for m in range(3):
                        if nbr[n_u_e2, m] == u:
                            nbr[n_u_e2, m] = t
                if n_t_e1 >= 0:
                    for m in range(3):
                        if nbr[n_t_e1, m] == t:
                            nbr[n_t_e1, m] = u
                for tt in (t, u):
                    i, j, k = simp[tt, 0], simp[tt, 1], simp[tt, 2]
                    # Start from the affine circumcentre (rescaled frame -> um).
                    bx, by = Ps[j, 0] - Ps[i, 0], Ps[j, 1] - Ps[i, 1]
                    cx, cy = Ps[k, 0] - Ps[i, 0], Ps[k, 1] - Ps[i, 1]
                    dd = 2.0 * (bx * cy - by * cx)
                    b2, c2 = bx * bx + by * by, cx * cx + cy * cy
                    x0 = (Ps[i, 0] + (cy * b2 - by * c2) / dd) / sx
                    y0 = Ps[i, 1] + (bx * c2 - cx * b2) / dd
                    xs, ys, good = _solve_one(P, i, j, k, x0, y0, a, b, tol)
                    r2 = (x0 - P[i, 0]) ** 2 + (y0 - P[i, 1]) ** 2
                    if good and (xs - x0) ** 2 + (ys - y0) ** 2 <= 9.0 * r2:
                        V[tt, 0], V[tt, 1] = xs, ys
                        ok[tt] = 1
                    else:
                        V[tt, 0], V[tt, 1] = x0, y0
                        ok[tt] = 0
                    nxt[tt] = True
                    for m in range(3):
                        if nbr[tt, m] >= 0:
                            nxt[nbr[tt, m]] = True
                flips += 1
                changed += 1
                break
        dirty = nxt
        if changed == 0:
            break
    return flips


@njit(cache=True)
def _max_at(idx, val, n):  # pragma: no cover - compiled
    out = np.zeros(n)
    for k in range(idx.shape[0]):
        out[idx[k]] = max(out[idx[k]], val[k])
    return out
