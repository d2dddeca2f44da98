"""Synthetic two-photon stacks of an airway tube, with analytic ground truth.

Four tube geometries are built from analytic distance fields (vectorised NumPy):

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
    centres (it ends at the cap centres, not at the poles). ``elevation_deg`` raises
    its chord out of the xy-plane (a curved tube crossing the slices obliquely).
``'tilted'``
    A straight tube whose axis rises ``angle_deg`` (default 40) degrees out of the
    xy-plane (azimuth ``azimuth_deg``, default 30), through the stack centre; it
    leaves the stack through the top/bottom slices or the borders. A small angle
    (2-4 degrees) gives a long tube descending gently across the field, every slice
    cutting its lumen obliquely.
``'sshape'``
    Two tangent circular arcs of one radius curving opposite ways (each spanning
    ``arc_span_deg``, default 90), closed by hemispherical caps, inside the stack;
    tilted like the banana (``angle_deg`` about its run direction, ``elevation_deg``
    of the run direction).
``'ybranch'``
    A straight parent tube through the stack (direction ``angle_deg`` in the xy-plane,
    raised by ``elevation_deg``) with one daughter branch leaving it at
    ``branch_angle_deg`` and ending in a closed bud cap inside the stack, its lumen
    ``branch_ratio`` of the parent's (see :mod:`airwayimg.synthetic_branch`). The truth
    axis is a tree of three branches split at the branch point
    (``SyntheticStack.axis_branch_id``, ``SyntheticStack.tree``).

The lumen is the set of points closer than ``lumen_radius_um`` to the centre line,
the wall (epithelium) the points at distance in [lumen radius, lumen radius +
wall thickness). All sizes are in um, so the tube scales with the voxel size.
Truth volumes and areas are analytic: exact clipped-cylinder quadrature for the
straight tubes, Pappus (torus sections plus one sphere) for the banana and the S.

Appearance (method text, section 1): the wall is tiled into cell-sized Voronoi
patches (``cell_size_um``) of random brightness, a fraction
(``dark_cell_fraction``) of them almost as dark as the background; gaussian
background noise plus sparse bright speckle; small unrelated bright spots (a few
pixels, shorter than a 25 px stick) outside the tube; a large unrelated bright
object cut by one image corner (a neighbouring lobe) that never touches the
tube; an optional gaussian blur (the PSF). Harder, as real stacks are, on request:
empty margin slices (background and noise only), a background rising towards one
corner, vignetting, depth attenuation, and small bright specks just outside the
wall (within a stick length of it) and inside the lumen; with any of these on, the
image is formed linearly (the emission above the background, blurred by the PSF, plus
the background), so the half-way intensity of an edge lies on the true surface.
Everything random comes from one ``np.random.default_rng(seed)``; with those options
off the image is the same as without them (the earlier form: the blurred brightness
floored at the background).

Coordinates follow ``docs/method.md`` ("Coordinates and units"): x_um = col * dx,
y_um = row * dy, z_um = slice * dz.
"Inside the stack" means the box spanned by the pixel centres,
x in [0, (X-1) dx], y in [0, (Y-1) dy], z in [0, (Z-1) dz].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ._geometry import polyline_distance, unit_vectors
from ._limits import SPINDLES_MAX, SYNTH_BYTES_PER_VOXEL, check_memory, check_voxel_size
from ._validate import check_choice, check_positive, check_range, resolve_seed
from .errors import ParameterError, ResourceLimitError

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
GEOMETRIES = ("straight", "banana", "tilted", "sshape", "ybranch")
_DTYPES = ("uint8", "uint16", "float32")
_DEFAULT_ANGLE = {"straight": 30.0, "banana": 25.0, "tilted": 40.0, "sshape": 0.0,
                  "ybranch": 15.0}
_DEFAULT_AZIMUTH = {"straight": 0.0, "banana": 0.0, "tilted": 30.0, "sshape": 0.0,
                    "ybranch": 0.0}
_DEFAULT_SPAN = {"banana": 135.0, "sshape": 90.0}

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
# Specks near the wall / in the lumen: radius (um) and gap between speck and wall (um).
_SPECK_RADIUS_UM = (0.8, 2.0)
_WALL_SPECK_GAP_UM = (1.0, 20.0)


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
    geometry : {'straight', 'banana', 'tilted', 'sshape'}
    params : dict
        Every generation parameter plus the analytic centre-line description
        (JSON-able).
    wall_volume_um3 : float
        Analytic volume of the wall (between apical and basal surfaces) inside the box, um^3.
    basal_area_um2 : float
        Analytic area of the outer (basal) surface inside the box, cut faces excluded, um^2.
    centreline : object
        The analytic centre line (its ``distance(x, y, z)`` in um is exact); see
        :meth:`centreline_distance_um`.
    axis_branch_id : (K,) ndarray of int or None
        For a branched tube ('ybranch'): the truth branch of each axis point (the
        points run branch by branch, each from its start node); None for one tube.
    tree : dict or None
        For a branched tube: the truth tree, ``{'nodes': [...], 'branches': [...]}``
        (node coordinates and types; per-branch parent, nodes, end type, length,
        lumen and outer radius, angle to the parent); None for one tube.

    Notes
    -----
    "The box" is the box of pixel centres, shortened in z where the stack has empty
    margin slices (``params['tube_z_range_um']``).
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
    centreline: object = field(default=None, repr=False, compare=False)
    axis_branch_id: np.ndarray | None = None
    tree: dict | None = None

    @property
    def shape(self) -> tuple:
        """Shape ``(Z, Y, X)`` of the stack."""
        return tuple(self.image.shape)

    @property
    def axis_s_um(self) -> np.ndarray:
        """Arc length of each truth axis point from the first one (of its branch), um."""
        seg = np.linalg.norm(np.diff(self.axis_points_um, axis=0), axis=1)
        if self.axis_branch_id is None:
            return np.concatenate([[0.0], np.cumsum(seg)])
        bid = np.asarray(self.axis_branch_id)
        seg = np.where(bid[1:] == bid[:-1], seg, 0.0)
        s = np.concatenate([[0.0], np.cumsum(seg)])
        first = np.flatnonzero(np.r_[True, bid[1:] != bid[:-1]])
        return s - np.repeat(s[first], np.diff(np.r_[first, len(bid)]))

    @property
    def axis_length_um(self) -> float:
        """Length of the truth axis inside the stack (of every branch together), um."""
        if self.axis_branch_id is None:
            return float(self.axis_s_um[-1])
        return float(sum(b["length_um"] for b in self.tree["branches"]))

    def branch_points_um(self, branch_id: int) -> np.ndarray:
        """The dense truth centre line of one branch (branch 0 of an unbranched tube)."""
        if self.axis_branch_id is None:
            if int(branch_id) != 0:
                raise ParameterError(f"branch_points_um: an unbranched tube has only branch 0, "
                                     f"got {branch_id}")
            return self.axis_points_um
        return self.axis_points_um[np.asarray(self.axis_branch_id) == int(branch_id)]

    def centreline_distance_um(self, points_um) -> np.ndarray:
        """Exact distance (um) of points (N, 3) of (x, y, z) um to the analytic centre line.

        For a banana or S the centre line ends at the cap centres, so the tube is
        exactly ``{distance < radius}`` (with the empty margin slices excluded).

        Examples
        --------
        >>> s = make_synthetic_stack("straight", shape=(16, 96, 96), lumen_radius_um=6,
        ...                          wall_thickness_um=5)
        >>> p = s.axis_points_um[10] + [0.0, 0.0, 4.0]
        >>> round(float(s.centreline_distance_um([p])[0]), 6)
        4.0
        """
        p = np.atleast_2d(np.asarray(points_um, dtype=float))
        if p.ndim != 2 or p.shape[1] != 3:
            raise ParameterError(
                f"centreline_distance_um: points_um must be (N, 3), got shape {p.shape}"
            )
        return np.asarray(self.centreline.distance(p[:, 0], p[:, 1], p[:, 2]), dtype=float)

    def outside_tube_um(self, points_um) -> np.ndarray:
        """How far (um) points lie outside the truth tube (lumen and wall); 0 inside.

        ``max(distance to the centre line - outer radius, distance in z beyond the
        slab holding the tube, 0)``: exact inside the slab, a lower bound beyond it.
        """
        p = np.atleast_2d(np.asarray(points_um, dtype=float))
        d = self.centreline_distance_um(p) - self.outer_radius_um
        z_lo, z_hi = self.params.get("tube_z_range_um", [0.0, np.inf])
        dz = np.maximum(z_lo - p[:, 2], p[:, 2] - z_hi)
        return np.maximum(np.maximum(d, dz), 0.0)

    def axis_frame(self):
        """The truth axis as a DataFrame: ``x_um, y_um, z_um, tx, ty, tz, s_um`` (and
        ``branch_id`` for a branched tube, ``s_um`` from each branch's start)."""
        import pandas as pd

        p, t = self.axis_points_um, self.axis_tangents
        frame = pd.DataFrame({"x_um": p[:, 0], "y_um": p[:, 1], "z_um": p[:, 2],
                              "tx": t[:, 0], "ty": t[:, 1], "tz": t[:, 2],
                              "s_um": self.axis_s_um})
        if self.axis_branch_id is not None:
            frame["branch_id"] = np.asarray(self.axis_branch_id, int)
        return frame

    def truth_dict(self) -> dict:
        """JSON-able scalar truth: radii, volume, area, axis length, voxel size, parameters."""
        from . import __version__

        out = {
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
            "x in [0, (X-1) dx], y in [0, (Y-1) dy], z in [0, (Z-1) dz], shortened in z to "
            "params.tube_z_range_um when the stack has empty margin slices",
            "params": self.params,
        }
        if self.tree is not None:
            out["tree"] = self.tree
        return out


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


class _SCurve:
    """Two tangent circular arcs of radius Rc curving opposite ways (an S), capped ends.

    Both arcs span ``span`` radians and meet at the junction J with a common tangent
    ``eb``; ``ea`` is the in-plane lateral direction. Arc 1 runs into J from
    ``-eb`` curving about ``J - Rc ea``, arc 2 leaves J curving about ``J + Rc ea``.
    The distance to the curve is the smaller of the distances to the two arcs (each
    exact, its end points included), so the tube is ``{distance < r}``: two torus
    sections meeting in the plane through J normal to ``eb``, plus the two
    hemispherical end caps.
    """

    def __init__(self, junction, radius, span, ea, eb):
        self.j = np.asarray(junction, dtype=float)
        self.rc = float(radius)
        self.span = float(span)
        self.ea = unit_vectors(ea)[0]
        self.eb = unit_vectors(eb)[0]
        half = 0.5 * self.span
        m1, m2 = -half, np.pi - half
        self.arcs = []
        for m, sign in ((m1, -1.0), (m2, 1.0)):
            eu = np.cos(m) * self.ea + np.sin(m) * self.eb
            ev = -np.sin(m) * self.ea + np.cos(m) * self.eb
            self.arcs.append(_Arc(self.j + sign * self.rc * self.ea, self.rc, half, eu, ev))

    def sample(self, n_per_arc):
        """Points and unit tangents along the curve, from the cap of arc 1 to that of arc 2."""
        half = 0.5 * self.span
        phi = np.linspace(-half, half, n_per_arc)
        a1, a2 = self.arcs
        p = np.concatenate([a1.point(phi), a2.point(phi[::-1])[1:]])
        t = np.concatenate([a1.tangent(phi), -a2.tangent(phi[::-1])[1:]])
        return p, t

    def distance(self, x, y, z):
        return np.minimum(self.arcs[0].distance(x, y, z), self.arcs[1].distance(x, y, z))

    def describe(self) -> dict:
        ends = [self.arcs[0].point(-0.5 * self.span), self.arcs[1].point(-0.5 * self.span)]
        return {
            "kind": "s-curve",
            "junction_um": self.j.tolist(),
            "arc_radius_um": self.rc,
            "span_per_arc_deg": float(np.degrees(self.span)),
            "lateral": self.ea.tolist(),
            "run": self.eb.tolist(),
            "cap_centres_um": [e.tolist() for e in ends],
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
def _curve_frame(angle_deg, azimuth_deg, elevation_deg):
    """(eu, ev) of a banana or S: ``eu`` the in-plane lateral, ``ev`` the run direction.

    The curve's plane is tilted by ``angle_deg`` about the run direction (for a
    banana this raises the tips), the run direction is raised by ``elevation_deg``
    out of the xy-plane, and the whole is turned by ``azimuth_deg`` about z.
    """
    a, az, el = (np.radians(v) for v in (angle_deg, azimuth_deg, elevation_deg))
    eu = np.array([np.cos(a), 0.0, -np.sin(a)])
    ev = np.array([0.0, 1.0, 0.0])
    if el != 0.0:
        rx = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(el), -np.sin(el)],
                       [0.0, np.sin(el), np.cos(el)]])
        eu, ev = rx @ eu, rx @ ev
    rot = np.array([[np.cos(az), -np.sin(az), 0.0], [np.sin(az), np.cos(az), 0.0], [0, 0, 1.0]])
    return rot @ eu, rot @ ev


def _fit_radius(unit_points, lo, hi, margin_um, outer_r, arc_radius_um, lumen_r, what):
    """Largest curve scale (arc radius) that fits the box, or the one asked for, checked."""
    ext = unit_points.max(axis=0) - unit_points.min(axis=0)
    room = (hi - lo) - 2 * margin_um - 2 * outer_r
    with np.errstate(divide="ignore"):
        fit = np.where(ext > 1e-9, room / np.maximum(ext, 1e-12), np.inf)
    rc_max = float(fit.min()) if np.all(room > 0) else 0.0
    rc = rc_max if arc_radius_um is None else float(arc_radius_um)
    rc_min = 1.5 * outer_r
    if rc < rc_min or rc > rc_max + 1e-9:
        size = hi - lo
        raise ParameterError(
            f"make_synthetic_stack: {what} of lumen radius {lumen_r:g} um and wall "
            f"{outer_r - lumen_r:g} um needs an arc radius in [{rc_min:.4g}, {rc_max:.4g}] um "
            f"to fit a stack box of {size[0]:.4g} x {size[1]:.4g} x {size[2]:.4g} um "
            f"(x, y, z) with a {margin_um:g} um margin, got "
            f"{'no room' if rc_max < rc_min and arc_radius_um is None else f'{rc:.4g} um'}; "
            "use a larger shape or smaller radii"
        )
    return rc


def _tube_box(shape, voxel, margins):
    """(lo, hi, margin_um): the (x, y, z) box the tube is clipped to (the box of pixel
    centres, shortened in z by the empty margin slices) and the clearance a curved tube
    keeps from its faces, um."""
    nz, ny, nx = shape
    dz, dy, dx = voxel
    m0, m1 = margins
    hi = np.array([(nx - 1) * dx, (ny - 1) * dy, (nz - 1) * dz])
    lo = np.zeros(3)
    if m0:
        lo[2] = (m0 - 0.5) * dz
    if m1:
        hi[2] = (nz - 1 - m1 + 0.5) * dz
    return lo, hi, max(2.0 * dz, 2.0 * dx, 2.0 * dy, 3.0)


def _check_shift(points, lo, hi, clearance_um, offset, what):
    """Raise unless the shifted curve's points keep ``clearance_um`` from the box faces."""
    if not np.any(offset):
        return
    if np.any(points.min(axis=0) < lo + clearance_um - 1e-9) or np.any(
        points.max(axis=0) > hi - clearance_um + 1e-9
    ):
        raise ParameterError(
            f"make_synthetic_stack: {what} shifted by offset_um {np.round(offset, 4).tolist()} "
            "leaves the stack; use a smaller offset or arc radius, or a larger shape"
        )


def _build_centreline(geometry, lo, hi, lumen_r, outer_r, angle_deg, azimuth_deg,
                      elevation_deg, arc_radius_um, arc_span_deg, margin_um, offset=None):
    """Return (centre line, {lumen/outer volume and area}, axis points, tangents).

    ``lo``, ``hi`` are the (x, y, z) corners of the box the tube is clipped to (the box
    of pixel centres, shortened in z by any empty margin slices). ``offset`` (x, y, z,
    um) shifts the tube from the box centre.
    """
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    offset = np.zeros(3) if offset is None else np.asarray(offset, dtype=float)
    centre = 0.5 * (lo + hi) + offset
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
        if s1 - s0 < 2 * outer_r:
            raise ParameterError(
                f"make_synthetic_stack: the {geometry} tube shifted by offset_um "
                f"{offset.tolist()} runs only {max(s1 - s0, 0.0):.3g} um inside the stack"
            )
        n = max(int(np.ceil((s1 - s0) / 0.5)) + 1, 2)
        s = np.linspace(s0, s1, n)
        pts = line.p0 + s[:, None] * line.t
        tangents = np.tile(line.t, (n, 1))
        return line, truth, pts, tangents

    eu, ev = _curve_frame(angle_deg, azimuth_deg, elevation_deg)
    if geometry == "sshape":
        span = np.radians(arc_span_deg)
        probe, _ = _SCurve(np.zeros(3), 1.0, span, eu, ev).sample(1001)
        rc = _fit_radius(probe, lo, hi, margin_um, outer_r, arc_radius_um, lumen_r,
                         "an S-shaped tube")
        probe = probe * rc
        mid = 0.5 * (probe.max(axis=0) + probe.min(axis=0))
        _check_shift(probe - mid + centre, lo, hi, margin_um + outer_r, offset,
                     "an S-shaped tube")
        curve = _SCurve(centre - mid, rc, span, eu, ev)
        total_span = 2 * span
        n = max(int(np.ceil(rc * span / 0.5)) + 1, 2)
        pts, tangents = curve.sample(n)
    else:
        # banana: arc in the (eu, ev) plane; eu is the symmetry direction (middle of the
        # arc), ev the chord direction. Tilting about ev lifts points with small u (tips).
        half = np.radians(arc_span_deg) / 2
        unit_arc = _Arc(np.zeros(3), 1.0, half, eu, ev)
        probe = unit_arc.point(np.linspace(-half, half, 2001))
        rc = _fit_radius(probe, lo, hi, margin_um, outer_r, arc_radius_um, lumen_r, "a banana")
        probe = probe * rc
        mid = 0.5 * (probe.max(axis=0) + probe.min(axis=0))
        _check_shift(probe - mid + centre, lo, hi, margin_um + outer_r, offset, "a banana")
        curve = _Arc(centre - mid, rc, half, eu, ev)
        total_span = 2 * half
        n = max(int(np.ceil(rc * total_span / 0.5)) + 1, 2)
        phi = np.linspace(-half, half, n)
        pts, tangents = curve.point(phi), curve.tangent(phi)
    # Pappus: torus sections of total arc length, plus two hemispheres (one sphere).
    truth = {}
    for key, r in (("lumen", lumen_r), ("outer", outer_r)):
        truth[f"{key}_volume"] = float(np.pi * r**2 * rc * total_span + 4.0 / 3.0 * np.pi * r**3)
        truth[f"{key}_area"] = float(2 * np.pi * r * rc * total_span + 4 * np.pi * r**2)
    return curve, truth, pts, tangents


def _grid(shape, spacing):
    """Broadcastable (z, y, x) coordinate arrays in um (float32 to save memory)."""
    nz, ny, nx = shape
    dz, dy, dx = spacing
    z = (np.arange(nz, dtype=np.float32) * np.float32(dz))[:, None, None]
    y = (np.arange(ny, dtype=np.float32) * np.float32(dy))[None, :, None]
    x = (np.arange(nx, dtype=np.float32) * np.float32(dx))[None, None, :]
    return x, y, z


def _corner_object(shape, spacing, dist, outer_r, gap_um, radius_frac, z_range):
    """Mask of a large ball centred just outside the image corner farthest from the tube.

    It fills the slices ``z_range = (first, last)`` (those holding objects).
    """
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
    k0, k1 = z_range
    zc = 0.5 * (k0 + k1) * dz
    zr = max(3.0 * radius, (k1 - k0) * dz)
    mask = ((x - ox) ** 2 + (y - oy) ** 2) / radius**2 + ((z - zc) / zr) ** 2 < 1.0
    mask = np.broadcast_to(mask, shape).copy()
    mask[:k0] = False
    mask[k1 + 1 :] = False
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


def _tissue_fixed_texture(region, spacing, cell_size_um, dark_fraction, background, texture):
    """Voronoi cells fixed to the tissue: the same cells in every frame of a time-lapse.

    The cell centres are drawn once (from ``texture['seed']``) in the tissue box
    ``[box_lo_um, box_hi_um]``; an image voxel at x (um) belongs to the cell nearest to
    its tissue point ``(x - shift_um) / scale``. Returns what :func:`_cell_texture` does.
    """
    from scipy.spatial import cKDTree

    out = np.zeros(region.shape, np.float32)
    idx = np.flatnonzero(region)
    lo = np.asarray(texture["box_lo_um"], float)
    hi = np.asarray(texture["box_hi_um"], float)
    trng = np.random.default_rng(int(texture["seed"]))
    n_cells = max(int(round(float(np.prod(hi - lo)) / cell_size_um**3)), 1)
    seeds = trng.uniform(lo, hi, size=(n_cells, 3))
    bright = trng.uniform(*_CELL_BRIGHTNESS, size=n_cells)
    dark = trng.random(n_cells) < dark_fraction
    bright[dark] = background + trng.uniform(*_DARK_CELL_EXCESS, size=int(dark.sum()))
    if idx.size == 0:
        return out, 0, 0
    dz, dy, dx = spacing
    zz, yy, xx = np.unravel_index(idx, region.shape)
    xyz = np.column_stack([xx * dx, yy * dy, zz * dz])
    tissue_xyz = (xyz - np.asarray(texture["shift_um"], float)) / float(texture["scale"])
    _, label = cKDTree(seeds).query(tissue_xyz, k=1)
    out.flat[idx] = bright[label].astype(np.float32)
    used = np.unique(label)
    return out, int(used.size), int(dark[used].sum())


def _place_spots(shape, spacing, n_spots, clearance_fn, rng, z_range):
    """Small bright ellipsoidal spots (radius 1-2.5 px in xy, <= 1 slice in z).

    Their centres lie in the slices ``z_range = (first, last)``.
    """
    nz, ny, nx = shape
    img = np.zeros(shape, np.float32)
    placed = 0
    tries = 0
    while placed < n_spots and tries < 50 * max(n_spots, 1):
        tries += 1
        c = rng.uniform([z_range[0], 0, 0], [z_range[1], ny - 1, nx - 1])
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


def _place_specks(kind, n, centreline, pts, tans, lumen_r, outer_r, box_lo, box_hi,
                  corner_clear, rng):
    """Centres (x, y, z, um), radii (um) and brightness of small bright balls.

    ``kind='wall'``: just outside the outer wall, their edge 1-20 um from it (within a
    stick length of the wall); ``kind='lumen'``: wholly inside the lumen, at least
    1 um from the apical surface. Radius 0.8-2 um (a few pixels), brightness as the
    unrelated spots.
    """
    out = []
    tries = 0
    while len(out) < n and tries < 200 * max(n, 1):
        tries += 1
        k = int(rng.integers(len(pts)))
        t = tans[k] / np.linalg.norm(tans[k])
        n1, n2 = _orthonormal_frame(t)
        psi = rng.uniform(0.0, 2 * np.pi)
        radius = rng.uniform(*_SPECK_RADIUS_UM)
        val = rng.uniform(*_SPOT_BRIGHTNESS)
        if kind == "wall":
            d = outer_r + rng.uniform(*_WALL_SPECK_GAP_UM) + radius
        else:
            d = rng.uniform(0.0, max(lumen_r - radius - 1.0, 0.0))
        c = pts[k] + d * (np.cos(psi) * n1 + np.sin(psi) * n2)
        if np.any(c < box_lo) or np.any(c > box_hi):
            continue
        actual = float(centreline.distance(*(np.array(v) for v in c)))
        if kind == "wall":
            ok = outer_r + radius + 1.0 - 1e-9 <= actual <= outer_r + radius + 20.0 + 1e-9
        else:
            ok = actual <= lumen_r - radius - 1.0 + 1e-9
        if ok and corner_clear(c):
            out.append((c, radius, val))
    return out


def _draw_balls(signal, balls, spacing):
    """Set ``signal`` to each ball's brightness inside it (max with what is there)."""
    dz, dy, dx = spacing
    shape = signal.shape
    for c, radius, val in balls:
        centre = np.array([c[2] / dz, c[1] / dy, c[0] / dx])
        half = np.array([radius / dz, radius / dy, radius / dx])
        lo = np.maximum(np.floor(centre - half).astype(int), 0)
        hi = np.minimum(np.ceil(centre + half).astype(int) + 1, shape)
        if np.any(hi <= lo):
            continue
        zz, yy, xx = np.ogrid[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        inside = ((zz * dz - c[2]) ** 2 + (yy * dy - c[1]) ** 2 + (xx * dx - c[0]) ** 2
                  <= radius**2)
        box = signal[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
        np.maximum(box, np.where(inside, np.float32(val), np.float32(0)), out=box)


def _background_and_vignetting(shape, spacing, background, gradient, gradient_deg, vignetting):
    """Background level (Y, X) rising towards one corner, and the vignetting factor (Y, X)."""
    _nz, ny, nx = shape
    _dz, dy, dx = spacing
    y = (np.arange(ny) * dy)[:, None]
    x = (np.arange(nx) * dx)[None, :]
    a = np.radians(gradient_deg)
    proj = x * np.cos(a) + y * np.sin(a)
    corners = [0.0, (nx - 1) * dx * np.cos(a), (ny - 1) * dy * np.sin(a),
               (nx - 1) * dx * np.cos(a) + (ny - 1) * dy * np.sin(a)]
    lo, hi = min(corners), max(corners)
    ramp = (proj - lo) / (hi - lo) if hi > lo else np.zeros_like(proj)
    back = (background * (1.0 + gradient * ramp)).astype(np.float32)
    xc, yc = 0.5 * (nx - 1) * dx, 0.5 * (ny - 1) * dy
    r2 = ((x - xc) ** 2 + (y - yc) ** 2) / max(xc**2 + yc**2, 1e-12)
    vig = (1.0 - vignetting * r2).astype(np.float32)
    return back, vig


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
    elevation_deg: float = 0.0,
    arc_radius_um: float | None = None,
    arc_span_deg: float | None = None,
    noise: float = 0.05,
    noise_model: str = "gaussian",
    background: float = 0.08,
    photons: float = 30.0,
    cell_size_um: float = 9.0,
    dark_cell_fraction: float = 0.12,
    n_spots: int | None = None,
    corner_object: bool = True,
    psf_sigma_um=(0.8, 0.4, 0.4),
    margin_slices=0,
    background_gradient: float = 0.0,
    gradient_azimuth_deg: float = 45.0,
    vignetting: float = 0.0,
    attenuation_length_um: float | None = None,
    n_wall_specks: int = 0,
    n_lumen_specks: int = 0,
    branch_angle_deg: float = 50.0,
    branch_ratio: float = 0.75,
    branch_length_um: float | None = None,
    branch_roll_deg: float = 0.0,
    offset_um=None,
    texture=None,
    seed=0,
    dtype: str = "uint8",
) -> SyntheticStack:
    """Generate a synthetic airway stack with analytic ground truth.

    Parameters
    ----------
    geometry : {'banana', 'straight', 'tilted', 'sshape', 'ybranch'}
        Tube shape (see the module docstring).
    shape : tuple of 3 int
        ``(Z, Y, X)`` stack shape; slices need not be square.
    voxel_size_um : tuple of 3 float
        ``(dz, dy, dx)`` in um.
    lumen_radius_um, wall_thickness_um : float
        Lumen radius and epithelium thickness, um (outer radius = their sum).
    angle_deg : float, optional
        'straight': direction in the xy-plane, degrees from +x (default 30).
        'tilted': elevation of the axis out of the xy-plane (default 40; a few degrees
        give a long, gently descending tube).
        'banana': tilt of the arc's plane from horizontal (default 25); the tips are
        raised by ``arc_radius * (1 - cos(span / 2)) * sin(angle)``.
        'sshape': tilt of the S's plane about its run direction (default 0).
        'ybranch': the parent's direction in the xy-plane, degrees from +x (default 15).
    azimuth_deg : float, optional
        'tilted': direction of the axis' xy projection, degrees from +x (default 30).
        'banana', 'sshape': rotation about z (default 0: the chord joining the tips
        runs along y). Ignored for 'straight'.
    elevation_deg : float
        'banana', 'sshape': the chord (run direction) rises this many degrees out of
        the xy-plane (default 0), e.g. 35-50 for a curved tube crossing the slices
        obliquely; the curve is scaled down until it fits the stack. 'ybranch': the
        parent rises this many degrees out of the xy-plane.
    arc_radius_um : float, optional
        'banana', 'sshape': radius of the arc(s); default the largest that fits.
    arc_span_deg : float, optional
        'banana': arc angle between the two cap centres (default 135); 'sshape': the
        angle of each of its two arcs (default 90).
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
        Fraction of cells almost as dark as the background (background + 0.02..0.08).
    n_spots : int, optional
        Number of small unrelated bright spots outside the tube, at least 4 um from
        it (default: 40 per 512 x 512 pixels of slice area, times the number of
        slices holding objects / 60).
    corner_object : bool
        Add the unrelated bright object cut by the image corner farthest from the tube.
    psf_sigma_um : tuple of 3 float or float
        Gaussian blur (z, y, x) in um applied to the signal; 0 disables.
    margin_slices : int or (int, int)
        Empty slices at the start (index 0) and at the end of the stack: only
        background, noise and speckle, no tube, lobe or spots. The tube is clipped to
        the slab ``z in [(m0 - 1/2) dz, (Z - 1 - m1 + 1/2) dz]`` (each slice stands
        for the slab of thickness dz around it; an edge without margin keeps the
        slice centre); truth volumes, areas and axis are those inside it.
    background_gradient : float
        The background rises linearly across the field by this fraction of
        ``background`` (0 = flat): ``background * (1 + g * ramp)``, ramp 0 at one
        corner and 1 at the opposite one.
    gradient_azimuth_deg : float
        Direction (degrees from +x, towards +y = increasing rows) in which the
        background rises (default 45: towards the last row and column).
    vignetting : float
        Fraction of brightness (signal and background) lost at the field corners,
        ``1 - v r^2 / r_corner^2`` with r the distance from the field centre (0 = none).
    attenuation_length_um : float, optional
        Depth attenuation: the signal above background falls as ``exp(-z / L)`` with
        z the depth below the first slice, um (None = none).
    n_wall_specks : int
        Small bright balls (radius 0.8-2 um) just outside the outer wall, their edge
        1-20 um from it (within a stick length).
    n_lumen_specks : int
        The same inside the lumen, at least 1 um clear of the apical surface.
    branch_angle_deg : float
        'ybranch': angle between the daughter and the parent, degrees (default 50;
        10-90 accepted, 35-70 the range we test).
    branch_ratio : float
        'ybranch': daughter lumen radius / parent lumen radius (default 0.75; 0.3-1).
    branch_length_um : float, optional
        'ybranch': distance from the branch point to the centre of the bud cap, um
        (default: the largest that fits, at most 0.4 of the parent's length).
    branch_roll_deg : float
        'ybranch': the daughter's plane turned about the parent by this many degrees
        out of the horizontal (default 0).
    offset_um : (3,) sequence of float, optional
        Shift (x, y, z) of the whole tube from its default place, um (a time-lapse
        frame that drifted; not for 'ybranch'). A banana or S must still fit.
    texture : dict, optional
        Cells fixed to the tissue instead of drawn afresh (a time-lapse frame): keys
        ``seed`` (of the cell pattern, the same for every frame), ``scale`` and
        ``shift_um`` (an image point x is the tissue point ``(x - shift_um) / scale``)
        and ``box_lo_um``, ``box_hi_um`` (the tissue box the cells tile). Default:
        cells drawn from ``seed`` within the wall, as always.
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
        Unknown geometry or dtype, non-positive sizes, or a banana or S that does not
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
    try:
        shape = tuple(int(v) for v in shape)
    except (TypeError, ValueError, OverflowError):
        raise ParameterError(f"{fn}: shape must be 3 integers >= 2 (Z, Y, X), got {shape!r}") \
            from None
    voxel = check_voxel_size(fn, voxel_size_um)
    if len(shape) != 3 or min(shape) < 2:
        raise ParameterError(f"{fn}: shape must be 3 integers >= 2 (Z, Y, X), got {shape}")
    seed = resolve_seed(fn, seed)
    for name, v in (("angle_deg", angle_deg), ("azimuth_deg", azimuth_deg),
                    ("branch_roll_deg", branch_roll_deg), ("gradient_azimuth_deg",
                                                           gradient_azimuth_deg)):
        if v is not None:
            check_range(fn, name, v, -360.0, 360.0)
    check_memory(float(np.prod([float(v) for v in shape])) * SYNTH_BYTES_PER_VOXEL,
                 f"{fn}: a {shape[0]} x {shape[1]} x {shape[2]} stack's voxels",
                 hint="choose a smaller --shape")
    check_positive(fn, "lumen_radius_um", lumen_radius_um)
    check_positive(fn, "wall_thickness_um", wall_thickness_um)
    check_positive(fn, "cell_size_um", cell_size_um)
    check_positive(fn, "noise", noise, allow_zero=True)
    check_choice(fn, "noise_model", noise_model, ("gaussian", "poisson"))
    check_range(fn, "background", background, 0.0, 0.5)
    check_positive(fn, "photons", photons)
    check_range(fn, "dark_cell_fraction", dark_cell_fraction, 0.0, 1.0)
    if arc_span_deg is None:
        arc_span_deg = _DEFAULT_SPAN.get(geometry, 135.0)
    check_range(fn, "arc_span_deg", arc_span_deg, 1.0, 300.0 if geometry != "sshape" else 150.0)
    if arc_radius_um is not None:
        check_positive(fn, "arc_radius_um", arc_radius_um)
    check_range(fn, "elevation_deg", elevation_deg, -80.0, 80.0)
    psf = np.broadcast_to(np.asarray(psf_sigma_um, dtype=float), (3,)).copy()
    for v in psf:
        check_positive(fn, "psf_sigma_um", v, allow_zero=True)
    margins = np.broadcast_to(np.asarray(margin_slices), (2,))
    if margins.dtype.kind not in "iu" or np.any(margins < 0):
        raise ParameterError(
            f"{fn}: margin_slices must be one or two integers >= 0, got {margin_slices!r}"
        )
    m0, m1 = (int(v) for v in margins)
    if shape[0] - m0 - m1 < 2:
        raise ParameterError(
            f"{fn}: margin_slices {m0} + {m1} leave fewer than 2 of {shape[0]} slices"
        )
    check_positive(fn, "background_gradient", background_gradient, allow_zero=True)
    check_range(fn, "vignetting", vignetting, 0.0, 0.9)
    if attenuation_length_um is not None:
        check_positive(fn, "attenuation_length_um", attenuation_length_um)
    for name, v in (("n_wall_specks", n_wall_specks), ("n_lumen_specks", n_lumen_specks)):
        if int(v) != v or v < 0:
            raise ParameterError(f"{fn}: {name} must be an integer >= 0, got {v!r}")
    angle = _DEFAULT_ANGLE[geometry] if angle_deg is None else float(angle_deg)
    azimuth = _DEFAULT_AZIMUTH[geometry] if azimuth_deg is None else float(azimuth_deg)
    if geometry == "tilted":
        check_range(fn, "angle_deg", angle, -90.0, 90.0)
    if geometry in ("banana", "sshape"):
        check_range(fn, "angle_deg", angle, -80.0, 80.0)
    if geometry == "ybranch":
        from .synthetic_branch import BRANCH_ANGLE_RANGE_DEG, BRANCH_RATIO_RANGE

        check_range(fn, "branch_angle_deg", branch_angle_deg, *BRANCH_ANGLE_RANGE_DEG)
        check_range(fn, "branch_ratio", branch_ratio, *BRANCH_RATIO_RANGE)
        if branch_length_um is not None:
            check_positive(fn, "branch_length_um", branch_length_um)
    offset = np.zeros(3) if offset_um is None else np.asarray(offset_um, dtype=float)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ParameterError(f"{fn}: offset_um must be 3 finite numbers (x, y, z), got "
                             f"{offset_um!r}")
    if geometry == "ybranch" and np.any(offset != 0):
        raise ParameterError(f"{fn}: offset_um is not available for geometry 'ybranch'")
    nz, ny, nx = shape
    dz, dy, dx = voxel
    k0, k1 = m0, nz - 1 - m1  # first and last slice holding objects
    if n_spots is None:
        n_spots = int(round(40 * (ny * nx) / 512**2 * (k1 - k0 + 1) / 60))
    n_spots = int(n_spots)
    if n_spots < 0:
        raise ParameterError(f"{fn}: n_spots must be >= 0, got {n_spots}")

    lumen_r = float(lumen_radius_um)
    outer_r = lumen_r + float(wall_thickness_um)
    box_lo, box_hi, margin = _tube_box(shape, voxel, (m0, m1))
    branch_id, tree = None, None
    if geometry == "ybranch":
        from .synthetic_branch import build_ybranch

        centreline, truth, pts, tans, branch_id, tree = build_ybranch(
            box_lo, box_hi, lumen_r, outer_r, angle_deg=angle,
            elevation_deg=float(elevation_deg), branch_angle_deg=float(branch_angle_deg),
            branch_ratio=float(branch_ratio), branch_length_um=branch_length_um,
            branch_roll_deg=float(branch_roll_deg), margin_um=margin,
        )
    else:
        centreline, truth, pts, tans = _build_centreline(
            geometry, box_lo, box_hi, lumen_r, outer_r, angle, azimuth, float(elevation_deg),
            arc_radius_um, arc_span_deg, margin, offset,
        )
    rng = np.random.default_rng(seed)

    # Distance field only in the bounding box of the tube (+ 1 voxel) within the slices
    # holding objects; infinity elsewhere.
    dist = np.full(shape, np.inf, dtype=np.float32)
    reach = pts
    if isinstance(centreline, _Line):
        # a point of the box within outer_r of the line has its foot point within outer_r
        # of the box, not necessarily inside it: bound the field by that longer segment
        s0, s1 = _slab_interval(centreline.p0[None, :], centreline.t, box_lo - outer_r,
                                box_hi + outer_r)
        reach = centreline.p0 + np.array([s0[0], s1[0]])[:, None] * centreline.t
    lo_i = np.floor((reach.min(axis=0) - outer_r) / [dx, dy, dz]).astype(int) - 1
    hi_i = np.ceil((reach.max(axis=0) + outer_r) / [dx, dy, dz]).astype(int) + 2
    lo_i = np.maximum(lo_i, [0, 0, k0])
    hi_i = np.minimum(hi_i, [nx, ny, k1 + 1])
    sub = tuple(slice(lo_i[k], hi_i[k]) for k in (2, 1, 0))
    x, y, z = _grid(shape, voxel)
    if np.all(hi_i > lo_i):
        dist[sub] = centreline.distance(x[..., sub[2]], y[:, sub[1]], z[sub[0]])
    if tree is not None:
        # the parent leaves the box obliquely: its field over every slice holding objects
        dist[k0:k1 + 1] = centreline.distance(x, y, z[k0:k1 + 1])
    lumen = dist < lumen_r
    wall = (dist >= lumen_r) & (dist < outer_r)

    gap = max(0.15 * min(box_hi[0], box_hi[1]), 10.0)
    if corner_object:
        corner, corner_info = _corner_object(shape, voxel, dist, outer_r, gap, 0.3, (k0, k1))
    else:
        corner, corner_info = np.zeros(shape, bool), {"present": False}

    bg = np.float32(background)
    if texture is None:
        tex, n_cells, n_dark = _cell_texture(
            wall | corner, voxel, cell_size_um, dark_cell_fraction, bg, rng
        )
    else:
        tex, n_cells, n_dark = _tissue_fixed_texture(
            wall | corner, voxel, cell_size_um, dark_cell_fraction, bg, texture
        )
    signal = tex

    def clear_of_corner(c_idx, r=6):
        zi, yi, xi = (min(max(int(round(v)), 0), s - 1)
                      for v, s in zip(c_idx, shape, strict=True))
        return not corner[zi, max(yi - r, 0) : yi + r + 1, max(xi - r, 0) : xi + r + 1].any()

    def clear_of_tissue(c):
        zc, yc, xc = c[0] * dz, c[1] * dy, c[2] * dx
        d = float(centreline.distance(np.array(xc), np.array(yc), np.array(zc)))
        if d < outer_r + 4.0:
            return False
        return clear_of_corner(c)

    spots, n_placed = _place_spots(shape, voxel, n_spots, clear_of_tissue, rng, (k0, k1))
    signal = np.maximum(signal, spots)
    del spots
    specks = {}
    obj_lo = np.array([0.0, 0.0, k0 * dz])
    obj_hi = np.array([(nx - 1) * dx, (ny - 1) * dy, k1 * dz])
    for kind, n_kind in (("wall", int(n_wall_specks)), ("lumen", int(n_lumen_specks))):
        balls = _place_specks(
            kind, n_kind, centreline, pts, tans, lumen_r, outer_r, obj_lo, obj_hi,
            lambda c: clear_of_corner((c[2] / dz, c[1] / dy, c[0] / dx),
                                      r=int(np.ceil(4.0 / min(dx, dy)))), rng,
        )
        _draw_balls(signal, balls, voxel)
        specks[kind] = [[*(round(float(v), 4) for v in c), round(float(r), 4)]
                        for c, r, _ in balls]
    # Image formation. With every harder option off, the earlier form (kept so that the
    # default stacks do not change): the blurred absolute brightness, floored at the
    # background. With any of them on, the physical (linear) form: the emission above
    # the background is blurred by the PSF and added to the background (then shading).
    # The earlier form clips the blur's dark tail at the background, which puts the
    # half-way intensity of an edge inside the tissue by ~0.1-0.3 sigma.
    harder = (background_gradient > 0 or vignetting > 0 or attenuation_length_um is not None
              or m0 > 0 or m1 > 0 or int(n_wall_specks) > 0 or int(n_lumen_specks) > 0)
    sig_px = psf / np.array(voxel)
    if harder:
        signal = np.where(signal > 0, np.maximum(signal - bg, np.float32(0)), np.float32(0))
    if np.any(sig_px > 0):
        from scipy.ndimage import gaussian_filter

        signal = gaussian_filter(signal, sigma=tuple(sig_px), mode="nearest")
    if not harder:
        img = np.maximum(signal, bg)  # the background level fills wherever the signal is darker
    else:
        back, vig = _background_and_vignetting(
            shape, voxel, float(background), float(background_gradient),
            float(gradient_azimuth_deg), float(vignetting),
        )
        excess = signal
        if attenuation_length_um is not None:
            depth = np.arange(nz, dtype=np.float32) * np.float32(dz)
            excess *= np.exp(-depth / np.float32(attenuation_length_um))[:, None, None]
        img = (back[None] + excess) * vig[None]
        del excess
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

    curved = geometry in ("banana", "sshape")
    params = {
        "geometry": geometry,
        "shape": list(shape),
        "voxel_size_um": list(voxel),
        "lumen_radius_um": lumen_r,
        "wall_thickness_um": float(wall_thickness_um),
        "outer_radius_um": outer_r,
        "angle_deg": angle,
        "azimuth_deg": azimuth,
        "elevation_deg": float(elevation_deg) if curved else None,
        "arc_radius_um": centreline.rc if curved else None,
        "arc_span_deg": float(arc_span_deg) if curved else None,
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
        "margin_slices": [m0, m1],
        "tube_z_range_um": [float(box_lo[2]), float(box_hi[2])],
        "background_gradient": float(background_gradient),
        "gradient_azimuth_deg": float(gradient_azimuth_deg),
        "vignetting": float(vignetting),
        "attenuation_length_um": None if attenuation_length_um is None
        else float(attenuation_length_um),
        "n_wall_specks": int(n_wall_specks),
        "n_lumen_specks": int(n_lumen_specks),
        "specks_xyzr_um": specks,
        "seed": seed if seed is None else int(seed),
        "dtype": dtype,
        "background": float(background),
        "centreline": centreline.describe(),
    }
    if geometry == "ybranch":
        params["elevation_deg"] = float(elevation_deg)
        params.update({
            "branch_angle_deg": float(branch_angle_deg),
            "branch_ratio": float(branch_ratio),
            "branch_length_um": float(np.linalg.norm(centreline.c - centreline.b)),
            "branch_roll_deg": float(branch_roll_deg),
        })
    if np.any(offset):  # recorded only when used, so a stack without them is unchanged
        params["offset_um"] = offset.tolist()
    if texture is not None:
        params["texture"] = {k: (v if isinstance(v, (int, float)) else np.asarray(v).tolist())
                             for k, v in texture.items()}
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
        centreline=centreline,
        axis_branch_id=branch_id,
        tree=tree,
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
        point-to-segment distances; the polyline is within 1e-3 um of the analytic curve);
        for a branched tube, to the nearest truth branch.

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
    if stack.axis_branch_id is None:
        return polyline_distance(p, stack.axis_points_um)
    return np.min([polyline_distance(p, stack.branch_points_um(b["branch_id"]))
                   for b in stack.tree["branches"]], axis=0)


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

    On a branched tube ('ybranch') the stations are those of every branch, at least
    1.5 outer radii (of the parent) from the branch point and one outer radius from a
    cap centre, and a midpoint is kept only when it lies in the wall of the union and
    nearer its own branch than any other; the truth then has a ``branch_id`` column.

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
    if isinstance(n, bool) or int(n) != n or n < 0:
        raise ParameterError(f"{fn}: n must be an integer >= 0, got {n!r}")
    n = int(n)
    if n > SPINDLES_MAX:
        raise ResourceLimitError(f"{fn}: {n} spindles are above the limit of {SPINDLES_MAX}")
    seed = resolve_seed(fn, seed)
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
    bid = stack.axis_branch_id
    if bid is None:
        end_gap = ro if stack.geometry == "banana" else 0.0
        ok_station = np.flatnonzero((s >= end_gap) & (s <= s[-1] - end_gap))
        radius_of = {0: (ri, ro)}
        bid = np.zeros(len(a), int)
    else:
        bid = np.asarray(bid)
        nodes = {nd["node_id"]: np.asarray(nd["xyz_um"]) for nd in stack.tree["nodes"]}
        ok = np.ones(len(a), bool)
        radius_of = {}
        for br in stack.tree["branches"]:
            radius_of[br["branch_id"]] = (br["lumen_radius_um"], br["outer_radius_um"])
        for nd in stack.tree["nodes"]:
            gap = {"branch point": 1.5 * ro, "cap": ro}.get(nd["type"], 0.0)
            ok &= np.linalg.norm(a - nodes[nd["node_id"]], axis=1) >= gap
        ok_station = np.flatnonzero(ok)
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
        b_ri, b_ro = radius_of[int(bid[k])]
        d_lo, d_hi = (b_ri + 1.0, b_ro - 1.0) if b_ro - b_ri > 2.0 else ((b_ri + b_ro) / 2,) * 2
        depth = rng.uniform(d_lo, d_hi)
        mid = a[k] + depth * r
        if stack.axis_branch_id is not None:
            # in the wall of the union, and nearer its own branch than any other
            eff = float(stack.centreline_distance_um(mid)[0])
            own = polyline_distance(mid[None], a[bid == bid[k]])[0]
            others = [polyline_distance(mid[None], a[bid == o])[0] for o in radius_of
                      if o != bid[k]]
            if not (ri + 0.5 <= eff <= ro - 0.5) or (others and min(others) <= own):
                continue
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
        truth.append([sid, ang, inplane, tilt_deg, s[k], int(bid[k])])
    poles = pd.DataFrame(rows, columns=SPINDLE_POLE_COLUMNS)
    poles = poles.astype({"spindle_id": int})
    poles["genotype"] = np.where(np.arange(len(poles)) % 2 == 0, "wt", "mutant")
    truth = pd.DataFrame(truth, columns=[*SPINDLE_TRUTH_COLUMNS, "branch_id"])
    truth = truth.astype({"spindle_id": int, "branch_id": int})
    if stack.axis_branch_id is None:
        truth = truth.drop(columns="branch_id")
    return poles, truth
