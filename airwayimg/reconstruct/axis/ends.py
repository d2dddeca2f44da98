"""The ends of the axis: straight to the stack's face, or to the centre of a closed tip.

Where the tube leaves the stack the axis runs straight along its end tangent to the
stack's face. At a closed bud tip it ends at the centre of the tip's cap. From the
lumen: the centre of the largest sphere that fits the tip and touches its pole (for a
hemispherical cap of radius R, R back from the pole), found with an anisotropic
Euclidean distance transform of the lumen, averaged with the centre implied by the
shrinking cap cross-sections (radius sqrt(R^2 - a^2) at a past the centre). From the
outer (basal) surface, when the caller gives it: the centre implied by the outer cap's
cross-sections. The segmentation shortens a lumen's cap (sticks bridge the lumen where
it narrows, and the restoration does not recover all of it) but not the outer one; a
dim cell at the tip dents the outer cap instead. Both errors move a centre back, so the
farther of the two centres is taken, never beyond the lumen's pole. See
:mod:`airwayimg.reconstruct.axis` for the measured accuracy.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..._geometry import arc_length, polyline_distance, unit_vectors
from .sections import _cross_sections, _region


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


class _TipEDT:
    """Anisotropic distance transform of the lumen in boxes around the tips (cached).

    ``lumen`` is the stack's mask or a box of it whose first voxel is at ``origin``
    (z, y, x) in a stack of ``shape`` (default: the box is the stack).
    """

    def __init__(self, lumen, voxel, origin=(0, 0, 0), shape=None):
        self.lumen = lumen
        self.voxel = np.asarray(voxel, float)
        self.origin = np.asarray(origin, int)
        self.shape = np.array(lumen.shape if shape is None else shape)
        self.boxes = []  # (lo, hi, edt)

    def sample(self, xyz, seg_a, seg_b, margin_um):
        """EDT (um) at (N, 3) points, computed in the box around segment a-b + margin.

        Values up to ``margin_um`` are exact for points on the segment (their nearest
        background voxel lies inside the box).
        """
        shape = self.shape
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
            crop = _region(self.lumen, self.origin, blo, bhi)
            edt = ndimage.distance_transform_edt(crop, sampling=self.voxel)
            self.boxes.append((blo, bhi, edt))
        idx = (np.asarray(xyz, float).reshape(-1, 3)[:, ::-1] / self.voxel - blo).T
        return ndimage.map_coordinates(edt, idx, order=1, mode="nearest")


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


def _sphere_centre(edt, pole, t, pts, radii, *, r_scale, step):
    """Distance behind ``pole`` (along -t) of the centre of the largest sphere on the end
    ray that touches the pole and fits the mask (``edt``: its tip distance transform);
    ``pts``, ``radii``: stations behind the tip and their section radii, um."""
    margin = 1.5 * r_scale + 2 * step
    reach = 2.2 * r_scale
    seg = (pole, pole - reach * t)
    sc = np.arange(0.0, 2.0 * r_scale, 0.25 * step)
    dist_edt = edt.sample(pole - sc[:, None] * t, *seg, margin)
    # calibrate the bias of the interpolated EDT (voxel-centre distances, trilinear
    # interpolation under-estimates near the axis) against the measured radii of the
    # cross-sections 1.5-2.2 radii behind the pole, where the tube is cylindrical; the
    # spread of that bias (rough surfaces) is the tolerance of the fit test
    corr, tol = 0.5 * step, 0.25 * step
    near = np.linalg.norm(pts - pole, axis=1)
    use = (near >= 1.5 * r_scale) & (near <= reach) & np.isfinite(radii)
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
        return sc[jj] + g0 / max(g0 - g1, 1e-12) * (sc[jj + 1] - sc[jj]) - tol
    if len(fits):
        return sc[-1]  # an elongated tip: the sphere fits 2 radii back
    return None


def _section_centre(fld, e, t, s_pole, r_ref, *, r_scale, step, grid_um, s_from=None):
    """Distance along ``t`` from ``e`` to the centre of a spherical cap of radius
    ``r_ref`` (um) whose pole is ``s_pole`` along the ray, from the areas of the cap's
    cross-sections (a section a past the centre has radius sqrt(R^2 - a^2)), probed from
    ``s_from`` (default ``-r_scale``) to the pole, each sampled every ``grid_um``; None
    when fewer than 3 sections lie in the cap."""
    start = -r_scale if s_from is None else s_from
    probe = np.arange(start, s_pole, max(step, 0.05 * r_scale))
    if len(probe) < 3:
        return None
    sec = _cross_sections(fld, e + probe[:, None] * t, np.tile(t, (len(probe), 1)),
                          half_um=1.6 * r_scale + 2 * step, step_um=grid_um,
                          search_um=0.5 * r_scale)
    r = np.sqrt(sec.area / np.pi)
    cap = (sec.status == 0) & (r > 0.4 * r_ref) & (r < 0.92 * r_ref)
    if cap.sum() < 3:
        return None
    return float(np.median(probe[cap] - np.sqrt(r_ref ** 2 - r[cap] ** 2)))


def _lumen_centre(fld, edt, e, t, s_pole, pts, radii, *, r_lumen, step):
    """Distance along ``t`` from ``e`` to the lumen's tip centre: the largest-sphere
    centre (EDT) averaged with the centre implied by the cap's sections. Areas are
    integrals, robust to rough surfaces where the EDT (a minimum) is not; the EDT is
    better where a segmentation flattens the cap."""
    s_fit = _sphere_centre(edt, e + s_pole * t, t, pts, radii, r_scale=r_lumen, step=step)
    s_centre = s_pole - (min(r_lumen, s_pole) if s_fit is None else s_fit)
    near = np.linalg.norm(pts - (e + s_pole * t), axis=1)
    use = (near >= 1.5 * r_lumen) & (near <= 2.2 * r_lumen) & np.isfinite(radii)
    r_ref = float(np.median(radii[use])) if use.any() else r_lumen
    s_area = _section_centre(fld, e, t, s_pole, r_ref, r_scale=r_lumen, step=step, grid_um=step)
    return s_centre if s_area is None else 0.5 * (s_centre + s_area)


def _outer_centre(outer, q, e, t, s, ray, *, r_outer, step):
    """Distance along ``t`` from ``e`` to the centre of the outer (basal) cap, from the
    areas of its cross-sections, with the cap radius measured 1.5-2.2 outer radii behind
    its pole; None when the outer pole or cap is not inside the stack."""
    fld = outer
    s_pole, _ = _ray_pole(fld.sample(fld.index(ray)), s)
    if s_pole is None:
        return None
    near = np.linalg.norm(q - (e + s_pole * t), axis=1)
    sel = np.flatnonzero((near >= 1.5 * r_outer) & (near <= 2.2 * r_outer))
    r_ref = float(r_outer)
    # areas are integrals: a grid of 1/16 of the radius measures them to ~0.1 %
    grid = max(step, r_outer / 16.0)
    if len(sel):
        sec = _cross_sections(fld, q[sel], _tangents_at(q, sel),
                              half_um=1.6 * r_outer + 2 * step, step_um=grid,
                              search_um=0.5 * r_outer)
        ok = sec.status == 0
        if ok.any():
            r_ref = float(np.median(np.sqrt(sec.area[ok] / np.pi)))
    # the sections used (radius 0.4-0.92 of the cap's) lie 0.08-0.61 radii before a
    # spherical cap's pole: probing from 1.2 radii before it leaves room for a cap
    # that is not quite spherical
    return _section_centre(fld, e, t, s_pole, r_ref, r_scale=r_ref, step=step, grid_um=grid,
                           s_from=max(-r_ref, s_pole - 1.2 * r_ref))


def _tangents_at(q, idx):
    """Unit tangents (central differences) of the polyline q at the vertices idx."""
    a = q[np.maximum(idx - 1, 0)]
    b = q[np.minimum(idx + 1, len(q) - 1)]
    return unit_vectors(b - a)[0]


def _close_end(q, ok_r, fld, edt, box, *, spacing, r_lumen, step, outer=None,
               r_outer=None):
    """Continue the polyline ``q`` (ending at its last point) to a face or tip centre.

    ``outer`` (the outer mask's field) and ``r_outer`` (its radius scale, um), when
    given, place a closed tip's centre from the outer (basal) cap as well: the farther
    of the two centres, never beyond the lumen's pole (see the module docstring).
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
        # the lumen reaches the stack's face: run straight to it
        ext = e + np.arange(1, int(np.floor(d_box / spacing)) + 1)[:, None] * spacing * t
        face = e + d_box * t
        return np.concatenate([q, ext, face[None]]) if d_box > 1e-9 else q
    pts, radii = ok_r
    s_centre = _lumen_centre(fld, edt, e, t, s_pole, pts, radii, r_lumen=r_lumen, step=step)
    if outer is not None:
        # the segmentation shortens a lumen's cap (sticks bridge its narrowing end),
        # not the outer one's: the outer cap's centre, when it lies farther out
        s_outer = _outer_centre(outer, q, e, t, s, ray, r_outer=r_outer, step=step)
        if s_outer is not None:
            s_centre = min(max(s_centre, s_outer), s_pole)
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
