"""The ends of the axis: to the stack's face, or to the centre of a closed tip.

Where the tube leaves the stack, its sections perpendicular to the axis are cut by the
face over the last ~R cot(theta) of the tube (R its radius, theta its angle to the
face). There the axis follows the centroids of the lumen's sections *parallel* to the
face (every plane cut of a cylinder has its centroid on the axis), from a lumen radius
before the last perpendicular station down to the face, through a least-squares line
fitted to them: the end is measured, not extrapolated from a tangent (a tangent 3
degrees off, or the bend of a curved tube, put the face end 2-4 um off). A tube that
meets the face at less than 30 degrees, or whose face sections are not found, is
extrapolated along its end tangent as before.

At a closed bud tip the axis ends at the centre of the tip's cap: one tube radius
behind the cap's pole, for the lumen (its pole on the end ray, the radius measured
1.5-2.2 radii behind it) and for the outer (basal) surface when the caller gives it.
The segmentation shortens a lumen's cap (sticks bridge the lumen where it narrows,
lumen near the tip is lost to the dim-cell test) and a dim cell at the tip dents the
outer cap: both move a centre back, so the farther of the two is taken, the outer one
at most 0.6 lumen radii beyond the lumen's (a speck joined to the outer cap must not
carry the end out). See :mod:`airwayimg.reconstruct.axis` for the measured accuracy.
"""

from __future__ import annotations

import numpy as np

from ..._geometry import arc_length, polyline_distance, unit_vectors
from .sections import _cross_sections


def _ray_box_exit(p, t, lo, hi):
    """Distance along unit t from p (inside the box) to the box's boundary."""
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = np.where(t > 1e-12, (hi - p) / t, np.where(t < -1e-12, (lo - p) / t, np.inf))
    return float(max(0.0, np.min(ta)))


def _end_tangent(q, back_um):
    """Unit direction of the last ``back_um`` of the polyline (least-squares line fit)."""
    s = arc_length(q)
    j = int(np.searchsorted(s, s[-1] - back_um, side="right")) - 1
    j = min(max(j, 0), len(q) - 2)
    tail = q[j:]
    c = tail - tail.mean(axis=0)
    _, _, vt = np.linalg.svd(c, full_matrices=False)
    t = vt[0]
    if t @ (q[-1] - q[j]) < 0:
        t = -t
    return unit_vectors(t)[0]


def _ray_pole(val, s):
    """Distance along a ray to where its samples ``val`` (at distances ``s``) first drop
    below 0.5 (linear interpolation), and that sample's index; (None, None) when they
    never do."""
    outside = np.flatnonzero(val < 0.5)
    if len(outside) == 0:
        return None, None
    j = int(outside[0])
    if j == 0:
        return 0.0, 0
    v0, v1 = val[j - 1], val[j]
    return float(s[j - 1] + (v0 - 0.5) / max(v0 - v1, 1e-12) * (s[j] - s[j - 1])), j


def _cap_radius(fld, q, pole, *, r_scale, step):
    """Median radius (um) of the sections of ``fld`` at the stations of ``q`` 1.5-2.2
    ``r_scale`` behind ``pole``, where the tube is cylindrical; None when none is found."""
    near = np.linalg.norm(q - pole, axis=1)
    sel = np.flatnonzero((near >= 1.5 * r_scale) & (near <= 2.2 * r_scale))
    if len(sel) == 0:
        return None
    # areas are integrals: a grid of 1/16 of the radius measures them to ~0.1 %
    sec = _cross_sections(fld, q[sel], _tangents_at(q, sel),
                          half_um=1.6 * r_scale + 2 * step, step_um=max(step, r_scale / 16.0),
                          search_um=0.5 * r_scale)
    ok = sec.status == 0
    return float(np.median(np.sqrt(sec.area[ok] / np.pi))) if ok.any() else None


def _cap_centre(ok_r, q, e, t, s, ray, s_pole, *, r_lumen, step, outer=None,
                r_outer=None):
    """Distance along ``t`` from ``e`` to a closed tip's centre: its pole on the end ray
    (``ray``, samples at distances ``s``) less the tube's radius behind the cap, the
    farther of the lumen's and the outer surface's, the outer's at most
    ``_OUTER_LEAD`` lumen radii beyond the lumen's (see the module docstring).
    ``ok_r``: the stations and lumen radii of the iteration's sections."""
    pts, radii = ok_r
    near = np.linalg.norm(pts - (e + s_pole * t), axis=1)
    use = (near >= 1.5 * r_lumen) & (near <= 2.2 * r_lumen) & np.isfinite(radii)
    r_l = float(np.median(radii[use])) if use.any() else r_lumen
    s_centre = s_pole - r_l
    if outer is None:
        return s_centre
    s_pole_o, _ = _ray_pole(outer.sample(outer.index(ray)), s)
    if s_pole_o is None:
        return s_centre
    r_o = _cap_radius(outer, q, e + s_pole_o * t, r_scale=r_outer, step=step)
    s_outer = s_pole_o - (r_outer if r_o is None else r_o)
    return max(s_centre, min(s_outer, s_centre + _OUTER_LEAD * r_l))


def _face_end(q, fld, t, box, *, spacing, r_lumen, step, back):
    """Stations from the end of ``q`` (unit end tangent ``t``) to the stack's face it
    runs through, from the lumen's sections parallel to that face; None when the tube
    meets the face at less than 30 degrees or fewer than 3 such sections are found.

    The planes run every ``spacing`` of axis length from ``back`` before the end of
    ``q`` to the face; the centroids of the valid sections (area 0.5-1.6 x that of the
    tube's oblique cut) are fitted by a line (least squares in the height above the
    face, refitted once without outliers beyond 3 median deviations), sampled below
    the end of ``q``.
    """
    lo, hi = (np.asarray(b, float) for b in box)
    e = q[-1]
    with np.errstate(divide="ignore", invalid="ignore"):
        ta = np.where(t > 1e-12, (hi - e) / t, np.where(t < -1e-12, (lo - e) / t, np.inf))
    i = int(np.argmin(ta))
    cos = float(abs(t[i]))
    if cos < _FACE_MIN_COS:
        return None
    normal = np.zeros(3)
    normal[i] = 1.0
    face = hi[i] if t[i] > 0 else lo[i]
    h_e = float(abs(face - e[i]))  # height of the end above the face
    dh = spacing * cos
    h = np.append(np.arange(h_e + back * cos, 0.0, -dh), 0.0)
    centres = e + ((h_e - h) / cos)[:, None] * t
    sec = _cross_sections(fld, centres, np.tile(normal, (len(h), 1)),
                          half_um=2.0 * r_lumen / cos + 2 * step, step_um=step,
                          search_um=r_lumen)
    oblique = np.pi * r_lumen ** 2 / cos
    ok = (sec.status == 0) & (sec.area > 0.5 * oblique) & (sec.area < 1.6 * oblique)
    if ok.sum() < 3:
        return None
    hk, ck = h[ok], sec.centroid[ok]
    coef = np.polyfit(hk, ck, 1)
    res = np.linalg.norm(ck - (np.outer(hk, coef[0]) + coef[1]), axis=1)
    inlier = res <= max(3.0 * 1.4826 * float(np.median(res)), step)
    if 3 <= inlier.sum() < len(hk):
        coef = np.polyfit(hk[inlier], ck[inlier], 1)
    below = h[h < h_e - 0.5 * dh]
    if len(below) == 0:
        return None
    return np.outer(below, coef[0]) + coef[1]


#: A closed tip's centre from the outer cap lies at most this many lumen radii beyond
#: the lumen's own: a lumen cap shortened by half a radius is recovered, a speck joined
#: to the outer cap cannot carry the end far.
_OUTER_LEAD = 0.6

#: A face end is measured on sections parallel to the face only where the tube meets
#: the face at 30 degrees or more (|cos| of its angle to the face's normal): a
#: shallower tube's face sections are longer than 2 diameters (a tube at 25 degrees
#: to the top face of a 58 um stack ended 5 um off with them, 1.4 um without).
_FACE_MIN_COS = 0.5


def _tangents_at(q, idx):
    """Unit tangents (central differences) of the polyline q at the vertices idx."""
    a = q[np.maximum(idx - 1, 0)]
    b = q[np.minimum(idx + 1, len(q) - 1)]
    return unit_vectors(b - a)[0]


def _close_end(q, ok_r, fld, box, *, spacing, r_lumen, step, outer=None,
               r_outer=None):
    """Continue the polyline ``q`` (ending at its last point) to a face or tip centre.

    ``ok_r`` = (stations, lumen radii) of the iteration's sections; ``fld`` the lumen
    field; ``box`` the (lo, hi) box of pixel centres, um. ``outer`` (the outer mask's
    field) and ``r_outer`` (its radius scale, um), when given, place a closed tip's
    centre from the outer (basal) cap as well (see the module docstring).
    """
    lo, hi = box
    back = max(2.0 * spacing, min(r_lumen, 0.25 * arc_length(q)[-1]))
    t = _end_tangent(q, back)
    e = q[-1]
    d_box = _ray_box_exit(e, t, lo, hi)
    ds = 0.25 * step
    n = int(np.ceil(d_box / ds)) + 1
    s = np.minimum(np.arange(n) * ds, d_box)
    ray = e + s[:, None] * t
    s_pole, j_out = _ray_pole(fld.sample(fld.index(ray)), s)
    # the extension must go outward: a ray that runs back through the lumen along
    # the axis's own body (a reversed end tangent, e.g. after a hook at the end)
    # would fold the axis back; then the end is left where it is this iteration
    sq = arc_length(q)
    body = q[sq <= sq[-1] - (back + 2.0 * r_lumen)]
    if len(body) >= 1:
        run = ray[: (j_out + 1) if j_out is not None else len(ray)]
        if np.any(polyline_distance(run, body) < r_lumen):
            return q
    if s_pole is None:
        # the lumen reaches the stack's face: the face's own sections, else straight on
        ext = _face_end(q, fld, t, box, spacing=spacing, r_lumen=r_lumen, step=step,
                        back=back)
        if ext is not None:
            return np.concatenate([q, ext])
        ext = e + np.arange(1, int(np.floor(d_box / spacing)) + 1)[:, None] * spacing * t
        face = e + d_box * t
        return np.concatenate([q, ext, face[None]]) if d_box > 1e-9 else q
    s_centre = _cap_centre(ok_r, q, e, t, s, ray, s_pole, r_lumen=r_lumen, step=step,
                           outer=outer, r_outer=r_outer)
    # no extrapolation past the evidence: the last station with a valid section lies
    # in the cap or before it, so a centre more than a lumen radius beyond it is a
    # pole reached through a stretch without valid sections (a lumen lost before a
    # face, the outer tube standing in for it): the end goes at most that far along
    # the end tangent this iteration
    s_centre = min(s_centre, r_lumen)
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
