"""Synthetic two-photon stacks of an airway tube, with analytic ground truth.

Three tube geometries are built from analytic distance fields (vectorised NumPy):

``'straight'``
    A straight tube in a horizontal plane (constant z at the stack middle) at an
    angle ``angle_deg`` (default 30) to the x axis in the xy-plane, running through
    the stack centre from border to border: its lumen reaches the image border.
``'banana'``
    A circular-arc centre line spanning ``arc_span_deg`` (default 135) degrees,
    in a plane tilted by ``angle_deg`` (default 25) from horizontal so that the two
    tips are raised in z relative to the middle: horizontal slices near the tip
    height cut both arms and show two lumen loops. Both ends are closed bud tips:
    hemispherical caps of lumen (radius = lumen radius) and of wall around them.
    The whole banana lies inside the stack with a margin; the arc radius is, by
    default, the largest that fits. The truth axis is the arc between the two cap
    centres (it ends at the cap centres, not at the poles).
``'tilted'``
    A straight tube whose axis rises ``angle_deg`` (default 40) degrees out of the
    xy-plane (azimuth ``azimuth_deg``, default 30), through the stack centre; it
    leaves the stack through the top/bottom slices or the borders.

The lumen is the set of points closer than ``lumen_radius_um`` to the centre line,
the wall (epithelium) the points at distance in [lumen radius, lumen radius +
wall thickness). All sizes are in um, so the tube scales with the voxel size.

Appearance (method text, section 1): the wall is tiled into cell-sized Voronoi
patches (``cell_size_um``) of random brightness, a fraction
(``dark_cell_fraction``) of them almost as dark as the background; gaussian
background noise plus sparse bright speckle; small unrelated bright spots (a few
pixels, shorter than a 25 px stick) outside the tube; a large unrelated bright
object cut by one image corner (a neighbouring lobe) that never touches the
tube; an optional gaussian blur (the PSF). Everything random comes from one
``np.random.default_rng(seed)``.

Coordinates follow ``docs/method.md`` ("Coordinates and units"): x_um = col * dx,
y_um = row * dy, z_um = slice * dz.
"Inside the stack" means the box spanned by the pixel centres,
x in [0, (X-1) dx], y in [0, (Y-1) dy], z in [0, (Z-1) dz].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._geometry import polyline_distance, unit_vectors
from ._validate import check_choice, check_positive, check_range, check_spacing
from .errors import ParameterError

__all__ = [
    "GEOMETRIES",
    "SPINDLE_POLE_COLUMNS",
    "SPINDLE_TRUTH_COLUMNS",
    "SyntheticStack",
    "axis_truth_distance",
    "make_spindles",
    "make_synthetic_stack",
]

#: Geometries understood by :func:`make_synthetic_stack`.
GEOMETRIES = ("straight", "banana", "tilted")
_DTYPES = ("uint8", "uint16", "float32")
_DEFAULT_ANGLE = {"straight": 30.0, "banana": 25.0, "tilted": 40.0}
_DEFAULT_AZIMUTH = {"straight": 0.0, "banana": 0.0, "tilted": 30.0}

#: Columns of the pole table of :func:`make_spindles` (um), before the extra label column.
SPINDLE_POLE_COLUMNS = ["spindle_id", "x1", "y1", "z1", "x2", "y2", "z2"]
#: Columns of the truth table of :func:`make_spindles`.
SPINDLE_TRUTH_COLUMNS = [
    "spindle_id",
    "angle_to_axis_deg",
    "in_plane_angle_deg",
    "tilt_deg",
    "station_s_um",
]

# Intensities (fraction of full scale) of the appearance model.
_CELL_BRIGHTNESS = (0.45, 0.95)
_DARK_CELL_EXCESS = (0.02, 0.08)  # dark cells: background + this
_SPECKLE_FRACTION = 0.002
_SPECKLE_VALUE = (0.15, 0.5)
_SPOT_BRIGHTNESS = (0.55, 1.0)


@dataclass
class SyntheticStack:
    """A synthetic stack and its ground truth.

    Attributes
    ----------
    image : (Z, Y, X) ndarray of uint8, uint16 or float32
        The grey-scale stack (float32 in [0, 1]; integers at full scale).
    voxel_size_um : tuple of float
        ``(dz, dy, dx)`` in um.
    lumen_mask, wall_mask, corner_mask : (Z, Y, X) ndarray of bool
        Truth lumen, truth epithelium (between the apical and basal surfaces) and
        the unrelated corner object (neighbouring lobe).
    axis_points_um : (K, 3) ndarray of float
        Dense truth centre line (x, y, z) in um, points at most 0.5 um apart, clipped
        to the box of pixel centres.
    axis_tangents : (K, 3) ndarray of float
        Unit tangents of the centre line, pointing towards increasing index.
    lumen_radius_um, outer_radius_um : float
        Lumen radius and lumen radius + wall thickness, um.
    lumen_volume_um3 : float
        Analytic volume of the lumen inside the box of pixel centres, um^3.
    apical_area_um2 : float
        Analytic area of the lumen surface inside the box (the flat cuts where the
        lumen leaves the box are excluded), um^2.
    geometry : {'straight', 'banana', 'tilted'}
    params : dict
        Every generation parameter plus the analytic centre-line description
        (JSON-able).
    wall_volume_um3 : float
        Analytic volume of the wall (between apical and basal surfaces) inside the box, um^3.
    basal_area_um2 : float
        Analytic area of the outer (basal) surface inside the box, cut faces excluded, um^2.
    """

    image: np.ndarray
    voxel_size_um: tuple
    lumen_mask: np.ndarray
    wall_mask: np.ndarray
    corner_mask: np.ndarray
    axis_points_um: np.ndarray
    axis_tangents: np.ndarray
    lumen_radius_um: float
    outer_radius_um: float
    lumen_volume_um3: float
    apical_area_um2: float
    geometry: str
    params: dict
    wall_volume_um3: float = float("nan")
    basal_area_um2: float = float("nan")

    @property
    def shape(self) -> tuple:
        """Shape ``(Z, Y, X)`` of the stack."""
        return tuple(self.image.shape)

    @property
    def axis_s_um(self) -> np.ndarray:
        """Arc length of each truth axis point from the first one, um."""
        seg = np.linalg.norm(np.diff(self.axis_points_um, axis=0), axis=1)
        return np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def axis_length_um(self) -> float:
        """Length of the truth axis inside the stack, um."""
        return float(self.axis_s_um[-1])

    def axis_frame(self):
        """The truth axis as a DataFrame: ``x_um, y_um, z_um, tx, ty, tz, s_um``."""
        import pandas as pd

        p, t = self.axis_points_um, self.axis_tangents
        return pd.DataFrame({"x_um": p[:, 0], "y_um": p[:, 1], "z_um": p[:, 2],
                             "tx": t[:, 0], "ty": t[:, 1], "tz": t[:, 2], "s_um": self.axis_s_um})

    def truth_dict(self) -> dict:
        """JSON-able scalar truth: radii, volume, area, axis length, voxel size, parameters."""
        from . import __version__

        return {
            "airwayimg_version": __version__,
            "geometry": self.geometry,
            "shape_zyx": list(self.shape),
            "voxel_size_um": list(self.voxel_size_um),
            "dtype": str(self.image.dtype),
            "lumen_radius_um": self.lumen_radius_um,
            "outer_radius_um": self.outer_radius_um,
            "wall_thickness_um": self.outer_radius_um - self.lumen_radius_um,
            "lumen_volume_um3": self.lumen_volume_um3,
            "apical_area_um2": self.apical_area_um2,
            "wall_volume_um3": self.wall_volume_um3,
            "basal_area_um2": self.basal_area_um2,
            "axis_length_um": self.axis_length_um,
            "axis_n_points": len(self.axis_points_um),
            "axis_ends_um": self.axis_points_um[[0, -1]].tolist(),
            "inside_box_note": "volume, area and axis are clipped to the box of pixel centres "
            "x in [0, (X-1) dx], y in [0, (Y-1) dy], z in [0, (Z-1) dz]",
            "params": self.params,
        }


# ---------------------------------------------------------------------------- centre lines
def _orthonormal_frame(t) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors n1, n2 with (t, n1, n2) right-handed orthonormal."""
    t = unit_vectors(t)[0]
    helper = np.array([0.0, 0.0, 1.0]) if abs(t[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    n1 = unit_vectors(np.cross(helper, t))[0]
    n2 = np.cross(t, n1)
    return n1, n2


class _Line:
    """Infinite straight centre line p0 + s t."""

    def __init__(self, p0, t):
        self.p0 = np.asarray(p0, dtype=float)
        self.t = unit_vectors(t)[0]

    def distance(self, x, y, z):
        """Distance (um) of broadcastable coordinate arrays to the line."""
        qx, qy, qz = x - self.p0[0], y - self.p0[1], z - self.p0[2]
        dot = qx * self.t[0] + qy * self.t[1] + qz * self.t[2]
        d2 = qx * qx + qy * qy + qz * qz - dot * dot
        return np.sqrt(np.maximum(d2, 0))

    def describe(self) -> dict:
        return {"kind": "line", "point_um": self.p0.tolist(), "direction": self.t.tolist()}


class _Arc:
    """Circular arc with hemispherical caps: centre C, radius Rc, half span, frame (eu, ev, ew).

    Arc points: C + Rc (cos(phi) eu + sin(phi) ev), |phi| <= half_span.
    """

    def __init__(self, centre, radius, half_span, eu, ev):
        self.c = np.asarray(centre, dtype=float)
        self.rc = float(radius)
        self.half = float(half_span)
        self.eu = unit_vectors(eu)[0]
        self.ev = unit_vectors(ev)[0]
        self.ew = np.cross(self.eu, self.ev)

    def point(self, phi):
        phi = np.asarray(phi, dtype=float)[..., None]
        return self.c + self.rc * (np.cos(phi) * self.eu + np.sin(phi) * self.ev)

    def tangent(self, phi):
        phi = np.asarray(phi, dtype=float)[..., None]
        return -np.sin(phi) * self.eu + np.cos(phi) * self.ev

    def distance(self, x, y, z):
        qx, qy, qz = x - self.c[0], y - self.c[1], z - self.c[2]
        u = qx * self.eu[0] + qy * self.eu[1] + qz * self.eu[2]
        v = qx * self.ev[0] + qy * self.ev[1] + qz * self.ev[2]
        w = qx * self.ew[0] + qy * self.ew[1] + qz * self.ew[2]
        rho = np.hypot(u, v)
        on_arc = np.abs(np.arctan2(v, u)) <= self.half
        d_arc = np.hypot(rho - self.rc, w)
        ends = self.point([-self.half, self.half])
        d_end = np.minimum(
            np.sqrt((x - ends[0, 0]) ** 2 + (y - ends[0, 1]) ** 2 + (z - ends[0, 2]) ** 2),
            np.sqrt((x - ends[1, 0]) ** 2 + (y - ends[1, 1]) ** 2 + (z - ends[1, 2]) ** 2),
        )
        return np.where(on_arc, d_arc, d_end)

    def describe(self) -> dict:
        return {
            "kind": "arc",
            "centre_um": self.c.tolist(),
            "arc_radius_um": self.rc,
            "half_span_deg": float(np.degrees(self.half)),
            "eu": self.eu.tolist(),
            "ev": self.ev.tolist(),
            "cap_centres_um": self.point([-self.half, self.half]).tolist(),
        }


def _slab_interval(p, t, lo, hi):
    """Parameter interval [s0, s1] of the lines p + s t inside the box [lo, hi].

    ``p`` is (..., 3); returns arrays s0, s1 (s1 < s0 where the line misses the box).
    """
    s0 = np.full(p.shape[:-1], -np.inf)
    s1 = np.full(p.shape[:-1], np.inf)
    for i in range(3):
        if abs(t[i]) < 1e-12:
            out = (p[..., i] < lo[i]) | (p[..., i] > hi[i])
            s0 = np.where(out, np.inf, s0)
            s1 = np.where(out, -np.inf, s1)
        else:
            a = (lo[i] - p[..., i]) / t[i]
            b = (hi[i] - p[..., i]) / t[i]
            s0 = np.maximum(s0, np.minimum(a, b))
            s1 = np.minimum(s1, np.maximum(a, b))
    return s0, s1


def _clipped_cylinder(line: _Line, radius, lo, hi, *, n_rho=64, n_theta=4096):
    """Volume and lateral area of an infinite cylinder inside the box [lo, hi].

    Exact geometry by quadrature: every line parallel to the axis meets the box in
    one interval whose length is exact (slab method); the volume integrates that
    length over the disc cross-section (Gauss-Legendre in the radius, periodic
    trapezoid in the angle), the area over the circle. The integrand is piecewise
    smooth; at these resolutions the relative error is below 1e-5.
    """
    n1, n2 = _orthonormal_frame(line.t)
    theta = np.linspace(0.0, 2 * np.pi, n_theta, endpoint=False)
    dtheta = 2 * np.pi / n_theta
    xg, wg = np.polynomial.legendre.leggauss(n_rho)
    rho = 0.5 * radius * (xg + 1)
    wrho = 0.5 * radius * wg
    off = np.cos(theta)[:, None] * n1 + np.sin(theta)[:, None] * n2  # (T, 3)

    def chord(r):
        p = line.p0 + r[..., None] * off
        s0, s1 = _slab_interval(p, line.t, lo, hi)
        return np.maximum(s1 - s0, 0.0)

    vol = 0.0
    for r, w in zip(rho, wrho, strict=True):
        vol += w * r * chord(np.full(n_theta, r)).sum() * dtheta
    area = radius * chord(np.full(n_theta, float(radius))).sum() * dtheta
    return float(vol), float(area)


# ---------------------------------------------------------------------------- geometry setup
def _build_centreline(geometry, box_hi, lumen_r, outer_r, angle_deg, azimuth_deg,
                      arc_radius_um, arc_span_deg, margin_um):
    """Return (centre line, {lumen/outer volume and area}, axis points, tangents)."""
    lo = np.zeros(3)
    hi = np.asarray(box_hi, dtype=float)  # (x, y, z) upper bounds of pixel centres
    centre = 0.5 * hi
    a = np.radians(angle_deg)
    az = np.radians(azimuth_deg)
    if geometry in ("straight", "tilted"):
        if geometry == "straight":
            t = np.array([np.cos(a), np.sin(a), 0.0])
        else:
            t = np.array([np.cos(a) * np.cos(az), np.cos(a) * np.sin(az), np.sin(a)])
        line = _Line(centre, t)
        vol, area = _clipped_cylinder(line, lumen_r, lo, hi)
        vol_o, area_o = _clipped_cylinder(line, outer_r, lo, hi)
        truth = {"lumen_volume": vol, "lumen_area": area, "outer_volume": vol_o,
                 "outer_area": area_o}
        s0, s1 = _slab_interval(line.p0[None, :], line.t, lo, hi)
        s0, s1 = float(s0[0]), float(s1[0])
        n = max(int(np.ceil((s1 - s0) / 0.5)) + 1, 2)
        s = np.linspace(s0, s1, n)
        pts = line.p0 + s[:, None] * line.t
        tangents = np.tile(line.t, (n, 1))
        return line, truth, pts, tangents

    # banana: arc in the (eu, ev) plane; eu is the symmetry direction (middle of the arc),
    # ev the chord direction. Tilting about ev lifts points with small u (the tips).
    half = np.radians(arc_span_deg) / 2
    eu0 = np.array([np.cos(a), 0.0, -np.sin(a)])  # tips (smaller u) are higher in z
    ev0 = np.array([0.0, 1.0, 0.0])
    rot = np.array([[np.cos(az), -np.sin(az), 0.0], [np.sin(az), np.cos(az), 0.0], [0, 0, 1.0]])
    eu, ev = rot @ eu0, rot @ ev0
    unit_arc = _Arc(np.zeros(3), 1.0, half, eu, ev)
    probe = unit_arc.point(np.linspace(-half, half, 2001))
    ext = probe.max(axis=0) - probe.min(axis=0)  # extent of the unit-radius centre line
    room = (hi - lo) - 2 * margin_um - 2 * outer_r
    with np.errstate(divide="ignore"):
        fit = np.where(ext > 1e-9, room / np.maximum(ext, 1e-12), np.inf)
    rc_max = float(fit.min()) if np.all(room > 0) else 0.0
    rc = rc_max if arc_radius_um is None else float(arc_radius_um)
    rc_min = 1.5 * outer_r
    if rc < rc_min or rc > rc_max + 1e-9:
        raise ParameterError(
            f"make_synthetic_stack: a banana of lumen radius {lumen_r:g} um and wall "
            f"{outer_r - lumen_r:g} um needs an arc radius in [{rc_min:.4g}, {rc_max:.4g}] um "
            f"to fit a stack box of {hi[0]:.4g} x {hi[1]:.4g} x {hi[2]:.4g} um "
            f"(x, y, z) with a {margin_um:g} um margin, got "
            f"{'no room' if rc_max < rc_min and arc_radius_um is None else f'{rc:.4g} um'}; "
            "use a larger shape or smaller radii"
        )
    probe = probe * rc
    mid = 0.5 * (probe.max(axis=0) + probe.min(axis=0))
    arc = _Arc(centre - mid, rc, half, eu, ev)
    span = 2 * half
    # Pappus: torus section of arc length rc * span, plus two hemispheres (one sphere).
    truth = {}
    for key, r in (("lumen", lumen_r), ("outer", outer_r)):
        truth[f"{key}_volume"] = float(np.pi * r**2 * rc * span + 4.0 / 3.0 * np.pi * r**3)
        truth[f"{key}_area"] = float(2 * np.pi * r * rc * span + 4 * np.pi * r**2)
    n = max(int(np.ceil(rc * span / 0.5)) + 1, 2)
    phi = np.linspace(-half, half, n)
    return arc, truth, arc.point(phi), arc.tangent(phi)


def _grid(shape, spacing):
    """Broadcastable (z, y, x) coordinate arrays in um (float32 to save memory)."""
    nz, ny, nx = shape
    dz, dy, dx = spacing
    z = (np.arange(nz, dtype=np.float32) * np.float32(dz))[:, None, None]
    y = (np.arange(ny, dtype=np.float32) * np.float32(dy))[None, :, None]
    x = (np.arange(nx, dtype=np.float32) * np.float32(dx))[None, None, :]
    return x, y, z


def _corner_object(shape, spacing, dist, outer_r, gap_um, radius_frac):
    """Mask of a large ball centred just outside the image corner farthest from the tube."""
    nz, ny, nx = shape
    dz, dy, dx = spacing
    w, h = (nx - 1) * dx, (ny - 1) * dy
    tube = dist < outer_r
    _, yi, xi = np.nonzero(tube)
    tube_xy = np.column_stack([xi * dx, yi * dy])
    best = None
    # Corners in the order lower-left (as in the text's figure), lower-right, upper-left,
    # upper-right.
    for cx, cy in ((0.0, h), (w, h), (0.0, 0.0), (w, 0.0)):
        ox = -0.05 * w if cx == 0 else 1.05 * w
        oy = -0.05 * h if cy == 0 else 1.05 * h
        if len(tube_xy):
            clear = float(np.min(np.hypot(tube_xy[:, 0] - ox, tube_xy[:, 1] - oy)))
        else:
            clear = np.inf
        if best is None or clear > best[0] + 1e-6:
            best = (clear, ox, oy)
    clear, ox, oy = best
    want = radius_frac * min(w, h)
    radius = min(want, clear - gap_um)
    if radius <= 0.1 * want:
        return np.zeros(shape, bool), {"present": False}
    x, y, z = _grid(shape, spacing)
    # A vertical cylinder-like blob (ellipsoid much taller than the stack): cut by the corner
    # in every slice, with a slightly varying cross-section.
    zc = 0.5 * (nz - 1) * dz
    zr = max(3.0 * radius, (nz - 1) * dz)
    mask = ((x - ox) ** 2 + (y - oy) ** 2) / radius**2 + ((z - zc) / zr) ** 2 < 1.0
    mask = np.broadcast_to(mask, shape).copy()
    return mask, {"present": True, "centre_xy_um": [ox, oy], "radius_um": radius}


def _cell_texture(region, spacing, cell_size_um, dark_fraction, background, rng):
    """Per-voxel brightness of Voronoi cells tiling ``region`` (float32, 0 outside)."""
    from scipy.spatial import cKDTree

    out = np.zeros(region.shape, np.float32)
    idx = np.flatnonzero(region)
    if idx.size == 0:
        return out, 0, 0
    dz, dy, dx = spacing
    vox = dz * dy * dx
    n_cells = max(int(round(idx.size * vox / cell_size_um**3)), 1)
    seeds = rng.choice(idx, size=min(n_cells, idx.size), replace=False)
    sz, sy, sx = np.unravel_index(np.sort(seeds), region.shape)
    tree = cKDTree(np.column_stack([sz * dz, sy * dy, sx * dx]))
    bright = rng.uniform(*_CELL_BRIGHTNESS, size=len(sz))
    dark = rng.random(len(sz)) < dark_fraction
    bright[dark] = background + rng.uniform(*_DARK_CELL_EXCESS, size=int(dark.sum()))
    zz, yy, xx = np.unravel_index(idx, region.shape)
    _, label = tree.query(np.column_stack([zz * dz, yy * dy, xx * dx]), k=1)
    out.flat[idx] = bright[label].astype(np.float32)
    return out, len(sz), int(dark.sum())


def _place_spots(shape, spacing, n_spots, clearance_fn, rng):
    """Small bright ellipsoidal spots (radius 1-2.5 px in xy, <= 1 slice in z)."""
    nz, ny, nx = shape
    img = np.zeros(shape, np.float32)
    placed = 0
    tries = 0
    while placed < n_spots and tries < 50 * max(n_spots, 1):
        tries += 1
        c = rng.uniform([0, 0, 0], [nz - 1, ny - 1, nx - 1])
        r_px = rng.uniform(1.0, 2.5)
        val = rng.uniform(*_SPOT_BRIGHTNESS)
        if not clearance_fn(c):
            continue
        z0, y0, x0 = (int(round(v)) for v in c)
        rr = int(np.ceil(r_px))
        ys = np.arange(max(y0 - rr, 0), min(y0 + rr + 1, ny))
        xs = np.arange(max(x0 - rr, 0), min(x0 + rr + 1, nx))
        patch = ((ys[:, None] - c[1]) ** 2 + (xs[None, :] - c[2]) ** 2) <= r_px**2
        img[z0, ys[0] : ys[-1] + 1, xs[0] : xs[-1] + 1][patch] = val
        placed += 1
    return img, placed


# ---------------------------------------------------------------------------- public API
def make_synthetic_stack(
    geometry: str = "banana",
    *,
    shape=(60, 512, 512),
    voxel_size_um=(2.0, 0.8, 0.8),
    lumen_radius_um: float = 16.0,
    wall_thickness_um: float = 12.0,
    angle_deg: float | None = None,
    azimuth_deg: float | None = None,
    arc_radius_um: float | None = None,
    arc_span_deg: float = 135.0,
    noise: float = 0.05,
    noise_model: str = "gaussian",
    background: float = 0.08,
    photons: float = 30.0,
    cell_size_um: float = 9.0,
    dark_cell_fraction: float = 0.12,
    n_spots: int | None = None,
    corner_object: bool = True,
    psf_sigma_um=(0.8, 0.4, 0.4),
    seed=0,
    dtype: str = "uint8",
) -> SyntheticStack:
    """Generate a synthetic airway stack with analytic ground truth.

    Parameters
    ----------
    geometry : {'banana', 'straight', 'tilted'}
        Tube shape (see the module docstring).
    shape : tuple of 3 int
        ``(Z, Y, X)`` stack shape; slices need not be square.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    lumen_radius_um, wall_thickness_um : float
        Lumen radius and epithelium thickness, um (outer radius = their sum).
    angle_deg : float, optional
        'straight': direction in the xy-plane, degrees from +x (default 30).
        'tilted': elevation of the axis out of the xy-plane (default 40).
        'banana': tilt of the arc's plane from horizontal (default 25); the tips are
        raised by ``arc_radius * (1 - cos(span / 2)) * sin(angle)``.
    azimuth_deg : float, optional
        'tilted': direction of the axis' xy projection, degrees from +x (default 30).
        'banana': rotation of the banana about z (default 0: the chord joining the
        tips runs along y). Ignored for 'straight'.
    arc_radius_um : float, optional
        'banana' only: radius of the arc; default the largest that fits the stack.
    arc_span_deg : float
        'banana' only: arc angle between the two cap centres, degrees (default 135).
    noise : float
        Standard deviation of the additive gaussian noise, in fractions of full
        scale (cells have brightness 0.45-0.95).
    noise_model : {'gaussian', 'poisson'}
        'gaussian': clean image + gaussian noise of std ``noise``. 'poisson': shot
        noise, ``Poisson(clean * photons) / photons``, then + gaussian ``noise``
        (use ``noise=0`` for pure photon counting). Both add sparse speckle
        (0.2 % of the voxels, +0.15..0.5).
    background : float
        Background level (fraction of full scale) of the clean image; dark cells
        are ``background + 0.02..0.08``.
    photons : float
        'poisson' only: expected photon count at full scale (brightness 1).
    cell_size_um : float
        Typical cell diameter of the Voronoi texture, um.
    dark_cell_fraction : float
        Fraction of cells almost as dark as the background (0.08 + 0.02..0.08).
    n_spots : int, optional
        Number of small unrelated bright spots outside the tube (default: 40 per
        512 x 512 pixels of slice area, times Z / 60).
    corner_object : bool
        Add the unrelated bright object cut by the image corner farthest from the tube.
    psf_sigma_um : tuple of 3 float or float
        Gaussian blur (z, y, x) in um applied to the signal; 0 disables.
    seed : int or None
        Seed of ``np.random.default_rng``; same seed, same image.
    dtype : {'uint8', 'uint16', 'float32'}
        Output type: integers at full scale, float32 in [0, 1].

    Returns
    -------
    SyntheticStack

    Raises
    ------
    ParameterError
        Unknown geometry or dtype, non-positive sizes, or a banana that does not
        fit into the stack.

    Examples
    --------
    >>> s = make_synthetic_stack("straight", shape=(16, 96, 96), lumen_radius_um=6,
    ...                          wall_thickness_um=5)
    >>> s.image.shape, s.image.dtype.name
    ((16, 96, 96), 'uint8')
    >>> bool(s.lumen_mask[8, 48, 48])
    True
    """
    fn = "make_synthetic_stack"
    check_choice(fn, "geometry", geometry, GEOMETRIES)
    check_choice(fn, "dtype", dtype, _DTYPES)
    shape = tuple(int(v) for v in shape)
    voxel = check_spacing(fn, "voxel_size_um", voxel_size_um)
    if len(shape) != 3 or min(shape) < 2:
        raise ParameterError(f"{fn}: shape must be 3 integers >= 2 (Z, Y, X), got {shape}")
    check_positive(fn, "lumen_radius_um", lumen_radius_um)
    check_positive(fn, "wall_thickness_um", wall_thickness_um)
    check_positive(fn, "cell_size_um", cell_size_um)
    check_positive(fn, "noise", noise, allow_zero=True)
    check_choice(fn, "noise_model", noise_model, ("gaussian", "poisson"))
    check_range(fn, "background", background, 0.0, 0.5)
    check_positive(fn, "photons", photons)
    check_range(fn, "dark_cell_fraction", dark_cell_fraction, 0.0, 1.0)
    check_range(fn, "arc_span_deg", arc_span_deg, 1.0, 300.0)
    if arc_radius_um is not None:
        check_positive(fn, "arc_radius_um", arc_radius_um)
    psf = np.broadcast_to(np.asarray(psf_sigma_um, dtype=float), (3,)).copy()
    for v in psf:
        check_positive(fn, "psf_sigma_um", v, allow_zero=True)
    angle = _DEFAULT_ANGLE[geometry] if angle_deg is None else float(angle_deg)
    azimuth = _DEFAULT_AZIMUTH[geometry] if azimuth_deg is None else float(azimuth_deg)
    if geometry == "tilted":
        check_range(fn, "angle_deg", angle, -90.0, 90.0)
    if geometry == "banana":
        check_range(fn, "angle_deg", angle, -80.0, 80.0)
    nz, ny, nx = shape
    dz, dy, dx = voxel
    if n_spots is None:
        n_spots = int(round(40 * (ny * nx) / 512**2 * nz / 60))
    n_spots = int(n_spots)
    if n_spots < 0:
        raise ParameterError(f"{fn}: n_spots must be >= 0, got {n_spots}")

    lumen_r = float(lumen_radius_um)
    outer_r = lumen_r + float(wall_thickness_um)
    box_hi = np.array([(nx - 1) * dx, (ny - 1) * dy, (nz - 1) * dz])
    margin = max(2.0 * dz, 2.0 * dx, 2.0 * dy, 3.0)
    centreline, truth, pts, tans = _build_centreline(
        geometry, box_hi, lumen_r, outer_r, angle, azimuth, arc_radius_um, arc_span_deg, margin
    )
    rng = np.random.default_rng(seed)

    # Distance field only in the bounding box of the tube (+ 1 voxel); infinity elsewhere.
    dist = np.full(shape, np.inf, dtype=np.float32)
    lo_i = np.floor((pts.min(axis=0) - outer_r) / [dx, dy, dz]).astype(int) - 1
    hi_i = np.ceil((pts.max(axis=0) + outer_r) / [dx, dy, dz]).astype(int) + 2
    lo_i = np.maximum(lo_i, 0)
    hi_i = np.minimum(hi_i, [nx, ny, nz])
    sub = tuple(slice(lo_i[k], hi_i[k]) for k in (2, 1, 0))
    x, y, z = _grid(shape, voxel)
    dist[sub] = centreline.distance(x[..., sub[2]], y[:, sub[1]], z[sub[0]])
    lumen = dist < lumen_r
    wall = (dist >= lumen_r) & (dist < outer_r)

    gap = max(0.15 * min(box_hi[0], box_hi[1]), 10.0)
    if corner_object:
        corner, corner_info = _corner_object(shape, voxel, dist, outer_r, gap, 0.3)
    else:
        corner, corner_info = np.zeros(shape, bool), {"present": False}

    bg = np.float32(background)
    tex, n_cells, n_dark = _cell_texture(
        wall | corner, voxel, cell_size_um, dark_cell_fraction, bg, rng
    )
    signal = tex

    def clear_of_tissue(c):
        zc, yc, xc = c[0] * dz, c[1] * dy, c[2] * dx
        d = float(centreline.distance(np.array(xc), np.array(yc), np.array(zc)))
        if d < outer_r + 4.0:
            return False
        zi, yi, xi = (min(max(int(round(v)), 0), s - 1) for v, s in zip(c, shape, strict=True))
        r = 6
        return not corner[zi, max(yi - r, 0) : yi + r + 1, max(xi - r, 0) : xi + r + 1].any()

    spots, n_placed = _place_spots(shape, voxel, n_spots, clear_of_tissue, rng)
    signal = np.maximum(signal, spots)
    del spots
    sig_px = psf / np.array(voxel)
    if np.any(sig_px > 0):
        from scipy.ndimage import gaussian_filter

        signal = gaussian_filter(signal, sigma=tuple(sig_px), mode="nearest")
    img = np.maximum(signal, bg)  # the background level fills wherever the signal is darker
    del signal
    if noise_model == "poisson":
        img = (rng.poisson(img * np.float32(photons)) / np.float32(photons)).astype(np.float32)
    if noise > 0:
        img += rng.standard_normal(shape, dtype=np.float32) * np.float32(noise)
    speck = rng.random(shape, dtype=np.float32) < _SPECKLE_FRACTION
    img[speck] += rng.uniform(*_SPECKLE_VALUE, size=int(speck.sum())).astype(np.float32)
    np.clip(img, 0.0, 1.0, out=img)
    if dtype == "uint8":
        image = np.rint(img * 255).astype(np.uint8)
    elif dtype == "uint16":
        image = np.rint(img * 65535).astype(np.uint16)
    else:
        image = img.astype(np.float32, copy=False)

    params = {
        "geometry": geometry,
        "shape": list(shape),
        "voxel_size_um": list(voxel),
        "lumen_radius_um": lumen_r,
        "wall_thickness_um": float(wall_thickness_um),
        "outer_radius_um": outer_r,
        "angle_deg": angle,
        "azimuth_deg": azimuth,
        "arc_radius_um": centreline.rc if geometry == "banana" else None,
        "arc_span_deg": float(arc_span_deg) if geometry == "banana" else None,
        "noise": float(noise),
        "noise_model": noise_model,
        "photons": float(photons),
        "cell_size_um": float(cell_size_um),
        "dark_cell_fraction": float(dark_cell_fraction),
        "n_spots": n_spots,
        "n_spots_placed": n_placed,
        "n_cells": n_cells,
        "n_dark_cells": n_dark,
        "corner_object": bool(corner_object),
        "corner": corner_info,
        "psf_sigma_um": psf.tolist(),
        "seed": seed if seed is None else int(seed),
        "dtype": dtype,
        "background": float(background),
        "centreline": centreline.describe(),
    }
    return SyntheticStack(
        image=image,
        voxel_size_um=voxel,
        lumen_mask=np.ascontiguousarray(lumen),
        wall_mask=np.ascontiguousarray(wall),
        corner_mask=corner,
        axis_points_um=pts,
        axis_tangents=tans,
        lumen_radius_um=lumen_r,
        outer_radius_um=outer_r,
        lumen_volume_um3=truth["lumen_volume"],
        apical_area_um2=truth["lumen_area"],
        geometry=geometry,
        params=params,
        wall_volume_um3=truth["outer_volume"] - truth["lumen_volume"],
        basal_area_um2=truth["outer_area"],
    )


def axis_truth_distance(points_um, stack: SyntheticStack) -> np.ndarray:
    """Distance of each point to the truth centre line (polyline), um.

    Parameters
    ----------
    points_um : (N, 3) array_like of float
        Points (x, y, z) in um, e.g. an estimated axis.
    stack : SyntheticStack

    Returns
    -------
    (N,) ndarray of float
        Euclidean distance to the nearest point of the dense truth polyline (exact
        point-to-segment distances; the polyline is within 1e-3 um of the analytic curve).

    Examples
    --------
    >>> s = make_synthetic_stack("straight", shape=(16, 96, 96), lumen_radius_um=6,
    ...                          wall_thickness_um=5)
    >>> p = s.axis_points_um[len(s.axis_points_um) // 2] + [0, 0, 3.0]
    >>> round(float(axis_truth_distance([p], s)[0]), 6)
    3.0
    """
    p = np.atleast_2d(np.asarray(points_um, dtype=float))
    if p.ndim != 2 or p.shape[1] != 3:
        raise ParameterError(f"axis_truth_distance: points_um must be (N, 3), got shape {p.shape}")
    return polyline_distance(p, stack.axis_points_um)


def make_spindles(
    stack: SyntheticStack,
    *,
    n: int = 40,
    seed=0,
    half_length_um=(4.0, 6.0),
    max_tilt_deg: float = 30.0,
):
    """Place spindles of known orientation in the wall of a synthetic tube.

    Each spindle's midpoint lies in the wall at a truth-axis station (s), at a
    random angle around the axis and a random depth between the apical and basal
    surfaces (1 um clear of each, or the middle of a thinner wall). With t the unit
    tangent, r the unit radial vector (orthogonal to t) and e = t x r, the pole
    direction is ``v = cos(tilt) (cos(phi) t + sin(phi) e) + sin(tilt) r`` with
    phi uniform in [0, 180) deg and tilt uniform in [-max_tilt_deg, max_tilt_deg].
    The poles are ``midpoint -/+ h v`` with h uniform in ``half_length_um``. Both
    poles lie inside the stack box. Stations are kept at least one outer radius
    from the axis ends, so the nearest axis station of every midpoint is its own.

    Parameters
    ----------
    stack : SyntheticStack
    n : int
        Number of spindles.
    seed : int or None
        Seed of ``np.random.default_rng``.
    half_length_um : (float, float)
        Range of the pole half-distance, um.
    max_tilt_deg : float
        Largest apical-basal tilt, degrees.

    Returns
    -------
    poles : pandas.DataFrame
        ``spindle_id, x1, y1, z1, x2, y2, z2`` (um) and ``genotype`` ('wt' or
        'mutant', alternating: an extra column that downstream tools carry through).
    truth : pandas.DataFrame
        ``spindle_id, angle_to_axis_deg, in_plane_angle_deg, tilt_deg, station_s_um``
        as in ``docs/method.md`` ("Spindle angles"): angle = arccos(|v.t|/|v|), in-plane
        angle of the projection of v on the (t, e) plane folded to [0, 90],
        tilt = arcsin(|v.r|/|v|).

    Raises
    ------
    ParameterError
        Bad ``n`` or when the spindles cannot be placed inside the stack.

    Examples
    --------
    >>> s = make_synthetic_stack("straight", shape=(16, 96, 96), lumen_radius_um=6,
    ...                          wall_thickness_um=5)
    >>> poles, truth = make_spindles(s, n=5)
    >>> list(truth.columns)[:2], len(poles)
    (['spindle_id', 'angle_to_axis_deg'], 5)
    """
    import pandas as pd

    fn = "make_spindles"
    if int(n) != n or n < 0:
        raise ParameterError(f"{fn}: n must be an integer >= 0, got {n!r}")
    n = int(n)
    check_range(fn, "max_tilt_deg", max_tilt_deg, 0.0, 90.0)
    h_lo, h_hi = (float(v) for v in half_length_um)
    check_positive(fn, "half_length_um", h_lo)
    if h_hi < h_lo:
        raise ParameterError(f"{fn}: half_length_um must be (low, high) with low <= high")
    rng = np.random.default_rng(seed)
    a, tans = stack.axis_points_um, stack.axis_tangents
    s = stack.axis_s_um
    dz, dy, dx = stack.voxel_size_um
    nz, ny, nx = stack.shape
    hi = np.array([(nx - 1) * dx, (ny - 1) * dy, (nz - 1) * dz])
    ri, ro = stack.lumen_radius_um, stack.outer_radius_um
    d_lo, d_hi = (ri + 1.0, ro - 1.0) if ro - ri > 2.0 else ((ri + ro) / 2,) * 2
    end_gap = ro if stack.geometry == "banana" else 0.0
    ok_station = np.flatnonzero((s >= end_gap) & (s <= s[-1] - end_gap))
    if ok_station.size == 0:
        raise ParameterError(f"{fn}: the truth axis is too short to place spindles")
    rows, truth = [], []
    tries = 0
    while len(rows) < n:
        tries += 1
        if tries > 200 * max(n, 1):
            raise ParameterError(
                f"{fn}: could only place {len(rows)} of {n} spindles inside the stack"
            )
        k = int(rng.choice(ok_station))
        t = tans[k] / np.linalg.norm(tans[k])
        n1, n2 = _orthonormal_frame(t)
        psi = rng.uniform(0, 2 * np.pi)
        r = np.cos(psi) * n1 + np.sin(psi) * n2
        depth = rng.uniform(d_lo, d_hi)
        mid = a[k] + depth * r
        e = np.cross(t, r)
        phi = rng.uniform(0, np.pi)
        tilt = np.radians(rng.uniform(-max_tilt_deg, max_tilt_deg))
        v = np.cos(tilt) * (np.cos(phi) * t + np.sin(phi) * e) + np.sin(tilt) * r
        h = rng.uniform(h_lo, h_hi)
        p1, p2 = mid - h * v, mid + h * v
        if np.any(np.minimum(p1, p2) < 0) or np.any(np.maximum(p1, p2) > hi):
            continue
        vn = v / np.linalg.norm(v)
        ang = np.degrees(np.arccos(np.clip(abs(vn @ t), 0, 1)))
        proj_t, proj_e = vn @ t, vn @ e
        inplane = np.degrees(np.arctan2(abs(proj_e), abs(proj_t)))
        tilt_deg = np.degrees(np.arcsin(np.clip(abs(vn @ r), 0, 1)))
        sid = len(rows)
        rows.append([sid, *p1, *p2])
        truth.append([sid, ang, inplane, tilt_deg, s[k]])
    poles = pd.DataFrame(rows, columns=SPINDLE_POLE_COLUMNS)
    poles = poles.astype({"spindle_id": int})
    poles["genotype"] = np.where(np.arange(len(poles)) % 2 == 0, "wt", "mutant")
    truth = pd.DataFrame(truth, columns=SPINDLE_TRUTH_COLUMNS).astype({"spindle_id": int})
    return poles, truth
