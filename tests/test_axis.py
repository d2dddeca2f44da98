"""Tests of airwayimg.reconstruct.axis: minimal width, refined axis, ends, radii."""

from __future__ import annotations

import io
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapes import pixel_centres_um
from skimage.measure import find_contours

from airwayimg._geometry import polyline_distance
from airwayimg.errors import NoLumenError, ParameterError
from airwayimg.reconstruct.axis import (
    AxisParams,
    MinWidthResult,
    axis_figure,
    compute_axis,
    loops_xy_um,
    minimal_width,
    minwidth_axis,
)
from airwayimg.reconstruct.types import AXIS_COLUMNS, Axis, Loop

# ----------------------------------------------------------------------------- fixtures

SHAPE = (40, 256, 256)
VOXEL = (2.0, 1.6, 1.6)  # dz, dy, dx (um)
R_LUMEN = 14.0
WALL = 10.0


def _grid(shape, voxel):
    z, y, x = pixel_centres_um(shape, voxel)
    return x, y, z


def _box_hi(shape, voxel):
    return np.array([(shape[2] - 1) * voxel[2], (shape[1] - 1) * voxel[1],
                     (shape[0] - 1) * voxel[0]])


class Tube:
    """Analytic truth: masks from a distance field to a centre curve, dense truth line."""

    def __init__(self, dist, line, shape=SHAPE, voxel=VOXEL, r=R_LUMEN, wall=WALL,
                 caps=(), rough_um=0.0, seed=0):
        x, y, z = _grid(shape, voxel)
        d = dist(x, y, z)
        if rough_um > 0:  # rough, segmentation-like surfaces: a smooth random field
            from scipy.ndimage import gaussian_filter

            rng = np.random.default_rng(seed)
            n = gaussian_filter(rng.standard_normal(shape), 1.5)
            d = d + n * (rough_um / n.std())
        self.lumen = d < r
        self.outer = d < r + wall
        self.voxel = voxel
        self.r, self.r_outer = r, r + wall
        hi = _box_hi(shape, voxel)
        inside = np.all((line >= -1e-9) & (line <= hi + 1e-9), axis=1)
        self.line = line[inside]  # truth centre line clipped to the box of voxel centres
        self.caps = [np.asarray(c, float) for c in caps]
        self.loops = loops_from_lumen(self.lumen)

    def axis(self, **kw):
        return compute_axis(self.loops, self.lumen, self.outer, voxel_size_um=self.voxel, **kw)


def loops_from_lumen(lumen):
    """Apical loops of perfect masks, one list per slice (skimage.find_contours)."""
    out = []
    for sl in lumen:
        m, n = sl.shape
        loops = []
        if sl.any():
            for c in find_contours(np.pad(sl.astype(float), 1), 0.5):
                pts = c[:-1] - 1.0
                border = np.any((pts < 0) | (pts > [m - 1, n - 1]), axis=1)
                pts = np.clip(pts, 0, [m - 1, n - 1])
                loops.append(Loop(points_rc=pts, kind="apical", on_border=border))
        out.append(loops)
    return out


def errors(axis, tube):
    """(mean, max) of axis-to-truth distance and max truth-to-axis distance (coverage)."""
    e = polyline_distance(axis.points_um, tube.line)
    cover = polyline_distance(tube.line, axis.points_um)
    return float(e.mean()), float(e.max()), float(cover.max())


def straight_tube(angle_deg=30.0, **kw):
    hi = _box_hi(kw.get("shape", SHAPE), kw.get("voxel", VOXEL))
    c = 0.5 * hi
    a = math.radians(angle_deg)
    t = np.array([math.cos(a), math.sin(a), 0.0])

    def dist(x, y, z):
        rx, ry, rz = x - c[0], y - c[1], z - c[2]
        s = rx * t[0] + ry * t[1] + rz * t[2]
        return np.sqrt(np.maximum(rx * rx + ry * ry + rz * rz - s * s, 0.0))

    s = np.arange(-600, 600, 0.25)
    return Tube(dist, c + s[:, None] * t, **kw), t


def tilted_tube(elev_deg=40.0, azim_deg=30.0, **kw):
    hi = _box_hi(kw.get("shape", SHAPE), kw.get("voxel", VOXEL))
    c = 0.5 * hi
    e, a = math.radians(elev_deg), math.radians(azim_deg)
    t = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])

    def dist(x, y, z):
        rx, ry, rz = x - c[0], y - c[1], z - c[2]
        s = rx * t[0] + ry * t[1] + rz * t[2]
        return np.sqrt(np.maximum(rx * rx + ry * ry + rz * rz - s * s, 0.0))

    s = np.arange(-600, 600, 0.25)
    return Tube(dist, c + s[:, None] * t, **kw), t


def capsule(p0, p1, **kw):
    """Straight tube with hemispherical caps (closed both ends) from p0 to p1 (um)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    ab = p1 - p0
    ll = float(ab @ ab)

    def dist(x, y, z):
        rx, ry, rz = x - p0[0], y - p0[1], z - p0[2]
        lam = np.clip((rx * ab[0] + ry * ab[1] + rz * ab[2]) / ll, 0, 1)
        return np.sqrt((rx - lam * ab[0]) ** 2 + (ry - lam * ab[1]) ** 2
                       + (rz - lam * ab[2]) ** 2)

    s = np.linspace(0, 1, int(np.sqrt(ll) / 0.25) + 2)
    return Tube(dist, p0 + s[:, None] * ab, caps=(p0, p1), **kw)


def banana(span_deg=135.0, tilt_deg=25.0, rc=90.0, shift=(0.0, 0.0, 0.0), **kw):
    """Arc of radius rc spanning span_deg, tilted about y, with hemispherical caps."""
    """Torus section of arc radius rc in a plane tilted about y, hemispherical caps."""
    shape, voxel = kw.get("shape", SHAPE), kw.get("voxel", VOXEL)
    hi = _box_hi(shape, voxel)
    h = math.radians(span_deg) / 2
    tl = math.radians(tilt_deg)
    e1 = np.array([math.cos(tl), 0.0, -math.sin(tl)])  # towards the arc's middle
    e2 = np.array([0.0, 1.0, 0.0])
    nrm = np.cross(e1, e2)
    phi = np.linspace(-h, h, int(rc * 2 * h / 0.25) + 2)
    arc0 = rc * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    centre = 0.5 * hi - 0.5 * (arc0.max(0) + arc0.min(0)) + np.asarray(shift, float)
    line = centre + arc0

    def dist(x, y, z):
        rx, ry, rz = x - centre[0], y - centre[1], z - centre[2]
        a = rx * e1[0] + ry * e1[1] + rz * e1[2]
        b = rx * e2[0] + ry * e2[1] + rz * e2[2]
        hh = rx * nrm[0] + ry * nrm[1] + rz * nrm[2]
        ang = np.arctan2(b, a)
        d_arc = np.sqrt((np.sqrt(a * a + b * b) - rc) ** 2 + hh * hh)
        out = np.full(np.broadcast(rx, ry, rz).shape, np.inf, dtype=float)
        for end in (line[0], line[-1]):
            out = np.minimum(out, np.sqrt((x - end[0]) ** 2 + (y - end[1]) ** 2
                                          + (z - end[2]) ** 2))
        return np.where(np.abs(ang) <= h, d_arc, out)

    return Tube(dist, line, caps=(line[0], line[-1]), **kw)


@pytest.fixture(scope="module")
def straight():
    return straight_tube(30.0)


@pytest.fixture(scope="module")
def banana_tube():
    return banana()


@pytest.fixture(scope="module")
def tilted():
    return tilted_tube(40.0)


@pytest.fixture(scope="module")
def banana_axes(banana_tube):
    return banana_tube.axis(method="refined"), banana_tube.axis(method="minwidth")


# ----------------------------------------------------------------------------- minimal width


def _width_at(pts, theta):
    n = np.array([-math.sin(theta), math.cos(theta)])
    w = pts @ n
    return w.max() - w.min()


def _brute_force_width(pts):
    """Exact minimum width: it is attained parallel to a line through two points."""
    best = np.inf
    for i in range(len(pts)):
        for j in range(i + 1, len(pts)):
            d = pts[j] - pts[i]
            if np.hypot(*d) > 0:
                best = min(best, _width_at(pts, math.atan2(d[1], d[0])))
    return best


points_strategy = st.lists(
    st.tuples(st.floats(-100, 100, allow_nan=False), st.floats(-100, 100, allow_nan=False)),
    min_size=3, max_size=40,
).map(lambda v: np.array(v, float)).filter(
    lambda p: len(np.unique(p, axis=0)) >= 3
    and np.linalg.svd(p - p.mean(0), compute_uv=False)[1] > 1e-3)


@settings(max_examples=60, deadline=None)
@given(points_strategy)
def test_rotating_calipers_equals_brute_force(pts):
    w, d, _hull, _, _ = minimal_width(pts)
    exact = _brute_force_width(pts)
    assert w == pytest.approx(exact, rel=1e-9, abs=1e-9)
    # the returned direction attains the width
    assert _width_at(pts, math.atan2(d[1], d[0])) == pytest.approx(w, rel=1e-9, abs=1e-9)
    # and a fine angle scan never finds a narrower strip
    scan = min(_width_at(pts, th) for th in np.linspace(0, np.pi, 3601))
    assert scan >= w - 1e-9
    assert scan <= w + np.ptp(pts, axis=0).max() * (np.pi / 3600) + 1e-9
    assert np.hypot(*d) == pytest.approx(1.0)
    assert d[0] + d[1] >= -1e-12


def test_minimal_width_rotated_rectangle():
    rng = np.random.default_rng(1)
    theta = math.radians(23.0)
    local = np.column_stack([rng.uniform(-50, 50, 500), rng.uniform(-7, 7, 500)])
    local = np.vstack([local, [[-50, -7], [50, -7], [50, 7], [-50, 7]]])
    rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    w, d, *_ = minimal_width(local @ rot.T + [3.0, -4.0])
    assert w == pytest.approx(14.0, abs=1e-9)
    assert abs(d @ [math.cos(theta), math.sin(theta)]) == pytest.approx(1.0, abs=1e-12)


def test_minimal_width_collinear_and_degenerate():
    w, d, _hull, *_ = minimal_width([[0, 0], [1, 1], [3, 3]])
    assert w == 0.0 and np.allclose(d, [2 ** -0.5, 2 ** -0.5])
    with pytest.raises(ParameterError, match="2 distinct points"):
        minimal_width([[1, 1], [1, 1]])


# ----------------------------------------------------------------------------- minwidth axis


def test_minwidth_axis_straight_tube_exact(straight):
    tube, t = straight
    mw = minwidth_axis(tube.loops, voxel_size_um=VOXEL, spacing_um=2.0)
    assert isinstance(mw, MinWidthResult)
    assert abs(mw.direction @ t[:2]) == pytest.approx(1.0, abs=1e-3)
    assert mw.direction.sum() > 0
    # cuts are perpendicular to the direction, spaced 2 um; every point has >= 2 hits
    assert np.allclose(np.diff(mw.cut_positions_um), 2.0)
    assert np.all(mw.n_points >= 2)
    assert len(mw.points_um) == len(mw.cut_index)
    for k, p in zip(mw.cut_index, mw.points_um, strict=True):
        assert np.allclose(mw.intersections_um[k].mean(axis=0), p)
        assert np.allclose(mw.intersections_um[k][:, :2] @ mw.direction,
                           mw.cut_positions_um[k])
    # away from the faces the unrefined axis is right too
    e = polyline_distance(mw.points_um, tube.line)
    mid = np.abs(mw.cut_positions_um[mw.cut_index] - np.median(mw.cut_positions_um)) < 80
    assert e[mid].max() < 0.5


def test_minwidth_ignores_basal_and_border_segments(straight):
    tube, _ = straight
    ref = minwidth_axis(tube.loops, voxel_size_um=VOXEL)
    basal = Loop(points_rc=np.array([[0.0, 0.0], [0, 255], [255, 255], [255, 0]]),
                 kind="basal", on_border=np.ones(4, bool))
    mixed = [[*lps, basal] for lps in tube.loops]
    got = minwidth_axis(mixed, voxel_size_um=VOXEL)
    assert np.array_equal(ref.points_um, got.points_um)


def test_loops_xy_um_units():
    lp = Loop(points_rc=np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 1.0]]), kind="apical",
              on_border=np.zeros(3, bool))
    bas = Loop(points_rc=lp.points_rc, kind="basal", on_border=np.zeros(3, bool))
    xy = loops_xy_um([[lp, bas]], (2.0, 0.5, 0.25))
    assert len(xy) == 1 and np.allclose(xy[0][0], [0.5, 0.5])


# ----------------------------------------------------------------------------- refined axis


def _check_axis_contract(axis):
    assert isinstance(axis, Axis)
    k = len(axis.points_um)
    assert axis.tangents.shape == (k, 3)
    assert np.allclose(np.linalg.norm(axis.tangents, axis=1), 1.0)
    # tangents point towards increasing s
    steps = np.diff(axis.points_um, axis=0)
    assert np.all(np.einsum("ij,ij->i", steps, axis.tangents[:-1]) > 0)
    frame = axis.to_frame()
    assert list(frame.columns) == AXIS_COLUMNS and len(frame) == k


def test_refined_straight_tube_in_xy(straight):
    tube, _t = straight
    axis, mw = tube.axis()
    _check_axis_contract(axis)
    mean, mx, cover = errors(axis, tube)
    assert axis.method == "refined" and mw.iterations >= 1
    assert mean <= 1.0 and mx <= 3.0 and cover <= 3.0, (mean, mx, cover)
    # the axis runs to the stack's faces (the tube leaves the stack)
    hi = _box_hi(SHAPE, VOXEL)
    for end in (axis.points_um[0], axis.points_um[-1]):
        assert min(np.abs(end[:2]).min(), np.abs(end[:2] - hi[:2]).min()) < 0.5
    # s increases along +direction; stations about spacing apart
    assert (axis.points_um[-1, :2] - axis.points_um[0, :2]) @ mw.direction > 0
    assert np.allclose(np.diff(axis.s_um), 2.0, atol=0.1)
    r = np.nanmedian(axis.lumen_radius_um)
    ro = np.nanmedian(axis.outer_radius_um)
    assert r == pytest.approx(R_LUMEN, rel=0.03)
    assert ro == pytest.approx(R_LUMEN + WALL, rel=0.03)
    assert np.nanmedian(axis.apical_circumference_um) == pytest.approx(2 * np.pi * R_LUMEN,
                                                                        rel=0.03)
    assert np.nanmedian(axis.basal_circumference_um) == pytest.approx(
        2 * np.pi * (R_LUMEN + WALL), rel=0.03)
    # cross-sections cut by the box (oblique exit) have NaN radii, the middle ones not
    assert np.isnan(axis.lumen_radius_um[0]) and np.isnan(axis.lumen_radius_um[-1])
    assert np.isfinite(axis.lumen_radius_um[len(axis.points_um) // 2])
    assert np.all(axis.n_points > 0)


def test_refined_banana_and_minwidth_errs_more(banana_tube, banana_axes):
    (axis, _mw), (axis_mw, _) = banana_axes
    _check_axis_contract(axis)
    mean, mx, cover = errors(axis, banana_tube)
    mean_mw, max_mw, cover_mw = errors(axis_mw, banana_tube)
    print(f"banana refined mean {mean:.3f} max {mx:.3f} cover {cover:.3f}; "
          f"minwidth mean {mean_mw:.3f} max {max_mw:.3f} cover {cover_mw:.3f}")
    assert mean <= 1.0 and mx <= 3.0 and cover <= 3.0
    assert mean_mw > 2 * mean and max_mw > 2 * mx
    assert max_mw > 3.0  # the unrefined axis really is off near the tips
    assert axis_mw.method == "minwidth"
    assert np.nanmedian(axis.lumen_radius_um) == pytest.approx(R_LUMEN, rel=0.03)
    assert np.nanmedian(axis.outer_radius_um) == pytest.approx(R_LUMEN + WALL, rel=0.03)


def test_banana_ends_at_cap_centres(banana_tube, banana_axes):
    (axis, _), _ = banana_axes
    ends = axis.points_um[[0, -1]]
    caps = np.array(banana_tube.caps)
    d = np.linalg.norm(ends[:, None, :] - caps[None], axis=2)
    err = max(d[0].min(), d[1].min())
    assert err <= 2.0, d
    assert d[0].argmin() != d[1].argmin()
    # not at the pole: the pole is one lumen radius beyond the centre
    assert err < 0.5 * R_LUMEN


def test_banana_leaving_through_a_face():
    """One end leaves the stack through the y face (runs to it), the other is a tip."""
    tube = banana(shift=(0.0, 150.0, 0.0))
    y_face = (SHAPE[1] - 1) * VOXEL[1]
    assert tube.caps[1][1] > y_face  # the (unclipped) centre line leaves the box
    axis, _ = tube.axis()
    mean, mx, cover = errors(axis, tube)
    assert mean <= 1.0 and mx <= 3.0 and cover <= 3.0, (mean, mx, cover)
    ends = axis.points_um[[0, -1]]
    at_face = int(np.argmax(ends[:, 1]))
    assert ends[at_face, 1] == pytest.approx(y_face, abs=1e-6)
    assert np.linalg.norm(ends[1 - at_face] - tube.caps[0]) <= 2.0


def test_rough_surfaces_converge():
    """Segmentation-like rough masks (0.8 um rms): the refinement still converges."""
    tube = banana(rough_um=0.8, seed=3)
    calls = []
    axis, mw = tube.axis(progress=lambda done, total: calls.append((done, total)))
    mean, mx, cover = errors(axis, tube)
    print(f"rough banana refined mean {mean:.3f} max {mx:.3f} cover {cover:.3f} "
          f"iterations {mw.iterations} converged {mw.converged}")
    assert mean <= 1.0 and mx <= 3.0 and cover <= 3.0
    assert mw.converged and mw.iterations < 20
    assert calls == [(i + 1, 20) for i in range(mw.iterations)]
    assert np.nanmedian(axis.lumen_radius_um) == pytest.approx(R_LUMEN, rel=0.03)


def test_refined_tilted_tube(tilted):
    tube, t = tilted
    axis, _mw = tube.axis()
    mean, mx, cover = errors(axis, tube)
    axis_mw, _ = tube.axis(method="minwidth")
    mean_mw, max_mw, _ = errors(axis_mw, tube)
    print(f"tilted refined mean {mean:.3f} max {mx:.3f} cover {cover:.3f}; "
          f"minwidth mean {mean_mw:.3f} max {max_mw:.3f}")
    assert mean <= 1.0 and mx <= 3.0 and cover <= 3.0
    assert np.nanmedian(axis.lumen_radius_um) == pytest.approx(R_LUMEN, rel=0.03)
    # the axis reaches the z faces of the stack
    zmax = (SHAPE[0] - 1) * VOXEL[0]
    assert sorted([axis.points_um[0, 2], axis.points_um[-1, 2]]) == pytest.approx(
        [0.0, zmax], abs=0.5)
    # the mean tangent is the tube direction
    assert abs(np.mean(axis.tangents, axis=0) @ t) == pytest.approx(1.0, abs=2e-3)


def test_capsule_tip_centres_and_length():
    p0, p1 = np.array([60.0, 100.0, 39.0]), np.array([330.0, 190.0, 39.0])
    tube = capsule(p0, p1)
    axis, _ = tube.axis()
    ends = axis.points_um[[0, -1]]
    assert np.linalg.norm(ends[0] - p0) <= 2.0 and np.linalg.norm(ends[1] - p1) <= 2.0
    assert axis.length_um == pytest.approx(np.linalg.norm(p1 - p0), abs=3.0)
    mean, mx, cover = errors(axis, tube)
    assert mean <= 1.0 and mx <= 3.0 and cover <= 3.0


def test_minwidth_method_contract(straight):
    tube, _ = straight
    axis, mw = tube.axis(method="minwidth")
    _check_axis_contract(axis)
    assert axis.method == "minwidth" and mw.iterations == 0
    assert np.array_equal(axis.points_um, mw.points_um)
    assert np.array_equal(axis.n_points, mw.n_points)
    assert np.nanmedian(axis.lumen_radius_um) == pytest.approx(R_LUMEN, rel=0.03)


def test_spurious_lumen_elsewhere_is_ignored(banana_tube, banana_axes):
    """A lumen-like hole in unrelated tissue (and its loops) does not move the axis."""
    (ref, _), _ = banana_axes
    lumen, outer = banana_tube.lumen.copy(), banana_tube.outer.copy()
    zz, yy, xx = np.ogrid[:SHAPE[0], :SHAPE[1], :SHAPE[2]]
    d2 = (yy - 20) ** 2 + (xx - 235) ** 2
    ring = (d2 < 121) & (zz > 3) & (zz < 17)
    assert not (ring & banana_tube.outer).any()  # unrelated tissue, apart from the tube
    lumen |= (d2 < 36) & (zz > 5) & (zz < 15)
    outer |= ring
    axis, mw = compute_axis(loops_from_lumen(lumen), lumen, outer, voxel_size_um=VOXEL)
    assert mw.n_ignored_lumen_components == 1 and mw.n_ignored_loops == 9
    np.testing.assert_allclose(axis.points_um, ref.points_um, atol=1e-9)


# ----------------------------------------------------------------------------- invariances


@pytest.fixture(scope="module")
def small_capsule():
    shape = (24, 128, 128)
    return capsule([40.0, 50.0, 22.0], [150.0, 120.0, 24.0], shape=shape, r=10.0, wall=6.0)


def test_axis_moves_with_shifted_stack(small_capsule):
    tube = small_capsule
    ref, _ = tube.axis()
    shift = (3, 5, 7)  # slices, rows, cols
    pad = [(s, 0) for s in shift]
    lumen = np.pad(tube.lumen, pad)
    outer = np.pad(tube.outer, pad)
    loops = loops_from_lumen(lumen)
    got, _ = compute_axis(loops, lumen, outer, voxel_size_um=tube.voxel)
    off = np.array([shift[2] * VOXEL[2], shift[1] * VOXEL[1], shift[0] * VOXEL[0]])
    assert got.points_um.shape == ref.points_um.shape
    np.testing.assert_allclose(got.points_um, ref.points_um + off, atol=1e-6)
    np.testing.assert_allclose(got.lumen_radius_um, ref.lumen_radius_um, atol=1e-6)


def test_axis_same_for_transposed_stack(small_capsule):
    tube = small_capsule
    ref, mw = tube.axis()
    lumen = np.ascontiguousarray(tube.lumen.transpose(0, 2, 1))
    outer = np.ascontiguousarray(tube.outer.transpose(0, 2, 1))
    got, mw_t = compute_axis(loops_from_lumen(lumen), lumen, outer, voxel_size_um=tube.voxel)
    assert np.allclose(mw_t.direction, mw.direction[::-1])
    assert got.points_um.shape == ref.points_um.shape
    np.testing.assert_allclose(got.points_um, ref.points_um[:, [1, 0, 2]], atol=1e-6)


def test_axis_same_for_stack_rotated_90_degrees(small_capsule):
    tube = small_capsule
    ref, _ = tube.axis()
    lumen = np.ascontiguousarray(np.rot90(tube.lumen, 1, axes=(1, 2)))
    outer = np.ascontiguousarray(np.rot90(tube.outer, 1, axes=(1, 2)))
    got, _ = compute_axis(loops_from_lumen(lumen), lumen, outer, voxel_size_um=tube.voxel)
    # new[z, i, j] = old[z, j, W - 1 - i]: x' = y, y' = (W - 1) dx - x
    w = (tube.lumen.shape[2] - 1) * VOXEL[2]
    expect = np.column_stack([ref.points_um[:, 1], w - ref.points_um[:, 0],
                              ref.points_um[:, 2]])
    if np.linalg.norm(got.points_um[0] - expect[0]) > np.linalg.norm(got.points_um[0]
                                                                     - expect[-1]):
        expect = expect[::-1]  # the sign convention may reverse the order
    assert got.points_um.shape == expect.shape
    np.testing.assert_allclose(got.points_um, expect, atol=1e-6)


def test_deterministic(small_capsule):
    a, _ = small_capsule.axis()
    b, _ = small_capsule.axis()
    assert np.array_equal(a.points_um, b.points_um)
    assert np.array_equal(a.lumen_radius_um, b.lumen_radius_um, equal_nan=True)


def test_inputs_not_modified(small_capsule):
    tube = small_capsule
    lumen, outer = tube.lumen.copy(), tube.outer.copy()
    tube.axis()
    assert np.array_equal(lumen, tube.lumen) and np.array_equal(outer, tube.outer)


# ----------------------------------------------------------------------------- synthetic stacks


@pytest.mark.parametrize("geometry", ["straight", "banana", "tilted"])
def test_synthetic_truth_masks(geometry):
    from airwayimg.synthetic import axis_truth_distance, make_synthetic_stack

    s = make_synthetic_stack(geometry, shape=(40, 256, 256), voxel_size_um=(2.0, 1.6, 1.6),
                             noise=0.0, n_spots=0, corner_object=False, psf_sigma_um=0)
    outer = s.lumen_mask | s.wall_mask
    axis, _ = compute_axis(loops_from_lumen(s.lumen_mask), s.lumen_mask, outer,
                           voxel_size_um=s.voxel_size_um)
    e = axis_truth_distance(axis.points_um, s)
    cover = polyline_distance(s.axis_points_um, axis.points_um)
    assert e.mean() <= 1.0 and e.max() <= 3.0 and cover.max() <= 3.0, (e.mean(), e.max())
    assert np.nanmedian(axis.lumen_radius_um) == pytest.approx(s.lumen_radius_um, rel=0.03)
    assert np.nanmedian(axis.outer_radius_um) == pytest.approx(s.outer_radius_um, rel=0.03)
    if geometry == "banana":  # closed tips: ends at the cap centres
        caps = np.array(s.params["centreline"]["cap_centres_um"])
        d = np.linalg.norm(axis.points_um[[0, -1], None, :] - caps[None], axis=2)
        assert d.min(axis=1).max() <= 2.0
    assert axis.length_um == pytest.approx(s.axis_length_um, rel=0.02)


# ----------------------------------------------------------------------------- errors


def test_empty_lumen_raises_no_lumen():
    lumen = np.zeros((4, 16, 16), bool)
    outer = lumen.copy()
    outer[:, 4:12, 4:12] = True
    with pytest.raises(NoLumenError, match="no lumen.*no apical contour in any slice"):
        compute_axis([[] for _ in range(4)], lumen, outer, voxel_size_um=(1, 1, 1))


def test_no_apical_loops_raises_no_lumen():
    lumen = np.zeros((4, 16, 16), bool)
    lumen[:, 6:10, 6:10] = True
    with pytest.raises(NoLumenError, match="no apical contour in any slice"):
        compute_axis([[] for _ in range(4)], lumen, lumen, voxel_size_um=(1, 1, 1))


def test_wrong_ndim_and_shapes():
    lumen = np.zeros((16, 16), bool)
    with pytest.raises(ParameterError, match="lumen must be 3-D"):
        compute_axis([[]], lumen, lumen, voxel_size_um=(1, 1, 1))
    a, b = np.zeros((2, 8, 8), bool), np.zeros((2, 8, 9), bool)
    with pytest.raises(ParameterError, match="same shape"):
        compute_axis([[], []], a, b, voxel_size_um=(1, 1, 1))
    with pytest.raises(ParameterError, match="one list per slice"):
        compute_axis([[]], a, a, voxel_size_um=(1, 1, 1))
    with pytest.raises(ParameterError, match="voxel_size_um"):
        compute_axis([[], []], a, a, voxel_size_um=(1, 0, 1))


@pytest.mark.parametrize("kw, name", [
    ({"method": "spline"}, "method"),
    ({"spacing_um": 0}, "spacing_um"),
    ({"smoothing_um": -1}, "smoothing_um"),
    ({"max_iterations": 0}, "max_iterations"),
    ({"max_iterations": 2.5}, "max_iterations"),
    ({"tolerance_um": float("nan")}, "tolerance_um"),
])
def test_bad_parameters(kw, name):
    with pytest.raises(ParameterError, match=name):
        AxisParams(**kw)
    a = np.ones((2, 8, 8), bool)
    with pytest.raises(ParameterError, match=name):
        compute_axis([[], []], a, a, voxel_size_um=(1, 1, 1), **kw)


def test_params_fields_are_keywords(small_capsule):
    from dataclasses import asdict

    tube = small_capsule
    axis, _ = compute_axis(tube.loops, tube.lumen, tube.outer, voxel_size_um=tube.voxel,
                           **asdict(AxisParams(spacing_um=4.0)))
    assert np.allclose(np.diff(axis.s_um), 4.0, atol=0.3)


# ----------------------------------------------------------------------------- figure


def test_axis_figure(banana_tube, banana_axes):
    from matplotlib.figure import Figure

    (axis, mw), _ = banana_axes
    fig = axis_figure(mw, loops_xy_um(banana_tube.loops, VOXEL), axis=axis)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    stars = [ln for ln in ax.lines if ln.get_marker() == "*"]
    assert len(stars) == 1 and len(stars[0].get_xdata()) == len(mw.points_um)
    dashed = [ln for ln in ax.lines if ln.get_linestyle() == "--"]
    assert len(dashed) == len(mw.cut_positions_um)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    assert buf.getvalue()[:4] == b"\x89PNG"


# ----------------------------------------------------------------------------- no fold-back


def _min_tangent_dot(axis):
    t = axis.tangents
    return float((t[1:] * t[:-1]).sum(1).min())


def _tip_errors(points, truth):
    """Distance of each axis end to the nearest truth end point, um."""
    ends = truth[[0, -1]]
    return [float(np.linalg.norm(ends - p, axis=1).min()) for p in points[[0, -1]]]


def test_oblique_centroids_behind_the_tip_are_dropped():
    """Centroids whose nearest points on the stations go backwards (an oblique cut near
    a tip meeting the tube farther back) are dropped: the rest keep their order."""
    from airwayimg.reconstruct.axis.polyline import _ordered_along

    st = np.column_stack([np.arange(0.0, 40.0, 2.0), np.zeros(20), np.zeros(20)])
    cen = st + [0.0, 0.3, 0.0]
    cen[-3:] = [[31.0, 0.5, -8.0], [28.0, 0.5, -12.0], [25.0, 0.5, -14.0]]  # the hook
    keep = _ordered_along(cen, st)
    # the longest run in order: stations 0-15 and one of 16 / 17 (tie), no 18, 19
    assert len(keep) == 17 and keep[:16].tolist() == list(range(16))
    assert keep[16] in (16, 17)
    assert _ordered_along(st, st).tolist() == list(range(20))


def test_is_simple_rejects_reversal_and_revisit():
    from airwayimg.reconstruct.axis.polyline import _is_simple

    x = np.arange(0.0, 100.0, 2.0)
    line = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    phi = np.linspace(0, np.pi, 100)
    arc = np.column_stack([40 * np.cos(phi), 40 * np.sin(phi), np.zeros_like(phi)])
    assert _is_simple(line, 2.0, 14.0) and _is_simple(arc, 2.0, 14.0)
    back = np.vstack([line, line[-2::-1] + [0.0, 0.0, 5.0]])  # runs back 5 um apart
    assert not _is_simple(back, 2.0, 14.0)
    hook = np.vstack([line, line[-1] + [[-1.0, 1.0, 0.0]]])  # a single reversed step
    assert not _is_simple(hook, 2.0, 14.0)


def test_end_extension_does_not_run_back_along_the_axis():
    """An end whose tangent points back into the tube is not extended through it."""
    from airwayimg.reconstruct.axis.ends import _close_end
    from airwayimg.reconstruct.axis.sections import _box_um, _Field

    p0, p1 = np.array([60.0, 100.0, 39.0]), np.array([330.0, 190.0, 39.0])
    tube = capsule(p0, p1)
    shape = tube.lumen.shape
    fld = _Field(tube.lumen, VOXEL, (0, 0, 0), shape, shape)
    box = _box_um(shape, VOXEL)
    t = (p1 - p0) / np.linalg.norm(p1 - p0)
    s = np.arange(0.0, 150.0, 2.0)
    q = p0 + 20 * t + s[:, None] * t
    # a hook at the end: the last 10 um turn back (as oblique tip sections produced)
    hook = q[-1] + 2.0 * np.arange(1, 6)[:, None] * (-t + [0.0, 0.0, -0.3])
    q = np.vstack([q, hook])
    radii = np.full(len(q), R_LUMEN)
    out = _close_end(q, (q, radii), fld, box, spacing=2.0,
                     r_lumen=R_LUMEN, step=min(VOXEL))
    # not extended back through the lumen towards p0 (the old behaviour appended
    # dozens of stations running back along the body, ~100 um)
    assert len(out) <= len(q) + 2
    if len(out) > len(q):
        assert polyline_distance(out[len(q):], q[:-10]).min() >= R_LUMEN
    # a regular end is still extended towards the cap centre along the tube, by at most
    # a lumen radius per pass: the stretch to the pole holds no station (no evidence)
    good = _close_end(q[:-5], (q[:-5], radii[:-5]), fld, box,
                      spacing=2.0, r_lumen=R_LUMEN, step=min(VOXEL))
    ahead = (good[-1] - q[-6]) @ t
    assert ahead == pytest.approx(R_LUMEN, abs=0.5)
    assert np.linalg.norm(good[-1] - q[-6] - ahead * t) <= 0.5
    # a station within a lumen radius of the cap centre is closed at the centre
    near = q[-6] + (np.linalg.norm(p1 - q[-6]) - 0.5 * R_LUMEN) * t
    end = np.vstack([q[:-5], near])
    closed = _close_end(end, (end, np.full(len(end), R_LUMEN)), fld,
                        box, spacing=2.0, r_lumen=R_LUMEN,
                        step=min(VOXEL))
    assert np.linalg.norm(closed[-1] - p1) <= 1.0


def test_pipeline_banana_axis_does_not_fold_back():
    """Regression (brief J): on pipeline masks of a banana (caps flattened by the
    segmentation) the tilted end stations of the minimal-width axis cut the tube
    obliquely behind the tip; their centroids hooked back, the end extension ran back
    along the tube, and after 20 unconverged iterations the axis was a 407 um U-turn
    starting and ending at the same tip (truth 271 um)."""
    from airwayimg.reconstruct.pipeline import reconstruct_stack
    from airwayimg.synthetic import axis_truth_distance, make_synthetic_stack

    s = make_synthetic_stack(geometry="banana", shape=(48, 512, 512), noise=0,
                             noise_model="poisson", background=0.01, photons=30, seed=0)
    rec = reconstruct_stack(s.image, voxel_size_um=s.voxel_size_um, workers=2)
    axis, mw = rec.axis, rec.minwidth
    e = axis_truth_distance(axis.points_um, s)
    tips = _tip_errors(axis.points_um, s.axis_points_um)
    print(f"pipeline banana: mean {e.mean():.2f} max {e.max():.2f} length "
          f"{axis.length_um:.1f} (truth {s.axis_length_um:.1f}) tips {tips} "
          f"iterations {mw.iterations} converged {mw.converged}")
    assert _min_tangent_dot(axis) > 0.9
    ends = axis.points_um[[0, -1]]
    assert np.linalg.norm(ends[0] - ends[1]) > 0.8 * np.linalg.norm(
        s.axis_points_um[0] - s.axis_points_um[-1])
    assert axis.length_um == pytest.approx(s.axis_length_um, rel=0.04)
    assert e.mean() <= 1.0 and e.max() <= 3.0 and max(tips) <= 4.0
    assert mw.converged


def test_compute_axis_composes_without_mutating_the_minwidth_result(straight):
    """compute_axis returns the minimal-width construction unchanged plus the refinement's
    figures (refine_axis), in a new object: minwidth_axis's own result has no
    refinement fields to overwrite."""
    from dataclasses import fields

    from airwayimg.reconstruct.axis import AxisDiagnostics, refine_axis
    from airwayimg.reconstruct.axis.sections import _box_um, _Field

    tube, _ = straight
    axis, diag = tube.axis()
    mw = minwidth_axis(tube.loops, voxel_size_um=VOXEL, spacing_um=2.0)
    assert isinstance(diag, AxisDiagnostics) and isinstance(diag, MinWidthResult)
    assert "converged" not in {f.name for f in fields(mw)}
    for f in fields(MinWidthResult):
        a, b = getattr(diag, f.name), getattr(mw, f.name)
        if f.name == "intersections_um":
            assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
        else:
            np.testing.assert_array_equal(a, b)
    assert diag.converged and diag.iterations >= 1
    # the refinement on its own gives the same stations (compute_axis only orients them)
    shape = tube.lumen.shape
    fld = _Field(tube.lumen, VOXEL, (0, 0, 0), shape, shape)
    r0 = float(np.sqrt(tube.lumen.sum() * np.prod(VOXEL) / (np.pi * 300.0)))
    ref = refine_axis(mw.points_um, fld, _box_um(shape, VOXEL),
                      lumen_radius_um=r0, step_um=min(VOXEL), spacing_um=2.0,
                      smoothing_um=4.0, max_iterations=20, tolerance_um=0.05)
    assert ref.converged
    st = ref.stations_um
    if (st[-1, :2] - st[0, :2]) @ mw.direction < 0:
        st = st[::-1]
    assert len(st) == len(axis.points_um)
    np.testing.assert_allclose(st, axis.points_um, atol=0.05)


def test_a_box_of_the_masks_gives_the_whole_stacks_axis(banana_tube, banana_axes):
    # the masks cut to a box round the tube (the pipeline's tissue box): identical axis
    lumen, outer = banana_tube.lumen, banana_tube.outer
    ref = banana_axes[0]
    idx = np.argwhere(outer)
    lo, hi = idx.min(0), idx.max(0) + 1
    box = tuple(slice(a, b) for a, b in zip(lo, hi, strict=True))
    got, _ = compute_axis(banana_tube.loops, lumen[box], outer[box],
                          voxel_size_um=banana_tube.voxel, origin_px=lo, stack_shape=lumen.shape)
    for name in ("points_um", "lumen_radius_um", "outer_radius_um", "apical_circumference_um"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref[0], name), err_msg=name)
    with pytest.raises(ParameterError, match="inside the stack"):
        compute_axis(banana_tube.loops, lumen[box], outer[box],
                     voxel_size_um=banana_tube.voxel, origin_px=hi, stack_shape=lumen.shape)


def test_trilinear_sampler_equals_map_coordinates():
    from scipy import ndimage

    from airwayimg.reconstruct.axis.sections import _trilinear

    rng = np.random.default_rng(5)
    for data in ((rng.random((9, 11, 13)) < 0.5).astype(np.float32),
                 rng.random((9, 11, 13)).astype(np.float32)):
        n = np.array(data.shape, float)[:, None]
        idx = rng.uniform(-0.3, 1.3, (3, 20000)) * (n - 1)
        idx[:, :500] = np.round(idx[:, :500])  # on voxels, faces and corners
        lo, hi = np.array([-1.0, 0.5, -2.0]), n[:, 0] - np.array([0.5, 1.0, -1.0])
        want = ndimage.map_coordinates(data, np.clip(idx, lo[:, None], hi[:, None]), order=1,
                                       mode="constant", cval=0.0, prefilter=False)
        np.testing.assert_array_equal(_trilinear(data, idx, lo, hi), want)


# ----------------------------------------------------------------------------- circumferences


def _section_tube(voxel, inside, half_um):
    """A straight tube along t ~ x (tilted a few degrees, so that its stations cut the
    voxel grid at every phase) whose section, in the station planes' (u, v) coordinates,
    is ``inside(u, v)``; with the _Field of its mask, the stations and the tangents."""
    from airwayimg.reconstruct.axis.sections import _Field, _plane_basis

    t = np.array([1.0, 0.06, 0.09])
    t /= np.linalg.norm(t)
    u, v = (b[0] for b in _plane_basis(t[None]))
    dz, dy, dx = voxel
    length = 60.0
    c = np.array([0.0, half_um + 0.3, half_um + 0.7])
    shape = (int((2 * half_um + 8) / dz), int((2 * half_um + 12) / dy), int(length / dx) + 1)
    x, y, z = _grid(shape, voxel)
    r = (x - c[0], y - c[1], z - c[2])
    su = sum(ri * ui for ri, ui in zip(r, u, strict=True))
    sv = sum(ri * vi for ri, vi in zip(r, v, strict=True))
    mask = inside(su, sv)
    s = np.arange(12.0, length - 12.0, 1.3)
    return _Field(mask, voxel, (0, 0, 0), shape, shape), c + s[:, None] * t, np.tile(t, (len(s), 1))


def _ellipse_perimeter(a, b):
    from scipy.special import ellipe

    a, b = max(a, b), min(a, b)
    return 4 * a * ellipe(1 - (b / a) ** 2)


def _sections(fld, st, tg, size_um, voxel):
    from airwayimg.reconstruct.axis.sections import _cross_sections

    step = max(min(voxel), size_um / 16)
    return _cross_sections(fld, st, tg, half_um=1.3 * size_um + 2 * step, step_um=step,
                           search_um=size_um, want_perimeter=True)


@pytest.mark.parametrize("voxel", [(1.5, 0.6, 0.6), (2.0, 0.8, 0.8), (3.0, 1.0, 1.0)])
@pytest.mark.parametrize("a, b, rot_deg", [(16, 16, 0), (8, 8, 0), (20, 12, 0), (20, 12, 30),
                                           (24, 8, 60)])
def test_circumference_of_circles_and_ellipses(voxel, a, b, rot_deg):
    """The section perimeter is the analytic one for circles and ellipses, at every pixel
    size (measured -0.5..+0.1 %; the total variation of the smoothed section indicator
    gave -1.8..+1.0 %)."""
    c, s = math.cos(math.radians(rot_deg)), math.sin(math.radians(rot_deg))

    def inside(su, sv):
        pu, pv = c * su + s * sv, -s * su + c * sv
        return (pu / a) ** 2 + (pv / b) ** 2 < 1

    fld, st, tg = _section_tube(voxel, inside, 1.3 * max(a, b) + 6)
    sec = _sections(fld, st, tg, max(a, b), voxel)
    assert (sec.status == 0).all()
    got = float(np.mean(sec.perimeter))
    assert got == pytest.approx(_ellipse_perimeter(a, b), rel=0.01)


def test_rough_outline_does_not_lengthen_the_circumference():
    """A circle with cell-scale bumps (+-0.6 um, 8-20 per turn) and a voxel-scale
    staircase: the circumference is that of the smooth circle of the section's area,
    while the outline itself is several % longer."""
    from skimage.measure import find_contours

    rng = np.random.default_rng(4)
    k = np.arange(8, 21)
    amp, phase = rng.uniform(0.2, 0.6, len(k)) / np.sqrt(len(k)), rng.uniform(0, 2 * np.pi, len(k))
    R = 16.0

    def inside(su, sv):
        th = np.arctan2(sv, su)
        bumps = sum(a_ * np.cos(k_ * th + p_) for a_, k_, p_ in zip(amp, k, phase, strict=True))
        return np.hypot(su, sv) < R + bumps

    voxel = (2.0, 0.8, 0.8)
    fld, st, tg = _section_tube(voxel, inside, 1.3 * R + 6)
    sec = _sections(fld, st, tg, R, voxel)
    smooth = 2 * np.pi * np.sqrt(sec.area / np.pi)
    np.testing.assert_allclose(sec.perimeter, smooth, rtol=0.003)
    # the outline of the same section (marching squares on a fine plane grid) is longer
    n = 401
    g = np.linspace(-1.3 * R, 1.3 * R, n)
    uu, vv = np.meshgrid(g, g, indexing="ij")
    outline = max(find_contours(inside(uu, vv).astype(float), 0.5), key=len)
    length = np.linalg.norm(np.diff(outline, axis=0), axis=1).sum() * (g[1] - g[0])
    assert length > 1.03 * float(np.mean(smooth))


def test_lobed_section_circumference_is_its_ellipse():
    """The documented limit: a lobed section (3 lobes of 10 %) is measured as its
    moment-equivalent ellipse, about 1.5-2 % under the lobed outline's perimeter."""
    R, k, eps = 16.0, 3, 0.1

    def inside(su, sv):
        return np.hypot(su, sv) < R * (1 + eps * np.cos(k * np.arctan2(sv, su)))

    voxel = (2.0, 0.8, 0.8)
    fld, st, tg = _section_tube(voxel, inside, 1.3 * R * (1 + eps) + 6)
    sec = _sections(fld, st, tg, R * (1 + eps), voxel)
    th = np.linspace(0, 2 * np.pi, 100001)
    r = R * (1 + eps * np.cos(k * th))
    dr = -R * eps * k * np.sin(k * th)
    lobed = float(np.trapezoid(np.hypot(r, dr), th))
    rel = float(np.mean(sec.perimeter)) / lobed - 1
    assert -0.03 < rel < -0.01, rel


# ----------------------------------------------------------------------------- closed tips


def _shortened_cap_capsule(cut_um):
    """A capsule whose lumen caps are cut flat ``cut_um`` before their poles (as the
    segmentation shortens a narrowing lumen end); the outer caps are intact."""
    p0, p1 = np.array([60.0, 100.0, 39.0]), np.array([330.0, 190.0, 39.0])
    tube = capsule(p0, p1)
    t = (p1 - p0) / np.linalg.norm(p1 - p0)
    x, y, z = _grid(tube.lumen.shape, VOXEL)
    along = (x - p0[0]) * t[0] + (y - p0[1]) * t[1] + (z - p0[2]) * t[2]
    length = float(np.linalg.norm(p1 - p0))
    keep = (along > -(R_LUMEN - cut_um)) & (along < length + R_LUMEN - cut_um)
    tube.lumen = tube.lumen & keep
    tube.loops = loops_from_lumen(tube.lumen)
    return tube, p0, p1


def test_tip_centre_from_the_outer_cap_when_the_lumen_cap_is_short():
    """The lumen caps are 4 um short, the outer caps intact: the axis still ends at the
    cap centres (the outer cap's), where the lumen alone would end ~2 um short."""
    from airwayimg.reconstruct.axis.ends import _close_end
    from airwayimg.reconstruct.axis.sections import _box_um, _Field

    tube, p0, p1 = _shortened_cap_capsule(4.0)
    axis, _ = tube.axis()
    ends = axis.points_um[[0, -1]]
    assert np.linalg.norm(ends[0] - p0) <= 0.8 and np.linalg.norm(ends[1] - p1) <= 0.8
    assert axis.length_um == pytest.approx(np.linalg.norm(p1 - p0), abs=1.2)
    # the lumen alone (no outer field): the end stops short of the centre
    shape = tube.lumen.shape
    fld = _Field(tube.lumen, VOXEL, (0, 0, 0), shape, shape)
    q = axis.points_um[:-8]
    radii = np.full(len(q), R_LUMEN)
    alone = _close_end(q, (q, radii), fld, _box_um(shape, VOXEL),
                       spacing=2.0, r_lumen=R_LUMEN, step=min(VOXEL))
    t = (p1 - p0) / np.linalg.norm(p1 - p0)
    assert (alone[-1] - p1) @ t < -1.0


def test_tip_centre_keeps_the_lumen_estimate_when_the_outer_cap_is_dented():
    """An outer cap dented by 5 um at its pole (dim cells missing from the tissue): the
    lumen's own centre, the farther one, is kept."""
    p0, p1 = np.array([60.0, 100.0, 39.0]), np.array([330.0, 190.0, 39.0])
    tube = capsule(p0, p1)
    t = (p1 - p0) / np.linalg.norm(p1 - p0)
    x, y, z = _grid(tube.lumen.shape, VOXEL)
    along = (x - p1[0]) * t[0] + (y - p1[1]) * t[1] + (z - p1[2]) * t[2]
    tube.outer = tube.outer & (along < R_LUMEN + WALL - 5.0)
    axis, _ = tube.axis()
    d = [float(np.linalg.norm(axis.points_um[i] - p)) for i, p in ((0, p0), (-1, p1))]
    assert max(d) <= 1.0, d


def test_curved_tube_leaving_through_the_top_face_ends_on_its_centre_line():
    """A banana whose arms rise 60 degrees leaves the stack through the top (z) face
    with both arms: the face's own sections place the ends (extrapolating the end
    tangents of the bent arms missed the face points by 6.5 um)."""
    tube = banana(tilt_deg=60.0, shift=(0.0, 0.0, 30.0))
    z_face = (SHAPE[0] - 1) * VOXEL[0]
    axis, _ = tube.axis()
    ends = axis.points_um[[0, -1]]
    assert np.allclose(ends[:, 2], z_face, atol=1e-6)
    e = polyline_distance(ends, tube.line)
    assert e.max() <= 1.0, e
    mean, mx, cover = errors(axis, tube)
    assert mean <= 0.5 and mx <= 2.0 and cover <= 2.0, (mean, mx, cover)


def test_narrowed_tip_does_not_carry_the_end_past_the_cap_centre():
    """A tip whose lumen lost its sides (the cap's radius at a past its centre is
    sqrt(R^2 - a^2) (1 - 0.5 a / R), as the dim-cell test leaves some tips): the end is
    the cap centre, one radius behind the pole. The largest sphere that fits such a tip
    is small, and its centre lay beyond the cap's."""
    p0, p1 = np.array([60.0, 100.0, 39.0]), np.array([330.0, 190.0, 39.0])
    tube = capsule(p0, p1)
    t = (p1 - p0) / np.linalg.norm(p1 - p0)
    x, y, z = _grid(tube.lumen.shape, VOXEL)
    rx, ry, rz = x - p1[0], y - p1[1], z - p1[2]
    along = rx * t[0] + ry * t[1] + rz * t[2]
    radial = np.sqrt(np.maximum(rx * rx + ry * ry + rz * rz - along * along, 0.0))
    a = np.clip(along / R_LUMEN, 0.0, 1.0)
    narrow = R_LUMEN * np.sqrt(1.0 - a * a) * (1.0 - 0.5 * a)
    tube.lumen = tube.lumen & ~((along > 0.0) & (radial > narrow))
    tube.loops = loops_from_lumen(tube.lumen)
    axis, _ = tube.axis()
    end = axis.points_um[-1]
    assert (end - p1) @ t <= 1.0  # not past the centre
    assert np.linalg.norm(end - p1) <= 1.0


def test_interior_move_of_a_polyline_with_no_station_away_from_its_ends():
    """Three stations, the middle one near an end: nothing lies between the end stretches,
    and the move is measured on the whole polylines (it raised on an empty selection)."""
    from airwayimg.reconstruct.axis.polyline import _interior_move

    q = np.array([[0.0, 0, 0], [1.0, 0, 0], [100.0, 0, 0]])
    p = q + [0.0, 0.5, 0.0]
    inside, overall = _interior_move(q, p, 30.0)
    assert inside == pytest.approx(0.5) and overall == pytest.approx(0.5)
