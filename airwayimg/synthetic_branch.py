"""A branched synthetic airway: a parent tube with one daughter bud (``'ybranch'``).

The parent is a straight tube through the stack (it leaves the field through two
faces); a daughter branch leaves it at the branch point B at ``branch_angle_deg``
(35-70 degrees is the biological range we test) and runs straight for
``branch_length_um`` to the centre C of a closed hemispherical bud cap. The daughter's
lumen radius is ``branch_ratio`` times the parent's; both have the same wall thickness.

One distance field describes the union exactly: with ``d_p`` the distance to the
parent line, ``d_d`` the distance to the segment B-C and ``r_p``, ``r_d`` the lumen
radii, the field ``min(d_p, d_d + (r_p - r_d))`` is below ``r_p`` exactly in the union
of the two lumens, and below ``r_p + w`` exactly in the union of the two outer tubes
(the daughter's outer radius is ``r_d + w``). The generator in
:mod:`airwayimg.synthetic` thresholds it with the parent's radii, as for every other
geometry.

The truth tree has four nodes (the parent's two face ends, B, C) and three branches,
split at B as a skeleton graph is: 0 = face -> B (the parent upstream, the root),
1 = B -> face (the parent downstream, parent 0, 0 degrees to it) and 2 = B -> C (the
daughter, parent 0, ``branch_angle_deg`` to it). Truth volumes and areas inside the box
are computed by quadrature of the analytic union (the parent's clipped cylinder is
exact; the daughter's part outside the parent is integrated on a fine grid in its own
cylindrical coordinates, relative error below 1e-3), not counted from the voxel mask.
"""

from __future__ import annotations

import numpy as np

from ._geometry import unit_vectors
from .errors import ParameterError

__all__ = ["YBranch", "build_ybranch", "BRANCH_ANGLE_RANGE_DEG", "BRANCH_RATIO_RANGE"]

#: Accepted daughter angles to the parent, degrees.
BRANCH_ANGLE_RANGE_DEG = (10.0, 90.0)
#: Accepted daughter / parent lumen-radius ratios.
BRANCH_RATIO_RANGE = (0.3, 1.0)


def _segment_distance(x, y, z, a, b):
    """Distance of broadcastable coordinate arrays to the segment a-b (um)."""
    ab = b - a
    ll = float(ab @ ab)
    qx, qy, qz = x - a[0], y - a[1], z - a[2]
    lam = np.clip((qx * ab[0] + qy * ab[1] + qz * ab[2]) / ll, 0.0, 1.0)
    rx, ry, rz = qx - lam * ab[0], qy - lam * ab[1], qz - lam * ab[2]
    return np.sqrt(rx * rx + ry * ry + rz * rz)


class YBranch:
    """Centre line of a parent tube (infinite line) with one capped daughter segment.

    Parameters
    ----------
    p0 : (3,) array_like
        A point of the parent line, um.
    t : (3,) array_like
        Direction of the parent line (normalised).
    branch_point : (3,) array_like
        B, on the parent line, um.
    cap_centre : (3,) array_like
        C, the centre of the daughter's bud cap, um.
    parent_radius_um, daughter_radius_um : float
        Lumen radii.

    Examples
    --------
    >>> yb = YBranch([0, 0, 0], [1, 0, 0], [0, 0, 0], [30, 40, 0], 10.0, 6.0)
    >>> float(yb.distance(np.array(5.0), np.array(3.0), np.array(0.0)))  # parent
    3.0
    >>> float(yb.distance(np.array(30.0), np.array(40.0), np.array(2.0)))  # in the cap
    6.0
    """

    def __init__(self, p0, t, branch_point, cap_centre, parent_radius_um, daughter_radius_um):
        self.p0 = np.asarray(p0, float)
        self.t = unit_vectors(np.asarray(t, float))[0]
        self.b = np.asarray(branch_point, float)
        self.c = np.asarray(cap_centre, float)
        self.r_p = float(parent_radius_um)
        self.r_d = float(daughter_radius_um)
        self.shift = self.r_p - self.r_d

    @property
    def daughter_direction(self) -> np.ndarray:
        """Unit vector from B to C."""
        return unit_vectors(self.c - self.b)[0]

    def parent_distance(self, x, y, z):
        """Distance to the parent line, um."""
        qx, qy, qz = x - self.p0[0], y - self.p0[1], z - self.p0[2]
        dot = qx * self.t[0] + qy * self.t[1] + qz * self.t[2]
        return np.sqrt(np.maximum(qx * qx + qy * qy + qz * qz - dot * dot, 0))

    def daughter_distance(self, x, y, z):
        """Distance to the daughter segment B-C, um."""
        return _segment_distance(x, y, z, self.b, self.c)

    def distance(self, x, y, z):
        """The shifted distance field: below ``r_p`` (``r_p + w``) inside the union of the
        lumens (outer tubes)."""
        return np.minimum(self.parent_distance(x, y, z),
                          self.daughter_distance(x, y, z) + self.shift)

    def describe(self) -> dict:
        return {
            "kind": "ybranch",
            "point_um": self.p0.tolist(),
            "direction": self.t.tolist(),
            "branch_point_um": self.b.tolist(),
            "cap_centre_um": self.c.tolist(),
            "daughter_direction": self.daughter_direction.tolist(),
            "parent_lumen_radius_um": self.r_p,
            "daughter_lumen_radius_um": self.r_d,
            "branch_angle_deg": float(np.degrees(np.arccos(np.clip(
                self.daughter_direction @ self.t, -1.0, 1.0)))),
        }


def _daughter_outside_parent(yb: YBranch, r_daughter, r_parent, *, n_s=800, n_rho=48,
                             n_phi=256):
    """Volume and lateral area of the daughter tube (radius ``r_daughter``, with its
    hemispherical cap) outside the parent tube (radius ``r_parent``), um^3 and um^2.

    Grid quadrature in the daughter's cylindrical (and, for the cap, spherical)
    coordinates; the indicator "outside the parent" is evaluated exactly.
    """
    from .synthetic import _orthonormal_frame

    d = yb.daughter_direction
    length = float(np.linalg.norm(yb.c - yb.b))
    n1, n2 = _orthonormal_frame(d)
    # cylinder part: midpoint rule in s and phi, Gauss-Legendre in rho
    s = (np.arange(n_s) + 0.5) * length / n_s
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    xg, wg = np.polynomial.legendre.leggauss(n_rho)
    rho = 0.5 * r_daughter * (xg + 1)
    w_rho = 0.5 * r_daughter * wg
    ring = np.cos(phi)[:, None] * n1 + np.sin(phi)[:, None] * n2  # (P, 3)
    axis_pts = yb.b + s[:, None] * d  # (S, 3)
    ds, dphi = length / n_s, 2 * np.pi / n_phi

    def outside(p):
        return yb.parent_distance(p[..., 0], p[..., 1], p[..., 2]) >= r_parent

    vol = 0.0
    for r, w in zip(rho, w_rho, strict=True):
        p = axis_pts[:, None, :] + r * ring[None]
        vol += w * r * outside(p).sum() * ds * dphi
    p = axis_pts[:, None, :] + r_daughter * ring[None]
    area = r_daughter * outside(p).sum() * ds * dphi
    # the hemispherical cap beyond C lies outside the parent (checked by the caller)
    vol += 2.0 / 3.0 * np.pi * r_daughter**3
    area += 2.0 * np.pi * r_daughter**2
    return float(vol), float(area)


def build_ybranch(lo, hi, lumen_r, outer_r, *, angle_deg, elevation_deg, branch_angle_deg,
                  branch_ratio, branch_length_um, branch_roll_deg, margin_um):
    """Place a Y-branch in the box [lo, hi] (x, y, z um).

    Returns ``(centre line, truth volumes and areas, axis points, tangents, branch ids,
    tree)`` as :func:`airwayimg.synthetic._build_centreline` does, plus the per-point
    truth branch ids and the truth tree (a JSON-able dict of nodes and branches).

    The parent runs in direction (``angle_deg`` from +x in the xy-plane, raised by
    ``elevation_deg``); the daughter leaves it at ``branch_angle_deg`` in the plane
    spanned by the parent and its horizontal normal turned by ``branch_roll_deg`` about
    the parent. The Y is centred in the box; ``branch_length_um`` (B to C) defaults to
    the largest that keeps the bud's outer wall ``margin_um`` inside the box, at most
    0.4 of the parent's length in the box.
    """
    from .synthetic import _clipped_cylinder, _Line, _slab_interval

    fn = "make_synthetic_stack"
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    centre = 0.5 * (lo + hi)
    a, el = np.radians(angle_deg), np.radians(elevation_deg)
    t = np.array([np.cos(a) * np.cos(el), np.sin(a) * np.cos(el), np.sin(el)])
    horiz = unit_vectors(np.cross([0.0, 0.0, 1.0], t))[0]
    up = np.cross(t, horiz)
    roll = np.radians(branch_roll_deg)
    n = np.cos(roll) * horiz + np.sin(roll) * up
    th = np.radians(branch_angle_deg)
    d = np.cos(th) * t + np.sin(th) * n
    r_d = float(branch_ratio) * lumen_r
    wall = outer_r - lumen_r
    out_d = r_d + wall

    def place(length):
        # centre the Y: the mid point of B and C at the box centre, shifted back onto
        # the parent line's normal plane
        b = centre - 0.5 * length * d
        return b, b + length * d

    def fits(length):
        b, c = place(length)
        room = np.minimum(c - lo, hi - c)
        ok_cap = np.all(room >= out_d + margin_um)
        room_b = np.minimum(b - lo, hi - b)
        return bool(ok_cap and np.all(room_b >= outer_r + margin_um))

    s0, s1 = _slab_interval(centre[None, :], t, lo, hi)
    parent_len = float(s1[0] - s0[0])
    # the bud must stand out of the parent wall: its cap clear of the parent's outer tube
    min_len = max(lumen_r + 2.0 * out_d, (outer_r + out_d) / max(np.sin(th), 1e-6) + 1e-6)
    if branch_length_um is None:
        lo_l, hi_l = 0.0, 0.4 * parent_len
        if not fits(min_len):
            hi_l = 0.0
        elif fits(hi_l):
            lo_l = hi_l
        else:
            lo_l = min_len
            for _ in range(60):
                mid = 0.5 * (lo_l + hi_l)
                lo_l, hi_l = (mid, hi_l) if fits(mid) else (lo_l, mid)
        length = lo_l
    else:
        length = float(branch_length_um)
    if length < min_len or not fits(length):
        size = hi - lo
        raise ParameterError(
            f"{fn}: a Y-branch of lumen radius {lumen_r:g} um, daughter ratio "
            f"{branch_ratio:g} and wall {wall:g} um needs a daughter of at least "
            f"{min_len:.4g} um whose bud fits a stack box of {size[0]:.4g} x {size[1]:.4g} x "
            f"{size[2]:.4g} um (x, y, z) with a {margin_um:g} um margin; "
            + (f"{length:.4g} um does not fit" if branch_length_um is not None
               else "there is no room")
            + "; use a larger shape, smaller radii or another branch angle"
        )
    b, c = place(length)
    # the parent line through B; its points: B + s t
    yb = YBranch(b, t, b, c, lumen_r, r_d)
    # the bud cap must lie outside the parent (else the quadrature's cap term is wrong)
    if float(yb.parent_distance(*c)) < outer_r + out_d:
        raise ParameterError(f"{fn}: the Y-branch's daughter of {length:.4g} um is too short "
                             "for its bud to clear the parent")
    line = _Line(b, t)
    truth = {}
    for key, rp, rd in (("lumen", lumen_r, r_d), ("outer", outer_r, out_d)):
        vol_p, area_p = _clipped_cylinder(line, rp, lo, hi)
        vol_d, area_d = _daughter_outside_parent(yb, rd, rp)
        # the parent surface inside the daughter tube is not on the union's boundary
        area_p_in = _parent_area_inside_daughter(yb, rp, rd)
        truth[f"{key}_volume"] = vol_p + vol_d
        truth[f"{key}_area"] = area_p - area_p_in + area_d

    s0, s1 = _slab_interval(b[None, :], t, lo, hi)
    s0, s1 = float(s0[0]), float(s1[0])
    step = 0.5

    def dense(p, q):
        k = max(int(np.ceil(np.linalg.norm(q - p) / step)) + 1, 2)
        return p + np.linspace(0.0, 1.0, k)[:, None] * (q - p)

    start, end = b + s0 * t, b + s1 * t
    segs = [dense(start, b), dense(b, end), dense(b, c)]
    dirs = [t, t, d]
    pts = np.concatenate(segs)
    tangents = np.concatenate([np.tile(u, (len(sg), 1)) for sg, u in zip(segs, dirs,
                                                                          strict=True)])
    branch_id = np.concatenate([np.full(len(sg), i, int) for i, sg in enumerate(segs)])
    nodes = [
        {"node_id": 0, "type": "face", "xyz_um": start.tolist()},
        {"node_id": 1, "type": "branch point", "xyz_um": b.tolist()},
        {"node_id": 2, "type": "face", "xyz_um": end.tolist()},
        {"node_id": 3, "type": "cap", "xyz_um": c.tolist()},
    ]
    branches = [
        {"branch_id": 0, "parent_id": -1, "start_node": 0, "end_node": 1,
         "end_type": "branch point", "length_um": float(-s0), "lumen_radius_um": lumen_r,
         "outer_radius_um": outer_r, "angle_to_parent_deg": None},
        {"branch_id": 1, "parent_id": 0, "start_node": 1, "end_node": 2, "end_type": "face",
         "length_um": float(s1), "lumen_radius_um": lumen_r, "outer_radius_um": outer_r,
         "angle_to_parent_deg": 0.0},
        {"branch_id": 2, "parent_id": 0, "start_node": 1, "end_node": 3, "end_type": "cap",
         "length_um": float(length), "lumen_radius_um": r_d, "outer_radius_um": out_d,
         "angle_to_parent_deg": float(branch_angle_deg)},
    ]
    tree = {"nodes": nodes, "branches": branches,
            "volumes_note": "lumen and wall volumes, apical and basal areas inside the box by "
            "quadrature of the analytic union of the two tubes (relative error < 1e-3)"}
    return yb, truth, pts, tangents, branch_id, tree


def _parent_area_inside_daughter(yb: YBranch, r_parent, r_daughter, *, n_s=1600, n_phi=512):
    """Area of the parent cylinder's surface (radius ``r_parent``) inside the daughter
    tube (radius ``r_daughter``), um^2, by grid quadrature near B."""
    from .synthetic import _orthonormal_frame

    length = float(np.linalg.norm(yb.c - yb.b)) + r_daughter
    n1, n2 = _orthonormal_frame(yb.t)
    s = -length + (np.arange(n_s) + 0.5) * 2 * length / n_s
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    ring = np.cos(phi)[:, None] * n1 + np.sin(phi)[:, None] * n2
    p = yb.b + s[:, None, None] * yb.t + r_parent * ring[None]
    inside = yb.daughter_distance(p[..., 0], p[..., 1], p[..., 2]) < r_daughter
    return float(r_parent * inside.sum() * (2 * length / n_s) * (2 * np.pi / n_phi))
