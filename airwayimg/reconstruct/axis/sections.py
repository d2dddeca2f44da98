"""Cross-sections of the lumen (or outer) mask perpendicular to the axis.

Every station's plane is sampled on a square grid by trilinear interpolation of the
mask; the 0.5-level component containing the station is its cross-section. Centroid,
area and perimeter come from the interpolated indicator (so they vary continuously
with the station), and a section cut by the stack's box is flagged, not measured.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..._geometry import unit_vectors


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
    t = unit_vectors(t)[0]
    ref = np.where(np.abs(t[:, 2:3]) < 0.9, [[0.0, 0.0, 1.0]], [[1.0, 0.0, 0.0]])
    u = unit_vectors(np.cross(t, ref))[0]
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
