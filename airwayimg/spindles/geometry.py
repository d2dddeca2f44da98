"""Mitotic-spindle orientation relative to the local tube axis.

A spindle is two pole positions (um). For its midpoint ``m`` we find the nearest
point ``f`` on the central axis, not merely the nearest station: first the foot
of the perpendicular on the nearest segment of the station polyline, then a few
Newton steps on the cubic Hermite curve through that segment's two stations and
their tangents (exact for a straight axis; on a curved axis this removes the
chord error). The unit tangent ``t`` is that curve's direction at ``f``. The
radial unit vector ``r`` is ``m - f`` made orthogonal to ``t``; ``b = t x r``
completes the local frame, so ``(t, b)`` spans the
epithelial plane. With the unit spindle vector ``v`` (pole 2 - pole 1)

- ``angle_to_axis_deg`` = arccos(|v.t|), in [0, 90];
- ``in_plane_angle_deg`` = angle between t and the projection of v on the
  epithelial plane, arctan(|v.b| / |v.t|), in [0, 90];
- ``tilt_deg`` = arcsin(|v.r|), the apical-basal tilt, in [0, 90].

All three use absolute values, so the order of the poles does not matter.
(Numerically the angles are computed with ``arctan2`` of the frame components,
which is exact near 0 and 90 degrees where arccos/arcsin lose precision.)

When the midpoint lies on the axis (``|r| < 1e-6`` um) the radial direction is
undefined: we then use the unit vector orthogonal to ``t`` built from the
coordinate axis least aligned with ``t`` (x before y before z on ties) and set
``radial_defined`` to False. When the projection of ``v`` on the epithelial
plane vanishes (a purely radial spindle), ``in_plane_angle_deg`` is NaN.

Null distributions for an isotropic (uniformly random 3-D) spindle direction:
cos(angle_to_axis) ~ U(0, 1), sin(tilt) ~ U(0, 1) and in_plane_angle ~ U(0, 90)
(the projection of an isotropic direction on a plane has a uniform polar angle).
:func:`angle_summary` tests each with a one-sample Kolmogorov-Smirnov test.

References
----------
Supplementary file S1 (3D airway tube reconstruction); ``docs/method.md``, "Spindle
angles".
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from .._geometry import arc_length, unit_vectors
from ..errors import ParameterError, SpindleFileError
from ..reconstruct.contours import loops_from_frame
from ..reconstruct.types import Axis
from .reading import POLE_COLUMNS_UM

__all__ = ["ANGLE_COLUMNS", "ANGLE_NAMES", "spindle_angles"]

#: The three angles, in the order they are reported.
ANGLE_NAMES = ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg")

#: Leading columns of :func:`spindle_angles` (carried input columns follow).
ANGLE_COLUMNS = [
    "spindle_id",
    "x_um",
    "y_um",
    "z_um",
    "station",
    "s_um",
    "distance_to_axis_um",
    "angle_to_axis_deg",
    "in_plane_angle_deg",
    "tilt_deg",
    "outside_wall",
    "spindle_length_um",
    "radial_defined",
    "beyond_axis_end",
    "branch_id",
    "near_branch_point",
]

_RADIAL_TOL_UM = 1e-6


def _axis_arrays(axis: Axis):
    """Validated station points (K, 3), unit tangents (K, 3), arc length (K,)."""
    P = np.asarray(axis.points_um, float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) == 0:
        raise ParameterError(
            f"spindle_angles: axis.points_um must have shape (K, 3) with K >= 1, got {P.shape}"
        )
    if not np.all(np.isfinite(P)):
        raise ParameterError("spindle_angles: axis.points_um contains NaN or infinite values")
    T = np.asarray(axis.tangents, float).reshape(P.shape)
    T, tn = unit_vectors(T)
    bad = ~np.isfinite(tn) | (tn < 1e-12)
    if np.any(bad):
        if len(P) < 2:
            raise ParameterError("spindle_angles: the single axis station has no usable tangent")
        fd, fn = unit_vectors(np.gradient(P, axis=0))
        if np.any(bad & (~np.isfinite(fn) | (fn < 1e-12))):
            raise ParameterError(
                "spindle_angles: axis tangents are zero or NaN and cannot be "
                "estimated from the stations"
            )
        T[bad] = fd[bad]
    s = arc_length(P)
    return P, T, s


def _hermite_foot(m, P, T, D, L2, j, u, n_iter=8):
    """Newton search of the nearest point to ``m`` on the Hermite curve of segment ``j``.

    Returns (u, foot, unit tangent, squared distance, j).
    """
    L = np.sqrt(L2[j])
    p0, p1 = P[j], P[j + 1]
    s0 = np.where(np.einsum("ij,ij->i", T[j], D[j]) < 0, -1.0, 1.0)
    s1 = np.where(np.einsum("ij,ij->i", T[j + 1], D[j]) < 0, -1.0, 1.0)
    m0 = T[j] * (s0 * L)[:, None]
    m1 = T[j + 1] * (s1 * L)[:, None]

    def curve(uu):
        u2, u3 = uu * uu, uu * uu * uu
        h = [2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + uu, -2 * u3 + 3 * u2, u3 - u2]
        dh = [6 * u2 - 6 * uu, 3 * u2 - 4 * uu + 1, -6 * u2 + 6 * uu, 3 * u2 - 2 * uu]
        ddh = [12 * uu - 6, 6 * uu - 4, -12 * uu + 6, 6 * uu - 2]
        basis = (p0, m0, p1, m1)
        return [sum(w[:, None] * b for w, b in zip(hh, basis, strict=True)) for hh in (h, dh, ddh)]

    for _ in range(n_iter):  # Newton steps on (c(u) - m) . c'(u) = 0
        c, c1, c2 = curve(u)
        w = c - m
        f = np.einsum("ij,ij->i", w, c1)
        fp = np.einsum("ij,ij->i", c1, c1) + np.einsum("ij,ij->i", w, c2)
        step = np.where(fp > 0, f / np.where(fp > 0, fp, 1.0), 0.0)
        u = np.clip(u - np.clip(step, -0.5, 0.5), 0.0, 1.0)
    foot, c1, _ = curve(u)
    t, tn = unit_vectors(c1 * s0[:, None])
    flat = ~np.isfinite(tn) | (tn < 1e-9 * np.maximum(L, 1e-300))
    if np.any(flat):  # zero-length segment: keep the station tangent
        t[flat] = T[j[flat]]
    d2 = np.einsum("ij,ij->i", m - foot, m - foot)
    return u, foot, t, d2, j


def _project(m, P, T, s, chunk=512):
    """Nearest point on the axis curve for each row of ``m``.

    The nearest point on the station polyline is found first (foot of the
    perpendicular on the nearest segment), then refined by Newton steps on the
    cubic Hermite curve through the two stations of that segment and their
    tangents; the tangent is that curve's unit derivative there.

    Returns foot (M, 3), tangent (M, 3), arc length (M,), nearest station (M,),
    beyond_end (M,) bool.
    """
    M, K = len(m), len(P)
    if K == 1:
        return (
            np.repeat(P, M, 0),
            np.repeat(T, M, 0),
            np.zeros(M),
            np.zeros(M, int),
            np.ones(M, bool),
        )
    A, D = P[:-1], np.diff(P, axis=0)
    L2 = np.einsum("ij,ij->i", D, D)
    safe = np.where(L2 > 0, L2, 1.0)
    j_all = np.empty(M, int)
    u_all = np.empty(M)
    uraw_all = np.empty(M)
    for lo in range(0, M, chunk):
        c = m[lo : lo + chunk]
        w = c[:, None, :] - A[None]
        uraw = np.where(L2 > 0, np.einsum("mkj,kj->mk", w, D) / safe, 0.0)
        u = np.clip(uraw, 0.0, 1.0)
        foot = A[None] + u[..., None] * D[None]
        d2 = np.einsum("mkj,mkj->mk", c[:, None, :] - foot, c[:, None, :] - foot)
        j = np.argmin(d2, axis=1)
        rows = np.arange(len(c))
        j_all[lo : lo + chunk] = j
        u_all[lo : lo + chunk] = u[rows, j]
        uraw_all[lo : lo + chunk] = uraw[rows, j]
    # Refine on the cubic Hermite curve through the stations with their tangents (exact for a
    # straight axis; on a circle of radius R with stations h apart the chord would misplace
    # the foot by up to h^2 / (8 R), which tilts r by that over the distance to the axis).
    # The refined foot may lie on a neighbouring segment: try j - 1, j, j + 1, keep the nearest.
    best = None
    for shift, u0 in ((0, u_all), (-1, np.ones(M)), (1, np.zeros(M))):
        jj = np.clip(j_all + shift, 0, K - 2)
        cand = _hermite_foot(m, P, T, D, L2, jj, u0.copy())
        if best is None:
            best = cand
            continue
        better = cand[3] < best[3] - 1e-12
        best = tuple(
            np.where(better.reshape((-1,) + (1,) * (np.ndim(x) - 1)), y, x)
            for x, y in zip(best, cand, strict=True)
        )
    u, foot, t, _, j = best
    j = j.astype(int)
    arc = s[j] + u * np.sqrt(L2[j])
    station = j + (u >= 0.5)
    beyond = ((j_all == 0) & (uraw_all < -1e-9)) | ((j_all == K - 2) & (uraw_all > 1 + 1e-9))
    return foot, t, arc, station.astype(int), beyond


def _fallback_radial(t):
    """Deterministic unit vector orthogonal to each t: from the least aligned coordinate axis."""
    e = np.zeros_like(t)
    e[np.arange(len(t)), np.argmin(np.abs(t), axis=1)] = 1.0
    r = e - np.einsum("ij,ij->i", e, t)[:, None] * t
    return unit_vectors(r)[0]


def _loops_by_slice(contours: pd.DataFrame):
    """{z_index: [(kind, matplotlib Path in um), ...]} from a contours.csv frame."""
    from matplotlib.path import Path as MplPath

    # points_rc in um: the x/y columns divided by a unit voxel size (exact)
    loops = loops_from_frame(contours, voxel_size_um=(1.0, 1.0, 1.0))
    return {
        z: [(lp.kind, MplPath(lp.xy_um((1.0, 1.0)))) for lp in row]
        for z, row in enumerate(loops)
        if row
    }


def _z_step(contours, z_step_um):
    if z_step_um is not None:
        return float(z_step_um)
    if "z_um" in contours.columns:
        zi = contours["z_index"].to_numpy(float)
        zu = contours["z_um"].to_numpy(float)
        ok = zi > 0
        if np.any(ok):
            return float(np.median(zu[ok] / zi[ok]))
    return None


def _outside_wall(mid, contours, z_step_um):
    """Nullable-boolean array: True when a midpoint is not in the wall of its nearest slice."""
    by_slice = _loops_by_slice(contours)
    dz = _z_step(contours, z_step_um)
    if dz is not None:
        k = np.rint(mid[:, 2] / dz).astype(int)
    else:  # no z step known: nearest slice that has contours
        present = np.array(sorted(by_slice) or [0])
        k = present[np.argmin(np.abs(present[None, :] - mid[:, 2:3]), axis=1)]
    out = np.ones(len(mid), bool)
    for kk in np.unique(k):
        sel = np.flatnonzero(k == kk)
        loops = by_slice.get(int(kk), [])
        if not loops:
            continue
        pts = mid[sel, :2]
        n_basal = np.zeros(len(sel), int)
        n_apical = np.zeros(len(sel), int)
        for kind, path in loops:
            inside = path.contains_points(pts)
            if kind == "apical":
                n_apical += inside
            else:
                n_basal += inside
        # in the wall: inside a basal loop and not inside an apical loop nested in it
        # (n_basal > n_apical also handles a tissue island inside a lumen).
        out[sel] = ~(n_basal > n_apical)
    return out


def spindle_angles(spindles, axis: Axis, *, contours=None, z_step_um=None) -> pd.DataFrame:
    """Angles of each spindle to the local tube axis.

    Parameters
    ----------
    spindles : DataFrame
        As :func:`read_spindles` returns: ``spindle_id`` (optional) and
        ``x1_um, y1_um, z1_um, x2_um, y2_um, z2_um``; other columns are carried.
    axis : Axis
        The central axis (stations in um, unit tangents); for a tree, every branch.
    contours : DataFrame, optional
        ``contours.csv`` of the process folder (``z_index, z_um, loop_id, kind,
        point_index, x_um, y_um``), used for ``outside_wall``. Without it that
        column is missing-valued (<NA>).
    z_step_um : float, optional
        Slice spacing dz, to find the slice nearest each midpoint
        (``rint(z_um / dz)``). Default: inferred from ``contours``' ``z_um /
        z_index``; if that is impossible, the nearest slice that has contours.

    Returns
    -------
    DataFrame
        One row per spindle, columns :data:`ANGLE_COLUMNS` then the carried ones:
        ``x_um, y_um, z_um`` the midpoint; ``station`` the axis station nearest the
        foot point; ``s_um`` the arc length of the foot point (the nearest point
        on the axis curve, see the module notes); ``distance_to_axis_um`` from the midpoint to it;
        the three angles in degrees, each in [0, 90]; ``outside_wall`` True when
        the midpoint is not in the wall of the nearest slice (inside a basal loop
        and not inside an apical one; also True when that slice has no contours);
        ``spindle_length_um``; ``radial_defined`` False when the midpoint is on
        the axis (see module notes); ``beyond_axis_end`` True when the midpoint
        projects past the first or last station (the foot is then the end station);
        ``branch_id`` the branch of the axis tree the spindle is measured against (the
        nearest; ``station`` and ``s_um`` are that branch's) and ``near_branch_point``
        whether its station is near a branch point (its angles are less certain there).

    Raises
    ------
    ParameterError
        Missing pole columns, non-finite coordinates, or an unusable axis.
    SpindleFileError
        A spindle with coincident poles (named by its id).

    Examples
    --------
    >>> import numpy as np, pandas as pd
    >>> from airwayimg.reconstruct.types import Axis
    >>> z = np.arange(0.0, 50.0, 5.0)
    >>> ax = Axis(points_um=np.column_stack([0 * z, 0 * z, z]),
    ...           tangents=np.tile([0.0, 0.0, 1.0], (len(z), 1)), n_points=np.ones(len(z), int),
    ...           lumen_radius_um=z * 0 + 10, outer_radius_um=z * 0 + 20,
    ...           apical_circumference_um=z * 0, basal_circumference_um=z * 0)
    >>> sp = pd.DataFrame({"x1_um": [15.0], "y1_um": [-2.5], "z1_um": [20.0],
    ...                    "x2_um": [15.0], "y2_um": [2.5], "z2_um": [25.0]})
    >>> row = spindle_angles(sp, ax).iloc[0]
    >>> [round(float(row[c]), 3) for c in ("angle_to_axis_deg", "in_plane_angle_deg", "tilt_deg")]
    [45.0, 45.0, 0.0]
    """
    if not isinstance(spindles, pd.DataFrame):
        raise ParameterError(
            f"spindle_angles: spindles must be a DataFrame, got {type(spindles).__name__}"
        )
    missing = [c for c in POLE_COLUMNS_UM if c not in spindles.columns]
    if missing:
        raise ParameterError(
            f"spindle_angles: spindles lacks column(s) {', '.join(missing)} "
            "(use read_spindles to build the table)"
        )
    n = len(spindles)
    poles = spindles[POLE_COLUMNS_UM].to_numpy(float)
    if not np.all(np.isfinite(poles)):
        i = int(np.flatnonzero(~np.all(np.isfinite(poles), axis=1))[0])
        raise ParameterError(
            f"spindle_angles: spindle row {i + 1} has a NaN or infinite coordinate"
        )
    if "spindle_id" in spindles.columns:
        ids = spindles["spindle_id"].to_numpy()
    else:
        ids = np.arange(1, n + 1)
    p1, p2 = poles[:, :3], poles[:, 3:]
    v = p2 - p1
    length = np.linalg.norm(v, axis=1)
    if np.any(length == 0):
        k = int(np.flatnonzero(length == 0)[0])
        raise SpindleFileError(f"spindle {ids[k]!s} has coincident poles (a zero-length spindle)")
    mid = (p1 + p2) * 0.5

    # a tree: each spindle against its nearest branch
    foot, t = np.zeros((n, 3)), np.zeros((n, 3))
    arc, station, beyond = np.zeros(n), np.zeros(n, int), np.zeros(n, bool)
    branch, near_bp = np.zeros(n, int), np.zeros(n, bool)
    best = np.full(n, np.inf)
    for bid in range(max(axis.n_branches, 1)):
        one = axis.branch(bid) if axis.n_branches > 1 else axis
        P, T, s = _axis_arrays(one)
        if not n:
            continue
        f_b, t_b, a_b, st_b, be_b = _project(mid, P, T, s)
        d_b = np.linalg.norm(mid - f_b, axis=1)
        win = d_b < best
        best[win] = d_b[win]
        foot[win], t[win], arc[win], station[win], beyond[win] = (
            f_b[win], t_b[win], a_b[win], st_b[win], be_b[win])
        branch[win] = bid
        near_bp[win] = one.near_branch_points[st_b[win]]
    d = mid - foot
    dist = np.linalg.norm(d, axis=1)
    r = d - np.einsum("ij,ij->i", d, t)[:, None] * t
    rn = np.linalg.norm(r, axis=1)
    radial_ok = rn > _RADIAL_TOL_UM
    r = np.where(radial_ok[:, None], r / np.where(radial_ok, rn, 1.0)[:, None], 0.0)
    if np.any(~radial_ok):
        r[~radial_ok] = _fallback_radial(t[~radial_ok])
    b = np.cross(t, r)
    vn = v / length[:, None]
    a_t = np.abs(np.einsum("ij,ij->i", vn, t))
    a_r = np.abs(np.einsum("ij,ij->i", vn, r))
    a_b = np.abs(np.einsum("ij,ij->i", vn, b))
    plane = np.hypot(a_t, a_b)
    angle_axis = np.degrees(np.arctan2(np.hypot(a_r, a_b), a_t))
    tilt = np.degrees(np.arctan2(a_r, plane))
    with np.errstate(invalid="ignore"):
        in_plane = np.where(plane > 1e-9, np.degrees(np.arctan2(a_b, a_t)), np.nan)

    if contours is not None and n:
        outside = pd.array(_outside_wall(mid, contours, z_step_um), dtype="boolean")
    else:
        outside = pd.array([pd.NA] * n, dtype="boolean")

    out = pd.DataFrame(
        {
            "spindle_id": ids,
            "x_um": mid[:, 0],
            "y_um": mid[:, 1],
            "z_um": mid[:, 2],
            "station": station.astype(int),
            "s_um": arc,
            "distance_to_axis_um": dist,
            "angle_to_axis_deg": angle_axis,
            "in_plane_angle_deg": in_plane,
            "tilt_deg": tilt,
            "outside_wall": outside,
            "spindle_length_um": length,
            "radial_defined": radial_ok,
            "beyond_axis_end": beyond.astype(bool),
            "branch_id": branch,
            "near_branch_point": near_bp,
        },
        columns=ANGLE_COLUMNS,
    )
    skip = set(POLE_COLUMNS_UM) | {"spindle_id"}
    for c in spindles.columns:
        if c in skip:
            continue
        out[c if c not in out.columns else f"input_{c}"] = spindles[c].to_numpy()
    return out
